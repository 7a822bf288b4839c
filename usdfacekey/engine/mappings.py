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
from functools import cached_property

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

#: The type a job's mappings are kept and blended in (``method.fit_mappings``): single precision.
#: The blend is most of a batch's arithmetic and streams its samples' parts block by block: in
#: float32 one blend of 8 samples over 295k triangles took 0.16 s against 0.27 s, and the parts
#: of 8 samples at 148k points are 94 MB instead of 189. Its results differ from a float64
#: blend by ~1e-6 relative (a float32 offset's last bits); they are float64 either way.
BLEND_DTYPE = np.float32

#: Rows (triangles) blended at a time: bounds the working set on big meshes. Larger
#: blocks mean fewer numpy calls (on the ICT face, 8192 rows measured 1.3x slower
#: than one block, and threads did not help them).
_BLEND_BLOCK = 32768
_INV_FACTORIALS = 1.0 / np.cumprod(np.concatenate([[1.0], np.arange(1.0, 9.0)]))


def block_edges(count: int, size: int) -> list:
    """Edges ``[0, ..., count]`` of consecutive blocks of ``size`` rows, none of a single row
    unless ``count`` is 1 (a lone last row joins the block before it).

    Why: einsum reduces a lone ``(..., 1)`` row in another order (other bits) than the same row
    of a wider array, so blocked per-row sums equal the whole array's only without such a block.
    """
    edges = list(range(0, count, size)) + [count]
    if len(edges) > 2 and edges[-1] - edges[-2] == 1:
        del edges[-2]
    return edges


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


def compose_components(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None,
                       scratch: np.ndarray | None = None) -> np.ndarray:
    """Products ``a @ b`` of matrices laid out by component, ``(..., 3, 3, m)``.

    ``out`` and ``scratch`` (the product's shape, neither aliasing ``a`` or ``b``): buffers
    for the result and the terms, for the same numbers without fresh temporaries."""
    if out is None:
        out = a[..., :, 0:1, :] * b[..., 0:1, :, :]
        out += a[..., :, 1:2, :] * b[..., 1:2, :, :]
        out += a[..., :, 2:3, :] * b[..., 2:3, :, :]
        return out
    np.multiply(a[..., :, 0:1, :], b[..., 0:1, :, :], out=out)
    for k in (1, 2):
        out += np.multiply(a[..., :, k:k + 1, :], b[..., k:k + 1, :, :], out=scratch)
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


def symmetric_product_components(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None,
                                 scratch: np.ndarray | None = None) -> np.ndarray:
    """``a @ b`` for commuting symmetric matrices (e.g. powers of one matrix), ``(6, m)`` each.

    ``out`` (6, m), not aliasing ``a`` or ``b``, and ``scratch`` (m,): optional buffers."""
    if out is None:
        out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    for row, (i, j) in enumerate(SYMMETRIC_PAIRS):
        ik, kj = _SYMMETRIC_INDEX[i], _SYMMETRIC_INDEX[j]
        np.multiply(a[ik[0]], b[kj[0]], out=out[row])
        out[row] += np.multiply(a[ik[1]], b[kj[1]], out=scratch)
        out[row] += np.multiply(a[ik[2]], b[kj[2]], out=scratch)
    return out


