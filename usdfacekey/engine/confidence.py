"""A confidence per generated shape, predicted from the cross-validation.

The style and blend stages score every training sample with its own fold left
out: per region, the fraction of the sample's residual (artist minus plain
transfer) that the left-out prediction removed (``gain``; negative when the
prediction made it worse). A generated expression E inherits those scores:

    remaining_r(E) = prod_stages (1 - sum_j w_rj(E) res_jr gain_jr / sum_j w_rj(E) res_jr)
    predicted_ratio(E) = sqrt(sum_r share_r(E) (x_r remaining_r(E) + 1 - x_r)),  x_r = sum_j w_rj(E)

(``res_jr`` sample j's residual in region r: a sample that barely moves a
region does not decide it; ``1 - x_r`` is what the samples do not explain,
predicted level)

with ``share_r(E)`` E's share of its transferred motion in region r (where its
error can be) and ``w_rj(E)`` how much E resembles training sample j there
(the method's automatic region weights, which sum to the fraction of E the
samples explain there; scaled to sum 1 where they exceed it). An expression
like no training shape is predicted level with transfer. ``predicted_ratio`` estimates the shape's RMS error against
plain transfer's: below ``BETTER_RATIO`` the shape is "better than transfer",
above 1 it is "worse" and falls back to plain transfer (``fallback``),
otherwise "level".

Constants chosen on makehuman_stylized and ict_stylized, confirmed on
makehuman_stiff and the real pair (benchmarks/bench_families.py prints how
many "better" shapes are in fact more than 10% worse than transfer).
"""

from __future__ import annotations

import numpy as np

#: Predicted RMS ratio below which a shape is labelled "better than transfer".
BETTER_RATIO = 0.95
#: Predicted ratio above which a shape is plain transfer instead.
WORSE_RATIO = 1.0
#: Per-sample regional gains are clipped to [-GAIN_FLOOR, 1].
GAIN_FLOOR = 1.0

LABELS = ("better", "level", "worse")


def regional_shares(offsets: np.ndarray, vertex_groups: np.ndarray, count: int) -> np.ndarray:
    """Each shape's share of its squared motion per region, ``(k, G)`` rows summing to 1 (0 if still)."""
    energy = np.sum(np.asarray(offsets, dtype=np.float64) ** 2, axis=-1)               # (k, n)
    per = np.stack([np.bincount(vertex_groups, e, count) for e in energy])              # (k, G)
    total = per.sum(axis=1, keepdims=True)
    return np.where(total > 0, per / np.where(total > 0, total, 1.0), 0.0)


def predicted_ratio(shares: np.ndarray, similarity: np.ndarray, stages) -> np.ndarray:
    """Predicted RMS ratio against plain transfer per shape, ``(k,)``.

    Parameters
    ----------
    shares : (k, G) from ``regional_shares``
    similarity : (k, G, K) non-negative region weights over the K training samples
    stages : list of ``(gain, residual)`` per stage (style, blend), each ``(K, G)``:
        per sample and region the fraction of the residual removed, and the
        sample's residual there (any common scale per sample); None entries are skipped.
        Per region the samples' gains are averaged weighted by similarity times
        residual, so a sample that barely moves a region (a tiny residual, an
        unstable ratio) does not decide it.
    """
    similarity = np.clip(np.asarray(similarity, dtype=np.float64), 0.0, None)
    k_train = similarity.shape[-1]
    if k_train == 0:
        return np.ones(len(shares))
    total = similarity.sum(axis=-1, keepdims=True)
    weights = np.where(total > 1.0, similarity / np.where(total > 1.0, total, 1.0), similarity)   # (k, G, K)
    explained = weights.sum(axis=-1)                                                   # (k, G)
    remaining = np.ones(weights.shape[:2])
    for stage in stages:
        if stage is None or any(x is None for x in stage):
            continue
        gain, residual = (np.asarray(x, dtype=np.float64) for x in stage)
        gain = np.clip(gain, -GAIN_FLOOR, 1.0)
        num = np.einsum("egj,jg->eg", weights, gain * residual)
        den = np.einsum("egj,jg->eg", weights, residual)
        remaining = remaining * (1.0 - np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0))
    # The part of E the training shapes do not explain in a region (weights summing below 1)
    # is predicted level with transfer: no sample vouches for it.
    per_region = explained * remaining + (1.0 - explained)
    return np.sqrt(np.maximum(np.sum(shares * per_region, axis=1), 0.0))


def labels(ratios: np.ndarray) -> list:
    """"better", "level" or "worse" per predicted ratio."""
    return ["better" if r < BETTER_RATIO else "worse" if r > WORSE_RATIO else "level" for r in ratios]
