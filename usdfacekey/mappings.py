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

    Shepperd's method: pick the largest of the four squared components to
    divide by, so that no branch loses precision.
    """
    r = np.asarray(rotation, dtype=np.float64)
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    candidates = np.stack([trace, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], axis=-1)
    pick = np.argmax(candidates, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    # Each case computes all four components from the pivot component.
    cases = [
        lambda: np.stack([1 + trace, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                          r[..., 1, 0] - r[..., 0, 1]], axis=-1),
        lambda: np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2],
                          r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], axis=-1),
        lambda: np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0],
                          1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2], r[..., 1, 2] + r[..., 2, 1]], axis=-1),
        lambda: np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0],
                          r[..., 1, 2] + r[..., 2, 1], 1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2]], axis=-1),
    ]
    for case, build in enumerate(cases):
        mask = pick == case
        if np.any(mask):
            q[mask] = build()[mask]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from (not necessarily unit) quaternions, ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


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

    Scaling and squaring with a degree-8 Taylor polynomial (Paterson-Stockmeyer,
    four products): an eigen-decomposition per matrix is several times slower
    and this is the hot path of blending. After scaling, the infinity norm is
    at most 1/8, so the truncation error is below 1e-13 relative.
    """
    a = np.asarray(matrices, dtype=np.float64)
    shape = a.shape
    a = a.reshape(-1, 3, 3)
    norm = np.abs(a).sum(axis=-1).max(axis=-1)
    squarings = np.ceil(np.log2(np.maximum(norm, 1e-300) / _EXP_SCALED_NORM)).clip(0).astype(np.int64)
    out = np.empty_like(a)
    for count in np.unique(squarings):  # a few groups by scale, not a loop over matrices
        group = squarings == count
        x = a[group] / (2.0 ** count)
        result = _taylor_exp8(x)
        for _ in range(int(count)):
            result = result @ result
        out[group] = result
    return out.reshape(shape)


_EXP_SCALED_NORM = 0.125
_INV_FACTORIALS = 1.0 / np.cumprod(np.concatenate([[1.0], np.arange(1.0, 9.0)]))


def _taylor_exp8(x: np.ndarray) -> np.ndarray:
    """sum_{j<=8} x^j / j! for ``(N, 3, 3)``, in four matrix products (in place: hot path)."""
    c = _INV_FACTORIALS
    x2 = x @ x
    x3 = x2 @ x
    x4 = x2 @ x2
    high = c[8] * x4
    high += c[7] * x3
    high += c[6] * x2
    high += c[5] * x
    _add_to_diagonal(high, c[4])
    result = x4 @ high
    result += c[3] * x3
    result += c[2] * x2
    result += x
    _add_to_diagonal(result, 1.0)
    return result


def _add_to_diagonal(matrices: np.ndarray, value: float) -> None:
    for i in range(3):
        matrices[..., i, i] += value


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
    t = np.asarray(artist_gradients, dtype=np.float64)
    s = np.asarray(transfer_gradients, dtype=np.float64)
    det_s = np.linalg.det(s)
    invertible = np.isfinite(det_s) & (det_s > tolerances.SINGULAR_DET)
    safe_s = np.where(invertible[..., None, None], s, np.eye(3))
    g = t @ np.linalg.inv(safe_s)
    det_g = np.linalg.det(g)
    valid = invertible & np.isfinite(det_g) & (det_g > tolerances.SINGULAR_DET) & np.all(np.isfinite(g), axis=(-1, -2))
    return np.where(valid[..., None, None], g, np.eye(3)), valid


