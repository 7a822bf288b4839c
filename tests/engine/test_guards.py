"""Properties of the per-shape safety guards (synthetic, fast)."""

import numpy as np
import pytest
from test_style import expressions, grid

from usdfacekey.engine.guards import (
    DEFAULT_FOLD_PRECISION,
    FINE_STEPS,
    _Folds,
    _smallest_clearing_step,
    accepted_folds,
    accepts_source_folds,
    change_gate,
    flip_guard,
    learned_fold_precision,
    ring_spread,
    vertex_adjacency,
    widened_spread,
)
from usdfacekey.engine.mesh import triangle_cross_components
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.metrics import flipped_triangles
from usdfacekey.engine.options import MethodOptions


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_flip_guard_never_increases_flips_and_clears_local_ones(seed):
    points, mesh = grid(12)
    transfer = expressions(points, 3)
    rng = np.random.default_rng(seed)
    noisy = transfer + rng.normal(scale=0.12, size=transfer.shape) * (rng.random(transfer.shape[:2])[..., None] > 0.9)
    guarded, before, after = flip_guard(points, mesh.triangles, noisy, transfer)
    base = flipped_triangles(points, mesh.triangles, transfer)
    recount = (flipped_triangles(points, mesh.triangles, guarded) & ~base).sum(axis=1)
    assert np.array_equal(recount, after)
    assert np.all(after <= before)
    assert before.sum() > 0 and after.sum() < before.sum()
    # Shapes without excess flips are untouched.
    clean = before == 0
    assert np.array_equal(guarded[clean], noisy[clean])


def test_flip_guard_keeps_the_transfers_own_flips():
    points, mesh = grid(8)
    transfer = expressions(points, 2)
    transfer[0, 20, 2] += 0.5   # fold something in the reference itself
    guarded, before, after = flip_guard(points, mesh.triangles, transfer.copy(), transfer)
    assert before.sum() == 0 and after.sum() == 0
    assert np.array_equal(guarded, transfer)


def test_change_gate_shrinks_small_changes_only():
    rng = np.random.default_rng(0)
    transfer = rng.normal(size=(3, 50, 3))
    change = np.stack([0.01 * rng.normal(size=(50, 3)), 0.5 * rng.normal(size=(50, 3)), np.zeros((50, 3))])
    gated, factors = change_gate(transfer + change, transfer, 0.02)
    assert np.all((factors >= 0) & (factors <= 1))
    assert factors[0] == 0.0 and factors[1] > 0.99 and factors[2] == 0.0
    assert np.allclose(gated[0], transfer[0]) and np.allclose(gated[2], transfer[2])
    same, ones = change_gate(transfer + change, transfer, 0.0)
    assert np.array_equal(same, transfer + change) and np.all(ones == 1)


def _grid_job(training_count, options):
    """``generate_shapes`` on a 10x10 grid, same mesh, 6 expressions of which the first
    ``training_count`` are trained (the artist's = 1.3 x the source's); returns (result, training)."""
    points, mesh = grid(10)
    offsets = expressions(points, 6)
    train = {f"e{i}": 1.3 * offsets[i] for i in range(training_count)}
    names = [f"e{i}" for i in range(6)]
    regions = (points[mesh.triangles].mean(axis=1)[:, 0] > 0).astype(np.int64)
    res = generate_shapes(points, mesh.triangles, points, mesh.triangles, offsets, names, train, regions,
                          ["right", "left"], options=options)
    return res, train


@pytest.mark.parametrize("options", [{}, {"method": "styled"}, {"change_floor": 0.5}, {"guard_flips": False}])
def test_guards_leave_training_shapes_exact(options):
    res, train = _grid_job(3, MethodOptions(**options))
    for i in range(3):
        assert np.array_equal(res.offsets[i], train[f"e{i}"])
    assert np.all(np.isfinite(res.offsets))


def test_widening_rounds_clear_folds_and_never_add_flips():
    points, mesh = grid(14)
    transfer = expressions(points, 2)
    rng = np.random.default_rng(7)
    noisy = transfer + rng.normal(scale=0.2, size=transfer.shape) * (rng.random(transfer.shape[:2])[..., None] > 0.7)
    # No halving round: the widening rounds alone must clear the folds.
    _, before, short = flip_guard(points, mesh.triangles, noisy, transfer, iterations=0)
    guarded, before2, wide = flip_guard(points, mesh.triangles, noisy, transfer, iterations=0, widen=8,
                                        steps=FINE_STEPS)
    assert np.array_equal(before, before2) and np.array_equal(short, before) and before.sum() > 0
    assert np.all(wide <= before) and wide.sum() < short.sum()
    base = flipped_triangles(points, mesh.triangles, transfer)
    assert np.array_equal((flipped_triangles(points, mesh.triangles, guarded) & ~base).sum(axis=1), wide)
    # The fade of a widened round: 1 on the folded corners, decreasing outward, 0 beyond.
    adj_bad = np.zeros(len(mesh.triangles), dtype=bool)
    adj_bad[0] = True
    spread = widened_spread(vertex_adjacency(mesh.triangles, len(points)), mesh.triangles, adj_bad, len(points), 3)
    assert np.all(spread[mesh.triangles[0]] == 1.0) and 0 < spread[spread < 1].max() < 1
    assert np.count_nonzero(spread == 0) > 0


