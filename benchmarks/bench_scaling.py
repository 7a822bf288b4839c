"""How the engine scales with the mesh: plain transfer and the published method at 1x, 4x, 16x points.

    PYTHONPATH=. python benchmarks/bench_scaling.py [--rounds 2] [--repeat 3]

The ICT face of ../shared/data (9409 points, 9230 quads) is subdivided 0, 1
and 2 times (``bench_memory.subdivide_quads``: 37k and 148k points); the
target is the smoothly warped neutral (``bench_memory.warp``), its 8
training samples the source's shapes through the warp's Jacobian. Both
jobs run in the engine (no USD), all 53 shapes, factorization included:
``MethodOptions.transfer()`` (plain transfer with flip repair, the
``--method transfer`` job) and ``MethodOptions.published()`` (the published
blend with the locality rule, what users run as the published method; the
unmasked ``paper()`` is a reference only). Each job runs ``--repeat`` times per
size, alternating, and the median is kept (a single 9k run ranged 0.89-1.52 s
on the shared machine). For each size it prints the median time, the ratio
to the 1x median and the ratio that n log n growth predicts;
``within_n_log_n`` is true when every measured ratio is at most the predicted
one. Report the load (``uptime``) with the figures.

Each size also times ``linear_pass``: the gradients of all 53 shapes into a
kept buffer, work exactly linear in the points. Its ratio (``linear_pass_ratio``,
and per point) is what the machine's memory hierarchy alone does between the
sizes; it is printed beside the jobs' ratios, not folded into the goal's.

What grows faster than n log n, profiled in process (cProfile, transfer job,
9k -> 148k points): the flip repair (0.16 -> 9.4 s, 58x) because the finer
subdivided meshes fold more (2 shapes repaired in 3 rounds at 9k, 10 shapes in
4 rounds at 148k: the per-point work is about linear, there is more of it),
and memory-bound passes over (53, n, 3) arrays that fit the cache at 9k and
not at 148k (the transfer's right-hand sides, one sparse matvec per column,
now a few columns per product; ``np.linalg.norm(axis=-1)`` in the locality
step, now ``mesh.vector_lengths``; ``any()`` over the short axes of
``method._folds_more``), all changed with bit-identical results; the
same-mesh flip repair now checks the source's own folds only for the shapes
that fold.

Also at 148k only: arrays above glibc's mmap threshold (32 MB) are mapped anew
at every allocation, and the kernel zeroes them (with transparent huge pages
on "madvise", compacts memory for them) on first touch: filling a fresh
212 MB array took 0.08-1.5 s on the shared 2-core machine, refilling it
0.03-0.06 s. The transfer job now keeps its buffers (one right-hand-side
scratch and one gradient buffer per ``plain_transfer``, the repair's targets
changed in place and put back, the locality in place a few shapes at a time):
its kernel (sys) time single-threaded went 6.8-9.1 -> 3.7-4.1 s. Its solves go
by groups of 8 expressions prepared on the worker (gradients, anchors,
right-hand sides) while the calling thread solves and fold-checks the last.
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

from usdfacekey.engine.gradients import gradient_components, inverse_frames  # noqa: E402
from usdfacekey.engine.mesh import TriangleMesh, degenerate_triangles  # noqa: E402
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


def linear_pass(points, triangles, offsets, repeat):
    """Median seconds of one pass whose work is exactly linear in the mesh: the gradients of every
    shape (``gradient_components``, the jobs' own kernel) into a kept buffer (no fresh pages).

    Its ratio between sizes is what the machine's memory hierarchy alone does to a linear pass:
    at 9k points a shape's rows fit a core's 2 MB L2 cache, at 37k and 148k they do not.
    """
    inverse = inverse_frames(points, triangles, degenerate_triangles(points, triangles))
    deformed = points + offsets
    buffer = np.empty((len(offsets), 3, 3, len(triangles)))
    return float(np.median([seconds(lambda: gradient_components(inverse, deformed, triangles, out=buffer))
                            for _ in range(repeat)]))


def seconds(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="subdivision rounds (2: up to 148k points)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each job per size (the median is kept)")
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
        jobs = (("transfer", MethodOptions.transfer()), ("published", MethodOptions.published()))
        runs = {label: [] for label, _ in jobs}
        for _ in range(args.repeat):          # alternating, so that a burst of load hits both jobs
            for label, options in jobs:
                runs[label].append(seconds(lambda: generate_shapes(tp, tris, sp_, tris, off, nm, training, regions,
                                                                   rnames, options=options)))
        for label, _ in jobs:
            row[label] = round(float(np.median(runs[label])), 2)
            row[f"{label}_runs"] = [round(t, 2) for t in runs[label]]
        row["linear_pass"] = round(linear_pass(sp_, tris, off, args.repeat), 3)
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
        # Not the goal's measure: how much of each ratio the memory hierarchy explains.
        row["linear_pass_ratio"] = round(row["linear_pass"] / rows[0]["linear_pass"], 2)
        row["linear_pass_ratio_per_point"] = round(row["linear_pass_ratio"] * n0 / n, 2)
    print(json.dumps({"solver": solver_backend(), "sizes": rows, "within_n_log_n": bool(ok)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
