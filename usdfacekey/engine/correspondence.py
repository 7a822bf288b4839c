"""Marker-guided triangle correspondence between meshes of different topology.

Sumner & Popovic (2004), section 5:

1. a similarity fitted to the markers brings the source into the target's
   frame (``alignment``);
2. the aligned source neutral is deformed onto the target neutral by a few
   sparse least-squares solves combining smoothness (adjacent triangles
   deform alike), identity (small), hard marker constraints and a closest
   point term whose weight grows each round (``deform_to_target``);
3. target and source triangles whose deformed positions are close, with
   compatible normals, correspond (``triangle_correspondence``): a sparse
   ``(m_t, m_s)`` matrix of weights that ``transfer.gradients_on_target``
   consumes. Across the source's outer border the rows fade to the identity
   over a distance band so that no crease appears there; beyond its holes
   (open mouth, open eyes) they stay empty;
4. a vertex map (closest points on the deformed source) carries source
   offsets to target vertices, to fix each transferred shape's translation
   (``Correspondence.transfer_anchors``) and, beyond the paper, to keep the
   target parts the source lacks (MakeHuman's mouth bag and eye sockets,
   back of the head) still (``Correspondence.fade_uncovered``): a gradient
   solve alone lets them follow their border like a rigid cul-de-sac.

The source is brought into the target frame by the similarity
``x -> s R x + t``: points transform as that, offsets as ``s R d`` and
deformation gradients as ``R S R^T`` (``Correspondence.source_to_target_*``).

Typical use::

    corr = compute_correspondence(src_points, src_tris, tgt_points, tgt_tris,
                                  Markers(source_indices, target_indices, names))
    grads = corr.source_to_target_gradients(source_gradients)    # (k, m_t, 3, 3)
    carried = corr.source_to_target_offsets(source_offsets)      # (k, n_t, 3)
    solver = TransferSolver(tgt_points, tgt_tris)
    offsets = solver.solve(grads, reference_offsets=carried,
                           anchor_weights=corr.transfer_anchors(carried, solver.resting_vertices(grads)))
    offsets = corr.fade_uncovered(offsets)

Everything here is array-in / array-out and never imports pxr. Lengths given
as parameters are in units of the target's mean edge length, so the same
settings hold whatever the meshes' units.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .alignment import Similarity, fit_similarity
from .gradients import triangle_frames
from .mesh import (
    degenerate_triangles,
    mean_edge_length,
    triangle_adjacency,
    triangle_centroids,
    triangle_cross,
    triangle_normals,
)
from .spd import factor_spd
from .transfer import gradients_on_target

#: Fewest markers accepted. A similarity has 7 degrees of freedom and three
#: non-collinear pairs fix it, but three points are always coplanar, so a
#: mirror image through their plane fits them exactly as well: a reflection
#: (left/right swapped markers) can only be detected from 4 non-coplanar ones.
MIN_MARKERS = 4


class CorrespondenceError(ValueError):
    """Markers or meshes from which no correspondence can be computed."""


# --------------------------------------------------------------------------- markers

@dataclass(frozen=True)
class Markers:
    """Pairs of landmark vertices.

    Attributes
    ----------
    source_indices : (p,) int64
        Vertex indices into the source mesh.
    target_indices : (p,) int64
        Vertex indices into the target mesh.
    names : tuple of str, length p
    """

    source_indices: np.ndarray
    target_indices: np.ndarray
    names: tuple = ()

    def __post_init__(self):
        src = np.asarray(self.source_indices, dtype=np.int64).ravel()
        dst = np.asarray(self.target_indices, dtype=np.int64).ravel()
        if src.shape != dst.shape:
            raise CorrespondenceError(f"{src.size} source marker indices but {dst.size} target ones")
        names = tuple(str(n) for n in self.names) if len(self.names) else \
            tuple(f"marker{i}" for i in range(src.size))
        if len(names) != src.size:
            raise CorrespondenceError(f"{len(names)} marker names for {src.size} markers")
        object.__setattr__(self, "source_indices", src)
        object.__setattr__(self, "target_indices", dst)
        object.__setattr__(self, "names", names)

    def __len__(self) -> int:
        return int(self.source_indices.size)

    def validate(self, source_points: np.ndarray, target_points: np.ndarray,
                 min_count: int = MIN_MARKERS) -> Similarity:
        """Check the markers against both meshes and return their similarity fit.

        Raises
        ------
        CorrespondenceError
            Too few markers, an index out of range, a vertex used twice on
            one side, coplanar markers, or markers whose best fit is a
            reflection (e.g. left and right swapped on one side).
        """
        if len(self) < min_count:
            raise CorrespondenceError(f"too few markers: {len(self)}, at least {min_count} are needed "
                                      "(4 non-coplanar ones to tell a reflection from a rotation)")
        for side, idx, count in (("source", self.source_indices, len(source_points)),
                                 ("target", self.target_indices, len(target_points))):
            bad = np.flatnonzero((idx < 0) | (idx >= count))
            if bad.size:
                i = int(bad[0])
                raise CorrespondenceError(f"marker {self.names[i]!r}: {side} index {int(idx[i])} out of "
                                          f"range [0, {count})")
            values, first, counts = np.unique(idx, return_index=True, return_counts=True)
            if (counts > 1).any():
                v = int(values[counts > 1][0])
                users = [self.names[i] for i in np.flatnonzero(idx == v)]
                raise CorrespondenceError(f"duplicated {side} marker index {v} (markers {', '.join(users)})")
        src = np.asarray(source_points, dtype=np.float64)[self.source_indices]
        dst = np.asarray(target_points, dtype=np.float64)[self.target_indices]
        for side, pts in (("source", src), ("target", dst)):
            sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
            if sv[2] <= 1e-6 * sv[0]:
                raise CorrespondenceError(f"the {side} markers are (nearly) coplanar: a rotation cannot be "
                                          "told from a reflection")
        sim = fit_similarity(src, dst)
        if sim.reflected:
            raise CorrespondenceError("the markers' best similarity fit is a reflection (det < 0): the "
                                      "marker sets look mirrored, e.g. left and right swapped on one side")
        return sim


# --------------------------------------------------------------------------- closest points

def closest_points_on_triangles(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest point of each query on its triangle (Ericson, Real-Time Collision Detection 5.1.5).

    Parameters
    ----------
    points, a, b, c : (q, 3) float
        Query points and the corners of one triangle per query.

    Returns
    -------
    closest : (q, 3) float
    barycentric : (q, 3) float
        Weights of a, b, c (non-negative, summing to 1).
    """
    ab, ac = b - a, c - a
    dot = lambda u, v: np.einsum("qi,qi->q", u, v)
    ap, bp, cp = points - a, points - b, points - c
    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 1 / 3)
        w = np.where(denom != 0, vc / denom, 1 / 3)
        bary = np.stack([1 - v - w, v, w], axis=1)
        # Ericson tests the regions in the order A, B, AB, C, AC, BC, interior and returns at
        # the first hit; applying the overrides in reverse order makes the first hit win.
        e = (d4 - d3) + (d5 - d6)
        t = np.where(e != 0, (d4 - d3) / e, 0.0)
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        bary[m] = np.stack([np.zeros(m.sum()), 1 - t[m], t[m]], axis=1)
        e = d2 - d6
        t = np.where(e != 0, d2 / e, 0.0)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        bary[m] = np.stack([1 - t[m], np.zeros(m.sum()), t[m]], axis=1)
        m = (d6 >= 0) & (d5 <= d6)
        bary[m] = (0.0, 0.0, 1.0)
        e = d1 - d3
        t = np.where(e != 0, d1 / e, 0.0)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        bary[m] = np.stack([1 - t[m], t[m], np.zeros(m.sum())], axis=1)
        m = (d3 >= 0) & (d4 <= d3)
        bary[m] = (0.0, 1.0, 0.0)
        m = (d1 <= 0) & (d2 <= 0)
        bary[m] = (1.0, 0.0, 0.0)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


