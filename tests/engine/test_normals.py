"""engine.normals: the turn of an authored normal as the computed normal turns."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.engine.mesh import triangulate  # noqa: E402
from usdfacekey.engine.normals import normal_offsets, rotate_between, vertex_normals  # noqa: E402


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_the_rotation_takes_c0_to_c1_and_keeps_lengths_and_angles():
    rng = np.random.default_rng(3)
    c0, c1, a = _unit(rng, 500), _unit(rng, 500), _unit(rng, 500) * rng.uniform(0.5, 2.0, (500, 1))
    assert np.allclose(rotate_between(c0, c0, c1), c1, atol=1e-12)
    turned = rotate_between(a, c0, c1)
    assert np.allclose(np.linalg.norm(turned, axis=1), np.linalg.norm(a, axis=1), atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", turned, c1), np.einsum("ij,ij->i", a, c0), atol=1e-12)
    # the axis c0 x c1 is left where it is (the smallest rotation)
    axis = np.cross(c0, c1)
    assert np.allclose(rotate_between(axis, c0, c1), axis, atol=1e-12)


def test_degenerate_rows_are_left_alone():
    a = np.array([[0.0, 0.0, 1.0]] * 3)
    c0 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    c1 = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    assert np.array_equal(rotate_between(a, c0, c1), a)


def test_authored_equal_to_computed_follows_the_deformed_computed_normals():
    points, counts, indices = make_corpus.grid()
    triangles, _ = triangulate(counts, indices, len(points))
    offsets = make_corpus.shape_offsets(points, "jawOpen")
    rest = vertex_normals(points, triangles)
    out = rest + normal_offsets(points, triangles, offsets, rest)
    assert np.allclose(out, vertex_normals(points + offsets, triangles), atol=1e-12)
    assert np.all(np.linalg.norm(normal_offsets(points, triangles, np.zeros_like(points), rest), axis=1) < 1e-15)
