"""The fitted job's batches run side by side (``parallel.map_ahead``), each single-threaded inside:
the layer is the same, bit for bit, whatever the thread count."""

from __future__ import annotations

from usd_helpers import copy_samples

import usdfacekey.jobs.generate as generate
from usdfacekey.engine import parallel


def test_batches_side_by_side_give_the_same_layer(tmp_path, monkeypatch):
    src, tgt = copy_samples(tmp_path)
    real_batches, real_apply = generate.expression_batches, generate.apply_fitted

    def one_shape_each(wanted, source, training_count, triangle_count, budget=None):
        budget = triangle_count * generate.BYTES_PER_EXPRESSION_TRIANGLE * (training_count + 1)
        return real_batches(wanted, source, training_count, triangle_count, budget)
    shares = []

    def apply_fitted(*args, **kwargs):
        shares.append((parallel.side_by_side(), parallel.thread_count()))
        return real_apply(*args, **kwargs)
    monkeypatch.setattr(generate, "expression_batches", one_shape_each)
    monkeypatch.setattr(generate, "apply_fitted", apply_fitted)
    runs = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("USDFACEKEY_THREADS", threads)
        shares.clear()
        messages = []
        result = generate.run(src, tgt, str(tmp_path / "out.usda"), progress=messages.append)
        batches = [m for m in messages if m.strip().startswith("batch ")]
        assert len(batches) == len(result.summary["generated"]) >= 3
        assert batches == sorted(batches, key=lambda m: int(m.split()[1].split("/")[0]))   # reported in order
        assert set(shares) == ({(1, 1)} if threads == "1" else {(2, 1)}) and len(shares) == len(batches)
        runs[threads] = result
    assert runs["1"].summary["guards"] == runs["2"].summary["guards"]
    assert runs["1"].summary["confidence"] == runs["2"].summary["confidence"]
    assert runs["1"].layer.ExportToString() == runs["2"].layer.ExportToString()