class SurfaceQuery:
    """Closest points on a triangle surface, with a normal test and a distance cap.

    Candidates are the ``k`` triangles with the nearest centroids (cKDTree);
    the query is projected onto each and the nearest compatible projection
    is kept. All vectorized over queries.

    Parameters
    ----------
    points : (n, 3) float
    triangles : (m, 3) int
    k : int
        Candidate triangles per query.
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray, k: int = 12):
        self.points = np.asarray(points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.normals = triangle_normals(self.points, self.triangles)
        self.k = int(min(k, len(self.triangles)))
        self._tree = cKDTree(triangle_centroids(self.points, self.triangles))

    def query(self, queries: np.ndarray, query_normals: np.ndarray | None = None,
              max_distance: float = np.inf, min_cos: float = 0.0):
        """Nearest compatible surface point of each query.

        Parameters
        ----------
        queries : (q, 3) float
        query_normals : (q, 3) float, optional
            Unit normals; a triangle is compatible when
            ``dot(normal, triangle normal) > min_cos`` (0: angle < 90 degrees).
        max_distance : float
            Pairs farther apart are rejected.

        Returns
        -------
        triangle : (q,) int64
            -1 where no compatible triangle lies within ``max_distance``.
        barycentric : (q, 3) float
        closest : (q, 3) float
        distance : (q,) float
            inf where rejected.
        """
        queries = np.asarray(queries, dtype=np.float64)
        q, k = len(queries), self.k
        _, cand = self._tree.query(queries, k=k)
        cand = cand.reshape(q, k)
        flat = cand.ravel()
        rep = np.repeat(queries, k, axis=0)
        corners = self.points[self.triangles[flat]]                     # (q*k, 3, 3)
        closest, bary = closest_points_on_triangles(rep, corners[:, 0], corners[:, 1], corners[:, 2])
        dist = np.linalg.norm(closest - rep, axis=1).reshape(q, k)
        ok = dist <= max_distance
        if query_normals is not None:
            cos = np.einsum("qki,qi->qk", self.normals[cand], np.asarray(query_normals, dtype=np.float64))
            ok &= cos > min_cos
        dist = np.where(ok, dist, np.inf)
        best = np.argmin(dist, axis=1)
        rows = np.arange(q)
        pick = rows * k + best
        found = np.isfinite(dist[rows, best])
        tri = np.where(found, cand[rows, best], -1)
        return tri, bary[pick], closest[pick], dist[rows, best]


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, ``(n, 3)`` (zero for isolated vertices)."""
    cross = triangle_cross(points, triangles)
    acc = np.zeros_like(points)
    for corner in range(3):   # three scatter-adds, not a loop over triangles
        np.add.at(acc, triangles[:, corner], cross)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


