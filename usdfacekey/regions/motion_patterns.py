"""The ``patterns`` segmenter (default of ``usdfacekey regions``), no pxr.

Per face the log-gradient magnitude of every shape's plain transfer, each
shape normalised by its 99th percentile and square-rooted, smoothed over
``SMOOTH_PASSES`` rings; faces below ``REST_LEVEL`` are ``rest``; k-means
(farthest-point init from the most active face) on the row-normalised pattern
of *which* shapes move a face; left/right split by x about the bounding-box
midline when each side holds ``SPLIT_SHARE``; one connected patch per label,
pieces and labels under ``MIN_SHARE`` of the faces join the neighbour sharing
most edges.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..engine.gradients import deformation_gradients, inverse_frames
from ..engine.weights import log_gradient_features
from . import DEFAULT_COUNT
from .kmeans import kmeans
from .patches import one_patch_per_label
from .segmentation import Segmentation, face_adjacency, group_of

#: constants of :func:`segment_motion_patterns`
REST_LEVEL = 0.08
SPLIT_SHARE = 0.15
MIN_SHARE = 0.005
SMOOTH_PASSES = 3


def _pattern_features(points, triangles, triangle_face, face_count, offsets) -> np.ndarray:
    """``(f, k)`` per-face log-gradient magnitude of each shape's offsets."""
    inverse = inverse_frames(points, triangles)
    per_face = np.zeros((face_count, len(offsets)))
    counts = np.bincount(triangle_face, minlength=face_count).astype(np.float64)
    for start in range(0, len(offsets), 8):    # chunks keep memory small
        g = deformation_gradients(inverse, points[None] + offsets[start:start + 8], triangles)
        mag = np.linalg.norm(log_gradient_features(g), axis=-1)        # (c, m)
        for j in range(mag.shape[0]):
            per_face[:, start + j] = np.bincount(triangle_face, weights=mag[j], minlength=face_count)
    return per_face / np.maximum(counts, 1)[:, None]


def segment_motion_patterns(points, triangles, triangle_face, face_count, offsets, shape_names, count=None,
                            face_centroids=None) -> Segmentation:
    """Segment the faces of a mesh by the motion of ``offsets`` ``(k, n, 3)`` (plain transfers)."""
    count = DEFAULT_COUNT if count is None else int(count)
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    triangle_face = np.asarray(triangle_face, dtype=np.int64)
    feats = _pattern_features(points, triangles, triangle_face, face_count, np.asarray(offsets))
    scale = np.percentile(feats, 99, axis=0)
    feats = np.sqrt(feats / np.where(scale > 0, scale, 1.0))
    pairs = face_adjacency(triangles, triangle_face)
    if len(pairs):
        adj = sp.coo_matrix((np.ones(2 * len(pairs)), (np.r_[pairs[:, 0], pairs[:, 1]],
                                                       np.r_[pairs[:, 1], pairs[:, 0]])),
                            shape=(face_count, face_count)).tocsr()
        adj = adj + sp.identity(face_count, format="csr")
        norm = np.asarray(adj.sum(axis=1)).ravel()
        for _ in range(SMOOTH_PASSES):
            feats = (adj @ feats) / norm[:, None]
    activity = feats.max(axis=1) if feats.size else np.zeros(face_count)
    moving = activity >= REST_LEVEL
    labels = np.full(face_count, -1, dtype=np.int64)
    if face_centroids is None:
        face_centroids = np.zeros((face_count, 3))
        np.add.at(face_centroids, triangle_face, points[triangles].mean(axis=1))
        face_centroids /= np.maximum(np.bincount(triangle_face, minlength=face_count), 1)[:, None]
    midline = 0.5 * (points[:, 0].min() + points[:, 0].max())
    width = np.ptp(points[:, 0]) or 1.0
    left = face_centroids[:, 0] >= midline
    next_label = 1     # 0 is rest
    if moving.any():
        x = feats[moving]
        x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        clusters = kmeans(x, count, int(np.argmax(activity[moving])))
        idx = np.flatnonzero(moving)
        for c in np.unique(clusters):
            members = idx[clusters == c]
            share = left[members].mean()
            if min(share, 1 - share) >= SPLIT_SHARE:
                labels[members[left[members]]] = next_label
                labels[members[~left[members]]] = next_label + 1
                next_label += 2
            else:
                labels[members] = next_label
                next_label += 1
    labels[~moving] = 0
    if len(pairs):
        labels = one_patch_per_label(labels, pairs, max(1, int(MIN_SHARE * face_count)))
    used = np.unique(labels)
    remap = {int(v): i for i, v in enumerate(used)}
    labels = np.array([remap[int(v)] for v in labels], dtype=np.int64)
    # names
    groups = np.array([group_of(n) for n in shape_names])
    names = []
    for i, v in enumerate(used):
        members = labels == i
        if v == 0:
            names.append("rest")
            continue
        # enrichment: the group's mean motion here over its mean motion on all moving faces
        score = {g: float(feats[members][:, groups == g].mean() /
                          max(feats[labels > 0][:, groups == g].mean(), 1e-12)) for g in set(groups)}
        group = max(sorted(score), key=lambda g: score[g])
        off = (face_centroids[members, 0].mean() - midline) / width
        side = "Left" if off > 0.05 else ("Right" if off < -0.05 else "")
        names.append(group + side)
    seen = {}
    unique = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        unique.append(n if seen[n] == 1 else f"{n}{seen[n]}")
    return Segmentation(labels, unique, {"count": count, "midline_x": float(midline),
                                         "rest_level": REST_LEVEL})
