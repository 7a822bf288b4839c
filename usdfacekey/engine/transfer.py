"""Deformation transfer with one factorization per target mesh.

Sumner & Popovic's energy ``sum_j a_j ||Q_j(x) - S_j||_F^2`` with a free
fourth vertex per triangle separates into an in-plane part and a normal part
that the fourth vertex always matches exactly, so it equals the
gradient-operator form of Botsch et al. (2006): minimise
``sum_j a_j ||grad_j(x) - S_j||_F^2`` where ``grad_j`` is the piecewise-linear
gradient on triangle j. Its normal equations are the cotangent Laplacian
``L = D^T A D`` (n x n), the same for every expression and coordinate, so it
is factored once and every expression is one back-substitution.

The energy is blind to translation. One vertex per connected component is
pinned to make ``L`` invertible; each solved shape is then shifted, per
component, so that it agrees on average with a reference (the source's own
offsets carried over for plain transfer) on anchor vertices; by default the
reference is zero and the anchors are the vertices whose triangles all keep
the rest gradient, i.e. the parts that do not move stay at rest. This makes
self-transfer exact and keeps results from drifting.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import tolerances
from .mesh import degenerate_triangles, vertex_components, vertex_triangle_incidence
from .spd import factor_spd

# Expressions per sparse product when building right-hand sides: 6 columns, a 42 MB block at
# 148k points (memory stays within bench_memory's budget); chosen on the subdivided ICT face.
RHS_BLOCK = 2
#: Expressions ``resting_components`` checks at once (two (b, m) float temporaries).
_RESTING_CHUNK = 4


def gradient_operator(points: np.ndarray, triangles: np.ndarray,
                      degenerate: np.ndarray) -> sp.csr_matrix:
    """Piecewise-linear gradient ``D`` as a sparse ``(3m, n)`` matrix.

    Row ``d * m + j`` gives component d of the gradient of a scalar per-vertex
    function on triangle j: rows are grouped by component, like
    ``gradients.gradient_components``. Degenerate triangles get zero rows.
    """
    tri = np.asarray(triangles, dtype=np.int64)
    m, n = len(tri), len(points)
    e1 = points[tri[:, 1]] - points[tri[:, 0]]
    e2 = points[tri[:, 2]] - points[tri[:, 0]]
    a, b, c = np.einsum("mx,mx->m", e1, e1), np.einsum("mx,mx->m", e1, e2), np.einsum("mx,mx->m", e2, e2)
    # Rows of the pseudo-inverse E^+ = (E^T E)^-1 E^T with the 2x2 inverse in closed form:
    # the gradients of the barycentric coordinates of corners 1 and 2.
    scale = np.divide(1.0, a * c - b * b, out=np.zeros(m), where=~np.asarray(degenerate, dtype=bool))
    grad1 = (c * scale)[:, None] * e1 - (b * scale)[:, None] * e2
    grad2 = (a * scale)[:, None] * e2 - (b * scale)[:, None] * e1
    coeff = np.stack([-(grad1 + grad2), grad1, grad2])                    # (3 corners, m, 3 d)
    # Every row holds the three corners of its triangle: CSR arrays directly.
    data = coeff.transpose(2, 1, 0).ravel()                                # (d, j, corner)
    indices = np.broadcast_to(tri[None], (3, m, 3)).ravel()
    return sp.csr_matrix((data, indices, np.arange(0, 9 * m + 1, 3)), shape=(3 * m, n))


class TransferSolver:
    """Prefactored least-squares solver for one target rest mesh.

    Parameters
    ----------
    rest_points : (n, 3) float
        Target neutral.
    triangles : (m, 3) int
    degenerate : (m,) bool, optional
        Triangles left out of the energy (default: ``mesh.degenerate_triangles``).
        They follow their neighbours; a vertex that only degenerate triangles
        touch is its own component and stays at rest.

    Attributes
    ----------
    degenerate : (m,) bool
    component_labels : (n,) int
    pinned : (c,) int
        One pinned vertex per connected component.
    """

    def __init__(self, rest_points, triangles, degenerate=None):
        self.rest_points = np.asarray(rest_points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        #: Per-source data the transfer reuses for every batch of a job (``method.source_frames``).
        self.memo = {}
        n = len(self.rest_points)
        if degenerate is None:
            degenerate = degenerate_triangles(self.rest_points, self.triangles)
        self.degenerate = np.asarray(degenerate, dtype=bool)
        live = self.triangles[~self.degenerate]
        areas = 0.5 * np.linalg.norm(np.cross(
            self.rest_points[self.triangles[:, 1]] - self.rest_points[self.triangles[:, 0]],
            self.rest_points[self.triangles[:, 2]] - self.rest_points[self.triangles[:, 0]]), axis=1)
        areas[self.degenerate] = 0.0
        self.areas = areas
        operator = gradient_operator(self.rest_points, self.triangles, self.degenerate)
        # D^T A, columns ordered by gradient component (d * m + j): the right-hand
        # side of coordinate c is then the contiguous row Q[c].ravel() of gradients
        # laid out by component (``gradient_components``).
        weighted_transpose = (sp.diags(np.tile(areas, 3)) @ operator).T.tocsr()        # (n, 3m)
        laplacian = (weighted_transpose @ operator).tocsc()

        self.component_count, self.component_labels = vertex_components(live, n)
        self._component_sizes = np.bincount(self.component_labels, minlength=self.component_count).astype(np.float64)
        # Pin the first vertex of every component (isolated vertices included).
        _, first = np.unique(self.component_labels, return_index=True)
        self.pinned = np.sort(first)
        self.free = np.setdiff1d(np.arange(n), self.pinned)
        reduced = laplacian[self.free][:, self.free].tocsc()
        self._free_weighted_transpose = weighted_transpose[self.free]            # rows of the free vertices
        self._lu = factor_spd(reduced) if len(self.free) else None
        self._incidence = vertex_triangle_incidence(live, n)
        self._live_index = np.flatnonzero(~self.degenerate)

    @property
    def point_count(self) -> int:
        return len(self.rest_points)

    @property
    def triangle_count(self) -> int:
        return len(self.triangles)

    def solve(self, target_gradients: np.ndarray, reference_offsets: np.ndarray | None = None,
              anchor_weights: np.ndarray | None = None) -> np.ndarray:
        """Vertex offsets whose gradients best match the targets.

        Parameters
        ----------
        target_gradients : (k, m, 3, 3) or (m, 3, 3)
            Desired deformation gradient of every target triangle, per
            expression (identity = at rest).
        reference_offsets : (k, n, 3) or (n, 3), optional
            Offsets the result should agree with on average (translation only;
            default zero).
        anchor_weights : (k, n) or (n,), optional
            Non-negative per-vertex weights of that agreement. Default: the
            vertices that rest (``resting_vertices``). A component whose
            weights are all zero keeps its mean offset equal to the reference's.

        Returns
        -------
        offsets : (k, n, 3) or (n, 3)
            Solved positions minus the rest points.
        """
        grads = np.asarray(target_gradients, dtype=np.float64)
        single = grads.ndim == 3
        if single:
            grads = grads[None]
        if grads.ndim != 4 or grads.shape[1] != self.triangle_count or grads.shape[2:] != (3, 3):
            raise ValueError(f"target gradients must be (k, {self.triangle_count}, 3, 3), got {grads.shape}")
        offsets = self.solve_components(np.ascontiguousarray(np.moveaxis(grads, 1, -1)), reference_offsets,
                                        anchor_weights)
        return offsets[0] if single else offsets

    def solve_components(self, target_components: np.ndarray, reference_offsets: np.ndarray | None = None,
                         anchor_weights: np.ndarray | None = None) -> np.ndarray:
        """``solve`` for gradients laid out by component, ``(k, 3, 3, m)`` (see ``gradient_components``).

        Returns ``(k, n, 3)`` offsets: ``solve_right_hand_sides`` of ``right_hand_sides``.
        """
        grads = self._checked_components(target_components)
        if anchor_weights is None:
            anchor_weights = self.resting_components(grads)
        return self.solve_right_hand_sides(self.right_hand_sides(grads), reference_offsets, anchor_weights)

    def _checked_components(self, target_components: np.ndarray) -> np.ndarray:
        grads = np.asarray(target_components, dtype=np.float64)
        if grads.ndim != 4 or grads.shape[1:] != (3, 3, self.triangle_count):
            raise ValueError(f"target gradients must be (k, 3, 3, {self.triangle_count}), got {grads.shape}")
        return grads

    def right_hand_sides(self, target_components: np.ndarray, buffer: np.ndarray | None = None) -> np.ndarray:
        """The normal equations' right-hand sides of gradients ``(k, 3, 3, m)`` by component, ``(k, 3, n_free)``
        (``b[e].T`` is the Fortran-ordered ``(n_free, 3)`` of expression e; empty without free vertices).

        Every expression's columns are computed on their own, so a batch's are the rows of its
        expressions' one at a time, whatever the batch (``solve_right_hand_sides`` takes them).
        ``buffer``: a float scratch of ``rhs_buffer_size`` kept by a caller that makes many calls
        (a fresh one is 42 MB of pages the kernel zeroes per call at 148k points, 20-280 ms
        under load); its values on entry do not matter.
        """
        grads = self._checked_components(target_components)
        k, m = grads.shape[0], grads.shape[-1]
        b = np.empty((k, 3, len(self.free)))
        if self._lu is None:
            return b
        # One buffer for every block of the call.
        flat = np.empty(self.rhs_buffer_size) if buffer is None else buffer
        if flat.dtype != np.float64 or flat.ndim != 1 or len(flat) < self.rhs_buffer_size:
            raise ValueError(f"buffer must be a float64 vector of {self.rhs_buffer_size} values, got {flat.shape}")
        # A few expressions' right-hand sides per sparse product (one pass over the
        # operator for RHS_BLOCK of them: one matvec per column streamed the ~30 MB
        # operator 3k times at 148k points, 14 ms each). A row-by-row sparse product
        # adds in the same order for every column, so the bits are those of single matvecs.
        for first in range(0, k, RHS_BLOCK):
            rhs = grads[first:first + RHS_BLOCK].reshape(-1, 3, 3 * m)      # (kb, 3, 3m): row c of Q
            block = flat[:3 * m * rhs.shape[0] * 3].reshape(3 * m, -1)
            block.reshape(3 * m, -1, 3)[...] = rhs.transpose(2, 0, 1)
            # Offsets u = x - x0: the right-hand side uses Q - I, so rest parts give exact zeros.
            columns = block.reshape(3, m, -1, 3)                             # (d, m, kb, c)
            for c in range(3):
                columns[c, :, :, c] -= 1.0
            b[first:first + RHS_BLOCK] = (self._free_weighted_transpose @ block).T.reshape(-1, 3, len(self.free))
        return b

    @property
    def rhs_buffer_size(self) -> int:
        """Floats of ``right_hand_sides``' scratch: ``RHS_BLOCK`` expressions' (3m, 3) columns."""
        return 9 * self.triangle_count * RHS_BLOCK

    def solve_right_hand_sides(self, rhs: np.ndarray, reference_offsets: np.ndarray | None = None,
                               anchor_weights: np.ndarray | None = None) -> np.ndarray:
        """Offsets ``(k, n, 3)`` from ``right_hand_sides`` ``(k, 3, n_free)``, translated to agree with
        ``reference_offsets`` on ``anchor_weights`` (``(k, n)`` or ``(n,)``; default uniform, see ``solve``).

        The factor's solves come back to back after the right-hand sides (the factor, ~6 MB
        on the ICT face, then stays in cache: a solve measured 2.6 ms between other work and
        1.1 ms in a row).
        """
        b = np.asarray(rhs, dtype=np.float64)
        k, n = len(b), self.point_count
        if b.shape != (k, 3, len(self.free)):
            raise ValueError(f"right-hand sides must be (k, 3, {len(self.free)}), got {b.shape}")
        anchors = np.broadcast_to(np.asarray(1.0 if anchor_weights is None else anchor_weights, dtype=np.float64),
                                  (k, n))
        reference = None if reference_offsets is None else np.broadcast_to(reference_offsets, (k, n, 3))
        offsets = np.zeros((k, n, 3))
        if self._lu is not None:
            if getattr(self._lu, "many_columns", False):
                # CHOLMOD: every column in one solve (its supernodal solve is 1.6x faster per
                # column with 24 than with 3 at 148k points). A column's bits depend on how many
                # columns the call has (by a few ulps on OpenBLAS, not on the reference BLAS
                # from 3 on), so callers group expressions as a job alone would, never by threads.
                solved = self._lu.solve(b.reshape(3 * k, -1).T)                  # (n_free, 3k)
                offsets[:, self.free] = solved.T.reshape(k, 3, -1).transpose(0, 2, 1)
            else:
                # SuperLU: each expression's x, y, z are one 3-column solve (many columns at
                # once are slower per column).
                for e in range(k):
                    offsets[e, self.free] = self._lu.solve(b[e].T)
        for e in range(k):
            difference = offsets[e] if reference is None else offsets[e] - reference[e]
            shift = self._translation(difference, anchors[e])
            # One component: every vertex moves by the same row (no (n, 3) gather).
            offsets[e] -= shift[0] if self.component_count == 1 else shift[self.component_labels]
        return offsets

    def resting_vertices(self, target_gradients: np.ndarray) -> np.ndarray:
        """Vertices none of whose (non-degenerate) triangles deforms, ``(k, n) bool``."""
        grads = np.asarray(target_gradients, dtype=np.float64).reshape(-1, self.triangle_count, 3, 3)
        return self.resting_components(np.moveaxis(grads, 1, -1))

    def resting_components(self, target_components: np.ndarray) -> np.ndarray:
        """``resting_vertices`` of gradients laid out by component, ``(k, 3, 3, m)``."""
        grads = np.asarray(target_components, dtype=np.float64)
        all_live = len(self._live_index) == self.triangle_count
        moving = np.empty((len(grads), len(self._live_index)), dtype=bool)   # (k, m_live)
        for first in range(0, len(grads), _RESTING_CHUNK):
            part = grads[first:first + _RESTING_CHUNK]
            live = part if all_live else part[..., self._live_index]           # (b, 3, 3, m_live)
            # |Q - I|_F^2, its nine terms added in this order, a few expressions at once.
            distance = np.zeros((len(part), live.shape[-1]))
            delta = np.empty_like(distance)
            for c in range(3):
                for d in range(3):
                    if c == d:
                        np.subtract(live[:, c, d], 1.0, out=delta)
                        np.multiply(delta, delta, out=delta)
                    else:
                        np.multiply(live[:, c, d], live[:, c, d], out=delta)
                    distance += delta
            np.greater(distance, tolerances.REST_GRADIENT ** 2, out=moving[first:first + len(part)])
        moving_count = self._incidence @ moving.T.astype(np.float64)         # (n, k)
        return (np.asarray(moving_count) == 0).T

    def _translation(self, difference: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """Shift of every component ``(c, 3)``: the anchored mean of ``difference`` ``(n, 3)`` over it.

        ``anchors`` ``(n,)`` are the weights; a component without any falls back
        to uniform weights.
        """
        labels, c = self.component_labels, self.component_count
        weight_sum = np.bincount(labels, weights=anchors, minlength=c)
        empty = weight_sum <= 0
        weights = np.where(empty[labels], 1.0, anchors) if empty.any() else anchors
        total = np.where(empty, self._component_sizes, weight_sum)
        shift = np.stack([np.bincount(labels, weights=difference[:, axis] * weights, minlength=c)
                          for axis in range(3)], axis=-1)
        return shift / np.maximum(total, 1e-300)[:, None]


def gradients_on_target(correspondence, source_gradients: np.ndarray,
                        target_triangle_count: int | None = None) -> np.ndarray:
    """Source gradients carried to target triangles through a correspondence.

    Parameters
    ----------
    correspondence : (m_t,) int array or sparse (m_t, m_s) matrix
        Index form: source triangle of each target triangle, -1 for none.
        Matrix form: non-negative weights of source triangles per target
        triangle, rows summing to at most 1; the remainder goes to the
        identity, so a border can fade smoothly to rest.
    source_gradients : (k, m_s, 3, 3)

    Returns
    -------
    (k, m_t, 3, 3)
    """
    source_gradients = np.asarray(source_gradients, dtype=np.float64)
    k, m_s = source_gradients.shape[:2]
    if sp.issparse(correspondence):
        weights = sp.csr_matrix(correspondence)
        if weights.shape[1] != m_s:
            raise ValueError(f"correspondence has {weights.shape[1]} source columns, source has {m_s} triangles")
        flat = source_gradients.transpose(1, 0, 2, 3).reshape(m_s, k * 9)
        carried = np.asarray(weights @ flat).reshape(-1, k, 3, 3).transpose(1, 0, 2, 3)
        rest = 1.0 - np.asarray(weights.sum(axis=1)).ravel()
        return carried + rest[None, :, None, None] * np.eye(3)
    index = np.asarray(correspondence, dtype=np.int64)
    if index.size and index.max() >= m_s:
        raise ValueError(f"correspondence names source triangle {int(index.max())}, source has {m_s}")
    if target_triangle_count is not None and len(index) != target_triangle_count:
        raise ValueError(f"correspondence has {len(index)} entries, target has {target_triangle_count} triangles")
    out = np.broadcast_to(np.eye(3), (k, len(index), 3, 3)).copy()
    has = index >= 0
    out[:, has] = source_gradients[:, index[has]]
    return out


def components_on_target(correspondence, source_components: np.ndarray,
                         target_triangle_count: int | None = None) -> np.ndarray:
    """``gradients_on_target`` for gradients laid out by component, ``(k, 3, 3, m_s) -> (k, 3, 3, m_t)``."""
    source_components = np.asarray(source_components, dtype=np.float64)
    k, m_s = source_components.shape[0], source_components.shape[-1]
    eye = np.eye(3)[None, :, :, None]
    if sp.issparse(correspondence):
        weights = sp.csr_matrix(correspondence)
        if weights.shape[1] != m_s:
            raise ValueError(f"correspondence has {weights.shape[1]} source columns, source has {m_s} triangles")
        carried = np.asarray(weights @ source_components.reshape(k * 9, m_s).T).T.reshape(k, 3, 3, -1)
        rest = 1.0 - np.asarray(weights.sum(axis=1)).ravel()
        return carried + rest * eye
    index = np.asarray(correspondence, dtype=np.int64)
    if index.size and index.max() >= m_s:
        raise ValueError(f"correspondence names source triangle {int(index.max())}, source has {m_s}")
    if target_triangle_count is not None and len(index) != target_triangle_count:
        raise ValueError(f"correspondence has {len(index)} entries, target has {target_triangle_count} triangles")
    out = np.take(source_components, np.maximum(index, 0), axis=-1)
    out[..., index < 0] = np.broadcast_to(eye, out.shape[:-1] + (1,))
    return out
