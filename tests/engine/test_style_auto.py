"""The cross-validated per-region style (style="auto"): fields, mirror, folds, locality, confidence."""

import numpy as np
import pytest
import scipy.sparse as sp

from usdfacekey.engine import confidence as cf
from usdfacekey.engine import locality as lo
from usdfacekey.engine import style as st
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.spd import factor_spd
from usdfacekey.engine.symmetry import find_symmetry


def grid(n=16, tilt=0.0, shift=0.0):
    """A mirror-symmetric patch (about x = 0 before ``tilt`` radians about z and ``shift`` along x)."""
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    points = np.stack([xs.ravel(), ys.ravel(), 0.2 * np.cos(1.3 * xs.ravel()) + 0.05 * ys.ravel()], axis=1)
    c, s = np.cos(tilt), np.sin(tilt)
    points = points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [shift, 0, 0]
    quads = [[j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i]
             for j in range(n - 1) for i in range(n - 1)]
    mesh = TriangleMesh.from_polygons(points, np.full(len(quads), 4), np.array(quads).ravel())
    return points, mesh


def bumps(points, centers, direction):
    """Smooth local motions ``(len(centers), n, 3)``."""
    out = []
    for center in centers:
        d = np.linalg.norm(points[:, :2] - np.asarray(center), axis=1) / 0.6
        out.append(np.where(d < 1, (1 - d ** 2) ** 3, 0.0)[:, None] * np.asarray(direction, dtype=float))
    return np.array(out)


def test_symmetry_is_found_on_a_tilted_shifted_mesh_and_twins_pair_up():
    points, mesh = grid(tilt=0.05, shift=0.3)
    sym = find_symmetry(points, mesh.triangles)
    expected = np.array([np.cos(0.05), np.sin(0.05), 0.0])
    assert abs(sym.normal @ expected) > 1 - 1e-6
    assert sym.paired_fraction == 1.0
    assert np.array_equal(sym.twin[sym.twin], np.arange(len(points)))     # an involution
    shape = bumps(points, [(0.4, 0.0)], (0.0, 0.0, 1.0))[0]
    assert np.allclose(sym.mirror_offsets(sym.mirror_offsets(shape)), shape)


def test_cg_field_solve_matches_a_direct_factorization():
    points, mesh = grid(8)
    n, f, c = len(points), 6, 3
    rng = np.random.default_rng(3)
    raw = rng.normal(size=(n, f, 4))
    blocks = raw @ raw.transpose(0, 2, 1)
    rhs = rng.normal(size=(n, f, c))
    lap = st.vertex_laplacian(mesh.triangles, n)
    x = st._solve_fields(blocks, rhs, 0.2, 1.0, lap, None, 0.0, np.eye(f), np.ones(c))
    rows = np.repeat(np.arange(n * f).reshape(n, f, 1), f, axis=2).ravel()
    cols = np.repeat(np.arange(n * f).reshape(n, 1, f), f, axis=1).ravel()
    system = sp.csr_matrix((blocks.ravel(), (rows, cols))) + 0.2 * sp.identity(n * f) + sp.kron(lap, sp.identity(f))
    direct = factor_spd(system).solve(rhs.reshape(n * f, c)).reshape(n, f, c)
    assert np.abs(x - direct).max() < 1e-5 * np.abs(direct).max()


