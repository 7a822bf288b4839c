import numpy as np
import pytest

from usdfacekey.engine import metrics as ev


def square():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    triangles = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    return points, triangles


def test_perfect_prediction():
    points, tri = square()
    true = np.zeros_like(points)
    true[2] = [0, 0, 0.5]
    m = ev.shape_metrics(true, true, 0.1, points, tri)
    assert m["rms"] == 0 and m["moving"] == 0 and m["leak"] == 0
    assert m["cosine"] == pytest.approx(1.0) and m["peak"] == pytest.approx(1.0) and m["flips"] == 0


def test_units_and_values():
    points, tri = square()
    true = np.zeros_like(points)
    true[2] = [0, 0, 1.0]               # 1 unit = 100 mm at 0.1 m/unit
    pred = np.zeros_like(points)
    pred[2] = [0, 0, 0.5]
    pred[0] = [0.01, 0, 0]              # leak of 1 mm on a resting point
    m = ev.shape_metrics(pred, true, 0.1, points, tri)
    assert m["rms"] == pytest.approx(np.sqrt((50.0 ** 2 + 1.0) / 5))
    assert m["moving"] == pytest.approx(50.0)
    assert m["leak"] == pytest.approx(1.0 / 4)
    assert m["peak"] == pytest.approx(0.5)
    assert m["cosine"] == pytest.approx(0.5 / np.sqrt(0.25 + 1e-4))


def test_cosine_and_peak_scale_invariance():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(20, 3))
    m = ev.shape_metrics(0.7 * true, true, 1.0)
    assert m["cosine"] == pytest.approx(1.0)
    assert m["peak"] == pytest.approx(0.7)
    m = ev.shape_metrics(-true, true, 1.0)
    assert m["cosine"] == pytest.approx(-1.0)


def test_flips_exclude_the_truths_own():
    points, tri = square()
    flip = np.zeros_like(points)
    flip[2] = [-2.0, -2.0, 0]           # drags vertex 2 across: reverses triangles touching it
    mask = ev.flipped_triangles(points, tri, flip)
    assert mask.any()
    assert ev.shape_metrics(flip, np.zeros_like(points), 1.0, points, tri)["flips"] == int(mask.sum())
    assert ev.shape_metrics(flip, flip, 1.0, points, tri)["flips"] == 0


def test_evaluate_regions_zero_and_aggregate():
    points, tri = square()
    true = np.zeros((2, 5, 3))
    true[0, 2] = [0, 0, 1]
    true[1, 4] = [0, 0.5, 0]
    zero = ev.zero_shape(true, ["a", "b"], 1.0, rest_points=points, triangles=tri,
                         triangle_regions=np.array([0, 0, 1]), region_names=["left", "right"])
    assert zero.shapes["a"]["rms"] == pytest.approx(1000 * np.sqrt(1 / 5))
    assert np.isnan(zero.shapes["a"]["cosine"])
    assert zero.mean["rms"] == pytest.approx(np.mean([1000 * np.sqrt(1 / 5), 500 * np.sqrt(1 / 5)]))
    assert set(zero.regions["a"]) == {"left", "right"}
    assert zero.regions["b"]["left"]["rms"] == 0.0            # vertex 4 is only in the right region
    good = ev.evaluate(true, true, ["a", "b"], 1.0)
    assert ev.worse_count(zero, good) == 2 and ev.worse_count(good, zero) == 0
    s = ev.summary(good, zero)
    assert s["rms_ratio"] == 0 and s["worse10"] == 0
