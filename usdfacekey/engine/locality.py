"""Local shapes: a generated key shape moves only where its source shape moves.

Deformation transfer solves one global least-squares system per shape, so a
shape that moves only the left brow on the source moves every target point a
little (on ICT -> MakeHuman a ``browDownLeft`` moved 3663 of 4282 points by
more than 0.01 mm and the back of the head by up to 0.1 mm). Here each
generated shape is multiplied by a weight that is 1 where the source shape
moves (carried to the target through the correspondence), falls smoothly to 0
over ``FALLOFF`` of the target's bounding-box diagonal (Euclidean distance, so
the same on any mesh resolution), and is exactly 0 beyond; where it is 0 the
shape follows the source's own (small) motion carried there, which is exactly
0 where the source does not move at all. Then every point moving less than
``DROP_FRACTION`` of the shape's own peak takes that carried value (0 for a
still source), so the written offsets are sparse and the same inputs drop the
same points.

Where the target's own training shapes keep a point still while their transfer
moves it (``mobility``: the artist keeps the neck and scalp still while the
source's shapes move them), every shape is pinned to 0 there as well: the
source decides where a shape may move, the target's artist where it does not.
On the target's ``rest`` region (no expression is about it) a generated shape
keeps only the share of its motion the artist's training shapes kept there
(``rest_hold``: a neck the artist moves only with the jaw, and less than the
transfer does).

Constants: ``SUPPORT_FRACTION`` is the method's ``STATIC_FRACTION`` (what the
source keeps still, 2% of the shape's peak, also pins the translation).
``FALLOFF`` was chosen on the real pair (ict_source -> makehuman_head) and
makehuman_stylized and confirmed on ict_stylized and makehuman_stiff
(benchmarks/bench_families.py prints the rest-region error): the rest region
error of transfer and default ends within 0.01 mm of the zero shape's there,
and the RMS over all points changes by less than 1%.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .mesh import bounding_box_diagonal, vector_lengths
from .parallel import thread_count

#: A target point "moves" in a shape when the source motion carried to it exceeds
#: this fraction of the shape's largest carried motion.
SUPPORT_FRACTION = 0.02
#: Radius of the smooth falloff around the moving points, as a fraction of the bounding-box diagonal.
FALLOFF = 0.05
#: Points whose localized offset is below this fraction of the shape's peak offset are exactly 0.
DROP_FRACTION = 1e-3
#: ``mobility``: a point is still in the target's hands when every training shape of the
#: artist moves it by at most this fraction of that shape's peak. Chosen on the real pair
#: (ict_source -> makehuman_head: MakeHuman's artist keeps neck and scalp still where ICT's
#: shapes move them; with 0.001 / 0.003 / 0.01 the plain transfer's rest-region error fell
#: 0.094 -> 0.063 / 0.058 / 0.048 mm, its all-points RMS 0.837 -> 0.832 / 0.832 / 0.830 mm and
#: its cosine rose 0.717 -> 0.720 / 0.720 / 0.721); confirmed on the three stylized families,
#: whose artists move wherever the transfer does (benchmarks/bench_families.py). A softer
#: rule (damping by the artist-to-transfer motion ratio) was rejected there: it also damped
#: eyeball points the blinks do not move, and the eye-look shapes lost 0.08 of cosine.
STILL_FRACTION = 0.01


def carried_offsets(source_offsets: np.ndarray, vertex_correspondence=None) -> np.ndarray:
    """Each source shape's offsets carried to the target points, ``(k, n_t, 3)``.

    ``source_offsets`` (k, n_s, 3), in the target's frame; ``vertex_correspondence``
    sparse (n_t, n_s) or None for the same topology (the offsets themselves).
    """
    source_offsets = np.asarray(source_offsets, dtype=np.float64)
    if vertex_correspondence is None:
        return source_offsets
    k, n_s = source_offsets.shape[:2]
    flat = source_offsets.transpose(1, 0, 2).reshape(n_s, 3 * k)
    return np.asarray(sp.csr_matrix(vertex_correspondence) @ flat).reshape(-1, k, 3).transpose(1, 0, 2)


def carried_motion(source_offsets: np.ndarray, vertex_correspondence=None) -> np.ndarray:
    """Length of each source shape's motion at every target point, ``(k, n_t)``."""
    return vector_lengths(carried_offsets(source_offsets, vertex_correspondence))


