"""Per-triangle mappings G = T S^-1 and their flip-free blending.

Following Kaji et al., a mapping is split by polar decomposition G = R U
(R a rotation, U symmetric positive definite). Rotations are blended on the
unit quaternions, stretches in the matrix logarithm, so a blend of valid
mappings always has det > 0:

- rotation, ``"slerp"`` (the method's default): ``R = prod_M slerp(I, q_M, w_M)``
  taken in the training samples' order, left to right
  (``R = R_1^{w_1} R_2^{w_2} ...``);
- rotation, ``"log"``: the order-free ``R = exp(sum_M w_M log R_M)``;
- stretch: ``U = exp(sum_M w_M log U_M)``.

Guard policy: a mapping is *invalid* on a triangle when the transferred
gradient S is singular or inverted (det S <= SINGULAR_DET), when G itself is
inverted or singular (det G <= SINGULAR_DET), or when anything is not finite.
An invalid mapping is replaced by the identity (that training sample leaves
the plain transfer unchanged on that triangle) and is counted; it is never
blended.

Arrays: rotations ``(..., 3, 3)``, quaternions ``(..., 4)`` as (w, x, y, z),
rotation vectors ``(..., 3)`` (axis * angle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import tolerances
from .parallel import map_threads


def polar_decomposition(matrices: np.ndarray):
    """G = R U for every matrix, ``(..., 3, 3)`` each.

    R is the closest rotation when det G > 0 (for det G <= 0 R is a
    reflection: callers must have rejected those). U is symmetric positive
    semi-definite.
    """
    w, s, vt = np.linalg.svd(matrices)
    rotation = w @ vt
    stretch = np.swapaxes(vt, -1, -2) @ (s[..., :, None] * vt)
    return rotation, 0.5 * (stretch + np.swapaxes(stretch, -1, -2))


def quaternion_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) with w >= 0 (shortest arc), ``(..., 4)``.

    Shepperd's method (``_quaternion_components``): pick the largest of the
    four squared components to divide by, so that no branch loses precision.
    """
    r = np.asarray(rotation, dtype=np.float64)
    components = np.moveaxis(r.reshape(-1, 3, 3), 0, -1)                  # (3, 3, N)
    return np.stack(_quaternion_components(components), axis=-1).reshape(r.shape[:-2] + (4,))


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from (not necessarily unit) quaternions, ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    return np.moveaxis(_rotation_components(*np.moveaxis(q, -1, 0)), (0, 1), (-2, -1))


