"""Learned models of a character's own way of moving ("style"), beyond the published blend.

The published method (``mappings``) blends per-triangle mappings of the
training samples; it can only say "expression E looks like a mix of training
samples here". The models here learn how THIS character moves differently
from the plain transfer, as a function of the transfer itself, so that they
apply to any expression:

``"gain"``
    a per-vertex scalar gain g(v):  pred_E(v) = g(v) D_E(v);
``"linear"``
    a per-vertex 3x3 map A(v):  pred_E(v) = A(v) D_E(v);
``"affine"``
    a per-vertex 3x4 map on the features [D_E(v), |D_E(v)|]: a linear map
    plus a motion-proportional displacement along a learned direction (e.g.
    mouth corners that lift in proportion to how much they move).

D_E is the plain deformation transfer. Each field is fitted by ridge least
squares over the K training samples with a mesh-Laplacian smoothness term:

    min_A  sum_M sum_v |A(v) phi_M(v) - T_M(v)|^2
           + lambda s sum_(u,v) edges |A(u) - A(v)|^2 + mu s sum_v |A(v) - A0|^2

(T_M the artist's offsets, A0 the identity map, s the mean squared training
motion per vertex so that lambda and mu are unit-free). One sparse solve of
size f n for the three rows together.

Shrinkage: how much of the learned style to apply is chosen by
leave-one-training-sample-out cross-validation. For every training sample M
the model is refitted on the others and predicts M; the error of
``D_M + alpha (P_M - D_M)`` is quadratic in alpha, so the best alpha (per
region, or one for the model) is closed-form and clipped to [0, 1]. On a
character whose artist differences are not consistent across expressions the
left-out predictions do not help and alpha goes to 0: the result falls back to
plain transfer. Training shapes are never changed by any of this (the caller
keeps the artist's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .options import STYLES
from .spd import factor_spd, solve_spd

MODELS = tuple(s for s in STYLES if s != "none")

#: Defaults (chosen by measurement, see benchmarks/bench_style.py and the report).
DEFAULT_MODEL = "gain"
DEFAULT_SMOOTHNESS = 1.0
DEFAULT_PRIOR = 0.2
DEFAULT_CONFIDENCE = 1.0


def vertex_laplacian(triangles: np.ndarray, point_count: int) -> sp.csr_matrix:
    """Combinatorial graph Laplacian (degree - adjacency) of the mesh edges, ``(n, n)``."""
    tri = np.asarray(triangles, dtype=np.int64)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    edges = edges[edges[:, 0] != edges[:, 1]]
    adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(point_count, point_count))
    adj = (adj + adj.T).tocsr()
    adj.data[:] = 1.0
    return (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


def features(offsets: np.ndarray, model: str) -> np.ndarray:
    """Per-vertex features of transferred offsets, ``(..., n, f)``."""
    offsets = np.asarray(offsets, dtype=np.float64)
    if model == "gain" or model == "linear":
        return offsets
    if model == "affine":
        return np.concatenate([offsets, np.linalg.norm(offsets, axis=-1, keepdims=True)], axis=-1)
    raise ValueError(f"style model must be one of {MODELS}, got {model!r}")


@dataclass
class PointStyle:
    """A fitted per-vertex style field.

    Attributes
    ----------
    model : str
    maps : (n, 3, f) per-vertex maps (``gain``: g(v) times the identity)
    alpha : (n,) per-vertex shrinkage in [0, 1] (1 until ``shrink`` sets it)
    """

    model: str
    maps: np.ndarray
    alpha: np.ndarray

    def raw(self, transfer: np.ndarray) -> np.ndarray:
        """Full-strength prediction ``A(v) phi(D(v))``, ``(..., n, 3)``."""
        return np.einsum("nif,...nf->...ni", self.maps, features(transfer, self.model))

    def apply(self, transfer: np.ndarray) -> np.ndarray:
        """``D + alpha (A phi(D) - D)``, ``(..., n, 3)``."""
        transfer = np.asarray(transfer, dtype=np.float64)
        return transfer + self.alpha[:, None] * (self.raw(transfer) - transfer)


def fit_point_style(transfer: np.ndarray, artist: np.ndarray, laplacian: sp.spmatrix,
                    model: str = DEFAULT_MODEL, smoothness: float = DEFAULT_SMOOTHNESS,
                    prior: float = DEFAULT_PRIOR, sample_weights: np.ndarray | None = None) -> PointStyle:
    """Fit a per-vertex style field to training samples.

    Parameters
    ----------
    transfer : (K, n, 3) plain transfers of the training expressions
    artist : (K, n, 3) the artist's offsets of the same expressions
    laplacian : (n, n) from ``vertex_laplacian``
    model : "gain", "linear" or "affine"
    smoothness : lambda (unit-free, relative to the mean training motion)
    prior : mu, pull toward the identity map (unit-free)
    sample_weights : (K,), optional; 0 drops a sample (used by cross-validation)
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    w = np.ones(k) if sample_weights is None else np.asarray(sample_weights, dtype=np.float64)
    phi = features(transfer, model)                                   # (K, n, f)
    f = phi.shape[-1]
    if model == "gain":
        # Scalar field: data sum_M |D|^2 g^2 - 2 g D.T
        data = np.einsum("k,kni,kni->n", w, transfer, transfer)
        rhs_data = np.einsum("k,kni,kni->n", w, transfer, artist)
        scale = _scale(data)
        system = sp.diags(data / scale + prior) + smoothness * laplacian
        g = solve_spd(system, rhs_data / scale + prior)
        maps = g[:, None, None] * np.eye(3)[None]
        return PointStyle(model, maps, np.ones(n))
    gram = np.einsum("k,knf,kng->nfg", w, phi, phi)                   # (n, f, f)
    cross = np.einsum("k,kni,knf->nif", w, artist, phi)               # (n, 3, f)
    scale = _scale(np.trace(gram[:, :3, :3], axis1=1, axis2=2))
    prior_map = np.zeros((3, f))
    prior_map[:, :3] = np.eye(3)
    # Unknowns ordered (vertex, feature); the same matrix serves the 3 output rows.
    rows = (np.arange(n)[:, None, None] * f + np.arange(f)[None, :, None]).repeat(f, axis=2)
    cols = (np.arange(n)[:, None, None] * f + np.arange(f)[None, None, :]).repeat(f, axis=1)
    block = sp.csr_matrix(((gram / scale).ravel(), (rows.ravel(), cols.ravel())), shape=(n * f, n * f))
    system = block + sp.identity(n * f) * prior + smoothness * sp.kron(laplacian, sp.identity(f))
    rhs = (cross / scale + prior * prior_map[None]).transpose(0, 2, 1).reshape(n * f, 3)  # (n f, 3)
    solution = factor_spd(system).solve(np.ascontiguousarray(rhs))
    maps = solution.reshape(n, f, 3).transpose(0, 2, 1)
    return PointStyle(model, maps, np.ones(n))


