"""engine.rigid: rigid fits, sphere fit, carrying a motion through a similarity, learned style."""

import numpy as np
import pytest

from usdfacekey.engine import rigid
from usdfacekey.engine.alignment import Similarity, random_rotation


@pytest.fixture
def rng():
    return np.random.default_rng(14)


def test_fit_rigid_recovers_a_motion(rng):
    pts = rng.normal(size=(50, 3))
    r, t = random_rotation(rng), rng.normal(size=3)
    m = rigid.fit_rigid(pts, pts @ r.T + t)
    assert np.allclose(m.rotation, r, atol=1e-10) and np.allclose(m.translation, t, atol=1e-10)
    assert rigid.rigid_residual(pts, pts @ r.T + t - pts, m) < 1e-10


def test_fit_rigid_never_reflects(rng):
    pts = rng.normal(size=(30, 3))
    mirrored = pts * [-1.0, 1.0, 1.0]
    m = rigid.fit_rigid(pts, mirrored)
    assert np.linalg.det(m.rotation) == pytest.approx(1.0)


def test_sphere_fit(rng):
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre, radius = rigid.fit_sphere(np.array([1.0, -2.0, 3.0]) + 1.5 * d)
    assert np.allclose(centre, [1.0, -2.0, 3.0]) and radius == pytest.approx(1.5)


def test_conjugate_commutes_with_the_similarity(rng):
    pts = rng.normal(size=(20, 3))
    m = rigid.RigidMotion(random_rotation(rng), rng.normal(size=3))
    s = Similarity(2.5, random_rotation(rng), rng.normal(size=3))
    carried = rigid.conjugate(m, s.scale, s.rotation, s.translation)
    assert np.allclose(carried.apply(s.apply(pts)), s.apply(m.apply(pts)))


def test_styled_scales_the_turn_about_the_training_axis_only():
    pivot = np.array([0.0, 1.0, -2.0])
    turn = rigid.rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(20.0))
    open_jaw = rigid.RigidMotion(turn, pivot - turn @ pivot)
    artist = rigid.RigidMotion(rigid.rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(24.0)), np.zeros(3))
    artist = rigid.RigidMotion(artist.rotation, pivot - artist.rotation @ pivot)
    style = rigid.style_gains([(open_jaw, artist)], np.zeros(3), 1.0)
    assert style.rotation_gain == pytest.approx(1.2) and style.translation_gain == 1.0
    out = rigid.styled(open_jaw, np.zeros(3), style)
    assert out.angle_deg == pytest.approx(24.0)
    assert np.allclose(out.apply(pivot), pivot)              # same hinge
    # A sideways turn (about y) and a slide are not the opening: kept as they are.
    side = rigid.RigidMotion(rigid.rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(3.0)),
                             np.array([0.5, 0.0, 0.0]))
    assert np.allclose(rigid.styled(side, np.zeros(3), style).rotation, side.rotation, atol=1e-9)
    assert rigid.styled(open_jaw, np.zeros(3), rigid.Style()) is open_jaw


def test_slide_gain():
    a = rigid.RigidMotion(np.eye(3), np.array([1.0, 0.0, 0.0]))
    b = rigid.RigidMotion(np.eye(3), np.array([1.3, 0.0, 0.0]))
    style = rigid.style_gains([(a, b)], np.zeros(3), 1.0)
    assert style.translation_gain == pytest.approx(1.3) and style.rotation_gain == 1.0
    assert np.allclose(rigid.styled(a, np.zeros(3), style).translation, [1.3, 0.0, 0.0])


def test_motion_errors(rng):
    pts = rng.normal(size=(40, 3))
    truth = rigid.RigidMotion(rigid.rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(10.0)), np.zeros(3))
    est = rigid.RigidMotion(rigid.rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(13.0)), np.zeros(3))
    e = rigid.motion_errors(est, truth, pts)
    assert e["rotation_deg"] == pytest.approx(3.0) and e["amplitude_ratio"] == pytest.approx(1.3, rel=0.01)
