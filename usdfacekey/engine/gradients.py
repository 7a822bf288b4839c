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

from .mesh import corner_edges, corner_rows, cross_components, triangle_corners
from .parallel import map_threads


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
    components = gradient_components(inverse_rest_frames, deformed_points, triangles)
    return np.ascontiguousarray(np.moveaxis(components, -1, -3))


def gradient_components(inverse_rest_frames: np.ndarray, deformed_points: np.ndarray,
                        triangles: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``deformation_gradients`` laid out by component, ``(..., 3, 3, m)``.

    Entry ``[..., c, d, j]`` is ``Q_j[c, d]``. Every step is an elementwise
    operation on contiguous ``(m,)`` rows (structure of arrays), which numpy
    runs several times faster than stacks of 3x3 matrix products. ``out``: a
    C-contiguous ``(..., 3, 3, m)`` float buffer to write (every entry is
    written), e.g. one kept from an earlier batch.
    """
    deformed_points = np.asarray(deformed_points, dtype=np.float64)
    lead = deformed_points.shape[:-2]
    batch = deformed_points.reshape((-1,) + deformed_points.shape[-2:])
    inverse = np.asarray(inverse_rest_frames, dtype=np.float64)           # (m, 3 a, 3 d)
    tri = np.asarray(triangles, dtype=np.int64)
    m = len(tri)
    if out is None:
        out = np.empty((len(batch), 3, 3, m))
    elif out.shape != lead + (3, 3, m) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float64 {lead + (3, 3, m)} array, got {out.dtype} {out.shape}")
    else:
        out = out.reshape((len(batch), 3, 3, m))

    rows = corner_rows(tri)

    def chunk(start):
        coords = np.ascontiguousarray(np.moveaxis(batch[start:start + _GRADIENT_CHUNK], -1, 0))  # (3, b, n)
        b = coords.shape[1]
        q = out[start:start + b]
        # Triangles in blocks, with buffers reused by every block: a few MB that stay in
        # cache instead of ~30-85 MB of fresh (zeroed) pages per shape chunk at 295k triangles.
        size = min(m, _TRIANGLE_BLOCK)
        columns = np.empty((3, 3, b, size))                                 # (3 a, 3 c, b, block)
        corner = np.empty((3, b, size))
        term = np.empty((b, 3, size))
        # The inverse frames by component, one block at a time (a whole (3, 3, m) copy per call
        # was a fresh 21 MB at 295k triangles, 40-200 ms under load).
        inverse_rows = np.empty((3, 3, size))
        for first in range(0, m, _TRIANGLE_BLOCK):
            block = slice(first, min(first + _TRIANGLE_BLOCK, m))
            cut = block.stop - block.start
            cols = frame_columns(coords, rows[:, block], out=columns[..., :cut], corner=corner[..., :cut])
            inv = inverse_rows[..., :cut]
            inv[...] = np.moveaxis(inverse[block], 0, -1)                  # (3 a, 3 d, cut)
            t = term[..., :cut]
            # Q[c, d] = sum_a V'[c, a] V^-1[a, d], added in this order
            for c in range(3):
                qc = q[:, c, :, block]
                np.multiply(cols[0, c][:, None, :], inv[0], out=qc)
                np.multiply(cols[1, c][:, None, :], inv[1], out=t)
                qc += t
                np.multiply(cols[2, c][:, None, :], inv[2], out=t)
                qc += t
    # A few shapes at a time keep the temporaries in cache; the chunks run on a few threads.
    map_threads(chunk, range(0, len(batch), _GRADIENT_CHUNK))
    return out.reshape(lead + (3, 3, m))


def frame_columns(coordinates: np.ndarray, rows: np.ndarray, out: np.ndarray | None = None,
                  corner: np.ndarray | None = None) -> np.ndarray:
    """Sumner's frame columns ``e1, e2, n / sqrt|n|`` by component, ``(3 column, 3 xyz, ..., m)``.

    ``coordinates`` is ``(3, ..., n)`` (x, y, z rows of the points), ``rows`` the
    triangles' ``mesh.corner_rows`` ``(3, m)``; ``out`` and ``corner`` ``(3, ..., m)``,
    when given, are the buffers written (no stacked copy).
    """
    if out is None:
        out = np.empty((3, 3) + coordinates.shape[1:-1] + (rows.shape[1],))
    e1, e2, normal = out[0], out[1], out[2]
    corner_edges(coordinates, rows, (e1, e2), corner)
    cross_components(e1, e2, out=normal)
    # n / sqrt(|n|): divide by |n|^(1/2) = (n.n)^(1/4); degenerate triangles get 0.
    root = np.sqrt(np.sqrt(np.einsum("c...,c...->...", normal, normal)))
    np.divide(normal, root, out=normal, where=root > 0)
    normal[:, root == 0] = 0.0
    return out


def frame_components(frames: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` matrices as contiguous component rows ``(3, 3, m)``."""
    return np.ascontiguousarray(np.moveaxis(np.asarray(frames, dtype=np.float64), 0, -1))


_GRADIENT_CHUNK = 4
#: Triangles per block of ``gradient_components`` (temporaries of ~1.5 MB per shape chunk);
#: timed on the subdivided ICT face at 37k and 148k points.
_TRIANGLE_BLOCK = 8192


def gradients_between(rest_points: np.ndarray, deformed_points: np.ndarray,
                      triangles: np.ndarray, degenerate: np.ndarray | None = None) -> np.ndarray:
    """One-shot ``deformation_gradients`` from rest and deformed points."""
    return deformation_gradients(inverse_frames(rest_points, triangles, degenerate),
                                 deformed_points, triangles)
