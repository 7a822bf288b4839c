"""Per-shape safety guards applied to generated key shapes (beyond the paper).

Both fall back toward the plain deformation transfer D^E of the same
expression, which is the method's "do no harm" reference:

``change_gate``
    James-Stein-like shrinkage of a shape's learned change c = P - D toward 0
    when it is small relative to the shape's own motion:
    ``P' = D + max(0, 1 - (tau |D| / |c|)^2) c``. A change of a few percent of
    the motion can gain at most a few percent and is as likely noise as style
    (tiny eye-look shapes, the weak side of an asymmetric character); large,
    consistent changes pass almost untouched (at |c| = 3 tau |D| 89% is kept).
``flip_guard``
    Triangles that the generated shape flips (normal reversed against the
    neutral) but the plain transfer does not are blended back toward the
    transfer, per vertex, with a weight that is 1 on their corners and fades
    over a few rings (scaled by the smallest of ``STEPS`` that clears them);
    repeated while new such triangles appear. A triangle
    whose three corners have weight 1 is exactly the transfer's, so it is not
    flipped unless the transfer flips it. The guarded shape is kept only if it
    has no more such triangles than the unguarded one (never increases flips).
    Folds passed as ``accepted`` count like the transfer's own: on the same mesh,
    where the source folds the triangle itself and the training shapes say the
    learned folds are this character's (``learned_fold_precision``,
    ``accepted_folds``: a stylized artist who presses the lips further than the
    transfer does).

Neither touches training shapes (the caller applies them to generated
expressions only).

How the constants were chosen (style pair held-out shapes split in two fixed
halves, alphabetical even/odd; see benchmarks/bench_style.py): tau was swept
over 0, 0.01, ..., 0.05 on split-a and the random proxy only. On split-a the
count of shapes >10% worse than transfer drops from 3 to 2 at tau = 0.01 and
stays there, the RMS ratio rises slowly (0.517x -> 0.519x at 0.02 -> 0.528x at
0.05); on random the default returns to plain transfer (ratio 1.000, flips
equal to transfer's) from tau = 0.02. 0.02 is the smallest value meeting both.
Confirmed afterwards on split-b (1 worse, 0.558x) and the outlier proxy
(exact). The flip guard's rings/rounds were set by the flips on the whole
style pair (flips are not among the split goals): 8 rounds cleared every
excess flip but pulled the lips of mouthClose (where the artist's own shape
flips more than the transfer) back to the transfer (its RMS 0.34x -> 0.46x of
transfer's); 2 rounds leave that shape alone and clear the others.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import cross_components, touching_triangles, triangle_cross_components
from .metrics import flipped_triangles
from .options import DEFAULT_CHANGE_FLOOR

#: Rings over which the flip guard's fallback weight fades to 0.
DEFAULT_FLIP_RINGS = 2
DEFAULT_FLIP_ITERATIONS = 2
#: Widening rounds (``flip_guard``'s ``widen``) of the learned per-region fields' guard: chosen
#: on ict_stylized (jawLeft/Right and mouthLeft/Right kept 4-5 folds each after 8 halving
#: rounds; 3-4 widening rounds cleared them), confirmed on makehuman_stylized, makehuman_stiff
#: and the real pair (benchmarks/bench_families.py: flips no more than transfer's).
DEFAULT_WIDEN_ROUNDS = 8
#: Smallest ``learned_fold_precision`` at which the flip guard lets the learned shape fold where
#: its source folds (``accepted_folds``). Chosen on makehuman_stylized (0.46: the artist presses
#: the lips further than the transfer, and the leave-one-out folds are his) and ict_stylized
#: (0.09: they are not); any value between separates the two, 0.25 sits between in ratio.
#: Confirmed on makehuman_stiff (0.31, accepted: its held-out sources fold nothing their
#: transfer does not, so nothing changes) and the real pair (0.10, and across topologies the
#: source's folds have no counterpart: never accepted).
DEFAULT_FOLD_PRECISION = 0.25
#: Fractions of the full fallback tried in turn (the last, 1, always clears a triangle
#: whose corners all get weight 1 unless the transfer flips it too).
STEPS = (0.25, 0.5, 1.0)
#: Finer fractions, for the guard of the learned per-region fields (``flip_guard``'s
#: ``steps``): where the transfer is far from the artist, each coarse step gives up much of
#: the style (ict_stylized mouthLeft, 0.49 mm from the artist's before the guard and 1.67 mm
#: for its transfer: cleared at 0.62 mm with ``STEPS`` and widening, at 0.55 mm with these).
FINE_STEPS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)


def change_gate(offsets: np.ndarray, transfer: np.ndarray, tau: float = DEFAULT_CHANGE_FLOOR):
    """Shrink each shape's change over ``transfer`` when it is small relative to the motion.

    Parameters
    ----------
    offsets, transfer : (k, n, 3)
    tau : float >= 0 (0: no gate)

    Returns
    -------
    gated : (k, n, 3)
    factors : (k,) kept fraction of each shape's change, in [0, 1]
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    transfer = np.asarray(transfer, dtype=np.float64)
    change = offsets - transfer
    c2 = np.sum(change ** 2, axis=(1, 2))
    d2 = np.sum(transfer ** 2, axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        factors = np.where(c2 > 0, 1.0 - tau ** 2 * d2 / c2, 0.0)
    factors = np.clip(np.nan_to_num(factors, nan=0.0), 0.0, 1.0) if tau > 0 else np.ones(len(offsets))
    return transfer + factors[:, None, None] * change, factors


def vertex_adjacency(triangles: np.ndarray, point_count: int) -> sp.csr_matrix:
    """``(n, n)`` 0/1 matrix: vertices sharing a triangle (each vertex with itself too)."""
    tri = np.asarray(triangles, dtype=np.int64)
    rows = np.repeat(tri, 3, axis=1).ravel()
    cols = np.tile(tri, (1, 3)).ravel()
    adj = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(point_count, point_count))
    adj.data[:] = 1.0
    return adj


