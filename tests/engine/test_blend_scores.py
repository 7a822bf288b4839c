"""The blend shrinkage's regional scores on deformation gradients (``method._gradient_scores``),
shared among the regions whose weights act on each triangle (``method._acting_shares``)."""

import numpy as np
import pytest
from synthetic import grid_patch

from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import _acting_shares, _acting_shrinkage, _gradient_scores
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.style import regional_shrinkage
from usdfacekey.engine.weights import soft_region_weights


def _fields(m=40, seed=0):
    rng = np.random.default_rng(seed)
    eye = np.eye(3)[:, :, None]
    base = eye + 0.05 * rng.normal(size=(3, 3, m))
    artist = eye + 0.05 * rng.normal(size=(3, 3, m))
    regions = np.repeat(np.arange(4), m // 4)
    areas = rng.uniform(0.5, 2.0, size=m)
    return rng, base, artist, regions, areas


def test_a_change_in_one_region_scores_nowhere_else():
    rng, base, artist, regions, areas = _fields()
    blended = base.copy()
    blended[..., regions == 2] += 0.03 * rng.normal(size=(3, 3, int(np.sum(regions == 2))))
    num, den, scale = _gradient_scores(blended, base, artist, areas, regions, 4)
    assert np.all(num[[0, 1, 3]] == 0.0) and np.all(den[[0, 1, 3]] == 0.0)
    assert den[2] > 0 and num[2] != 0
    motion = artist - np.eye(3)[:, :, None]
    assert scale == pytest.approx(np.sum(areas * np.sum(motion * motion, axis=(0, 1))))


def test_the_artist_itself_scores_a_full_blend_and_regions_past_count_are_left_out():
    _, base, artist, regions, areas = _fields(seed=1)
    num, den, _ = _gradient_scores(artist, base, artist, areas, regions, 3)
    assert num.shape == den.shape == (3,)
    assert np.allclose(num, den) and np.all(den > 0)          # num / den = 1: keep the whole blend
    opposite = 2 * base - artist                                # the change away from the artist
    num, den, _ = _gradient_scores(opposite, base, artist, areas, regions, 3)
    assert np.allclose(num, -den)


def _soft_patch():
    points, counts, indices = grid_patch(12, 14)
    mesh = TriangleMesh.from_polygons(points, counts, indices)
    regions = (points[mesh.triangles].mean(axis=1)[:, 0] > 0).astype(int)
    return regions, soft_region_weights(mesh.triangles, regions, 2, rings=2)


def test_a_border_triangle_moved_by_the_neighbours_weights_is_their_evidence():
    regions, soft = _soft_patch()
    border = (soft[:, 0] > 0) & (soft[:, 0] < 1)
    assert border.any()
    lends = np.array([[0.0, 0.0, 0.0], [0.2, 0.7, 0.0]])        # only region 1's weights act
    share = _acting_shares(lends, soft, regions)
    assert np.allclose(share.sum(axis=1), 1.0)
    reached = soft[:, 1] > 0
    assert np.allclose(share[reached, 1], 1.0)                  # region 0's triangles it reaches too
    assert np.array_equal(share[~reached], np.eye(2)[regions[~reached]])
    # Nobody lends: every triangle is its own region's.
    assert np.array_equal(_acting_shares(np.zeros((2, 3)), soft, regions), np.eye(2)[regions])
    both = _acting_shares(np.array([[0.5, 0.0], [0.5, 0.0]]), soft, regions)
    assert np.allclose(both, soft)                             # equal weights: the soft memberships


def test_shared_scores_keep_the_totals_and_move_them_to_the_acting_region():
    regions, soft = _soft_patch()
    m = len(regions)
    rng = np.random.default_rng(3)
    eye = np.eye(3)[:, :, None]
    base = eye + 0.05 * rng.normal(size=(3, 3, m))
    artist = eye + 0.05 * rng.normal(size=(3, 3, m))
    blended = base + 0.03 * rng.normal(size=(3, 3, m))
    areas = rng.uniform(0.5, 2.0, size=m)
    share = _acting_shares(np.array([[0.0, 0.0], [1.0, 0.3]]), soft, regions)
    hard = _gradient_scores(blended, base, artist, areas, regions, 2)
    shared = _gradient_scores(blended, base, artist, areas, regions, 2, share)
    assert np.allclose(hard[0].sum(), shared[0].sum()) and np.allclose(hard[1].sum(), shared[1].sum())
    assert shared[1][1] > hard[1][1] and shared[1][0] < hard[1][0]   # region 0's border went to region 1
    assert hard[2] == shared[2]


def test_a_region_without_evidence_takes_the_whole_faces_strength():
    folds = [np.array([0]), np.array([1, 2]), np.array([3])]
    num = np.array([[0.4, 0.0, 0.2], [0.3, 0.0, -0.1], [0.2, 0.0, 0.1], [0.5, 0.0, 0.05]])
    den = np.array([[0.5, 0.0, 0.3], [0.4, 0.0, 0.2], [0.3, 0.0, 0.1], [0.6, 0.0, 0.1]])
    beta = _acting_shrinkage(num, den, folds)
    own = regional_shrinkage(num, den, folds)
    assert own[1] == 0.0 and beta[1] > 0                     # no evidence: not refused outright
    assert np.array_equal(beta[[0, 2]], own[[0, 2]])         # regions with evidence keep their own
    pooled = regional_shrinkage(num.sum(axis=1, keepdims=True), den.sum(axis=1, keepdims=True), folds)[0]
    assert beta[1] == pooled
    bad = num.copy()
    bad[:, 0] = -bad[:, 0]                                   # evidence against: 0 stays 0
    assert _acting_shrinkage(bad, den, folds)[0] == 0.0


def test_blend_scores_option_is_checked():
    assert MethodOptions().blend_scores == "acting"
    assert MethodOptions(blend_scores="offsets").blend_scores == "offsets"
    with pytest.raises(ValueError, match="blend scores"):
        MethodOptions(blend_scores="vertices")
