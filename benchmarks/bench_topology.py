#!/usr/bin/env python
"""Benchmark `usdfacekey generate` across topologies: ICT source -> MakeHuman target.

Runnable from any folder: ``python benchmarks/bench_topology.py``. Runs the
whole job through the pipeline API (read, correspondence, engine, author,
save), uncached, exactly as

    usdfacekey generate ../shared/data/ict_source.usdc ../shared/data/makehuman_head_train.usdc \\
        --markers ../shared/data/markers_ict_makehuman.json -o OUT --method transfer|mapped

then reads the written layer back and scores it. Prints a table, then ONE JSON line.

Figures (millimetres via the target's metersPerUnit):

- correspondence seconds and whole generate seconds (goals: < 20 s, < 25 s);
- the correspondence cache: the same pair generated twice with the cache beside the output,
  the first run's correspondence seconds (fitted and written) against the second's (read);
- fit: distance of the deformed source to the target surface, mean / p95;
- coverage: share of the target's non-'rest' faces with a correspondent;
- flipped triangles (normal reversed against the neutral) of every generated shape;
- for every generated shape with truth in makehuman_head.usdc (43 held-out
  shapes): RMS error over ALL points; mean error over the points that move
  in the truth (> 0.1 mm); leak = mean displacement on the points that do
  not; p95 of the error over the moving points. ``zero`` is the RMS of the
  truth itself (the error of generating nothing).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402

from usdfacekey import pipeline  # noqa: E402
from usdfacekey.engine.mesh import degenerate_triangles, triangle_cross  # noqa: E402
from usdfacekey.usdio.read import read_character  # noqa: E402

DATA = (HERE.parent / ".." / "shared" / "data").resolve()
MOVING_MM = 0.1


def flipped(rest, shapes, triangles):
    """Triangles whose normal reverses against the neutral, per shape ``(k,)``."""
    n0 = triangle_cross(rest, triangles)
    n1 = triangle_cross(rest[None] + shapes, triangles)
    live = ~degenerate_triangles(rest, triangles)
    return ((np.einsum("mi,kmi->km", n0, n1) < 0) & live).sum(axis=1)


def run_method(method, folder, cache=False):
    out = Path(folder) / f"keys_{method}{'_cached' if cache else ''}.usdc"
    t0 = time.perf_counter()
    result = pipeline.generate_file(DATA / "ict_source.usdc", DATA / "makehuman_head_train.usdc", out,
                                    method=method, markers=DATA / "markers_ict_makehuman.json",
                                    cache=cache)
    seconds = time.perf_counter() - t0
    written = read_character(str(out))
    names = result.summary["generated"]
    offsets = np.stack([written.shape(n).offsets for n in names])
    return result.summary, seconds, names, offsets, written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="FOLDER", help="write the layers here (default: a temp folder)")
    args = ap.parse_args(argv)
    for name in ("ict_source.usdc", "makehuman_head_train.usdc", "makehuman_head.usdc",
                 "markers_ict_makehuman.json"):
        if not (DATA / name).exists():
            sys.exit(f"missing {DATA / name}")
    truth_char = read_character(str(DATA / "makehuman_head.usdc"))
    mm = 1000.0 * truth_char.meters_per_unit
    folder = args.keep or tempfile.mkdtemp(prefix="bench_topology_")
    os.makedirs(folder, exist_ok=True)

    runs = {}
    for method in ("transfer", "mapped"):
        summary, seconds, names, offsets, written = run_method(method, folder)
        flips = flipped(written.points, offsets, written.mesh.triangles)
        rows = {}
        for i, name in enumerate(names):
            row = {"flips": int(flips[i]), "nan": bool(not np.all(np.isfinite(offsets[i])))}
            if name in truth_char.shape_names:
                truth = truth_char.shape(name).offsets
                err = np.linalg.norm(offsets[i] - truth, axis=1) * mm
                tlen = np.linalg.norm(truth, axis=1) * mm
                rlen = np.linalg.norm(offsets[i], axis=1) * mm
                moving = tlen > MOVING_MM
                row.update(rms=float(np.sqrt((err ** 2).mean())),
                           zero=float(np.sqrt((tlen ** 2).mean())),
                           mean_moving=float(err[moving].mean()) if moving.any() else 0.0,
                           leak=float(rlen[~moving].mean()) if (~moving).any() else 0.0,
                           p95=float(np.percentile(err[moving], 95)) if moving.any() else 0.0)
            rows[name] = row
        runs[method] = {"summary": summary, "seconds": seconds, "rows": rows}

    # The cache beside the output: the first run fits and writes it, the second reads it.
    cold, warm = (run_method("mapped", folder, cache=True)[0]["correspondence"] for _ in range(2))
    c = runs["mapped"]["summary"]["correspondence"]
    print(f"ICT ({DATA / 'ict_source.usdc'}) -> MakeHuman ({DATA / 'makehuman_head_train.usdc'}), "
          f"{c['marker_count']} markers")
    for method in ("transfer", "mapped"):
        s = runs[method]["summary"]
        print(f"{method:>8}: whole generate {runs[method]['seconds']:.2f} s, correspondence "
              f"{s['correspondence']['seconds']:.2f} s, engine {s['timings']['generate']:.2f} s, "
              f"{len(s['generated'])} shapes")
    print(f"correspondence cache: {cold['seconds']:.2f} s fitted and written (cached {cold['cached']}), "
          f"{warm['seconds']:.2f} s read (cached {warm['cached']}): "
          f"{cold['seconds'] / max(warm['seconds'], 1e-9):.1f}x")
    print(f"fit distance: mean {c['fit_mean_mm']:.3f} mm, p95 {c['fit_p95_mm']:.3f} mm; "
          f"marker RMS {c['marker_rms_mm']:.2f} mm; similarity scale {c['similarity_scale']:.5f}")
    print(f"coverage: {100 * c['coverage_non_rest_faces']:.1f}% of non-rest target faces "
          f"({100 * c['coverage_triangles']:.1f}% of all target triangles)")
    print()
    hdr = (f"{'shape':<20}{'zero':>7} | {'rms':>6}{'mov':>7}{'leak':>7}{'p95':>7}{'flip':>5} | "
           f"{'rms':>6}{'mov':>7}{'leak':>7}{'p95':>7}{'flip':>5}")
    print(f"{'':<20}{'':>7} | {'transfer (mm)':^32} | {'mapped (mm)':^32}")
    print(hdr)
    names = list(runs["mapped"]["rows"])
    scored = [n for n in names if "rms" in runs["mapped"]["rows"][n]]
    for n in names:
        t, m = runs["transfer"]["rows"][n], runs["mapped"]["rows"][n]
        if "rms" in m:
            print(f"{n:<20}{m['zero']:7.3f} | {t['rms']:6.3f}{t['mean_moving']:7.3f}{t['leak']:7.3f}"
                  f"{t['p95']:7.3f}{t['flips']:5d} | {m['rms']:6.3f}{m['mean_moving']:7.3f}"
                  f"{m['leak']:7.3f}{m['p95']:7.3f}{m['flips']:5d}")
        else:
            print(f"{n:<20}{'-':>7} | {'(no truth)':>27}{t['flips']:5d} | {'(no truth)':>27}{m['flips']:5d}")

    def means(method):
        rows = runs[method]["rows"]
        out = {k: float(np.mean([rows[n][k] for n in scored])) for k in ("rms", "zero", "mean_moving", "leak", "p95")}
        out["flips"] = int(sum(r["flips"] for r in rows.values()))
        out["nan_shapes"] = int(sum(r["nan"] for r in rows.values()))
        return out

    mt, mm_ = means("transfer"), means("mapped")
    print(f"{'MEAN (' + str(len(scored)) + ')':<20}{mm_['zero']:7.3f} | {mt['rms']:6.3f}{mt['mean_moving']:7.3f}"
          f"{mt['leak']:7.3f}{mt['p95']:7.3f}{mt['flips']:5d} | {mm_['rms']:6.3f}{mm_['mean_moving']:7.3f}"
          f"{mm_['leak']:7.3f}{mm_['p95']:7.3f}{mm_['flips']:5d}")
    print("(flip column of MEAN: total over all generated shapes)")
    result = {
        "benchmark": "topology", "shapes_generated": len(names), "shapes_scored": len(scored),
        "correspondence_seconds": {m: runs[m]["summary"]["correspondence"]["seconds"] for m in runs},
        "generate_seconds": {m: round(runs[m]["seconds"], 3) for m in runs},
        "correspondence_cache": {"cold_seconds": cold["seconds"], "warm_seconds": warm["seconds"],
                                 "cold_cached": cold["cached"], "warm_cached": warm["cached"],
                                 "ratio": round(cold["seconds"] / max(warm["seconds"], 1e-9), 1)},
        "fit_mean_mm": c["fit_mean_mm"], "fit_p95_mm": c["fit_p95_mm"],
        "coverage_non_rest": c["coverage_non_rest_faces"],
        "zero_rms_mm": round(mm_["zero"], 4),
        "transfer": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in mt.items() if k != "zero"},
        "mapped": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in mm_.items() if k != "zero"},
        "flips_per_shape": {m: {n: r["flips"] for n, r in runs[m]["rows"].items() if r["flips"]}
                            for m in runs},
    }
    print(json.dumps(result, sort_keys=True))
    return result


if __name__ == "__main__":
    main()
