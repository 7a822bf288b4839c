"""Leave-out evaluation of generated key shapes against an artist's full set.

    report = evaluate_files("source.usdc", "truth.usdc", train=["jawOpen", ...])

The TRUTH character has a full artist-made shape set. Every TRUTH shape not
in ``train`` is hidden; the hidden shapes are generated from the source with
plain deformation transfer (``transfer``), the default method (``mapped``,
what ``usdfacekey generate`` does) and any variants asked for, and each is
compared with the artist's shape by :mod:`usdfacekey.evaluation` (per shape
and per region: RMS over all points in mm = the headline, mean over moving
points, leak, cosine, peak-motion ratio, excess flipped triangles). The zero
shape (no motion) is scored for scale. Training shapes must come out exactly
the artist's; the report says whether they do.

Reading and the source -> target correspondence come from
:mod:`usdfacekey.jobs.prepare`, as for ``generate``, so same and different
topologies are evaluated the same way ``generate`` runs.

Learning curve (:func:`learning_curve`): mean held-out error against the
number of training shapes K = 0, 2, 4, 8, 16, training on the first K shapes
of a fixed order (the ``--train`` list in its given order, then the other
truth shapes alphabetically) and scoring on the shapes outside the first 16,
so every K is scored on the same shapes. K = 0 is plain transfer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..engine import metrics as ev
from ..engine.method import generate_shapes
from ..engine.options import DEFAULT_VARIANTS, VARIANTS
from ..engine.transfer import TransferSolver
from ..errors import Diagnostics, UsdFaceKeyError
from ..names import parse_names
from ..regions import DEFAULT_SEGMENTER
from ..usdio.read import Character
from .contacts import contacts_for
from .prepare import PreparedPair, fade_generated, read_pair, relate_pair
from .regions import segment_pair
from .secondary_eval import evaluate_secondary, format_secondary

CURVE_COUNTS = (0, 2, 4, 8, 16)


@dataclass
class Pair:
    """A source and a truth character read and prepared for the engine."""

    source: Character
    truth: Character
    source_points: np.ndarray         # in the target's frame and units
    source_offsets: np.ndarray        # (k, n_s, 3), k = len(names)
    names: list                       # source shapes that the truth also has
    correspondence: dict
    triangle_regions: np.ndarray
    region_names: list
    solver: TransferSolver
    timings: dict = field(default_factory=dict)
    corr: object = None               # usdfacekey.correspondence.Correspondence, None = same topology
    to_target: object = None          # source offsets -> target frame and units
    prepared: PreparedPair | None = None
    _delta: object = None             # across topologies: generate's re-pinning shift (k, n_t, 3)
    _plain: object = None             # ... and the re-pinned plain transfers
    contacts: object = None           # (source, target) engine.contacts.Contacts

    def truth_offsets(self, names):
        return np.stack([self.truth.shape(n).offsets for n in names]) if names else \
            np.zeros((0, self.truth.point_count, 3))


def load_pair(source, truth, markers=None, source_mesh=None, truth_mesh=None, region_primvar=None,
              diagnostics=None, progress=None, require_common=True, read_target_regions=True,
              cache_path=None) -> Pair:
    """Read both characters, correspondence and solver (everything the variants share)."""
    diag = diagnostics if diagnostics is not None else Diagnostics()
    t0 = time.perf_counter()
    src, tru = read_pair(source, truth, source_mesh=source_mesh, target_mesh=truth_mesh,
                         region_primvar=region_primvar, diagnostics=diag, progress=progress,
                         target_role="truth" if require_common else "target",
                         read_target_regions=read_target_regions)
    timings = {"read": time.perf_counter() - t0}
    names = [n for n in src.shape_names if n in set(tru.shape_names)]
    if not names and require_common:
        raise UsdFaceKeyError("the truth has no shape named like a source shape: nothing to evaluate",
                              file=tru.file, prim_path=tru.mesh_path, code="usage")
    prepared = relate_pair(src, tru, markers, cache_path, diag, progress)
    timings["correspond"] = prepared.timings["correspond"]
    offsets = np.stack([prepared.to_target(src.shape(n).offsets) for n in names]) if names else \
        np.zeros((0, src.point_count, 3))
    t2 = time.perf_counter()
    solver = TransferSolver(tru.points, tru.mesh.triangles)
    timings["factor"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    contacts = contacts_for(src, tru, prepared.source_points, prepared.markers, prepared.corr is None)
    timings["contacts"] = time.perf_counter() - t3
    return Pair(src, tru, prepared.source_points, offsets, names, prepared.engine_correspondence,
                tru.triangle_regions, list(tru.region_names), solver, timings, prepared.corr, prepared.to_target,
                prepared=prepared, contacts=contacts)


def check_training(pair: Pair, train):
    train = list(dict.fromkeys(parse_names(train)))
    missing_truth = [n for n in train if n not in set(pair.truth.shape_names)]
    missing_source = [n for n in train if n not in set(pair.source.shape_names)]
    if missing_truth:
        raise UsdFaceKeyError(f"--train names shapes the truth does not have: {', '.join(missing_truth)}",
                              file=pair.truth.file, prim_path=pair.truth.mesh_path, code="usage")
    if missing_source:
        raise UsdFaceKeyError(f"--train names shapes the source does not have: {', '.join(missing_source)}",
                              file=pair.source.file, prim_path=pair.source.mesh_path, code="usage")
    return train


def run_variant(pair: Pair, variant: str, train, triangle_regions=None, region_names=None):
    """Generate every shape of ``pair.names`` with one variant; returns (MethodResult, seconds).

    Across topologies target parts the source lacks are faded to rest exactly as
    ``generate`` does (``jobs.prepare.fade_generated``). Training shapes always stay
    the artist's.
    """
    if variant not in VARIANTS:
        raise UsdFaceKeyError(f"unknown variant '{variant}' (choose from {', '.join(VARIANTS)})", code="usage")
    training = {n: pair.truth.shape(n).offsets for n in train}
    regions = pair.triangle_regions if triangle_regions is None else triangle_regions
    rnames = pair.region_names if region_names is None else region_names
    t0 = time.perf_counter()
    result = generate_shapes(pair.truth.points, pair.truth.mesh.triangles, pair.source_points,
                             pair.source.mesh.triangles, pair.source_offsets, pair.names, training,
                             regions, rnames, solver=pair.solver, options=VARIANTS[variant],
                             contacts=pair.contacts, **pair.correspondence)
    if pair.corr is not None:
        result.offsets = fade_generated(pair.corr, result.offsets, pair.names, training)
        result.transfer = pair.corr.fade_uncovered(np.asarray(result.transfer))
    return result, time.perf_counter() - t0


def score(pair: Pair, pred, true, names) -> ev.Evaluation:
    """``evaluation.evaluate`` with per-region figures, flips computed once per shape (fast)."""
    points, triangles = pair.truth.points, pair.truth.mesh.triangles
    mpu = pair.truth.meters_per_unit
    e = ev.evaluate(pred, true, names, mpu, rest_points=points, triangles=triangles)
    if len(pair.region_names) < 2:
        return e
    flipped = ev.flipped_triangles(points, triangles, np.stack([pred, true]))   # (2, k, m)
    excess = flipped[0] & ~flipped[1]
    masks = []
    for r, region in enumerate(pair.region_names):
        tri = pair.triangle_regions == r
        pts = np.zeros(len(points), dtype=bool)
        pts[triangles[tri].ravel()] = True
        if pts.any():
            masks.append((region, pts, tri))
    for i, name in enumerate(names):
        e.regions[name] = {}
        for region, pts, tri in masks:
            m = ev.shape_metrics(pred[i], true[i], mpu, point_mask=pts)
            m["flips"] = int(excess[i][tri].sum())
            e.regions[name][region] = m
    return e


def _evaluation_dict(e: ev.Evaluation, baseline: ev.Evaluation | None):
    return {"mean": e.mean, "summary": ev.summary(e, baseline), "shapes": e.shapes, "regions": e.regions}


def evaluate_pair(pair: Pair, train, variants=DEFAULT_VARIANTS, regions=None, progress=None):
    """Leave-out evaluation; returns the JSON-able report and ``{variant: offsets (k, n, 3)}``.

    ``regions``: ``(triangle_regions, region_names)`` the methods use instead of
    the truth's (e.g. automatic regions); figures are always given per the
    truth's own regions.
    """
    say = progress or (lambda msg: None)
    train = check_training(pair, train)
    variants = list(dict.fromkeys(["transfer", "mapped"] + [v for v in parse_names(variants)]))
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise UsdFaceKeyError(f"unknown variant(s) {', '.join(unknown)} (choose from {', '.join(VARIANTS)})",
                              code="usage")
    held = [n for n in pair.names if n not in set(train)]
    if not held:
        raise UsdFaceKeyError("every shape is a training shape: nothing is held out", code="usage")
    index = [pair.names.index(n) for n in held]
    train_index = {n: pair.names.index(n) for n in train}
    true = pair.truth_offsets(held)
    mpu = pair.truth.meters_per_unit
    tri_regions, region_names = regions if regions is not None else (None, None)
    evaluations, predictions, report_methods = {}, {}, {}
    for variant in variants:
        say(f"generating {len(held)} held-out shapes ({variant}) from {len(train)} training shapes")
        result, seconds = run_variant(pair, variant, train, tri_regions, region_names)
        offsets = np.asarray(result.offsets)
        exact = max((float(np.abs(offsets[i] - pair.truth.shape(n).offsets).max()) * 1000.0 * mpu
                     for n, i in train_index.items()), default=0.0)
        e = score(pair, offsets[index], true, held)
        evaluations[variant] = e
        predictions[variant] = offsets
        report_methods[variant] = {"options": VARIANTS[variant].as_dict(), "time_s": round(seconds, 3),
                                   "training_max_error_mm": exact, "training_exact": exact == 0.0,
                                   "guards": {k: (int(v) if float(v).is_integer() else float(v))
                                              for k, v in result.guards.items()},
                                   "contacts_corrected": sorted(
                                       n for n, entry in result.contacts.items() if not n.startswith("_")
                                       and any(v["samples"] for v in entry.values())),
                                   "confidence": {n: c for n, c in result.confidence.items() if n in held}}

    if pair.contacts is not None:
        say("contact checks")
        report_contacts = ev.contact_checks(pair.names, held, predictions, pair.truth_offsets(pair.names),
                                            pair.truth.points, pair.contacts[1], mpu, pair.source_points,
                                            pair.source_offsets, pair.contacts[0])
        report_contacts["features"] = {side: c.summary(points, mpu) for side, c, points in
                                       (("source", pair.contacts[0], pair.source_points),
                                        ("target", pair.contacts[1], pair.truth.points))}
    zero = score(pair, np.zeros_like(true), true, held)
    base = evaluations["transfer"]
    for variant, e in evaluations.items():
        report_methods[variant].update(_evaluation_dict(e, base))
    report = {
        "contacts": report_contacts if pair.contacts is not None else None,
        "source": pair.source.file, "truth": pair.truth.file,
        "meters_per_unit": mpu, "units": "mm",
        "training": train, "held_out": held,
        "regions": {"names": pair.region_names, "faces": pair.truth.region_face_counts(),
                    "used_by_methods": "truth" if regions is None else "given",
                    "method_region_names": list(region_names) if regions is not None else pair.region_names},
        "zero": _evaluation_dict(zero, base),
        "methods": report_methods,
        "training_exact": all(m["training_exact"] for m in report_methods.values()),
        "timings": {k: round(v, 3) for k, v in pair.timings.items()},
    }
    return report, predictions


def curve_order(pair: Pair, train):
    """The fixed order of the learning curve: ``train`` as given, then the rest alphabetically."""
    train = check_training(pair, train)
    return train + sorted(n for n in pair.names if n not in set(train))


def learning_curve(pair: Pair, train, counts=CURVE_COUNTS, variant="mapped", progress=None):
    """Mean held-out RMS (mm) of ``variant`` and of transfer against the number of training shapes."""
    say = progress or (lambda msg: None)
    order = curve_order(pair, train)
    top = min(max(counts), len(order) - 1)
    counts = [c for c in counts if c <= top]
    held = [n for n in pair.names if n not in set(order[:top])]
    index = [pair.names.index(n) for n in held]
    true = pair.truth_offsets(held)
    mpu = pair.truth.meters_per_unit
    kw = dict(rest_points=pair.truth.points, triangles=pair.truth.mesh.triangles)
    out = {"order": order[:top], "counts": counts, "held_out": held, "variant": variant,
           "rms": [], "cosine": [], "transfer_rms": None}
    transfer, _ = run_variant(pair, "transfer", [])
    base = ev.evaluate(np.asarray(transfer.offsets)[index], true, held, mpu, **kw)
    out["transfer_rms"] = base.mean["rms"]
    out["zero_rms"] = ev.zero_shape(true, held, mpu, **kw).mean["rms"]
    for c in counts:
        say(f"learning curve: {c} training shapes")
        if c == 0:
            e = base
        else:
            result, _ = run_variant(pair, variant, order[:c])
            e = ev.evaluate(np.asarray(result.offsets)[index], true, held, mpu, **kw)
        out["rms"].append(e.mean["rms"])
        out["cosine"].append(e.mean["cosine"])
    return out


def evaluate_files(source, truth, train, markers=None, variants=DEFAULT_VARIANTS, auto_regions=False,
                   region_count=None, progress=None, region_algorithm=None, **read_kwargs):
    """Read, evaluate; returns ``(report, pair, predictions)``.

    ``read_kwargs`` go to :func:`load_pair` (``cache_path``, ``region_primvar``, ...).
    """
    pair = load_pair(source, truth, markers, progress=progress, **read_kwargs)
    regions = None
    if auto_regions:
        t0 = time.perf_counter()
        seg = segment_pair(pair.prepared, pair.solver, region_count, region_algorithm or DEFAULT_SEGMENTER)
        regions = (seg.face_regions[pair.truth.mesh.triangle_face], seg.region_names)
        pair.timings["regions"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    report, predictions = evaluate_pair(pair, train, variants, regions=regions, progress=progress)
    report["timings"]["evaluate"] = round(time.perf_counter() - t0, 3)
    if auto_regions:
        report["regions"]["used_by_methods"] = "automatic"
    if pair.truth.secondary:   # whole character: teeth, tongue, eyes scored too
        report["secondary"] = score_secondary(pair, report, predictions)
    return report, pair, predictions


def score_secondary(pair: Pair, report, predictions) -> dict:
    """``jobs.secondary.evaluate_secondary`` on the default method's face, plus the guard's effect on the face."""
    held = report["held_out"]
    offsets = np.asarray(predictions["mapped"])
    face = {n: offsets[pair.names.index(n)] for n in held}
    block = evaluate_secondary(pair.prepared, report["training"], held, face)
    guarded = block.pop("guarded_face")
    true = pair.truth_offsets(held)
    mpu = pair.truth.meters_per_unit
    unguarded = ev.evaluate(np.stack([face[n] for n in held]), true, held, mpu).mean["rms"]
    after = ev.evaluate(np.stack([guarded[n] for n in held]), true, held, mpu).mean["rms"]
    block["face_rms_mm"] = {"mapped": unguarded, "mapped_with_collision_guard": after}
    return block


def format_table(report) -> str:
    """The readable stdout table: one summary row per method, then per shape and per region."""
    lines = []
    held, methods = report["held_out"], report["methods"]
    lines.append(f"{len(held)} held-out shapes, {len(report['training'])} training "
                 f"({', '.join(report['training'])}); errors in mm")
    lines.append(f"training shapes exact: {'yes' if report['training_exact'] else 'NO'}")
    head = f"{'method':22s} {'rms':>7s} {'x tr':>6s} {'moving':>7s} {'leak':>7s} {'cosine':>7s} " \
           f"{'peak':>6s} {'>10%':>5s} {'flips':>6s} {'time s':>7s}"
    lines += ["", head, "-" * len(head)]
    rows = [("zero", report["zero"]["summary"], None)] + [(v, m["summary"], m["time_s"]) for v, m in methods.items()]
    for name, s, t in rows:
        lines.append(f"{name:22s} {s['rms']:7.3f} {s.get('rms_ratio', float('nan')):6.2f} {s['moving']:7.3f} "
                     f"{s['leak']:7.3f} {s['cosine']:7.3f} {s['peak']:6.2f} {s.get('worse10', 0):5d} "
                     f"{s['flips']:6d} {'' if t is None else f'{t:7.2f}'}")
    names = list(methods)
    lines += ["", "per shape: RMS mm (cosine)"]
    lines.append(f"{'shape':22s} {'zero':>7s} " + " ".join(f"{v:>16s}" for v in names))
    for shape in held:
        cells = " ".join(f"{methods[v]['shapes'][shape]['rms']:7.3f} ({methods[v]['shapes'][shape]['cosine']:5.2f})"
                         .rjust(16) for v in names)
        lines.append(f"{shape:22s} {report['zero']['shapes'][shape]['rms']:7.3f} {cells}")
    lines += format_contacts(report, names)
    regions = report["regions"]["names"]
    if len(regions) > 1 and held and methods["transfer"]["regions"]:
        lines += ["", "per region: mean over held-out shapes of RMS mm"]
        lines.append(f"{'region':22s} {'zero':>7s} " + " ".join(f"{v:>16s}" for v in names))
        for r in regions:
            def mean(block):
                vals = [block[s][r]["rms"] for s in held if r in block.get(s, {})]
                return float(np.mean(vals)) if vals else float("nan")
            lines.append(f"{r:22s} {mean(report['zero']['regions']):7.3f} "
                         + " ".join(f"{mean(methods[v]['regions']):16.3f}" for v in names))
    if "secondary" in report:
        lines.append(format_secondary(report["secondary"]))
        f = report["secondary"]["face_rms_mm"]
        lines.append(f"  face RMS with the collision guard: {f['mapped_with_collision_guard']:.3f} mm "
                     f"(without: {f['mapped']:.3f})")
    return "\n".join(lines)


def format_contacts(report, methods) -> list:
    """Lines of the contact table: per check the lid gap / lip opening in mm of the source, each
    method and the artist, with crossings in brackets; then the excess crossings per method."""
    contacts = report.get("contacts")
    if not contacts or not contacts["checks"]:
        if contacts is not None:
            missing = [f"{side} {name}" for side, feats in contacts["features"].items()
                       for name, f in feats.items() if not f["found"]]
            return ["", "contacts: no check to report" + (f" (not found: {', '.join(missing)})" if missing else "")]
        return []
    cols = ["source"] + list(methods) + ["artist"]
    lines = ["", "contacts: lid gap (eyes, >= 0) / lip opening (lips) in mm [crossed samples of 15]"]
    lines.append(f"{'check':30s} " + " ".join(f"{c:>16s}" for c in cols))
    for label, entry in contacts["checks"].items():
        cells = []
        for c in cols:
            v = entry.get(c)
            cells.append(f"{'-':>16s}" if v is None else f"{v['figure']:8.2f} [{v['crossings']:2d}]".rjust(16))
        lines.append(f"{label:30s} " + " ".join(cells))
    lines.append(f"{'excess crossings (all shapes)':30s} {'':>16s} "
                 + " ".join(f"{contacts['excess_crossings'].get(c, 0):16d}" for c in cols[1:]))
    return lines
