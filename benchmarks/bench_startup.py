"""Start-up cost of the command line (issue 16).

    python benchmarks/bench_startup.py [--runs 7]

Prints, as the minimum over ``--runs`` fresh interpreters (the least disturbed run):

- ``python -c pass``: the interpreter alone (the floor);
- ``usdfacekey --help``: goal under 0.3 s on an idle machine;
- ``import overhead of generate``: importing everything ``generate`` imports (its
  subcommand module and the job: pxr, numpy, scipy.sparse, the engine) minus the
  floor; goal under 0.5 s on an idle machine;
- each against the floor as a ratio, and the machine's load average (figures on a
  loaded machine are not the idle goal: compare ratios).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GENERATE_IMPORTS = ("import usdfacekey.cli.generate, usdfacekey.jobs.generate, usdfacekey.usdio.validate, "
                    "usdfacekey.usdio.safety, usdfacekey.usdio.write")


def wall(argv, runs):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        best = min(best, time.perf_counter() - t)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    py = sys.executable
    floor = wall([py, "-c", "pass"], args.runs)
    helptime = wall([py, "-m", "usdfacekey.cli.main", "--help"], args.runs)
    imports = wall([py, "-c", GENERATE_IMPORTS], args.runs)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average (1 min)          {load:.2f} on {os.cpu_count()} cores")
    print(f"python -c pass                {floor:.3f} s")
    print(f"usdfacekey --help             {helptime:.3f} s  ({helptime / floor:.1f}x the interpreter; "
          f"goal < 0.3 s idle)")
    print(f"generate's imports            {imports - floor:.3f} s  beyond the interpreter "
          f"({imports / floor:.1f}x; goal < 0.5 s idle)")


if __name__ == "__main__":
    main()