def test_mirror_teaches_the_twin_side_and_keeps_data_driven_asymmetry():
    points, mesh = grid()
    sym = find_symmetry(points, mesh.triangles)
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    left = bumps(points, [(0.5, 0.0)], (0.0, 0.0, 1.0))                # a ...Left shape only
    fitted = st.fit_point_style(left, 1.5 * left, lap, "gain", twins=sym.twin, mirror=0.5)
    alone = st.fit_point_style(left, 1.5 * left, lap, "gain")
    right = np.argmin(np.linalg.norm(points[:, :2] - [-0.5, 0.0], axis=1))
    assert fitted.maps[right, 0, 0] > 1.25                            # the right side learned the gain
    assert alone.maps[right, 0, 0] == pytest.approx(1.0, abs=0.05)    # without the mirror it did not
    # Both sides trained with different gains: the coupling does not average them away.
    both = np.concatenate([left, bumps(points, [(-0.5, 0.0)], (0.0, 0.0, 1.0))])
    artist = np.concatenate([1.5 * left, 0.7 * both[1:]])
    asym = st.fit_point_style(both, artist, lap, "gain", twins=sym.twin, mirror=0.2)
    peak_left = np.argmin(np.linalg.norm(points[:, :2] - [0.5, 0.0], axis=1))
    assert asym.maps[peak_left, 0, 0] > 1.3 and asym.maps[right, 0, 0] < 0.85


def test_similar_shapes_share_a_fold_and_twins_too():
    points, mesh = grid()
    sym = find_symmetry(points, mesh.triangles)
    a = bumps(points, [(0.0, 0.5), (0.05, 0.5), (0.0, -0.5), (0.5, 0.0), (-0.5, 0.0)], (0.0, 0.0, 1.0))
    folds = st.similarity_folds(a)
    assert [list(f) for f in folds] == [[0, 1], [2], [3], [4]]
    folds = st.similarity_folds(a, mirrored=sym.mirror_offsets(a))
    assert [list(f) for f in folds] == [[0, 1], [2], [3, 4]]


def directional_character(points):
    """Training / held-out motions and a style that stretches sideways motion 1.6x and damps vertical 0.7x."""
    centers = [(x, y) for x in (-0.5, 0.0, 0.5) for y in (-0.4, 0.4)]
    sideways = bumps(points, centers, (1.0, 0.0, 0.3))
    vertical = bumps(points, centers, (0.0, 1.0, 0.3))
    motion = np.concatenate([sideways, vertical])
    style = np.diag([1.6, 0.7, 1.0])
    return motion, motion @ style.T


def test_auto_style_learns_a_direction_dependent_style_a_gain_cannot():
    points, mesh = grid()
    motion, truth = directional_character(points)
    train = [0, 2, 4, 6, 9, 11]
    held = [i for i in range(len(motion)) if i not in train]
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    groups = (points[:, 0] > 0).astype(np.int64)
    learned = st.learn_style(motion[train], truth[train], lap, groups, find_symmetry(points, mesh.triangles))
    assert np.all(learned.choice >= 0)
    assert all(learned.candidates[c].model != "gain" for c in learned.choice)
    err = np.linalg.norm(learned.apply(motion[held]) - truth[held])
    assert err < 0.5 * np.linalg.norm(motion[held] - truth[held])
    # Scale-free: the same choices in other units.
    scaled = st.learn_style(100 * motion[train], 100 * truth[train], lap, groups, find_symmetry(points, mesh.triangles))
    assert np.array_equal(scaled.choice, learned.choice)
    assert np.allclose(scaled.alpha_groups, learned.alpha_groups, atol=1e-6)


def test_auto_style_falls_back_to_transfer_when_the_samples_disagree():
    points, mesh = grid()
    x, y = points[:, 0], points[:, 1]
    motion = []
    for e in range(10):      # smooth motions that all cover the patch, in different patterns
        a, b = np.cos(e * 0.9), np.sin(e * 0.9)
        amp = 0.05 * (1.0 + 0.5 * np.cos(np.pi * (a * x + b * y) * (1 + e % 3) / 2))
        motion.append(np.stack([0.2 * amp * b, 0.3 * amp * a, amp], axis=1))
    motion = np.array(motion)
    train = list(range(8))
    factors = np.array([1.5, 0.5, 1.5, 0.5, 1.5, 0.5, 1.5, 0.5])          # each shape its own: no style
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    groups = np.zeros(len(points), dtype=np.int64)
    learned = st.learn_style(motion[train], factors[:, None, None] * motion[train], lap, groups)
    change = np.linalg.norm(learned.apply(motion[8:]) - motion[8:]) / np.linalg.norm(motion[8:])
    assert change < 0.05


