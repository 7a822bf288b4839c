"""Whole characters on ../shared/data: how well teeth, tongue and eyes follow, and collisions.

    python benchmarks/bench_secondary.py [--json OUT.json]

Runs from any folder. Three leave-out runs, as ``usdfacekey evaluate`` runs them
(the secondary meshes are scored by ``jobs.secondary_eval.evaluate_secondary``):

- ``real``: source ict_full_source.usdc, truth makehuman_full.usdc, markers
  markers_ict_makehuman.json, the 8 training shapes of makehuman_full_train.usdc
  (jawOpen also on the lower teeth and tongue); the other 43 face shapes held out;
- ``same``: source makehuman_full.usdc, truth makehuman_full.usdc trained on
  every shape except eyeLook* and jaw* (the 12 held out, on every mesh);
- ``face``: as ``real`` from the face-only ict_source.usdc (no source teeth or
  eyes: the lower teeth and tongue follow the face's jaw region in jaw* shapes).

Prints per mesh and held-out shape the RMS (mm) and, for rigid parts, the
rotation error (degrees), translation error (mm) and amplitude ratio
(largest point displacement, generated / artist); then the new collisions of
the generated set before and after the collision guard, the artist's own
set's, and the face RMS with and without the guard. Ends with one JSON line.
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

from usdfacekey.jobs.evaluate import evaluate_files  # noqa: E402
from usdfacekey.jobs.secondary_eval import format_secondary  # noqa: E402
from usdfacekey.usdio.read import read_character  # noqa: E402

TRAINING = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
            "mouthSmileLeft", "mouthSmileRight"]


def run_pair(name, source, truth, train, markers, cache):
    t0 = time.perf_counter()
    report, _, _ = evaluate_files(str(source), str(truth), train, markers=markers, cache_path=cache, variants="")
    seconds = time.perf_counter() - t0
    block = report["secondary"]
    print(f"== {name}: {Path(source).name} -> {Path(truth).name}, {len(train)} training, "
          f"{len(report['held_out'])} held out ({seconds:.1f} s)")
    print(format_secondary(block))
    f = block["face_rms_mm"]
    print(f"  face RMS: {f['mapped']:.3f} mm without the collision guard, {f['mapped_with_collision_guard']:.3f} with")
    teeth = {n: r for path, m in block["meshes"].items() if m["role"] == "lowerTeeth" for n, r in m["shapes"].items()
             if r["generated"]}
    eyes = {f"{path.rsplit('/', 1)[-1]}:{n}": r for path, m in block["meshes"].items()
            if m["role"] in ("eyeLeft", "eyeRight") for n, r in m["shapes"].items()}
    return {"held_out": len(report["held_out"]), "seconds": round(seconds, 1),
            "lower_teeth": {n: {k: round(r[k], 3) for k in ("rms_mm", "rotation_error_deg", "translation_error_mm",
                                                           "amplitude_ratio") if r.get(k) is not None}
                            for n, r in teeth.items()},
            "eyes_max_rotation_error_deg": round(max((r["rotation_error_deg"] for r in eyes.values()), default=0), 3),
            "eyes_generated": sum(r["generated"] for r in eyes.values()),
            "collisions": {"generated": {k: block["collisions"][k] for k in ("teeth_total", "eyes_total")},
                           "before_guard": block["collisions"].get("before_guard"),
                           "artist": block["artist_collisions"]},
            "face_rms_mm": {k: round(v, 4) for k, v in f.items()}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="OUT.json")
    args = parser.parse_args(argv)
    full = DATA / "makehuman_full.usdc"
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        markers, cache = str(DATA / "markers_ict_makehuman.json"), str(Path(tmp) / "corr.npz")
        out["real"] = run_pair("real", DATA / "ict_full_source.usdc", full, TRAINING, markers, cache)
        out["face"] = run_pair("face", DATA / "ict_source.usdc", full, TRAINING, markers, cache)
        names = read_character(str(full)).shape_names
        train = [n for n in names if not n.startswith(("eyeLook", "jaw"))]
        out["same"] = run_pair("same", full, full, train, None, None)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, sort_keys=True))
    print(json.dumps(out, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
