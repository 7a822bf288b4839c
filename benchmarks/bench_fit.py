"""Wall and CPU time of the training fit (``method.fit_training``), stage by stage, on a big job.

    PYTHONPATH=. [USDFACEKEY_THREADS=1 OPENBLAS_NUM_THREADS=1] python benchmarks/bench_fit.py --assets DIR \\
        [--repeats 3]

``DIR`` holds ``source.usdc`` and ``target.usdc``, e.g. the ~148k-point pair ``bench_memory.py
--keep DIR`` builds. The job is read and related in this process up to its fit, whose inputs are
kept (nothing is generated); then ``fit_training`` runs ``--repeats`` times with one solver
(factored once, as in the job) and the script prints, per run, the fit's wall and process CPU
time and each stage's (stages nest: ``learn_style`` is part of ``fit_style``), the median wall
and CPU over the runs, the process's peak RSS, the load average, and a fingerprint (SHA-1) of
the fitted arrays: two trees whose fingerprints agree fitted the same bits.

One thread (``USDFACEKEY_THREADS=1``) gives each stage's own work (CPU time, which other jobs
on a shared machine disturb less than wall time); the default thread count gives the wall time
the job sees.

Result (CHOLMOD, the 148k pair, ``--repeats 3``): see README.md ("The training fit on both
cores").
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import usdfacekey.engine.method as method  # noqa: E402
import usdfacekey.jobs.generate as generate  # noqa: E402
from usdfacekey.engine import spd  # noqa: E402

STAGES = ("plain_transfer", "_mobility", "_localized", "fit_style", "learn_style", "fit_mappings",
          "_blend_shrinkage")


class _Captured(Exception):
    pass


def _timed(name, wall, cpu):
    function = getattr(method, name)

    def wrapper(*args, **kwargs):
        start, start_cpu = time.perf_counter(), time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            wall[name] = wall.get(name, 0.0) + time.perf_counter() - start
            cpu[name] = cpu.get(name, 0.0) + time.process_time() - start_cpu
    setattr(method, name, wrapper)


def fingerprint(fitted) -> str:
    """SHA-1 of the fit's arrays and learned values (the first 16 hex digits)."""
    digest = hashlib.sha1()
    style, mappings = fitted.style, fitted.mappings
    arrays = [fitted.transfer]
    if style is not None:
        arrays += [style.base, style.loo_base, style.consistent]
        arrays += list(style.blend_gain or ())
        digest.update(repr(style.info).encode())
    if mappings is not None:
        polar = mappings.polar
        arrays += [polar.rotation_axes, polar.rotation_angles, polar.log_stretches, polar.valid, mappings.inverse,
                   mappings.soft]
    if fitted.shrinkage is not None:
        arrays.append(fitted.shrinkage[0])
        digest.update(repr(fitted.shrinkage[1]).encode())
    if fitted.free is not None:
        arrays += [getattr(fitted.free, name) for name in ("pin", "reach", "hold", "hold_reach")]
    for array in arrays:
        if array is not None:
            digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", required=True, help="folder with source.usdc and target.usdc")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    source, target = (os.path.join(args.assets, f"{side}.usdc") for side in ("source", "target"))
    captured = {}
    real = generate.fit_training

    def capture(*positional, **keywords):
        captured["call"] = (positional, keywords)
        raise _Captured
    generate.fit_training = capture
    try:
        generate.run(source, target, None, cache=False)
    except _Captured:
        pass
    finally:
        generate.fit_training = real
    if "call" not in captured:
        print("the job fitted nothing (no training shapes, or one batch)")
        return 1
    positional, keywords = captured["call"]
    print(f"solver backend {spd.solver_backend()}, threads {os.environ.get('USDFACEKEY_THREADS', 'default')}")
    wall, cpu = {}, {}
    for name in STAGES:
        _timed(name, wall, cpu)
    totals, prints = [], set()
    for run in range(args.repeats):
        wall.clear()
        cpu.clear()
        start, start_cpu = time.perf_counter(), time.process_time()
        fitted = method.fit_training(*positional, **keywords)
        totals.append((time.perf_counter() - start, time.process_time() - start_cpu))
        prints.add(fingerprint(fitted))
        del fitted
        stages = "  ".join(f"{name} {wall[name]:.2f}/{cpu[name]:.2f}" for name in STAGES if name in wall)
        print(f"run {run}: fit_training {totals[-1][0]:.2f} s wall, {totals[-1][1]:.2f} s CPU; "
              f"stages (wall/CPU s): {stages}", flush=True)
    walls, cpus = sorted(t[0] for t in totals), sorted(t[1] for t in totals)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    print(f"median fit_training {walls[len(walls) // 2]:.2f} s wall, {cpus[len(cpus) // 2]:.2f} s CPU; "
          f"peak RSS {peak:.3f} GiB; load {os.getloadavg()[0]:.2f}; fingerprint {', '.join(sorted(prints))}")
    return 0 if len(prints) == 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