def test_generated_shapes_are_local_and_sparse():
    points, mesh = grid()
    motion = bumps(points, [(0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)], (0.0, 0.2, 1.0))
    names = ["a", "b", "c"]
    for options in (MethodOptions.transfer(), MethodOptions.default()):
        res = generate_shapes(points, mesh.triangles, points, mesh.triangles, motion, names,
                              {"a": 1.2 * motion[0], "b": 1.2 * motion[1]}, options=options)
        weights = lo.support_weights(points, lo.carried_motion(motion))
        far = weights[2] == 0
        assert far.any() and np.all(res.offsets[2][far] == 0.0)
        lengths = np.linalg.norm(res.offsets[2], axis=1)
        small = lengths < lo.DROP_FRACTION * lengths.max()
        assert np.array_equal(res.offsets[2][small], motion[2][small])    # the source's own, 0 where it rests
        assert np.count_nonzero(lengths) < 0.6 * len(points)
        assert np.array_equal(res.offsets[0], 1.2 * motion[0])           # training shapes stay exact


def test_support_weights_are_one_on_the_motion_and_vanish_beyond_the_falloff():
    points, _ = grid()
    motion = np.linalg.norm(bumps(points, [(0.5, 0.5)], (0.0, 0.0, 1.0)), axis=-1)
    w = lo.support_weights(points, motion)
    moving = motion[0] > lo.SUPPORT_FRACTION * motion[0].max()
    assert np.all(w[0][moving] == 1.0)
    radius = lo.FALLOFF * np.linalg.norm(points.max(axis=0) - points.min(axis=0))
    from scipy.spatial import cKDTree
    distance, _ = cKDTree(points[moving]).query(points)
    assert np.all(w[0][distance >= radius] == 0.0)
    assert np.all((w[0] >= 0) & (w[0] <= 1))
    assert np.all(lo.support_weights(points, np.zeros((1, len(points)))) == 1.0)   # nothing moves: untouched


def test_predicted_ratio_follows_the_cross_validation():
    shares = np.array([[1.0, 0.0], [0.0, 1.0]])
    similarity = np.array([[[1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 1.0]]])   # shape 0 like sample 0, ...
    nothing = np.zeros((2, 2))
    residual = np.ones((2, 2))
    assert np.allclose(cf.predicted_ratio(shares, similarity, [(nothing, residual), None]), 1.0)
    gains = np.array([[0.75, 0.75], [-0.5, -0.5]])       # sample 0 was helped, sample 1 harmed
    ratios = cf.predicted_ratio(shares, similarity, [(gains, residual)])
    assert ratios[0] < cf.BETTER_RATIO < 1.0 < ratios[1]
    assert cf.labels(ratios) == ["better", "worse"]
    # A sample with almost no residual in a region does not decide it, however bad its ratio.
    lopsided = cf.predicted_ratio(shares, np.full((2, 2, 2), 0.5), [(np.array([[0.75, 0.75], [-1.0, -1.0]]),
                                                                     np.array([[1.0, 1.0], [1e-6, 1e-6]]))])
    assert np.all(lopsided < cf.BETTER_RATIO)


