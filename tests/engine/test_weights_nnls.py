"""engine.weights.nnls (numpy Lawson-Hanson, no scipy.optimize import) agrees with scipy's."""

from __future__ import annotations

import numpy as np
import pytest

from usdfacekey.engine.weights import nnls


@pytest.mark.parametrize("seed", range(40))
def test_agrees_with_scipy(seed):
    optimize = pytest.importorskip("scipy.optimize")
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 24))
    a = rng.normal(size=(k, k)) + (np.eye(k) * rng.uniform(0, 3))
    b = rng.normal(size=k) * rng.uniform(0.1, 10)
    x, r = nnls(a, b)
    y, q = optimize.nnls(a, b)
    assert np.all(x >= 0)
    assert r <= q + 1e-9 * max(1.0, q)                   # at least as good a fit
    assert np.allclose(x, y, rtol=1e-7, atol=1e-9)


def test_edge_cases():
    x, r = nnls(np.eye(3), np.array([-1.0, -2.0, -3.0]))
    assert np.array_equal(x, np.zeros(3)) and np.isclose(r, np.sqrt(14))
    x, _ = nnls(np.eye(2), np.array([2.0, 3.0]))
    assert np.allclose(x, [2.0, 3.0])
    x, _ = nnls(np.zeros((2, 2)), np.array([1.0, 1.0]))
    assert np.array_equal(x, np.zeros(2))
