#!/usr/bin/env python
"""Benchmark the marker-guided correspondence ICT -> MakeHuman and plain transfer through it.

Runnable from any folder: ``python benchmarks/bench_correspondence.py``. Data
is read from ``<repo>/../shared/data``. Prints a table, then ONE JSON line.

Figures (millimetres via each stage's metersPerUnit):

- fit: distance of the deformed source vertices to the target surface
  (mean / 95th percentile, over those within the match distance);
- coverage: share of non-'rest' target faces with a correspondent;
- transfer of the 43 held-out shapes (all truth shapes but the 8 training
  ones) scored against makehuman_head.usdc: RMS error over ALL target
  points; mean error over the vertices that move in the truth (> 0.1 mm);
  leak = mean displacement of the transfer on the vertices that do not
  move in the truth; p95 of the error over moving vertices; flipped
  triangles (normal reversed against the neutral).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import numpy as np  # noqa: E402
from shared_data import DATA, TRAINING, load_face  # noqa: E402

from usdfacekey.engine.correspondence import CorrespondenceParams, compute_correspondence  # noqa: E402
from usdfacekey.engine.gradients import gradients_between  # noqa: E402
from usdfacekey.engine.mesh import TriangleMesh, degenerate_triangles, triangle_cross  # noqa: E402
from usdfacekey.engine.transfer import TransferSolver  # noqa: E402
from usdfacekey.usdio.markers import read_markers_json  # noqa: E402

MOVING_MM = 0.1
LAST_REPAIR: dict = {}


def setup():
    src = load_face("ict_source.usdc")
    tgt = load_face("makehuman_head.usdc")
    smesh = TriangleMesh.from_polygons(src.points, src.counts, src.indices)
    tmesh = TriangleMesh.from_polygons(tgt.points, tgt.counts, tgt.indices)
    markers = read_markers_json(DATA / "markers_ict_makehuman.json").as_markers()
    return src, tgt, smesh, tmesh, markers


def transfer_shapes(corr, src, smesh, tmesh, names, solver=None, anchor="static", fade=True,
                    repair_flips=0, engine_repair=True):
    """Plain deformation transfer of the named source shapes, ``(k, n_t, 3)`` target offsets.

    The translation is fixed against the carried source offsets on the
    ``anchor`` vertices: "resting" (the solver's default: vertices all of
    whose target gradients are the identity), "covered" (vertices with a
    correspondent) or "static" (resting plus covered vertices the source
    keeps still, ``Correspondence.transfer_anchors``).

    ``repair_flips`` > 0 (an experiment, not plain transfer): that many
    rounds of pulling the target gradients of flipped triangles and a
    growing ring around them halfway to the identity, then solving again.
    ``fade`` applies ``Correspondence.fade_uncovered``. ``engine_repair``
    applies the engine's flip repair (``usdfacekey.engine.flips.repair_flips``, the
    default of ``method.plain_transfer``) with this same solve.
    """
    offsets = np.stack([src.shapes[n] for n in names])
    grads = gradients_between(src.points, src.points[None] + offsets, smesh.triangles,
                              degenerate_triangles(src.points, smesh.triangles))
    target_grads = corr.source_to_target_gradients(grads)
    carried = corr.source_to_target_offsets(offsets)
    solver = solver or TransferSolver(tmesh.points, tmesh.triangles)

    def solve(grads, index=slice(None)):
        weights = {"covered": corr.covered_vertices.astype(float), "resting": None,
                   "static": corr.transfer_anchors(carried[index], solver.resting_vertices(grads))
                   if anchor == "static" else None}[anchor]
        out = solver.solve(grads, reference_offsets=carried[index], anchor_weights=weights)
        return corr.fade_uncovered(out) if fade else out

    out = solve(target_grads)
    if engine_repair:
        from usdfacekey.engine.flips import repair_flips as engine_repair_flips
        out, info = engine_repair_flips(solve, target_grads, out, tmesh.points, tmesh.triangles,
                                        ~degenerate_triangles(tmesh.points, tmesh.triangles))
        LAST_REPAIR.update({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in info.items()})
    if repair_flips:
        adjacency = _triangle_adjacency_matrix(tmesh.triangles)
        rest_cross = triangle_cross(tmesh.points, tmesh.triangles)
        for round_ in range(repair_flips):
            flip = np.einsum("mi,kmi->km", rest_cross,
                             triangle_cross(tmesh.points[None] + out, tmesh.triangles)) < 0
            if not flip.any():
                break
            grow = flip.astype(float)
            for _ in range(1 + round_ // 2):
                grow = grow @ adjacency + grow
            grow = grow > 0
            target_grads = target_grads.copy()
            target_grads[grow] = 0.5 * target_grads[grow] + 0.5 * np.eye(3)
            out = solve(target_grads)
    return out


def _triangle_adjacency_matrix(triangles):
    import scipy.sparse as sp

    from usdfacekey.engine.mesh import triangle_adjacency
    adj = triangle_adjacency(triangles)
    m = len(triangles)
    return sp.csr_matrix((np.ones(2 * len(adj)), (np.r_[adj[:, 0], adj[:, 1]], np.r_[adj[:, 1], adj[:, 0]])),
                         shape=(m, m))


def flipped(rest, shapes, triangles):
    n0 = triangle_cross(rest, triangles)
    n1 = triangle_cross(rest[None] + shapes, triangles)
    live = ~degenerate_triangles(rest, triangles)
    return ((np.einsum("mi,kmi->km", n0, n1) < 0) & live).sum(axis=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fade-band", type=float, default=None)
    ap.add_argument("--match-distance", type=float, default=None)
    ap.add_argument("--anchor", choices=("static", "resting", "covered"), default="static",
                    help="vertices on which the translation of each shape is fixed")
    ap.add_argument("--no-fade", action="store_true", help="do not keep uncovered target vertices at rest")
    ap.add_argument("--repair-flips", type=int, default=0, metavar="ROUNDS",
                    help="experiment: rounds of relaxing flipped triangles' gradients towards the identity")
    ap.add_argument("--no-flip-repair", action="store_true",
                    help="plain transfer without the engine's flip repair (the published transfer)")
    args = ap.parse_args(argv)
    repair = not args.no_flip_repair
    params = CorrespondenceParams()
    over = {}
    if args.fade_band is not None:
        over["fade_band"] = args.fade_band
    if args.match_distance is not None:
        over["match_max_distance"] = args.match_distance
    if over:
        params = CorrespondenceParams(**{**params.__dict__, **over})

    src, tgt, smesh, tmesh, markers = setup()
    mm = 1000.0 * tgt.meters_per_unit
    t0 = time.perf_counter()
    corr = compute_correspondence(src.points, smesh.triangles, tgt.points, tmesh.triangles, markers, params)
    corr_seconds = time.perf_counter() - t0

    face_region = tgt.face_region
    non_rest = face_region != "rest"
    face_covered = np.zeros(tmesh.face_count, dtype=bool)
    np.logical_or.at(face_covered, tmesh.triangle_face, corr.covered_triangles)
    coverage = float(face_covered[non_rest].mean())

    names = [n for n in tgt.shapes if n not in TRAINING and n in src.shapes]
    t1 = time.perf_counter()
    result = transfer_shapes(corr, src, smesh, tmesh, names, anchor=args.anchor, fade=not args.no_fade,
                             repair_flips=args.repair_flips, engine_repair=repair)
    repair_info = dict(LAST_REPAIR)
    transfer_seconds = time.perf_counter() - t1
    variants = {}
    solver = TransferSolver(tmesh.points, tmesh.triangles)
    for anchor in ("static", "resting", "covered"):
        for fade in (True, False):
            r = transfer_shapes(corr, src, smesh, tmesh, names, solver, anchor=anchor, fade=fade,
                                engine_repair=repair)
            e = np.linalg.norm(r - np.stack([tgt.shapes[n] for n in names]), axis=2) * mm
            variants[f"{anchor}{'+fade' if fade else ''}"] = float(np.sqrt((e ** 2).mean(axis=1)).mean())
    truth = np.stack([tgt.shapes[n] for n in names])
    flips = flipped(tgt.points, result, tmesh.triangles)
    err = np.linalg.norm(result - truth, axis=2) * mm                 # (k, n)
    truth_len = np.linalg.norm(truth, axis=2) * mm
    res_len = np.linalg.norm(result, axis=2) * mm
    rows = []
    for i, name in enumerate(names):
        moving = truth_len[i] > MOVING_MM
        rows.append({"shape": name, "rms": float(np.sqrt((err[i] ** 2).mean())),
                     "zero_rms": float(np.sqrt((truth_len[i] ** 2).mean())),
                     "mean_moving": float(err[i][moving].mean()) if moving.any() else 0.0,
                     "leak": float(res_len[i][~moving].mean()) if (~moving).any() else 0.0,
                     "p95": float(np.percentile(err[i][moving], 95)) if moving.any() else 0.0,
                     "flips": int(flips[i])})

    train = [n for n in TRAINING if n in src.shapes and n in tgt.shapes]
    train_flips = flipped(tgt.points, transfer_shapes(corr, src, smesh, tmesh, train, solver,
                                                      anchor=args.anchor, fade=not args.no_fade,
                                                      repair_flips=args.repair_flips,
                                                      engine_repair=repair),
                          tmesh.triangles)
    s = corr.stats
    print(f"correspondence: {corr_seconds:.2f} s   similarity scale {corr.similarity.scale:.5f}   "
          f"marker RMS {s['marker_rms'] * mm:.2f} mm")
    print(f"fit distance: mean {s['fit_mean'] * mm:.3f} mm  p95 {s['fit_p95'] * mm:.3f} mm  "
          f"(source vertices within match distance: {100 * s['fit_fraction']:.1f}%)")
    print(f"coverage: {100 * coverage:.1f}% of non-rest target faces "
          f"({100 * s['coverage']:.1f}% of all target triangles)")
    print(f"transfer of {len(names)} shapes: {transfer_seconds:.2f} s   anchor={args.anchor} "
          f"fade_uncovered={not args.no_fade} repair_flips={args.repair_flips} flip_repair={repair}")
    if repair:
        print(f"flip repair: {sum(repair_info['flips_before'])} flipped triangles before, "
              f"{sum(repair_info['repaired_triangles'])} targets changed, {sum(repair_info['flips_after'])} left, "
              f"{repair_info['rounds']} rounds")
    print("mean RMS by variant: " + ", ".join(f"{k} {v:.3f}" for k, v in variants.items()) + " mm")
    print("flips in the transferred training shapes (not scored): "
          + ", ".join(f"{n} {int(c)}" for n, c in zip(train, train_flips)))
    print(f"{'shape':<22}{'rms':>8}{'zero':>8}{'meanMov':>9}{'leak':>8}{'p95':>8}{'flips':>7}")
    for r in rows:
        print(f"{r['shape']:<22}{r['rms']:8.3f}{r['zero_rms']:8.3f}{r['mean_moving']:9.3f}"
              f"{r['leak']:8.3f}{r['p95']:8.3f}{r['flips']:7d}")
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("rms", "zero_rms", "mean_moving", "leak", "p95")}
    total_flips = int(sum(r["flips"] for r in rows))
    print(f"{'MEAN':<22}{mean['rms']:8.3f}{mean['zero_rms']:8.3f}{mean['mean_moving']:9.3f}"
          f"{mean['leak']:8.3f}{mean['p95']:8.3f}{total_flips:7d}")
    summary = {"benchmark": "correspondence", "correspondence_seconds": round(corr_seconds, 3),
               "fit_mean_mm": round(s["fit_mean"] * mm, 4), "fit_p95_mm": round(s["fit_p95"] * mm, 4),
               "coverage_non_rest": round(coverage, 4), "shapes": len(names),
               "rms_mm": round(mean["rms"], 4), "zero_rms_mm": round(mean["zero_rms"], 4),
               "mean_moving_mm": round(mean["mean_moving"], 4), "leak_mm": round(mean["leak"], 4),
               "p95_mm": round(mean["p95"], 4), "flips": total_flips,
               "training_shape_flips": int(train_flips.sum()), "anchor": args.anchor,
               "fade_uncovered": not args.no_fade, "repair_flips": args.repair_flips, "flip_repair": repair,
               "flips_before_repair": int(sum(repair_info.get("flips_before", [0]))),
               "rms_by_variant_mm": {k: round(v, 4) for k, v in variants.items()},
               "params": json.loads(params.to_json())}
    print(json.dumps(summary, sort_keys=True))
    return summary


if __name__ == "__main__":
    main()