def support_weights(points: np.ndarray, motion: np.ndarray, fraction: float = SUPPORT_FRACTION,
                    falloff: float = FALLOFF) -> np.ndarray:
    """Per shape and point, 1 on the moving points, a smoothstep to 0 within the falloff radius, ``(k, n)``.

    A shape that moves nothing gets weight 1 everywhere (nothing to localize against).

    Only the still points near a moving one are looked up in the moving points' KD-tree: a
    nearest-neighbour query from a point far from the moving set visits more tree leaves the
    denser the mesh is (the leaves along the set's edge within the falloff radius), so querying
    every point grew as n^1.5 (0.27 s at 9k, 1.0 s at 37k, 7.5 s at 148k points for the ICT
    shapes). A moving point's distance is 0 and a point outside the 3 x 3 x 3 block of grid
    cells (edge >= the radius) around every moving point's cell is farther than the radius:
    both get the weight the query would give them (1 and 0), the same numbers.
    """
    points = np.asarray(points, dtype=np.float64)
    motion = np.asarray(motion, dtype=np.float64)
    diagonal = bounding_box_diagonal(points)
    radius = falloff * diagonal
    weights = np.ones(motion.shape)
    if radius <= 0 or not len(points):
        return weights
    # Grid cells of edge >= radius (at most ~100 per axis), padded by one cell on every side.
    edge = max(radius, diagonal / _MAX_CELLS)
    cells = np.floor((points - points.min(axis=0)) / edge).astype(np.int64) + 1              # (n, 3)
    grid = tuple(int(c) for c in cells.max(axis=0) + 2)
    cell = np.ravel_multi_index(cells.T, grid)                                                 # (n,)
    for e, m in enumerate(motion):
        peak = m.max() if m.size else 0.0
        moving = m > fraction * peak
        if peak <= 0 or not moving.any():
            continue
        occupied = np.zeros(grid, dtype=bool)
        occupied.flat[cell[moving]] = True
        near = np.zeros(grid, dtype=bool)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    near[1:-1, 1:-1, 1:-1] |= occupied[1 + dx:grid[0] - 1 + dx, 1 + dy:grid[1] - 1 + dy,
                                                       1 + dz:grid[2] - 1 + dz]
        ask = ~moving & near.flat[cell]
        distance = np.full(len(points), np.inf)
        distance[moving] = 0.0
        if ask.any():
            # An unbalanced tree without shrunk node boxes builds and answers faster (0.08 -> 0.05 s
            # per ICT shape at 148k points); the nearest distances do not depend on the tree.
            tree = cKDTree(points[moving], balanced_tree=False, compact_nodes=False)
            distance[ask], _ = tree.query(points[ask], distance_upper_bound=radius, workers=thread_count())
        t = np.clip(1.0 - distance / radius, 0.0, 1.0)          # inf beyond the radius -> 0
        weights[e] = t * t * (3.0 - 2.0 * t)
    return weights


#: ``support_weights``' grid has at most this many cells along the bounding-box diagonal.
_MAX_CELLS = 100


@dataclass
class Mobility:
    """Where the target's training shapes keep it still (``mobility``).

    Attributes
    ----------
    pin : (n,) in [0, 1], 1 where the evidence says the target stays still
    reach : (n,) the largest source motion carried to each point by a training shape
    hold : (n,) in [0, 1] or None, the share of a generated shape's motion the ``rest``
        region's points give up (``rest_hold``; applied last by ``held``, not by ``weights``)
    hold_reach : (n,) the largest motion of a training shape's transfer at each point
    """

    pin: np.ndarray
    reach: np.ndarray
    hold: np.ndarray | None = None
    hold_reach: np.ndarray | None = None

    def weights(self, motion: np.ndarray) -> np.ndarray:
        """``(k, n)`` factors for shapes whose carried source motion is ``motion`` (k, n).

        ``1 - pin * clip(2 - motion / reach, 0, 1)``: the evidence covers a shape
        only where its source moves a point no more than the training shapes'
        sources did, fading out by twice that; a blink that moves lids no training
        shape moved is not held by them at all (a partial hold, ``reach / motion``,
        still damped the lids of ICT -> MakeHuman's held-out blinks by a few
        percent, unevenly, and folded 10 triangles).
        """
        return 1.0 - self.pin[None] * covered(motion, self.reach)

    def held(self, motion: np.ndarray) -> np.ndarray:
        """``(k, n)`` factors of the ``rest`` hold for shapes whose transfer moves the points by
        ``motion`` (k, n): ``1 - hold * covered(motion, hold_reach)`` (1 without a hold)."""
        motion = np.asarray(motion, dtype=np.float64)
        if self.hold is None:
            return np.ones(motion.shape)
        return 1.0 - self.hold[None] * covered(motion, self.hold_reach)


