#!/usr/bin/env python
"""Size and time to interactive of the review page on the ICT face (needs ../shared/data, Chromium).

``python benchmarks/bench_viewer.py [--folder DIR] [--runs N]`` runs, in a temporary folder
(or DIR, reusing layers already there):

    usdfacekey generate ict_source.usdc ict_stylized_train.usdc -o ict_keys.usda
    usdfacekey generate ict_source.usdc ict_stylized_train.usdc -o ict_plain.usda --method transfer
    usdfacekey generate ict_source.usdc ict_stylized_train.usdc -o ict_one.usda --region-primvar none
    usdfacekey view ict_keys.usda --compare ict_plain.usda --compare ict_one.usda \\
        [--truth ict_stylized.usdc] -o review.html

(9409 points, 53 shapes, two compare layers: plain transfer and the mapped method with
the whole face as one region, so that no generated shape is shared between the layers;
the source from the provenance), then opens
the page N times in headless Chromium (SwiftShader WebGL2) and reads the page's own
``data-review-ready-ms`` (milliseconds from navigation start to the first frame drawn
and the page interactive). Prints a table, then ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests" / "review"))

from usdfacekey.cli.main import main as cli  # noqa: E402

DATA = (HERE.parent / ".." / "shared" / "data").resolve()


def ready_ms(page, fragment, runs):
    from chromium import dump_dom, html_attributes
    times = []
    for _ in range(runs):
        attrs = html_attributes(dump_dom(page, fragment))
        if attrs.get("data-review-ready") != "1" or attrs.get("data-review-errors") != "0":
            raise SystemExit(f"page not ready or with errors: {attrs}")
        times.append(int(attrs["data-review-ready-ms"]))
    return times


def run(folder, runs):
    folder = Path(folder)
    keys, plain, one = folder / "ict_keys.usda", folder / "ict_plain.usda", folder / "ict_one.usda"
    src, train, truth = DATA / "ict_source.usdc", DATA / "ict_stylized_train.usdc", DATA / "ict_stylized.usdc"
    for out, extra in ((keys, []), (plain, ["--method", "transfer"]), (one, ["--region-primvar", "none"])):
        if not out.exists():
            assert cli(["generate", str(src), str(train), "-o", str(out), *extra]) == 0
    rows = []
    for name, extra in (("2 compare layers + source", []),
                        ("2 compare layers + truth + source", ["--truth", str(truth)])):
        page = folder / f"review{len(rows)}.html"
        t = time.perf_counter()
        assert cli(["view", str(keys), "--compare", str(plain), "--compare", str(one),
                    "-o", str(page), *extra]) == 0
        build = time.perf_counter() - t
        times = ready_ms(page, "shape=jawOpen&w=1", runs)
        rows.append({"case": name, "html_mb": round(page.stat().st_size / 1e6, 2),
                     "build_s": round(build, 2), "ready_ms_median": statistics.median(times),
                     "ready_ms_max": max(times), "runs": runs})
    print(f"{'case':<36} {'HTML MB':>8} {'build s':>8} {'ready ms (median / max)':>24}")
    for r in rows:
        print(f"{r['case']:<36} {r['html_mb']:>8} {r['build_s']:>8} "
              f"{r['ready_ms_median']:>12} / {r['ready_ms_max']}")
    print(json.dumps({"viewer": rows, "chromium": subprocess.run(
        ["chromium", "--version"], capture_output=True, text=True).stdout.strip()}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folder", help="work folder (default: a temporary one)")
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        raise SystemExit(f"{DATA} is missing")
    if args.folder:
        Path(args.folder).mkdir(parents=True, exist_ok=True)
        run(args.folder, args.runs)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            run(tmp, args.runs)


if __name__ == "__main__":
    main()
