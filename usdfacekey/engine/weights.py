"""Blend weights of training expressions, per region and expression.

The paper's definition ("auto"): in each region r, express the plain
transfer of expression E as a non-negative combination of the plain
transfers of the training expressions M, by least squares on the region's
vertex displacements:

    w_{r,E} = argmin_{w >= 0} || D^E_r - sum_M w_M D^M_r ||^2

then clipped to ``max_weight`` (unbounded weights would blow up through
the exponentials of the blend). Authored weights come as
``{region: {training shape: weight}}`` per expression.

Arrays: weights are ``(E, R, K)`` for E expressions, R regions, K training
samples; per triangle they become ``(E, m, K)`` through the region ids.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .mappings import polar_decomposition, quaternion_from_rotation, rotation_vector_from_quaternion, symmetric_log
from .mesh import triangle_adjacency
from .options import WEIGHT_BOUNDS

#: Upper bound of automatic weights.
DEFAULT_MAX_WEIGHT = 1.0


def region_vertex_membership(triangles: np.ndarray, triangle_regions: np.ndarray,
                             region_count: int, point_count: int) -> sp.csr_matrix:
    """``(R, n)`` 0/1 matrix: vertex v touches a triangle of region r."""
    rows = np.repeat(np.asarray(triangle_regions, dtype=np.int64), 3)
    cols = np.asarray(triangles, dtype=np.int64).ravel()
    member = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(region_count, point_count))
    member.data[:] = 1.0
    member.sum_duplicates()
    member.data[:] = 1.0
    return member


def nonnegative_region_weights(expression_offsets: np.ndarray, training_offsets: np.ndarray,
                               membership: sp.csr_matrix,
                               max_weight: float = DEFAULT_MAX_WEIGHT) -> np.ndarray:
    """The paper's blend ratios by non-negative least squares per region.

    Parameters
    ----------
    expression_offsets : (E, n, 3)
        Plain transfers of the expressions to weigh.
    training_offsets : (K, n, 3)
        Plain transfers of the training expressions.
    membership : (R, n) sparse
        From ``region_vertex_membership``.
    max_weight : float
        Weights are clipped to [0, max_weight].

    Returns
    -------
    (E, R, K)
    """
    e_off = np.asarray(expression_offsets, dtype=np.float64)
    t_off = np.asarray(training_offsets, dtype=np.float64)
    n_e, n = e_off.shape[:2]
    k = t_off.shape[0]
    r = membership.shape[0]
    # Region Gram matrices and right-hand sides: one matrix product per region.
    gram, cross = np.zeros((r, k, k)), np.zeros((r, n_e, k))
    for region, vertices in _region_vertices(membership):
        t = t_off[:, vertices].reshape(k, -1)
        gram[region] = t @ t.T
        cross[region] = e_off[:, vertices].reshape(n_e, -1) @ t.T
    weights = _nnls_from_gram(gram, cross)
    return np.clip(weights, 0.0, max_weight)


def _region_vertices(membership: sp.spmatrix):
    """``(region, vertex indices)`` of every region of an ``(R, n)`` 0/1 membership."""
    member = sp.csr_matrix(membership)
    for region in range(member.shape[0]):
        yield region, member.indices[member.indptr[region]:member.indptr[region + 1]]


def authored_region_weights(authored: Mapping[str, Mapping[str, float]], region_names: Sequence[str],
                            training_names: Sequence[str]) -> np.ndarray:
    """``{region: {training shape: weight}}`` -> ``(R, K)``; unnamed entries are 0.

    Raises ValueError on unknown regions or training shapes, negative or
    non-finite weights.
    """
    region_index = {name: i for i, name in enumerate(region_names)}
    training_index = {name: i for i, name in enumerate(training_names)}
    out = np.zeros((len(region_names), len(training_names)))
    for region, row in authored.items():
        if region not in region_index:
            raise ValueError(f"weights name unknown region {region!r} (regions: {', '.join(region_names)})")
        for shape, value in row.items():
            if shape not in training_index:
                raise ValueError(f"weights name {shape!r}, which is not a training shape "
                                 f"(training shapes: {', '.join(training_names)})")
            value = float(value)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"weight {value} for {region!r}/{shape!r} must be finite and >= 0")
            out[region_index[region], training_index[shape]] = value
    return out


def weights_as_mapping(weights: np.ndarray, region_names: Sequence[str],
                       training_names: Sequence[str]) -> dict:
    """``(R, K)`` -> ``{region: {training shape: weight}}`` without zero entries."""
    return {region: {shape: float(weights[r, k]) for k, shape in enumerate(training_names) if weights[r, k] != 0}
            for r, region in enumerate(region_names)}


def per_triangle(region_weights: np.ndarray, triangle_regions: np.ndarray) -> np.ndarray:
    """``(..., R, K)`` -> ``(..., m, K)``."""
    return np.asarray(region_weights)[..., np.asarray(triangle_regions, dtype=np.int64), :]


# ---------------------------------------------------------------------------
# Alternatives to the paper's weights (same (E, R, K) output), and soft regions.



def bound_weights(weights: np.ndarray, bound: str = "clip", max_weight: float = DEFAULT_MAX_WEIGHT) -> np.ndarray:
    """Bounded weights: ``"clip"`` to [0, max_weight] per entry, ``"simplex"`` also scales
    each (expression, region) row down so that its sum is at most 1."""
    w = np.clip(np.asarray(weights, dtype=np.float64), 0.0, max_weight)
    if bound == "simplex":
        total = w.sum(axis=-1, keepdims=True)
        w = np.where(total > 1.0, w / np.maximum(total, 1e-300), w)
    elif bound not in WEIGHT_BOUNDS:
        raise ValueError(f"bound must be one of {WEIGHT_BOUNDS}, got {bound!r}")
    return w


def nnls(a: np.ndarray, b: np.ndarray, max_iter: int | None = None) -> tuple:
    """``argmin_{x >= 0} ||a x - b||`` for a small dense ``a (m, n)``, ``b (m,)`` -> ``(x (n,), residual)``.

    Lawson and Hanson's active-set method (the algorithm of ``scipy.optimize.nnls``), in numpy:
    the problems here are K x K with K training shapes (a few to a few dozen), and importing
    ``scipy.optimize`` alone cost 28% of the command's start-up. Agrees with scipy's to ~1e-12
    on the sample and shared-data pairs (tests/engine/test_weights_nnls.py).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    m, n = a.shape
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    tol = 10 * np.finfo(np.float64).eps * max(m, n) * max(np.abs(a).sum(axis=0).max(initial=0.0), 1.0)
    max_iter = 3 * n if max_iter is None else max_iter
    w = a.T @ (b - a @ x)
    for _ in range(max_iter):
        if passive.all() or not np.any(w[~passive] > tol):
            break
        passive[np.argmax(np.where(passive, -np.inf, w))] = True
        while True:
            s = np.zeros(n)
            s[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if np.all(s[passive] > 0):
                break
            bad = passive & (s <= 0)
            alpha = np.min(x[bad] / (x[bad] - s[bad]))
            x = x + alpha * (s - x)
            passive &= x > tol
            x[~passive] = 0.0
        x = s
        w = a.T @ (b - a @ x)
    return x, float(np.linalg.norm(a @ x - b))


def _nnls_from_gram(gram: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """NNLS per region from Gram matrices ``(R, K, K)`` and cross terms ``(R, E, K)`` -> ``(E, R, K)``."""
    r, n_e, k = cross.shape
    weights = np.zeros((n_e, r, k))
    for region in range(r):  # small K x K problems: R * E of them
        g = gram[region]
        scale = np.trace(g) / max(k, 1)
        if scale <= 0:
            continue
        # nnls on the Cholesky factor: ||L^T w - L^-1 c||^2 = w^T G w - 2 c^T w + const.
        factor = np.linalg.cholesky(g + 1e-10 * scale * np.eye(k))
        for expr in range(n_e):
            rhs = np.linalg.solve(factor, cross[region, expr])
            weights[expr, region], _ = nnls(factor.T, rhs)
    return weights


def log_gradient_features(gradients: np.ndarray) -> np.ndarray:
    """Per-triangle features of deformation gradients in log space, ``(..., m, 6)``.

    Rotation vector (3) and the distinct entries of the symmetric log
    stretch (diagonal and sqrt(2) off-diagonals), from the polar
    decomposition; an inverted gradient gives zero features.
    """
    g = np.asarray(gradients, dtype=np.float64)
    det = np.linalg.det(g)
    ok = np.isfinite(det) & (det > 1e-8)
    g = np.where(ok[..., None, None], g, np.eye(3))
    rotation, stretch = polar_decomposition(g)
    rotvec = rotation_vector_from_quaternion(quaternion_from_rotation(rotation))
    log_u = symmetric_log(stretch)
    s2 = np.sqrt(2.0)
    feats = np.concatenate([rotvec, log_u[..., [0, 1, 2], [0, 1, 2]],
                            s2 * log_u[..., [0, 0, 1], [1, 2, 2]]], axis=-1)
    return np.where(ok[..., None], feats, 0.0)


def log_region_weights(expression_gradients: np.ndarray, training_gradients: np.ndarray,
                       triangle_regions: np.ndarray, region_count: int, areas: np.ndarray | None = None,
                       max_weight: float = DEFAULT_MAX_WEIGHT, bound: str = "clip") -> np.ndarray:
    """NNLS weights fitted in deformation-gradient log space, per region (area weighted).

    ``expression_gradients`` (E, m, 3, 3) and ``training_gradients`` (K, m, 3, 3)
    are the plain transfer's gradients; the blend works on logs, so this fit
    matches what the blend combines.
    """
    fe = log_gradient_features(expression_gradients)           # (E, m, 6)
    ft = log_gradient_features(training_gradients)             # (K, m, 6)
    m = fe.shape[1]
    a = np.ones(m) if areas is None else np.asarray(areas, dtype=np.float64)
    member = sp.csr_matrix((a, (np.asarray(triangle_regions, dtype=np.int64), np.arange(m))), shape=(region_count, m))
    k, n_e = ft.shape[0], fe.shape[0]
    gram = np.asarray(member @ np.einsum("amx,bmx->mab", ft, ft).reshape(m, k * k)).reshape(region_count, k, k)
    cross = np.asarray(member @ np.einsum("emx,bmx->meb", fe, ft).reshape(m, n_e * k)).reshape(region_count, n_e, k)
    return bound_weights(_nnls_from_gram(gram, cross), bound, max_weight)


def offset_region_weights(expression_offsets: np.ndarray, training_offsets: np.ndarray,
                          membership: sp.csr_matrix, max_weight: float = DEFAULT_MAX_WEIGHT,
                          bound: str = "clip", explained: bool = False) -> np.ndarray:
    """The paper's NNLS on displacements with a choice of bound.

    With the SOURCE character's offsets and a membership of source vertices
    this measures similarity on the source, which has every shape (no
    transfer error in the way). ``explained`` scales each region's weights by
    the fit's R^2, so an expression the training shapes do not explain gets
    little of their mappings.
    """
    w = nonnegative_region_weights(expression_offsets, training_offsets, membership, max_weight=np.inf)
    if explained:
        w = w * explained_fraction(expression_offsets, training_offsets, membership, w)[..., None]
    return bound_weights(w, bound, max_weight)


def explained_fraction(expression_offsets, training_offsets, membership, weights) -> np.ndarray:
    """R^2 of the region fits, ``(E, R)`` in [0, 1]: how much of E the training shapes explain."""
    e_off = np.asarray(expression_offsets, dtype=np.float64)
    t_off = np.asarray(training_offsets, dtype=np.float64)
    out = np.zeros(weights.shape[:2])
    n_e, k = weights.shape[0], t_off.shape[0]
    for r, idx in _region_vertices(membership):
        if not idx.size:
            continue
        expressions = e_off[:, idx].reshape(n_e, -1)
        residual = expressions - weights[:, r] @ t_off[:, idx].reshape(k, -1)
        total = np.einsum("ev,ev->e", expressions, expressions)
        resid = np.einsum("ev,ev->e", residual, residual)
        out[:, r] = np.where(total > 0, 1.0 - resid / np.maximum(total, 1e-300), 0.0)
    return np.clip(out, 0.0, 1.0)


def soft_region_weights(triangles: np.ndarray, triangle_regions: np.ndarray, region_count: int,
                        rings: int = 2) -> np.ndarray:
    """Per-triangle soft region memberships, ``(m, R)``, rows summing to 1.

    The one-hot region indicator is diffused ``rings`` times over edge
    adjacency (each step averages a triangle with its edge neighbours), so
    that weights change gradually over about ``rings`` triangles on either
    side of a border. ``rings = 0`` gives the hard partition.
    """
    regions = np.asarray(triangle_regions, dtype=np.int64)
    m = len(regions)
    w = np.zeros((m, region_count))
    w[np.arange(m), regions] = 1.0
    if rings <= 0:
        return w
    pairs = triangle_adjacency(np.asarray(triangles, dtype=np.int64))
    adj = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    adj = (adj + adj.T + sp.identity(m)).tocsr()
    norm = 1.0 / np.asarray(adj.sum(axis=1)).ravel()
    for _ in range(int(rings)):
        w = norm[:, None] * (adj @ w)
    return w / w.sum(axis=1, keepdims=True)


def per_triangle_soft(region_weights: np.ndarray, soft: np.ndarray) -> np.ndarray:
    """``(..., R, K)`` region weights through soft memberships ``(m, R)`` -> ``(..., m, K)``."""
    return soft @ np.asarray(region_weights)
