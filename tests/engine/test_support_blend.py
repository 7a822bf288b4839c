"""Dense meshes blend each expression's mappings only near its locality support
(``MethodOptions.support_blend``); smaller meshes are unchanged."""

import numpy as np
import pytest
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine import method
from usdfacekey.engine.mesh import TriangleMesh, touching_triangles
from usdfacekey.engine.method import apply_fitted, fit_training, generate_shapes
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.proxy import MIN_POINTS
from usdfacekey.engine.transfer import TransferSolver

REGIONS = ["left", "right"]
TRAINING = ("e0", "e1", "e2")


def _job(seed=0):
    """A 24 x 26 patch, three training bumps and five local shapes near them (each moves a part of
    the patch, and resembles a training shape: its automatic weights are not 0)."""
    points, counts, indices = grid_patch(24, 26)
    tris = TriangleMesh.from_polygons(points, counts, indices).triangles
    target = smooth_warp(points, 0.2)
    rng = np.random.default_rng(seed)
    centres = np.array([[-0.5, -0.4, 0.0], [0.45, 0.3, 0.0], [0.0, 0.55, 0.0]])
    directions = rng.normal(size=(3, 3)) * 0.1
    names, offsets = [], []
    for e in range(8):
        j = e % 3
        shift = np.zeros(3) if e < 3 else np.append(rng.uniform(-0.08, 0.08, 2), 0.0)
        names.append(f"e{e}")
        direction = directions[j] + rng.normal(size=3) * 0.02 * (e >= 3)
        offsets.append(bump_offsets(points, centres[j] + shift, 0.3, direction))
    offsets = np.stack(offsets)
    training = {n: 1.3 * smooth_warp(points + offsets[i], 0.2) - 1.3 * target for i, n in enumerate(names)
                if n in TRAINING}
    regions = (target[tris].mean(axis=1)[:, 0] > 0).astype(np.int64)
    return target, tris, points, offsets, names, training, regions


def test_support_blend_option_is_checked():
    assert MethodOptions.default().support_blend is True
    with pytest.raises(ValueError, match="support blend"):
        MethodOptions(support_blend=1)


def test_meshes_below_the_proxy_threshold_are_unchanged():
    target, tris, points, offsets, names, training, regions = _job()
    assert len(target) < MIN_POINTS
    on = generate_shapes(target, tris, points, tris, offsets, names, training, regions, REGIONS,
                         options=MethodOptions())
    off = generate_shapes(target, tris, points, tris, offsets, names, training, regions, REGIONS,
                          options=MethodOptions(support_blend=False))
    assert on.offsets.tobytes() == off.offsets.tobytes()


def _solved_gradients(monkeypatch, options):
    """Fit, then apply one batch as a dense mesh would be (``wants_proxy`` true), recording per
    generated expression the gradients its mapped solve gets and its styled base's own gradients."""
    target, tris, points, offsets, names, training, regions = _job()
    train = [n for n in names if n in training]
    index = [names.index(n) for n in train]
    monkeypatch.setattr(method, "wants_proxy", lambda n: True)
    fitted = fit_training(target, tris, points, tris, offsets[index], train, training, regions, REGIONS,
                          options=options)
    base_gradients, solved, of_rhs = {}, {}, {}
    real_gradients = method.FittedMappings.gradients_of
    real_rhs, real_solve = TransferSolver.right_hand_sides, TransferSolver.solve_right_hand_sides

    def gradients_of(self, problem, rows):
        out = real_gradients(self, problem, rows)
        if len(rows) == 1:
            base_gradients[rows[0].tobytes()] = out[0].copy()
        return out

    # The gradients of a solve, by its right-hand side (they are made apart from the solve).
    def right_hand_sides(self, components, buffer=None):
        out = real_rhs(self, components, buffer)
        for grads, rhs in zip(components, out):
            of_rhs[rhs.tobytes()] = grads.copy()
        return out

    def solve_right_hand_sides(self, rhs, reference_offsets=None, anchor_weights=None):
        if reference_offsets is not None:
            for b, base in zip(rhs, reference_offsets):
                solved[base.tobytes()] = of_rhs[b.tobytes()]
        return real_solve(self, rhs, reference_offsets=reference_offsets, anchor_weights=anchor_weights)
    monkeypatch.setattr(method.FittedMappings, "gradients_of", gradients_of)
    monkeypatch.setattr(TransferSolver, "right_hand_sides", right_hand_sides)
    monkeypatch.setattr(TransferSolver, "solve_right_hand_sides", solve_right_hand_sides)
    result = apply_fitted(fitted, target, tris, points, tris, offsets, names, training, regions, REGIONS)
    pairs = {key: (base_gradients[key], solved[key]) for key in solved if key in base_gradients}
    return result, pairs, fitted, (target, tris, offsets, names)


def test_dense_meshes_blend_only_the_triangles_touching_the_support(monkeypatch):
    result, pairs, _, (target, tris, offsets, names) = _solved_gradients(monkeypatch,
                                                                         MethodOptions(style_proxy=False))
    todo = [i for i, n in enumerate(names) if n not in TRAINING]
    assert len(pairs) == len(todo)                          # every generated expression's solve was seen
    supports = method.support_weights(target, method.vector_lengths(offsets[todo]))
    beyond = blended = 0
    for base, mapped in pairs.values():
        kept = np.all(mapped == base, axis=(0, 1))          # (m,) triangles that kept the base's gradient
        # Some expression's support: every triangle without a corner in it kept the base's gradient.
        fits = [w for w in supports if np.all(kept[~touching_triangles(w > 0, tris)])]
        assert fits, "a triangle beyond the support was blended"
        beyond += int(np.sum(~touching_triangles(fits[0] > 0, tris)))
        blended += int(np.sum(~kept))
    assert beyond > 0 and blended > 0                       # the test saw both kinds of triangles
    assert np.all(np.isfinite(result.offsets))


def test_support_blend_off_blends_beyond_the_support_on_dense_meshes(monkeypatch):
    _, pairs, _, (target, tris, offsets, names) = _solved_gradients(
        monkeypatch, MethodOptions(style_proxy=False, support_blend=False))
    todo = [i for i, n in enumerate(names) if n not in TRAINING]
    assert len(pairs) == len(todo)
    supports = method.support_weights(target, method.vector_lengths(offsets[todo]))
    # Without the option the blend acts beyond the support too (what the option leaves out).
    assert any(not any(np.all(np.all(mapped == base, axis=(0, 1))[~touching_triangles(w > 0, tris)]) for w in supports)
               for base, mapped in pairs.values())


def test_the_papers_presets_blend_everywhere():
    # The published baseline keeps the paper's arithmetic at any resolution.
    assert MethodOptions.published().support_blend is False
    assert MethodOptions.paper().support_blend is False
