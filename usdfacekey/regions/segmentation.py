"""What a segmenter returns, and the readable names of its regions (no pxr).

``name_regions`` names a region by the ARKit group (``brow``, ``eye``,
``cheek``, ``nose``, ``mouth``, ``jaw``) whose shapes move it most relative to
their motion elsewhere, plus ``Left``/``Right`` off the midline (+x is the
character's left, as in the shared data); ``rest`` stays ``rest``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..engine.gradients import deformation_gradients, inverse_frames
from ..engine.mesh import triangle_adjacency
from ..engine.weights import log_gradient_features

GROUPS = ("brow", "eye", "cheek", "nose", "mouth", "jaw")


@dataclass
class Segmentation:
    face_regions: np.ndarray       # (f,) int
    region_names: list
    info: dict = field(default_factory=dict)

    def counts(self) -> dict:
        return {n: int(np.sum(self.face_regions == i)) for i, n in enumerate(self.region_names)}


def face_adjacency(triangles, triangle_face) -> np.ndarray:
    """Pairs of faces sharing an edge (from triangle adjacency), ``(p, 2)`` with i < j."""
    pairs = np.asarray(triangle_face)[triangle_adjacency(np.asarray(triangles))]
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


def name_regions(points, triangles, triangle_face, face_count, face_regions, region_names, offsets,
                 shape_names):
    """Readable names: the ARKit group whose shapes move the region most relative to their
    motion elsewhere, plus ``Left``/``Right`` off the midline; ``rest`` stays ``rest``."""
    inverse = inverse_frames(points, triangles)
    counts = np.maximum(np.bincount(triangle_face, minlength=face_count), 1).astype(np.float64)
    feats = np.zeros((face_count, len(offsets)))
    for start in range(0, len(offsets), 8):
        g = deformation_gradients(inverse, points[None] + offsets[start:start + 8], triangles)
        mag = np.linalg.norm(log_gradient_features(g), axis=-1)
        for j in range(mag.shape[0]):
            feats[:, start + j] = np.bincount(triangle_face, weights=mag[j], minlength=face_count) / counts
    scale = np.percentile(feats, 99, axis=0)
    feats = feats / np.where(scale > 0, scale, 1.0)
    centroids = np.zeros((face_count, 3))
    np.add.at(centroids, triangle_face, points[triangles].mean(axis=1))
    centroids /= counts[:, None]
    midline = 0.5 * (points[:, 0].min() + points[:, 0].max())
    width = np.ptp(points[:, 0]) or 1.0
    groups = np.array([group_of(n) for n in shape_names])
    moving = np.array([region_names[r] != "rest" for r in face_regions])
    names = []
    for r, old in enumerate(region_names):
        members = face_regions == r
        if old == "rest" or not members.any() or not moving.any():
            names.append(old)
            continue
        score = {g: float(feats[members][:, groups == g].mean() /
                          max(feats[moving][:, groups == g].mean(), 1e-12)) for g in set(groups)}
        group = max(sorted(score), key=lambda g: score[g])
        off = (centroids[members, 0].mean() - midline) / width
        names.append(group + ("Left" if off > 0.05 else ("Right" if off < -0.05 else "")))
    seen, unique = {}, []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        unique.append(n if seen[n] == 1 else f"{n}{seen[n]}")
    return unique


def group_of(name: str) -> str:
    """The ARKit group of a shape name (``mouthSmileLeft`` -> ``mouth``), else ``region``."""
    m = re.match(r"[a-z]+", name)
    head = m.group(0) if m else name
    for g in GROUPS:
        if head.startswith(g):
            return g
    return "region"
