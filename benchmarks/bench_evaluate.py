"""Leave-out evaluation on ../shared/data, as ``usdfacekey evaluate`` runs it.

    python benchmarks/bench_evaluate.py [--pairs style,real] [--variants published,...] [--no-auto-regions]
                                        [--json OUT.json] [--preview DIR]

Runs from any folder (paths are relative to this file). Training shapes:
browInnerUp, eyeBlinkLeft, eyeBlinkRight, jawOpen, mouthFunnel, mouthPucker,
mouthSmileLeft, mouthSmileRight; the other 43 shapes are held out.

- ``style``: source makehuman_head.usdc, truth makehuman_stylized.usdc (same
  mesh; the target's training shapes are the truth's, which equal
  makehuman_stylized_train.usdc's);
- ``real``: source ict_source.usdc, truth makehuman_head.usdc, markers
  markers_ict_makehuman.json (different topology; the correspondence is cached
  in a temporary folder for the auto-regions rerun).

For each pair: transfer, mapped (the default of ``generate``) and the
variants, with the truth's authored regions and (unless --no-auto-regions)
with automatic regions (``autoregions.segment_pair``: ``patterns``, the
default of ``usdfacekey regions``, and ``segment`` = ``segment.segment_regions``). Prints a table and ends
with one JSON line.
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

from usdfacekey.errors import UsdFaceKeyError  # noqa: E402
from usdfacekey.jobs.evaluate import evaluate_pair, learning_curve, load_pair  # noqa: E402

TRAIN = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
         "mouthSmileLeft", "mouthSmileRight"]
PAIRS = {
    "style": ("makehuman_head.usdc", "makehuman_stylized.usdc", None),
    "real": ("ict_source.usdc", "makehuman_head.usdc", "markers_ict_makehuman.json"),
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", default="style,real")
    p.add_argument("--variants", default="published",
                   help="extra variants (comma separated)")
    p.add_argument("--no-auto-regions", action="store_true")
    p.add_argument("--curve", action="store_true", help="also the learning curve (K = 0, 2, 4, 8, 16)")
    p.add_argument("--json", dest="json_out")
    p.add_argument("--preview", metavar="DIR", help="contact sheets and plots per pair into DIR/<pair>")
    args = p.parse_args(argv)
    out = {"train": TRAIN, "pairs": {}}
    rows = []
    cache_dir = tempfile.mkdtemp(prefix="bench_evaluate_")
    for pair_name in [s for s in args.pairs.split(",") if s]:
        source, truth, markers = PAIRS[pair_name]
        missing = [f for f in (source, truth, markers) if f and not (DATA / f).exists()]
        if missing:
            print(f"{pair_name}: skipped: missing {', '.join(missing)} in {DATA}")
            out["pairs"][pair_name] = {"skipped": f"missing {', '.join(missing)}"}
            continue
        t0 = time.perf_counter()
        try:
            pair = load_pair(str(DATA / source), str(DATA / truth), str(DATA / markers) if markers else None,
                             cache_path=os.path.join(cache_dir, pair_name + ".npz"))
        except UsdFaceKeyError as e:
            if e.code == "topology":
                print(f"{pair_name}: skipped: needs different-topology support ({e.message})")
                out["pairs"][pair_name] = {"skipped": "needs different-topology support"}
                continue
            raise
        variants = ["transfer", "mapped"] + [v for v in args.variants.split(",") if v]
        report, predictions = evaluate_pair(pair, TRAIN, variants)
        seconds = time.perf_counter() - t0
        entry = {"seconds": round(seconds, 2), "authored": report}
        label = "authored"
        rows += [(pair_name, label, v, report["methods"][v], seconds if v == "mapped" else None)
                 for v in report["methods"]]
        rows.append((pair_name, label, "zero", report["zero"], None))
        if not args.no_auto_regions:
            from usdfacekey.regions.patterns import segment_pair
            for algorithm in ("patterns", "segment"):
                t1 = time.perf_counter()
                seg = segment_pair(pair, algorithm=algorithm)
                regions = (seg.face_regions[pair.truth.mesh.triangle_face], seg.region_names)
                auto, _ = evaluate_pair(pair, TRAIN, ["transfer", "mapped"], regions=regions)
                entry[f"auto-{algorithm}"] = {"report": auto, "regions": seg.counts(),
                                              "seconds": round(time.perf_counter() - t1, 2)}
                rows.append((pair_name, algorithm[:8], "mapped", auto["methods"]["mapped"], None))
        if args.curve or args.preview:
            entry["curve"] = report["curve"] = learning_curve(pair, TRAIN)
        if args.preview:
            from usdfacekey.review import pictures as preview
            folder = os.path.join(args.preview, pair_name)
            os.makedirs(folder, exist_ok=True)
            preview.write_report_previews(folder, report, pair, predictions)
        out["pairs"][pair_name] = entry
        print(f"{pair_name}: {os.path.basename(source)} -> {os.path.basename(truth)}: "
              f"{len(report['held_out'])} held out, training exact: {report['training_exact']}, "
              f"whole evaluate {seconds:.1f} s", flush=True)

    head = (f"{'pair':6s} {'regions':8s} {'method':22s} {'rms mm':>7s} {'x tr':>6s} {'cosine':>7s} "
            f"{'peak':>6s} {'peak/tr':>7s} {'>10%':>5s} {'flips':>6s} {'exact':>5s}")
    print("\n" + head + "\n" + "-" * len(head))
    summary = {}
    for pair_name, label, v, m, _ in rows:
        s = m["summary"]
        exact = m.get("training_exact", "")
        print(f"{pair_name:6s} {label:8s} {v:22s} {s['rms']:7.3f} {s.get('rms_ratio', float('nan')):6.2f} "
              f"{s['cosine']:7.3f} {s['peak']:6.2f} {s.get('peak_vs_baseline', float('nan')):7.2f} "
              f"{s.get('worse10', 0):5d} {s['flips']:6d} {str(exact)[:5]:>5s}")
        summary.setdefault(pair_name, {})[f"{label}:{v}"] = {
            k: (round(s[k], 4) if isinstance(s.get(k), float) else s.get(k))
            for k in ("rms", "rms_ratio", "cosine", "peak", "peak_vs_baseline", "worse10", "flips")}
    for pair_name, entry in out["pairs"].items():
        if "seconds" in entry:
            summary[pair_name]["seconds"] = entry["seconds"]
            print(f"{pair_name}: evaluate (read, correspondence, {len(entry['authored']['methods'])} methods, "
                  f"metrics) {entry['seconds']:.1f} s (goal < 60 s)")
            if "curve" in entry:
                c = entry["curve"]
                summary[pair_name]["curve"] = dict(zip(map(str, c["counts"]), [round(v, 4) for v in c["rms"]]))
                print(f"{pair_name}: learning curve K={c['counts']}: "
                      + ", ".join(f"{v:.3f}" for v in c["rms"]) + f" mm (transfer {c['transfer_rms']:.3f})")
        else:
            summary[pair_name] = entry
    if args.json_out:
        from usdfacekey.cli.evaluate import _clean
        with open(args.json_out, "w") as f:
            json.dump(_clean(out), f, indent=1)
    from usdfacekey.cli.evaluate import _clean
    print(json.dumps(_clean(summary), sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
