"""CHOLMOD (optional) and SuperLU give the same solves; the transfer agrees whichever ran."""

import numpy as np
import pytest
import scipy.sparse as sp
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine import spd
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import plain_transfer
from usdfacekey.engine.solver_choice import SOLVER_VARIABLE, cholmod_installed
from usdfacekey.engine.transfer import TransferSolver

pytestmark = pytest.mark.skipif(not cholmod_installed(), reason="scikit-sparse (CHOLMOD, optional) is not installed")


def test_factorizations_agree(monkeypatch):
    rng = np.random.default_rng(3)
    a = sp.random(400, 400, density=0.01, random_state=3)
    matrix = (a @ a.T + 2.0 * sp.identity(400)).tocsc()
    rhs = rng.normal(size=(400, 3))
    solutions = {}
    for name in ("superlu", "cholmod"):
        monkeypatch.setenv(SOLVER_VARIABLE, name)
        assert spd.solver_backend() == name
        solutions[name] = spd.factor_spd(matrix).solve(rhs)
    assert np.allclose(matrix @ solutions["cholmod"], rhs, atol=1e-10)
    assert np.allclose(solutions["cholmod"], solutions["superlu"], rtol=1e-10, atol=1e-12)


def test_transfer_agrees_across_backends(monkeypatch):
    points, counts, indices = grid_patch(10, 12)
    tris = TriangleMesh.from_polygons(points, counts, indices).triangles
    target = smooth_warp(points, 0.2)
    offsets = np.stack([bump_offsets(points, [0.2, -0.1, 0.0], 0.6, [0.0, 0.0, 0.2]),
                        bump_offsets(points, [-0.4, 0.3, 0.0], 0.5, [0.1, 0.0, 0.0])])
    out = {}
    for name in ("superlu", "cholmod"):
        monkeypatch.setenv(SOLVER_VARIABLE, name)
        out[name], _ = plain_transfer(TransferSolver(target, tris), points, tris, offsets)
    scale = np.abs(out["superlu"]).max()
    assert np.abs(out["cholmod"] - out["superlu"]).max() <= 1e-9 * scale
