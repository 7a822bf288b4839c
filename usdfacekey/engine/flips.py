"""Flip repair of transferred shapes (beyond the paper).

Deformation transfer reproduces the source's gradients as well as least
squares allows; where the source itself folds (ICT's mouthClose presses the
lips through each other: 416 folded triangles) or the carried gradients are
incompatible, the solved target shape has triangles whose normal points
against the neutral's. They are repaired in the gradient domain, with the
solver's one factorization:

1. Orientation restricted to the surface. Only the in-plane part of a target
   gradient G enters the solve (``transfer``: the energy uses ``G B`` with
   ``B`` an orthonormal tangent basis of the rest triangle). Write
   ``G B = B P + n q`` (``n`` the rest normal); the solved triangle's normal
   points along the rest normal iff ``det P > 0``, so ``P`` (2x2) is the map
   whose orientation is checked and repaired.
2. Projection. ``P = U diag(s1, s2) V^T`` with U, V rotations and ``s2``
   signed (negative when the map folds). The repaired map raises the signed
   smallest singular value to at least ``margin * s1``: the closest map
   (Frobenius, keeping U, V and s1) whose in-plane determinant is positive
   with that margin. The normal part ``q`` is kept.
3. Local-global rounds. Solve; on every triangle the solved shape flips, the
   repair level rises one step (larger margin, then a growing pull of the
   in-plane map toward the rest, ``LEVELS``); a ring of neighbours gets a
   fading share of that level, so the change blends smoothly into the
   untouched field. Each triangle's target is the projection of the blend of
   its ORIGINAL target gradient (never of a previous repair) and the
   identity. All flipped shapes are solved together (one multi-RHS solve per
   round); rounds stop when no flip is left or the count stops falling for
   ``patience`` rounds, and the round with the fewest flips (ties: the
   earliest) is kept.
4. Persistent flips. A triangle still flipped at the top level (tiny
   slivers at the lip corners, whose small area weighs little against their
   neighbours) joins a patch that grows one ring per round while such
   triangles remain. Inside the patch the source's gradients are dropped and
   each target is the orientation projection (margin ``PATCH_MARGIN``) of the
   CURRENT solved gradient: a local/global iteration of the energy "distance
   of the gradients to the unfolded set" on the patch and "distance to the
   transferred gradients" elsewhere, so unflipped patch triangles are free to
   give way and flipped ones are pushed open.

Shapes without flips are never touched (their result is bit-identical), and
the identity target is always orientation preserving, so at the top level a
triangle's target is the rest map.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .gradients import gradient_components, inverse_frames
from .mesh import reversed_normals, triangle_cross_components
from .parallel import map_threads

#: (margin, pull toward the rest) per repair level; level 0 = untouched.
LEVELS = ((0.0, 0.0), (0.1, 0.0), (0.25, 0.0), (0.5, 0.0), (0.5, 0.25), (0.5, 0.5), (0.5, 0.75),
          (1.0, 1.0))
#: In-plane margin of the local step inside the patch around persistent flips.
PATCH_MARGIN = 0.25
DEFAULT_RINGS = 2
#: Shapes flipping more than this share of the live triangles are not folds (e.g. a rigid
#: rotation beyond 90 degrees, where "against the neutral" is meaningless): not repaired.
MAX_FLIPPED_FRACTION = 0.5
DEFAULT_ROUNDS = 30
DEFAULT_PATIENCE = 30
#: Shapes whose folds ``folded_triangles`` checks at once: calls on consecutive rows that start
#: at multiples of it group the rotations as one call on all of them does.
FOLD_CHUNK = 4


def tangent_frames(points: np.ndarray, triangles: np.ndarray):
    """Orthonormal tangent basis ``B`` (m, 3, 2) and unit normal ``n`` (m, 3) of each triangle.

    Degenerate triangles get an arbitrary orthonormal frame.
    """
    c = points[triangles]
    e1 = c[:, 1] - c[:, 0]
    e2 = c[:, 2] - c[:, 0]
    n = np.cross(e1, e2)
    nl = np.linalg.norm(n, axis=1, keepdims=True)
    l1 = np.linalg.norm(e1, axis=1, keepdims=True)
    bad = (nl[:, 0] <= 0) | (l1[:, 0] <= 0)
    n = np.where(bad[:, None], [0.0, 0.0, 1.0], n / np.where(nl > 0, nl, 1.0))
    b1 = np.where(bad[:, None], [1.0, 0.0, 0.0], e1 / np.where(l1 > 0, l1, 1.0))
    b2 = np.cross(n, b1)
    return np.stack([b1, b2], axis=-1), n


def in_plane_determinant(gradients: np.ndarray, basis: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``det(B^T G B)``, ``(..., m)``: negative where G folds the triangle against its rest normal."""
    p = np.swapaxes(basis, -1, -2) @ gradients @ basis
    return p[..., 0, 0] * p[..., 1, 1] - p[..., 0, 1] * p[..., 1, 0]


