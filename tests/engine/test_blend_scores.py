"""The blend shrinkage's regional scores on deformation gradients (``method._gradient_scores``)."""

import numpy as np
import pytest

from usdfacekey.engine.method import _gradient_scores
from usdfacekey.engine.options import MethodOptions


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


def test_blend_scores_option_is_checked():
    assert MethodOptions().blend_scores == "gradients"
    assert MethodOptions(blend_scores="offsets").blend_scores == "offsets"
    with pytest.raises(ValueError, match="blend scores"):
        MethodOptions(blend_scores="vertices")
