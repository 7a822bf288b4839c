"""Properties of the learned style, its shrinkage, soft regions and segmentation (synthetic, fast)."""

import numpy as np
import pytest

from usdfacekey.engine import style as st
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.weights import soft_region_weights


def grid(n=14):
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    points = np.stack([xs.ravel(), ys.ravel(), 0.1 * np.cos(xs.ravel())], axis=1)
    quads = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            quads.append([a, a + 1, a + n + 1, a + n])
    counts = np.full(len(quads), 4)
    mesh = TriangleMesh.from_polygons(points, counts, np.array(quads).ravel())
    return points, mesh


def expressions(points, count=8):
    """Smooth global motions that all cover the grid (different patterns)."""
    x, y = points[:, 0], points[:, 1]
    out = []
    for e in range(count):
        a, b = np.cos(e * 0.9), np.sin(e * 0.9)
        amp = 0.05 * (1.0 + 0.5 * np.cos(np.pi * (a * x + b * y) * (1 + e % 3) / 2))
        d = np.zeros_like(points)
        d[:, 2] = amp
        d[:, 1] = 0.3 * amp * a
        out.append(d)
    return np.array(out)


def run(points, mesh, offsets, training, **kw):
    names = [f"e{i}" for i in range(len(offsets))]
    regions = (points[mesh.triangles].mean(axis=1)[:, 0] > 0).astype(np.int64)
    return names, generate_shapes(points, mesh.triangles, points, mesh.triangles, offsets, names,
                                  {names[i]: a for i, a in training.items()}, regions, ["right", "left"],
                                  options=MethodOptions(**kw))


def test_consistent_gain_in_a_region_is_recovered_and_training_is_exact():
    points, mesh = grid()
    offsets = expressions(points)
    gain = 1.0 + 0.5 / (1.0 + np.exp(-12 * points[:, 0]))       # 1.5x on the left (x > 0), smooth
    train = {i: gain[:, None] * offsets[i] for i in range(5)}
    names, res = run(points, mesh, offsets, train, method="styled", style="gain")
    for i, a in train.items():
        assert np.array_equal(res.offsets[i], a)
    held = list(range(5, 8))
    truth = gain[None, :, None] * offsets[held]
    err_style = np.linalg.norm(res.offsets[held] - truth)
    err_transfer = np.linalg.norm(res.transfer[held] - truth)
    assert err_style < 0.25 * err_transfer
    assert res.learned["alpha_global"] > 0.8
    left = points[:, 0] > 0.3
    ratio = np.linalg.norm(res.offsets[held][:, left]) / np.linalg.norm(offsets[held][:, left])
    assert ratio == pytest.approx(1.5, abs=0.12)   # ridge prior and alpha < 1 shrink a little


def test_default_method_keeps_training_exact():
    points, mesh = grid(10)
    offsets = expressions(points, 6)
    train = {i: 1.3 * offsets[i] for i in range(3)}
    _, res = run(points, mesh, offsets, train)
    for i, a in train.items():
        assert np.array_equal(res.offsets[i], a)
    assert np.all(np.isfinite(res.offsets))


def test_inconsistent_training_shrinks_to_plain_transfer():
    points, mesh = grid()
    offsets = expressions(points)
    factors = [1.5, 0.5, 1.5, 0.5, 1.5, 0.5]                   # no consistent style
    train = {i: f * offsets[i] for i, f in enumerate(factors)}
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    _, alpha, _ = st.cross_validated_alpha(np.array([offsets[i] for i in train]),
                                            np.array(list(train.values())), lap, model="gain")
    assert alpha < 0.05
    _, res = run(points, mesh, offsets, train)                  # default method
    held = [6, 7]
    change = np.linalg.norm(res.offsets[held] - res.transfer[held]) / np.linalg.norm(res.transfer[held])
    assert change < 0.05


def test_self_transfer_learns_nothing():
    points, mesh = grid(10)
    offsets = expressions(points, 6)
    _, res = run(points, mesh, offsets, {i: offsets[i] for i in range(3)})
    assert np.allclose(res.offsets, offsets, atol=1e-9)


@pytest.mark.parametrize("rings", [0, 1, 3])
def test_soft_region_weights_partition_of_unity(rings):
    points, mesh = grid(8)
    regions = (np.arange(len(mesh.triangles)) * 7 % 3).astype(np.int64)
    w = soft_region_weights(mesh.triangles, regions, 3, rings)
    assert w.shape == (len(mesh.triangles), 3)
    assert np.allclose(w.sum(axis=1), 1.0) and np.all(w >= 0)
    if rings == 0:
        assert np.array_equal(w.argmax(axis=1), regions)


def test_fields_are_unit_free():
    points, mesh = grid(10)
    offsets = expressions(points, 6)
    artist = 1.3 * offsets
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    a = st.fit_point_style(offsets, artist, lap, "linear").maps
    b = st.fit_point_style(100 * offsets, 100 * artist, lap, "linear").maps
    assert np.allclose(a, b, atol=1e-8)


def test_segmentation_is_deterministic_and_covers_faces():
    from usdfacekey.engine.gradients import gradients_between
    from usdfacekey.regions.gradient_kmeans import segment_regions
    points, mesh = grid(12)
    offsets = expressions(points, 4)
    grads = np.array([gradients_between(points, points + d, mesh.triangles) for d in offsets])
    a = segment_regions(points, mesh.triangles, mesh.triangle_face, mesh.face_count, grads, count=3)
    b = segment_regions(points, mesh.triangles, mesh.triangle_face, mesh.face_count, grads, count=3)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert a[0].shape == (mesh.face_count,) and a[0].max() < len(a[1])


def test_scale_free_confidence_one_big_fold_cannot_outvote_small_losing_ones():
    num, den = np.array([10.0]), np.array([12.0])
    folds = np.array([10.5, -0.1, -0.1, -0.1, -0.1, -0.1])        # jawOpen-like fold gains, the rest lose
    scale = np.array([100.0, 1.0, 1.0, 1.0, 1.0, 1.0])             # residual each fold tries to explain
    _, raw, _ = st.shrinkage_from_evidence(num, den, 1.0, folds, 1.0)
    _, free, _ = st.shrinkage_from_evidence(num, den, 1.0, folds, 1.0, scale)
    assert raw > 0.5 and free == 0.0
    _, same, _ = st.shrinkage_from_evidence(num, den, 1.0, np.abs(folds), 1.0, scale)   # all gain: no penalty
    assert same == pytest.approx(10.0 / 12.0)
