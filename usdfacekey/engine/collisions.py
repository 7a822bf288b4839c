"""Collisions between the face and its secondary meshes: teeth through the lips, eyeballs through the lids.

A collision is a face vertex that has gone INTO a secondary mesh by more than
a tolerance (:data:`DEPTH_MM`, a contact is not a collision):

- teeth: the signed distance to the teeth surface along the surface's own
  normal at the nearest teeth point, counted where the vertex lies over the
  surface (its sideways distance is within :data:`LATERAL_EDGES` edge lengths)
  and less than :data:`BAND_MM` deep (deeper is the mouth interior behind the
  teeth, not the teeth); teeth meshes are rarely closed (a strip of front
  surfaces, or separate teeth), so a convex hull would swallow the mouth bag;
- eyeballs: nearer the fitted sphere's centre than its radius minus the tolerance.

Only NEW collisions count: a face vertex inside in the shape but not in the
target's neutral. Lengths are passed in the mesh's units (the job converts mm).

Arrays: points ``(n, 3) float64``, triangles ``(m, 3) int64``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh import mean_edge_length, triangle_cross

#: Penetration below this depth (mm) is contact, not a collision: the MakeHuman helpers are
#: rounded to 0.1 mm and fitted spheres of real eyeballs (sclera and cornea) deviate by
#: ~0.5 mm. Chosen on the MakeHuman artist set (its own shapes give 0 with it) and confirmed
#: on ICT's (0 as well except rolled lips touching the incisors).
DEPTH_MM = 1.0
#: Deeper than this behind the teeth surface is the mouth interior, not the teeth (mm; incisors
#: are 6-8 mm thick, so a vertex 5 mm inside is in the tooth or behind it).
BAND_MM = 5.0
#: A vertex counts against the teeth only where it lies over the surface: sideways distance to
#: the nearest teeth point within this many mean edge lengths.
LATERAL_EDGES = 1.0


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(n, 3)`` (zero where no triangle)."""
    cross = triangle_cross(points, triangles)
    acc = np.zeros_like(points)
    for k in range(3):
        np.add.at(acc, triangles[:, k], cross)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def surface_depth(query: np.ndarray, points: np.ndarray, triangles: np.ndarray, band: float) -> np.ndarray:
    """``(q,) bool``-ready depth: how far ``query (q, 3)`` points are inside the surface (positive inside,
    ``0`` where they are outside, not over it or more than ``band`` deep)."""
    normals = vertex_normals(points, triangles)
    dist, idx = cKDTree(points).query(query)
    v = query - points[idx]
    signed = (v * normals[idx]).sum(axis=1)
    lateral = np.sqrt(np.maximum(dist * dist - signed * signed, 0.0))
    spacing = LATERAL_EDGES * mean_edge_length(points, triangles)
    depth = -signed
    return np.where((depth > 0) & (depth < band) & (lateral <= spacing), depth, 0.0)


def new_surface_collisions(face_rest, face_moved, part_rest, part_moved, triangles, tol: float,
                           band: float) -> int:
    """Face vertices more than ``tol`` inside the part's surface in the shape and not at rest."""
    before = surface_depth(face_rest, part_rest, triangles, band) > tol
    after = surface_depth(face_moved, part_moved, triangles, band) > tol
    return int((after & ~before).sum())


def inside_sphere(query: np.ndarray, centre: np.ndarray, radius: float, tol: float) -> np.ndarray:
    """``(q,) bool``: points nearer ``centre`` than ``radius - tol``."""
    d = np.linalg.norm(np.asarray(query, dtype=np.float64) - centre, axis=1)
    return d < radius - tol


def new_sphere_collisions(face_rest, face_moved, centre_rest, centre_moved, radius: float, tol: float) -> int:
    """Face (lid) vertices inside the eyeball's sphere in the shape and not at rest."""
    before = inside_sphere(face_rest, centre_rest, radius, tol)
    after = inside_sphere(face_moved, centre_moved, radius, tol)
    return int((after & ~before).sum())


def push_out_of_surface(face_rest, face_moved, part_rest, part_moved, triangles, tol: float, band: float,
                        exempt=None, rounds: int = 3) -> tuple:
    """``(corrected (n, 3), pushed (n,) bool)``: face vertices newly more than ``tol`` inside the part
    (see :func:`surface_depth`) moved back out along the part's normal to a depth of ``tol / 2``;
    a few rounds, since the nearest part point can change once a vertex moves. ``exempt (n,) bool``:
    vertices left as they are (e.g. those the source itself puts there)."""
    before = surface_depth(face_rest, part_rest, triangles, band) > tol
    if exempt is not None:
        before = before | exempt
    normals = vertex_normals(part_moved, triangles)
    tree = cKDTree(part_moved)
    out = np.array(face_moved, dtype=np.float64)
    pushed = np.zeros(len(out), dtype=bool)
    for _ in range(rounds):
        depth = surface_depth(out, part_moved, triangles, band)
        bad = np.flatnonzero((depth > tol) & ~before)
        if bad.size == 0:
            break
        _, idx = tree.query(out[bad])
        out[bad] += (depth[bad] - 0.5 * tol)[:, None] * normals[idx]
        pushed[bad] = True
    return out, pushed


def push_out_of_sphere(face_rest, face_moved, centre_rest, centre_moved, radius: float, tol: float,
                       exempt=None) -> tuple:
    """``(corrected (n, 3), pushed (n,) bool)``: lid vertices newly inside the sphere moved radially out to
    ``radius - tol / 2`` (``exempt (n,) bool`` left as they are)."""
    before = inside_sphere(face_rest, centre_rest, radius, tol)
    if exempt is not None:
        before = before | exempt
    out = np.array(face_moved, dtype=np.float64)
    bad = np.flatnonzero(inside_sphere(out, centre_moved, radius, tol) & ~before)
    if bad.size:
        v = out[bad] - centre_moved
        n = np.linalg.norm(v, axis=1, keepdims=True)
        out[bad] = centre_moved + v / np.maximum(n, 1e-12) * (radius - 0.5 * tol)
    return out, np.isin(np.arange(len(out)), bad)
