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

Every run builds its batch's problem afresh (``make_problem``), so every stage, the
locality's support included, is timed as the job runs it.

Result (CHOLMOD, the 148k pair, ``--batches 3 --repeats 3``, this code then main's, load
~4.1-4.2): ``batch`` (the whole ``apply_fitted``) 4.66 -> 3.80 s; ``apply_guards`` 0.76 -> 0.25 s
(the source's folds only looked for when they would be accepted, the clearing steps re-checking
only the triangles they move), ``apply_confidence`` 0.15 -> 0.09 s and ``with_expressions``
0.18 -> 0.13 s (region memberships once per job), ``_localized`` 0.43 -> 0.31 s (the support's
KD-tree unbalanced), ``apply_mappings`` level (1.75 / 1.78 s: the blend's reused buffers and
in-place product save allocations, no measurable time); an earlier pair at load ~4.5-4.9 gave
the same picture. The 148k layer is byte-identical.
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


def recorded_batches(assets: str) -> tuple:
    """Read, relate and fit the job of ``assets`` (a folder with ``source.usdc`` and ``target.usdc``)
    in this process, recording each batch's ``apply_fitted`` arguments instead of running it
    (the job gets zero offsets back): ``([(fitted, args, kwargs), ...] in the order the job asked
    for them, seconds taken)``."""
    source, target = (os.path.join(assets, f"{side}.usdc") for side in ("source", "target"))
    calls, real = [], generate.apply_fitted

    def record(fitted, *rest, **kwargs):
        calls.append((fitted, rest, kwargs))
        names = list(rest[5])
        return types.SimpleNamespace(names=names, offsets=np.zeros((len(names),) + rest[0].shape), guards={})
    generate.apply_fitted = record
    start = time.perf_counter()
    try:
        generate.run(source, target, None, cache=False)
    finally:
        generate.apply_fitted = real
    return calls, time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", required=True, help="folder with source.usdc and target.usdc")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batches", type=int, default=0, help="time only the first N batches (0: all)")
    args = parser.parse_args()
    calls, seconds = recorded_batches(args.assets)
    real = generate.apply_fitted
    print(f"read, related, fitted in {seconds:.1f} s; {len(calls)} batches")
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
