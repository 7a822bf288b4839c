"""Normal offsets of a generated shape for a mesh with authored per-point normals.

UsdSkel adds a BlendShape's ``normalOffsets`` (weighted like its point ``offsets``) to the
mesh's authored normals when those are per point (``vertex``/``varying``). The authored
normals need not be the mesh's computed normals (an artist's or a DCC's custom normals), so
they are not recomputed: each authored normal ``a`` is turned by the smallest rotation ``R``
that takes the rest shape's computed normal ``c0`` of its point to the deformed shape's
``c1``, and the offset is ``R a - a``. This keeps what the authored normals add to the
computed ones (a unit normal stays unit) and is exactly the deformed computed normal where
the authored normal equals the computed one.

Computed normals are the area-weighted sum of the point's triangle normals (the smooth
normals USD's renderers compute for a mesh without authored normals).
"""

from __future__ import annotations

import numpy as np

from .mesh import triangle_cross

#: Below this, ``|c0|``, ``|c1|`` (area-weighted sums) or ``1 + c0.c1`` count as zero: a point
#: of no triangle of non-zero area, or a normal turned by 180 degrees.
TINY = 1e-12


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit area-weighted normals, ``(n, 3)`` for ``points (n, 3)`` and ``triangles (m, 3)``;
    zero rows where a point has no triangle of non-zero area."""
    cross = triangle_cross(np.asarray(points, dtype=np.float64), triangles)         # (m, 3)
    n = len(points)
    corners = np.asarray(triangles).ravel()
    summed = np.stack([np.bincount(corners, weights=np.repeat(cross[:, k], 3), minlength=n)
                       for k in range(3)], axis=1)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    return np.divide(summed, length, out=np.zeros_like(summed), where=length > TINY)


def rotate_between(a: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """``a (n, 3)`` turned by the smallest rotation taking unit ``c0`` to unit ``c1`` (row-wise,
    Rodrigues' formula); rows where ``c0`` or ``c1`` is zero, or ``c1 = -c0``, are left as they are."""
    v = np.cross(c0, c1)
    c = np.einsum("ij,ij->i", c0, c1)
    ok = (np.einsum("ij,ij->i", c0, c0) > 0.5) & (np.einsum("ij,ij->i", c1, c1) > 0.5) & (1.0 + c > TINY)
    scale = np.divide(np.einsum("ij,ij->i", v, a), 1.0 + c, out=np.zeros_like(c), where=ok)
    turned = a * c[:, None] + np.cross(v, a) + v * scale[:, None]
    return np.where(ok[:, None], turned, a)


def normal_offsets(rest_points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray,
                   normals: np.ndarray, rest_normals: np.ndarray | None = None) -> np.ndarray:
    """``normalOffsets (n, 3)`` of the shape ``offsets (n, 3)`` for the authored ``normals (n, 3)``.

    ``rest_normals`` (the computed normals of ``rest_points``) may be passed when several
    shapes of one mesh are done.
    """
    rest = np.asarray(rest_points, dtype=np.float64)
    a = np.asarray(normals, dtype=np.float64)
    c0 = vertex_normals(rest, triangles) if rest_normals is None else rest_normals
    c1 = vertex_normals(rest + np.asarray(offsets, dtype=np.float64), triangles)
    return rotate_between(a, c0, c1) - a
