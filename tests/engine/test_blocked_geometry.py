"""The triangle-blocked geometry paths give the bits of the whole-array formulation.

``gradients.gradient_components`` and ``mesh.reversed_normals`` (behind
``metrics.flipped_triangles`` and ``flips.folded_triangles``) work on blocks of
triangles with reused buffers; the flip repair works by component and keeps
its per-mesh data in a memo. None of that may change a single bit: each test
compares against the plain formulation, with blocks small enough that a mesh
spans many of them and a final partial block.
"""

import numpy as np
import pytest
from synthetic import bump_offsets, grid_patch

from usdfacekey.engine import gradients, mesh
from usdfacekey.engine.flips import folded_triangles, repair_flips
from usdfacekey.engine.gradients import gradient_components, inverse_frames, triangle_frames
from usdfacekey.engine.mesh import TriangleMesh, cross_components, reversed_normals, touching_triangles, triangle_cross
from usdfacekey.engine.method import plain_transfer
from usdfacekey.engine.metrics import flipped_triangles
from usdfacekey.engine.transfer import TransferSolver


@pytest.fixture
def case():
    points, counts, indices = grid_patch(12, 14, quads=False)
    tri = TriangleMesh.from_polygons(points, counts, indices).triangles
    rng = np.random.default_rng(7)
    offsets = 0.08 * rng.normal(size=(6,) + points.shape)
    offsets[0] += bump_offsets(points, (0.0, 0.0, 0.3), 0.6, (0.6, 0.0, 0.0))   # folds through itself
    return points, tri, offsets


def _unblocked_gradients(inverse, deformed, tri):
    """Main's formulation: whole-array edges, stacked columns, then the nine products in order."""
    coords = np.ascontiguousarray(np.moveaxis(deformed, -1, 0))
    corner = coords[..., tri[:, 0]]
    e1, e2 = coords[..., tri[:, 1]] - corner, coords[..., tri[:, 2]] - corner
    n = np.stack([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]])
    root = np.sqrt(np.sqrt(np.einsum("c...,c...->...", n, n)))
    np.divide(n, root, out=n, where=root > 0)
    n[:, root == 0] = 0.0
    cols = np.stack([e1, e2, n])                                        # (3 a, 3 c, k, m)
    inv = np.ascontiguousarray(np.moveaxis(inverse, 0, -1))
    q = np.empty((len(deformed), 3, 3, len(tri)))
    for c in range(3):
        q[:, c] = cols[0, c][:, None, :] * inv[0]
        q[:, c] += cols[1, c][:, None, :] * inv[1]
        q[:, c] += cols[2, c][:, None, :] * inv[2]
    return q


@pytest.mark.parametrize("block", [7, 64, 10 ** 6])
def test_blocked_gradients_are_the_whole_array_bits(case, monkeypatch, block):
    points, tri, offsets = case
    monkeypatch.setattr(gradients, "_TRIANGLE_BLOCK", block)
    inverse = inverse_frames(points, tri)
    deformed = points[None] + offsets
    got = gradient_components(inverse, deformed, tri)
    assert np.array_equal(got, _unblocked_gradients(inverse, deformed, tri))
    # and they are Sumner's gradients V' V^-1
    expected = np.moveaxis(triangle_frames(deformed, tri) @ inverse, 1, -1)
    assert np.allclose(got, expected, rtol=0, atol=1e-12)


def test_cross_components_into_a_buffer_match_numpy(case):
    points, tri, offsets = case
    a = np.ascontiguousarray(np.moveaxis(offsets, -1, 0))              # (3, k, n)
    b = a[:, ::-1].copy()
    out = np.full(a.shape, np.nan)
    cross_components(a, b, out=out)
    assert np.array_equal(out, np.moveaxis(np.cross(np.moveaxis(a, 0, -1), np.moveaxis(b, 0, -1)), -1, 0))


