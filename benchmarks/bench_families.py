"""Every shared style family and the real pair, one table: is the default honest across characters?

    python benchmarks/bench_families.py [--pairs makehuman_stylized,ict_stylized,makehuman_stiff,real]
                                        [--methods transfer,published,mapped]
                                        [--no-curve] [--json OUT.json]

(``transfer`` and ``mapped``, the default, are always run: the ratios are against transfer.)

Runs from any folder (``../shared/data`` relative to the repository). Training
shapes: browInnerUp, eyeBlinkLeft, eyeBlinkRight, jawOpen, mouthFunnel,
mouthPucker, mouthSmileLeft, mouthSmileRight; the other shapes are held out.

Pairs (the ``role`` column says which pairs the first constants of the
learned style were chosen on, ``tuning``, and which only confirmed them):

- ``makehuman_stylized`` (tuning): makehuman_head -> makehuman_stylized ("smiley");
- ``ict_stylized`` (tuning): ict_source -> ict_stylized ("wide");
- ``makehuman_stiff`` (confirmation): makehuman_head -> makehuman_stiff ("stiff", crooked mouth);
- ``real`` (confirmation): ict_source -> makehuman_head through markers_ict_makehuman.json.

Later mechanisms were chosen on other pairs and confirmed on the rest (each
constant's docstring says which): the flip guard's finer steps and widening
rounds (``engine/guards.py``) on ict_stylized, confirmed on the other three;
the flip guard's learned-fold threshold (``guards.DEFAULT_FOLD_PRECISION``:
the same mesh's source folds are let stand where the style's leave-one-out
folds are the artist's) on makehuman_stylized and ict_stylized, confirmed on
makehuman_stiff and the real pair; the rest hold (``locality.rest_hold``) on
the real pair, confirmed on the three stylized pairs;
the locality pin (``locality.mobility``) on the real pair, confirmed on the
three stylized pairs; the gain's smoothness ladder (``style.GAIN_SMOOTHNESS_LADDER``)
on makehuman_stiff, only checked harmless on the other three (not confirmed);
the blend's cross-validation scored on gradients per region
(``method._gradient_scores``) on makehuman_stylized's learning curve,
confirmed at K = 8 on the other three (ict_stylized's K = 16: 0.127 -> 0.131 mm), and those
scores credited to the regions whose weights act on each triangle (``method._acting_shares``,
``_acting_shrinkage``) on makehuman_stylized's curve (K = 16 0.194 -> 0.181 mm, K = 8 level),
confirmed at K = 8 and 16 on the other three (level within 0.1%; ict_stylized K = 16 0.1307 ->
0.1304 mm); the locality applied once for the mapped methods (``options.localize_once``) checked
on all four (ratios within +0.003, every rest region within the zero shape's + 0.01 mm);
the confidence's R^2 and coverage rule
(``engine/confidence.py``) on makehuman_stylized and ict_stylized, confirmed
on makehuman_stiff and the real pair.

Methods: ``transfer`` (plain deformation transfer with the locality rule),
``published`` (the paper's method with the locality rule every method has:
``MethodOptions.published()``) and ``default`` (what ``generate`` writes).

Per pair and method: RMS over all points (mm, mean over held-out shapes),
ratio to plain transfer, cosine, peak ratio, shapes more than 10% worse than
transfer, excess flips, rest-region RMS (and the zero shape's), the method's
wall seconds (and the pair's evaluation CPU seconds); for the default also the
confidence labels and how many shapes labelled "better" are in fact more than
10% worse than transfer; then the learning curve K = 2, 4, 8, 16 (mean RMS on
the shapes outside the first 16 of the fixed order, ``jobs.evaluate.learning_curve``).
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = (ROOT / ".." / "shared" / "data").resolve()

from usdfacekey.jobs.evaluate import evaluate_pair, learning_curve, load_pair  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_evaluate import TRAIN  # noqa: E402  - the shared data's 8 training shapes, one list

PAIRS = {
    "makehuman_stylized": ("makehuman_head.usdc", "makehuman_stylized.usdc", None, "tuning"),
    "ict_stylized": ("ict_source.usdc", "ict_stylized.usdc", None, "tuning"),
    "makehuman_stiff": ("makehuman_head.usdc", "makehuman_stiff.usdc", None, "confirmation"),
    "real": ("ict_source.usdc", "makehuman_head.usdc", "markers_ict_makehuman.json", "confirmation"),
}
METHODS = ("transfer", "published", "mapped")


def rest_rms(block, held):
    """Mean over held-out shapes of the rest-region RMS (mm), NaN without a rest region."""
    values = [block[s]["rest"]["rms"] for s in held if "rest" in block.get(s, {})]
    return sum(values) / len(values) if values else float("nan")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", default=",".join(PAIRS))
    p.add_argument("--no-curve", action="store_true", help="skip the learning curve")
    p.add_argument("--methods", default=",".join(METHODS), help="subset of " + ",".join(METHODS))
    p.add_argument("--json", dest="json_out")
    args = p.parse_args(argv)
    methods = list(dict.fromkeys(["transfer"] + [m for m in args.methods.split(",") if m] + ["mapped"]))
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        p.error(f"unknown method(s) {', '.join(unknown)} (choose from {', '.join(METHODS)})")
    cache = tempfile.mkdtemp(prefix="bench_families_")
    rows, out = [], {}
    for name in [s for s in args.pairs.split(",") if s]:
        source, truth, markers, role = PAIRS[name]
        missing = [f for f in (source, truth, markers) if f and not (DATA / f).exists()]
        if missing:
            print(f"{name}: skipped: missing {', '.join(missing)} in {DATA}")
            continue
        pair = load_pair(str(DATA / source), str(DATA / truth), str(DATA / markers) if markers else None,
                         cache_path=str(Path(cache) / f"{name}.npz"))
        t0 = time.process_time()
        report, _ = evaluate_pair(pair, TRAIN, methods)
        held = report["held_out"]
        entry = {"role": role, "held_out": len(held), "training_exact": report["training_exact"],
                 "zero_rms": report["zero"]["summary"]["rms"], "zero_rest": rest_rms(report["zero"]["regions"], held)}
        base = report["methods"]["transfer"]["shapes"]
        for method in methods:
            m = report["methods"][method]
            s = m["summary"]
            e = {k: s.get(k) for k in ("rms", "rms_ratio", "cosine", "peak", "peak_vs_baseline", "worse10", "flips")}
            e["rest"] = rest_rms(m["regions"], held)
            e["seconds"] = m["time_s"]
            conf = m.get("confidence", {})
            if conf:
                labels = [("fallback" if c["fallback"] else c["label"]) for c in conf.values()]
                e["labels"] = {x: labels.count(x) for x in sorted(set(labels))}
                e["better_but_worse"] = sorted(n for n, c in conf.items() if c["label"] == "better"
                                               and m["shapes"][n]["rms"] > 1.1 * base[n]["rms"] + 1e-6)
            entry[method] = e
            rows.append((name, role, method, e))
        entry["evaluate_cpu_s"] = round(time.process_time() - t0, 2)
        if not args.no_curve:
            c = learning_curve(pair, TRAIN)
            entry["curve"] = {"counts": c["counts"], "rms": c["rms"], "transfer_rms": c["transfer_rms"]}
        out[name] = entry
        print(f"{name} ({role}): {len(held)} held out, training exact: {report['training_exact']}, "
              f"evaluate {entry['evaluate_cpu_s']:.1f} s CPU", flush=True)

    head = (f"{'pair':19s} {'role':12s} {'method':15s} {'rms mm':>7s} {'x tr':>6s} {'cosine':>7s} {'peak/tr':>7s} "
            f"{'>10%':>5s} {'flips':>6s} {'rest':>6s} {'zero rest':>9s} {'s':>6s}  confidence")
    print("\n" + head + "\n" + "-" * len(head))
    for name, role, method, e in rows:
        conf = ""
        if "labels" in e:
            conf = " ".join(f"{k} {v}" for k, v in e["labels"].items()) + \
                f"; 'better' but >10% worse: {len(e['better_but_worse'])}" + \
                (f" ({', '.join(e['better_but_worse'])})" if e["better_but_worse"] else "")
        print(f"{name:19s} {role:12s} {'default' if method == 'mapped' else method:15s} {e['rms']:7.3f} "
              f"{e['rms_ratio']:6.3f} {e['cosine']:7.4f} {e['peak_vs_baseline']:7.3f} {e['worse10']:5d} "
              f"{e['flips']:6d} {e['rest']:6.3f} {out[name]['zero_rest']:9.3f} {e['seconds']:6.2f}  {conf}")
    if not args.no_curve:
        print("\nlearning curve, default method (mean RMS mm on the shapes outside the first 16):")
        for name, entry in out.items():
            c = entry["curve"]
            print(f"  {name:19s} " + "  ".join(f"K={k}: {v:.3f}" for k, v in zip(c["counts"], c["rms"]))
                  + f"  (transfer {c['transfer_rms']:.3f})")
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(out, f, indent=1)
    print(json.dumps(out, sort_keys=True, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
