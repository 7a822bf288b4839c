"""Contacts (issue 11): finding eyelid margins and lip lines, measuring them, carrying them over."""

from __future__ import annotations

import numpy as np
import pytest

from usdfacekey.engine import contacts as C
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import VARIANTS, MethodOptions

EYES = ((0.6, 0.4), (-0.6, 0.4))
EYE_A, EYE_B = 0.35, 0.12
MOUTH, MOUTH_A, MOUTH_B = (0.0, -0.5), 0.5, 0.012


def _ellipse_radius(points, centre, a, b):
    return np.sqrt(((points[:, 0] - centre[0]) / a) ** 2 + ((points[:, 1] - centre[1]) / b) ** 2)


def synthetic_face(rows=81, cols=121):
    """A height field with two eye slits and a nearly closed mouth slit whose skin dips into them.

    Returns points (n, 3) and triangles (m, 3); the left eye is at +x.
    """
    u, v = np.meshgrid(np.linspace(-1.5, 1.5, cols), np.linspace(-1.0, 1.0, rows))
    points = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    holes = [(c, EYE_A, EYE_B) for c in EYES] + [(MOUTH, MOUTH_A, MOUTH_B)]
    for centre, a, b in holes:
        r = _ellipse_radius(points, centre, a, b)
        points[:, 2] -= 0.2 * np.exp(-np.maximum(r - 1.0, 0.0) / 0.3)
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, 1:].ravel(), index[1:, :-1].ravel()
    tris = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    centroids = points[tris].mean(axis=1)
    inside = np.zeros(len(tris), dtype=bool)
    for centre, ea, eb in holes:
        inside |= _ellipse_radius(centroids, centre, ea, eb) < 1.0
    return points, tris[~inside]


def closing(points, centre, a, b, amount=1.0):
    """Offsets that bring the skin around a slit to its middle line (``amount`` 1 closes it)."""
    r = _ellipse_radius(points, centre, a, b)
    near = np.abs(points[:, 0] - centre[0]) < 1.2 * a
    fall = np.clip(1.0 - (r - 2.0) / 3.0, 0.0, 1.0) * near     # 1 on the margins
    out = np.zeros_like(points)
    out[:, 1] = -amount * (points[:, 1] - centre[1]) * fall
    return out


@pytest.fixture(scope="module")
def face():
    points, tris = synthetic_face()
    return points, tris, C.find_contacts(points, tris)


def test_holes_give_both_eyes_and_the_lips(face):
    points, _tris, found = face
    assert set(found.features) == {"eyeLeft", "eyeRight", "lips"} and not found.problems
    left, right = found.features["eyeLeft"], found.features["eyeRight"]
    assert points[left.vertices, 0].min() > 0 > points[right.vertices, 0].max()
    for f, (cx, cy) in ((left, EYES[0]), (right, EYES[1])):
        # The upper margin lies above the lower one and both span the slit.
        assert np.all(points[f.upper[1:-1], 1] >= cy - 1e-9) and np.all(points[f.lower[1:-1], 1] <= cy + 1e-9)
        assert f.upper[0] == f.lower[0] and f.upper[-1] == f.lower[-1]
        assert np.ptp(points[f.upper, 0]) > 1.8 * EYE_A
        assert f.up[1] > 0.99
        # The rest gap is about the slit's height (the margin is where the dip starts).
        gaps = f.gaps(points)
        assert 0.5 * EYE_B < gaps.min() and gaps.max() < 2.5 * 2 * EYE_B


