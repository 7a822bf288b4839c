"""The style fit on a coarse proxy of dense meshes (``engine/proxy.py``) against the coarse face.

    PYTHONPATH=. python benchmarks/bench_proxy.py [--levels 0,1,2] [--modes fine,proxy]

ICT -> ict_stylized (../shared/data; the 8 training shapes of tests/shared_data.py, the
other 45 held out), as shared (9,409 points) and subdivided once and twice
(``bench_memory.subdivide_quads``: 37k and 148k points; the artist's shapes are
interpolated the same way). At every level the plain transfer of all 53 shapes, then
``style.learn_style`` fitted on every point (``fine``) or on the proxy (``proxy``,
subdivided levels only), applied to the held-out shapes. Printed per run: the fit's time,
the proxy's size, the held-out error against the artist's shapes on the coarse face's own
points relative to plain transfer's, and, on the subdivided levels, how far each held-out
shape's styled result is from the coarse face's (|styled - coarse styled| over
|coarse styled - coarse transfer|, median and worst over the 45 shapes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests"))

from bench_memory import subdivided_style_pair  # noqa: E402
from shared_data import TRAINING, load_face  # noqa: E402

from usdfacekey.engine.proxy import build_proxy  # noqa: E402
from usdfacekey.engine.style import learn_style, vertex_laplacian, vertex_regions  # noqa: E402
from usdfacekey.engine.symmetry import find_symmetry  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--levels", default="0,1,2", help="subdivision levels (0 is always run, as the reference)")
    ap.add_argument("--modes", default="fine,proxy", help="fits on the subdivided levels: fine, proxy")
    args = ap.parse_args(argv)
    levels = sorted({0} | {int(x) for x in args.levels.split(",")})
    modes = args.modes.split(",")
    src, tgt = load_face("ict_source.usdc"), load_face("ict_stylized.usdc")
    train = [src.names.index(t) for t in TRAINING]
    held = [i for i in range(len(src.names)) if i not in train]
    n0 = len(src.points)
    reference = None
    for level in levels:
        target, triangles, triangle_regions, transfer, artist = subdivided_style_pair(src, tgt, level)
        n = len(target)
        groups = vertex_regions(triangles, triangle_regions, n)
        laplacian = vertex_laplacian(triangles, n)
        symmetry = find_symmetry(target, triangles)
        for mode in (["fine"] if level == 0 else modes):
            t = time.perf_counter()
            proxy = build_proxy(laplacian) if mode == "proxy" else None
            learned = learn_style(transfer[train], artist[train], laplacian, groups, symmetry, proxy=proxy)
            seconds = time.perf_counter() - t
            styled = learned.apply(transfer[held])[:, :n0]
            base, truth = transfer[held][:, :n0], artist[held][:, :n0]
            row = {"points": n, "mode": mode, "fit_seconds": round(seconds, 2),
                   "proxy_nodes": None if proxy is None else proxy.node_count,
                   "proxy_radius": None if proxy is None else proxy.radius,
                   "error_vs_transfer": round(float(np.linalg.norm(styled - truth) / np.linalg.norm(base - truth)), 4),
                   "models": learned.choice.tolist()}
            if reference is None:
                reference = (styled, base)
            else:
                change = np.linalg.norm(reference[0] - reference[1], axis=(1, 2))
                relative = np.linalg.norm(styled - reference[0], axis=(1, 2)) / np.maximum(change, 1e-12)
                row["vs_coarse_median"] = round(float(np.median(relative)), 3)
                row["vs_coarse_worst"] = round(float(relative.max()), 3)
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