# --------------------------------------------------------------------------- deformation

@dataclass(frozen=True)
class CorrespondenceParams:
    """Settings of the correspondence; lengths in target mean edge lengths.

    Attributes
    ----------
    smoothness_weight, identity_weight : float
        Sumner's w_s and w_i (he uses 1 and 0.001; the identity term only
        keeps the system well posed, and 1e-4 lets the smooth fit bend a
        little more freely: 0.869 vs 0.872 mm RMS on ICT -> MakeHuman).
    closest_weights : tuple of float
        w_c per round of closest-point fitting (after a first, markers-only
        solve); each round recomputes the closest points
        ``updates_per_round`` times. Sumner ramps w_c from 1 to 5000 in his
        units; with lengths in target edge lengths a ramp from 0.3 to 300
        already lands the source within ~0.05 mm of the target and, being
        less forceful, distorts it less: on ICT -> MakeHuman it transfers
        better (0.872 vs 0.881 mm RMS) than 1 -> 5000.
    fit_max_distance : tuple of float
        Distance cap of closest-point pairs per round (holes and parts that
        only one mesh has must not pull the fit).
    fit_min_cos : float
        Normal compatibility of closest-point pairs (0 = angle below 90 degrees).
    match_max_distance : float
        Distance cap of triangle / vertex correspondences (0.5 edge: tight,
        the fit lands within ~1% of an edge; looser caps reach into the
        mouth bag and transfer worse).
    match_min_cos : float
    fade_band : float
        Width of the band beyond the covered region, across the source's
        outer border only, over which the nearest covered triangle's row is
        carried while fading (C1) to the identity.
    rim_rings : int
        Source triangles within this many vertex rings of a hole's rim
        (not the outer border) take no part in the matching.
    vertex_fade_band : float
        Geodesic width over which ``Correspondence.vertex_fade`` falls from 1
        (covered vertices) to 0, so that target parts the source lacks
        (mouth interior, eye sockets, back of the head) keep still.
    candidates : int
        Candidate triangles per closest-point query.
    robust_markers : bool
        Drop markers beyond 3x the median residual from the similarity fit.
    """

    smoothness_weight: float = 1.0
    identity_weight: float = 0.0001
    closest_weights: tuple = (0.3, 3.0, 30.0, 300.0)
    updates_per_round: int = 2
    fit_max_distance: tuple = (3.0, 2.5, 2.0, 1.5)
    fit_min_cos: float = 0.0
    match_max_distance: float = 0.5
    match_min_cos: float = 0.0
    fade_band: float = 3.0
    rim_rings: int = 0
    vertex_fade_band: float = 6.0
    candidates: int = 12
    robust_markers: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def _frame_operator(points: np.ndarray, triangles: np.ndarray, degenerate: np.ndarray) -> sp.csr_matrix:
    """Gradient with Sumner's 4th vertex as unknown, sparse ``(3m, n + m)``.

    With ``X = [v1 v2 v3 v4]`` (3x4) of a deformed triangle, its gradient is
    ``Q = X W`` where ``W = [[-1,-1,-1],[1,0,0],[0,1,0],[0,0,1]] V^-1`` (4x3)
    from the rest frame V. Row ``3t + c`` holds column c of W over the four
    unknowns, so each coordinate d solves ``x_d^T W = Q[d, :]`` with the same
    matrix. Degenerate triangles get zero rows.
    """
    n, m = len(points), len(triangles)
    frames = triangle_frames(points, triangles)
    frames[degenerate] = np.eye(3)
    inv = np.linalg.inv(frames)                                    # (m, 3, 3)
    select = np.array([[-1.0, -1.0, -1.0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    w = np.einsum("uk,mkc->muc", select, inv)                      # (m, 4, 3)
    w[degenerate] = 0.0
    unknowns = np.concatenate([triangles, n + np.arange(m)[:, None]], axis=1)   # (m, 4)
    rows = np.broadcast_to(3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :], (m, 4, 3))
    cols = np.broadcast_to(unknowns[:, :, None], (m, 4, 3))
    return sp.csr_matrix((w.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * m, n + m))


def fourth_vertices(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Sumner's v4 = v1 + n / sqrt(|n|) per triangle, ``(m, 3)``."""
    return points[triangles[:, 0]] + triangle_frames(points, triangles)[:, :, 2]


def deform_to_target(source_points: np.ndarray, source_triangles: np.ndarray,
                     target_points: np.ndarray, target_triangles: np.ndarray,
                     source_markers: np.ndarray, target_markers: np.ndarray,
                     params: CorrespondenceParams = CorrespondenceParams(),
                     target_query: SurfaceQuery | None = None, return_history: bool = False):
    """Deform the (aligned) source neutral onto the target surface (Sumner section 5).

    Minimises, over source vertices and the fourth vertex of every source
    triangle,

        w_s sum_adjacent ||Q_i - Q_j||^2 + w_i sum_i ||Q_i - I||^2
            + w_c sum_v ||x_v - c_v||^2

    with the marker vertices fixed at their target positions, where c_v is
    the closest compatible point of vertex v on the target surface. Each
    round recomputes c_v from the current result and raises w_c. Distances
    are measured in target mean edge lengths so the weights are unit-free.

    Parameters
    ----------
    source_points : (n_s, 3) float
        Source neutral already in the target frame (apply the similarity).
    source_triangles : (m_s, 3) int
    target_points : (n_t, 3) float
    target_triangles : (m_t, 3) int
    source_markers, target_markers : (p,) int
        Marker vertex indices.

    Returns
    -------
    deformed : (n_s, 3) float
        Source vertices on (or near) the target surface.
    history : list of dict, when ``return_history``
        Per round: w_c, number of closest-point pairs, mean distance.
    """
    src = np.asarray(source_points, dtype=np.float64)
    tris = np.asarray(source_triangles, dtype=np.int64)
    tgt = np.asarray(target_points, dtype=np.float64)
    ttris = np.asarray(target_triangles, dtype=np.int64)
    smk, tmk = np.asarray(source_markers, dtype=np.int64), np.asarray(target_markers, dtype=np.int64)
    n, m = len(src), len(tris)
    # Work in units of the target mean edge length, centred, for conditioning and unit-free weights.
    h = mean_edge_length(tgt, ttris)
    origin = tgt.mean(axis=0)
    s0, t0 = (src - origin) / h, (tgt - origin) / h
    query = SurfaceQuery(t0, ttris, params.candidates) if target_query is None else target_query

    degenerate = degenerate_triangles(s0, tris)
    grad = _frame_operator(s0, tris, degenerate)                 # (3m, n+m)
    adj = triangle_adjacency(tris)
    adj = adj[~(degenerate[adj[:, 0]] | degenerate[adj[:, 1]])]
    p = len(adj)
    # Difference of the two triangles' gradient rows, per column c.
    r = np.arange(3 * p)
    pair = np.repeat(np.arange(p), 3)
    comp = np.tile(np.arange(3), p)
    diff = sp.csr_matrix((np.concatenate([np.ones(3 * p), -np.ones(3 * p)]),
                          (np.concatenate([r, r]), np.concatenate([3 * adj[pair, 0] + comp,
                                                                    3 * adj[pair, 1] + comp]))),
                         shape=(3 * p, 3 * m))
    smooth = diff @ grad
    base = (params.smoothness_weight * (smooth.T @ smooth)
            + params.identity_weight * (grad.T @ grad)).tocsr()
    # Identity right-hand side: coordinate d wants Q[d, c] = delta(d, c) on row 3t + c.
    ident_rhs = np.zeros((3 * m, 3))
    for d in range(3):
        ident_rhs[d::3, d] = 1.0
    ident_rhs[np.repeat(degenerate, 3)] = 0.0
    base_rhs = params.identity_weight * (grad.T @ ident_rhs)     # (n+m, 3)

    total = n + m
    fixed = smk
    free = np.setdiff1d(np.arange(total), fixed)
    x = np.concatenate([s0, fourth_vertices(s0, tris)])
    x[fixed] = t0[tmk]
    base_ff = base[free][:, free]
    base_fc = base[free][:, fixed]
    is_marker = np.zeros(n, dtype=bool)
    is_marker[smk] = True

    def solve(wc, cp_vertices, cp_points):
        diag = np.zeros(total)
        rhs = base_rhs.copy()
        diag[cp_vertices] = wc
        rhs[cp_vertices] += wc * cp_points
        k = (base_ff + sp.diags(diag[free])).tocsc()
        b = rhs[free] - base_fc @ x[fixed]
        lu = factor_spd(k)   # symmetric positive definite
        out = x.copy()
        out[free] = lu.solve(np.ascontiguousarray(b))
        return out

    history = []
    x = solve(0.0, np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    for rnd, wc in enumerate(params.closest_weights):
        cap = params.fit_max_distance[min(rnd, len(params.fit_max_distance) - 1)]
        for _ in range(max(1, params.updates_per_round)):
            v = x[:n]
            tri, _, closest, dist = query.query(v, vertex_normals(v, tris), cap, params.fit_min_cos)
            use = (tri >= 0) & ~is_marker
            x = solve(wc, np.flatnonzero(use), closest[use])
            history.append({"w_c": float(wc), "pairs": int(use.sum()),
                            "mean_distance": float(dist[use].mean() * h) if use.any() else float("nan")})
    deformed = x[:n] * h + origin
    return (deformed, history) if return_history else deformed


# --------------------------------------------------------------------------- correspondence

def boundary_loops(triangles: np.ndarray, point_count: int):
    """Boundary vertices grouped by loop (connected boundary component).

    Returns
    -------
    vertices : (b,) int64
        Vertices on a boundary edge (an edge of exactly one triangle).
    loop : (b,) int64
        Loop label of each, 0 = the longest loop (a face mesh's outer border);
        the others are holes (open eyes, mouth).
    """
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    key, count = np.unique(e, axis=0, return_counts=True)
    edges = key[count == 1]
    if len(edges) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    vertices = np.unique(edges)
    local = np.searchsorted(vertices, edges)
    b = len(vertices)
    g = sp.coo_matrix((np.ones(len(edges)), (local[:, 0], local[:, 1])), shape=(b, b))
    _, labels = connected_components(g, directed=False)
    sizes = np.bincount(labels)
    order = np.argsort(-sizes, kind="stable")              # longest first
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices, rank[labels].astype(np.int64)


def _smooth_fade(u: np.ndarray) -> np.ndarray:
    """1 at u <= 0 falling to 0 at u >= 1 with zero slope at both ends (C1)."""
    u = np.clip(u, 0.0, 1.0)
    return 1.0 - u * u * (3.0 - 2.0 * u)


def _triangle_graph(points: np.ndarray, triangles: np.ndarray) -> sp.csr_matrix:
    """Edge-adjacent triangles weighted by centroid distance, symmetric ``(m, m)``."""
    adj = triangle_adjacency(triangles)
    cen = triangle_centroids(points, triangles)
    w = np.linalg.norm(cen[adj[:, 0]] - cen[adj[:, 1]], axis=1) + 1e-12
    m = len(triangles)
    g = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([adj[:, 0], adj[:, 1]]),
                                                np.concatenate([adj[:, 1], adj[:, 0]]))), shape=(m, m))
    return g.tocsr()


def triangle_correspondence(deformed_source: np.ndarray, source_triangles: np.ndarray,
                            target_points: np.ndarray, target_triangles: np.ndarray,
                            params: CorrespondenceParams = CorrespondenceParams()):
    """Triangle and vertex correspondence between the deformed source and the target.

    Pairs (target triangle, source triangle) are collected in both
    directions (Sumner): the source triangle under each target triangle's
    centroid, and the target triangle under each source triangle's centroid
    (closest surface points, normals within 90 degrees, distance below
    ``match_max_distance``). Rows are normalised to sum 1 on the covered
    triangles. Uncovered target triangles within ``fade_band`` (geodesic,
    over the target's triangle graph) of the covered region take the row of
    their nearest covered triangle scaled by a smooth fall-off from 1 to 0,
    so the gradients blend into the identity without a crease; farther ones
    have empty rows (identity gradient).

    Parameters
    ----------
    deformed_source : (n_s, 3) float
        Output of ``deform_to_target``.
    source_triangles : (m_s, 3) int
    target_points : (n_t, 3) float
    target_triangles : (m_t, 3) int

    Returns
    -------
    triangles : csr_matrix (m_t, m_s)
        Non-negative weights, rows summing to at most 1.
    vertices : csr_matrix (n_t, n_s)
        Barycentric weights of each target vertex's closest compatible point
        on the deformed source; empty rows for uncovered vertices.
    covered : (m_t,) bool
        Target triangles with a counterpart of their own (before the fade).
    """
    ds = np.asarray(deformed_source, dtype=np.float64)
    stris = np.asarray(source_triangles, dtype=np.int64)
    tp = np.asarray(target_points, dtype=np.float64)
    ttris = np.asarray(target_triangles, dtype=np.int64)
    m_t, m_s, n_t, n_s = len(ttris), len(stris), len(tp), len(ds)
    h = mean_edge_length(tp, ttris)
    cap = params.match_max_distance * h
    src_q = SurfaceQuery(ds, stris, params.candidates)
    tgt_q = SurfaceQuery(tp, ttris, params.candidates)
    t_cen, t_nrm = triangle_centroids(tp, ttris), triangle_normals(tp, ttris)
    s_cen, s_nrm = triangle_centroids(ds, stris), triangle_normals(ds, stris)

    # Target -> source and source -> target, by closest points on the other surface.
    s_of_t, _, _, _ = src_q.query(t_cen, t_nrm, cap, params.match_min_cos)
    t_of_s, _, _, _ = tgt_q.query(s_cen, s_nrm, cap, params.match_min_cos)
    bverts, loop = boundary_loops(stris, n_s)
    if params.rim_rings > 0 and len(bverts) and loop.max() > 0:
        near_rim = np.zeros(n_s, dtype=bool)
        near_rim[bverts[loop > 0]] = True
        incidence = sp.csr_matrix((np.ones(3 * m_s), (stris.ravel(), np.repeat(np.arange(m_s), 3))),
                                  shape=(n_s, m_s))
        for _ in range(params.rim_rings - 1):
            near_rim |= np.asarray(incidence @ (incidence.T @ near_rim.astype(float))).ravel() > 0
        rim_tri = near_rim[stris].any(axis=1)
        s_of_t = np.where((s_of_t >= 0) & rim_tri[np.maximum(s_of_t, 0)], -1, s_of_t)
        t_of_s = np.where(rim_tri, -1, t_of_s)
    a = np.flatnonzero(s_of_t >= 0)
    b = np.flatnonzero(t_of_s >= 0)
    rows = np.concatenate([a, t_of_s[b]])
    cols = np.concatenate([s_of_t[a], b])
    pairs = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(m_t, m_s))
    pairs.data[:] = 1.0                       # a pair found both ways counts once
    row_sum = np.asarray(pairs.sum(axis=1)).ravel()
    covered = row_sum > 0
    weights = sp.diags(np.divide(1.0, row_sum, out=np.zeros(m_t), where=covered)) @ pairs

    # Fade only across the source's outer border: beyond a hole (open mouth, open eyes) lie parts
    # the source lacks (mouth bag, sockets) and carrying the rim's strongly stretched gradients
    # into them distorts them; there the rows stay empty (and ``vertex_fade`` keeps them still).
    allowed = None
    if len(bverts) and loop.max() > 0:
        _, nearest = cKDTree(ds[bverts]).query(t_cen)
        allowed = loop[nearest] == 0
    weights = fade_beyond_footprint(weights, covered, tp, ttris, params.fade_band * h, allowed)

    # Vertex map: target vertex -> closest compatible point on the deformed source.
    tri, bary, _, _ = src_q.query(tp, vertex_normals(tp, ttris), cap, params.match_min_cos)
    has = np.flatnonzero(tri >= 0)
    vmap = sp.csr_matrix((bary[has].ravel(), (np.repeat(has, 3), stris[tri[has]].ravel())),
                         shape=(n_t, n_s))
    return weights.tocsr(), vmap, covered