def project_orientation(gradients: np.ndarray, basis: np.ndarray, normal: np.ndarray,
                        margin: np.ndarray) -> np.ndarray:
    """Closest gradients whose in-plane map keeps orientation with a margin.

    Parameters
    ----------
    gradients : (N, 3, 3)
    basis : (N, 3, 2), normal : (N, 3)
        Rest tangent frames of the triangles (``tangent_frames``).
    margin : (N,) in [0, 1]
        Smallest signed singular value of the in-plane map as a fraction of the
        largest (0: only unfold; 1: in-plane similarity).

    Returns
    -------
    (N, 3, 3) with the in-plane part changed only where the margin is violated.
    """
    m_in = gradients @ basis                                   # (N, 3, 2)
    bt = np.swapaxes(basis, -1, -2)
    p = bt @ m_in                                              # (N, 2, 2)
    u, s, vt = np.linalg.svd(p)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    d = np.where(d == 0, 1.0, d)
    u[:, :, 1] *= d[:, None]                                   # now U, V^T rotations
    signed = s[:, 1] * d
    floor = margin * s[:, 0]
    change = signed < floor
    new2 = np.where(change, floor, signed)
    p_new = (u * np.stack([s[:, 0], new2], axis=-1)[:, None, :]) @ vt
    delta = basis @ (p_new - p) @ bt                           # in-plane change, (N, 3, 3)
    out = gradients + np.where(change[:, None, None], delta, 0.0)
    return out


def _triangle_neighbours(triangles: np.ndarray, point_count: int) -> sp.csr_matrix:
    """Triangles sharing a vertex, ``(m, m)`` 0/1 (diagonal included)."""
    m = len(triangles)
    inc = sp.csr_matrix((np.ones(3 * m), (triangles.ravel(), np.repeat(np.arange(m), 3))),
                        shape=(point_count, m))
    adj = (inc.T @ inc).tocsr()
    adj.data[:] = 1.0
    return adj


def _spread(level: np.ndarray, neighbours, rings: int) -> np.ndarray:
    """Per-triangle level field ``(k, m)`` float: max over rings of level * (1 - r/(rings+1))."""
    out = level.astype(np.float64)
    front = out.copy()
    for r in range(1, rings + 1):
        # max over neighbours of the (ring-0) level, one ring further each time
        front = _neighbour_max(front, neighbours)
        out = np.maximum(out, front * (1.0 - r / (rings + 1.0)))
    return out


def _neighbour_max(values: np.ndarray, neighbours) -> np.ndarray:
    """Max of non-negative ``values`` ``(k, m)`` over each triangle's neighbours.

    ``neighbours`` (``indptr``, ``indices``: a CSR structure, ``_neighbour_lists``) is
    symmetric with its diagonal, so each non-zero value is
    scattered to its neighbours: the fields are zero away from the few flipped
    triangles, and this costs what they have, not the mesh.
    """
    out = np.zeros_like(values)
    shape_index, triangle_index = np.nonzero(values)
    if not len(triangle_index):
        return out
    starts, stops = neighbours.indptr[triangle_index], neighbours.indptr[triangle_index + 1]
    counts = stops - starts
    # Concatenated neighbour lists of the non-zero triangles.
    offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    targets = neighbours.indices[np.arange(counts.sum()) + offsets]
    np.maximum.at(out, (np.repeat(shape_index, counts), targets),
                  np.repeat(values[shape_index, triangle_index], counts))
    return out


