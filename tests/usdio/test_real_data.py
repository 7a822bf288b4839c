"""On the shared data: a character generated from itself reproduces every source shape."""

from __future__ import annotations

import numpy as np
import pytest
from shared_data import data_path
from usd_helpers import check_written_layer, sha

from usdfacekey import pipeline
from usdfacekey.usdio.read import read_character


@pytest.mark.parametrize("method", ["mapped", "transfer"])
def test_makehuman_reproduces_its_own_shapes(tmp_path, method):
    source = data_path("makehuman_head.usdc")
    target = data_path("makehuman_head_train.usdc")
    before = (sha(source), sha(target))
    out = tmp_path / f"makehuman_{method}.usdc"
    result = pipeline.generate_file(source, target, out, method=method)
    assert (sha(source), sha(target)) == before
    assert len(result.summary["generated"]) == 43 and len(result.summary["training"]) == 8
    _, _, names, evaluated = check_written_layer(out, target)
    src = read_character(source, read_regions=False)
    gen = read_character(out)
    diagonal = np.linalg.norm(src.points.max(0) - src.points.min(0))
    assert sorted(names) == sorted(src.shape_names)
    worst = max(np.abs(gen.shape(n).offsets - src.shape(n).offsets).max() for n in src.shape_names)
    assert worst <= 1e-6 * diagonal, worst / diagonal
    assert max(np.abs(evaluated[n] - src.shape(n).offsets).max() for n in names) <= 1e-6 * diagonal