def fade_beyond_footprint(weights: sp.csr_matrix, covered: np.ndarray, target_points: np.ndarray,
                          target_triangles: np.ndarray, band: float,
                          allowed: np.ndarray | None = None) -> sp.csr_matrix:
    """Carry the nearest covered row beyond the footprint, fading to the identity.

    Parameters
    ----------
    weights : csr_matrix (m_t, m_s)
        Rows of covered triangles (summing to 1); other rows empty.
    covered : (m_t,) bool
    band : float
        Geodesic width (target units, along the triangle graph) over which
        the carried row's scale falls smoothly (C1) from 1 to 0.
    allowed : (m_t,) bool, optional
        Uncovered triangles that may receive a carried row (default: all).

    Returns
    -------
    csr_matrix (m_t, m_s)
        Rows sum to at most 1; covered rows unchanged.
    """
    m_t = len(target_triangles)
    if band <= 0 or not covered.any() or covered.all():
        return weights
    dist, _, nearest = dijkstra(_triangle_graph(target_points, target_triangles), directed=False,
                                indices=np.flatnonzero(covered), limit=band,
                                min_only=True, return_predecessors=True)
    ext = ~covered & np.isfinite(dist) & (nearest >= 0)
    if allowed is not None:
        ext &= allowed
    ext = np.flatnonzero(ext)
    source_row = np.arange(m_t)
    source_row[ext] = nearest[ext]
    scale = covered.astype(np.float64)
    scale[ext] = _smooth_fade(dist[ext] / band)
    out = (sp.diags(scale) @ weights[source_row]).tocsr()
    out.eliminate_zeros()
    return out


