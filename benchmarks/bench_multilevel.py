"""The style fit's field solves with and without the two-level preconditioner (``engine.multilevel``).

    PYTHONPATH=. python benchmarks/bench_multilevel.py [--rounds 0 1 2] [--radius 6]

Builds the meshes of ``bench_memory.py`` (``../shared/data/ict_source.usdc``
subdivided ``rounds`` times: 9,409, 37,280 and 148,402 points), takes its 8
training shapes' offsets as the "transfer" and their warped copies plus a
smooth per-region gain as the "artist" offsets, and runs the default style
stage (``style.learn_style``: 4 candidate models, each fitted on all samples
and without each cross-validation fold) with block-Jacobi CG alone and with
the coarse correction. Prints the wall times, their ratio and how far the
learned styles differ (relative to the style's change; both solves stop at
the same residual ``style.FIELD_TOLERANCE``).

Result (2-core machine, load ~2.5-2.8): 148,402 points 104.6 s -> 68.1 s
(1.54x); 37,280 points 22.0 s -> 18.8 s (1.17x); 9,409 points 5.4 s -> 4.1 s
(1.33x; the job itself uses the coarse correction from ``multilevel.MIN_POINTS``
on). Same model choices everywhere; the styled transfers differ by 1.0-1.6e-4
of the style's change.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from bench_memory import TRAINING, read_regions, read_source, subdivide_quads, warp  # noqa: E402

from usdfacekey.engine import multilevel, style  # noqa: E402
from usdfacekey.engine.mesh import TriangleMesh  # noqa: E402
from usdfacekey.engine.symmetry import find_symmetry  # noqa: E402


def problem(rounds):
    points, quads, names, offsets, _ = read_source()
    _, face_regions = read_regions()
    for _ in range(rounds):
        points, quads, offsets = subdivide_quads(points, quads, offsets)
        face_regions = np.tile(face_regions, 4)
    triangles = TriangleMesh.from_polygons(points, np.full(len(quads), 4), quads.ravel()).triangles
    triangle_regions = np.repeat(face_regions, 2)
    target, jac = warp(points)
    transfer = np.stack([offsets[names.index(t)] for t in TRAINING])
    groups = style.vertex_regions(triangles, triangle_regions, len(points))
    gain = 1.0 + 0.3 * np.sin(groups)[:, None]            # a per-region style the fit can learn
    artist = gain[None] * np.einsum("nij,knj->kni", jac, transfer)
    return target, triangles, transfer, artist, groups


def run(args):
    for rounds in args.rounds:
        target, triangles, transfer, artist, groups = problem(rounds)
        n = len(target)
        laplacian = style.vertex_laplacian(triangles, n)
        symmetry = find_symmetry(target, triangles)
        multilevel.DEFAULT_RADIUS = args.radius
        times, learned = {}, {}
        for name, limit in (("block Jacobi", n + 1), ("two-level", 0)):
            multilevel.MIN_POINTS = limit
            style.MULTILEVEL_MIN_POINTS = limit
            t = time.perf_counter()
            learned[name] = style.learn_style(transfer, artist, laplacian, groups, symmetry)
            times[name] = time.perf_counter() - t
        a, b = learned["block Jacobi"], learned["two-level"]
        change = np.abs(a.apply(transfer) - transfer).max()
        diff = np.abs(a.apply(transfer) - b.apply(transfer)).max() / max(change, 1e-300)
        print(f"{n:>7} points: block Jacobi {times['block Jacobi']:.2f} s, two-level {times['two-level']:.2f} s "
              f"(ratio {times['block Jacobi'] / times['two-level']:.2f}); same choices: "
              f"{bool(np.array_equal(a.choice, b.choice))}; styled transfers differ by {diff:.1e} of the style's "
              f"change", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--radius", type=int, default=multilevel.DEFAULT_RADIUS)
    run(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
