"""Flip repair of transferred shapes (usdfacekey.engine.flips, method.plain_transfer)."""

import numpy as np
from synthetic import bump_offsets, grid_patch

from usdfacekey.engine.flips import (
    folded_triangles,
    in_plane_determinant,
    project_orientation,
    repair_flips,
    tangent_frames,
)
from usdfacekey.engine.gradients import deformation_gradients, inverse_frames
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes, plain_transfer
from usdfacekey.engine.metrics import flipped_triangles
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import TransferSolver


def _case():
    points, counts, indices = grid_patch(12, 14, quads=False)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    fold = bump_offsets(points, (0.0, 0.0, 0.3), 0.6, (0.6, 0.0, 0.0))      # pushes a patch through itself
    calm = bump_offsets(points, (0.5, 0.4, 0.0), 0.5, (0.0, 0.0, 0.15))
    lift = bump_offsets(points, (-0.5, -0.4, 0.0), 0.5, (0.05, 0.0, 0.1))
    return points, mesh.triangles, np.stack([fold, calm, lift])


def test_projection_unfolds_and_keeps_good_maps():
    points, tri, _ = _case()
    basis, normal = tangent_frames(points, tri)
    g = np.broadcast_to(np.diag([-0.5, 1.0, 1.0]), (len(tri), 3, 3)).copy()
    g = basis @ np.diag([-0.5, 1.0]) @ np.swapaxes(basis, 1, 2) + normal[:, :, None] * normal[:, None, :]
    assert np.all(in_plane_determinant(g, basis, normal) < 0)
    p = project_orientation(g, basis, normal, np.full(len(tri), 0.1))
    assert np.all(in_plane_determinant(p, basis, normal) > 0)
    good = np.broadcast_to(np.eye(3), (len(tri), 3, 3)).copy()
    assert np.array_equal(project_orientation(good, basis, normal, np.full(len(tri), 0.5)), good)


def test_folded_shape_is_repaired_and_others_are_bit_identical():
    points, tri, offsets = _case()
    solver = TransferSolver(points, tri)
    # An explicit correspondence: the different-topology policy, where every flip is repaired.
    identity = np.arange(len(tri))
    plain, _ = plain_transfer(solver, points, tri, offsets, identity, repair_flips=False)
    flips = flipped_triangles(points, tri, plain).sum(axis=1)
    assert flips[0] > 0 and flips[1] == 0 and flips[2] == 0
    repaired, guards = plain_transfer(solver, points, tri, offsets, identity)
    assert flipped_triangles(points, tri, repaired).sum() == 0
    assert guards["flips_before_repair"] == flips.sum() and guards["flips_remaining"] == 0
    assert guards["flip_repaired_triangles"] > 0
    assert np.array_equal(repaired[1:], plain[1:])
    # the repair changes the folded shape only locally
    assert np.linalg.norm(repaired[0] - plain[0], axis=1).max() < 1.0


def test_same_mesh_source_folds_are_reproduced():
    """On the source's own topology a fold of the source shape is meant: it is kept."""
    points, tri, offsets = _case()
    solver = TransferSolver(points, tri)
    kept, guards = plain_transfer(solver, points, tri, offsets)
    diag = np.linalg.norm(np.ptp(points, axis=0))
    assert np.abs(kept - offsets).max() < 1e-8 * diag
    assert guards["flips_before_repair"] == 0 and guards["flips_remaining"] == 0


def test_repair_off_is_the_old_transfer():
    points, tri, offsets = _case()
    solver = TransferSolver(points, tri)
    off, guards = plain_transfer(solver, points, tri, offsets, repair_flips=False)
    assert "flips_remaining" not in guards
    # old transfer = one solve of the carried gradients with resting anchors
    from usdfacekey.engine.method import source_gradients
    grads, _ = source_gradients(points, tri, offsets)
    old = solver.solve(grads, reference_offsets=offsets, anchor_weights=solver.resting_vertices(grads))
    assert np.array_equal(off, old)
    res = generate_shapes(points, tri, points, tri, offsets, ["fold", "calm", "lift"], {"calm": offsets[1]},
                          options=MethodOptions.transfer().with_(repair_flips=False, localize=False))
    assert np.array_equal(res.transfer, old)


def test_training_shapes_stay_exact_with_repair():
    points, tri, offsets = _case()
    names = ["fold", "calm", "lift"]
    train = {"fold": offsets[0] * 0.5, "calm": offsets[1]}
    res = generate_shapes(points, tri, points, tri, offsets, names, train)
    assert np.array_equal(res.offsets[0], train["fold"])
    assert np.array_equal(res.offsets[1], train["calm"])
    # Same mesh: the source's own fold is reproduced, nothing else flips.
    assert np.array_equal(flipped_triangles(points, tri, res.transfer), flipped_triangles(points, tri, offsets))
    assert res.guards["flips_remaining"] == 0


def test_accepted_flips_as_a_callable_are_asked_only_about_folding_shapes():
    """``repair_flips(accepted=callable)``: the same repair as the full array, asked only about shapes that fold."""
    points, tri, offsets = _case()
    solver = TransferSolver(points, tri)
    plain, _ = plain_transfer(solver, points, tri, offsets, np.arange(len(tri)), repair_flips=False)
    folds = folded_triangles(points, tri, plain)
    assert folds[0].sum() > 1 and not folds[1:].any()
    # Half of shape 0's folds are meant (the rest are repaired), and a made-up one on shape 2, which does not fold.
    accepted = np.zeros_like(folds)
    accepted[0, np.flatnonzero(folds[0])[::2]] = True
    accepted[2, 0] = True
    asked = []

    def lazy(index):
        asked.append(np.asarray(index).tolist())
        return accepted[index]

    inverse = inverse_frames(points, tri, np.zeros(len(tri), dtype=bool))
    grads = deformation_gradients(inverse, points[None] + plain, tri)
    solve = lambda g, index: solver.solve(g)   # noqa: E731
    eager = repair_flips(solve, grads, plain, points, tri, accepted=accepted)
    called = repair_flips(solve, grads, plain, points, tri, accepted=lazy)
    assert asked == [[0]]
    assert np.array_equal(eager[0], called[0])
    for key in ("flips_before", "flips_after", "repaired_triangles"):
        assert np.array_equal(eager[1][key], called[1][key])
    assert eager[1]["flips_before"][0] == folds[0].sum() - accepted[0].sum()
