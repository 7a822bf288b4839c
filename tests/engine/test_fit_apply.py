"""Fit once, apply per batch (issue 13): the same shapes as one ``generate_shapes`` call."""

import numpy as np
import pytest
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine import method
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import apply_fitted, fit_training, generate_shapes
from usdfacekey.engine.options import MethodOptions


def _job(seed=0):
    points, counts, indices = grid_patch(12, 14)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    tris = mesh.triangles
    target = smooth_warp(points, 0.2)
    rng = np.random.default_rng(seed)
    names, offsets = [], []
    for e in range(9):
        c = rng.uniform(-0.8, 0.8, size=2)
        names.append(f"e{e}")
        offsets.append(bump_offsets(points, [c[0], c[1], 0.0], rng.uniform(0.4, 0.9), rng.normal(size=3) * 0.1))
    offsets = np.stack(offsets)
    training = {n: 1.3 * smooth_warp(points + offsets[i], 0.2) - 1.3 * target for i, n in enumerate(names)
                if n in ("e0", "e3", "e5")}
    regions = (target[tris].mean(axis=1)[:, 0] > 0).astype(np.int64)
    return target, tris, points, offsets, names, training, regions


@pytest.mark.parametrize("chunk_bytes", [None, 1], ids=["chunks", "one-expression-chunks"])
@pytest.mark.parametrize("options", [MethodOptions.default(), MethodOptions.published(), MethodOptions.transfer()],
                         ids=["default", "published", "transfer"])
def test_batches_of_one_fit_agree_with_one_call(options, chunk_bytes, monkeypatch):
    target, tris, points, offsets, names, training, regions = _job()
    whole = generate_shapes(target, tris, points, tris, offsets, names, training, regions, ["left", "right"],
                            options=options)
    if chunk_bytes is not None:   # gradients one expression at a time (what big meshes get)
        monkeypatch.setattr(method, "_CHUNK_BYTES", chunk_bytes)
    train = [n for n in names if n in training]
    index = {n: i for i, n in enumerate(names)}
    fitted = fit_training(target, tris, points, tris, offsets[[index[n] for n in train]], train, training,
                          regions, ["left", "right"], options=options)
    others = [n for n in names if n not in training]
    guards = {}
    for batch in (others[:2], others[2:5], others[5:]):
        batch_names = train + batch
        part = apply_fitted(fitted, target, tris, points, tris, offsets[[index[n] for n in batch_names]],
                            batch_names, training, regions, ["left", "right"])
        for n in batch_names:
            a, b = whole.offsets[index[n]], part.offsets[part.names.index(n)]
            assert np.allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(a).max()), n
            if n in batch:
                wa, wb = whole.weights.get(n, {}), part.weights.get(n, {})
                assert wa.keys() == wb.keys()
                for r in wa:
                    assert wa[r] == pytest.approx(wb[r], rel=1e-9, abs=1e-15), (n, r)
        for k in ("flips_before_repair", "flips_remaining", "gated_shapes"):
            guards[k] = guards.get(k, 0) + part.guards.get(k, 0)
        assert part.learned == whole.learned
    for k, v in guards.items():
        assert v == whole.guards.get(k, 0), k


def test_apply_refuses_other_training_samples():
    target, tris, points, offsets, names, training, regions = _job(1)
    fitted = fit_training(target, tris, points, tris, offsets[[0, 3]], ["e0", "e3"],
                          {k: training[k] for k in ("e0", "e3")}, regions, ["left", "right"])
    with pytest.raises(ValueError, match="training"):
        apply_fitted(fitted, target, tris, points, tris, offsets, names, training, regions, ["left", "right"])


def test_batches_share_the_fits_mesh_figures_only_on_its_mesh_and_regions():
    target, tris, points, offsets, names, training, regions = _job(2)
    train = [n for n in names if n in training]
    index = {n: i for i, n in enumerate(names)}
    fitted = fit_training(target, tris, points, tris, offsets[[index[n] for n in train]], train, training,
                          regions, ["left", "right"])
    assert "mesh" in fitted.memo
    batch = train + [n for n in names if n not in training][:3]
    rows = offsets[[index[n] for n in batch]]
    shared = method.make_problem(target, tris, points, tris, rows, batch, training, regions, ["left", "right"])
    assert method._same_mesh(shared, fitted.memo)
    for other in (1 - regions, regions):           # other regions; other points
        points_of = target if other is not regions else target * 1.01
        problem = method.make_problem(points_of, tris, points, tris, rows, batch, training, other,
                                      ["left", "right"])
        assert not method._same_mesh(problem, fitted.memo)
    part = apply_fitted(fitted, target, tris, points, tris, rows, batch, training, regions, ["left", "right"])
    assert {"rest_normals", "vertex_adjacency", "region_membership", "vertex_regions"} <= set(fitted.memo)
    again = apply_fitted(fitted, target, tris, points, tris, rows, batch, training, regions, ["left", "right"])
    assert np.array_equal(part.offsets, again.offsets) and part.guards == again.guards
