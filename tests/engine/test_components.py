"""The component (structure-of-arrays) layout agrees with the matrix layout.

The fast paths of the engine keep 3x3 matrices as ``(3, 3, m)`` rows; every
function here is checked against the plain ``(m, 3, 3)`` numpy formulation.
"""

import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine import parallel
from usdfacekey.engine.gradients import deformation_gradients, gradient_components, inverse_frames, triangle_frames
from usdfacekey.engine.mappings import (
    SYMMETRIC_PAIRS,
    PolarMappings,
    adjugate_components,
    compose_components,
    determinant_components,
    mappings_from_components,
    mappings_from_gradients,
    symmetric_eigen_components,
    symmetric_exp,
    symmetric_exp_components,
    symmetric_to_components,
)
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import TransferSolver, components_on_target, gradients_on_target


def as_components(matrices):
    return np.ascontiguousarray(np.moveaxis(matrices, -3, -1))


def as_matrices(components):
    return np.moveaxis(components, -1, -3)


@pytest.fixture
def patch():
    points, counts, indices = grid_patch()
    return TriangleMesh.from_polygons(points, counts, indices)


def test_gradient_components_match_frames_times_inverse(patch):
    rng = np.random.default_rng(3)
    deformed = patch.points[None] + 0.05 * rng.normal(size=(5,) + patch.points.shape)
    inverse = inverse_frames(patch.points, patch.triangles)
    expected = triangle_frames(deformed, patch.triangles) @ inverse
    assert np.allclose(as_matrices(gradient_components(inverse, deformed, patch.triangles)), expected,
                       rtol=0, atol=1e-12)
    assert np.allclose(deformation_gradients(inverse, deformed, patch.triangles), expected, rtol=0, atol=1e-12)
    single = deformation_gradients(inverse, deformed[0], patch.triangles)
    assert single.shape == expected[0].shape and np.allclose(single, expected[0], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1))
def test_products_determinants_and_adjugates(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 4, 7, 3, 3))
    ac, bc = as_components(a), as_components(b)
    assert np.allclose(as_matrices(compose_components(ac, bc)), a @ b, atol=1e-12)
    assert np.allclose(determinant_components(ac), np.linalg.det(a), atol=1e-12)
    adjugate, det = adjugate_components(ac)
    assert np.allclose(as_matrices(adjugate), np.linalg.inv(a) * np.linalg.det(a)[..., None, None], atol=1e-9)
    assert np.allclose(det, np.linalg.det(a), atol=1e-12)


def test_mappings_from_components_agree_and_guard():
    rng = np.random.default_rng(5)
    t = np.eye(3) + 0.2 * rng.normal(size=(3, 40, 3, 3))
    s = np.eye(3) + 0.2 * rng.normal(size=(3, 40, 3, 3))
    s[0, 0] = 0.0                       # singular transfer gradient
    s[1, 1] = np.diag([1.0, 1.0, -1.0])  # inverted
    g, valid = mappings_from_components(as_components(t), as_components(s))
    g_ref, valid_ref = mappings_from_gradients(t, s)
    assert np.array_equal(valid, valid_ref)
    assert not valid[0, 0] and not valid[1, 1]
    assert np.allclose(as_matrices(g), g_ref, atol=1e-12)
    ok = valid
    expected = t[ok] @ np.linalg.inv(s[ok])
    assert np.allclose(as_matrices(g)[ok], expected, atol=1e-9)
    assert np.allclose(as_matrices(g)[~ok], np.eye(3))


def random_spd(rng, count, spread):
    q, _ = np.linalg.qr(rng.normal(size=(count, 3, 3)))
    values = np.exp(rng.uniform(-spread, spread, size=(count, 3)))
    return (q * values[:, None, :]) @ np.swapaxes(q, -1, -2)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.floats(0.0, 4.0))
def test_jacobi_eigen_decomposition(seed, spread):
    rng = np.random.default_rng(seed)
    spd = random_spd(rng, 50, spread)
    # Repeated eigenvalues, diagonal and identity matrices are the easy cases Jacobi must not trip on.
    spd[0] = np.eye(3)
    spd[1] = np.diag([2.0, 2.0, 5.0])
    spd[2] = 3.0 * np.eye(3)
    values, vectors = symmetric_eigen_components(symmetric_to_components(as_components(spd)))
    assert np.allclose(np.sort(values, axis=0).T, np.linalg.eigvalsh(spd), rtol=1e-12, atol=1e-12)
    v = as_matrices(vectors)
    assert np.allclose(np.swapaxes(v, -1, -2) @ v, np.eye(3), atol=1e-12)
    rebuilt = (v * values.T[:, None, :]) @ np.swapaxes(v, -1, -2)
    assert np.allclose(rebuilt, spd, rtol=0, atol=1e-11 * np.abs(spd).max())


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.floats(0.0, 6.0))
def test_symmetric_exp_components_match_matrix_exp(seed, scale):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(60, 3, 3)) * scale
    a = 0.5 * (a + np.swapaxes(a, -1, -2))
    a[0] = 0.0
    got = symmetric_exp_components(symmetric_to_components(as_components(a)))

    def relative_error(reference):   # per matrix, relative to its largest entry
        return np.abs(got - reference).max(axis=0) / np.abs(reference).max(axis=0)
    assert relative_error(symmetric_to_components(as_components(symmetric_exp(a)))).max() < 1e-13
    values, vectors = np.linalg.eigh(a)
    exact = (vectors * np.exp(values)[:, None, :]) @ np.swapaxes(vectors, -1, -2)
    assert relative_error(symmetric_to_components(as_components(exact))).max() < 1e-11


