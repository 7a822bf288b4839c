"""Sparse SPD solves (usdfacekey.engine.spd): both orderings, CG and its fallback."""

import numpy as np
import pytest
import scipy.sparse as sp
from synthetic import grid_patch

from usdfacekey.engine import spd
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.style import vertex_laplacian


def style_like_system(seed=0):
    points, counts, indices = grid_patch(rows=20, cols=24)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    rng = np.random.default_rng(seed)
    laplacian = vertex_laplacian(mesh.triangles, mesh.point_count)
    return (sp.diags(rng.uniform(0.0, 2.0, mesh.point_count) + 0.05) + laplacian).tocsr(), \
        rng.normal(size=mesh.point_count)


@pytest.mark.parametrize("limit", [0, 10 ** 9])
def test_factor_spd_solves_with_either_ordering(monkeypatch, limit):
    monkeypatch.setattr(spd, "MINIMUM_DEGREE_LIMIT", limit)
    matrix, rhs = style_like_system()
    solution = spd.factor_spd(matrix).solve(rhs)
    assert np.allclose(matrix @ solution, rhs, rtol=0, atol=1e-10 * np.abs(rhs).max())


def test_conjugate_gradients_agree_with_the_factorization():
    matrix, rhs = style_like_system(1)
    direct = spd.factor_spd(matrix).solve(rhs)
    iterative = spd.solve_spd(matrix, rhs)
    assert np.abs(iterative - direct).max() <= 1e-9 * np.abs(direct).max()
    assert np.array_equal(spd.solve_spd(matrix, np.zeros_like(rhs)), np.zeros_like(rhs))


def test_solve_spd_falls_back_to_the_factorization(monkeypatch):
    matrix, rhs = style_like_system(2)
    direct = spd.factor_spd(matrix).solve(rhs)
    calls = []
    real = spd.factor_spd
    monkeypatch.setattr(spd, "factor_spd", lambda m: calls.append(1) or real(m))
    monkeypatch.setattr(spd, "CG_TOLERANCE", 1e-300)          # CG cannot get there: the direct path answers
    assert np.allclose(spd.solve_spd(matrix, rhs), direct, rtol=1e-12, atol=1e-12)
    assert calls == [1]