def _scale(per_vertex_energy: np.ndarray) -> float:
    moving = per_vertex_energy[per_vertex_energy > 1e-12 * max(per_vertex_energy.max(), 1e-300)]
    return float(moving.mean()) if moving.size else 1.0


def cross_validated_alpha(transfer: np.ndarray, artist: np.ndarray, laplacian: sp.spmatrix,
                          vertex_groups: np.ndarray | None = None, model: str = DEFAULT_MODEL,
                          smoothness: float = DEFAULT_SMOOTHNESS, prior: float = DEFAULT_PRIOR,
                          pooling: float = 1.0, confidence: float = DEFAULT_CONFIDENCE):
    """Leave-one-training-sample-out shrinkage of a style model.

    Parameters
    ----------
    vertex_groups : (n,) int, optional
        Group (region) of every vertex; one alpha per group. Default one group.
    pooling : float
        Per-group alphas are pulled toward the global one with this many
        "mean groups" worth of evidence (0: independent groups).
    confidence : float
        The global alpha is a lower confidence bound: the summed fold gains
        minus ``confidence`` null standard deviations of their sum, estimated
        from the folds that lose (``shrinkage_from_evidence``). Folds that all
        gain (consistent style) lose nothing; folds of mixed sign
        (inconsistent samples) drive alpha to 0.

    Returns
    -------
    alpha_groups : (G,) in [0, 1]
    alpha_global : float in [0, 1]
    evidence : dict with the numerators/denominators (diagnostics)
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    groups = np.zeros(n, dtype=np.int64) if vertex_groups is None else np.asarray(vertex_groups, dtype=np.int64)
    count = int(groups.max()) + 1
    num = np.zeros(count)
    den = np.zeros(count)
    fold_num = np.zeros(k)
    fold_scale = np.zeros(k)
    loo = np.zeros_like(transfer)
    for left in range(k):
        w = np.ones(k)
        w[left] = 0.0
        style = fit_point_style(transfer, artist, laplacian, model, smoothness, prior, w)
        loo[left] = style.raw(transfer[left])
        delta = loo[left] - transfer[left]
        target = artist[left] - transfer[left]
        fold = np.bincount(groups, weights=np.sum(delta * target, axis=1), minlength=count)
        fold_num[left] = fold.sum()
        fold_scale[left] = np.sum(target * target)
        num += fold
        den += np.bincount(groups, weights=np.sum(delta * delta, axis=1), minlength=count)
    alpha, alpha_global, evidence = shrinkage_from_evidence(num, den, pooling, fold_num, confidence, fold_scale)
    evidence["loo_raw"] = loo
    return alpha, alpha_global, evidence


def shrinkage_from_evidence(num: np.ndarray, den: np.ndarray, pooling: float = 1.0,
                            fold_num: np.ndarray | None = None, confidence: float = 0.0,
                            fold_scale: np.ndarray | None = None):
    """Closed-form alphas from the cross-validation sums (see ``cross_validated_alpha``).

    ``fold_scale`` (per fold, e.g. the squared residual ``|artist - base|^2`` the
    fold tries to explain) makes the confidence test scale-free: each fold's
    gain is taken relative to it, so one large training shape (jawOpen) that
    happens to gain cannot outvote several small ones that lose.
    """
    total_den = den.sum()
    total_num = num.sum()
    if fold_num is not None and confidence > 0 and len(fold_num) > 1:
        # Under "no consistent style" the fold gains are symmetric about 0, so twice the
        # squared losing folds estimates the null variance of their sum (a downside
        # deviation: folds that all gain, however unequal, cost nothing).
        gains = np.asarray(fold_num, dtype=np.float64)
        if fold_scale is not None:
            scale = np.asarray(fold_scale, dtype=np.float64)
            gains = np.where(scale > 0, gains / np.maximum(scale, 1e-300), 0.0)
        spread = float(np.sqrt(2.0 * np.sum(np.minimum(gains, 0.0) ** 2)))
        total_gain = float(gains.sum())
        lowered = max(total_gain - confidence * spread, 0.0)
        factor = lowered / total_gain if total_gain > 0 else 0.0
        lowered = factor * total_num
        num = num * factor
        total_num = lowered
    alpha_global = float(np.clip(total_num / total_den, 0.0, 1.0)) if total_den > 0 else 0.0
    prior_den = pooling * total_den / max(len(den), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = (num + prior_den * alpha_global) / (den + prior_den)
    alpha = np.where(np.isfinite(alpha), alpha, alpha_global)
    return np.clip(alpha, 0.0, 1.0), alpha_global, {"num": num, "den": den}


def fit_shrunk_style(transfer: np.ndarray, artist: np.ndarray, triangles: np.ndarray,
                     vertex_groups: np.ndarray | None = None, model: str = DEFAULT_MODEL,
                     smoothness: float = DEFAULT_SMOOTHNESS, prior: float = DEFAULT_PRIOR,
                     pooling: float = 1.0, laplacian: sp.spmatrix | None = None,
                     alpha_smoothing: int = 3, confidence: float = DEFAULT_CONFIDENCE):
    """Fit a style field on all training samples and shrink it by cross-validation.

    ``alpha_smoothing`` rings of neighbour averaging soften per-group alphas at
    group borders (no step in the applied style).

    Returns
    -------
    style : PointStyle with ``alpha`` set per vertex
    info : dict (alpha per group, global alpha)
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    n = transfer.shape[1]
    if laplacian is None:
        laplacian = vertex_laplacian(triangles, n)
    style = fit_point_style(transfer, artist, laplacian, model, smoothness, prior)
    if len(transfer) < 2:
        style.alpha = np.zeros(n)
        return style, {"alpha_groups": [0.0], "alpha_global": 0.0, "loo": transfer.copy()}
    groups = np.zeros(n, dtype=np.int64) if vertex_groups is None else np.asarray(vertex_groups, dtype=np.int64)
    alpha_groups, alpha_global, evidence = cross_validated_alpha(transfer, artist, laplacian, groups, model,
                                                                 smoothness, prior, pooling, confidence)
    alpha = smooth_vertex_field(alpha_groups[groups], laplacian, alpha_smoothing if len(alpha_groups) > 1 else 0)
    style.alpha = np.clip(alpha, 0.0, 1.0)
    loo = transfer + style.alpha[:, None] * (evidence["loo_raw"] - transfer)
    return style, {"alpha_groups": alpha_groups.tolist(), "alpha_global": alpha_global, "loo": loo}


def smooth_vertex_field(values: np.ndarray, laplacian: sp.spmatrix, rings: int) -> np.ndarray:
    """``rings`` steps of averaging each vertex with its edge neighbours."""
    values = np.asarray(values, dtype=np.float64)
    if rings <= 0:
        return values
    n = len(values)
    adjacency = sp.diags(laplacian.diagonal()) - laplacian + sp.identity(n)
    norm = 1.0 / np.asarray(adjacency.sum(axis=1)).ravel()
    for _ in range(rings):
        values = norm * (adjacency @ values)
    return values


def vertex_regions(triangles: np.ndarray, triangle_regions: np.ndarray, point_count: int) -> np.ndarray:
    """One region per vertex: the most frequent region among its triangles."""
    tri = np.asarray(triangles, dtype=np.int64)
    regions = np.asarray(triangle_regions, dtype=np.int64)
    r = int(regions.max()) + 1
    counts = np.bincount(tri.ravel() * r + np.repeat(regions, 3), minlength=point_count * r)
    return counts.reshape(point_count, r).argmax(axis=1).astype(np.int64)   # ties: the lowest region
