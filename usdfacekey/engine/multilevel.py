"""Two-level (aggregation) preconditioning of per-vertex block systems on a mesh graph.

The style fields (``style._solve_fields``) solve, per output column,

    (B + prior I + smoothness L (x) I_f + mirror E^T E) x = rhs

with ``B`` block diagonal (one f x f block per vertex) and ``L`` the mesh's
graph Laplacian. Block-Jacobi conjugate gradients damp the rough part of the
error in a few iterations but the smooth part (the Laplacian's low modes,
held only by the small prior) slowly, and the smooth part is most of a style
field: the iteration count grows with the mesh. A coarse space of
piecewise-constant *aggregates* (connected patches of about ``radius`` rings
of vertices) carries those modes. Its Galerkin operator ``K = P^T A P``
(``P`` the (n, m) aggregate indicator, ``m f`` unknowns) is assembled from the
same terms summed over the aggregates and factored once per solve, and the
additive two-level preconditioner

    M^-1 r = J^-1 r + P K^-1 P^T r        (J the block diagonal)

is symmetric positive definite, so CG keeps its guarantees and its stopping
rule: the solution meets the same residual tolerance as without it.

Aggregates depend on the graph only: seeds are a distance-``radius`` maximal
independent set (Luby's rule with fixed pseudo-random priorities, so the
same graph always gives the same aggregates), every vertex joins the seed it
is reached from first, and the result is cached per graph.
"""

from __future__ import annotations

import hashlib

import numpy as np
import scipy.sparse as sp

from .spd import factor_spd

#: Rings around a seed that no other seed may occupy: aggregates of about 190 vertices on a
#: triangle mesh (761 of them on the 148k-point benchmark face, 200 at 37k points). Chosen on the
#: style systems of the 148k-point face (radius 4 to 14, one process per solve, load ~2.8): 6 and 10
#: were the fastest (the mirror-coupled one-sided field 5.0-6.1 s with radius 10 against 13.6-19 s
#: with block Jacobi alone), and radius 10's coarse factors add 30 MB to the solve's peak where
#: radius 6's add 105 MB. Confirmed at 37k points (the coupled field 1.6 s against 3.0 s; the
#: linear field the same time either way); ``benchmarks/bench_multilevel.py`` runs the whole fit.
DEFAULT_RADIUS = 10
#: ``style._solve_fields`` uses the coarse correction from this many vertices on. Below, block
#: Jacobi alone converges in few iterations and the usual face meshes (9k-20k points: the
#: shared data, the golden layer) keep their block-Jacobi results.
MIN_POINTS = 20000

_CACHE: dict = {}
_CACHE_LIMIT = 4


def _neighbour_max(adjacency: sp.csr_matrix, values: np.ndarray) -> np.ndarray:
    """Max of ``values`` (n,) over each vertex's neighbours and itself (``adjacency`` has its diagonal)."""
    return np.maximum.reduceat(values[adjacency.indices], adjacency.indptr[:-1])


def aggregates(laplacian: sp.spmatrix, radius: int | None = None) -> np.ndarray:
    """Aggregate label of every vertex, ``(n,)`` int in ``[0, m)``, from the graph of ``laplacian``.

    Seeds are at least ``radius + 1`` edges apart and every vertex is within
    ``radius`` (default ``DEFAULT_RADIUS``) edges of one; a vertex joins the highest-priority seed among
    the first it is reached from. Deterministic (fixed priorities).
    """
    radius = DEFAULT_RADIUS if radius is None else int(radius)
    graph = sp.csr_matrix(laplacian)
    n = graph.shape[0]
    digest = hashlib.sha1(np.ascontiguousarray(graph.indptr).tobytes())
    digest.update(np.ascontiguousarray(graph.indices).tobytes())
    key = (n, radius, digest.hexdigest())
    if key in _CACHE:
        return _CACHE[key]
    pattern = sp.csr_matrix((np.ones(graph.nnz), graph.indices, graph.indptr), shape=(n, n))
    adjacency = (pattern + sp.identity(n, format="csr")).tocsr()          # every row non-empty
    adjacency.sort_indices()
    priority = np.random.default_rng(0).permutation(n).astype(np.int64)
    undecided = np.ones(n, dtype=bool)
    seed = np.zeros(n, dtype=bool)
    while undecided.any():
        # Luby: an undecided vertex whose priority is the largest among undecided vertices within
        # ``radius`` rings becomes a seed; everything within ``radius`` rings of it is decided.
        best = np.where(undecided, priority, -1)
        for _ in range(radius):
            best = _neighbour_max(adjacency, best)
        new = undecided & (best == priority)
        covered = new.astype(np.int64)
        for _ in range(radius):
            covered = _neighbour_max(adjacency, covered)
        seed |= new
        undecided &= covered == 0
    label = np.where(seed, priority, -1)
    for _ in range(radius):
        reached = _neighbour_max(adjacency, label)
        label = np.where(label >= 0, label, reached)
    _, label = np.unique(label, return_inverse=True)
    label = label.astype(np.int64)
    if len(_CACHE) >= _CACHE_LIMIT:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = label
    return label


