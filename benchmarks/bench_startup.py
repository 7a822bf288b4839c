"""Start-up cost of the command line.

    python benchmarks/bench_startup.py [--runs 7]

Prints, as the minimum over ``--runs`` fresh interpreters (the least disturbed run; the
commands take turns, so a burst of load hits them alike):

- ``python -c pass``: the interpreter alone (the floor);
- ``usdfacekey --help``: goal under 0.3 s on an idle machine;
- ``import overhead of generate``: importing everything ``generate`` imports before it reads
  its inputs (its subcommand module and the job: pxr, numpy, scipy, the engine) minus the
  floor; goal under 0.5 s on an idle machine;
- what of that is not ours: ``pxr + numpy + scipy.sparse`` alone, and with the rest of scipy
  that every ``generate`` runs (``scipy.sparse.linalg``'s ``splu`` for the solve,
  ``scipy.sparse.csgraph`` for mesh components, ``scipy.spatial``'s ``cKDTree`` for the
  locality of every method), so that "ours" is the difference;
- the machine's load average (figures on a loaded machine are not the idle goal: compare
  ratios).

usdfacekey's modules are byte-compiled first, into a temporary ``PYTHONPYCACHEPREFIX``
(nothing is written in the repository), as an installed wheel is: with
``PYTHONDONTWRITEBYTECODE`` set (as on the project's build machine) an editable checkout
recompiles its ~80 modules from source at every start, which the last line measures.
"""

from __future__ import annotations

import argparse
import compileall
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GENERATE_IMPORTS = ("import usdfacekey.cli.generate, usdfacekey.jobs.generate, usdfacekey.usdio.validate, "
                    "usdfacekey.usdio.safety, usdfacekey.usdio.write")
PXR = "import pxr.Sdf, pxr.Usd, pxr.UsdGeom, pxr.UsdSkel"
THIRD_PARTY = f"{PXR}, numpy, scipy.sparse"
NEEDED = f"{THIRD_PARTY}, scipy.sparse.linalg, scipy.sparse.csgraph, scipy.spatial"


def _env(pycache: str | None):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if pycache is None:               # sources compiled at every start
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
    else:                             # byte-compiled once, read from the cache
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = pycache
    return env


def _run(argv, env) -> tuple:
    """(wall, CPU) seconds of one run of ``argv``: CPU (user + system, from ``wait4``) is what
    the start-up costs; on a loaded machine the wall time adds waiting for a core."""
    t = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{argv} exited {proc.returncode}")
    return wall, usage.ru_utime + usage.ru_stime


def timings(commands: dict, runs: int) -> dict:
    """Name -> (best wall, best CPU) seconds of ``(argv, env)``, the commands taking turns ``runs`` times."""
    best = {name: (float("inf"), float("inf")) for name in commands}
    for _ in range(runs):
        for name, (argv, env) in commands.items():
            wall, cpu = _run(argv, env)
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="usdfacekey-pycache-") as pycache:
        old = sys.pycache_prefix
        sys.pycache_prefix = pycache
        try:
            compileall.compile_dir(str(REPO / "usdfacekey"), quiet=1)
        finally:
            sys.pycache_prefix = old
        compiled, source = _env(pycache), _env(None)
        best = timings({
            "floor": ([py, "-c", "pass"], compiled),
            "help": ([py, "-m", "usdfacekey.cli.main", "--help"], compiled),
            "generate": ([py, "-c", GENERATE_IMPORTS], compiled),
            "third": ([py, "-c", THIRD_PARTY], compiled),
            "needed": ([py, "-c", NEEDED], compiled),
            "source": ([py, "-c", GENERATE_IMPORTS], source),
        }, args.runs)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average (1 min) {load:.2f} on {os.cpu_count()} cores; best of {args.runs} runs; "
          f"wall time (CPU time) in seconds")
    wall = {k: v[0] - best["floor"][0] for k, v in best.items()}
    cpu = {k: v[1] - best["floor"][1] for k, v in best.items()}

    def row(label, key, note=""):
        print(f"  {label:<44} {wall[key]:6.3f} ({cpu[key]:.3f}){note}")

    print(f"  {'python -c pass (the floor, not subtracted)':<44} {best['floor'][0]:6.3f} ({best['floor'][1]:.3f})")
    print("beyond the interpreter:")
    row("usdfacekey --help", "help", f"   {best['help'][0]:.3f} s in all (goal < 0.3 s idle)")
    row("generate's imports", "generate", "   goal < 0.5 s idle")
    row("  of which pxr + numpy + scipy.sparse", "third",
        f"   {wall['third'] / wall['generate']:.0%} ({cpu['third'] / cpu['generate']:.0%})")
    row("  + the scipy every generate runs", "needed",
        f"   {wall['needed'] / wall['generate']:.0%} ({cpu['needed'] / cpu['generate']:.0%}): "
        f"sparse.linalg, csgraph, spatial")
    print(f"  {'  usdfacekey and the rest':<44} {wall['generate'] - wall['needed']:6.3f} "
          f"({cpu['generate'] - cpu['needed']:.3f})")
    row("generate's imports, sources compiled", "source", "   (PYTHONDONTWRITEBYTECODE, editable checkout)")

if __name__ == "__main__":
    main()
