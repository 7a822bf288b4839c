"""Mappings kept in single precision (``mappings.BLEND_DTYPE``, what a job's fit stores): the blend
computes in float32 and returns float64 that agree with a float64 blend to float32's precision;
det > 0 still holds; each sample's own mapping is reproduced from it; the fit stores that type."""

import numpy as np
import pytest
from test_fit_apply import _job

from usdfacekey.engine.mappings import (
    BLEND_DTYPE,
    PolarMappings,
    _Workspace,
    determinant_components,
    symmetric_exp_components,
)
from usdfacekey.engine.method import fit_training
from usdfacekey.engine.options import MethodOptions


def _random_mappings(rng, k=5, m=2000):
    """``(k, 3, 3, m)`` mappings: rotations up to ~2 rad times stretches, a few near-identity."""
    g = np.eye(3)[None, :, :, None] + 0.6 * rng.normal(size=(k, 3, 3, m))
    g = np.where((determinant_components(g) < 0)[:, None, None, :], -g, g)   # det > 0: no reflections
    g[:, :, :, :50] = np.eye(3)[None, :, :, None] + 1e-7 * rng.normal(size=(k, 3, 3, 50))
    return g


def _single(polar: PolarMappings) -> PolarMappings:
    return PolarMappings(*(a.astype(np.float32) for a in (polar.rotation_axes, polar.rotation_angles,
                                                          polar.log_stretches)), polar.valid)


@pytest.mark.parametrize("rotation", ["slerp", "log"])
def test_single_precision_blend_agrees_with_double(rotation):
    rng = np.random.default_rng(4)
    polar = PolarMappings.from_components(_random_mappings(rng))
    single = _single(polar)
    assert single.dtype == np.float32 and polar.dtype == np.float64
    weights = rng.dirichlet(np.ones(polar.sample_count), size=polar.triangle_count) * rng.uniform(0, 1.5)
    weights[:100] = 0.0
    right = np.eye(3)[:, :, None] + 0.2 * rng.normal(size=(3, 3, polar.triangle_count))
    for kwargs in ({}, {"right": right}):
        double_blend = polar.blend_components(weights, rotation, **kwargs)
        single_blend = single.blend_components(weights, rotation, **kwargs)
        assert single_blend.dtype == np.float64
        scale = np.abs(double_blend).max()
        assert np.abs(single_blend - double_blend).max() <= 1e-5 * scale
        # Weight 0 everywhere: exactly the identity (or ``right``), no rounding at all.
        expected = right[..., :100] if kwargs else np.broadcast_to(np.eye(3)[:, :, None], (3, 3, 100))
        assert np.array_equal(single_blend[..., :100], expected)
    assert (determinant_components(single.blend_components(weights, rotation)) > 0).all()


def test_single_precision_parts_reproduce_each_sample():
    rng = np.random.default_rng(5)
    g = _random_mappings(rng, k=3, m=1500)
    polar = PolarMappings.from_components(g)
    single = _single(polar)
    for sample in range(3):
        one_hot = np.zeros((1500, 3))
        one_hot[:, sample] = 1.0
        blended, valid = single.blend_components(one_hot), polar.valid[sample]
        assert valid.mean() > 0.9          # the guard's identity (nearly singular ones) aside
        own = g[sample][..., valid]
        error = np.abs(blended[..., valid] - own).max()
        assert error <= 1e-5 * np.abs(own).max(), error


def test_symmetric_exp_keeps_single_precision():
    rng = np.random.default_rng(6)
    log = 0.8 * rng.normal(size=(6, 3000))
    log[:, :10] = 0.0
    double = symmetric_exp_components(log)
    single = symmetric_exp_components(log.astype(np.float32))
    assert single.dtype == np.float32 and double.dtype == np.float64
    assert np.abs(single - double).max() <= 1e-5 * np.abs(double).max()
    with pytest.raises(ValueError, match="workspace"):
        symmetric_exp_components(log.astype(np.float32), _Workspace(np.float64))
    assert np.all(np.isfinite(single))


def test_the_fit_keeps_its_mappings_in_the_blend_type():
    target, tris, points, offsets, names, training, regions = _job()
    train = [n for n in names if n in training]
    index = {n: i for i, n in enumerate(names)}
    fitted = fit_training(target, tris, points, tris, offsets[[index[n] for n in train]], train, training,
                          regions, ["left", "right"], options=MethodOptions.default())
    polar = fitted.mappings.polar
    assert BLEND_DTYPE == np.float32 and polar.dtype == BLEND_DTYPE
    assert polar.rotation_axes.dtype == polar.rotation_angles.dtype == BLEND_DTYPE
