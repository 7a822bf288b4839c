"""The fitted job's batches run side by side (``parallel.map_ahead``), each single-threaded inside:
the layer is the same, bit for bit, whatever the thread count."""

from __future__ import annotations

import os
import threading
from pathlib import Path

from forked_scenarios import run_in_fresh_process
from usd_helpers import copy_samples

import usdfacekey.engine.method as method
import usdfacekey.jobs.generate as generate
from usdfacekey.engine import parallel


def test_batches_side_by_side_give_the_same_layer(tmp_path, monkeypatch):
    """Also with the first batches' plain transfers made beside the fit (``FittedBatches``)."""
    src, tgt = copy_samples(tmp_path)
    real_batches, real_apply = generate.expression_batches, generate.apply_fitted
    real_transfer, real_fit = generate.transfer_batch, method._fit_models
    beside, one_made = [], threading.Event()

    def transfer_batch(*args, **kwargs):
        made = real_transfer(*args, **kwargs)
        beside.append(threading.current_thread().name)
        one_made.set()
        return made

    def fit_models(*args, **kwargs):      # the sample's fit is quick: one transfer is made beside it first
        if parallel.thread_count() > 1:
            assert one_made.wait(60)
        return real_fit(*args, **kwargs)
    monkeypatch.setattr(generate, "transfer_batch", transfer_batch)
    monkeypatch.setattr(method, "_fit_models", fit_models)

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
        beside.clear()
        messages = []
        result = generate.run(src, tgt, str(tmp_path / "out.usda"), progress=messages.append)
        batches = [m for m in messages if m.strip().startswith("batch ")]
        assert len(batches) == len(result.summary["generated"]) >= 3
        assert batches == sorted(batches, key=lambda m: int(m.split()[1].split("/")[0]))   # reported in order
        assert set(shares) == ({(1, 1)} if threads == "1" else {(2, 1)}) and len(shares) == len(batches)
        assert (beside == []) if threads == "1" else ("usdfacekey-beside" in beside)
        runs[threads] = result
    assert runs["1"].summary["guards"] == runs["2"].summary["guards"]
    assert runs["1"].summary["confidence"] == runs["2"].summary["confidence"]
    assert runs["1"].layer.ExportToString() == runs["2"].layer.ExportToString()


def test_forked_batches_give_the_same_layer(tmp_path):
    """From the command line with ``USDFACEKEY_PROCESSES=1`` (``parallel.forked_pieces``) some batches
    run in a forked worker: the layer, guards and confidence are those of the batches on threads."""
    run_in_fresh_process("jobs/test_batches_side_by_side", "forked_batches", str(tmp_path),
                         USDFACEKEY_THREADS="2", USDFACEKEY_PROCESSES="1")


def forked_batches(folder):
    tmp_path = Path(folder)
    src, tgt = copy_samples(tmp_path)
    real_batches, real_apply = generate.expression_batches, generate.apply_fitted
    where = tmp_path / "pids.txt"

    def one_shape_each(wanted, source, training_count, triangle_count, budget=None):
        budget = triangle_count * generate.BYTES_PER_EXPRESSION_TRIANGLE * (training_count + 1)
        return real_batches(wanted, source, training_count, triangle_count, budget)

    def apply_fitted(*args, **kwargs):
        with open(where, "a") as f:     # the worker's memory is not this process's: a file
            f.write(f"{os.getpid()}\n")
        return real_apply(*args, **kwargs)
    generate.expression_batches, generate.apply_fitted = one_shape_each, apply_fitted
    on_threads = generate.run(src, tgt, str(tmp_path / "out.usda"))
    where.unlink()
    with parallel.forked_pieces():
        forked = generate.run(src, tgt, str(tmp_path / "out.usda"))
    pids = where.read_text().split()
    assert len(pids) == len(forked.summary["generated"]) >= 3
    assert str(os.getpid()) in pids and len(set(pids)) == 2        # here and in one worker
    assert forked.summary["guards"] == on_threads.summary["guards"]
    assert forked.summary["confidence"] == on_threads.summary["confidence"]
    assert forked.layer.ExportToString() == on_threads.layer.ExportToString()