def flip_guard(rest_points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray, transfer: np.ndarray,
               rings: int = DEFAULT_FLIP_RINGS, iterations: int = DEFAULT_FLIP_ITERATIONS, widen: int = 0,
               steps=STEPS, accepted: np.ndarray | None = None, adjacency: sp.csr_matrix | None = None,
               rest_normals: np.ndarray | None = None):
    """Blend shapes back toward the transfer where they flip triangles the transfer does not.

    Parameters
    ----------
    rest_points : (n, 3)
    triangles : (m, 3)
    offsets, transfer : (k, n, 3)
    widen : int
        Further rounds for the shapes that ``iterations`` rounds leave folded: round
        i falls back over ``rings + i`` rings with a linear fade (``widened_spread``),
        so a fold whose neighbours fold in turn as it is pulled back is cleared by a
        wider, gentler blend instead of ring by ring (on ict_stylized jawLeft kept
        5 folds after 8 halving rounds and was clear after 3 widening ones).
    steps : increasing fractions of the fallback tried in turn, the last 1 (``STEPS``, ``FINE_STEPS``)
    accepted : (k, m) bool, optional
        Folds that are meant, counted like the transfer's own (``accepted_folds``).
    adjacency, rest_normals : optional
        ``vertex_adjacency(triangles, n)`` and ``mesh.triangle_cross_components(rest_points,
        triangles)`` (3, m) when the caller keeps them for the mesh (every batch of a job).

    Returns
    -------
    guarded : (k, n, 3)
    before : (k,) int, triangles flipped by ``offsets`` and not by ``transfer``
    after : (k,) int, the same for ``guarded`` (``after <= before`` always)
    """
    rest_points = np.asarray(rest_points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.float64)
    transfer = np.asarray(transfer, dtype=np.float64)
    n = len(rest_points)
    folds = _Folds(rest_points, tri, rest_normals)
    base_flips = folds.all(transfer)                                            # (k, m)
    if accepted is not None:
        base_flips = base_flips | np.asarray(accepted, dtype=bool)
    bad0 = folds.all(offsets) & ~base_flips
    before = bad0.sum(axis=1)
    guarded = offsets.copy()
    after = before.copy()
    todo = np.flatnonzero(before > 0)
    if not todo.size:
        return guarded, before, after
    adj = vertex_adjacency(tri, n) if adjacency is None else adjacency
    for e in todo:
        weight = np.zeros(n)
        bad = bad0[e]
        shape = offsets[e]
        for _ in range(iterations):
            # Weight 1 on the corners of the offending triangles, halving per ring of edges.
            spread = ring_spread(adj, tri, bad, n, rings, lambda ring: 0.5 ** ring)
            weight, shape, bad = _smallest_clearing_step(offsets[e], transfer[e], weight, spread, bad, steps,
                                                         folds, base_flips[e], bad0[e])
            if not bad.any():
                break
        for extra in range(widen if bad.any() else 0):
            spread = widened_spread(adj, tri, bad, n, rings + extra + 1)
            weight, shape, bad = _smallest_clearing_step(offsets[e], transfer[e], weight, spread, bad, steps,
                                                         folds, base_flips[e], bad0[e])
            if not bad.any():
                break
        count = int(bad.sum())
        if count <= before[e]:
            guarded[e] = shape
            after[e] = count
    return guarded, before, after


def _smallest_clearing_step(offset, transfer, weight, spread, bad, steps, folds, base, unguarded):
    """The smallest of ``steps`` toward the transfer, spread by ``spread``, that clears the ``bad``
    triangles (the largest step if none does).

    offset, transfer : (n, 3); weight, spread : (n,); bad, base, unguarded : (t,) bool (``base``:
    folds allowed; ``unguarded``: what ``offset`` itself folds beyond them); folds : ``_Folds``

    Returns the new weight (n,), the shape (n, 3) and the triangles it still folds (t,) bool.
    Only triangles with a corner the step moves are checked again: elsewhere the shape is
    ``offset`` and folds as ``unguarded`` says (``metrics.flipped_triangles``' booleans).
    """
    tri = folds.triangles
    for step in steps:
        trial = np.maximum(weight, step * spread)
        shape = offset + trial[:, None] * (transfer - offset)
        moved = trial > 0
        faces = np.flatnonzero(touching_triangles(moved, tri))
        now = unguarded.copy()
        now[faces] = folds.some(shape, faces) & ~base[faces]
        if not np.any(now & bad):
            break
    return trial, shape, now