def test_polar_mappings_reproduce_each_training_mapping_and_reject_singular_ones():
    rng = np.random.default_rng(11)
    q, _ = np.linalg.qr(rng.normal(size=(4, 30, 3, 3)))
    q *= np.sign(np.linalg.det(q))[..., None, None]
    g = q @ random_spd(rng, 120, 1.0).reshape(4, 30, 3, 3)
    g[2, 5] = np.diag([1.0, 1.0, 1e-12])   # det below the guard
    polar = PolarMappings.from_components(as_components(g))
    assert not polar.valid[2, 5] and polar.valid.sum() == g.shape[0] * g.shape[1] - 1
    for sample in range(4):
        one_hot = np.zeros((30, 4))
        one_hot[:, sample] = 1.0
        blended = as_matrices(polar.blend_components(one_hot))
        expected = np.where(polar.valid[sample][:, None, None], g[sample], np.eye(3))
        assert np.allclose(blended, expected, atol=1e-10)
    right = as_components(np.eye(3) + 0.1 * rng.normal(size=(30, 3, 3)))
    weights = rng.uniform(0, 1, size=(30, 4))
    weights[:7] = 0.0                       # identity rows must still carry ``right``
    with_right = polar.blend_components(weights, right=right)
    assert np.allclose(with_right, compose_components(polar.blend_components(weights), right), atol=1e-13)
    assert np.allclose(with_right[..., :7], right[..., :7])


def test_solve_components_and_correspondences_match_matrix_layout(patch):
    solver = TransferSolver(smooth_warp(patch.points), patch.triangles)
    offsets = np.stack([bump_offsets(patch.points, [0.2, 0.1, 0.3], 0.7, [0, 0.1, 0.2]),
                        bump_offsets(patch.points, [-0.5, 0.5, 0.1], 0.9, [0.15, 0, -0.1])])
    grads = gradients_between(patch.points, patch.points + offsets, patch.triangles)
    comps = as_components(grads)
    assert np.allclose(solver.solve_components(comps), solver.solve(grads), atol=1e-14)
    assert np.array_equal(solver.resting_components(comps), solver.resting_vertices(grads))
    m = patch.triangle_count
    rng = np.random.default_rng(2)
    index = rng.integers(-1, m, size=m)
    assert np.allclose(as_matrices(components_on_target(index, comps, m)), gradients_on_target(index, grads, m))
    weights = sp.random(m, m, density=0.02, random_state=3, format="csr")
    weights = sp.diags(1.0 / np.maximum(np.asarray(weights.sum(axis=1)).ravel(), 1.0)) @ weights
    assert np.allclose(as_matrices(components_on_target(weights, comps)), gradients_on_target(weights, grads))


def gradients_between(rest, deformed, triangles):
    return deformation_gradients(inverse_frames(rest, triangles), deformed, triangles)


def test_results_do_not_depend_on_the_thread_count(patch, monkeypatch):
    target = smooth_warp(patch.points)
    offsets = np.stack([bump_offsets(patch.points, [x, y, 0.3], 0.8, [0.1, -0.05, 0.2])
                        for x, y in ((0.2, 0.3), (-0.4, 0.6), (0.5, -0.5))])
    training = {"b": smooth_warp(patch.points + offsets[1]) - target,
                "c": smooth_warp(patch.points + offsets[2]) - target}
    regions = (patch.points[patch.triangles].mean(axis=1)[:, 0] > 0).astype(int)
    for options in (MethodOptions.published(), MethodOptions.default()):
        runs = []
        for threads in ("1", "2", "3"):
            monkeypatch.setenv("USDFACEKEY_THREADS", threads)
            result = generate_shapes(target, patch.triangles, patch.points, patch.triangles, offsets,
                                     ["a", "b", "c"], training, regions, ["left", "right"], options=options)
            runs.append(result.offsets)
        assert all(np.array_equal(runs[0], run) for run in runs[1:])
        if options == MethodOptions.published():      # the published blend changes shape a
            assert not np.allclose(runs[0][0], result.transfer[0])