def fused_product(blocks, prior, smoothness, laplacian, twins, mirror, order, sign, signs, columns):
    """``style._solve_fields``' matrix product with fewer passes over the (n, f, c) arrays, and its
    block-Jacobi inverse ``(n, f, f)``: every term acting on a vertex's own values in one f x f
    block, and the mirror term ``E^T E = diag(has + inbound) - signs (G + G^T)`` as one symmetric
    sparse product (G (n f, n f): row (v, i) holds sign[i] at (twin(v), order[i])). The same
    operator as ``_solve_fields``' block-Jacobi path, summed in another order (66 ms instead of
    166 ms per product of the mirror-coupled one-sided field at 148k points)."""
    n, f = blocks.shape[:2]
    local = blocks + prior * np.eye(f)[None]                                           # (n, f, f)
    twin_sum = None
    if twins is not None:
        has = twins >= 0
        rows = (np.flatnonzero(has)[:, None] * f + np.arange(f)[None]).ravel()
        cols = (twins[has][:, None] * f + order[None]).ravel()
        gather = sp.csr_matrix((np.tile(sign, int(has.sum())), (rows, cols)), shape=(n * f, n * f))
        twin_sum = (gather + gather.T).tocsr()
        del gather
        local += (mirror * (has + np.bincount(twins[has], minlength=n)))[:, None, None] * np.eye(f)[None]
        mirror_signs = mirror * np.asarray(signs, dtype=np.float64)

    def product(x):
        y = np.matmul(local, x)
        y += smoothness * (laplacian @ x.reshape(n, f * columns)).reshape(n, f, columns)
        if twin_sum is not None:
            y -= mirror_signs * (twin_sum @ x.reshape(n * f, columns)).reshape(n, f, columns)
        return y

    precondition = np.linalg.inv(local + (smoothness * laplacian.diagonal())[:, None, None] * np.eye(f)[None])
    return product, precondition


class TwoLevel:
    """The coarse half of the two-level preconditioner of a ``style._solve_fields`` system.

    Parameters
    ----------
    labels : (n,) int, aggregate of every vertex (``aggregates``)
    blocks : (n, f, f), prior, smoothness, laplacian (n, n): the system's terms
    twins : (n,) int or None, mirror twin (-1: none); mirror : float
    order, sign : (f,) the feature map P as a signed permutation (P x = x[order] * sign)
    signs : (c,) +-1, how the mirror acts on each output column
    """

    def __init__(self, labels, blocks, prior, smoothness, laplacian, twins, mirror, order, sign, signs):
        n, f = blocks.shape[:2]
        m = int(labels.max()) + 1 if n else 0
        self.labels, self.f, self.m = labels, f, m
        restrict = sp.csr_matrix((np.ones(n), (labels, np.arange(n))), shape=(m, n))       # P^T
        self._restrict = restrict
        coarse_blocks = np.asarray(restrict @ blocks.reshape(n, f * f)).reshape(m, f, f)
        sizes = np.bincount(labels, minlength=m).astype(np.float64)
        coarse_blocks = coarse_blocks + (prior * sizes)[:, None, None] * np.eye(f)[None]
        base = sp.bsr_matrix((coarse_blocks, np.arange(m), np.arange(m + 1)), shape=(m * f, m * f)).tocsr()
        coarse_laplacian = (restrict @ sp.csr_matrix(laplacian) @ restrict.T).tocsr()
        base = base + smoothness * sp.kron(coarse_laplacian, sp.identity(f), format="csr")
        coupled = twins is not None and mirror > 0 and bool(np.any(twins >= 0))
        self._groups = []                       # (columns, factor) per distinct mirror sign
        if not coupled:
            self._groups.append((np.arange(len(signs)), factor_spd(base)))
            return
        has = np.flatnonzero(twins >= 0)
        a, b = labels[has], labels[twins[has]]
        count = np.bincount(a, minlength=m) + np.bincount(b, minlength=m)
        pairs = sp.csr_matrix((np.ones(len(has)), (a, b)), shape=(m, m))
        permutation = sp.csr_matrix((sign, (np.arange(f), order)), shape=(f, f))
        diagonal = sp.kron(sp.diags(count.astype(np.float64)), sp.identity(f), format="csr")
        cross = sp.kron(pairs + pairs.T, permutation, format="csr")
        for s in np.unique(signs):
            matrix = base + mirror * (diagonal - s * cross)
            self._groups.append((np.flatnonzero(signs == s), factor_spd(matrix)))

    def correct(self, residual: np.ndarray) -> np.ndarray:
        """``P K^-1 P^T residual`` for ``residual`` (n, f, c) -> (n, f, c)."""
        n, f, c = residual.shape
        coarse = np.asarray(self._restrict @ residual.reshape(n, f * c)).reshape(self.m * f, c)
        solved = np.empty_like(coarse)
        for columns, factor in self._groups:
            solved[:, columns] = factor.solve(np.ascontiguousarray(coarse[:, columns])).reshape(-1, len(columns))
        return solved.reshape(self.m, f, c)[self.labels]
