"""The ``segment`` segmenter: k-means of per-triangle log-gradient features (no pxr).

Every target triangle gets a feature vector: the log-space features
(rotation vector and log stretch, ``weights.log_gradient_features``) of its
deformation gradient under every transferred source expression, scaled by
sqrt(area). Triangles that barely move in any expression form the ``rest``
region. The moving ones are clustered by k-means (deterministic: farthest-point
initialisation from the most moving triangle, fixed iteration count) on the
leading principal components; clusters are then split into left / right by
the sign of the centroid x (about the mesh's mid-plane), cut into
edge-connected patches, and pieces smaller than ``min_faces`` are merged into
the neighbouring region they share most edges with. Output is per polygon
(majority of its triangles).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..engine.gradients import deformation_gradients, inverse_frames
from ..engine.mesh import degenerate_triangles, triangle_adjacency, triangle_areas, triangle_centroids
from ..engine.weights import log_gradient_features
from .kmeans import kmeans
from .patches import split_and_merge_small
from .segmentation import Segmentation, name_regions


def motion_features(gradients: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """``(m, 6E)`` per-triangle features from ``(E, m, 3, 3)`` gradients."""
    f = log_gradient_features(gradients)                 # (E, m, 6)
    return f.transpose(1, 0, 2).reshape(f.shape[1], -1)


def segment_regions(points: np.ndarray, triangles: np.ndarray, triangle_face: np.ndarray, face_count: int,
                    transfer_gradients: np.ndarray, count: int = 6, rest_fraction: float = 0.05,
                    min_faces: int | None = None, components: int = 12, split_left_right: bool = True):
    """Per-face region ids and names from how the target moves.

    Parameters
    ----------
    points, triangles : target neutral
    triangle_face : (m,) polygon of each triangle; face_count : number of polygons
    transfer_gradients : (E, m, 3, 3) gradients of the transferred source expressions
    count : k-means clusters among moving triangles (before left/right split)
    rest_fraction : triangles whose motion norm is below this fraction of the 95th
        percentile are "rest"
    min_faces : smallest patch (default 1% of the polygons)

    Returns
    -------
    face_regions : (face_count,) int
    region_names : list of str (``rest`` first)
    """
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    m = len(triangles)
    feats = motion_features(transfer_gradients, None)
    motion = np.linalg.norm(feats, axis=1)
    moving = motion > rest_fraction * max(np.percentile(motion, 95), 1e-300)
    labels = np.zeros(m, dtype=np.int64)
    if moving.sum() >= count:
        x = feats[moving] * np.sqrt(triangle_areas(points, triangles)[moving])[:, None]
        x = x / max(np.sqrt(np.mean(np.sum(x ** 2, axis=1))), 1e-300)
        x = x - x.mean(axis=0)
        u, s, _ = np.linalg.svd(x, full_matrices=False)
        reduced = u[:, :components] * s[:components]
        labels[moving] = 1 + kmeans(reduced, count)
    if split_left_right:
        centroids = triangle_centroids(points, triangles)
        mid = 0.5 * (points[:, 0].max() + points[:, 0].min())
        side = centroids[:, 0] > mid
        new = labels * 2 + side
        new[labels == 0] = 0
        labels = new
    pairs = triangle_adjacency(triangles)
    if min_faces is None:
        min_faces = max(1, int(0.01 * face_count))
    tri_per_face = np.bincount(triangle_face, minlength=face_count).astype(np.float64)
    face_weight = 1.0 / np.maximum(tri_per_face[triangle_face], 1)
    merged = split_and_merge_small(labels, pairs, face_weight, float(min_faces))
    # Name each final patch by its majority original label.
    final_names = []
    for r in range(int(merged.max()) + 1):
        base = np.bincount(labels[merged == r]).argmax()
        if base == 0:
            final_names.append("rest")
        elif split_left_right:
            final_names.append(f"motion{(base - 2) // 2 + 1}{'Left' if base % 2 else 'Right'}")
        else:
            final_names.append(f"motion{base}")
    # Unique names (patches of the same label get a suffix).
    seen, unique = {}, []
    for name in final_names:
        seen[name] = seen.get(name, 0) + 1
        unique.append(name if seen[name] == 1 else f"{name}_{seen[name]}")
    # Per face: majority over its triangles.
    votes = sp.csr_matrix((np.ones(m), (triangle_face, merged)), shape=(face_count, len(unique)))
    face_regions = np.asarray(votes.argmax(axis=1)).ravel().astype(np.int64)
    return face_regions, unique


def segment_by_gradients(points, triangles, triangle_face, face_count, offsets, shape_names,
                         count: int = 6) -> Segmentation:
    """The registry's form of :func:`segment_regions`: gradients of ``offsets (k, n, 3)``, named regions."""
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    grads = deformation_gradients(inverse_frames(points, triangles, degenerate_triangles(points, triangles)),
                                  points[None] + np.asarray(offsets), triangles)
    face_regions, names = segment_regions(points, triangles, triangle_face, face_count, grads, count=count)
    names = name_regions(points, triangles, triangle_face, face_count, face_regions, names, offsets, shape_names)
    return Segmentation(np.asarray(face_regions, dtype=np.int64), names, {"count": int(count)})
