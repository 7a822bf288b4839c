"""Held-out quality of the blend on the locality support of dense meshes (``MethodOptions.support_blend``).

    PYTHONPATH=. python benchmarks/bench_support_blend.py [--levels 1,2] [--source ict_source.usdc
        --target ict_stylized.usdc]

ICT -> ict_stylized (../shared/data; the 8 training shapes of tests/shared_data.py, the
other 45 held out), subdivided ``level`` times (``bench_memory.subdivide_quads``: 37k
points at 1, 148k at 2; the artist's shapes are interpolated the same way; at 0, below
``proxy.MIN_POINTS``, the two runs are bit-identical). At every level ``generate_shapes``
with the default options, once with ``support_blend=False`` (the blend on every triangle)
and once with the default (the blend only on the triangles touching each shape's support).
Printed per run, on the coarse face's own points: the held-out error against the artist's
shapes relative to plain transfer's, its RMS in mm, the mean cosine and amplitude
(|P| / |T|) per shape, the shapes more than 10% worse than transfer and the flip guard's
counts; then how far each shape moved from the blend on every triangle (|P_on - P_off| over
|P_off - transfer|, median and worst), the shapes that moved most and the per-shape error
ratios that got worse.

Result (load ~4-6 from other jobs; the seventh round in benchmarks/BIG_MESHES.md):

    points   blend on      error/transfer   RMS mm    cosine   amplitude  worse10  flips after guard
    37,280   every tri     0.51314          0.21520   0.99724  0.99330    6        0
    37,280   support       0.51164          0.21457   0.99725  0.99367    6        0
    148,402  every tri     0.47978          0.20128   0.99709  0.99267    4        390
    148,402  support       0.47676          0.20001   0.99710  0.99305    4        390

Per shape (37k / 148k): 25 / 22 of the 45 closer to the artist, 15 / 15 farther, the most
jawForward 1.790 -> 1.812 (already 1.79x transfer's error) / +0.020; change from the blend on
every triangle median 0.021 / 0.025 of the shape's learned change, worst 0.48 (browOuterUp*,
whose learned change is small: 0.997 -> 0.996 of transfer's error).

Confirmed on the MakeHuman families (``--levels 2 --source makehuman_head.usdc --target
makehuman_stiff.usdc``, then ``makehuman_stylized.usdc``; 68,221 points, 43 held out; level 1,
17k points, is below the threshold and bit-identical; load ~1.7-2.7):

    target              blend on    error/transfer  RMS mm   cosine   amplitude  worse10  flips after guard
    makehuman_stiff     every tri   0.51656         0.12666  0.99698  1.02125    0        0
    makehuman_stiff     support     0.51522         0.12634  0.99698  1.02118    0        0
    makehuman_stylized  every tri   0.65093         0.34831  0.99558  0.96505    2        7
    makehuman_stylized  support     0.65178         0.34876  0.99561  0.96482    2        7

Per shape: 15 / 13 closer, 20 / 14 farther; change median 0.004 / 0.005 of the learned change,
worst 0.048 / 0.118 (cheekSquintRight, 1.515 -> 1.444 of transfer's error on makehuman_stylized);
the most farther mouthFrownLeft 0.808 -> 0.810 and mouthShrugLower 0.367 -> 0.380.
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

from bench_memory import subdivided_faces  # noqa: E402
from shared_data import TRAINING, load_face  # noqa: E402

from usdfacekey.engine.method import generate_shapes  # noqa: E402
from usdfacekey.engine.options import MethodOptions  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--levels", default="1,2", help="subdivision levels")
    ap.add_argument("--source", default="ict_source.usdc", help="source face in ../shared/data")
    ap.add_argument("--target", default="ict_stylized.usdc",
                    help="the artist's full set on the source's mesh (e.g. makehuman_stiff.usdc with "
                         "--source makehuman_head.usdc)")
    args = ap.parse_args(argv)
    src, tgt = load_face(args.source), load_face(args.target)
    n0 = len(src.points)
    held = [i for i, name in enumerate(src.names) if name not in TRAINING]
    mm = 1000.0 * src.meters_per_unit
    for level in (int(x) for x in args.levels.split(",")):
        points, target, triangles, regions, offsets, artist = subdivided_faces(src, tgt, level)
        training = {name: artist[i] for i, name in enumerate(src.names) if name in TRAINING}
        runs = {}
        for label, options in (("every triangle", MethodOptions(support_blend=False)), ("support", MethodOptions())):
            start = time.perf_counter()
            result = generate_shapes(target, triangles, points, triangles, offsets, src.names, training, regions,
                                     src.region_names, options=options)
            seconds = time.perf_counter() - start
            p, d, t = result.offsets[held][:, :n0], result.transfer[held][:, :n0], artist[held][:, :n0]
            ratio = np.linalg.norm(p - t, axis=(1, 2)) / np.linalg.norm(d - t, axis=(1, 2))
            size_p, size_t = np.linalg.norm(p, axis=(1, 2)), np.linalg.norm(t, axis=(1, 2))
            runs[label] = (p, d, ratio)
            print(json.dumps({
                "points": len(target), "blend": label, "seconds": round(seconds, 1),
                "error_vs_transfer": round(float(np.linalg.norm(p - t) / np.linalg.norm(d - t)), 5),
                "rms_mm": round(float(np.sqrt(np.mean(np.sum((p - t) ** 2, axis=-1))) * mm), 5),
                "cosine": round(float(np.mean(np.sum(p * t, axis=(1, 2)) / np.maximum(size_p * size_t, 1e-300))), 5),
                "amplitude": round(float(np.mean(size_p / size_t)), 5), "worse10": int(np.sum(ratio > 1.1)),
                "flips_before_guard": result.guards.get("flips_before_guard"),
                "flips_after_guard": result.guards.get("flips_after_guard")}), flush=True)
        (off, d, before), (on, _, after) = runs["every triangle"], runs["support"]
        change = np.linalg.norm(on - off, axis=(1, 2)) / np.maximum(np.linalg.norm(off - d, axis=(1, 2)), 1e-300)
        print(json.dumps({"points": len(target), "identical": on.tobytes() == off.tobytes(),
                          "change_median": round(float(np.median(change)), 4),
                          "change_worst": round(float(change.max()), 4),
                          "closer": int(np.sum(after < before - 1e-4)), "farther": int(np.sum(after > before + 1e-4))}))
        for label, order in (("moved most", np.argsort(-change)[:4]), ("farther", np.argsort(before - after)[:3])):
            for i in order:
                print(f"  {label:10s} {src.names[held[i]]:18s} {change[i]:.3f}  "
                      f"error/transfer {before[i]:.4f} -> {after[i]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