def test_markers_and_holes_find_the_same_margins(face):
    points, tris, found = face
    f = found.features["eyeLeft"]
    markers = {"eyeInnerLeft": int(f.upper[0]), "eyeOuterLeft": int(f.upper[-1]),
               "upperLidLeft": int(f.upper[len(f.upper) // 2]), "lowerLidLeft": int(f.lower[len(f.lower) // 2])}
    hinted = C.find_contacts(points, tris, markers)
    assert hinted.features["eyeLeft"].origin == "markers"
    assert hinted.features["eyeRight"].origin == "holes"
    np.testing.assert_array_equal(np.sort(hinted.features["eyeLeft"].vertices), np.sort(f.vertices))


def test_gaps_close_and_cross(face):
    points, _tris, found = face
    f = found.features["eyeLeft"]
    rest = f.gaps(points)
    half = f.gaps(points + closing(points, EYES[0], EYE_A, EYE_B, 0.5))
    shut = f.gaps(points + closing(points, EYES[0], EYE_A, EYE_B, 1.0))
    over = f.gaps(points + closing(points, EYES[0], EYE_A, EYE_B, 1.5))
    np.testing.assert_allclose(half, 0.5 * rest, rtol=0.02)
    assert np.abs(shut).max() < 0.02 * EYE_B
    assert np.all(over < 0)
    check = f.check(points + closing(points, EYES[0], EYE_A, EYE_B, 1.5), points)
    assert check["figure"] == 0.0 and check["min"] < 0 and check["crossings"] == len(C.SAMPLES)
    assert f.check(points, points)["crossings"] == 0


def test_not_found_is_a_message_not_an_error():
    points = np.random.default_rng(0).normal(size=(30, 3))
    tris = np.array([[0, 1, 2], [1, 2, 3]])
    found = C.find_contacts(points, tris)
    assert not found and set(found.problems) == set(C.FEATURES)
    assert all("markers" in reason for reason in found.problems.values())
    summary = found.summary(points)
    assert not any(v["found"] for v in summary.values())
    bad = C.find_contacts(points, tris, {"eyeInnerLeft": 0, "eyeOuterLeft": 999, "upperLidLeft": 1,
                                         "lowerLidLeft": 2})
    assert "outside" in bad.problems["eyeLeft"]


def test_overrides_win_and_must_come_in_pairs(face):
    points, tris, found = face
    f = found.features["lips"]
    given = C.find_contacts(points, tris, overrides={"upperLip": f.upper[::-1], "lowerLip": f.lower})
    assert given.features["lips"].origin == "override"
    np.testing.assert_allclose(given.features["lips"].gaps(points), f.gaps(points)[::-1], atol=1e-12)
    lonely = C.find_contacts(points, tris, overrides={"upperLidLeft": found.features["eyeLeft"].upper})
    assert "partner" in lonely.problems["eyeLeft"] and "eyeLeft" not in lonely.features
    short = C.find_contacts(points, tris, overrides={"upperLip": [3], "lowerLip": [4, 5]})
    assert "at least 2" in short.problems["lips"]


def test_solver_moves_the_constrained_vertices_and_fades_to_zero(face):
    points, tris, found = face
    f = found.features["eyeLeft"]
    solver = C.ContactSolver(points, tris)
    shift = np.tile([0.0, -0.05, 0.0], (len(f.upper), 1))
    delta = solver.correction(f, f.upper, shift)
    moved = delta[f.upper, 1]
    assert np.all(moved < -0.8 * 0.05) and np.all(moved > -1.01 * 0.05)
    band = solver.band(f)
    outside = np.setdiff1d(np.arange(len(points)), band)
    assert len(outside) and np.all(delta[outside] == 0.0)


def _carry(points, tris, found, names, offsets, generated, source_offsets, training=()):
    out = offsets.copy()
    report = C.carry_contacts(names, out, generated, points, source_offsets, points, found, found,
                              C.ContactSolver(points, tris))
    return out, report


def test_a_half_blink_is_closed_and_everything_else_left_alone(face):
    points, tris, found = face
    blink = closing(points, EYES[0], EYE_A, EYE_B)
    smile = np.zeros_like(points)
    smile[:, 2] = 0.01 * np.exp(-np.linalg.norm(points[:, :2] - [0.0, -0.8], axis=1) ** 2)
    names = ["eyeBlinkLeft", "mouthSmileLeft", "trained"]
    source = np.stack([blink, smile, blink])
    generated = np.stack([0.5 * blink, smile, 0.3 * blink])
    out, report = _carry(points, tris, found, names, generated, [0, 1], source)
    f = found.features["eyeLeft"]
    width = C.feature_width(f, points)
    assert report["eyeBlinkLeft"]["eyeLeft"]["samples"] > 0
    assert np.abs(f.gaps(points + out[0])).max() <= C.ACTIVE_FRACTION * width
    assert report["eyeBlinkLeft"]["eyeLeft"]["before"] > 0.4 * EYE_B
    np.testing.assert_array_equal(out[1], generated[1])     # the source keeps the eyes open: no constraint
    np.testing.assert_array_equal(out[2], generated[2])     # not generated: never touched


def test_a_shape_that_already_closes_like_the_source_is_bitwise_unchanged(face):
    points, tris, found = face
    blink = closing(points, EYES[0], EYE_A, EYE_B)
    out, report = _carry(points, tris, found, ["eyeBlinkLeft"], blink[None], [0], blink[None])
    assert report["eyeBlinkLeft"]["eyeLeft"]["samples"] == 0
    np.testing.assert_array_equal(out, blink[None])


def test_a_corrective_seals_the_lips_on_top_of_its_trained_base(face):
    points, tris, found = face
    lips = found.features["lips"]
    below = (points[:, 1] < MOUTH[1]) & (np.abs(points[:, 0]) < 0.7)
    fall = np.exp(-np.maximum(MOUTH[1] - points[:, 1], 0.0) / 0.4) * below
    down = np.zeros_like(points)
    down[:, 1] = -0.1 * fall
    seal = closing(points, MOUTH, MOUTH_A, MOUTH_B)
    names = ["jawOpen", "mouthClose"]
    source = np.stack([down, seal - down])      # the source's corrective seals its own jawOpen
    artist_jaw = 1.5 * down                     # the target's artist opens further
    target = np.stack([artist_jaw, seal - down])   # the transferred corrective no longer seals
    assert np.abs(lips.gaps(points + source[0] + source[1])).max() < 0.01
    before = np.median(lips.gaps(points + target[0] + target[1]))
    assert before > 0.04
    out, report = _carry(points, tris, found, names, target, [1], source)
    after = np.median(lips.gaps(points + out[0] + out[1]))
    assert abs(after) < 0.2 * before and report["mouthClose"]["lips"]["samples"] > 0
    np.testing.assert_array_equal(out[0], artist_jaw)
    assert "jawOpen" not in report
    # Alone (no base among the shapes) a corrective is left as it is.
    alone, report = _carry(points, tris, found, ["mouthClose"], target[1:], [0], source[1:])
    np.testing.assert_array_equal(alone, target[1:])
    assert not report


def test_desired_gaps_rules():
    rest = np.full(5, 8.0)
    # Source closes (relative to its rest) -> target closes by the same fraction of its own rest.
    desired, active, on = C.desired_gaps(rest, np.zeros(5), 2 * rest, np.full(5, 4.0), 20.0, 20.0)
    assert np.all(on) and np.all(active) and np.allclose(desired, 0.0)
    # Source stays open and the target does not cross: off.
    desired, active, on = C.desired_gaps(rest, rest, rest, np.full(5, 3.0), 20.0, 20.0)
    assert not on.any() and not active.any()
    # Source stays open, target crosses: undone to just inside the crossing tolerance.
    desired, active, on = C.desired_gaps(rest, rest, rest, np.full(5, -1.0), 20.0, 20.0)
    assert np.all(active) and np.all(desired < 0) and np.all(desired > -C.CROSSING_TOLERANCE * 20.0)
    # Touching at rest and pressed in the shape: the press is carried, but at most PRESS_FRACTION.
    touch = np.full(5, 0.1)
    desired, active, on = C.desired_gaps(touch, touch - 5.0, touch, touch + 1.0, 20.0, 20.0)
    assert np.allclose(desired, -C.PRESS_FRACTION * 20.0) and np.all(active)
    # Source open, its plain transfer closed on the target: held no more open than the transfer.
    held = np.array([0.0, 0.05, 0.0, 5.0, 0.0])
    current = np.array([0.8, 0.05, -0.01, 6.0, -1.0])
    desired, active, on = C.desired_gaps(rest, rest, rest, current, 20.0, 20.0, held)
    assert list(active) == [True, False, False, False, True]       # opened; level; pressed a little; open; crossed
    assert list(on) == [True, True, True, False, True]
    assert np.allclose(desired[:3], held[:3]) and desired[4] < 0
    # Without a transfer the rule is off.
    assert not C.desired_gaps(rest, rest, rest, current, 20.0, 20.0)[1][:4].any()


def test_options_and_presets():
    assert MethodOptions.default().contacts is True
    assert MethodOptions.transfer().contacts is False and MethodOptions.published().contacts is False
    assert VARIANTS["mapped-nocontacts"].contacts is False and VARIANTS["transfer-contacts"].contacts is True


def test_same_topology_generate_is_unchanged_by_contacts(face):
    points, tris, _found = face
    blink = closing(points, EYES[0], EYE_A, EYE_B)
    squint = 0.4 * blink + closing(points, EYES[1], EYE_A, EYE_B, 0.2)
    warped = points * [1.1, 1.0, 1.0]
    names = ["eyeBlinkLeft", "eyeSquintLeft"]
    training = {"eyeSquintLeft": 1.1 * squint}
    a = generate_shapes(warped, tris, points, tris, np.stack([blink, squint]), names, training)
    b = generate_shapes(warped, tris, points, tris, np.stack([blink, squint]), names, training,
                        options=MethodOptions(contacts=False))
    np.testing.assert_array_equal(a.offsets, b.offsets)
    assert a.guards["contact_shapes"] == 0 and "_off" in a.contacts
    # Self-transfer reproduces every shape exactly.
    c = generate_shapes(points, tris, points, tris, np.stack([blink, squint]), names, {"eyeSquintLeft": squint})
    np.testing.assert_allclose(c.offsets[0], blink, atol=1e-9)
