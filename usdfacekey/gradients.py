"""Per-triangle deformation gradients (Sumner & Popovic 2004, section 3).

A triangle (v1, v2, v3) gets a fourth vertex off its plane,
``v4 = v1 + n / sqrt(|n|)`` with ``n = (v2 - v1) x (v3 - v1)``, and the frame
``V = [v2 - v1, v3 - v1, v4 - v1]`` (columns). The deformation gradient from a
rest triangle to a deformed one is ``Q = V' V^-1``, a full 3x3 matrix that
includes how the normal turns and stretches.

Everything is batched over triangles and, where useful, over expressions:
frames are ``(..., m, 3, 3)``.
"""

from __future__ import annotations

import numpy as np

from .mesh import triangle_corners


def triangle_frames(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Sumner's frames ``V = [v2-v1, v3-v1, v4-v1]`` as columns, ``(..., m, 3, 3)``.

    ``points`` is ``(..., n, 3)``; degenerate triangles give singular frames.
    """
    c = triangle_corners(points, triangles)
    e1 = c[..., 1, :] - c[..., 0, :]
    e2 = c[..., 2, :] - c[..., 0, :]
    n = np.cross(e1, e2)
    length = np.sqrt(np.linalg.norm(n, axis=-1, keepdims=True))
    e3 = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return np.stack([e1, e2, e3], axis=-1)


def inverse_frames(rest_points: np.ndarray, triangles: np.ndarray,
                   degenerate: np.ndarray | None = None) -> np.ndarray:
    """``V^-1`` of the rest frames, ``(m, 3, 3)``; identity where degenerate.

    Degenerate triangles (``degenerate`` mask, see ``mesh.degenerate_triangles``)
    have no inverse; their entry is the identity so that batched products stay
    finite, and callers must treat their gradients as undefined (``mesh`` and
    ``transfer`` exclude them from the energy).
    """
    frames = triangle_frames(rest_points, triangles)
    if degenerate is None:
        degenerate = np.abs(np.linalg.det(frames)) <= 0
    safe = np.where(degenerate[:, None, None], np.eye(3), frames)
    return np.linalg.inv(safe)


def deformation_gradients(inverse_rest_frames: np.ndarray, deformed_points: np.ndarray,
                          triangles: np.ndarray) -> np.ndarray:
    """Gradients ``Q = V' V^-1`` of deformed meshes, ``(..., m, 3, 3)``.

    Parameters
    ----------
    inverse_rest_frames : (m, 3, 3)
        From ``inverse_frames`` of the rest mesh.
    deformed_points : (..., n, 3)
        One or a batch of deformed copies of the rest mesh.
    triangles : (m, 3)
    """
    deformed_points = np.asarray(deformed_points, dtype=np.float64)
    if deformed_points.ndim == 2:
        return triangle_frames(deformed_points, triangles) @ inverse_rest_frames
    batch = deformed_points.reshape((-1,) + deformed_points.shape[-2:])
    out = np.empty((len(batch), len(triangles), 3, 3))
    # A few shapes at a time keep the temporaries in cache (measured 1.6x faster
    # than all 53 ICT shapes at once).
    for start in range(0, len(batch), _GRADIENT_CHUNK):
        stop = start + _GRADIENT_CHUNK
        out[start:stop] = triangle_frames(batch[start:stop], triangles) @ inverse_rest_frames
    return out.reshape(deformed_points.shape[:-2] + (len(triangles), 3, 3))


_GRADIENT_CHUNK = 4


def gradients_between(rest_points: np.ndarray, deformed_points: np.ndarray,
                      triangles: np.ndarray, degenerate: np.ndarray | None = None) -> np.ndarray:
    """One-shot ``deformation_gradients`` from rest and deformed points."""
    return deformation_gradients(inverse_frames(rest_points, triangles, degenerate),
                                 deformed_points, triangles)
