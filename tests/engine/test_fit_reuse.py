"""The training fit's shortcuts give the numbers of the work they replace, bit for bit.

The blend shrinkage's folds blend all K mappings with the fold's at weight 0 (no copy of the
others'), gradients are the same one sample at a time or batched, the Laplacian's edges come
from a 1-d key, the proxy lifts a gain field's one column, and the symmetry's ICP stops when its
plane repeats.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from usdfacekey.engine import proxy as px
from usdfacekey.engine.gradients import gradient_components, inverse_frames
from usdfacekey.engine.mappings import PolarMappings
from usdfacekey.engine.style import vertex_laplacian
from usdfacekey.engine.symmetry import find_symmetry


def grid(size, bulge=0.0):
    """A (size x size) grid triangulated, as (points (n, 3), triangles (m, 3))."""
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, size), np.linspace(-1.0, 1.0, size))
    points = np.stack([x.ravel(), y.ravel(), bulge * (1 - x.ravel() ** 2 - y.ravel() ** 2)], axis=1)
    index = np.arange(size * size).reshape(size, size)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()
    return points, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def _polar(k, m, seed=0):
    rng = np.random.default_rng(seed)
    mappings = np.eye(3)[None, :, :, None] + 0.3 * rng.normal(size=(k, 3, 3, m))
    return PolarMappings.from_components(mappings), rng


@pytest.mark.parametrize("rotation", ["slerp", "log"])
def test_a_blend_with_the_left_out_samples_at_zero_is_the_blend_of_the_others(rotation):
    polar, rng = _polar(6, 700)
    weights = rng.uniform(-0.2, 1.0, size=(700, 4))
    weights[:50] = 0.0                                         # triangles no sample acts on
    weights[100:200, 1] = 0.0
    right = np.eye(3)[:, :, None] + 0.1 * rng.normal(size=(3, 3, 700))
    others = [0, 2, 3, 5]
    padded = np.zeros((700, 6))
    padded[:, others] = weights
    subset = polar.subset(others).blend_components(weights, rotation, right=right)
    whole = polar.blend_components(padded, rotation, right=right)
    assert whole.tobytes() == subset.tobytes()
    assert not np.allclose(whole, polar.blend_components(np.full((700, 6), 0.5), rotation, right=right))


def test_gradients_one_sample_at_a_time_are_the_batch_gradients(monkeypatch):
    """The fit takes the artist samples' and the left-out bases' gradients in one call each."""
    points, triangles = grid(12, bulge=0.3)
    rng = np.random.default_rng(2)
    offsets = 0.05 * rng.normal(size=(7, len(points), 3))
    inverse = inverse_frames(points, triangles)
    one_by_one = np.stack([gradient_components(inverse, points[None] + offsets[j:j + 1], triangles)[0]
                           for j in range(7)])
    for threads in ("1", "2"):
        monkeypatch.setenv("USDFACEKEY_THREADS", threads)
        batch = gradient_components(inverse, points[None] + offsets, triangles)
        assert batch.shape == (7, 3, 3, len(triangles))
        assert one_by_one.tobytes() == batch.tobytes()


def test_the_laplacian_has_every_distinct_edge_once():
    points, triangles = grid(9)
    triangles = np.concatenate([triangles, triangles[:5, ::-1], [[3, 3, 4]]])   # repeated and degenerate
    n = len(points) + 2                                                        # two isolated points
    laplacian = vertex_laplacian(triangles, n)
    edges = {tuple(sorted((int(t[i]), int(t[(i + 1) % 3])))) for t in triangles for i in range(3)}
    edges = {e for e in edges if e[0] != e[1]}
    rows, cols = zip(*edges)
    adjacency = sp.coo_matrix((np.ones(len(edges)), (rows, cols)), shape=(n, n))
    adjacency = (adjacency + adjacency.T).toarray()
    expected = np.diag(adjacency.sum(axis=1)) - adjacency
    assert np.array_equal(laplacian.toarray(), expected)
    assert laplacian.has_sorted_indices and np.all(laplacian.diagonal()[-2:] == 0)
    assert vertex_laplacian(np.zeros((0, 3), dtype=np.int64), 4).nnz == 0


def test_a_gain_field_lifts_through_its_one_column():
    points, triangles = grid(40)
    proxy = px.build_proxy(vertex_laplacian(triangles, len(points)), target=150)
    assert proxy.radius >= 1
    gain = np.random.default_rng(3).normal(size=proxy.node_count)             # negative gains too
    full = proxy.lift(gain[:, None, None] * np.eye(3)[None])
    column = proxy.lift(gain[:, None])[:, 0]
    maps = np.zeros_like(full)
    maps[:, 0, 0] = maps[:, 1, 1] = maps[:, 2, 2] = column
    assert full.tobytes() == maps.tobytes()                                    # off-diagonal +0 included
    assert not np.any(np.signbit(full[:, 0, 1]))


def test_the_symmetry_is_the_same_with_more_rounds_and_any_thread_count(monkeypatch):
    points, triangles = grid(15, bulge=0.4)
    points = points + 0.01 * np.random.default_rng(4).normal(size=points.shape)  # not exactly symmetric
    monkeypatch.setenv("USDFACEKEY_THREADS", "1")
    one = find_symmetry(points, triangles)
    longer = find_symmetry(points, triangles, rounds=40)
    monkeypatch.setenv("USDFACEKEY_THREADS", "2")
    two = find_symmetry(points, triangles)
    for other in (longer, two):
        assert other.normal.tobytes() == one.normal.tobytes() and other.offset == one.offset
        assert np.array_equal(other.twin, one.twin) and other.residual.tobytes() == one.residual.tobytes()
    assert one.paired_fraction > 0.5


def test_mirrored_offsets_are_the_twins_reflected_and_zero_without_a_twin():
    points, triangles = grid(11, bulge=0.2)
    sym = find_symmetry(points, triangles)
    sym.twin[:7] = -1                                                          # some vertices without a twin
    offsets = np.random.default_rng(5).normal(size=(3, len(points), 3))
    before = offsets.copy()
    mirrored = sym.mirror_offsets(offsets)
    assert np.array_equal(offsets, before)                                     # the input is not changed
    has = sym.twin >= 0
    expected = np.zeros_like(offsets)
    for v in np.flatnonzero(has):
        d = offsets[:, sym.twin[v]]
        expected[:, v] = d - 2.0 * (d @ sym.normal)[:, None] * sym.normal
    assert np.allclose(mirrored, expected, rtol=0, atol=1e-15)
    assert np.all(mirrored[:, ~has] == 0) and not np.any(np.signbit(mirrored[:, ~has]))
