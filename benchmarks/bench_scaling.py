"""How the engine scales with the mesh: plain transfer and the published method at 1x, 4x, 16x points.

    PYTHONPATH=. python benchmarks/bench_scaling.py [--rounds 2] [--repeat 1]

The ICT face of ../shared/data (9409 points, 9230 quads) is subdivided 0, 1
and 2 times (``bench_memory.subdivide_quads``: 37k and 148k points); the
target is the smoothly warped neutral (``bench_memory.warp``), its 8
training samples the source's shapes through the warp's Jacobian. Both
jobs run in the engine (no USD), all 53 shapes, factorization included:
``MethodOptions.transfer()`` (plain transfer with flip repair, the
``--method transfer`` job) and ``MethodOptions.paper()`` (the published
blend without its locality mask). For each size it prints the time, the ratio to the 1x time and the ratio that n log n
growth predicts; ``within_n_log_n`` is true when every measured ratio is at
most the predicted one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_memory import TRAINING, read_regions, read_source, subdivide_quads, warp  # noqa: E402

from usdfacekey.engine.mesh import TriangleMesh  # noqa: E402
from usdfacekey.engine.method import generate_shapes  # noqa: E402
from usdfacekey.engine.options import MethodOptions  # noqa: E402
from usdfacekey.engine.spd import solver_backend  # noqa: E402


def job(points, quads, names, offsets, region_names, face_regions):
    """Engine arguments for one size: (target, triangles, source, offsets, names, training, regions)."""
    mesh = TriangleMesh.from_polygons(points, np.full(len(quads), 4), quads.ravel())
    tpoints, jac = warp(points)
    training = {t: np.einsum("nij,nj->ni", jac, offsets[names.index(t)]) for t in TRAINING}
    regions = np.asarray(face_regions)[mesh.triangle_face]
    return tpoints, mesh.triangles, points, np.stack(offsets), names, training, regions, list(region_names)


def timed(repeat, fn):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="subdivision rounds (2: up to 148k points)")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    points, quads, names, offsets, _ = read_source()
    region_names, face_regions = read_regions()
    rows = []
    for level in range(args.rounds + 1):
        if level:
            points, quads, offsets = subdivide_quads(points, quads, offsets)
            face_regions = np.tile(face_regions, 4)
        tp, tris, sp_, off, nm, training, regions, rnames = job(points, quads, names, offsets, region_names,
                                                                 face_regions)
        row = {"points": len(points), "triangles": len(tris)}
        for label, options in (("transfer", MethodOptions.transfer()), ("published", MethodOptions.paper())):
            row[label] = round(timed(args.repeat, lambda: generate_shapes(tp, tris, sp_, tris, off, nm, training,
                                                                        regions, rnames, options=options)), 2)
        rows.append(row)
        print(json.dumps(row), flush=True)
    n0 = rows[0]["points"]
    ok = True
    for row in rows:
        n = row["points"]
        row["n_log_n_ratio"] = round(n * np.log(n) / (n0 * np.log(n0)), 2)
        for label in ("transfer", "published"):
            row[f"{label}_ratio"] = round(row[label] / rows[0][label], 2)
            ok &= row[f"{label}_ratio"] <= row["n_log_n_ratio"]
    print(json.dumps({"solver": solver_backend(), "sizes": rows, "within_n_log_n": bool(ok)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