def rotation_vector_from_quaternion(q: np.ndarray) -> np.ndarray:
    """log of a unit quaternion as axis * angle (angle in [0, pi]), ``(..., 3)``."""
    q = np.where(q[..., :1] < 0, -q, q)
    vector = q[..., 1:]
    sin_half = np.linalg.norm(vector, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    # angle / sin(angle/2) -> 2 as the angle -> 0.
    scale = np.divide(angle, sin_half, out=np.full_like(angle, 2.0), where=sin_half > 1e-12)
    return vector * scale


def quaternion_from_rotation_vector(rotvec: np.ndarray) -> np.ndarray:
    """exp of axis * angle as a unit quaternion, ``(..., 4)``."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(angle/2) / angle -> 1/2 as the angle -> 0.
    scale = np.divide(np.sin(half), angle, out=np.full_like(angle, 0.5), where=angle > 1e-12)
    return np.concatenate([np.cos(half), rotvec * scale], axis=-1)


def slerp_from_identity(q: np.ndarray, weight) -> np.ndarray:
    """``slerp(I, q, w) = q^w`` along the shortest arc, ``(..., 4)``."""
    return quaternion_from_rotation_vector(rotation_vector_from_quaternion(q) * np.asarray(weight)[..., None])


def symmetric_log(matrices: np.ndarray) -> np.ndarray:
    """Matrix logarithm of symmetric positive definite matrices, ``(..., 3, 3)``."""
    values, vectors = np.linalg.eigh(matrices)
    return (vectors * np.log(values)[..., None, :]) @ np.swapaxes(vectors, -1, -2)


def symmetric_exp(matrices: np.ndarray) -> np.ndarray:
    """Matrix exponential of symmetric matrices, ``(..., 3, 3)`` (always SPD).

    Computed on the 6 distinct entries by ``symmetric_exp_components``.
    """
    a = np.asarray(matrices, dtype=np.float64)
    flat = a.reshape(-1, 3, 3)
    rows = symmetric_exp_components(np.stack([flat[:, i, j] for i, j in SYMMETRIC_PAIRS]))   # (6, N)
    out = np.stack([np.stack([rows[_SYMMETRIC_INDEX[i][j]] for j in range(3)], axis=-1) for i in range(3)],
                   axis=-2)
    return out.reshape(a.shape)


_EXP_SCALED_NORM = 0.125

#: Rows (triangles) blended at a time: bounds the working set on big meshes. Larger
#: blocks mean fewer numpy calls (on the ICT face, 8192 rows measured 1.3x slower
#: than one block, and threads did not help them).
_BLEND_BLOCK = 32768
_INV_FACTORIALS = 1.0 / np.cumprod(np.concatenate([[1.0], np.arange(1.0, 9.0)]))


def mappings_from_gradients(artist_gradients: np.ndarray, transfer_gradients: np.ndarray):
    """``G = T S^-1`` per training sample and triangle, with the validity mask.

    Parameters
    ----------
    artist_gradients : (K, m, 3, 3)
        T^M, gradients of the artist's samples from the target neutral.
    transfer_gradients : (K, m, 3, 3)
        S^M, gradients of the plain transfers of the same expressions.

    Returns
    -------
    mappings : (K, m, 3, 3)
        G^M; the identity where invalid.
    valid : (K, m) bool
    """
    t = np.moveaxis(np.asarray(artist_gradients, dtype=np.float64), -3, -1)
    s = np.moveaxis(np.asarray(transfer_gradients, dtype=np.float64), -3, -1)
    g, valid = mappings_from_components(t, s)
    return np.ascontiguousarray(np.moveaxis(g, -1, -3)), valid


def mappings_from_components(artist_components: np.ndarray, transfer_components: np.ndarray):
    """``mappings_from_gradients`` laid out by component: ``(K, 3, 3, m)`` in and out, valid ``(K, m)``."""
    t = np.asarray(artist_components, dtype=np.float64)
    s = np.asarray(transfer_components, dtype=np.float64)
    adjugate, det_s = adjugate_components(s)
    invertible = np.isfinite(det_s) & (det_s > tolerances.SINGULAR_DET)
    inverse = adjugate / np.where(invertible, det_s, 1.0)[..., None, None, :]
    g = compose_components(t, inverse)
    det_g = np.where(invertible, determinant_components(t) / np.where(invertible, det_s, 1.0), 0.0)
    valid = invertible & np.isfinite(det_g) & (det_g > tolerances.SINGULAR_DET) & \
        np.all(np.isfinite(g), axis=(-3, -2))
    g = np.where(valid[..., None, None, :], g, np.eye(3)[:, :, None])
    return g, valid


def compose_components(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Products ``a @ b`` of matrices laid out by component, ``(..., 3, 3, m)``."""
    out = a[..., :, 0:1, :] * b[..., 0:1, :, :]
    out += a[..., :, 1:2, :] * b[..., 1:2, :, :]
    out += a[..., :, 2:3, :] * b[..., 2:3, :, :]
    return out


def determinant_components(a: np.ndarray) -> np.ndarray:
    """``det`` of matrices laid out by component, ``(..., 3, 3, m) -> (..., m)``."""
    return (a[..., 0, 0, :] * (a[..., 1, 1, :] * a[..., 2, 2, :] - a[..., 1, 2, :] * a[..., 2, 1, :])
            - a[..., 0, 1, :] * (a[..., 1, 0, :] * a[..., 2, 2, :] - a[..., 1, 2, :] * a[..., 2, 0, :])
            + a[..., 0, 2, :] * (a[..., 1, 0, :] * a[..., 2, 1, :] - a[..., 1, 1, :] * a[..., 2, 0, :]))


def adjugate_components(a: np.ndarray):
    """Adjugate and determinant of matrices laid out by component: ``(..., 3, 3, m)``, ``(..., m)``.

    ``inverse = adjugate / det`` where det != 0.
    """
    adj = np.empty_like(a)
    for i in range(3):
        for j in range(3):
            # adj[i, j] is the cofactor of a[j, i].
            r0, r1 = [r for r in range(3) if r != j]
            c0, c1 = [c for c in range(3) if c != i]
            sign = 1.0 if (i + j) % 2 == 0 else -1.0
            adj[..., i, j, :] = sign * (a[..., r0, c0, :] * a[..., r1, c1, :] - a[..., r0, c1, :] * a[..., r1, c0, :])
    det = a[..., 0, 0, :] * adj[..., 0, 0, :] + a[..., 0, 1, :] * adj[..., 1, 0, :] + \
        a[..., 0, 2, :] * adj[..., 2, 0, :]
    return adj, det


#: Symmetric 3x3 matrices laid out by component keep 6 rows: xx, yy, zz, xy, xz, yz.
SYMMETRIC_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_SYMMETRIC_INDEX = ((0, 3, 4), (3, 1, 5), (4, 5, 2))


def symmetric_to_components(matrices: np.ndarray) -> np.ndarray:
    """Symmetric ``(..., 3, 3, m)`` component layout -> the 6 distinct rows ``(..., 6, m)``."""
    return np.stack([matrices[..., i, j, :] for i, j in SYMMETRIC_PAIRS], axis=-2)


def symmetric_product_components(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for commuting symmetric matrices (e.g. powers of one matrix), ``(6, m)`` each."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for row, (i, j) in enumerate(SYMMETRIC_PAIRS):
        ik, kj = _SYMMETRIC_INDEX[i], _SYMMETRIC_INDEX[j]
        np.multiply(a[ik[0]], b[kj[0]], out=out[row])
        out[row] += a[ik[1]] * b[kj[1]]
        out[row] += a[ik[2]] * b[kj[2]]
    return out


def symmetric_exp_components(log: np.ndarray) -> np.ndarray:
    """Matrix exponential of symmetric matrices as 6 component rows, ``(6, ...) -> (6, ...)``.

    Scaling and squaring with a degree-8 Taylor polynomial (Paterson-Stockmeyer,
    four products): an eigen-decomposition per matrix is several times slower
    and this is the hot path of blending. Every row is scaled by its own power
    of two, to an infinity norm of at most 1/8 (truncation error below 1e-13
    relative), and squared as often as it needs.
    """
    a = np.asarray(log, dtype=np.float64)
    absolute = np.abs(a)
    norm = np.maximum.reduce([absolute[_SYMMETRIC_INDEX[i][0]] + absolute[_SYMMETRIC_INDEX[i][1]] +
                              absolute[_SYMMETRIC_INDEX[i][2]] for i in range(3)])   # infinity norm
    squarings = np.ceil(np.log2(np.maximum(norm, 1e-300) / _EXP_SCALED_NORM)).clip(0)
    x = a * np.exp2(-squarings)
    c = _INV_FACTORIALS
    x2 = symmetric_product_components(x, x)
    x3 = symmetric_product_components(x2, x)
    x4 = symmetric_product_components(x2, x2)
    high = c[8] * x4
    high += c[7] * x3
    high += c[6] * x2
    high += c[5] * x
    high[:3] += c[4]
    result = symmetric_product_components(x4, high)
    result += c[3] * x3
    result += c[2] * x2
    result += x
    result[:3] += 1.0
    most = int(squarings.max()) if squarings.size else 0
    flat_squarings = squarings.ravel()
    for step in range(most):
        # Usually only a few rows need squaring: square just those.
        rows = np.flatnonzero(flat_squarings > step)
        if rows.size == flat_squarings.size:
            result = symmetric_product_components(result, result)
        else:
            flat = result.reshape(6, -1)
            part = flat[:, rows]
            flat[:, rows] = symmetric_product_components(part, part)
    return result


@dataclass(frozen=True)
class PolarMappings:
    """Training mappings in the form blending needs, laid out by component.

    Attributes
    ----------
    rotation_axes : (K, 3, m)
        Unit axes of R (any unit vector where the angle is 0).
    rotation_angles : (K, m)
        Angles of R in [0, pi] (shortest arc).
    log_stretches : (K, 6, m)
        log U as its 6 distinct entries (``SYMMETRIC_PAIRS``).
    valid : (K, m) bool
        False where the guard replaced the mapping by the identity.
    """

    rotation_axes: np.ndarray
    rotation_angles: np.ndarray
    log_stretches: np.ndarray
    valid: np.ndarray

    @classmethod
    def from_mappings(cls, mappings: np.ndarray, valid: np.ndarray | None = None) -> "PolarMappings":
        """From ``(K, m, 3, 3)`` mappings (and an optional ``(K, m)`` validity mask)."""
        return cls.from_components(np.moveaxis(np.asarray(mappings, dtype=np.float64), -3, -1), valid)

    @classmethod
    def from_components(cls, mappings: np.ndarray, valid: np.ndarray | None = None) -> "PolarMappings":
        """From mappings laid out by component, ``(K, 3, 3, m)``."""
        mappings = np.asarray(mappings, dtype=np.float64)
        det = determinant_components(mappings)
        ok = np.isfinite(det) & (det > tolerances.SINGULAR_DET)
        if valid is not None:
            ok &= valid
        mappings = np.where(ok[..., None, None, :], mappings, np.eye(3)[:, :, None])
        shape = mappings.shape[:-3] + (mappings.shape[-1],)
        g = np.moveaxis(mappings, (-3, -2), (0, 1)).reshape(3, 3, -1)      # (3, 3, r), r = K m
        r = g.shape[-1]
        axis, angle = np.empty((3, r)), np.empty(r)
        log_stretch, usable = np.empty((6, r)), np.empty(r, dtype=bool)

        def block(start):
            rows = slice(start, start + _BLEND_BLOCK)
            axis[:, rows], angle[rows], log_stretch[:, rows], usable[rows] = _polar_parts(g[..., rows])
        map_threads(block, range(0, r, _BLEND_BLOCK))
        ok &= usable.reshape(shape)
        lead, m = shape[:-1], shape[-1]
        return cls(np.moveaxis(axis.reshape((3,) + lead + (m,)), 0, -2).copy(), angle.reshape(shape),
                   np.moveaxis(log_stretch.reshape((6,) + lead + (m,)), 0, -2).copy(), ok)

    @property
    def sample_count(self) -> int:
        return int(self.rotation_angles.shape[0])

    @property
    def triangle_count(self) -> int:
        return int(self.rotation_angles.shape[1])

    def subset(self, samples) -> "PolarMappings":
        """The mappings of some training samples only (e.g. all but one, for cross-validation)."""
        return PolarMappings(self.rotation_axes[samples], self.rotation_angles[samples],
                             self.log_stretches[samples], self.valid[samples])

    def blend(self, weights: np.ndarray, rotation: str = "slerp") -> np.ndarray:
        """Blended mappings ``G = R U``.

        Parameters
        ----------
        weights : (..., m, K)
            Weight of each training sample per triangle (any leading batch
            axes, e.g. one per expression).
        rotation : {"slerp", "log"}
            Ordered product of slerps from the identity, or exp of the
            weighted sum of rotation logs.

        Returns
        -------
        (..., m, 3, 3), det > 0.
        """
        weights = np.asarray(weights, dtype=np.float64)
        batch = weights.reshape((-1,) + weights.shape[-2:])
        out = np.empty(batch.shape[:2] + (3, 3))
        for entry in range(len(batch)):
            out[entry] = np.moveaxis(self.blend_components(batch[entry], rotation), -1, 0)
        return out.reshape(weights.shape[:-1] + (3, 3))

    def blend_components(self, weights: np.ndarray, rotation: str = "slerp",
                         right: np.ndarray | None = None) -> np.ndarray:
        """One blend laid out by component: ``(m, K)`` weights -> ``(3, 3, m)``, det > 0.

        Triangles whose weights are all 0 keep the identity without work, and a
        sample enters only the triangles where its weight is not 0. With
        ``right`` ``(3, 3, m)`` (e.g. a transfer's gradients) the result is
        ``G @ right``, formed block by block while the blend is in cache.
        """
        weights = np.asarray(weights, dtype=np.float64)
        k, m = self.sample_count, self.triangle_count
        if weights.shape != (m, k):
            raise ValueError(f"weights must be ({m}, {k}), got {weights.shape}")
        if rotation not in ("slerp", "log"):
            raise ValueError(f"rotation blend must be 'slerp' or 'log', got {rotation!r}")
        active = np.flatnonzero(np.any(weights != 0, axis=1))
        everywhere = len(active) == m
        by_sample = np.ascontiguousarray(weights.T)                         # (K, m)
        if right is None:
            out = np.zeros((3, 3, m))
            out[0, 0] = out[1, 1] = out[2, 2] = 1.0
        else:
            out = np.array(right, dtype=np.float64)
            if out.shape != (3, 3, m):
                raise ValueError(f"right must be (3, 3, {m}), got {out.shape}")
        # Blocks of rows bound the temporaries on big meshes.
        for start in range(0, len(active), _BLEND_BLOCK):
            rows = slice(start, min(start + _BLEND_BLOCK, m)) if everywhere else active[start:start + _BLEND_BLOCK]
            blended = self._blend_rows(by_sample[:, rows], rows, rotation)
            out[..., rows] = blended if right is None else compose_components(blended, out[..., rows])
        return out

    def _blend_rows(self, weights: np.ndarray, rows, rotation: str) -> np.ndarray:
        """Blend ``(K, r)`` weights for the triangles ``rows`` (a slice or an index array), ``(3, 3, r)``."""
        r = weights.shape[1]
        samples = [sample for sample in range(self.sample_count) if np.any(weights[sample] != 0)]
        log_stretch, scratch = np.zeros((6, r)), np.empty((6, r))
        for sample in samples:   # a loop over the K samples, vectorized over triangles
            log_stretch += np.multiply(self.log_stretches[sample][:, rows], weights[sample], out=scratch)
        stretch = symmetric_exp_components(log_stretch)
        if rotation == "log":
            rotvec = np.zeros((3, r))
            for sample in samples:
                rotvec += (weights[sample] * self.rotation_angles[sample, rows]) * self.rotation_axes[sample][:, rows]
            angle = np.sqrt(np.einsum("cr,cr->r", rotvec, rotvec))
            scale = np.divide(np.sin(0.5 * angle), angle, out=np.full_like(angle, 0.5), where=angle > 1e-12)
            q = (np.cos(0.5 * angle), *(rotvec * scale))
        else:
            q = self._slerp_product(weights, samples, rows)
        rotation_matrix = _rotation_components(*q)
        # G = R U with U symmetric.
        out = np.empty((3, 3, r))
        u = _SYMMETRIC_INDEX
        for c in range(3):
            for d in range(3):
                np.multiply(rotation_matrix[c, 0], stretch[u[0][d]], out=out[c, d])
                out[c, d] += rotation_matrix[c, 1] * stretch[u[1][d]]
                out[c, d] += rotation_matrix[c, 2] * stretch[u[2][d]]
        return out

    def _slerp_product(self, weights: np.ndarray, samples, rows):
        """prod_M slerp(I, q_M, w_M) in training order, as quaternion components ``4 x (r,)``.

        ``slerp(I, q, w) = (cos(w theta / 2), sin(w theta / 2) axis)``. Components
        are separate arrays (structure of arrays): the product of two
        quaternions is then 16 contiguous multiplications. Where a sample's
        weight is 0 its factor is the identity and no sine is evaluated; the
        cosine comes from the sine up to half-angles of pi/4, where that loses
        no precision, which saves the second transcendental call.
        """
        r = weights.shape[1]
        q = (np.ones(r), np.zeros(r), np.zeros(r), np.zeros(r))
        for position, sample in enumerate(samples):
            w = weights[sample]
            half = w * (0.5 * self.rotation_angles[sample, rows])
            zero = w == 0
            sin_half = np.sin(half, out=np.zeros(r), where=~zero) if zero.any() else np.sin(half)
            cos_half = np.sqrt(1.0 - sin_half * sin_half)
            if np.abs(w).max() * self.rotation_angles[sample].max() > 0.5 * np.pi:   # some half-angle may pass pi/4
                wide = np.abs(half) > 0.25 * np.pi
                np.cos(half, out=cos_half, where=wide)
            ax, ay, az = self.rotation_axes[sample][:, rows]
            factor = (cos_half, sin_half * ax, sin_half * ay, sin_half * az)
            q = factor if position == 0 else _quaternion_product(q, factor)
        return q


def _quaternion_product(a, b):
    """Hamilton product ``a b`` of quaternions given as (w, x, y, z) component arrays."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _polar_parts(g: np.ndarray):
    """Rotation axis ``(3, r)`` and angle ``(r,)``, log stretch ``(6, r)`` and a usable mask of ``G = R U``.

    From one eigen-decomposition of ``G^T G = V diag(l) V^T``:
    ``log U = V diag(log l / 2) V^T`` and ``R = G V diag(l^-1/2) V^T``.
    """
    gram = np.stack([np.einsum("cr,cr->r", g[:, i], g[:, j]) for i, j in SYMMETRIC_PAIRS])  # G^T G, (6, r)
    values, vectors = symmetric_eigen_components(gram)
    # Numerically singular G^T G (a tiny eigenvalue lost to rounding) has no
    # usable polar decomposition: such a mapping is invalid too.
    usable = np.all(values > 0, axis=0)
    values = np.where(usable, values, 1.0)
    vectors = np.where(usable, vectors, np.eye(3)[:, :, None])
    g = np.where(usable, g, np.eye(3)[:, :, None])
    log_stretch = _spectral_components(vectors, 0.5 * np.log(values))
    inverse_root = _spectral_components(vectors, values ** -0.5)
    u = _SYMMETRIC_INDEX
    rotation = np.empty_like(g)
    for c in range(3):
        for d in range(3):
            rotation[c, d] = g[c, 0] * inverse_root[u[0][d]] + g[c, 1] * inverse_root[u[1][d]] + \
                g[c, 2] * inverse_root[u[2][d]]
    qw, qx, qy, qz = _quaternion_components(rotation)
    sin_half = np.sqrt(qx * qx + qy * qy + qz * qz)
    angle = 2.0 * np.arctan2(sin_half, qw)
    axis = np.divide(np.stack([qx, qy, qz]), sin_half, out=np.zeros((3, len(qw))), where=sin_half > 0)
    axis[0, sin_half == 0] = 1.0
    return axis, angle, log_stretch, usable


def symmetric_eigen_components(matrices: np.ndarray, max_sweeps: int = 24):
    """Eigen-decomposition of symmetric 3x3 matrices given as 6 component rows.

    Cyclic Jacobi rotations, vectorized over the ``(r,)`` rows: each sweep
    zeroes the three off-diagonal entries in turn and convergence is quadratic
    (4-6 sweeps for double precision). Jacobi keeps small eigenvalues to high
    relative accuracy, which the logarithm of a stretch needs.

    Parameters
    ----------
    matrices : (6, r)
        Entries in ``SYMMETRIC_PAIRS`` order.

    Returns
    -------
    values : (3, r)
    vectors : (3, 3, r)
        ``vectors[:, j]`` is the unit eigenvector of ``values[j]``.
    """
    a = [[None] * 3 for _ in range(3)]
    for row, (i, j) in enumerate(SYMMETRIC_PAIRS):
        a[i][j] = a[j][i] = np.array(matrices[row], dtype=np.float64)
    r = a[0][0].shape[0]
    v = [[np.full(r, 1.0 if i == j else 0.0) for j in range(3)] for i in range(3)]
    for _ in range(max_sweeps):
        off = a[0][1] ** 2 + a[0][2] ** 2 + a[1][2] ** 2
        scale = a[0][0] ** 2 + a[1][1] ** 2 + a[2][2] ** 2
        if not np.any(off > 1e-32 * scale):
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            o = 3 - p - q
            apq = a[p][q]
            # t = tan of the rotation angle, the smaller root (Numerical Recipes' jacobi);
            # a huge theta (tiny a_pq) overflows to t = 0, which is the right limit.
            with np.errstate(over="ignore", divide="ignore"):
                theta = np.divide(a[q][q] - a[p][p], 2.0 * apq, out=np.zeros(r), where=apq != 0)
                t = np.sign(theta) / (np.abs(theta) + np.sqrt(theta * theta + 1.0))
            t[apq == 0] = 0.0
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            a[p][p] = a[p][p] - t * apq
            a[q][q] = a[q][q] + t * apq
            a[p][q] = a[q][p] = np.zeros(r)
            aop, aoq = a[o][p], a[o][q]
            a[o][p] = a[p][o] = c * aop - s * aoq
            a[o][q] = a[q][o] = s * aop + c * aoq
            for i in range(3):
                vip, viq = v[i][p], v[i][q]
                v[i][p] = c * vip - s * viq
                v[i][q] = s * vip + c * viq
    return np.stack([a[0][0], a[1][1], a[2][2]]), np.array(v)


def _spectral_components(vectors: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``V diag(values) V^T`` as 6 symmetric component rows, from ``(3, 3, r)`` and ``(3, r)``."""
    return np.stack([np.einsum("kr,kr->r", vectors[i] * values, vectors[j]) for i, j in SYMMETRIC_PAIRS])


def _quaternion_components(rotation: np.ndarray):
    """Unit quaternions (w, x, y, z), w >= 0, of rotations ``(3, 3, r)`` (Shepperd's method)."""
    def case(r, pivot):
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        if pivot == 0:
            return [1 + trace, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]
        if pivot == 1:
            return [r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]
        if pivot == 2:
            return [r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]
        return [r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2]]

    trace = rotation[0, 0] + rotation[1, 1] + rotation[2, 2]
    pick = np.argmax(np.stack([trace, rotation[0, 0], rotation[1, 1], rotation[2, 2]]), axis=0)
    q = np.array(case(rotation, 0))                                        # (4, r): the common case
    for pivot in (1, 2, 3):   # large rotations, usually few rows
        rows = np.flatnonzero(pick == pivot)
        if rows.size:
            q[:, rows] = case(rotation[..., rows], pivot)
    q /= np.sqrt(np.einsum("cr,cr->r", q, q))
    q *= np.where(q[0] < 0, -1.0, 1.0)
    return q[0], q[1], q[2], q[3]


def _rotation_components(w, x, y, z) -> np.ndarray:
    """Rotation matrices ``(3, 3, r)`` from quaternion components (normalised here)."""
    scale = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * scale, x * scale, y * scale, z * scale
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return np.array([[1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
                     [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
                     [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)]])
