"""The transfer job's reused buffers change no bit.

The plain transfer keeps one right-hand-side scratch for its solver's calls and
writes each batch's source gradients over a solved batch's
(``gradient_components(out=...)``), the flip repair changes its shapes' target
gradients in place and puts them back after each round, and ``method._localized``
and ``method._held`` go a few shapes at a time on the thread pool. The transfer's
solves go by groups of expressions, prepared on the worker. Each test
compares against fresh arrays (or one shape at a time), with stale values left
in the buffers, with the thread count 1 and 2.
"""

import numpy as np
import pytest
from synthetic import bump_offsets, grid_patch

from usdfacekey.engine import method
from usdfacekey.engine.flips import folded_triangles, repair_flips
from usdfacekey.engine.gradients import gradient_components, inverse_frames
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes, plain_transfer
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import RHS_BLOCK, TransferSolver


@pytest.fixture
def case():
    points, counts, indices = grid_patch(12, 14, quads=False)
    tri = TriangleMesh.from_polygons(points, counts, indices).triangles
    rng = np.random.default_rng(11)
    offsets = 0.08 * rng.normal(size=(7,) + points.shape)
    offsets[0] += bump_offsets(points, (0.0, 0.0, 0.3), 0.6, (0.6, 0.0, 0.0))   # folds through itself
    offsets[3] += bump_offsets(points, (0.2, 0.1, 0.0), 0.5, (0.0, 0.5, 0.0))
    return points, tri, offsets


def test_gradients_into_a_stale_buffer_are_the_fresh_bits(case):
    points, tri, offsets = case
    inverse = inverse_frames(points, tri)
    fresh = gradient_components(inverse, points[None] + offsets, tri)
    buffer = np.full(fresh.shape, np.nan)
    got = gradient_components(inverse, points[None] + offsets, tri, out=buffer)
    assert got.base is buffer or got is buffer
    assert np.array_equal(got, fresh)
    lead = np.full((2, 3) + fresh.shape[1:], 7.0)          # leading axes of the points, kept in out
    two = gradient_components(inverse, points[None, None] + offsets[:6].reshape(2, 3, -1, 3), tri, out=lead)
    assert two.shape == (2, 3, 3, 3, len(tri)) and np.array_equal(two.reshape(fresh[:6].shape), fresh[:6])
    for bad in (np.empty(fresh.shape[:-1] + (len(tri) + 1,)), np.empty(fresh.shape, dtype=np.float32),
                np.empty(fresh.shape[::-1]).T):
        with pytest.raises(ValueError, match="out must be"):
            gradient_components(inverse, points[None] + offsets, tri, out=bad)


def test_right_hand_sides_in_a_kept_buffer_solve_to_the_fresh_bits(case):
    points, tri, offsets = case
    inverse = inverse_frames(points, tri)
    comps = gradient_components(inverse, points[None] + offsets, tri)
    solver = TransferSolver(points, tri)
    buffer = np.full(solver.rhs_buffer_size, np.nan)
    # Odd and even counts (a partial last block of RHS_BLOCK), big then small, so stale columns stay behind.
    for index in ([0, 1, 2, 3, 4, 5, 6], [2], [6, 0, 4], list(range(2 * RHS_BLOCK))):
        fresh = solver.solve_components(comps[index])
        rhs = solver.right_hand_sides(comps[index], buffer)
        assert np.array_equal(rhs, solver.right_hand_sides(comps[index]))
        got = solver.solve_right_hand_sides(rhs, None, solver.resting_components(comps[index]))
        assert np.array_equal(got, fresh)
    # A group's right-hand sides are its expressions' one at a time.
    one_by_one = np.concatenate([solver.right_hand_sides(comps[[e]], buffer) for e in range(len(comps))])
    assert np.array_equal(one_by_one, solver.right_hand_sides(comps))
    with pytest.raises(ValueError, match="buffer must be"):
        solver.right_hand_sides(comps, np.empty(solver.rhs_buffer_size - 1))
    with pytest.raises(ValueError, match="right-hand sides must be"):
        solver.solve_right_hand_sides(np.empty((2, 3, 5)))


@pytest.mark.parametrize("threads", ["1", "2"])
def test_batched_transfer_with_reused_gradients_is_one_shape_at_a_time(case, monkeypatch, threads):
    """Gradients by 3 shapes (7 shapes: a short last batch) reuse one buffer, solves go by groups;
    each shape is solved and repaired on its own, so the result is the one-shape batches' bit for bit."""
    points, tri, offsets = case
    monkeypatch.setenv("USDFACEKEY_THREADS", threads)
    target = points * np.array([1.1, 0.95, 1.0])
    solver = TransferSolver(target, tri)
    monkeypatch.setattr(method, "_CHUNK_BYTES", 72 * len(tri) * 3)
    assert [len(b) for b in method._batches(len(offsets), len(tri))] == [3, 3, 1]
    batched, guards = plain_transfer(solver, points, tri, offsets)
    assert guards["flips_before_repair"] > 0
    monkeypatch.setattr(method, "_EXPRESSION_CHUNK", 5)         # groups of 5 and 2 solves, gradients by 3
    grouped, grouped_guards = plain_transfer(TransferSolver(target, tri), points, tri, offsets)
    checked = []                                                # groups of 4 and 3: folds checked per group
    monkeypatch.setattr(method, "_EXPRESSION_CHUNK", 4)
    monkeypatch.setattr(method, "folded_triangles", lambda *args: checked.append(len(args[2])) or
                        folded_triangles(*args))
    per_group, per_group_guards = plain_transfer(TransferSolver(target, tri), points, tri, offsets)
    assert checked[:2] == [4, 3]
    monkeypatch.setattr(method, "folded_triangles", folded_triangles)
    monkeypatch.setattr(method, "_CHUNK_BYTES", 72 * len(tri))
    monkeypatch.setattr(method, "_EXPRESSION_CHUNK", 1)
    single, single_guards = plain_transfer(TransferSolver(target, tri), points, tri, offsets)
    assert np.array_equal(batched, single) and guards == single_guards
    assert np.array_equal(grouped, single) and grouped_guards == single_guards
    assert np.array_equal(per_group, single) and per_group_guards == single_guards