def _targets(original: np.ndarray, level_field: np.ndarray, rest_points, triangles) -> np.ndarray:
    """Repaired target gradients for a fractional level field (linear between LEVELS), in place.

    ``original`` ``(k, 3, 3, m)`` (by component) is changed in place (``repair_flips`` puts the
    touched entries back after each round's solve): a copy cost 0.76 s per job at 148k points.
    """
    out = original
    e_idx, j_idx = np.nonzero(level_field > 0)        # the few touched triangles only
    if not len(e_idx):
        return out
    table = np.asarray(LEVELS)
    level = level_field[e_idx, j_idx]
    lo = np.clip(np.floor(level).astype(np.int64), 0, len(table) - 1)
    hi = np.clip(lo + 1, 0, len(table) - 1)
    t = np.clip(level - lo, 0.0, 1.0)
    params = table[lo] * (1 - t)[:, None] + table[hi] * t[:, None]       # (touched, 2)
    margin, pull = params[:, 0], params[:, 1]
    g = (1 - pull)[:, None, None] * original[e_idx, :, :, j_idx] + pull[:, None, None] * np.eye(3)
    basis, normal = _frames_at(rest_points, triangles, j_idx)
    out[e_idx, :, :, j_idx] = project_orientation(g, basis, normal, margin)
    return out


def folded_triangles(rest_points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray,
                     rest_cross: np.ndarray | None = None) -> np.ndarray:
    """Triangles whose normal opposes the neutral's once the shape's overall rotation is removed.

    ``offsets`` is ``(k, n, 3)``; returns ``(k, m) bool``. The best-fitting
    rotation of each whole shape (Kabsch) turns the neutral's normals first, so
    a rigid turn of the head folds nothing while a lip rolled inside out does.
    For facial expressions the rotation is close to the identity and this is
    the "normal reversed against the neutral" count. ``rest_cross`` ``(3, m)``: the
    neutral's ``mesh.triangle_cross_components`` when the caller keeps it.
    """
    rest = np.asarray(rest_points, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64)
    # The rotations a few shapes at a time, as the fold check always grouped them (the same bits),
    # the groups on the thread pool.
    rotation = np.concatenate(map_threads(lambda start: _best_rotations(rest, offsets[start:start + FOLD_CHUNK]),
                                          range(0, len(offsets), FOLD_CHUNK)) or [np.empty((0, 3, 3))])
    return reversed_normals(rest, triangles, offsets, rotation, rest_cross)


