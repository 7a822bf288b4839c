"""Wall time and memory of a big job's batches one at a time against two side by side.

    PYTHONPATH=. python benchmarks/bench_batches_side_by_side.py --assets DIR [--batches 4] [--rounds 2]

``DIR`` holds ``source.usdc`` and ``target.usdc`` of a job with several batches, e.g. the
~148k-point pair ``bench_memory.py --keep DIR`` builds (12 batches of 4 shapes). The job is
read, related and fitted once in this process (the batches are only recorded on the way);
then the first ``--batches`` batches' ``apply_fitted`` run ``--rounds`` times each way,
alternating: "one" as the job ran them before (one batch at a time, its inner steps on the
threads), "ahead" as ``jobs.generate`` runs them now (``parallel.map_ahead``: two batches at
once, each single-threaded inside with half the gradient-chunk budget). Printed per run: the
wall time per batch, the cores used (process CPU over wall), the resident-size peak above the
start (sampled every 5 ms), the load average and the SHA-1 of every batch's offsets, which must
agree between the two ways. On Linux also, per batch and on the thread that ran it, its CPU
time, the time it waited for a core (the load of other jobs) and the time it was blocked (the
GIL, the other threads): on a quiet machine a batch takes about its CPU plus blocked time.

Result (CHOLMOD, the 148k pair, ``--batches 4``, 2 cores shared with other jobs): at load
~2.4-2.6 3.54 s per batch side by side (1.74 cores) against 6.04 s one at a time (1.08 cores),
1.7x; at load ~5 the two ways are level (8.45 / 8.60 s: no core is free). Side by side a batch
is 5.1 s of CPU and 0.6-1.1 s blocked, against 3.8 s per batch one at a time on a quiet machine.
Peak above the start +560-600 MiB either way.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench_apply import recorded_batches  # noqa: E402

import usdfacekey.jobs.generate as generate  # noqa: E402
from usdfacekey.engine import parallel  # noqa: E402
from usdfacekey.engine.memory import release_freed_memory  # noqa: E402


def _resident() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _thread_times() -> tuple:
    """(CPU s, waiting for a core s) of the calling thread (Linux), else zeros."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            cpu, wait, _ = f.read().split()
        return int(cpu) / 1e9, int(wait) / 1e9
    except OSError:
        return 0.0, 0.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", required=True, help="folder with source.usdc and target.usdc")
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    peak, running = [0], [True]

    def sample():
        while running[0]:
            peak[0] = max(peak[0], _resident())
            time.sleep(0.005)
    threading.Thread(target=sample, daemon=True).start()
    calls, seconds = recorded_batches(args.assets)
    real = generate.apply_fitted
    print(f"read, related, fitted in {seconds:.1f} s; {len(calls)} batches; "
          f"{parallel.thread_count()} threads")
    if len(calls) < 2:
        print("the job has a single batch: nothing runs side by side")
        return 1
    # Recorded in the order they finished (the job runs them side by side): a fixed order, by their names.
    calls.sort(key=lambda call: list(call[1][5]))
    calls = calls[:args.batches]
    per_batch = []

    def one(call):
        fitted, rest, kwargs = call
        begun, (cpu, wait) = time.perf_counter(), _thread_times()
        result = real(fitted, *rest, **kwargs)
        cpu_end, wait_end = _thread_times()
        per_batch.append((time.perf_counter() - begun, cpu_end - cpu, wait_end - wait))
        return result
    hashes = {}
    for _ in range(args.rounds):
        for way in ("one", "ahead"):
            release_freed_memory()
            base = _resident()
            peak[0], per_batch[:] = base, []
            start, cpu = time.perf_counter(), time.process_time()
            results = parallel.map_ahead(one, calls, at_most=2) if way == "ahead" else (one(c) for c in calls)
            digests = []
            for _ in calls:
                result = next(results)
                digests.append(hashlib.sha1(np.ascontiguousarray(result.offsets).tobytes()).hexdigest()[:12])
                del result
                release_freed_memory()
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
            hashes.setdefault(way, digests)
            figures = np.array(per_batch)
            blocked = figures[:, 0] - figures[:, 1] - figures[:, 2]
            print(f"{way:5s}: {wall / len(calls):5.2f} s per batch, {cpu / wall:4.2f} cores, peak "
                  f"+{(peak[0] - base) / 2**20:.0f} MiB, load {os.getloadavg()[0]:.2f}; a batch's thread: CPU "
                  f"{figures[:, 1].mean():.2f} s, waiting for a core {figures[:, 2].mean():.2f} s, blocked "
                  f"{blocked.mean():.2f} s")
            print("       offsets", " ".join(digests))
    running[0] = False
    same = len(set(map(tuple, hashes.values()))) == 1
    print("the same offsets both ways" if same else "THE OFFSETS DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