def vertex_fade(covered_vertices: np.ndarray, target_points: np.ndarray, target_triangles: np.ndarray,
                band: float) -> np.ndarray:
    """Per-vertex factor ``(n_t,)``: 1 on covered vertices, falling smoothly (C1) to 0.

    The distance is geodesic along the target's edges from the nearest
    covered vertex; ``band`` is in target units (0: a step).
    """
    covered = np.asarray(covered_vertices, dtype=bool)
    if band <= 0 or covered.all() or not covered.any():
        return covered.astype(np.float64)
    p = np.asarray(target_points, dtype=np.float64)
    t = np.asarray(target_triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    length = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1) + 1e-12
    graph = _min_edge_graph(e, length, len(p))
    dist = dijkstra(graph, directed=False, indices=np.flatnonzero(covered), limit=band, min_only=True)
    return _smooth_fade(dist / band)


def _min_edge_graph(edges: np.ndarray, length: np.ndarray, n: int) -> sp.csr_matrix:
    """Symmetric vertex graph with one entry per undirected edge."""
    key = np.sort(edges, axis=1)
    key, first = np.unique(key, axis=0, return_index=True)
    w = length[first]
    return sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([key[:, 0], key[:, 1]]),
                                                   np.concatenate([key[:, 1], key[:, 0]]))), shape=(n, n)).tocsr()


