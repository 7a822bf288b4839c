"""The training fit's blocked and concurrent steps give the numbers of the whole-array, one-thread
work they replace, bit for bit: the mappings' polar parts block by block, the blend shrinkage's
gradient scores block by block and the style candidates on threads, costliest first."""

import numpy as np
import pytest
from test_style_auto import bumps, grid

from usdfacekey.engine import mappings as mp
from usdfacekey.engine import method
from usdfacekey.engine import proxy as px
from usdfacekey.engine import style as st
from usdfacekey.engine.symmetry import find_symmetry


@pytest.mark.parametrize("count, size", [(0, 4), (1, 4), (2, 4), (4, 4), (5, 4), (6, 4), (9, 4), (13, 4)])
def test_block_edges_cover_the_rows_in_order_without_a_lone_row(count, size):
    edges = mp.block_edges(count, size)
    assert edges[0] == 0 and edges[-1] == count
    widths = np.diff(edges)
    assert np.all(widths >= 1) and np.all(widths <= size + 1)
    if count > 1:
        assert np.all(widths >= 2)          # no block of a single row
    assert widths.sum() == count


def test_einsum_sums_a_lone_matrix_in_another_order():
    """Why ``block_edges`` avoids one-row blocks (if numpy stops doing this, the rule is only harmless)."""
    rng = np.random.default_rng(7)
    differs = False
    for _ in range(200):
        a, b = rng.normal(size=(2, 3, 3, 3))
        wide = np.einsum("abm,abm->m", a, b)[-1:]
        lone = np.einsum("abm,abm->m", np.ascontiguousarray(a[..., -1:]), np.ascontiguousarray(b[..., -1:]))
        assert wide == pytest.approx(lone, rel=1e-12)
        differs |= wide.tobytes() != lone.tobytes()
    if not differs:
        pytest.skip("this numpy sums a lone matrix in the order of a wide array's rows")


def _gradients(m, seed):
    rng = np.random.default_rng(seed)
    return np.eye(3)[:, :, None] + 0.3 * rng.normal(size=(3, 3, m))


@pytest.mark.parametrize("threads", ["1", "2"])
@pytest.mark.parametrize("m", [1, 2, 63, 64, 65, 3 * 64 + 1, 5 * 64 + 17])
def test_a_samples_polar_parts_block_by_block_are_the_whole_rows(m, threads, monkeypatch):
    monkeypatch.setattr(mp, "_BLEND_BLOCK", 64)
    monkeypatch.setenv("USDFACEKEY_THREADS", threads)
    artist, transfer = _gradients(m, 1), _gradients(m, 2)
    transfer[:, :, ::7] = 0.0                                  # singular: invalid mappings
    degenerate = np.zeros(m, dtype=bool)
    degenerate[::5] = True
    mappings, valid = mp.mappings_from_components(artist[None], transfer[None])
    valid[:, degenerate] = True
    whole = mp.PolarMappings.from_components(mappings, valid)
    k = 3
    polar = mp.PolarMappings(np.full((k, 3, m), np.nan), np.full((k, m), np.nan), np.full((k, 6, m), np.nan),
                             np.zeros((k, m), dtype=bool))
    polar.fill_sample(1, artist, transfer, always_valid=degenerate)
    for name in ("rotation_axes", "rotation_angles", "log_stretches", "valid"):
        assert getattr(polar, name)[1].tobytes() == getattr(whole, name)[0].tobytes(), name
        assert np.all(np.isnan(getattr(polar, name)[[0, 2]])) or name == "valid"   # other rows untouched
    assert not polar.valid[0].any() and polar.valid[1].any()
    if m > 7:                                                  # a singular, not degenerate triangle
        assert not polar.valid[1].all()


@pytest.mark.parametrize("m", [1, 2, 16, 17, 18, 3 * 16 + 1, 100])
def test_gradient_scores_block_by_block_are_the_whole_array_expressions(m, monkeypatch):
    monkeypatch.setattr(method, "_SCORE_BLOCK", 16)
    blended, base, artist = _gradients(m, 3), _gradients(m, 4), _gradients(m, 5)
    change, wanted = blended - base, artist - base
    motion = artist - np.eye(3)[:, :, None]
    expected = (np.einsum("abm,abm->m", change, wanted), np.einsum("abm,abm->m", change, change),
                np.einsum("abm,abm->m", motion, motion))
    got = method._gradient_products(blended, base, artist)
    for e, g in zip(expected, got):
        assert g.tobytes() == e.tobytes()
    rng = np.random.default_rng(6)
    areas, regions = rng.uniform(0.5, 1.5, m), rng.integers(0, 3, m)
    num, den, scale = method._gradient_scores(blended, base, artist, areas, regions, 2)
    keep = regions < 2
    assert num.tobytes() == np.bincount(regions[keep], (areas * expected[0])[keep], minlength=2).tobytes()
    assert den.tobytes() == np.bincount(regions[keep], (areas * expected[1])[keep], minlength=2).tobytes()
    assert scale == float(np.sum(areas * expected[2]))


@pytest.mark.parametrize("use_proxy", [False, True], ids=["mesh", "proxy"])
def test_learned_style_does_not_depend_on_the_thread_count(use_proxy, monkeypatch):
    points, mesh = grid(18)
    motion = bumps(points, [(-0.5, 0.2), (0.5, 0.2), (0.0, -0.4), (-0.3, -0.6), (0.4, 0.5)], [0.1, 0.3, 0.6])
    motion[3] *= [1.0, -0.5, 0.8]
    artist = motion * 1.3 + 0.2 * np.maximum(motion, 0.0)
    laplacian = st.vertex_laplacian(mesh.triangles, len(points))
    groups = (points[:, 0] > 0).astype(np.int64)
    symmetry = find_symmetry(points, mesh.triangles)
    proxy = px.build_proxy(laplacian, target=80) if use_proxy else None
    runs = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("USDFACEKEY_THREADS", threads)
        runs.append(st.learn_style(motion, artist, laplacian, groups, symmetry, proxy=proxy))
    one = runs[0]
    assert np.any(one.choice >= 0) and np.any(one.strength > 0)
    for other in runs[1:]:
        assert np.array_equal(other.choice, one.choice)
        for name in ("loo", "strength", "alpha_groups", "fold_gain", "fold_residual"):
            assert getattr(other, name).tobytes() == getattr(one, name).tobytes(), name
        for a, b in zip(one.styles, other.styles):
            assert (a is None) == (b is None) and (a is None or a.maps.tobytes() == b.maps.tobytes())
