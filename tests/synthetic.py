"""Small synthetic meshes for property tests (no pxr)."""

from __future__ import annotations

import numpy as np


def grid_patch(rows: int = 8, cols: int = 10, bulge: float = 0.3, quads: bool = True):
    """A gently curved rectangular patch.

    Returns
    -------
    points : (n, 3)
    counts : (f,) faceVertexCounts
    indices : (sum counts,) faceVertexIndices
    """
    u, v = np.meshgrid(np.linspace(-1.0, 1.0, cols), np.linspace(-1.0, 1.0, rows))
    points = np.stack([u.ravel(), v.ravel(), bulge * (1 - u.ravel() ** 2 - 0.5 * v.ravel() ** 2)], axis=1)
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, 1:].ravel(), index[1:, :-1].ravel()
    if quads:
        faces = np.stack([a, b, c, d], axis=1)
        return points, np.full(len(faces), 4), faces.ravel()
    faces = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    return points, np.full(len(faces), 3), faces.ravel()


def smooth_warp(points: np.ndarray, amount: float = 0.15) -> np.ndarray:
    """A smooth, injective warp of a point set (for a 'different character')."""
    x, y, z = points.T
    return np.stack([x * (1 + amount * y), y + amount * np.sin(x), z * (1 + amount) + amount * x * y], axis=1)


def bump_offsets(points: np.ndarray, center, radius: float, direction) -> np.ndarray:
    """A smooth local displacement that vanishes (exactly) outside ``radius``."""
    d = np.linalg.norm(points - np.asarray(center), axis=1) / radius
    falloff = np.where(d < 1, (1 - d ** 2) ** 3, 0.0)
    return falloff[:, None] * np.asarray(direction, dtype=np.float64)[None, :]