# --------------------------------------------------------------------------- result

def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, str):
            a = a.encode()
            h.update(b"s" + len(a).to_bytes(8, "little") + a)
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def content_key(source_points, source_triangles, target_points, target_triangles,
                markers: Markers, params: CorrespondenceParams = CorrespondenceParams()) -> str:
    """SHA-256 of everything a correspondence depends on (for caching).

    Points are hashed as float64, triangles as int64, so equal inputs of
    different dtypes give the same key.
    """
    return _digest(np.asarray(source_points, np.float64), np.asarray(source_triangles, np.int64),
                   np.asarray(target_points, np.float64), np.asarray(target_triangles, np.int64),
                   markers.source_indices, markers.target_indices, "\0".join(markers.names),
                   params.to_json(), "usdfacekey.correspondence/1")


def _csr_to_arrays(prefix: str, mat: sp.csr_matrix) -> dict:
    mat = sp.csr_matrix(mat)
    return {f"{prefix}_data": mat.data, f"{prefix}_indices": mat.indices.astype(np.int64),
            f"{prefix}_indptr": mat.indptr.astype(np.int64), f"{prefix}_shape": np.array(mat.shape, np.int64)}


def _csr_from_arrays(prefix: str, arrays: dict) -> sp.csr_matrix:
    return sp.csr_matrix((arrays[f"{prefix}_data"], arrays[f"{prefix}_indices"], arrays[f"{prefix}_indptr"]),
                         shape=tuple(int(v) for v in arrays[f"{prefix}_shape"]))