def symmetric_exp_components(log: np.ndarray, work: "_Workspace | None" = None) -> np.ndarray:
    """Matrix exponential of symmetric matrices as 6 component rows, ``(6, ...) -> (6, ...)``.

    Scaling and squaring with a degree-8 Taylor polynomial (Paterson-Stockmeyer,
    four products): an eigen-decomposition per matrix is several times slower
    and this is the hot path of blending. Every row is scaled by its own power
    of two, to an infinity norm of at most 1/8 (truncation error below 1e-13
    relative), and squared as often as it needs.

    ``work``: the buffers to compute in (``_Workspace``; the result may be one of them,
    valid until the workspace is used again); the same numbers as without.
    """
    a = np.asarray(log)
    if a.dtype != np.float32:
        a = a.astype(np.float64, copy=False)
    work = work or _Workspace(a.dtype)
    if work.dtype != a.dtype:
        raise ValueError(f"the workspace holds {work.dtype}, the logarithms are {a.dtype}")
    shape, line = a.shape, a.shape[1:]
    absolute = np.abs(a, out=work.get("exp_abs", shape))
    norm, term = work.get("exp_norm", line), work.get("exp_term", line)
    for i in range(3):                                  # infinity norm: the largest row sum
        row = norm if i == 0 else term
        np.add(absolute[_SYMMETRIC_INDEX[i][0]], absolute[_SYMMETRIC_INDEX[i][1]], out=row)
        row += absolute[_SYMMETRIC_INDEX[i][2]]
        if i:
            np.maximum(norm, row, out=norm)
    squarings = np.maximum(norm, np.finfo(a.dtype).tiny, out=norm)
    squarings /= _EXP_SCALED_NORM
    np.log2(squarings, out=squarings)
    np.ceil(squarings, out=squarings)
    squarings.clip(0, out=squarings)
    scale = np.exp2(np.negative(squarings, out=term), out=term)
    x = np.multiply(a, scale, out=work.get("exp_x", shape))
    c = _INV_FACTORIALS.astype(a.dtype)
    scratch, terms = work.get("exp_scratch", line), work.get("exp_terms", shape)
    x2 = symmetric_product_components(x, x, work.get("exp_x2", shape), scratch)
    x3 = symmetric_product_components(x2, x, work.get("exp_x3", shape), scratch)
    x4 = symmetric_product_components(x2, x2, work.get("exp_x4", shape), scratch)
    high = np.multiply(x4, c[8], out=work.get("exp_high", shape))
    high += np.multiply(x3, c[7], out=terms)
    high += np.multiply(x2, c[6], out=terms)
    high += np.multiply(x, c[5], out=terms)
    high[:3] += c[4]
    result = symmetric_product_components(x4, high, work.get("exp_result", shape), scratch)
    result += np.multiply(x3, c[3], out=terms)
    result += np.multiply(x2, c[2], out=terms)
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


