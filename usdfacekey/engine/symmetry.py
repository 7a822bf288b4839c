"""A character's own left-right symmetry, found from its neutral mesh.

Faces are nearly mirror-symmetric, but not exactly (an artist's sculpt, a
scan, a stylised warp). The style model uses the symmetry to let a ``...Left``
training shape teach its ``...Right`` twin, so the symmetry must come from the
mesh and say where it fails:

- the mirror plane (unit normal ``normal``, offset ``offset``: points p with
  ``p . normal = offset``) is fitted by iterating "reflect, pair every point
  with its nearest point, refit the plane to the pairs" (a symmetric ICP),
  starting from the plane through the centroid across the x axis (the
  left-right axis of the shared data and of ARKit-style faces; the fit turns
  and shifts it to the mesh's own plane);
- every vertex gets its mirror twin (the nearest vertex to its reflection)
  and a residual; a twin farther than ``MIRROR_TOLERANCE`` mean edge lengths
  from the reflection is "no twin" (-1): an asymmetric part of the mesh.

``frame`` is a rotation (rows: the plane normal, then the up and forward
axes made orthogonal to it) in which the mirror is ``diag(-1, 1, 1)``; the
style model works in that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .mesh import mean_edge_length
from .parallel import thread_count

#: A vertex whose reflection lies farther than this many mean edge lengths from
#: every vertex has no twin (chosen on makehuman_head, where the mesh is exactly
#: symmetric, and ict_source, symmetric to about 0.1 edge lengths: both pair
#: every face vertex; the stylised warps of ict_stylized / makehuman_stiff keep
#: >95% of their vertices paired).
MIRROR_TOLERANCE = 1.0

#: Rounds of the symmetric ICP (the plane moves by < 1e-6 of the size after 5 on the shared meshes).
ICP_ROUNDS = 8


@dataclass
class Symmetry:
    """The mirror of a mesh.

    Attributes
    ----------
    normal : (3,) unit normal of the mirror plane
    offset : float, the plane is ``p . normal = offset``
    twin : (n,) int, the mirror twin of every vertex, -1 where there is none
    residual : (n,) float, distance from the reflected vertex to its twin (mesh units)
    frame : (3, 3) rotation whose first row is ``normal``
    """

    normal: np.ndarray
    offset: float
    twin: np.ndarray
    residual: np.ndarray
    frame: np.ndarray

    @property
    def paired_fraction(self) -> float:
        return float(np.mean(self.twin >= 0)) if len(self.twin) else 0.0

    def reflect_points(self, points: np.ndarray) -> np.ndarray:
        """Mirror images of points ``(..., 3)``."""
        points = np.asarray(points, dtype=np.float64)
        return points - 2.0 * (points @ self.normal - self.offset)[..., None] * self.normal

    def mirror_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """The mirrored shape ``(..., n, 3)``: at v, the reflection of the twin's offset (0 without twin)."""
        offsets = np.asarray(offsets, dtype=np.float64)
        has = self.twin >= 0
        moved = offsets[..., np.where(has, self.twin, 0), :]      # a new array: changed in place
        moved -= 2.0 * (moved @ self.normal)[..., None] * self.normal
        moved[..., ~has, :] = 0.0
        return moved


def find_symmetry(points: np.ndarray, triangles: np.ndarray, tolerance: float = MIRROR_TOLERANCE,
                  rounds: int = ICP_ROUNDS) -> Symmetry:
    """Fit the mirror plane of a mesh and pair its vertices (see the module docstring).

    Parameters
    ----------
    points : (n, 3)
    triangles : (m, 3)
    """
    points = np.asarray(points, dtype=np.float64)
    edge = mean_edge_length(points, triangles)
    tree = cKDTree(points)
    workers = thread_count()        # every point's nearest neighbour is its own: the same pairs
    normal = np.array([1.0, 0.0, 0.0])
    offset = float(points.mean(axis=0) @ normal)
    for _ in range(rounds):
        reflected = points - 2.0 * (points @ normal - offset)[:, None] * normal
        dist, twin = tree.query(reflected, workers=workers)
        # Pairs that agree with the current plane (robust to asymmetric parts).
        keep = dist <= max(np.median(dist) * 3.0, 1e-12)
        a, b = points[keep], points[twin[keep]]
        d = a - b
        side = np.sign(d @ normal)
        d = d * side[:, None]
        lengths = np.linalg.norm(d, axis=1)
        useful = lengths > 1e-9 * max(edge, 1e-300)
        if not useful.any():
            break
        new = d[useful].sum(axis=0)
        new /= np.linalg.norm(new)
        new_offset = float(np.mean(0.5 * (a + b) @ new))
        # The plane repeats bit for bit: every later round would repeat it too.
        settled = np.array_equal(new, normal) and new_offset == offset
        normal, offset = new, new_offset
        if settled:
            break
    reflected = points - 2.0 * (points @ normal - offset)[:, None] * normal
    dist, twin = tree.query(reflected, workers=workers)
    twin = np.where(dist <= tolerance * edge, twin, -1).astype(np.int64)
    return Symmetry(normal, offset, twin, dist, _frame(normal))


def _frame(normal: np.ndarray) -> np.ndarray:
    """Rotation with rows (normal, up, forward): up is +y and forward +z made orthogonal to the normal."""
    up = np.array([0.0, 1.0, 0.0]) - normal[1] * normal
    up /= np.linalg.norm(up)
    forward = np.cross(normal, up)
    return np.stack([normal, up, forward])


def no_symmetry(point_count: int) -> Symmetry:
    """A mesh treated as having no mirror (every twin -1, the identity frame)."""
    return Symmetry(np.array([1.0, 0.0, 0.0]), 0.0, -np.ones(point_count, dtype=np.int64),
                    np.full(point_count, np.inf), np.eye(3))
