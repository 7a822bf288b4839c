"""Similarity alignment of two point sets (Umeyama 1991).

A similarity ``x -> s R x + t`` (uniform scale ``s > 0``, proper rotation
``R``, translation ``t``) brings the source character into the target's
frame. The scale absorbs differing units (centimetres vs decimetres), so no
unit conversion is needed beforehand.

Quantities attached to the source transform as:

- points: ``x' = s R x + t``
- offsets / displacements: ``d' = s R d``
- deformation gradients: ``S' = R S R^T`` (scale and translation cancel)
- normals: ``n' = R n``
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation``.

    Attributes
    ----------
    scale : float
    rotation : (3, 3) float
        Proper rotation (det = +1).
    translation : (3,) float
    reflected : bool
        True when the best orthogonal fit of the data was a reflection
        (det < 0); ``rotation`` is then the best *proper* rotation, which
        fits badly. Mirrored marker sets show up this way.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    reflected: bool = False

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``(..., 3)``."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def apply_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """Transform displacement vectors ``(..., 3)``: ``s R d`` (no translation)."""
        return self.scale * np.asarray(offsets, dtype=np.float64) @ self.rotation.T

    def apply_gradients(self, gradients: np.ndarray) -> np.ndarray:
        """Conjugate deformation gradients ``(..., 3, 3)``: ``R S R^T``."""
        r = self.rotation
        return r @ np.asarray(gradients, dtype=np.float64) @ r.T

    def inverse(self) -> "Similarity":
        rt = self.rotation.T
        return Similarity(1.0 / self.scale, rt, -(rt @ self.translation) / self.scale, self.reflected)

    @classmethod
    def identity(cls) -> "Similarity":
        return cls(1.0, np.eye(3), np.zeros(3))


def fit_similarity(source_points: np.ndarray, target_points: np.ndarray,
                   robust: bool = False, outlier_factor: float = 3.0,
                   return_inliers: bool = False):
    """Least-squares similarity from source to target points (Umeyama).

    Parameters
    ----------
    source_points, target_points : (p, 3) float
        Paired points, p >= 3 and not collinear.
    robust : bool
        Refit once without the pairs whose residual exceeds
        ``outlier_factor`` times the median residual (if at least 3 remain).
    return_inliers : bool
        Also return the ``(p,) bool`` mask of the pairs used.

    Returns
    -------
    Similarity (and inliers mask when asked)
        With a proper rotation; ``reflected`` tells whether the unconstrained
        orthogonal fit would have been a reflection.
    """
    src = np.asarray(source_points, dtype=np.float64)
    dst = np.asarray(target_points, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"point sets must both be (p, 3), got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise ValueError(f"a similarity needs at least 3 point pairs, got {len(src)}")
    inliers = np.ones(len(src), dtype=bool)
    sim = _umeyama(src, dst)
    if robust:
        residual = np.linalg.norm(sim.apply(src) - dst, axis=1)
        keep = residual <= outlier_factor * np.median(residual)
        if 3 <= keep.sum() < len(src):
            inliers = keep
            sim = _umeyama(src[keep], dst[keep])
    return (sim, inliers) if return_inliers else sim


def _umeyama(src: np.ndarray, dst: np.ndarray) -> Similarity:
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    var_s = float((a * a).sum()) / len(src)
    if var_s <= 0:
        raise ValueError("source points are all identical")
    cov = b.T @ a / len(src)                    # (3, 3), target x source
    u, sing, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    reflected = bool(sign < 0)
    d = np.array([1.0, 1.0, -1.0 if reflected else 1.0])
    rotation = (u * d) @ vt
    scale = float((sing * d).sum() / var_s)
    translation = mu_d - scale * rotation @ mu_s
    return Similarity(scale, rotation, translation, reflected)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (for tests)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