class _Workspace:
    """Named scratch arrays reused across the steps of one blend (one per thread): the blend's
    ~100 temporaries per block of triangles become a fixed set of buffers."""

    def __init__(self, dtype=np.float64):
        self._arrays = {}
        #: The buffers' default type: the blended mappings' (``PolarMappings.dtype``).
        self.dtype = np.dtype(dtype)

    def get(self, name: str, shape, dtype=None) -> np.ndarray:
        """The buffer ``name`` of ``shape`` (contents undefined), of ``dtype`` (default the workspace's)."""
        shape, dtype = tuple(shape), self.dtype if dtype is None else np.dtype(dtype)
        array = self._arrays.get(name)
        if array is None or array.shape != shape or array.dtype != dtype:
            array = self._arrays[name] = np.empty(shape, dtype=dtype)
        return array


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

    def fill_sample(self, sample: int, artist_components: np.ndarray, transfer_components: np.ndarray,
                    always_valid: np.ndarray | None = None) -> None:
        """Row ``sample`` of these (preallocated) arrays from one training sample's gradients.

        ``artist_components``, ``transfer_components`` ``(3, 3, m)``: T and S of the sample;
        ``always_valid`` (m,) bool: triangles marked valid whatever their mapping (degenerate
        triangles, outside the energy). The same numbers as ``from_components`` of
        ``mappings_from_components`` on the whole rows (every step is per triangle, and the
        polar parts come in the same ``_BLEND_BLOCK`` blocks, ``block_edges``), block by block on
        threads: the temporaries are a few MB per block instead of ~10 fresh (3, 3, m) arrays.
        """
        edges = block_edges(artist_components.shape[-1], _BLEND_BLOCK)

        def block(position):
            rows = slice(edges[position], edges[position + 1])
            mappings, valid = mappings_from_components(artist_components[None, ..., rows],
                                                       transfer_components[None, ..., rows])
            if always_valid is not None:
                valid[:, always_valid[rows]] = True
            part = PolarMappings.from_components(mappings, valid)     # one block (two with a lone row)
            self.rotation_axes[sample][:, rows] = part.rotation_axes[0]
            self.rotation_angles[sample][rows] = part.rotation_angles[0]
            self.log_stretches[sample][:, rows] = part.log_stretches[0]
            self.valid[sample][rows] = part.valid[0]
        map_threads(block, range(len(edges) - 1))

    @property
    def dtype(self) -> np.dtype:
        """The parts' floating type: the blend computes in it (its result is float64 whatever it is)."""
        return self.log_stretches.dtype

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
                         right: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """One blend laid out by component: ``(m, K)`` weights -> ``(3, 3, m)``, det > 0.

        Triangles whose weights are all 0 keep the identity without work, and a
        sample enters only the triangles where its weight is not 0. With
        ``right`` ``(3, 3, m)`` (e.g. a transfer's gradients) the result is
        ``G @ right``, formed block by block while the blend is in cache.
        ``out`` ``(3, 3, m)`` float64: where to write the result (it may be ``right``
        itself); the same numbers as a new array.
        """
        weights = np.asarray(weights, dtype=np.float64)
        k, m = self.sample_count, self.triangle_count
        if weights.shape != (m, k):
            raise ValueError(f"weights must be ({m}, {k}), got {weights.shape}")
        if rotation not in ("slerp", "log"):
            raise ValueError(f"rotation blend must be 'slerp' or 'log', got {rotation!r}")
        active = np.flatnonzero(np.any(weights != 0, axis=1))
        everywhere = len(active) == m
        if out is None:
            out = np.empty((3, 3, m))
        elif out.shape != (3, 3, m) or out.dtype != np.float64:
            raise ValueError(f"out must be a (3, 3, {m}) float64 array, got {out.shape} {out.dtype}")
        if right is None:
            out[...] = 0.0
            out[0, 0] = out[1, 1] = out[2, 2] = 1.0
        else:
            right = np.asarray(right, dtype=np.float64)
            if right.shape != (3, 3, m):
                raise ValueError(f"right must be (3, 3, {m}), got {right.shape}")
            if right is not out:
                out[...] = right
        work = _Workspace(self.dtype)
        # Blocks of rows bound the temporaries on big meshes.
        for start in range(0, len(active), _BLEND_BLOCK):
            rows = slice(start, min(start + _BLEND_BLOCK, m)) if everywhere else active[start:start + _BLEND_BLOCK]
            # The block's weights by sample (K, r), contiguous rows: transposed a block at a time,
            # in cache, rather than the whole (m, K) array at once.
            part = weights[rows]
            by_sample = work.get("weights", (k, len(part)))
            by_sample[...] = part.T
            blended = self._blend_rows(by_sample, rows, rotation, work)
            if right is None:
                out[..., rows] = blended
            elif everywhere:   # a view: G @ right into a buffer, then back (right's rows are read first)
                out[..., rows] = compose_components(blended, out[..., rows],
                                                    work.get("composed", blended.shape, np.float64),
                                                    work.get("compose_terms", blended.shape, np.float64))
            else:
                out[..., rows] = compose_components(blended, out[..., rows])
        return out

    @cached_property
    def _angle_peaks(self) -> np.ndarray:
        """``(K,)`` each sample's largest rotation angle (the slerp's wide-angle test)."""
        return self.rotation_angles.max(axis=1) if self.rotation_angles.size else np.zeros(self.sample_count)

    def _blend_rows(self, weights: np.ndarray, rows, rotation: str, work: _Workspace | None = None) -> np.ndarray:
        """Blend ``(K, r)`` weights for the triangles ``rows`` (a slice or an index array), ``(3, 3, r)``.

        ``work``: buffers reused from block to block (the result is one of them)."""
        r = weights.shape[1]
        work = work or _Workspace()
        samples = [sample for sample in range(self.sample_count) if np.any(weights[sample] != 0)]
        log_stretch, scratch = work.get("log_stretch", (6, r)), work.get("log_terms", (6, r))
        log_stretch[...] = 0.0
        for sample in samples:   # a loop over the K samples, vectorized over triangles
            log_stretch += np.multiply(self.log_stretches[sample][:, rows], weights[sample], out=scratch)
        stretch = symmetric_exp_components(log_stretch, work)
        if rotation == "log":
            rotvec = np.zeros((3, r))
            for sample in samples:
                rotvec += (weights[sample] * self.rotation_angles[sample, rows]) * self.rotation_axes[sample][:, rows]
            angle = np.sqrt(np.einsum("cr,cr->r", rotvec, rotvec))
            scale = np.divide(np.sin(0.5 * angle), angle, out=np.full_like(angle, 0.5), where=angle > 1e-12)
            rotation_matrix = _rotation_components(np.cos(0.5 * angle), *(rotvec * scale))
        else:
            rotation_matrix = _rotation_components_into(self._slerp_product(weights, samples, rows, work), work)
        # G = R U with U symmetric.
        out = work.get("blended", (3, 3, r))
        term = work.get("product_term", (r,))
        u = _SYMMETRIC_INDEX
        for c in range(3):
            for d in range(3):
                np.multiply(rotation_matrix[c, 0], stretch[u[0][d]], out=out[c, d])
                out[c, d] += np.multiply(rotation_matrix[c, 1], stretch[u[1][d]], out=term)
                out[c, d] += np.multiply(rotation_matrix[c, 2], stretch[u[2][d]], out=term)
        return out

    def _slerp_product(self, weights: np.ndarray, samples, rows, work: _Workspace | None = None):
        """prod_M slerp(I, q_M, w_M) in training order, as quaternion components ``4 x (r,)``.

        ``slerp(I, q, w) = (cos(w theta / 2), sin(w theta / 2) axis)``. Components
        are separate arrays (structure of arrays): the product of two
        quaternions is then 16 contiguous multiplications. Where a sample's
        weight is 0 its factor is the identity and no sine is evaluated; the
        cosine comes from the sine up to half-angles of pi/4, where that loses
        no precision, which saves the second transcendental call.

        ``work``: buffers for every step (the result is a set of them).
        """
        r = weights.shape[1]
        work = work or _Workspace()
        line = (r,)
        # Three sets of four components: the product so far, the next factor, the next product.
        sets = [[work.get(f"quaternion_{s}{c}", line) for c in "wxyz"] for s in range(3)]
        half, sin_half, term = work.get("half", line), work.get("sin_half", line), work.get("quaternion_term", line)
        zero, live = work.get("zero", line, bool), work.get("live", line, bool)
        q, factor, spare = None, sets[0], sets[1]
        if not samples:
            q = sets[2]
            q[0][...] = 1.0
            for c in q[1:]:
                c[...] = 0.0
            return tuple(q)
        for position, sample in enumerate(samples):
            w = weights[sample]
            np.multiply(self.rotation_angles[sample, rows], 0.5, out=half)
            np.multiply(w, half, out=half)                                   # w * (theta / 2)
            np.equal(w, 0, out=zero)
            if zero.any():
                sin_half[...] = 0.0
                np.sin(half, out=sin_half, where=np.logical_not(zero, out=live))
            else:
                np.sin(half, out=sin_half)
            cos_half = factor[0]
            np.sqrt(np.subtract(1.0, np.multiply(sin_half, sin_half, out=cos_half), out=cos_half), out=cos_half)
            if np.abs(w).max() * self._angle_peaks[sample] > 0.5 * np.pi:   # some half-angle may pass pi/4
                np.greater(np.abs(half, out=term), 0.25 * np.pi, out=live)
                np.cos(half, out=cos_half, where=live)
            ax, ay, az = self.rotation_axes[sample][:, rows]
            np.multiply(sin_half, ax, out=factor[1])
            np.multiply(sin_half, ay, out=factor[2])
            np.multiply(sin_half, az, out=factor[3])
            if position == 0:
                q, factor, spare = factor, spare, sets[2]
            else:
                product = _quaternion_product(q, factor, out=spare, scratch=term)
                q, spare = product, q
        return tuple(q)


