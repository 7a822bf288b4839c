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
error can be) and ``w_rj(E)`` how much E resembles training sample j there:
the method's automatic region weights, scaled to sum to ``x_r``, the fraction
of E's motion there that they explain (the R^2 of their fit,
``weights.explained_fraction``; without it the weights' own sum, capped at 1).
An expression like no training shape is predicted level with transfer.
``predicted_ratio`` estimates the shape's RMS error against plain transfer's:
above 1 it is "worse" and falls back toward plain transfer (``fallback``,
completely from 1.05: ``kept_fraction``); below
``BETTER_RATIO`` AND with most of its motion explained by the training shapes
(``coverage``, ``sum_r share_r x_r >= COVERED``) it is "better than transfer";
otherwise "level". The style acts on the unexplained part too, where no
training shape has checked it: there it can help or harm (ict_stylized
``jawForward``, 33% explained, predicted 0.88x, came out 1.71x), so "better"
is only said where the cross-validation vouches for most of the shape.

Constants chosen on makehuman_stylized and ict_stylized, confirmed on
makehuman_stiff and the real pair (benchmarks/bench_families.py prints how
many "better" shapes are in fact more than 10% worse than transfer): with the
weights' sum as ``x_r`` and no coverage rule, 1 and 2 such shapes on the
tuning pairs; with R^2, 0 and 1; with the coverage rule too, 0 on all four
(5, 7, 5 and 0 shapes labelled "better", in fact 0.37x, 0.52x, 0.37x of transfer).
"""

from __future__ import annotations

import numpy as np

#: Predicted RMS ratio below which a shape is labelled "better than transfer".
BETTER_RATIO = 0.95
#: Predicted ratio above which a shape falls back toward plain transfer (``kept_fraction``).
WORSE_RATIO = 1.0
#: The fallback is complete this far above ``WORSE_RATIO`` and linear in between (the
#: width of the "level" band below it): a shape predicted level (1 +- rounding) no longer
#: jumps to its transfer on one mesh and not on its subdivided copy.
FALLBACK_RAMP = WORSE_RATIO - BETTER_RATIO
#: Per-sample regional gains are clipped to [-GAIN_FLOOR, 1].
GAIN_FLOOR = 1.0
#: "better" needs at least this share of the shape's motion explained by the training shapes
#: (the majority: the cross-validation vouches for most of it).
COVERED = 0.5

LABELS = ("better", "level", "worse")


def regional_shares(offsets: np.ndarray, vertex_groups: np.ndarray, count: int) -> np.ndarray:
    """Each shape's share of its squared motion per region, ``(k, G)`` rows summing to 1 (0 if still)."""
    energy = np.sum(np.asarray(offsets, dtype=np.float64) ** 2, axis=-1)               # (k, n)
    per = np.stack([np.bincount(vertex_groups, e, count) for e in energy])              # (k, G)
    total = per.sum(axis=1, keepdims=True)
    return np.where(total > 0, per / np.where(total > 0, total, 1.0), 0.0)


def explained_weights(similarity: np.ndarray, explained: np.ndarray | None = None) -> np.ndarray:
    """Region weights ``(k, G, K)`` scaled to sum to the explained fraction ``(k, G)`` (None: capped at 1)."""
    similarity = np.clip(np.asarray(similarity, dtype=np.float64), 0.0, None)
    total = similarity.sum(axis=-1, keepdims=True)
    if explained is None:
        return np.where(total > 1.0, similarity / np.where(total > 1.0, total, 1.0), similarity)
    share = np.where(total > 0, similarity / np.where(total > 0, total, 1.0), 0.0)
    return share * np.clip(np.asarray(explained, dtype=np.float64), 0.0, 1.0)[..., None]


def coverage(shares: np.ndarray, similarity: np.ndarray, explained: np.ndarray | None = None) -> np.ndarray:
    """``(k,)``: the share of each shape's motion the training shapes explain, ``sum_r share_r x_r``."""
    return np.sum(np.asarray(shares) * explained_weights(similarity, explained).sum(axis=-1), axis=1)


def predicted_ratio(shares: np.ndarray, similarity: np.ndarray, stages,
                    explained: np.ndarray | None = None) -> np.ndarray:
    """Predicted RMS ratio against plain transfer per shape, ``(k,)``.

    Parameters
    ----------
    shares : (k, G) from ``regional_shares``
    similarity : (k, G, K) non-negative region weights over the K training samples
    explained : (k, G), optional
        The fraction of each shape's motion per region the weights explain (R^2);
        the weights are scaled to sum to it (default: their sum, capped at 1).
    stages : list of ``(gain, residual)`` per stage (style, blend), each ``(K, G)``:
        per sample and region the fraction of the residual removed, and the
        sample's residual there (any common scale per sample); None entries are skipped.
        Per region the samples' gains are averaged weighted by similarity times
        residual, so a sample that barely moves a region (a tiny residual, an
        unstable ratio) does not decide it.
    """
    similarity = np.asarray(similarity, dtype=np.float64)
    if similarity.shape[-1] == 0:
        return np.ones(len(shares))
    weights = explained_weights(similarity, explained)                                 # (k, G, K)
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


def kept_fraction(ratios: np.ndarray) -> np.ndarray:
    """``(k,)`` how much of each shape's change over plain transfer is kept: 1 up to ``WORSE_RATIO``,
    0 from ``WORSE_RATIO + FALLBACK_RAMP``, linear in between."""
    ratios = np.asarray(ratios, dtype=np.float64)
    return np.clip((WORSE_RATIO + FALLBACK_RAMP - ratios) / FALLBACK_RAMP, 0.0, 1.0)


def labels(ratios: np.ndarray, covered: np.ndarray | None = None) -> list:
    """"better", "level" or "worse" per predicted ratio; "better" also needs ``covered >= COVERED``
    (``coverage``; None: not checked)."""
    covered = np.ones(len(ratios)) if covered is None else np.asarray(covered, dtype=np.float64)
    return ["worse" if r > WORSE_RATIO else "better" if r < BETTER_RATIO and c >= COVERED else "level"
            for r, c in zip(ratios, covered)]
