"""Contacts carried over (issue 11): lid gaps, lip openings, crossings and what they cost in RMS.

    python benchmarks/bench_contacts.py [--cases real6,real8,style,stiff,ict,reverse,self] [--json OUT.json]
    python benchmarks/bench_contacts.py --sweep     # weight x falloff on real6 (how they were chosen)

Runs from any folder (paths are relative to this file; data in ../shared/data).
Cases (each a leave-out evaluation as ``usdfacekey evaluate`` runs it, with
the variants ``transfer``, ``mapped-nocontacts`` (the default before contacts)
and ``mapped`` (the default, with contacts)):

- ``real6``: ICT -> MakeHuman, trained on the 6 training shapes other than
  ``eyeBlinkLeft/Right`` (the blinks held out); markers_ict_makehuman.json;
- ``real8``: the same with all 8 training shapes (the blinks trained: must stay the artist's);
- ``style``, ``stiff``: makehuman_head -> makehuman_stylized / makehuman_stiff (same mesh;
  the markers file's target side hints the contacts), 8 training shapes;
- ``ict``: ict_source -> ict_stylized (same mesh; the mesh's eye and mouth holes hint the contacts);
- ``reverse``: MakeHuman -> ICT (markers_ict_makehuman.json with its sides swapped, written to
  a temporary folder): the other cross-topology pair, where the constants (chosen on ``real6``)
  are confirmed;
- ``self``: ict_source -> ict_source (self-transfer: every shape must come out exactly).

Prints, per case, the contact table (source / transfer / default without contacts /
with contacts / artist; lid gap in mm (>= 0), lip opening in mm, crossed samples
in brackets), the goals' checks, the mean RMS of both defaults and the largest
per-shape RMS ratio with / without contacts; ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = (ROOT / ".." / "shared" / "data").resolve()

import numpy as np  # noqa: E402

from usdfacekey.engine import contacts as C  # noqa: E402
from usdfacekey.jobs.evaluate import evaluate_pair, load_pair, run_variant  # noqa: E402

TRAIN8 = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
          "mouthSmileLeft", "mouthSmileRight"]
TRAIN6 = [n for n in TRAIN8 if not n.startswith("eyeBlink")]
MARKERS = "markers_ict_makehuman.json"
CASES = {
    "real6": ("ict_source.usdc", "makehuman_head.usdc", MARKERS, TRAIN6),
    "real8": ("ict_source.usdc", "makehuman_head.usdc", MARKERS, TRAIN8),
    "style": ("makehuman_head.usdc", "makehuman_stylized.usdc", MARKERS, TRAIN8),
    "stiff": ("makehuman_head.usdc", "makehuman_stiff.usdc", MARKERS, TRAIN8),
    "ict": ("ict_source.usdc", "ict_stylized.usdc", None, TRAIN8),
    "reverse": ("makehuman_head.usdc", "ict_source.usdc", "reversed", TRAIN8),
    "self": ("ict_source.usdc", "ict_source.usdc", None, TRAIN8),
}
VARIANTS = ["transfer", "mapped-nocontacts", "mapped"]
COLUMNS = [("source", "source"), ("transfer", "transfer"), ("mapped-nocontacts", "default"),
           ("mapped", "contacts"), ("artist", "artist")]
#: Goals of issue 11 (mm): lid gap within 0.5 of the artist's, lip opening within 1.0.
LID_GOAL, LIP_GOAL, RMS_GOAL = 0.5, 1.0, 1.05


def run_case(name, cache_dir):
    source, truth, markers, train = CASES[name]
    t0 = time.perf_counter()
    if markers == "reversed":
        data = json.loads((DATA / MARKERS).read_text(encoding="utf-8"))
        data["source"], data["target"] = data.get("target"), data.get("source")
        data["markers"] = [dict(m, source=m["target"], target=m["source"]) for m in data["markers"]]
        markers_path = os.path.join(cache_dir, "markers_reversed.json")
        with open(markers_path, "w", encoding="utf-8") as f:
            json.dump(data, f)
    else:
        markers_path = str(DATA / markers) if markers else None
    pair = load_pair(str(DATA / source), str(DATA / truth), markers_path,
                     cache_path=os.path.join(cache_dir, f"{name}.npz"))
    report, _predictions = evaluate_pair(pair, train, ",".join(VARIANTS))
    seconds = time.perf_counter() - t0
    methods = report["methods"]
    contacts = report["contacts"] or {"checks": {}, "excess_crossings": {}, "features": {}}
    shapes = report["held_out"]
    ratios = {s: methods["mapped"]["shapes"][s]["rms"] / methods["mapped-nocontacts"]["shapes"][s]["rms"]
              for s in shapes if methods["mapped-nocontacts"]["shapes"][s]["rms"] > 0}
    worst = max(ratios, key=ratios.get) if ratios else None
    goals = {}
    for label, entry in contacts["checks"].items():
        goal = LID_GOAL if entry["feature"].startswith("eye") else LIP_GOAL
        miss = abs(entry["mapped"]["figure"] - entry["artist"]["figure"])
        goals[label] = {"miss_mm": miss, "goal_mm": goal, "met": miss <= goal}
    out = {
        "case": name, "source": source, "truth": truth, "training": train, "seconds": round(seconds, 1),
        "training_exact": report["training_exact"],
        "features": {side: {f: (v["origin"] if v["found"] else None) for f, v in feats.items()}
                     for side, feats in contacts["features"].items()},
        "checks": {label: {col: (entry.get(key) or {}).get("figure") for key, col in COLUMNS}
                   for label, entry in contacts["checks"].items()},
        "crossings": {label: {col: (entry.get(key) or {}).get("crossings") for key, col in COLUMNS}
                      for label, entry in contacts["checks"].items()},
        "goals": goals,
        "excess_crossings": {col: contacts["excess_crossings"].get(key) for key, col in COLUMNS[1:]},
        "rms": {col: methods[key]["summary"]["rms"] for key, col in COLUMNS[1:4]},
        "flips": {col: methods[key]["summary"]["flips"] for key, col in COLUMNS[1:4]},
        "max_rms_ratio": ratios.get(worst), "max_rms_ratio_shape": worst,
        "rms_worse_5pct": sorted(s for s, r in ratios.items() if r > RMS_GOAL),
        "corrected": methods["mapped"]["contacts_corrected"],
        "max_error_mm": max(methods["mapped"]["shapes"][s]["rms"] for s in shapes) if shapes else 0.0,
    }
    return out


def print_case(c):
    print(f"\n== {c['case']}: {c['source']} -> {c['truth']}, trained on {len(c['training'])} "
          f"({c['seconds']} s); features {c['features']}")
    if c["checks"]:
        print(f"{'check (mm) [crossed]':30s} " + " ".join(f"{col:>14s}" for _, col in COLUMNS) + "   goal")
        for label, row in c["checks"].items():
            cells = " ".join(("-" if row[col] is None else f"{row[col]:6.2f} [{c['crossings'][label][col]:2d}]")
                             .rjust(14) for _, col in COLUMNS)
            g = c["goals"][label]
            print(f"{label:30s} {cells}   {'met' if g['met'] else 'NOT met'} "
                  f"(|contacts - artist| {g['miss_mm']:.2f} <= {g['goal_mm']:.1f})")
    print("excess crossings over the source: " + ", ".join(f"{k} {v}" for k, v in c["excess_crossings"].items()))
    print("mean RMS mm: " + ", ".join(f"{k} {v:.4f}" for k, v in c["rms"].items())
          + f"; largest per-shape ratio contacts/default {c['max_rms_ratio'] or float('nan'):.3f} "
            f"({c['max_rms_ratio_shape']}); worse by > 5%: {c['rms_worse_5pct'] or 'none'}")
    print("flipped triangles beyond the artist's (all held-out shapes): "
          + ", ".join(f"{k} {v}" for k, v in c["flips"].items()))
    print(f"corrected shapes: {', '.join(c['corrected']) or 'none'}; training exact: {c['training_exact']}")
    if c["case"] == "self":
        print(f"self-transfer: largest held-out RMS error {c['max_error_mm']:.2e} mm (exact: "
              f"{'yes' if c['max_error_mm'] < 1e-6 else 'NO'})")


SWEEP_WEIGHTS = (1.0, 3.0, 10.0, 30.0, 100.0)
SWEEP_FALLOFFS = (0.5, 0.75, 1.0, 1.5)
SWEEP_CHECKS = ((("eyeBlinkLeft",), "eyeLeft"), (("jawOpen", "mouthClose"), "lips"), (("mouthPressLeft",), "lips"),
                (("mouthRollUpper",), "lips"), (("mouthRollLower",), "lips"))


def sweep(cache_dir):
    """The contact step on real6's default-without-contacts shapes for every weight and falloff."""
    source, truth, markers, train = CASES["real6"]
    pair = load_pair(str(DATA / source), str(DATA / truth), str(DATA / markers),
                     cache_path=os.path.join(cache_dir, "real6.npz"))
    base = np.asarray(run_variant(pair, "mapped-nocontacts", train)[0].offsets)
    names, mpu = pair.names, pair.truth.meters_per_unit
    index = {n: i for i, n in enumerate(names)}
    truth_offsets = pair.truth_offsets(names)
    generated = [i for i, n in enumerate(names) if n not in set(train)]
    source_c, target_c = pair.contacts

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1)))) * 1000.0 * mpu
    before = np.array([rms(base[i], truth_offsets[i]) for i in generated])
    labels = ["+".join(shapes) for shapes, _ in SWEEP_CHECKS]
    print(f"{'weight':>6s} {'falloff':>7s} {'max ratio':>9s} {'mean ratio':>10s}  "
          + " ".join(f"{x:>18s}" for x in labels))
    artist = [target_c.features[f].check(pair.truth.points + sum(truth_offsets[index[s]] for s in shapes),
                                         pair.truth.points, mpu)["figure"] for shapes, f in SWEEP_CHECKS]
    print(f"{'artist':>6s} {'':>7s} {'':>9s} {'':>10s}  " + " ".join(f"{a:18.2f}" for a in artist))
    for weight in SWEEP_WEIGHTS:
        for falloff in SWEEP_FALLOFFS:
            offsets = base.copy()
            C.carry_contacts(names, offsets, generated, pair.source_points, pair.source_offsets, pair.truth.points,
                             source_c, target_c, C.ContactSolver(pair.truth.points, pair.truth.mesh.triangles,
                                                                 weight, falloff))
            ratio = np.array([rms(offsets[i], truth_offsets[i]) for i in generated]) / before
            figures = [target_c.features[f].check(pair.truth.points + sum(offsets[index[s]] for s in shapes),
                                                  pair.truth.points, mpu)["figure"] for shapes, f in SWEEP_CHECKS]
            print(f"{weight:6g} {falloff:7g} {ratio.max():9.3f} {ratio.mean():10.4f}  "
                  + " ".join(f"{x:18.2f}" for x in figures), flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--json", dest="json_out")
    p.add_argument("--sweep", action="store_true", help="only the weight x falloff sweep on real6")
    args = p.parse_args(argv)
    if args.sweep:
        with tempfile.TemporaryDirectory() as cache_dir:
            sweep(cache_dir)
        return
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)} (choose from {', '.join(CASES)})")
    results = []
    with tempfile.TemporaryDirectory() as cache_dir:
        for name in names:
            results.append(run_case(name, cache_dir))
            print_case(results[-1])
    if args.json_out:
        with open(args.json_out, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=1, sort_keys=True)
    print(json.dumps({c["case"]: {"goals_met": all(g["met"] for g in c["goals"].values()),
                                  "max_rms_ratio": c["max_rms_ratio"], "excess_crossings": c["excess_crossings"]}
                      for c in results}, sort_keys=True))


if __name__ == "__main__":
    main()