class _Folds:
    """``metrics.flipped_triangles`` on one mesh, its rest normals computed once, on every
    triangle or on a few (the same arithmetic in the same order: the same booleans)."""

    def __init__(self, rest_points: np.ndarray, triangles: np.ndarray, rest_normals: np.ndarray | None = None):
        self.points, self.triangles = rest_points, triangles
        self.rest = triangle_cross_components(rest_points, triangles) if rest_normals is None else rest_normals
        self.live = np.any(self.rest != 0, axis=0)                                 # (m,)

    def all(self, offsets: np.ndarray) -> np.ndarray:
        """``(..., m) bool`` for offsets ``(..., n, 3)``."""
        return flipped_triangles(self.points, self.triangles, offsets, self.rest)

    def some(self, offset: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """``(f,) bool`` for one shape's offsets ``(n, 3)`` on the triangles ``faces`` (f,)."""
        corners = self.triangles[faces]                                             # (f, 3)
        c = np.moveaxis(self.points[corners] + offset[corners], -1, 0)              # (3 xyz, f, 3 corners)
        deformed = cross_components(c[:, :, 1] - c[:, :, 0], c[:, :, 2] - c[:, :, 0])
        rest = self.rest[:, faces]
        return ((deformed[0] * rest[0] + deformed[1] * rest[1] + deformed[2] * rest[2]) < 0) & self.live[faces]


def ring_spread(adjacency: sp.csr_matrix, triangles: np.ndarray, bad: np.ndarray, point_count: int,
                rings: int, fade) -> np.ndarray:
    """Per vertex ``(n,)``: 1 on the corners of the ``bad`` triangles, ``fade(r)`` r rings of edges
    away (r = 1 .. ``rings``), 0 beyond."""
    reached = np.zeros(point_count, dtype=bool)
    reached[triangles[bad].ravel()] = True
    spread = reached.astype(np.float64)
    for ring in range(1, rings + 1):
        grown = (adjacency @ reached.astype(np.float64)) > 0
        spread[grown & ~reached] = fade(ring)
        reached |= grown
    return spread


def widened_spread(adjacency: sp.csr_matrix, triangles: np.ndarray, bad: np.ndarray, point_count: int,
                   rings: int) -> np.ndarray:
    """Per vertex ``(n,)``: 1 on the corners of the ``bad`` triangles, ``1 - r / (rings + 1)`` r rings
    away, 0 beyond."""
    return ring_spread(adjacency, triangles, bad, point_count, rings, lambda ring: 1.0 - ring / (rings + 1.0))


def learned_fold_precision(rest_points: np.ndarray, triangles: np.ndarray, held_out: np.ndarray,
                           transfer: np.ndarray, artist: np.ndarray) -> float:
    """Share of the learned stage's own folds that the artist makes too, on the training shapes.

    ``held_out`` (K, n, 3) is each training shape predicted without it (the style's
    leave-one-out), ``transfer`` and ``artist`` (K, n, 3) its plain transfer and the
    artist's shape. Among the triangles ``held_out`` folds and ``transfer`` does not,
    the fraction the artist folds as well; NaN when there are none. A cross-validated
    answer to "when the learned model folds where the transfer does not, is that this
    character's way of moving?" (pressed lips of a stylized mouth) or its error.
    """
    extra = flipped_triangles(rest_points, triangles, held_out) & ~flipped_triangles(rest_points, triangles, transfer)
    total = int(extra.sum())
    if not total:
        return float("nan")
    return float((extra & flipped_triangles(rest_points, triangles, artist)).sum()) / total


def accepted_folds(precision: float, source_folds: np.ndarray, threshold: float = DEFAULT_FOLD_PRECISION):
    """``(k, m) bool`` folds the flip guard lets stand: where the source folds the triangle
    itself (same mesh), if the learned folds are the artist's often enough on the training
    shapes (``learned_fold_precision`` at least ``threshold``); none otherwise."""
    source_folds = np.asarray(source_folds, dtype=bool)
    if not accepts_source_folds(precision, threshold):
        return np.zeros_like(source_folds)
    return source_folds


def accepts_source_folds(precision: float, threshold: float = DEFAULT_FOLD_PRECISION) -> bool:
    """Whether ``accepted_folds`` lets any of the source's folds stand at this ``learned_fold_precision``
    (if not, the caller need not find them)."""
    return bool(np.isfinite(precision) and precision >= threshold)
