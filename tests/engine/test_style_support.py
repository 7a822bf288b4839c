"""``LearnedStyle.apply`` forms each candidate's term only where it can act: the bits of the
whole-array expression, including zero, -0.0 and non-finite points."""

import numpy as np
import pytest

from usdfacekey.engine.style import LearnedStyle, PointStyle, features


def _whole_array(learned: LearnedStyle, transfer: np.ndarray) -> np.ndarray:
    """The style applied on every point, ``D + sum_c s_c (A_c phi(D) - D)``."""
    out = transfer.copy()
    local = transfer @ learned.frame.T
    for c, style in enumerate(learned.styles):
        if style is None or not np.any(learned.strength[c]):
            continue
        raw = np.einsum("nif,...nf->...ni", style.maps, features(local, style.model))
        out += learned.strength[c][:, None] * ((raw - local) @ learned.frame)
    return out


def _learned(n: int, rng) -> LearnedStyle:
    frame = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    styles, strength = [None], [np.zeros(n)]
    for model, width, cover in (("linear", 3, 0.06), ("onesided", 6, 0.8), ("affine", 4, 1.0), ("gain", 3, 0.0)):
        maps = rng.normal(size=(n, 3, width))
        styles.append(PointStyle(model, maps, np.ones(n)))
        s = rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) < cover)
        strength.append(s)
    choice = np.zeros(2, dtype=np.int64)
    return LearnedStyle(frame, [None] * len(styles), styles, np.array(strength), choice, np.zeros(2),
                        np.zeros((1, 2)), np.zeros((1, n, 3)), [])


@pytest.mark.parametrize("lead", [(), (1,), (5,), (2, 3)])
def test_apply_has_the_bits_of_the_whole_array_expression(lead):
    rng = np.random.default_rng(7)
    n = 500
    learned = _learned(n, rng)
    learned.strength[:, 10:45] = 0.0       # odd points where no candidate acts: 0 times the term still counts
    transfer = rng.normal(size=lead + (n, 3))
    flat = transfer.reshape(-1, n, 3)          # a view: the edits below are transfer's
    flat[:, rng.uniform(size=n) < 0.4] = 0.0                      # still points (+0 everywhere)
    flat[:, :20, 1] = -0.0                                        # -0.0 beside motion
    flat[0, 20:30] = -0.0                                         # a point that is -0 throughout
    flat[-1, 40, 2] = np.nan
    flat[-1, 41, 0] = np.inf
    before = transfer.tobytes()
    with np.errstate(invalid="ignore", over="ignore"):
        expected = _whole_array(learned, transfer)
        got = learned.apply(transfer)
    assert got.shape == transfer.shape
    assert got.tobytes() == expected.tobytes()
    assert transfer.tobytes() == before                           # input not modified
    # The style did act where strength and motion are (else the test would prove nothing).
    assert not np.array_equal(got, transfer)


def test_apply_without_any_strength_is_the_transfer():
    rng = np.random.default_rng(3)
    learned = _learned(50, rng)
    learned.strength[:] = 0.0
    transfer = rng.normal(size=(2, 50, 3))
    got = learned.apply(transfer)
    assert got.tobytes() == transfer.tobytes() and got is not transfer