@pytest.mark.parametrize("block", [5, 64, 10 ** 6])
def test_blocked_flip_masks_are_the_whole_array_masks(case, monkeypatch, block):
    points, tri, offsets = case
    monkeypatch.setattr(mesh, "_TRIANGLE_BLOCK", block)
    rest = triangle_cross(points, tri)
    deformed = triangle_cross(points[None] + offsets, tri)
    alignment = deformed[..., 0] * rest[:, 0] + deformed[..., 1] * rest[:, 1] + deformed[..., 2] * rest[:, 2]
    expected = (alignment < 0) & np.any(rest != 0, axis=1)
    assert expected[0].any() and not expected.all()
    assert np.array_equal(flipped_triangles(points, tri, offsets), expected)
    assert np.array_equal(flipped_triangles(points, tri, offsets[2]), expected[2])
    both = flipped_triangles(points, tri, np.stack([offsets[:3], offsets[3:]]))
    assert both.shape == (2, 3, len(tri)) and np.array_equal(both.reshape(6, -1), expected)
    # A rotation of the identity leaves the comparison as it is.
    eye = np.broadcast_to(np.eye(3), (len(offsets), 3, 3))
    assert np.array_equal(reversed_normals(points, tri, offsets, eye), expected)


def test_fold_check_ignores_a_rigid_turn(case):
    points, tri, offsets = case
    angle = np.radians(150.0)                       # about x: the grid's normals turn over
    turn = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(angle), -np.sin(angle)], [0.0, np.sin(angle), np.cos(angle)]])
    smooth = bump_offsets(points, (0.0, 0.0, 0.3), 0.6, (0.6, 0.0, 0.0))     # folds, without the noise
    turned = (points + smooth) @ turn.T - points
    assert flipped_triangles(points, tri, turned).sum() > 0.5 * len(tri)
    folds = folded_triangles(points, tri, smooth[None]).sum()
    assert 0 < folds < 0.1 * len(tri)
    assert abs(int(folded_triangles(points, tri, turned[None]).sum()) - int(folds)) <= 2


def test_repair_by_component_with_memo_is_the_matrix_repair(case):
    points, tri, offsets = case
    solver = TransferSolver(points, tri)
    identity = np.arange(len(tri))
    plain, _ = plain_transfer(solver, points, tri, offsets, identity, repair_flips=False)
    inverse = inverse_frames(points, tri)
    comps = gradient_components(inverse, points[None] + offsets, tri)
    matrices = np.ascontiguousarray(np.moveaxis(comps, -1, 1))
    by_matrix = repair_flips(lambda g, index: solver.solve(g), matrices, plain, points, tri)
    assert by_matrix[1]["flips_before"][0] > 0 and by_matrix[1]["flips_after"][0] < by_matrix[1]["flips_before"][0]
    memo = {}
    for _ in range(2):                         # the second call takes the mesh's data from the memo
        mine = plain.copy()
        by_component = repair_flips(lambda g, index: solver.solve_components(g), lambda index: comps[index], mine,
                                    points, tri, components=True, memo=memo, overwrite=True)
        assert "flip_neighbours" in memo
        assert by_component[0] is mine
        assert np.array_equal(by_component[0], by_matrix[0])
        for key in ("flips_before", "flips_after", "repaired_triangles"):
            assert np.array_equal(by_component[1][key], by_matrix[1][key])
    assert np.array_equal(by_matrix[0][1:], plain[1:]) or by_matrix[1]["flips_before"][1:].any()


def test_frames_of_a_few_triangles_are_rows_of_the_whole_mesh(case):
    """The repair builds tangent frames, inverse frames and gradients for its touched triangles only."""
    from usdfacekey.engine.flips import tangent_frames
    points, tri, offsets = case
    some = np.array([3, 3, 0, 17, len(tri) - 1])
    basis, normal = tangent_frames(points, tri)
    sub_basis, sub_normal = tangent_frames(points, tri[some])
    assert np.array_equal(sub_basis, basis[some]) and np.array_equal(sub_normal, normal[some])
    live = np.ones(len(tri), dtype=bool)
    inverse = inverse_frames(points, tri, ~live)
    assert np.array_equal(inverse_frames(points, tri[some], ~live[some]), inverse[some])
    deformed = points[None] + offsets[:2]
    assert np.array_equal(gradient_components(inverse[some], deformed, tri[some]),
                          gradient_components(inverse, deformed, tri)[..., some])


def test_touching_triangles_is_any_corner_inside(case):
    """By corner, for one mask or a stack of them: the triangles with any corner inside."""
    _, tri, _ = case
    rng = np.random.default_rng(5)
    inside = rng.random((3, int(tri.max()) + 1)) < 0.05
    expected = inside[:, tri].any(axis=-1)                     # (3, m)
    assert np.array_equal(touching_triangles(inside, tri), expected)
    assert np.array_equal(touching_triangles(inside[1], tri), expected[1])
    assert expected.any() and not expected.all()