@dataclass
class Correspondence:
    """A source-to-target correspondence and how good it is.

    Attributes
    ----------
    similarity : Similarity
        Source frame -> target frame.
    deformed_source : (n_s, 3) float
        Source neutral deformed onto the target surface (target frame).
    triangles : csr_matrix (m_t, m_s)
        For ``transfer.gradients_on_target`` (rows sum to <= 1).
    vertices : csr_matrix (n_t, n_s)
        Barycentric map of target vertices onto the deformed source.
    covered_triangles : (m_t,) bool
    covered_vertices : (n_t,) bool
    vertex_fade : (n_t,) float
        1 on covered vertices, falling smoothly to 0 within
        ``vertex_fade_band`` of them (see ``fade_uncovered``).
    stats : dict
        ``coverage`` (fraction of target triangles with a counterpart),
        ``vertex_coverage``, ``fit_mean`` / ``fit_p95`` (distance of the
        deformed source vertices to the target surface, target units, over
        vertices within the match distance), ``fit_fraction`` (share of
        source vertices within it), ``marker_rms`` (similarity residual),
        ``seconds``.
    key : str
        ``content_key`` of the inputs ('' if unknown).
    """

    similarity: Similarity
    deformed_source: np.ndarray
    triangles: sp.csr_matrix
    vertices: sp.csr_matrix
    covered_triangles: np.ndarray
    covered_vertices: np.ndarray
    vertex_fade: np.ndarray
    stats: dict = field(default_factory=dict)
    key: str = ""

    def source_to_target_gradients(self, gradients: np.ndarray) -> np.ndarray:
        """Source deformation gradients ``(k, m_s, 3, 3)`` as target gradients ``(k, m_t, 3, 3)``.

        Conjugates by the rotation (``R S R^T``; scale and translation
        cancel) and carries them through ``triangles`` (identity where a row
        sums to less than 1).
        """
        return gradients_on_target(self.triangles, self.similarity.apply_gradients(gradients))

    def source_to_target_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """Source offsets ``(k, n_s, 3)`` (source units) at the target vertices ``(k, n_t, 3)``.

        Each offset becomes ``s R d`` (target units and frame) and is
        interpolated at the target vertex's closest point on the deformed
        source; uncovered vertices get zero. Use it to fix the translation
        of a transfer: ``solver.solve(grads, reference_offsets=carried,
        anchor_weights=covered_vertices)``.
        """
        d = self.similarity.apply_offsets(np.asarray(offsets, dtype=np.float64))
        single = d.ndim == 2
        if single:
            d = d[None]
        k, n_s, _ = d.shape
        out = np.asarray(self.vertices @ d.transpose(1, 0, 2).reshape(n_s, 3 * k))
        out = out.reshape(-1, k, 3).transpose(1, 0, 2)
        return out[0] if single else out

    def transfer_anchors(self, carried_offsets: np.ndarray, resting: np.ndarray | None = None,
                         static_fraction: float = 0.02) -> np.ndarray:
        """Anchor weights ``(k, n_t)`` for ``TransferSolver.solve`` (translation fix).

        Covered target vertices whose carried source offset is at most
        ``static_fraction`` of that shape's largest carried offset (the parts
        the source keeps still), together with ``resting`` (e.g.
        ``solver.resting_vertices(target_gradients)``). Pinning the
        translation where the source does not move keeps those parts at
        rest in the target, instead of matching the mean motion of the
        whole covered region.

        Parameters
        ----------
        carried_offsets : (k, n_t, 3)
            From ``source_to_target_offsets``.
        resting : (k, n_t) bool, optional
        """
        c = np.asarray(carried_offsets, dtype=np.float64)
        length = np.linalg.norm(c, axis=-1)
        limit = static_fraction * length.max(axis=-1, keepdims=True)
        weights = (self.covered_vertices & (length <= limit)).astype(np.float64)
        if resting is not None:
            weights = np.maximum(weights, np.asarray(resting, dtype=np.float64))
        return weights

    def fade_uncovered(self, offsets: np.ndarray) -> np.ndarray:
        """Target offsets ``(k, n_t, 3)`` times ``vertex_fade``.

        A gradient solve cannot hold still the target parts the source lacks
        (the mouth bag, eye sockets): with identity gradients they follow
        their border like a rigid cul-de-sac. Scaling a solved shape's
        offsets by ``vertex_fade`` keeps them at rest, blending smoothly
        (C1) from the covered border.
        """
        return np.asarray(offsets, dtype=np.float64) * self.vertex_fade[:, None]

    def to_arrays(self) -> dict:
        """Plain ``{name: numpy array}`` (e.g. for ``np.savez``); inverse of ``from_arrays``."""
        sim = self.similarity
        out = {"similarity_scale": np.array(sim.scale), "similarity_rotation": sim.rotation,
               "similarity_translation": sim.translation, "similarity_reflected": np.array(sim.reflected),
               "deformed_source": self.deformed_source, "covered_triangles": self.covered_triangles,
               "covered_vertices": self.covered_vertices, "vertex_fade": self.vertex_fade,
               "stats_json": np.array(json.dumps(self.stats, sort_keys=True)), "key": np.array(self.key)}
        out.update(_csr_to_arrays("triangles", self.triangles))
        out.update(_csr_to_arrays("vertices", self.vertices))
        return out

    @classmethod
    def from_arrays(cls, arrays: dict) -> "Correspondence":
        sim = Similarity(float(arrays["similarity_scale"]), np.asarray(arrays["similarity_rotation"]),
                         np.asarray(arrays["similarity_translation"]), bool(arrays["similarity_reflected"]))
        return cls(sim, np.asarray(arrays["deformed_source"]), _csr_from_arrays("triangles", arrays),
                   _csr_from_arrays("vertices", arrays), np.asarray(arrays["covered_triangles"], bool),
                   np.asarray(arrays["covered_vertices"], bool), np.asarray(arrays["vertex_fade"], float),
                   json.loads(str(arrays["stats_json"])),
                   str(arrays["key"]))


