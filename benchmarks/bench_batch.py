"""``usdfacekey batch`` (local executor) against separate ``usdfacekey generate`` runs (issue 13: >= 2x).

    PYTHONPATH=. python benchmarks/bench_batch.py [--targets 20] [--method mapped] [--keep DIR]

Builds, in a temporary folder, a cast of ``--targets`` characters: the sample
target and smoothly warped copies of it (``tests/batch_assets.py``: a
different face of the same topology, the artist's training shapes kept),
with the sample source. Then, on the same machine in the same run:

1. ``usdfacekey batch MANIFEST -o OUT_BATCH`` (local executor, default workers);
2. one ``usdfacekey generate SOURCE TARGET -o OUT_SINGLE/<name>.usda`` process
   per target, one after the other (what a script looping over a cast does).

It prints both wall times, the per-target means and the ratio, and checks
that the two sets of outputs are byte-identical.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO / "tests"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", type=int, default=20)
    ap.add_argument("--method", default="mapped", choices=["mapped", "transfer"])
    ap.add_argument("--jobs", type=int, help="batch --jobs (default: the batch's own choice)")
    ap.add_argument("--keep", help="build in this folder and keep it")
    args = ap.parse_args(argv)
    from batch_assets import sample_cast, write_manifest
    folder = Path(args.keep or tempfile.mkdtemp(prefix="usdfacekey-bench-batch-"))
    source, targets = sample_cast(folder / "cast", args.targets)
    manifest = write_manifest(folder / "cast" / "manifest.toml", source, targets, defaults={"method": args.method})
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "usdfacekey.cli.main"]

    out_batch = folder / "out_batch"
    t = time.perf_counter()
    proc = subprocess.run(cmd + ["batch", str(manifest), "-o", str(out_batch), "--force", "--no-cache"]
                          + (["--jobs", str(args.jobs)] if args.jobs else []), env=env, capture_output=True, text=True)
    batch_wall = time.perf_counter() - t
    if proc.returncode != 0:
        print(proc.stdout, proc.stderr, file=sys.stderr)
        raise SystemExit(f"batch failed with exit code {proc.returncode}")

    out_single = folder / "out_single"
    out_single.mkdir(exist_ok=True)
    t = time.perf_counter()
    for target in targets:
        out = out_single / f"{target.stem}.usda"
        if out.exists():
            out.unlink()
        proc = subprocess.run(cmd + ["generate", str(source), str(target), "-o", str(out), "--method", args.method,
                                     "--no-cache"], env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            raise SystemExit(f"generate failed with exit code {proc.returncode}")
    single_wall = time.perf_counter() - t

    identical = all((out_batch / f"{t.stem}.usda").read_bytes() == (out_single / f"{t.stem}.usda").read_bytes()
                    for t in targets)
    report = json.loads((out_batch / "report.json").read_text())
    result = {"targets": len(targets), "method": args.method, "cores": os.cpu_count(),
              "batch_seconds": round(batch_wall, 1), "separate_seconds": round(single_wall, 1),
              "batch_per_target": round(batch_wall / len(targets), 2),
              "separate_per_target": round(single_wall / len(targets), 2),
              "speedup": round(single_wall / batch_wall, 2), "goal": 2.0,
              "outputs_identical": identical, "batch_ok": report["counts"]["ok"]}
    print(json.dumps(result, indent=2))
    if not args.keep:
        import shutil
        shutil.rmtree(folder, ignore_errors=True)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