def test_thread_count_setting(monkeypatch):
    monkeypatch.setenv("USDFACEKEY_THREADS", "1")
    assert parallel.thread_count() == 1
    assert parallel.map_threads(lambda x: x * x, range(5)) == [0, 1, 4, 9, 16]
    monkeypatch.setenv("USDFACEKEY_THREADS", "3")
    assert parallel.thread_count() == 3
    assert parallel.map_threads(lambda x: x + 1, range(7)) == list(range(1, 8))
    for bad in ("many", "0", "-2"):
        monkeypatch.setenv("USDFACEKEY_THREADS", bad)
        with pytest.raises(ValueError, match="USDFACEKEY_THREADS"):
            parallel.thread_count()
    monkeypatch.delenv("USDFACEKEY_THREADS")
    assert 1 <= parallel.thread_count() <= parallel.MAX_THREADS


@pytest.mark.parametrize("threads", ["1", "2"])
def test_pipelined_consumes_in_order_and_raises(monkeypatch, threads):
    monkeypatch.setenv("USDFACEKEY_THREADS", threads)
    seen = []
    parallel.pipelined(lambda x: x * 10, lambda x, produced: seen.append((x, produced)), range(6))
    assert seen == [(x, 10 * x) for x in range(6)]

    def produce(x):
        if x == 3:
            raise ValueError("boom")
        return x
    consumed = []
    with pytest.raises(ValueError, match="boom"):
        parallel.pipelined(produce, lambda x, produced: consumed.append(x), range(6))
    assert consumed == [0, 1, 2]


@pytest.mark.parametrize("threads", ["1", "2", "3"])
def test_map_ahead_yields_in_order_with_a_bounded_number_in_flight(monkeypatch, threads):
    monkeypatch.setenv("USDFACEKEY_THREADS", threads)
    lock, running, seen = threading.Lock(), [0], []

    def piece(x):
        with lock:
            running[0] += 1
            seen.append((x, running[0], parallel.thread_count(), parallel.side_by_side(),
                         threading.current_thread() is threading.main_thread()))
        time.sleep(0.01)
        with lock:
            running[0] -= 1
        return x * x

    out = []
    for value in parallel.map_ahead(piece, range(7), at_most=2):
        with lock:    # the next piece starts only once this result is taken: at most 2 in flight
            out.append((value, running[0]))
    assert [v for v, _ in out] == [x * x for x in range(7)]
    alongside = min(int(threads), 2)
    assert all(now <= alongside - 1 for _, now in out)
    assert all(count <= alongside for _, count, _, _, _ in seen)
    # Inside a piece its own work runs inline, and it knows its memory share.
    assert {(inner, share) for _, _, inner, share, _ in seen} == \
        ({(1, 2)} if alongside == 2 else {(1, 1)})
    assert all(main for *_, main in seen) == (alongside == 1)
    assert parallel.side_by_side() == 1 and parallel.thread_count() == int(threads)


def test_map_ahead_raises_the_first_failure_and_starts_nothing_after(monkeypatch):
    monkeypatch.setenv("USDFACEKEY_THREADS", "2")
    started = []

    def piece(x):
        started.append(x)
        if x == 2:
            raise ValueError("boom")
        return x
    taken = []
    with pytest.raises(ValueError, match="boom"):
        for value in parallel.map_ahead(piece, range(8)):
            taken.append(value)
    assert taken == [0, 1]
    assert sorted(started) == list(range(len(started))) and len(started) <= 4


def test_expression_chunks_share_the_budget_side_by_side(monkeypatch):
    """Side by side, each batch's gradient chunks are its share of ``_CHUNK_BYTES``."""
    from usdfacekey.engine import method
    monkeypatch.setenv("USDFACEKEY_THREADS", "2")
    triangles = 295_000                  # the 148k-point face: 3 expressions a chunk alone
    alone = method._batches(10, triangles)
    beside = next(iter(parallel.map_ahead(lambda _: method._batches(10, triangles), range(2))))
    for chunks in (alone, beside):
        assert np.array_equal(np.concatenate(chunks), np.arange(10))
    assert max(map(len, alone)) == 3 and max(map(len, beside)) == 1
    small = next(iter(parallel.map_ahead(lambda _: method._batches(10, 18_000), range(2))))
    assert max(map(len, small)) == max(map(len, method._batches(10, 18_000))) == 8   # small faces: 8 either way


def test_symmetric_pairs_cover_the_upper_triangle():
    assert sorted(SYMMETRIC_PAIRS) == [(i, j) for i in range(3) for j in range(i, 3)]