@dataclass(frozen=True)
class PolarMappings:
    """Training mappings in the form blending needs.

    Attributes
    ----------
    rotation_axes : (K, m, 3)
        Unit axes of R (any unit vector where the angle is 0).
    rotation_angles : (K, m)
        Angles of R in [0, pi] (shortest arc).
    log_stretches : (K, m, 3, 3)
        log U.
    valid : (K, m) bool
        False where the guard replaced the mapping by the identity.
    """

    rotation_axes: np.ndarray
    rotation_angles: np.ndarray
    log_stretches: np.ndarray
    valid: np.ndarray

    @classmethod
    def from_mappings(cls, mappings: np.ndarray, valid: np.ndarray | None = None) -> "PolarMappings":
        mappings = np.asarray(mappings, dtype=np.float64)
        det = np.linalg.det(mappings)
        ok = np.isfinite(det) & (det > tolerances.SINGULAR_DET)
        if valid is not None:
            ok &= valid
        mappings = np.where(ok[..., None, None], mappings, np.eye(3))
        # Polar decomposition from one eigen-decomposition of G^T G = V diag(l) V^T:
        # U = V diag(sqrt l) V^T, log U = V diag(log l / 2) V^T, R = G V diag(l^-1/2) V^T.
        values, vectors = np.linalg.eigh(np.swapaxes(mappings, -1, -2) @ mappings)
        vectors_t = np.swapaxes(vectors, -1, -2)
        log_stretch = (vectors * (0.5 * np.log(values))[..., None, :]) @ vectors_t
        rotation = mappings @ ((vectors * (values ** -0.5)[..., None, :]) @ vectors_t)
        rotvec = rotation_vector_from_quaternion(quaternion_from_rotation(rotation))
        angle = np.linalg.norm(rotvec, axis=-1)
        axis = np.divide(rotvec, angle[..., None], out=np.zeros_like(rotvec), where=angle[..., None] > 0)
        axis[angle == 0, 0] = 1.0
        return cls(axis, angle, log_stretch, ok)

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
        k, m = self.sample_count, self.triangle_count
        if weights.shape[-1] != k or weights.shape[-2] != m:
            raise ValueError(f"weights must be (..., {m}, {k}), got {weights.shape}")
        if rotation not in ("slerp", "log"):
            raise ValueError(f"rotation blend must be 'slerp' or 'log', got {rotation!r}")
        batch = weights.reshape(-1, m, k)
        out = np.empty(batch.shape[:2] + (3, 3))
        # One batch entry (e.g. one expression) at a time keeps the working set in
        # cache; triangles where every weight is 0 keep the identity without work.
        for entry in range(len(batch)):
            active = np.flatnonzero(np.any(batch[entry] != 0, axis=1))
            out[entry] = np.eye(3)
            if len(active) == m:
                out[entry] = self._blend_rows(batch[entry], slice(None), rotation)
            elif len(active):
                out[entry, active] = self._blend_rows(batch[entry, active], active, rotation)
        return out.reshape(weights.shape[:-1] + (3, 3))

    def _blend_rows(self, weights: np.ndarray, rows, rotation: str) -> np.ndarray:
        """Blend ``(r, K)`` weights for the triangles ``rows`` (an index array or a slice)."""
        k = self.sample_count
        log_stretches = self.log_stretches[:, rows]
        log_stretch = np.zeros(weights.shape[:-1] + (3, 3))
        for sample in range(k):  # weighted sums: a loop over the K samples, vectorized over triangles
            log_stretch += weights[:, sample, None, None] * log_stretches[sample]
        stretch = symmetric_exp(log_stretch)
        axes, angles = self.rotation_axes[:, rows], self.rotation_angles[:, rows]
        if rotation == "log":
            rotvec = np.zeros(weights.shape[:-1] + (3,))
            for sample in range(k):
                rotvec += (weights[:, sample] * angles[sample])[:, None] * axes[sample]
            q = quaternion_from_rotation_vector(rotvec)
        else:
            q = self._slerp_product(weights, axes, angles)
        return rotation_from_quaternion(q) @ stretch

    def _slerp_product(self, weights: np.ndarray, axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """prod_M slerp(I, q_M, w_M) in training order, as quaternions ``(r, 4)``.

        Components are kept as separate arrays (structure of arrays): the
        product of two quaternions is then 16 contiguous multiplications.
        """
        shape = weights.shape[:-1]
        qw, qx, qy, qz = np.ones(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape)
        for sample in range(self.sample_count):
            half = 0.5 * weights[:, sample] * angles[sample]
            bw, sin_half = np.cos(half), np.sin(half)
            axis = axes[sample]
            bx, by, bz = sin_half * axis[:, 0], sin_half * axis[:, 1], sin_half * axis[:, 2]
            qw, qx, qy, qz = (qw * bw - qx * bx - qy * by - qz * bz,
                              qw * bx + qx * bw + qy * bz - qz * by,
                              qw * by - qx * bz + qy * bw + qz * bx,
                              qw * bz + qx * by - qy * bx + qz * bw)
        return np.stack([qw, qx, qy, qz], axis=-1)