def test_repair_of_many_shapes_is_each_shape_repaired_alone(case):
    """Shapes leave the repair at different rounds, so later rounds copy a few into the buffer
    that held all of them: each shape's repair is still the one it gets alone."""
    points, tri, offsets = case
    solver = TransferSolver(points, tri)
    inverse = inverse_frames(points, tri)
    flips = offsets.copy()
    flips[1] = -2.0 * offsets[0]                              # folds the other way, more
    comps = gradient_components(inverse, points[None] + flips, tri)
    plain = solver.solve_components(comps)
    rounds = []

    def solve(g, index):
        rounds.append(len(index))
        return solver.solve_components(g)
    together, info = repair_flips(solve, lambda index: comps[index], plain.copy(), points, tri, components=True)
    assert (info["flips_before"] > 0).sum() >= 2
    assert len(set(rounds)) > 1                              # some rounds had fewer shapes than the first
    for e in range(len(flips)):
        alone, alone_info = repair_flips(lambda g, index: solver.solve_components(g), lambda index: comps[[e]][index],
                                         plain[[e]].copy(), points, tri, components=True)
        assert np.array_equal(alone[0], together[e])
        assert alone_info["flips_after"][0] == info["flips_after"][e]


def _random_bumps(points, count, seed, radius):
    """``count`` shapes ``s0, s1, ...``: bumps of ``radius`` at random centres with random directions,
    ``(names, (count, n, 3) offsets)``."""
    rng = np.random.default_rng(seed)
    names = [f"s{i}" for i in range(count)]
    offsets = np.stack([bump_offsets(points, (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0), radius,
                                     0.2 * rng.normal(size=3)) for _ in names])
    return names, offsets


def test_locality_a_few_shapes_at_a_time_is_the_whole_stack(monkeypatch):
    """``_localized`` and ``_held`` go ``_LOCAL_CHUNK`` shapes at a time on the thread pool; one chunk
    of all on one thread gives the same offsets and count."""
    points, counts, indices = grid_patch(10, 10, quads=False)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    names, offsets = _random_bumps(points, 7, seed=3, radius=0.4)
    target = points * 1.05
    training = {names[0]: 0.5 * offsets[0], names[1]: 1.1 * offsets[1]}
    regions = (points[mesh.triangles].mean(axis=1)[:, 1] < -0.3).astype(int)     # a "rest" strip
    runs = []
    for chunk, threads in ((10 ** 6, "1"), (1, "1"), (1, "2"), (3, "2")):
        monkeypatch.setattr(method, "_LOCAL_CHUNK", chunk)
        monkeypatch.setenv("USDFACEKEY_THREADS", threads)
        runs.append(generate_shapes(target, mesh.triangles, points, mesh.triangles, offsets, names, training, regions,
                                    ["face", "rest"], options=MethodOptions.transfer()))
    assert runs[0].guards["rest_held_shapes"] > 0
    for run in runs[1:]:
        assert np.array_equal(run.offsets, runs[0].offsets) and run.guards == runs[0].guards


def test_localized_in_place_is_the_new_array(monkeypatch):
    """``generate_shapes`` makes the transfer local in place (``_localized(out=offsets)``)."""
    points, counts, indices = grid_patch(10, 10, quads=False)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    names, offsets = _random_bumps(points, 6, seed=5, radius=0.3)
    training = {names[0]: np.where(points[:, :1] > 0, 0.0, offsets[0]), names[1]: 0.8 * offsets[1]}
    problem = method.make_problem(points * 1.05, mesh.triangles, points, mesh.triangles, offsets, names, training)
    options = MethodOptions.transfer()
    solver = TransferSolver(problem.target_points, problem.target_triangles)
    transfer, _ = plain_transfer(solver, points, mesh.triangles, offsets)
    free = method._mobility(problem, options, transfer)
    assert free is not None
    monkeypatch.setattr(method, "_LOCAL_CHUNK", 2)
    fresh = method._localized(problem, transfer, options, free=free)
    assert not np.array_equal(fresh, transfer)
    mine = transfer.copy()
    got = method._localized(problem, mine, options, free=free, out=mine)
    assert got is mine and np.array_equal(got, fresh)
