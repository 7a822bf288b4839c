"""The two-level preconditioner of the style fields (engine.multilevel) and engine.memory."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from usdfacekey.engine import multilevel as ml
from usdfacekey.engine import style as st
from usdfacekey.engine.memory import release_freed_memory
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.symmetry import find_symmetry


def grid(n):
    """A mirror-symmetric (about x = 0) curved patch of n x n points."""
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    points = np.stack([xs.ravel(), ys.ravel(), 0.2 * np.cos(1.3 * xs.ravel())], axis=1)
    quads = [[j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i]
             for j in range(n - 1) for i in range(n - 1)]
    return points, TriangleMesh.from_polygons(points, np.full(len(quads), 4), np.array(quads).ravel()).triangles


@pytest.mark.parametrize("radius", [1, 2, 4])
def test_aggregates_are_connected_patches_within_the_radius(radius):
    points, tris = grid(30)
    lap = st.vertex_laplacian(tris, len(points))
    labels = ml.aggregates(lap, radius)
    m = labels.max() + 1
    assert labels.min() == 0 and np.array_equal(np.unique(labels), np.arange(m))
    assert 1 < m < len(points) / (radius + 1)
    adjacency = sp.csr_matrix(lap)
    adjacency.data[:] = 1.0
    hops = csgraph.shortest_path(adjacency, unweighted=True)
    for a in range(m):
        members = np.flatnonzero(labels == a)
        inside = adjacency[members][:, members]
        assert csgraph.connected_components(inside, directed=False)[0] == 1      # one patch
        assert hops[np.ix_(members, members)].max() <= 2 * radius     # every member within radius of the seed
    assert np.array_equal(ml.aggregates(sp.csr_matrix(lap.toarray()), radius), labels)   # deterministic


@pytest.mark.parametrize("mirror", [0.0, 0.4])
def test_two_level_solves_the_same_system_as_block_jacobi(mirror, monkeypatch):
    points, tris = grid(24)
    n, f, c = len(points), 6, 3
    lap = st.vertex_laplacian(tris, n)
    twins = find_symmetry(points, tris).twin
    rng = np.random.default_rng(5)
    raw = rng.normal(size=(n, f, 4)) * (points[:, 0] > 0.3)[:, None, None]      # data on one side only
    blocks = raw @ raw.transpose(0, 2, 1)
    rhs = rng.normal(size=(n, f, c))
    feature_map = st.mirror_feature_map("onesided")
    signs = np.array([-1.0, 1.0, 1.0])
    monkeypatch.setattr(st, "FIELD_TOLERANCE", 1e-12)
    plain = st._solve_fields(blocks, rhs, 0.05, 1.0, lap, twins, mirror, feature_map, signs, multilevel=False)
    two = st._solve_fields(blocks, rhs, 0.05, 1.0, lap, twins, mirror, feature_map, signs, multilevel=True)
    assert np.abs(two - plain).max() < 1e-8 * np.abs(plain).max()
    monkeypatch.setattr(ml, "DEFAULT_RADIUS", 2)
    start = plain + 0.1 * rng.normal(size=plain.shape)
    again = st._solve_fields(blocks, rhs, 0.05, 1.0, lap, twins, mirror, feature_map, signs, start, multilevel=True)
    assert np.abs(again - plain).max() < 1e-8 * np.abs(plain).max()


def test_multilevel_is_off_below_min_points_and_results_are_unchanged():
    points, tris = grid(12)
    n = len(points)
    assert n < ml.MIN_POINTS
    lap = st.vertex_laplacian(tris, n)
    rng = np.random.default_rng(2)
    blocks = np.abs(rng.normal(size=(n, 1, 1)))
    rhs = rng.normal(size=(n, 1, 1))
    default = st._solve_fields(blocks, rhs, 0.2, 1.0, lap, None, 0.0, np.eye(1), np.ones(1))
    plain = st._solve_fields(blocks, rhs, 0.2, 1.0, lap, None, 0.0, np.eye(1), np.ones(1), multilevel=False)
    assert np.array_equal(default, plain)


def test_release_freed_memory_changes_nothing():
    a = np.arange(10.0)
    assert isinstance(release_freed_memory(), bool)
    assert np.array_equal(a, np.arange(10.0))