def _best_rotations(rest: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Kabsch rotations ``(k, 3, 3)`` with ``rest + offsets ~ R rest`` for ``(k, n, 3)`` offsets."""
    deformed = rest[None] + offsets
    centred_rest = rest - rest.mean(axis=0)
    centred = deformed - deformed.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("ni,knj->kij", centred_rest, centred))   # (k, 3, 3)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    vt[:, 2, :] *= d[:, None]
    return np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)                        # deformed ~ R rest


def repair_flips(solve, target_gradients: np.ndarray, offsets: np.ndarray, rest_points: np.ndarray,
                 triangles: np.ndarray, live: np.ndarray | None = None,
                 accepted: np.ndarray | None = None, rings: int = DEFAULT_RINGS,
                 rounds: int = DEFAULT_ROUNDS, patience: int = DEFAULT_PATIENCE,
                 components: bool = False, memo: dict | None = None, overwrite: bool = False,
                 folds: np.ndarray | None = None):
    """Repair the flipped triangles of solved shapes in the gradient domain.

    Parameters
    ----------
    solve : callable
        ``solve(gradients (k', m, 3, 3), index (k',) int) -> offsets (k', n, 3)``: the
        same solve (translation fix, fades) that produced ``offsets`` for those shapes.
    target_gradients : (k, m, 3, 3), or a callable ``index -> (len(index), m, 3, 3)``
        The target gradients ``offsets`` were solved from (a callable builds
        them only for the shapes that need a repair, as a fresh array: the
        repair writes over it).
    offsets : (k, n, 3)
    rest_points : (n, 3), triangles : (m, 3)
    live : (m,) bool, optional
        Triangles that count (default: non-degenerate at rest).
    accepted : (k, m) bool, or a callable ``index -> (len(index), m) bool``, optional
        Flips that are meant and must stay, e.g. where a same-mesh source
        folds that very triangle itself (lips pressed together); a callable is
        asked only about the shapes that fold.
    components : bool
        The gradients of ``solve`` and ``target_gradients`` are laid out by component,
        ``(k', 3, 3, m)`` (``gradients.gradient_components``, what ``TransferSolver.solve_components``
        takes): the repair works in that layout, so nothing is transposed.
    memo : dict, optional
        Kept by the caller per rest mesh (``TransferSolver.memo``): the triangles'
        neighbour lists are built once, not per call.
    overwrite : bool
        The repaired shapes are written into ``offsets`` itself (the caller's own array),
        which is returned: no copy of every shape.
    folds : (k, m) bool, optional
        ``folded_triangles(rest_points, triangles, offsets, triangle_cross_components(rest_points,
        triangles))`` when the caller has it (the transfer checks each group of shapes as it is
        solved); default: checked here.

    Returns
    -------
    repaired : (k, n, 3)
        ``offsets`` where a shape had no flip (the same array values), the
        best repair elsewhere.
    info : dict
        ``flips_before`` (k,), ``flips_after`` (k,), ``repaired_triangles`` (k,)
        triangles whose target gradient was changed in the kept round, ``rounds``.
    """

    rest_points = np.asarray(rest_points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.float64)
    k = len(offsets)
    if live is None:
        live = np.linalg.norm(np.cross(rest_points[tri[:, 1]] - rest_points[tri[:, 0]],
                                       rest_points[tri[:, 2]] - rest_points[tri[:, 0]]), axis=1) > 0
    rest_cross = triangle_cross_components(rest_points, tri)      # (3, m): every round's fold check
    folds = (folded_triangles(rest_points, tri, offsets, rest_cross) if folds is None
             else np.asarray(folds, dtype=bool)) & live
    if accepted is None:
        wanted = live
    else:
        if callable(accepted):
            # Only the shapes that fold need their accepted flips (at 148k points a fold check
            # of all 53 shapes is ~2 s; a few fold).
            some = np.flatnonzero(folds.any(axis=1))
            agreed = np.zeros(folds.shape, dtype=bool)
            if some.size:
                agreed[some] = np.asarray(accepted(some), dtype=bool)
        else:
            agreed = np.asarray(accepted, dtype=bool)
        wanted = live & ~agreed
    flips = folds & wanted
    before = flips.sum(axis=1)
    repaired = offsets if overwrite else offsets.copy()
    after = before.copy()
    touched = np.zeros(k, dtype=np.int64)
    info = {"flips_before": before, "flips_after": after, "repaired_triangles": touched, "rounds": 0}
    # A shape that turns most of the surface over is a large rotation, not a fold: left alone.
    todo = np.flatnonzero((before > 0) & (before <= MAX_FLIPPED_FRACTION * live.sum()))
    if not todo.size:
        return repaired, info
    neighbours = _neighbour_lists(tri, len(rest_points), memo)
    original = np.asarray(target_gradients(todo) if callable(target_gradients) else
                          np.asarray(target_gradients)[todo], dtype=np.float64)
    if not components:
        # The caller's (k', m, 3, 3) matrices: by component here, back for its solve.
        original = np.ascontiguousarray(np.moveaxis(original, 1, -1))
        solve_matrices = solve
        solve = lambda grads, index: solve_matrices(np.moveaxis(grads, -1, 1), index)   # noqa: E731
    held = np.arange(len(todo))           # the shape whose original each leading row of ``original`` holds
    level = np.zeros((len(todo), len(tri)), dtype=np.int64)
    current = flips[todo]
    patch = np.zeros_like(current)
    last = offsets[todo]                                    # a copy (fancy index), before any overwrite
    best = before[todo].copy()
    best_touched = np.zeros(len(todo), dtype=np.int64)
    stall = np.zeros(len(todo), dtype=np.int64)
    active = np.ones(len(todo), dtype=bool)
    top = len(LEVELS) - 1
    done = 0
    for round_ in range(rounds):
        if not active.any():
            break
        a = np.flatnonzero(active)
        stuck = current[a] & (level[a] >= top)
        level[a] = np.where(current[a], np.minimum(level[a] + 1, top), level[a])
        if stuck.any():
            # Still flipped at the top level: the patch around it grows one ring.
            patch[a] = _neighbour_max((patch[a] | stuck).astype(np.float64), neighbours) > 0
            level[a] = np.where(patch[a], top, level[a])
        field = _spread(level[a], neighbours, rings)
        # A shape that left never comes back: the active shapes' originals move to the leading
        # rows (in order, each from a row at or after its new one), where the round changes them
        # in place and puts the touched entries back after its solve. A copy of the active shapes
        # per round was 212 MB of fresh pages for 10 shapes at 148k points.
        if len(a) < len(held) or (held != a).any():
            for i, row in enumerate(np.searchsorted(held, a)):
                if row != i:
                    original[i] = original[row]
            held = a
        grads = original[:len(a)]
        touched_e, touched_j = np.nonzero((field > 0) | patch[a])
        saved = grads[touched_e, :, :, touched_j]                           # (touched, 3, 3)
        grads = _targets(grads, field, rest_points, tri)                    # (a, 3, 3, m)
        if patch[a].any():
            # Local step inside the patch: the closest unfolded map to the current solved one.
            # Every quantity is per triangle, so only the patch's shapes and triangles are built.
            e_idx, j_idx = np.nonzero(patch[a])
            shapes, e_row = np.unique(e_idx, return_inverse=True)
            inside, j_col = np.unique(j_idx, return_inverse=True)
            inverse = inverse_frames(rest_points, tri[inside], ~live[inside])
            q = gradient_components(inverse, rest_points[None] + last[a[shapes]], tri[inside])
            basis, normal = _frames_at(rest_points, tri, j_idx)
            grads[e_idx, :, :, j_idx] = project_orientation(q[e_row, :, :, j_col], basis, normal,
                                                            np.full(len(j_idx), PATCH_MARGIN))
        solved = solve(grads, todo[a])
        grads[touched_e, :, :, touched_j] = saved
        last[a] = solved
        now = folded_triangles(rest_points, tri, solved, rest_cross) & (wanted[todo[a]] if wanted.ndim == 2 else wanted)
        count = now.sum(axis=1)
        done = round_ + 1
        better = count < best[a]
        for i, local in enumerate(a):                    # over shapes, not triangles
            if better[i]:
                best[local] = count[i]
                best_touched[local] = int((field[i] > 0).sum())
                repaired[todo[local]] = solved[i]
                stall[local] = 0
            else:
                stall[local] += 1
            current[local] = now[i]
            if count[i] == 0 or stall[local] >= patience:
                active[local] = False
    after[todo] = best
    touched[todo] = best_touched
    info["rounds"] = done
    return repaired, info


def _frames_at(rest_points: np.ndarray, triangles: np.ndarray, index: np.ndarray):
    """``tangent_frames`` of the triangles ``index`` only, ``(N, 3, 2)`` and ``(N, 3)``: every
    value is computed per triangle, so these are the rows of the whole mesh's frames."""
    return tangent_frames(rest_points, triangles[index])


class _NeighbourLists:
    """The CSR structure of ``_triangle_neighbours`` without its values (int32 columns):
    what ``_neighbour_max`` reads, at a third of the memory a per-mesh memo would keep."""

    def __init__(self, matrix: sp.csr_matrix):
        self.indptr = matrix.indptr.astype(np.int64)
        self.indices = matrix.indices.astype(np.int32)


def _neighbour_lists(triangles: np.ndarray, point_count: int, memo: dict | None) -> _NeighbourLists:
    """The triangles' neighbour lists, from ``memo`` when it has them."""
    if memo is not None and "flip_neighbours" in memo:
        return memo["flip_neighbours"]
    lists = _NeighbourLists(_triangle_neighbours(triangles, point_count))
    if memo is not None:
        memo["flip_neighbours"] = lists
    return lists
