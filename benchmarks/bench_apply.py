"""CPU time of the per-batch mapped pipeline (``method.apply_fitted``), stage by stage, on a big job.

    PYTHONPATH=. USDFACEKEY_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_apply.py --assets DIR \\
        [--repeats 3] [--batches N]

``DIR`` holds ``source.usdc`` and ``target.usdc`` of a job with several batches, e.g. the
~148k-point pair ``bench_memory.py --keep DIR`` builds (12 batches of 4 shapes). The job is
read, related and fitted once, in this process (the batches are only recorded on the way);
then every batch's ``apply_fitted`` runs ``--repeats`` times and the script prints, per stage
of ``apply_method`` and for the whole batch, the median over runs and batches of the process
CPU time (single-threaded, so that CPU time is the stage's own work and other jobs on a
shared machine disturb it less than wall time), and the load average.

The locality's support is computed once per batch and reused by the repeats
(``Problem.locality_cache``), as in the job; the first run of each batch counts it.

Result (CHOLMOD, the 148k pair, 3 batches of 4 shapes, medians of 3 repeats, load ~2.5-3):
``apply_method`` 3.08 -> 2.68 s per batch from main's buffers to the in-place blend, the
guard's re-check of the triangles a step moves and the job-wide mesh figures
(``apply_guards`` 0.60 -> 0.21 s, ``apply_confidence`` 0.14 -> 0.08 s, ``with_expressions``
0.17 -> 0.12 s, ``apply_mappings`` 1.59 -> 1.48 s); the 148k layer byte-identical.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import types
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import usdfacekey.engine.method as method  # noqa: E402
import usdfacekey.jobs.generate as generate  # noqa: E402

STAGES = ("plain_transfer", "_localized", "apply_mappings", "apply_confidence", "apply_guards", "_held")


def _timed(owner, name, timers):
    function = getattr(owner, name)

    def wrapper(*args, **kwargs):
        start = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            timers[name] = timers.get(name, 0.0) + time.process_time() - start
    setattr(owner, name, wrapper)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", required=True, help="folder with source.usdc and target.usdc")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batches", type=int, default=0, help="time only the first N batches (0: all)")
    args = parser.parse_args()
    source, target = (os.path.join(args.assets, f"{side}.usdc") for side in ("source", "target"))
    calls, real = [], generate.apply_fitted

    def record(fitted, *rest, **kwargs):
        calls.append((fitted, rest, kwargs))
        names = list(rest[5])
        return types.SimpleNamespace(names=names, offsets=np.zeros((len(names),) + rest[0].shape), guards={})
    generate.apply_fitted = record
    start = time.perf_counter()
    generate.run(source, target, None, cache=False)
    generate.apply_fitted = real
    print(f"read, related, fitted in {time.perf_counter() - start:.1f} s; {len(calls)} batches")
    if not calls:
        print("the job has a single batch: nothing is applied batch by batch")
        return 1
    calls = calls[:args.batches] if args.batches > 0 else calls
    timers = {}
    for name in STAGES:
        _timed(method, name, timers)
    _timed(method.FittedStyle, "applied", timers)
    _timed(method.FittedMappings, "with_expressions", timers)
    figures = {}
    for _ in range(args.repeats):
        for fitted, rest, kwargs in calls:
            timers.clear()
            start = time.process_time()
            real(fitted, *rest, **kwargs)
            timers["batch"] = time.process_time() - start
            for name, value in timers.items():
                figures.setdefault(name, []).append(value)
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    print(f"median CPU seconds per batch over {args.repeats} x {len(calls)} runs (load {load}):")
    for name, values in figures.items():
        print(f"  {name:18s} {np.median(values):6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
