"""The style fit's coarse proxy of dense meshes (engine/proxy.py)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from shared_data import TRAINING, load_face

from usdfacekey.engine import proxy as px
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.style import learn_style, vertex_laplacian, vertex_regions
from usdfacekey.engine.symmetry import find_symmetry

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_memory import subdivided_style_pair  # noqa: E402


def grid(size):
    """A (size x size) grid of points triangulated, as (points (n, 3), triangles (m, 3))."""
    x, y = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(size * size)], axis=1)
    index = np.arange(size * size).reshape(size, size)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()
    return points, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def test_proxy_patches_cover_the_mesh_and_respect_the_node_budget():
    points, triangles = grid(60)
    laplacian = vertex_laplacian(triangles, len(points))
    proxy = px.build_proxy(laplacian, target=300)
    assert proxy.node_count <= 300
    assert proxy.labels.min() == 0 and proxy.labels.max() == proxy.node_count - 1
    assert np.all(np.bincount(proxy.labels) == proxy.sizes)
    # A graph Laplacian: symmetric, rows sum to zero, every node has a neighbour.
    lap = proxy.laplacian.toarray()
    assert np.allclose(lap, lap.T) and np.allclose(lap.sum(axis=1), 0) and np.all(np.diag(lap) > 0)
    # A smaller budget needs wider patches.
    assert px.build_proxy(laplacian, target=100).radius > proxy.radius


def test_restrict_and_lift_keep_constants_and_are_linear():
    points, triangles = grid(40)
    proxy = px.build_proxy(vertex_laplacian(triangles, len(points)), target=200)
    rng = np.random.default_rng(1)
    values = rng.normal(size=(2, len(points), 3))
    assert np.allclose(proxy.restrict(np.ones((2, len(points), 3))), 1.0)
    means = proxy.restrict(values)
    assert means.shape == (2, proxy.node_count, 3)
    assert np.allclose(means[1, proxy.labels[0]], values[1, proxy.labels == proxy.labels[0]].mean(axis=0))
    a, b = rng.normal(size=(proxy.node_count, 3, 2)), rng.normal(size=(proxy.node_count, 3, 2))
    assert np.allclose(proxy.lift(np.full((proxy.node_count, 3, 2), 0.7)), 0.7)
    assert np.allclose(proxy.lift(a + 2 * b), proxy.lift(a) + 2 * proxy.lift(b))
    # The lift is smooth: neighbouring vertices differ far less than neighbouring patches.
    step = proxy.lift(a)[:, 0, 0]
    edges = triangles[:, :2]
    assert np.abs(step[edges[:, 0]] - step[edges[:, 1]]).max() < np.abs(a[:, 0, 0]).max()


def test_proxy_twins_follow_the_mesh_mirror():
    points, triangles = grid(41)
    laplacian = vertex_laplacian(triangles, len(points))
    proxy = px.build_proxy(laplacian, target=150)
    twin = find_symmetry(points, triangles).twin
    nodes = proxy.twins(twin)
    assert nodes.shape == (proxy.node_count,) and np.all(nodes >= 0)
    # A node's twin lies on the other side, as far from the mirror plane as the node.
    centre = proxy.restrict(points[None])[0]
    mirror_x = points[:, 0].max() / 2
    assert np.abs((centre[nodes, 0] - mirror_x) + (centre[:, 0] - mirror_x)).max() < 4.0
    assert np.all(proxy.twins(-np.ones(len(points), dtype=np.int64)) == -1)
    assert proxy.twins(None) is None


def test_style_proxy_option_is_checked():
    assert MethodOptions.default().style_proxy is True
    with pytest.raises(ValueError, match="style proxy"):
        MethodOptions(style_proxy="yes")


def test_style_on_the_subdivided_face_stays_that_of_the_coarse_face():
    """ICT -> ict_stylized, and the same pair subdivided once (37k points, fitted on a proxy):
    the styled held-out shapes on the coarse face's own points stay close to the coarse fit."""
    src, tgt = load_face("ict_source.usdc"), load_face("ict_stylized.usdc")
    train = [src.names.index(t) for t in TRAINING]
    held = [i for i in range(len(src.names)) if i not in train]
    n0 = len(src.points)

    def styled(level):
        target, triangles, triangle_regions, transfer, artist = subdivided_style_pair(src, tgt, level)
        n = len(target)
        laplacian = vertex_laplacian(triangles, n)
        proxy = px.build_proxy(laplacian) if px.wants_proxy(n) else None
        assert (proxy is not None) == (level > 0)
        learned = learn_style(transfer[train], artist[train], laplacian,
                              vertex_regions(triangles, triangle_regions, n),
                              find_symmetry(target, triangles), proxy=proxy)
        return learned.apply(transfer[held])[:, :n0], transfer[held][:, :n0], artist[held][:, :n0]

    coarse, base, truth = styled(0)
    fine, fine_base, _ = styled(1)
    assert np.abs(fine_base - base).max() < 0.05 * np.abs(base).max()     # the transfers agree
    change = np.linalg.norm(coarse - base, axis=(1, 2))
    relative = np.linalg.norm(fine - coarse, axis=(1, 2)) / np.maximum(change, 1e-12 * change.max())
    # Measured: median 0.15, worst 0.73 (the fit on all 37k points: 0.20 and 4.9).
    assert np.median(relative) < 0.25 and relative.max() < 1.0
    # The same quality against the artist's held-out shapes (measured 0.414 coarse, 0.419 proxy).
    coarse_error = np.linalg.norm(coarse - truth) / np.linalg.norm(base - truth)
    fine_error = np.linalg.norm(fine - truth) / np.linalg.norm(base - truth)
    assert fine_error < coarse_error + 0.02 and fine_error < 0.9
