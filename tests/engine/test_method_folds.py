"""``method._folds_more``: the fold comparison on the changed triangles is the whole mesh's."""

import numpy as np

from usdfacekey.engine import method
from usdfacekey.engine.method import _folds_more
from usdfacekey.engine.metrics import flipped_triangles


def test_folds_more_agrees_with_counting_every_triangle(monkeypatch):
    rng = np.random.default_rng(3)
    x, y = np.meshgrid(np.arange(12.0), np.arange(12.0))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(144)], axis=1)
    index = np.arange(144).reshape(12, 12)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    before = rng.normal(scale=0.6, size=(40, 144, 3))
    after = before.copy()
    for s in range(40):                      # each shape changed on a few points (some not at all)
        picked = rng.choice(144, size=s % 7, replace=False)
        after[s, picked] += rng.normal(scale=0.8, size=(len(picked), 3))
    folds = flipped_triangles(points, triangles, np.stack([before, after]))
    expected = folds[1].sum(axis=-1) > folds[0].sum(axis=-1)
    got = _folds_more(points, triangles, before, after)
    assert got.dtype == bool and np.array_equal(got, expected)
    assert expected.any() and not expected.all()          # the case is not trivial
    assert not _folds_more(points, triangles, before, before.copy()).any()
    monkeypatch.setattr(method, "_FOLD_PAIRS", 37)         # the same in small chunks of pairs
    assert np.array_equal(_folds_more(points, triangles, before, after), expected)
