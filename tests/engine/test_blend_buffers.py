"""The blend computed in reused buffers gives the bits of the plain formulas it replaced."""

import numpy as np
import pytest

from usdfacekey.engine import mappings
from usdfacekey.engine.mappings import (
    _SYMMETRIC_INDEX,
    PolarMappings,
    _quaternion_product,
    _rotation_components,
    _rotation_components_into,
    _Workspace,
    compose_components,
    symmetric_exp_components,
    symmetric_product_components,
)


def _polar(rng, k=4, m=300, spread=1.2):
    """Polar mappings of random rotations (angles up to ``spread`` rad) and stretches."""
    axes = rng.normal(size=(k, 3, m))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return PolarMappings(axes, rng.uniform(0, spread, size=(k, m)), 0.3 * rng.normal(size=(k, 6, m)),
                         np.ones((k, m), dtype=bool))


def _plain_exp(a):
    """``symmetric_exp_components`` as plain numpy expressions (fresh arrays, the same order)."""
    absolute = np.abs(a)
    norm = np.maximum.reduce([absolute[_SYMMETRIC_INDEX[i][0]] + absolute[_SYMMETRIC_INDEX[i][1]] +
                              absolute[_SYMMETRIC_INDEX[i][2]] for i in range(3)])
    squarings = np.ceil(np.log2(np.maximum(norm, 1e-300) / mappings._EXP_SCALED_NORM)).clip(0)
    x = a * np.exp2(-squarings)
    c = mappings._INV_FACTORIALS
    x2 = symmetric_product_components(x, x)
    x3 = symmetric_product_components(x2, x)
    x4 = symmetric_product_components(x2, x2)
    high = c[8] * x4 + c[7] * x3
    high += c[6] * x2
    high += c[5] * x
    high[:3] += c[4]
    result = symmetric_product_components(x4, high)
    result += c[3] * x3
    result += c[2] * x2
    result += x
    result[:3] += 1.0
    for step in range(int(squarings.max())):
        rows = np.flatnonzero(squarings > step)
        result[:, rows] = symmetric_product_components(result[:, rows], result[:, rows])
    return result


def _plain_slerp(polar, weights, samples, rows):
    """``PolarMappings._slerp_product`` as plain numpy expressions."""
    r = weights.shape[1]
    q = (np.ones(r), np.zeros(r), np.zeros(r), np.zeros(r))
    for position, sample in enumerate(samples):
        w = weights[sample]
        half = w * (0.5 * polar.rotation_angles[sample, rows])
        zero = w == 0
        sin_half = np.sin(half, out=np.zeros(r), where=~zero)
        cos_half = np.sqrt(1.0 - sin_half * sin_half)
        if np.abs(w).max() * polar.rotation_angles[sample].max() > 0.5 * np.pi:
            np.cos(half, out=cos_half, where=np.abs(half) > 0.25 * np.pi)
        ax, ay, az = polar.rotation_axes[sample][:, rows]
        factor = (cos_half, sin_half * ax, sin_half * ay, sin_half * az)
        q = factor if position == 0 else _plain_quaternion_product(q, factor)
    return q


def _plain_quaternion_product(a, b):
    """The Hamilton product as plain numpy expressions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _plain_rotation(w, x, y, z):
    """Rotation matrices from quaternion components as plain numpy expressions."""
    scale = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * scale, x * scale, y * scale, z * scale
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return np.array([[1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
                     [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
                     [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)]])


def test_buffered_products_match_the_plain_ones():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(4, 50)), rng.normal(size=(4, 50))
    plain = _plain_quaternion_product(tuple(a), tuple(b))
    assert all(np.array_equal(p, q) for p, q in zip(plain, _quaternion_product(tuple(a), tuple(b))))
    buffered = _quaternion_product(tuple(a), tuple(b), out=[np.empty(50) for _ in range(4)], scratch=np.empty(50))
    assert all(np.array_equal(p, q) for p, q in zip(plain, buffered))
    s, t = rng.normal(size=(6, 50)), rng.normal(size=(6, 50))
    assert np.array_equal(symmetric_product_components(s, t),
                          symmetric_product_components(s, t, np.empty((6, 50)), np.empty(50)))
    g, h = rng.normal(size=(3, 3, 50)), rng.normal(size=(3, 3, 50))
    assert np.array_equal(compose_components(g, h), compose_components(g, h, np.empty_like(g), np.empty_like(g)))
    expected = _plain_rotation(*a)
    assert np.array_equal(_rotation_components(*a), expected)
    assert np.array_equal(_rotation_components_into([row.copy() for row in a], _Workspace()), expected)
    q = rng.normal(size=(2, 5, 4))                        # leading axes, the input left as it was
    kept = q.copy()
    assert np.array_equal(mappings.rotation_from_quaternion(q),
                          np.moveaxis(_plain_rotation(*np.moveaxis(q, -1, 0)), (0, 1), (-2, -1)))
    assert np.array_equal(q, kept)


@pytest.mark.parametrize("scale", [0.1, 3.0, 40.0])      # no squaring, a few rows squared, all of them
def test_symmetric_exp_in_buffers_matches_the_plain_formula(scale):
    log = scale * np.random.default_rng(5).normal(size=(6, 400))
    work = _Workspace()
    first = symmetric_exp_components(log, work).copy()
    assert np.array_equal(first, _plain_exp(log))
    assert np.array_equal(symmetric_exp_components(2 * log, work), _plain_exp(2 * log))   # buffers reused


@pytest.mark.parametrize("spread", [0.5, 3.0])             # with and without half-angles past pi / 4
def test_slerp_in_buffers_matches_the_plain_formula(spread):
    rng = np.random.default_rng(7)
    polar = _polar(rng, spread=spread)
    weights = rng.uniform(-0.5, 1.5, size=(4, 300))
    weights[1, ::3] = 0.0                                 # a sample absent from some triangles
    rows = slice(0, 300)
    got = polar._slerp_product(weights, [0, 1, 3], rows, _Workspace())
    assert all(np.array_equal(p, q) for p, q in zip(got, _plain_slerp(polar, weights, [0, 1, 3], rows)))
    assert np.array_equal(np.stack(polar._slerp_product(weights, [], rows)), np.stack([np.ones(300)] +
                                                                                      [np.zeros(300)] * 3))


@pytest.mark.parametrize("rotation", ["slerp", "log"])
def test_blend_in_place_over_right_is_the_product_with_right(rotation, monkeypatch):
    monkeypatch.setattr(mappings, "_BLEND_BLOCK", 64)      # several blocks, the last one shorter
    rng = np.random.default_rng(9)
    polar = _polar(rng)
    right = rng.normal(size=(3, 3, 300))
    for weights in (rng.uniform(0, 1, size=(300, 4)), np.where(rng.random((300, 4)) < 0.5, 0.0, 1.0)):
        expected = compose_components(polar.blend_components(weights, rotation), right)
        assert np.array_equal(polar.blend_components(weights, rotation, right=right), expected)
        into = right.copy()
        assert polar.blend_components(weights, rotation, right=into, out=into) is into
        assert np.array_equal(into, expected)
    with pytest.raises(ValueError):
        polar.blend_components(weights, rotation, out=np.empty((3, 3, 299)))
