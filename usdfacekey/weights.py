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
from scipy.optimize import nnls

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
    # Region Gram matrices and right-hand sides from per-vertex products (sums over xyz).
    gram = np.asarray(membership @ np.einsum("anx,bnx->nab", t_off, t_off).reshape(n, k * k)).reshape(r, k, k)
    cross = np.asarray(membership @ np.einsum("enx,bnx->neb", e_off, t_off).reshape(n, n_e * k)).reshape(r, n_e, k)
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
    return np.clip(weights, 0.0, max_weight)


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
