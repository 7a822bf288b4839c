"""Engine benchmark: factor, plain transfer and the mapped job on the ICT face.

The ICT face of ../shared/data is transferred onto a smoothly warped copy of
itself; 8 of its shapes, passed through the same warp, are the training
samples. Every figure is the best of a few repetitions; the last line is one
JSON object. The engine runs on ``usdfacekey.engine.parallel.thread_count()``
threads (``USDFACEKEY_THREADS``, default the cores up to 4); the mapped job is
also timed on one thread, in the same run. Run from any folder:

    python benchmarks/bench_engine.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from shared_data import load_face  # noqa: E402

from usdfacekey.engine.mesh import TriangleMesh  # noqa: E402
from usdfacekey.engine.method import generate_shapes, plain_transfer  # noqa: E402
from usdfacekey.engine.options import MethodOptions  # noqa: E402
from usdfacekey.engine.parallel import thread_count  # noqa: E402
from usdfacekey.engine.transfer import TransferSolver  # noqa: E402

TRAINING = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
            "mouthSmileLeft", "mouthSmileRight"]


def warp(points: np.ndarray) -> np.ndarray:
    """A smooth, injective warp of the face (wider below, deeper at the front)."""
    centre = points.mean(axis=0)
    size = np.ptp(points, axis=0)
    u = (points - centre) / size
    return points + size * np.stack([0.08 * u[:, 0] * (1 - u[:, 1]), 0.05 * np.sin(2 * u[:, 0]),
                                     0.06 * u[:, 2] + 0.03 * u[:, 1] ** 2], axis=1)


def best_of(repeat: int, job):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        value = job()
        times.append(time.perf_counter() - start)
    return min(times), value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args(argv)

    face = load_face("ict_source.usdc")
    mesh = TriangleMesh.from_polygons(face.points, face.counts, face.indices)
    target = warp(face.points)
    training = {name: warp(face.points + face.shape(name)) - target for name in TRAINING}
    regions = face.face_regions[mesh.triangle_face]

    factor_s, solver = best_of(args.repeat, lambda: TransferSolver(target, mesh.triangles))
    transfer_s, _ = best_of(args.repeat, lambda: plain_transfer(solver, face.points, mesh.triangles, face.offsets,
                                                                repair_flips=False))
    repaired_s, (_, repair_guards) = best_of(max(1, args.repeat // 2), lambda: plain_transfer(
        solver, face.points, mesh.triangles, face.offsets))
    # The whole mapped job: generate_shapes builds its own solver and runs the plain transfer.
    mapped_s, result = best_of(args.repeat, lambda: generate_shapes(
        target, mesh.triangles, face.points, mesh.triangles, face.offsets, face.names, training,
        regions, face.region_names, options=MethodOptions.paper()))
    default_s, _ = best_of(max(1, args.repeat // 2), lambda: generate_shapes(
        target, mesh.triangles, face.points, mesh.triangles, face.offsets, face.names, training,
        regions, face.region_names))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    threads = thread_count()
    previous = os.environ.get("USDFACEKEY_THREADS")
    os.environ["USDFACEKEY_THREADS"] = "1"
    try:
        single_s, single = best_of(args.repeat, lambda: generate_shapes(
            target, mesh.triangles, face.points, mesh.triangles, face.offsets, face.names, training,
            regions, face.region_names, options=MethodOptions.paper()))
    finally:
        if previous is None:
            del os.environ["USDFACEKEY_THREADS"]
        else:
            os.environ["USDFACEKEY_THREADS"] = previous
    if not np.array_equal(single.offsets, result.offsets):
        raise SystemExit("the mapped job differs between 1 and several threads")

    print(f"ICT face onto a warped copy: {mesh.point_count} points, {mesh.triangle_count} triangles, "
          f"{len(face.names)} shapes, {len(TRAINING)} training")
    print(f"  build + factor solver        {factor_s * 1000:8.1f} ms")
    print(f"  plain transfer, all shapes   {transfer_s * 1000:8.1f} ms   (Sumner & Popovic, no flip repair)")
    print(f"  ... with flip repair         {repaired_s * 1000:8.1f} ms   "
          f"({repair_guards['flips_before_repair']} flipped triangles repaired, the default)")
    print(f"  factor + transfer            {(factor_s + transfer_s) * 1000:8.1f} ms   (goal < 400 ms)")
    print(f"  mapped job, all shapes       {mapped_s * 1000:8.1f} ms   (the paper's blend, unmasked; goal < 1000 ms; "
          f"includes factor + transfer; {threads} threads)")
    print(f"  ... on one thread            {single_s * 1000:8.1f} ms   ({single_s / mapped_s:.2f}x the threaded time, "
          "same numbers)")
    print(f"  default job, all shapes      {default_s * 1000:8.1f} ms   (learned style + cross-validation)")
    print(f"  peak memory (max RSS)        {peak_mb:8.1f} MB")
    print(f"  guards                       {result.guards}")
    print(json.dumps({"points": mesh.point_count, "triangles": mesh.triangle_count, "shapes": len(face.names),
                      "training": len(TRAINING), "factor_s": round(factor_s, 4),
                      "transfer_s": round(transfer_s, 4), "transfer_repaired_s": round(repaired_s, 4),
                      "mapped_s": round(mapped_s, 4), "mapped_one_thread_s": round(single_s, 4),
                      "default_s": round(default_s, 4), "threads": threads,
                      "peak_mb": round(peak_mb, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
