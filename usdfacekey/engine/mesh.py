"""Polygon meshes as arrays: triangulation, areas, normals, degeneracy, adjacency.

Conventions (as in trimesh / libigl): ``points`` is ``(n, 3) float64``,
``triangles`` is ``(m, 3) int64`` with counter-clockwise (right-handed)
winding. Polygons are fan-triangulated from each face's first vertex, the way
Hydra does, and every triangle remembers the face it came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import tolerances
from .parallel import map_threads


class MeshError(ValueError):
    """A mesh that cannot be used (inconsistent arrays, bad indices)."""


@dataclass(frozen=True)
class TriangleMesh:
    """A triangulated polygon mesh.

    Attributes
    ----------
    points : (n, 3) float64
    triangles : (m, 3) int64
        Right-handed winding.
    triangle_face : (m,) int64
        Index of the polygon each triangle came from.
    face_count : int
        Number of polygons of the original mesh.
    """

    points: np.ndarray
    triangles: np.ndarray
    triangle_face: np.ndarray
    face_count: int

    @property
    def point_count(self) -> int:
        return int(self.points.shape[0])

    @property
    def triangle_count(self) -> int:
        return int(self.triangles.shape[0])

    @classmethod
    def from_polygons(cls, points, face_vertex_counts, face_vertex_indices,
                      left_handed: bool = False) -> "TriangleMesh":
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise MeshError(f"points must be (n, 3), got {points.shape}")
        triangles, triangle_face = triangulate(face_vertex_counts, face_vertex_indices,
                                               point_count=len(points), left_handed=left_handed)
        return cls(points, triangles, triangle_face, int(len(face_vertex_counts)))

    @classmethod
    def from_triangles(cls, points, triangles) -> "TriangleMesh":
        points = np.asarray(points, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        _check_indices(triangles, len(points))
        return cls(points, triangles, np.arange(len(triangles), dtype=np.int64), len(triangles))


def _check_indices(indices: np.ndarray, point_count: int) -> None:
    if indices.size and (indices.min() < 0 or indices.max() >= point_count):
        bad = int(np.flatnonzero((indices < 0) | (indices >= point_count))[0])
        raise MeshError(f"vertex index {int(indices.flat[bad])} out of range [0, {point_count})")


def triangulate(face_vertex_counts, face_vertex_indices, point_count: int | None = None,
                left_handed: bool = False):
    """Fan-triangulate polygons from each face's first vertex.

    Parameters
    ----------
    face_vertex_counts : (f,) int
        Vertices per polygon; polygons with fewer than 3 give no triangle.
    face_vertex_indices : (sum(counts),) int
    point_count : int, optional
        When given, indices are checked against it.
    left_handed : bool
        USD ``orientation = "leftHanded"``: the winding is reversed so that the
        returned triangles are right-handed.

    Returns
    -------
    triangles : (m, 3) int64
    triangle_face : (m,) int64
    """
    counts = np.asarray(face_vertex_counts, dtype=np.int64).ravel()
    indices = np.asarray(face_vertex_indices, dtype=np.int64).ravel()
    if counts.size and counts.min() < 0:
        raise MeshError("faceVertexCounts has a negative count")
    if counts.sum() != indices.size:
        raise MeshError(f"faceVertexCounts sums to {int(counts.sum())} but faceVertexIndices "
                        f"has {indices.size} entries")
    if point_count is not None:
        _check_indices(indices, point_count)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    fan = np.maximum(counts - 2, 0)
    triangle_face = np.repeat(np.arange(counts.size, dtype=np.int64), fan)
    # k-th triangle of a face: (first, first + k + 1, first + k + 2).
    fan_starts = np.concatenate([[0], np.cumsum(fan)[:-1]]).astype(np.int64)
    k = np.arange(triangle_face.size, dtype=np.int64) - np.repeat(fan_starts, fan)
    first = starts[triangle_face]
    triangles = np.stack([indices[first], indices[first + k + 1], indices[first + k + 2]], axis=1)
    if left_handed:
        triangles = triangles[:, [0, 2, 1]]
    return triangles, triangle_face


def triangle_corners(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Corner positions, ``(..., m, 3, 3)`` indexed [triangle, corner, xyz].

    ``points`` may carry leading batch axes: ``(..., n, 3)``.
    """
    return points[..., triangles, :]


