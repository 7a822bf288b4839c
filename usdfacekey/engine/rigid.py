"""Rigid motions of secondary meshes (teeth, eyeballs): fits, sphere fit, carrying, style gains.

A rigid motion is ``x -> R x + t`` (:class:`RigidMotion`). The job fits one
to a mesh's offsets (Kabsch), carries a source mesh's motion into the
target's frame through the source -> target similarity (conjugation), and
scales it by the target's learned style (:func:`styled`): the rotation angle
about the motion's own axis and pivot and the translation along it are
scaled separately, so that an artist whose jaw opens 20% further than the
source's gets teeth that turn 20% further, while a sideways jaw (almost a
pure translation) keeps its amplitude unless a training shape says otherwise.

Arrays: points ``(n, 3) float64``, rotations ``(3, 3)``, vectors ``(3,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import vertex_components

#: Below about this rotation angle (radians, 2 degrees) a motion is treated as mostly a
#: translation: its pivot is not defined well (I - R is nearly singular), so the
#: pivot is pulled to the mesh centre (Tikhonov weight sin(2 deg)^2, fading out above). Chosen on the
#: MakeHuman helpers (jawLeft turns < 1 degree, jawOpen ~21) and confirmed on ICT
#: (jaw* translations < 0.5 degree, jawOpen 25 degrees).
SMALL_ANGLE = np.deg2rad(2.0)


@dataclass(frozen=True)
class RigidMotion:
    """``x -> rotation @ x + translation``; ``rotation (3, 3)`` proper, ``translation (3,)``."""

    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Moved points ``(..., 3)``."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def offsets(self, points: np.ndarray) -> np.ndarray:
        """Offsets ``(n, 3)`` the motion gives ``points (n, 3)``."""
        return self.apply(points) - points

    @property
    def angle_deg(self) -> float:
        return rotation_angle_deg(self.rotation)

    @classmethod
    def identity(cls) -> "RigidMotion":
        return cls(np.eye(3), np.zeros(3))

    def is_identity(self, length: float, tol: float = 1e-9) -> bool:
        """True when the motion moves points within ``length`` of the origin by < ``tol * length``."""
        return bool(np.abs(self.rotation - np.eye(3)).max() < tol and np.abs(self.translation).max() < tol * length)


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle (degrees) of a rotation matrix ``(3, 3)``."""
    c = (np.trace(rotation) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def fit_rigid(points: np.ndarray, moved: np.ndarray, weights: np.ndarray | None = None) -> RigidMotion:
    """Least-squares rigid motion taking ``points (n, 3)`` to ``moved (n, 3)`` (Kabsch), optionally
    weighted ``(n,)``. Needs 3 non-collinear points with positive weight; fewer gives the
    mean translation."""
    a = np.asarray(points, dtype=np.float64)
    b = np.asarray(moved, dtype=np.float64)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if total <= 0:
        return RigidMotion.identity()
    w = w / total
    mu_a, mu_b = w @ a, w @ b
    if (w > 0).sum() < 3:
        return RigidMotion(np.eye(3), mu_b - mu_a)
    cov = ((b - mu_b) * w[:, None]).T @ (a - mu_a)
    u, _, vt = np.linalg.svd(cov)
    d = np.array([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    rotation = (u * d) @ vt
    return RigidMotion(rotation, mu_b - rotation @ mu_a)


def rigid_residual(points: np.ndarray, offsets: np.ndarray, motion: RigidMotion) -> float:
    """RMS distance ``(float)`` between ``points + offsets`` and the motion's points."""
    d = motion.apply(points) - (points + offsets)
    return float(np.sqrt((d * d).sum(axis=1).mean()))


def fit_sphere(points: np.ndarray) -> tuple:
    """``(centre (3,), radius)`` of the least-squares sphere through ``points (n, 3)`` (algebraic fit:
    |x|^2 = 2 c.x + k, r^2 = k + |c|^2)."""
    p = np.asarray(points, dtype=np.float64)
    a = np.hstack([2.0 * p, np.ones((len(p), 1))])
    sol, *_ = np.linalg.lstsq(a, (p * p).sum(axis=1), rcond=None)
    centre = sol[:3]
    radius = float(np.sqrt(max(sol[3] + centre @ centre, 0.0)))
    return centre, radius


def conjugate(motion: RigidMotion, scale: float, rotation: np.ndarray, translation: np.ndarray) -> RigidMotion:
    """The motion seen through a similarity ``S(x) = scale * rotation @ x + translation``: ``S M S^-1``.

    A source mesh's motion, expressed in the target's frame and units."""
    r = rotation @ motion.rotation @ rotation.T
    t = translation - r @ translation + scale * rotation @ motion.translation
    return RigidMotion(r, t)


def axis_angle(rotation: np.ndarray) -> tuple:
    """``(unit axis (3,), angle radians)`` of a rotation (axis z for the identity)."""
    angle = np.radians(rotation_angle_deg(rotation))
    w = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    n = np.linalg.norm(w)
    if n < 1e-12:
        if angle < 1e-6:
            return np.array([0.0, 0.0, 1.0]), 0.0
        # 180 degrees: the axis is the eigenvector of eigenvalue 1.
        vals, vecs = np.linalg.eigh((rotation + rotation.T) / 2.0)
        return vecs[:, int(np.argmax(vals))], angle
    return w / n, angle


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation ``(3, 3)`` by ``angle`` radians about the unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def screw(motion: RigidMotion, centre: np.ndarray) -> tuple:
    """``(axis, angle, pivot, slide)``: the motion as a rotation by ``angle`` about ``axis`` through
    ``pivot (3,)`` followed by the translation ``slide (3,)``, with the pivot as close to
    ``centre`` as the motion allows (regularised, see :data:`SMALL_ANGLE`)."""
    axis, angle = axis_angle(motion.rotation)
    a = np.eye(3) - motion.rotation
    rhs = motion.translation - a @ centre
    # The pull towards the centre fades out above SMALL_ANGLE, so a real turn keeps its exact hinge;
    # along the axis I - R is singular and the pivot stays level with the centre.
    lam = np.sin(SMALL_ANGLE) ** 2 * np.exp(-(angle / SMALL_ANGLE) ** 2)
    stacked = np.vstack([a, np.sqrt(lam) * np.eye(3)])
    q, *_ = np.linalg.lstsq(stacked, np.concatenate([rhs, np.zeros(3)]), rcond=1e-12)
    pivot = centre + q
    slide = motion.translation - a @ pivot
    return axis, angle, pivot, slide


@dataclass(frozen=True)
class Style:
    """How a target part's motion differs from the carried source motion, learned from its artist shapes.

    ``rotation_gain`` scales the rotation about ``rotation_axis`` (the training rotations' mean axis;
    the other components are kept), ``translation_gain`` the slide along ``translation_axis``. An
    artist jaw that opens 20% further gives ``rotation_gain = 1.2`` about the opening axis, and a
    sideways jaw (a turn about another axis, a slide) keeps the source's amplitude."""

    rotation_gain: float = 1.0
    rotation_axis: np.ndarray | None = None
    translation_gain: float = 1.0
    translation_axis: np.ndarray | None = None

    @property
    def neutral(self) -> bool:
        return self.rotation_gain == 1.0 and self.translation_gain == 1.0


def _along(vector, axis, gain):
    """``vector`` with its component along the unit ``axis`` scaled by ``gain``."""
    if axis is None or gain == 1.0:
        return vector
    return vector + (gain - 1.0) * (vector @ axis) * axis


def styled(motion: RigidMotion, centre: np.ndarray, style: Style) -> RigidMotion:
    """The motion with the style's gains applied about its own pivot (a neutral style returns it as is)."""
    if style.neutral:
        return motion
    axis, angle, pivot, slide = screw(motion, centre)
    omega = _along(axis * angle, style.rotation_axis, style.rotation_gain)
    n = np.linalg.norm(omega)
    r = rotation_about(omega / n, n) if n > 0 else np.eye(3)
    return RigidMotion(r, pivot - r @ pivot + _along(slide, style.translation_axis, style.translation_gain))


def style_gains(pairs, centre: np.ndarray, length: float) -> Style:
    """The :class:`Style` learned from ``pairs`` of (carried motion, artist motion) of the training shapes:
    least-squares ratios of the artist's rotation (slide) to the carried one along the carried ones'
    mean axis (direction), over the pairs where the carried motion has some (angle > SMALL_ANGLE;
    slide > 1% of ``length``, the mesh's size); gain 1 when no pair says anything."""
    rot, slide = [], []
    for carried, artist in pairs:
        axis_c, ang_c, _, slide_c = screw(carried, centre)
        axis_a, ang_a, _, slide_a = screw(artist, centre)
        if ang_c > SMALL_ANGLE:
            rot.append((axis_c * ang_c, axis_a * ang_a))
        if np.linalg.norm(slide_c) > 0.01 * length:
            slide.append((slide_c, slide_a))

    def fit(samples):
        if not samples:
            return 1.0, None
        c = np.array([a for a, _ in samples])
        t = np.array([b for _, b in samples])
        u, _, _ = np.linalg.svd(c.T @ c)
        axis = u[:, 0]
        pc, pt = c @ axis, t @ axis
        return float(pc @ pt / (pc @ pc)), axis

    rg, ra = fit(rot)
    tg, ta = fit(slide)
    return Style(rg, ra, tg, ta)


def motion_errors(estimate: RigidMotion, truth: RigidMotion, points: np.ndarray) -> dict:
    """``{"rotation_deg", "translation", "amplitude_ratio"}`` of an estimated motion against the truth
    on ``points (n, 3)``: the angle of ``R_e R_t^T``, the distance between the moved centroids, and
    the ratio of the mean point displacements (1 = same amplitude)."""
    c = np.asarray(points, dtype=np.float64).mean(axis=0)
    de = np.linalg.norm(estimate.offsets(points), axis=1).mean()
    dt = np.linalg.norm(truth.offsets(points), axis=1).mean()
    return {"rotation_deg": rotation_angle_deg(estimate.rotation @ truth.rotation.T),
            "translation": float(np.linalg.norm(estimate.apply(c) - truth.apply(c))),
            "amplitude_ratio": float(de / dt) if dt > 0 else (1.0 if de == 0 else float("inf"))}


def lower_rows(points: np.ndarray, triangles: np.ndarray, up: int = 1) -> np.ndarray:
    """``(n,) bool``: the lower row of a mesh holding both rows of teeth (e.g. Ready Player Me's one
    teeth mesh): its connected pieces split at the widest gap between their heights along axis
    ``up``; one piece only: its points split at the widest gap between their heights."""
    count, labels = vertex_components(np.asarray(triangles, dtype=np.int64), len(points))
    heights = np.bincount(labels, weights=points[:, up], minlength=count) / np.maximum(
        np.bincount(labels, minlength=count), 1)
    values = heights if count >= 2 else points[:, up]
    order = np.sort(values)
    k = int(np.argmax(np.diff(order))) if len(order) > 1 else 0
    cut = 0.5 * (order[k] + order[min(k + 1, len(order) - 1)])
    return (heights[labels] if count >= 2 else points[:, up]) < cut