def _quaternion_product(a, b, out=None, scratch=None):
    """Hamilton product ``a b`` of quaternions given as (w, x, y, z) component arrays.

    ``out`` (4 arrays, aliasing neither ``a`` nor ``b``) and ``scratch`` (one array): buffers
    for the result and its terms, summed in the same order (the same numbers)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    if out is None:
        shape = np.broadcast_shapes(*(np.shape(c) for c in (*a, *b)))
        out, scratch = [np.empty(shape) for _ in range(4)], np.empty(shape)
    # Each component: its first term, then (sign, left, right) terms in the formula's order.
    terms = ((aw, bw, ((-1, ax, bx), (-1, ay, by), (-1, az, bz))),
             (aw, bx, ((1, ax, bw), (1, ay, bz), (-1, az, by))),
             (aw, by, ((-1, ax, bz), (1, ay, bw), (1, az, bx))),
             (aw, bz, ((1, ax, by), (-1, ay, bx), (1, az, bw))))
    for component, (left, right, rest) in zip(out, terms):
        np.multiply(left, right, out=component)
        for sign, p, q in rest:
            np.multiply(p, q, out=scratch)
            if sign > 0:
                component += scratch
            else:
                component -= scratch
    return out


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


def _rotation_components_into(q, work: _Workspace) -> np.ndarray:
    """``_rotation_components(*q)`` in ``work``'s buffers, overwriting the 4 arrays of ``q``
    (the same arithmetic in the same order: the same numbers)."""
    w, x, y, z = q
    line = w.shape
    norm, term = work.get("rotation_norm", line), work.get("rotation_term", line)
    np.multiply(w, w, out=norm)
    for c in (x, y, z):
        norm += np.multiply(c, c, out=term)
    scale = np.divide(1.0, np.sqrt(norm, out=norm), out=norm)
    for c in (w, x, y, z):
        c *= scale
    xx, yy, zz = (np.multiply(c, c, out=work.get(f"rotation_{name}", line)) for c, name in ((x, "xx"), (y, "yy"),
                                                                                          (z, "zz")))
    pairs = {name: np.multiply(a, b, out=work.get(f"rotation_{name}", line))
             for name, a, b in (("xy", x, y), ("xz", x, z), ("yz", y, z), ("wx", w, x), ("wy", w, y), ("wz", w, z))}
    xy, xz, yz, wx, wy, wz = (pairs[name] for name in ("xy", "xz", "yz", "wx", "wy", "wz"))
    out = work.get("rotation", (3, 3) + line)

    def diagonal(cell, a, b):       # 1 - 2 (a + b)
        np.add(a, b, out=cell)
        np.multiply(2, cell, out=cell)
        np.subtract(1, cell, out=cell)

    def off(cell, a, b, sign):      # 2 (a - b) or 2 (a + b)
        (np.add if sign > 0 else np.subtract)(a, b, out=cell)
        np.multiply(2, cell, out=cell)

    # out[c, d, ...]: views also when the components are 0-d (one quaternion).
    diagonal(out[0, 0, ...], yy, zz)
    off(out[0, 1, ...], xy, wz, -1)
    off(out[0, 2, ...], xz, wy, 1)
    off(out[1, 0, ...], xy, wz, 1)
    diagonal(out[1, 1, ...], xx, zz)
    off(out[1, 2, ...], yz, wx, -1)
    off(out[2, 0, ...], xz, wy, -1)
    off(out[2, 1, ...], yz, wx, 1)
    diagonal(out[2, 2, ...], xx, yy)
    return out


def _rotation_components(w, x, y, z) -> np.ndarray:
    """Rotation matrices ``(3, 3, r)`` from quaternion components (normalised here), components of
    one shape: ``_rotation_components_into`` on copies of them."""
    return _rotation_components_into([np.array(c, dtype=np.float64) for c in (w, x, y, z)], _Workspace())