def covered(motion: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """``(k, n)`` in [0, 1]: 1 where ``motion`` (k, n) is within the training shapes' ``reach`` (n,),
    fading to 0 at twice it (0 where the training shapes did not move the point)."""
    motion = np.asarray(motion, dtype=np.float64)
    reach = np.broadcast_to(reach, motion.shape)
    cover = np.clip(2.0 - motion / np.where(reach > 0, reach, 1.0), 0.0, 1.0)
    return np.where(motion <= reach, 1.0, np.where(reach > 0, cover, 0.0))


def mobility(points: np.ndarray, training_motion: np.ndarray, artist: np.ndarray,
             still: float = STILL_FRACTION, moving: float = SUPPORT_FRACTION,
             falloff: float = FALLOFF) -> Mobility | None:
    """Where the target's training shapes say it stays still, whatever the source does (None: nowhere).

    A point is pinned when the artist keeps it still in every training shape
    (``artist`` ``(K, n, 3)``: at most ``still`` of each shape's peak) while their
    source shapes move it in at least one (``training_motion`` ``(K, n, 3)``, the
    source's offsets carried to the target, ``carried_offsets``: more than ``moving``
    of that shape's peak, the support's own test; the transfer's own motion would
    depend on the mesh and the correspondence). The pinned indicator is averaged
    over a ball of ``falloff`` of the bounding-box diagonal (``ball_average``: a
    tent kernel in Euclidean distance, the same on any mesh resolution), so the pin
    fades in and out with no step. Scale-free (fractions of each shape's own peak).
    """
    motion = vector_lengths(np.asarray(training_motion, dtype=np.float64))      # (K, n)
    target = vector_lengths(np.asarray(artist, dtype=np.float64))
    if not motion.size or motion.max() <= 0:
        return None
    moved = np.any(motion > moving * motion.max(axis=1, keepdims=True), axis=0)
    quiet = np.all(target <= still * target.max(axis=1, keepdims=True), axis=0)
    pinned = moved & quiet
    if not pinned.any():
        return None
    pin = np.clip(ball_average(pinned.astype(np.float64), points, falloff * bounding_box_diagonal(points)), 0.0, 1.0)
    return Mobility(pin, motion.max(axis=0))


def ball_average(values: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """``values`` (n,) averaged over each point's ball of ``radius``, weights ``1 - d / radius``, ``(n,)``."""
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if radius <= 0 or n == 0:
        return np.asarray(values, dtype=np.float64)
    tree = cKDTree(points)
    near = tree.sparse_distance_matrix(tree, radius, output_type="coo_matrix")
    weights = sp.csr_matrix((1.0 - near.data / radius, (near.row, near.col)), shape=(n, n)) + sp.identity(n)
    return (weights @ np.asarray(values, dtype=np.float64)) / np.asarray(weights.sum(axis=1)).ravel()


def localize(offsets: np.ndarray, weights: np.ndarray, carried: np.ndarray | None = None,
             drop: float = DROP_FRACTION, start: np.ndarray | None = None) -> np.ndarray:
    """Offsets that follow ``carried`` (the source's own motion there) where the weight is 0, ``(k, n, 3)``.

    ``carried + w (offsets - carried)`` (``carried`` None: 0), then every point whose
    result is below ``drop`` of the shape's peak takes the carried value: exactly 0
    where the source does not move (sparse output), the source's own offset on the
    source's own mesh (a mesh transferred onto itself stays exact). With ``start``
    (``(k, n, 3)``, a shape already localized, e.g. the transfer a method started from)
    the weight fades only the change from it, ``start + w (offsets - start)``: a second
    pass leaves ``start`` as it is (no ``w^2`` in the falloff band).
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    base = np.zeros_like(offsets) if carried is None else np.asarray(carried, dtype=np.float64)
    origin = base if start is None else np.asarray(start, dtype=np.float64)
    # origin + w (offsets - origin), in place (the same numbers without two (k, n, 3) temporaries).
    out = offsets - origin
    out *= np.asarray(weights, dtype=np.float64)[..., None]
    out += origin
    lengths = vector_lengths(out)
    peak = lengths.max(axis=-1, keepdims=True) if lengths.size else lengths
    small = lengths < drop * peak
    np.copyto(out, base, where=small[..., None])
    return out


def rest_hold(points: np.ndarray, transfer: np.ndarray, artist: np.ndarray, rest: np.ndarray) -> np.ndarray | None:
    """How much of a generated shape's motion the ``rest`` points give up, ``(n,)`` in [0, 1] (None: nothing).

    ``transfer`` and ``artist`` ``(K, n, 3)`` are the training shapes' plain transfer and
    the artist's shapes, ``rest`` ``(n,)`` bool the points of the target's ``rest`` region
    (no expression is about them). There each point keeps the share of its transferred
    motion that the artist's training shapes kept, least squares over the shapes,
    ``clip(sum <a, t> / sum |t|^2, 0, 1)`` (a neck the artist moves only with the jaw, and
    less than the transfer does); the hold is ``1 -`` that share, 0 outside ``rest``.
    Scale-free (a ratio of motions); no constant. It is applied only as far as the training
    shapes' transfers moved a point (``Mobility.held``, the pin's reach rule). Chosen on the
    real pair (ict_source -> makehuman_head: rest-region error of the default 0.056 -> 0.027
    mm, the zero shape's 0.025; plain transfer 0.082 -> 0.028) and confirmed on the three
    stylized families, whose artists move the rest region as their transfer does (ratios,
    cosines, flips unchanged to the printed digits; benchmarks/bench_families.py). Without
    the reach rule those families' rest-region error rose by up to 0.005 mm and ict_stylized's
    learning curve at K = 2 went 0.253 -> 0.275 mm (the two shapes' evidence held the neck of
    jaw shapes). Smoothing the hold over a ball (``ball_average``, 2% of the diagonal)
    changed nothing on the real pair.
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    rest = np.asarray(rest, dtype=bool)
    if not rest.any() or not transfer.size:
        return None
    num = np.einsum("knc,knc->n", artist, transfer)
    den = np.einsum("knc,knc->n", transfer, transfer)
    share = np.clip(np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0), 0.0, 1.0)
    hold = np.where(rest, 1.0 - share, 0.0)
    return hold if hold.any() else None
