"""Automatic regions: segment the target's faces by how they move (no pxr).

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
from scipy.sparse.csgraph import connected_components

from ..engine.mesh import triangle_adjacency, triangle_areas, triangle_centroids
from ..engine.weights import log_gradient_features


def motion_features(gradients: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """``(m, 6E)`` per-triangle features from ``(E, m, 3, 3)`` gradients."""
    f = log_gradient_features(gradients)                 # (E, m, 6)
    return f.transpose(1, 0, 2).reshape(f.shape[1], -1)


def kmeans(x: np.ndarray, count: int, iterations: int = 30, seed_index: int | None = None):
    """Deterministic k-means: farthest-point init, Lloyd iterations. Returns labels ``(N,)``."""
    n = len(x)
    count = max(1, min(count, n))
    first = int(np.argmax(np.linalg.norm(x, axis=1))) if seed_index is None else seed_index
    centers = [x[first]]
    dist = np.sum((x - centers[0]) ** 2, axis=1)
    for _ in range(1, count):
        nxt = int(np.argmax(dist))
        centers.append(x[nxt])
        dist = np.minimum(dist, np.sum((x - x[nxt]) ** 2, axis=1))
    centers = np.array(centers)
    labels = np.zeros(n, dtype=np.int64)
    for _ in range(iterations):
        d = (np.sum(x ** 2, axis=1)[:, None] - 2 * x @ centers.T + np.sum(centers ** 2, axis=1)[None])
        labels = np.argmin(d, axis=1)
        for c in range(count):
            members = labels == c
            if members.any():
                centers[c] = x[members].mean(axis=0)
    return labels


def _patches(labels: np.ndarray, pairs: np.ndarray, m: int) -> np.ndarray:
    """Split every label into edge-connected patches; returns new labels."""
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    p = pairs[same]
    graph = sp.coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    return comp.astype(np.int64)


def _merge_small(labels: np.ndarray, pairs: np.ndarray, weights: np.ndarray, min_size: float) -> np.ndarray:
    """Merge patches whose (face-count) size is below ``min_size`` into their most-shared neighbour."""
    labels = labels.copy()
    for _ in range(50):
        _, labels = np.unique(labels, return_inverse=True)
        size = np.bincount(labels, weights=weights)
        small = np.flatnonzero(size < min_size)
        if not small.size:
            break
        target = small[np.argmin(size[small])]
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        border = np.concatenate([b[a == target], a[b == target]])
        border = border[border != target]
        if not border.size:
            labels[labels == target] = labels[labels != target][0] if (labels != target).any() else target
            continue
        labels[labels == target] = np.bincount(border).argmax()
    _, labels = np.unique(labels, return_inverse=True)
    return labels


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
    patches = _patches(labels, pairs, m)
    if min_faces is None:
        min_faces = max(1, int(0.01 * face_count))
    tri_per_face = np.bincount(triangle_face, minlength=face_count).astype(np.float64)
    face_weight = 1.0 / np.maximum(tri_per_face[triangle_face], 1)
    merged = _merge_small(patches, pairs, face_weight, float(min_faces))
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