def triangle_cross(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unnormalised normals (v2 - v1) x (v3 - v1), ``(..., m, 3)``."""
    return np.moveaxis(triangle_cross_components(points, triangles), 0, -1)


def triangle_cross_components(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``triangle_cross`` laid out by component, ``(3, ..., m)``.

    Gathers and products run on contiguous coordinate rows, several times
    faster than gathering ``(..., m, 3, 3)`` corners.
    """
    points = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    if points.ndim == 3 and len(points) > _CROSS_CHUNK:
        # Many shapes: a few at a time, on the thread pool.
        out = np.empty((3, len(points), len(tri)))

        def chunk(start):
            out[:, start:start + _CROSS_CHUNK] = triangle_cross_components(points[start:start + _CROSS_CHUNK], tri)
        map_threads(chunk, range(0, len(points), _CROSS_CHUNK))
        return out
    return cross_components(*edge_components(np.ascontiguousarray(np.moveaxis(points, -1, 0)), tri))


_CROSS_CHUNK = 4


def edge_components(coordinates: np.ndarray, triangles: np.ndarray, out=None):
    """Edges ``v2 - v1`` and ``v3 - v1`` of every triangle, laid out by component.

    ``coordinates`` is ``(3, ..., n)`` (x, y, z rows of the points); returns two
    ``(3, ..., m)`` arrays (into ``out``, a pair of them, when given).
    """
    return corner_edges(coordinates, corner_rows(triangles), out)


def corner_rows(triangles: np.ndarray) -> np.ndarray:
    """The triangles' corner indices as contiguous rows, ``(3, m) int64`` (fast gathers)."""
    return np.ascontiguousarray(np.asarray(triangles, dtype=np.int64).T)


def corner_edges(coordinates: np.ndarray, rows: np.ndarray, out=None, corner: np.ndarray | None = None):
    """``edge_components`` from ``corner_rows`` ``(3, m)``, into ``out`` and ``corner`` buffers when given.

    Gathering into a preallocated buffer is ~4x faster than into a fresh array at 295k
    triangles (the indices are in range, so ``mode="clip"`` changes nothing and skips the
    copy numpy makes for ``out`` in its default mode).
    """
    shape = coordinates.shape[:-1] + (rows.shape[1],)
    e1, e2 = (np.empty(shape), np.empty(shape)) if out is None else out
    corner = np.empty(shape) if corner is None else corner
    np.take(coordinates, rows[0], axis=-1, out=corner, mode="clip")
    np.take(coordinates, rows[1], axis=-1, out=e1, mode="clip")
    e1 -= corner
    np.take(coordinates, rows[2], axis=-1, out=e2, mode="clip")
    e2 -= corner
    return e1, e2


def cross_components(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """Cross products of vectors laid out by component, ``(3, ...)`` each (into ``out`` when given)."""
    if out is None:
        out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    scratch = np.empty(out.shape[1:]) if scratch is None else scratch
    for c in range(3):
        i, j = (c + 1) % 3, (c + 2) % 3
        np.multiply(a[i], b[j], out=out[c])
        np.multiply(a[j], b[i], out=scratch)
        out[c] -= scratch
    return out


def reversed_normals(rest_points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray,
                     rotations: np.ndarray | None = None, rest_cross: np.ndarray | None = None) -> np.ndarray:
    """Triangles whose normal points against the neutral's, ``(k, m) bool`` for ``(k, n, 3)`` offsets.

    With ``rotations`` ``(k, 3, 3)`` (deformed ~ R rest), the deformed normal n' is turned
    back first and compared as ``(R^T n') . n``. Degenerate rest triangles never count.
    ``rest_cross`` ``(3, m)``: ``triangle_cross_components(rest_points, triangles)`` when the
    caller keeps it for the mesh.
    Shapes go a few at a time (on the thread pool) and triangles in blocks, so that the
    temporaries are a few MB that stay in cache instead of ~20 ``(k, m)`` fresh arrays;
    every value is computed with the same operations in the same order as on the whole
    arrays, so the masks are the same bits.
    """
    rest = np.asarray(rest_points, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    k, m = len(offsets), len(tri)
    out = np.empty((k, m), dtype=bool)
    if rest_cross is None:
        rest_cross = cross_components(*edge_components(np.ascontiguousarray(rest.T), tri))  # (3, m)
    rest_live = np.any(rest_cross != 0, axis=0)

    rows = corner_rows(tri)

    def chunk(start):
        shapes = slice(start, min(start + _CROSS_CHUNK, k))
        coords = np.ascontiguousarray(np.moveaxis(rest[None] + offsets[shapes], -1, 0))    # (3, b, n)
        # Buffers for one block, reused by every block.
        size = min(m, _TRIANGLE_BLOCK)
        e1, e2, corner, normal = (np.empty((3, coords.shape[1], size)) for _ in range(4))
        scratch = np.empty(normal.shape[1:])
        for first in range(0, m, _TRIANGLE_BLOCK):
            block = slice(first, min(first + _TRIANGLE_BLOCK, m))
            cut = block.stop - block.start
            edges = corner_edges(coords, rows[:, block], (e1[..., :cut], e2[..., :cut]), corner[..., :cut])
            turned = cross_components(*edges, out=normal[..., :cut], scratch=scratch[..., :cut])  # (3, b, cut)
            if rotations is not None:
                turned = np.einsum("kij,ikm->jkm", rotations[shapes], turned)
            r = rest_cross[:, block]
            alignment = turned[0] * r[0]
            alignment += turned[1] * r[1]
            alignment += turned[2] * r[2]
            np.logical_and(alignment < 0, rest_live[block], out=out[shapes, block])
    map_threads(chunk, range(0, k, _CROSS_CHUNK))
    return out


#: Triangles per block of ``reversed_normals``; timed on the subdivided ICT face (37k, 148k points).
_TRIANGLE_BLOCK = 8192


def touching_triangles(inside: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``(..., m) bool``: the triangles with a corner among the ``inside`` points ``(..., n) bool``.

    By corner rather than ``inside[..., triangles].any(-1)``: numpy reduces a short last axis
    slowly (the same booleans).
    """
    touched = inside[..., triangles[:, 0]] | inside[..., triangles[:, 1]]
    touched |= inside[..., triangles[:, 2]]
    return touched


def vector_lengths(vectors: np.ndarray) -> np.ndarray:
    """Euclidean lengths of ``(..., 3)`` vectors, ``(...)``: the bits of ``np.linalg.norm(axis=-1)``.

    ``(x0 x0 + x1 x1) + x2 x2`` adds in the order numpy's reduction does, with no
    ``(..., 3)`` temporary and no strided reduction over a length-3 axis: 0.70 -> 0.15 s
    for 53 shapes at 148k points (the locality pass takes two of these per batch).
    """
    vectors = np.asarray(vectors, dtype=np.float64)
    out = vectors[..., 0] * vectors[..., 0]
    out += vectors[..., 1] * vectors[..., 1]
    out += vectors[..., 2] * vectors[..., 2]
    return np.sqrt(out, out=out) if np.ndim(out) else np.sqrt(out)


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangle areas, ``(..., m)``."""
    return 0.5 * np.linalg.norm(triangle_cross(points, triangles), axis=-1)


def triangle_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals, ``(..., m, 3)``; zero for degenerate triangles."""
    cross = triangle_cross(points, triangles)
    length = np.linalg.norm(cross, axis=-1, keepdims=True)
    return np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)


def triangle_centroids(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Centroids, ``(..., m, 3)``."""
    return triangle_corners(points, triangles).mean(axis=-2)


def mean_edge_length(points: np.ndarray, triangles: np.ndarray) -> float:
    c = triangle_corners(points, triangles)
    edges = c[:, [1, 2, 0], :] - c
    return float(np.linalg.norm(edges, axis=-1).mean()) if len(triangles) else 0.0


def bounding_box_diagonal(points: np.ndarray) -> float:
    if len(points) == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def degenerate_triangles(points: np.ndarray, triangles: np.ndarray,
                         relative_area: float = tolerances.DEGENERATE_AREA) -> np.ndarray:
    """Mask of triangles with a repeated vertex or (near-)zero area, ``(m,) bool``.

    The area threshold is relative to the squared mean edge length, so it does
    not depend on the mesh's units.
    """
    repeated = ((triangles[:, 0] == triangles[:, 1]) | (triangles[:, 1] == triangles[:, 2])
                | (triangles[:, 2] == triangles[:, 0]))
    scale = mean_edge_length(points, triangles) ** 2
    tiny = triangle_areas(points, triangles) <= relative_area * max(scale, np.finfo(float).tiny)
    return repeated | tiny


def vertex_triangle_incidence(triangles: np.ndarray, point_count: int) -> sp.csr_matrix:
    """Sparse ``(n, m)`` matrix with 1 where a vertex is a corner of a triangle."""
    m = len(triangles)
    rows = triangles.ravel()
    cols = np.repeat(np.arange(m), 3)
    return sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(point_count, m))


def vertex_components(triangles: np.ndarray, point_count: int):
    """Connected components of the vertex graph (isolated vertices are their own).

    Returns
    -------
    count : int
    labels : (n,) int64
    """
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                          shape=(point_count, point_count))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels.astype(np.int64)


def triangle_adjacency(triangles: np.ndarray) -> np.ndarray:
    """Pairs of triangles that share an edge, ``(p, 2) int64`` with i < j.

    Non-manifold edges (shared by more than two triangles) give every pair
    among their triangles.
    """
    m = len(triangles)
    half = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    owner = np.tile(np.arange(m), 3)
    key = np.sort(half, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner = key[order], owner[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    # Consecutive equal edges pair up; a run of three or more gives chained pairs,
    # which connects every triangle of a non-manifold fan.
    pairs = np.stack([owner[:-1][same], owner[1:][same]], axis=1)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)