def _folding(points, mesh, transfer, seed=3):
    rng = np.random.default_rng(seed)
    noisy = transfer + rng.normal(scale=0.15, size=transfer.shape) * (rng.random(transfer.shape[:2])[..., None] > 0.85)
    base = flipped_triangles(points, mesh.triangles, transfer)
    return noisy, flipped_triangles(points, mesh.triangles, noisy) & ~base


def test_flip_guard_lets_accepted_folds_stand():
    points, mesh = grid(12)
    transfer = expressions(points, 3)
    noisy, excess = _folding(points, mesh, transfer)
    assert excess.sum(axis=1).min() > 0
    # Every excess fold accepted: nothing to guard, the shapes come back unchanged.
    guarded, before, after = flip_guard(points, mesh.triangles, noisy, transfer, accepted=excess)
    assert np.array_equal(guarded, noisy) and before.sum() == 0 and after.sum() == 0
    # Part of them accepted: only the others are counted, and the accepted ones are not what is cleared.
    part = excess & (np.cumsum(excess, axis=1) % 2 == 1)
    _, before_part, after_part = flip_guard(points, mesh.triangles, noisy, transfer, accepted=part)
    _, before_all, _ = flip_guard(points, mesh.triangles, noisy, transfer)
    assert np.array_equal(before_part, before_all - part.sum(axis=1))
    assert np.all(after_part <= before_part)


def test_learned_fold_precision_is_the_artists_share_of_the_learned_folds():
    points, mesh = grid(12)
    transfer = expressions(points, 3)
    held_out, excess = _folding(points, mesh, transfer)
    tri = mesh.triangles
    # The artist folds exactly what the leave-one-out folds: 1; the plain transfer: 0; no learned fold: NaN.
    assert learned_fold_precision(points, tri, held_out, transfer, held_out) == 1.0
    assert learned_fold_precision(points, tri, held_out, transfer, transfer) == 0.0
    assert np.isnan(learned_fold_precision(points, tri, transfer, transfer, held_out))
    # Scale-free: the same motions in other units give the same share.
    artist = np.where(np.arange(len(transfer))[:, None, None] == 0, held_out, transfer)
    share = learned_fold_precision(points, tri, held_out, transfer, artist)
    assert 0.0 < share < 1.0
    assert np.isclose(share, excess[0].sum() / excess.sum())
    assert learned_fold_precision(100 * points, tri, 100 * held_out, 100 * transfer, 100 * artist) == share
    source = excess.copy()
    assert np.array_equal(accepted_folds(share, source, share), source)
    assert not accepted_folds(share, source, share + 1e-9).any()
    assert not accepted_folds(float("nan"), source).any()
    # The lazy test the job asks before looking for the source's folds says the same.
    assert accepts_source_folds(share, share) and not accepts_source_folds(share, share + 1e-9)
    assert not accepts_source_folds(float("nan"))
    assert 0.0 < DEFAULT_FOLD_PRECISION < 1.0


def test_same_mesh_default_reports_its_fold_rule():
    res, _ = _grid_job(4, MethodOptions())
    assert "learned_fold_precision" in res.guards and res.guards["source_folds_accepted"] >= 0
    plain, _ = _grid_job(4, MethodOptions(style="none"))
    assert "learned_fold_precision" not in plain.guards


@pytest.mark.parametrize("seed", [0, 4])
def test_clearing_step_checks_only_moved_triangles_with_the_whole_meshs_answer(seed):
    points, mesh = grid(12)
    transfer = expressions(points, 1)[0]
    rng = np.random.default_rng(seed)
    noisy = transfer + rng.normal(scale=0.12, size=transfer.shape) * (rng.random(len(points))[:, None] > 0.9)
    base = flipped_triangles(points, mesh.triangles, transfer)
    unguarded = flipped_triangles(points, mesh.triangles, noisy) & ~base
    assert unguarded.any()
    n = len(points)
    spread = ring_spread(vertex_adjacency(mesh.triangles, n), mesh.triangles, unguarded, n, 2, lambda r: 0.5 ** r)
    folds = _Folds(points, np.asarray(mesh.triangles, dtype=np.int64))
    for steps in ((0.05,), (0.25, 0.5, 1.0)):
        weight, shape, now = _smallest_clearing_step(noisy, transfer, np.zeros(n), spread, unguarded, steps,
                                                     folds, base, unguarded)
        assert np.array_equal(shape, noisy + weight[:, None] * (transfer - noisy))
        assert np.array_equal(now, flipped_triangles(points, mesh.triangles, shape) & ~base)
    assert np.array_equal(folds.all(noisy), flipped_triangles(points, mesh.triangles, noisy))


def test_flip_guard_with_the_callers_mesh_figures_gives_the_same_shapes():
    points, mesh = grid(12)
    transfer = expressions(points, 3)
    rng = np.random.default_rng(2)
    noisy = transfer + rng.normal(scale=0.12, size=transfer.shape) * (rng.random(transfer.shape[:2])[..., None] > 0.9)
    plain = flip_guard(points, mesh.triangles, noisy, transfer, widen=2)
    kept = flip_guard(points, mesh.triangles, noisy, transfer, widen=2,
                      adjacency=vertex_adjacency(mesh.triangles, len(points)),
                      rest_normals=triangle_cross_components(points, mesh.triangles))
    assert all(np.array_equal(a, b) for a, b in zip(plain, kept))