def compute_correspondence(source_points: np.ndarray, source_triangles: np.ndarray,
                           target_points: np.ndarray, target_triangles: np.ndarray,
                           markers: Markers,
                           params: CorrespondenceParams = CorrespondenceParams()) -> Correspondence:
    """Markers -> similarity -> deformed source -> triangle and vertex correspondence.

    Parameters
    ----------
    source_points : (n_s, 3) float
        Source neutral, in its own frame and units.
    source_triangles : (m_s, 3) int
    target_points : (n_t, 3) float
    target_triangles : (m_t, 3) int
    markers : Markers

    Raises
    ------
    CorrespondenceError
        Bad markers (see ``Markers.validate``).
    """
    start = time.perf_counter()
    src = np.asarray(source_points, dtype=np.float64)
    tgt = np.asarray(target_points, dtype=np.float64)
    stris = np.asarray(source_triangles, dtype=np.int64)
    ttris = np.asarray(target_triangles, dtype=np.int64)
    sim = markers.validate(src, tgt)
    inliers = np.ones(len(markers), dtype=bool)
    if params.robust_markers:
        sim, inliers = fit_similarity(src[markers.source_indices], tgt[markers.target_indices],
                                      robust=True, return_inliers=True)
    aligned = sim.apply(src)
    residual = np.linalg.norm(aligned[markers.source_indices] - tgt[markers.target_indices], axis=1)
    deformed = deform_to_target(aligned, stris, tgt, ttris, markers.source_indices[inliers],
                                markers.target_indices[inliers], params)
    tri_map, vmap, covered = triangle_correspondence(deformed, stris, tgt, ttris, params)
    covered_vertices = np.asarray(vmap.sum(axis=1)).ravel() > 0
    # Fit quality: distance of the deformed source to the target surface.
    h = mean_edge_length(tgt, ttris)
    _, _, _, dist = SurfaceQuery(tgt, ttris, params.candidates).query(deformed, max_distance=np.inf)
    near = dist <= params.match_max_distance * h
    stats = {"coverage": float(covered.mean()), "vertex_coverage": float(covered_vertices.mean()),
             "fit_mean": float(dist[near].mean()) if near.any() else float("nan"),
             "fit_p95": float(np.percentile(dist[near], 95)) if near.any() else float("nan"),
             "fit_fraction": float(near.mean()),
             "marker_rms": float(np.sqrt((residual ** 2).mean())), "markers_used": int(inliers.sum()),
             "seconds": time.perf_counter() - start}
    fade = vertex_fade(covered_vertices, tgt, ttris, params.vertex_fade_band * h)
    return Correspondence(sim, deformed, tri_map, vmap, covered, covered_vertices, fade, stats,
                          content_key(src, stris, tgt, ttris, markers, params))