def test_confidence_with_the_fit_explaining_little_is_not_better_and_falls_back_gradually():
    shares = np.array([[1.0, 0.0], [1.0, 0.0]])
    similarity = np.array([[[1.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [0.0, 0.0]]])
    gains, residual = np.array([[0.75, 0.75], [0.75, 0.75]]), np.ones((2, 2))
    explained = np.array([[0.9, 0.0], [0.2, 0.0]])     # shape 1: its fit explains 20% of its motion
    ratios = cf.predicted_ratio(shares, similarity, [(gains, residual)], explained)
    assert ratios[0] < ratios[1] < 1.0
    covered = cf.coverage(shares, similarity, explained)
    assert np.allclose(covered, [0.9, 0.2])
    assert cf.labels(ratios, covered) == ["better", "level"]
    # Without R^2 the weights' own sum (capped at 1) is the explained part: both alike.
    assert np.allclose(*cf.predicted_ratio(shares, similarity, [(gains, residual)]))
    # The fallback is continuous: all kept up to 1, nothing from 1 + ramp, no jump at 1.
    kept = cf.kept_fraction(np.array([0.5, 1.0, 1.0 + 1e-7, 1.0 + cf.FALLBACK_RAMP / 2, 2.0]))
    assert kept[0] == kept[1] == 1.0 and 1.0 - kept[2] < 1e-5 and np.isclose(kept[3], 0.5) and kept[4] == 0.0


def test_mobility_pins_what_the_artist_keeps_still_where_the_source_moves():
    points, mesh = grid()
    source = bumps(points, [(0.5, 0.5), (-0.5, 0.5)], (0.0, 0.2, 1.0))        # (2, n, 3)
    artist = source.copy()
    still = points[:, 1] < 0.3                                               # the artist keeps the lower part still
    artist[:, still] = 0.0
    free = lo.mobility(points, source, artist)
    moved = np.any(np.linalg.norm(source, axis=-1) > lo.SUPPORT_FRACTION * np.linalg.norm(source, axis=-1).max(
        axis=1, keepdims=True), axis=0)
    assert free is not None and free.pin[moved & still].min() > 0 and free.pin[~moved].max() < 1.0
    assert np.all((free.pin >= 0) & (free.pin <= 1)) and np.all(free.pin[points[:, 1] > 0.9] == 0.0)
    # A shape moving like the training sources is held; one moving far more is not.
    w = free.weights(np.stack([free.reach, 10 * free.reach]))
    deep = free.pin > 0.5
    assert np.allclose(w[0], 1.0 - free.pin) and np.all(w[1][deep] > 0.9 * (1 - free.pin[deep]))
    assert np.all(w[1][deep] >= 1.0 - 0.1 * free.pin[deep] - 1e-12)
    # Nothing pinned where the artist moves wherever the source does; scale-free.
    assert lo.mobility(points, source, 1.5 * source) is None
    scaled = lo.mobility(points, 100 * source, 100 * artist)
    assert np.allclose(scaled.pin, free.pin) and np.allclose(scaled.reach, 100 * free.reach)


def test_ball_average_is_the_same_on_a_refined_mesh():
    points, _ = grid(11)
    fine, _ = grid(21)                     # every coarse point is a fine point
    indicator = lambda p: (p[:, 0] > 0.05).astype(float)                    # noqa: E731
    radius = 0.8                           # a few coarse spacings: the sums sample the same kernel
    coarse_avg = lo.ball_average(indicator(points), points, radius)
    fine_avg = lo.ball_average(indicator(fine), fine, radius)
    index = np.array([np.argmin(np.linalg.norm(fine - p, axis=1)) for p in points])
    assert np.abs(coarse_avg - fine_avg[index]).max() < 0.1
    assert np.all(coarse_avg >= 0) and np.all(coarse_avg <= 1 + 1e-12)


def test_rest_hold_keeps_the_share_the_artist_kept_there():
    points, mesh = grid()
    transfer = bumps(points, [(0.5, 0.5), (-0.5, -0.5)], (0.0, 0.2, 1.0))     # (2, n, 3)
    rest = points[:, 1] < -0.2
    artist = transfer.copy()
    artist[:, rest] *= 0.25                                                  # the artist moves the rest part less
    hold = lo.rest_hold(points, transfer, artist, rest)
    moving = rest & (np.linalg.norm(transfer, axis=-1).max(axis=0) > 0)
    assert moving.any() and np.allclose(hold[moving], 0.75) and np.all(hold[~rest] == 0.0)
    assert np.all(hold[rest & ~moving] == 0.0)                               # no evidence: nothing held
    # An artist who moves it as much or more, or no rest region: nothing held; scale-free.
    assert lo.rest_hold(points, transfer, 1.5 * transfer, rest) is None
    assert lo.rest_hold(points, transfer, artist, np.zeros(len(points), dtype=bool)) is None
    assert np.allclose(lo.rest_hold(100 * points, 100 * transfer, 100 * artist, rest), hold)
    # Held only as far as the training transfers moved a point, fading out by twice that.
    reach = np.linalg.norm(transfer, axis=-1).max(axis=0)
    free = lo.Mobility(np.zeros(len(points)), np.zeros(len(points)), hold, reach)
    factors = free.held(np.stack([reach, 1.5 * reach, 3 * reach]))
    assert np.allclose(factors[0], 1 - hold) and np.allclose(factors[1][moving], 1 - 0.5 * hold[moving])
    assert np.all(factors[2] == 1.0)
    assert np.all(lo.Mobility(free.pin, free.reach).held(np.stack([reach])) == 1.0)


def test_generated_shapes_keep_the_rest_regions_trained_share():
    points, mesh = grid()
    motion = bumps(points, [(0.5, -0.5), (-0.5, -0.5), (0.5, -0.5)], (0.0, 0.2, 1.0))
    motion[2] *= 0.8                                           # within the training shapes' reach
    centres = points[mesh.triangles].mean(axis=1)
    regions = (centres[:, 1] < -0.2).astype(np.int64)                       # 1: the rest region
    low = points[:, 1] < -0.2
    train = {n: motion[i] * np.where(low, 0.5, 1.0)[:, None] for i, n in enumerate(("a", "b"))}
    for region_names, held in ((["face", "rest"], True), (["face", "chin"], False)):
        res = generate_shapes(points, mesh.triangles, points, mesh.triangles, motion, ["a", "b", "c"], train,
                              regions, region_names, options=MethodOptions.transfer())
        assert np.array_equal(res.offsets[0], train["a"])                    # training shapes stay exact
        inner = low & ~np.isin(np.arange(len(points)), mesh.triangles[regions == 0].ravel())
        inner &= np.linalg.norm(res.transfer[2], axis=1) > 0
        ratio = np.linalg.norm(res.offsets[2][inner], axis=1) / np.linalg.norm(res.transfer[2][inner], axis=1)
        assert np.allclose(np.median(ratio), 0.5 if held else 1.0, atol=0.05)
        assert ("rest_held_shapes" in res.guards) == held


def test_auto_style_chooses_a_rougher_gain_field_where_the_gain_varies_fast():
    # A gain that changes within a bump's width: the default smoothness blurs it, the
    # cross-validation should take a rougher rung of the ladder and predict held-out shapes better.
    points, mesh = grid(20)
    centers = [(x, y) for x in (-0.6, 0.0, 0.6) for y in (-0.6, 0.0, 0.6)] + [(-0.3, 0.3), (0.3, -0.3), (0.3, 0.3)]
    motion = 0.1 * bumps(points, centers, (0.1, 0.2, 1.0))
    gain = 0.6 + 0.3 * np.sin(3 * np.pi * points[:, 0]) * np.cos(2 * np.pi * points[:, 1])
    truth = gain[None, :, None] * motion
    train = [0, 2, 4, 6, 8, 9, 11]
    held = [i for i in range(len(motion)) if i not in train]
    lap = st.vertex_laplacian(mesh.triangles, len(points))
    groups = np.zeros(len(points), dtype=np.int64)
    symmetry = find_symmetry(points, mesh.triangles)
    labels = [c.label for c in st.CANDIDATES]
    assert len(set(labels)) == len(labels)          # the reported choice names one candidate
    errors = []
    for candidates in (st.CANDIDATES, [c for c in st.CANDIDATES if c.smoothness == st.DEFAULT_SMOOTHNESS]):
        learned = st.learn_style(motion[train], truth[train], lap, groups, symmetry, candidates=candidates)
        errors.append(np.linalg.norm(learned.apply(motion[held]) - truth[held]))
        if len(errors) == 1:
            chosen = learned.candidates[int(learned.choice[0])]
    assert chosen.model == "gain" and chosen.smoothness < st.DEFAULT_SMOOTHNESS
    assert errors[0] < 0.95 * errors[1]
