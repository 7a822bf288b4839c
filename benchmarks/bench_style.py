"""Leave-out evaluation of transfer, the published blend and the learned style models.

    PYTHONPATH=. python benchmarks/bench_style.py [--pairs style,random,outlier,split-a,split-b]
        [--variants transfer,published,default]

Pairs (all on the MakeHuman mesh, identity correspondence, 8 training shapes):

- ``style``: source makehuman_head -> target makehuman_stylized_train, truth
  makehuman_stylized (a character with a consistent style);
- ``identity``: source makehuman_head -> target makehuman_head_train, truth
  makehuman_head (transfer is the truth: any learned style must not hurt);
- ``random``: like identity, but every shape (training and held out) is the
  source shape times its OWN random smooth gain field and rotated by its own
  random small rotation (seeded): artist differences that are inconsistent
  across expressions, as on the real ICT -> MakeHuman pair;
- ``outlier``: like identity, but one training shape (jawOpen) is the artist's
  scaled by 1.5 and rotated 10 degrees about x; the held-out truth is unchanged.
- ``split-a`` / ``split-b``: the style pair with the 43 held-out shapes split
  in two fixed halves (alphabetical order, even / odd): constants were chosen
  on ``split-a`` (and ``random``) and confirmed on ``split-b`` (and ``outlier``).
  Generated once with the style pair and scored on each half.

A shape counts as more than 10% worse than its plain transfer when its RMS
exceeds 1.1x the transfer's plus ``NOISE_MM`` (1e-6 mm, solver noise).

Prints a table per pair and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from shared_data import load_face  # noqa: E402

from usdfacekey.engine import metrics as ev  # noqa: E402
from usdfacekey.engine.mesh import TriangleMesh  # noqa: E402
from usdfacekey.engine.method import generate_shapes  # noqa: E402
from usdfacekey.engine.options import MethodOptions  # noqa: E402
from usdfacekey.engine.style import vertex_laplacian  # noqa: E402
from usdfacekey.engine.transfer import TransferSolver  # noqa: E402

TRAIN = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
         "mouthSmileLeft", "mouthSmileRight"]

#: name -> generate_shapes keyword arguments
VARIANTS = {
    "transfer": dict(method="transfer"),
    "published": dict(method="mapped", style="none", weight_model="auto", soft_rings=0, blend_shrink=False),
    "published-log-soft2": dict(method="mapped", style="none", weight_model="auto", rotation_blend="log",
                                soft_rings=2, blend_shrink=False),
    "published-shrunk": dict(method="mapped", style="none", weight_model="auto", soft_rings=0, blend_shrink=True),
    "published-r2": dict(method="mapped", style="none", weight_model="auto-r2", soft_rings=0, blend_shrink=False),
    "published-logw": dict(method="mapped", style="none", weight_model="log", soft_rings=0, blend_shrink=False),
    "published-source": dict(method="mapped", style="none", weight_model="source", soft_rings=0,
                             blend_shrink=False),
    "gain": dict(method="styled", style="gain"),
    "linear": dict(method="styled", style="linear"),
    "affine": dict(method="styled", style="affine"),
    "gain+published": dict(method="mapped", style="gain", weight_model="auto", soft_rings=0, blend_shrink=False),
    "gain+published-shrunk": dict(method="mapped", style="gain", weight_model="auto", soft_rings=0,
                                  blend_shrink=True),
    "affine+published-shrunk": dict(method="mapped", style="affine", weight_model="auto", soft_rings=0,
                                    blend_shrink=True),
    "gain+published-r2": dict(method="mapped", style="gain", blend_shrink=True, weight_model="auto-r2",
                              soft_rings=0),
    "gain+published-r2-log-soft2": dict(method="mapped", style="gain", blend_shrink=True, weight_model="auto-r2",
                                        rotation_blend="log", soft_rings=2),
    "gain+published-logw": dict(method="mapped", style="gain", blend_shrink=True, weight_model="log",
                                soft_rings=0),
    "default": dict(),   # generate_shapes defaults: gain style + R^2-gated published blend, soft 2 rings, CV shrinkage
}


def rotation_x(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def smooth_noise(rng, laplacian, n, iterations=30):
    adjacency = -laplacian.copy()
    adjacency.setdiag(0)
    adjacency = adjacency + adjacency.__class__(np.eye(1)).__class__((n, n))  # keep type
    field = rng.normal(size=n)
    deg = np.asarray((-laplacian).sum(axis=1)).ravel() * 0 + laplacian.diagonal()
    for _ in range(iterations):
        field = 0.5 * field + 0.5 * ((laplacian.diagonal() * field - laplacian @ field) / np.maximum(deg, 1))
    field -= field.mean()
    return field / max(field.std(), 1e-12)


def load_pair(pair: str):
    """(source Face, target points, counts, indices, regions, training dict, truth dict, mpu)."""
    if pair in ("style", "split-a", "split-b"):
        src = load_face("makehuman_head.usdc")
        tgt = load_face("makehuman_stylized_train.usdc")
        tru = load_face("makehuman_stylized.usdc")
        truth = {n: tru.shape(n) for n in tru.names}
    else:
        src = load_face("makehuman_head.usdc")
        tgt = load_face("makehuman_head_train.usdc")
        truth = {n: src.shape(n) for n in src.names}
    tm = TriangleMesh.from_polygons(tgt.points, tgt.counts, tgt.indices)
    if pair == "random":
        lap = vertex_laplacian(tm.triangles, len(tgt.points))
        center = tgt.points.mean(axis=0)
        for i, name in enumerate(src.names):
            rng = np.random.default_rng(1000 + i)
            gain = 1.0 + 0.35 * smooth_noise(rng, lap, len(tgt.points))
            angles = rng.normal(scale=8.0, size=3)
            rot = rotation_x(angles[0])
            truth[name] = (gain[:, None] * src.shape(name)) @ rot.T
        _ = center
    if pair == "outlier":
        truth_train = dict(truth)
        truth_train["jawOpen"] = 1.5 * truth["jawOpen"] @ rotation_x(10.0).T
        training = {n: truth_train[n] for n in TRAIN}
    else:
        training = {n: (tgt.shape(n) if pair in ("style", "split-a", "split-b", "identity") else truth[n])
                    for n in TRAIN}
    held = [n for n in src.names if n not in TRAIN]
    if pair == "split-a":
        held = sorted(held)[0::2]
    elif pair == "split-b":
        held = sorted(held)[1::2]
    return src, tgt, tm, training, truth, held


#: Differences below this (mm RMS) are solver noise: a shape is not "worse" by them
#: (on the outlier proxy plain transfer is exact to ~1e-14 mm).
NOISE_MM = 1e-6


def _held_subsets(pair: str, held: list, wanted: list) -> dict:
    """Held-out subsets evaluated from one generation (split-a/b reuse the style pair's)."""
    if pair == "style":
        subsets = {"style": held, "split-a": sorted(held)[0::2], "split-b": sorted(held)[1::2]}
        return {name: subsets[name] for name in subsets if name in wanted}
    return {pair: held}


def run_pair(pair: str, variants: list[str], wanted: list[str] | None = None):
    """Generate once per variant and score every requested subset of held-out shapes."""
    start = time.perf_counter()
    src, tgt, tm, training, truth, held = load_pair(pair)
    regions = tgt.face_regions[tm.triangle_face]
    solver = TransferSolver(tgt.points, tm.triangles)
    subsets = _held_subsets(pair, held, wanted or [pair])
    kw = dict(rest_points=tgt.points, triangles=tm.triangles)
    results, timing, extra = {s: {} for s in subsets}, {}, {}
    for name in ["transfer"] + [v for v in variants if v != "transfer"]:
        t0 = time.perf_counter()
        res = generate_shapes(tgt.points, tm.triangles, src.points, tm.triangles, src.offsets, src.names,
                              training, regions, tgt.region_names, solver=solver,
                              options=MethodOptions(**VARIANTS[name]))
        timing[name] = time.perf_counter() - t0
        exact = max(float(np.abs(res.offsets[src.names.index(n)] - training[n]).max()) for n in training)
        extra[name] = {"training_exact": exact == 0.0, "alpha": res.learned.get("alpha_global")}
        for sub, names in subsets.items():
            index = [src.names.index(n) for n in names]
            true = np.stack([truth[n] for n in names])
            results[sub][name] = ev.evaluate(res.offsets[index], true, names, tgt.meters_per_unit, **kw)
    total = time.perf_counter() - start
    out = []
    for sub, names in subsets.items():
        true = np.stack([truth[n] for n in names])
        zero = ev.zero_shape(true, names, tgt.meters_per_unit, **kw)
        base = results[sub]["transfer"]
        rows = {"zero": ev.summary(zero, base)}
        for name, e in results[sub].items():
            rows[name] = ev.summary(e, base)
            a, b = e.column("rms"), base.column("rms")
            rows[name]["worse10"] = int(np.sum(a > 1.10 * b + NOISE_MM))
            rows[name].update(time_s=timing[name], **extra[name])
        print(f"\n== {sub}: {len(names)} held-out shapes, {len(training)} training; "
              f"all variants generated + scored in {total:.1f} s")
        print(f"{'method':22s} {'rms mm':>7s} {'x tr':>6s} {'moving':>7s} {'leak':>6s} {'cosine':>7s} "
              f"{'peak':>6s} {'pk/tr':>6s} {'>10%':>5s} {'flips':>5s} {'alpha':>5s} {'gen s':>5s}")
        for name, row in rows.items():
            alpha = row.get("alpha")
            print(f"{name:22s} {row['rms']:7.3f} {row.get('rms_ratio', float('nan')):6.3f} {row['moving']:7.3f} "
                  f"{row['leak']:6.3f} {row['cosine']:7.4f} {row['peak']:6.3f} "
                  f"{row.get('peak_vs_baseline', float('nan')):6.3f} {row.get('worse10', 0):5d} "
                  f"{row['flips']:5d} {'' if alpha is None else f'{alpha:.2f}':>5s} {row.get('time_s', 0):5.1f}")
        sys.stdout.flush()
        out.append({"pair": sub, "held_out": len(names), "seconds": total, "methods": rows})
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", default="style,random,outlier,split-a,split-b")
    parser.add_argument("--variants", default="transfer,published,default")
    args = parser.parse_args(argv)
    wanted = args.pairs.split(",")
    families = []
    for p in wanted:   # split-a / split-b are scored from the style pair's generation
        family = "style" if p in ("split-a", "split-b") else p
        if family not in families:
            families.append(family)
    out = [row for f in families for row in run_pair(f, args.variants.split(","), wanted)]
    print(json.dumps({"benchmark": "bench_style", "pairs": out}, default=float), flush=True)


if __name__ == "__main__":
    main()
