"""``usdfacekey generate SOURCE TARGET -o OUT``: the main job."""

from __future__ import annotations

import json
import time

from ..engine.options import GENERATE_METHODS
from ..errors import EXIT_OK, Diagnostics
from ..names import parse_names
from . import view as review
from .common import (
    add_cache_options,
    add_json_options,
    add_output_options,
    cache_choice,
    check_json_output,
    progress,
    write_json,
)

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.jobs.generate", "usdfacekey.usdio.validate", "usdfacekey.usdio.safety", "usdfacekey.usdio.write")


def add_parser(subparsers):
    g = subparsers.add_parser("generate", help="generate the target's missing key shapes into a new layer")
    g.add_argument("source", help="source character (.usd/.usda/.usdc) with the full shape set")
    g.add_argument("target", help="target character, with a few artist-made training shapes")
    g.add_argument("-o", "--output", required=True, help="new layer to write (.usda or .usdc)")
    g.add_argument("--method", choices=GENERATE_METHODS, default="mapped",
                   help="mapped (default): learned per-region mappings; transfer: plain "
                        "deformation transfer")
    g.add_argument("--weights", default="auto", metavar="auto|WEIGHTS.json",
                   help="region weights: automatic, or {shape: {region: {training: weight}}}")
    g.add_argument("--markers", metavar="MARKERS.json",
                   help="landmark pairs (different topology; default: facekey:marker* on the "
                        "target mesh)")
    add_cache_options(g, "OUT.facekey-corr.npz beside the output")
    g.add_argument("--region-primvar", metavar="NAME",
                   help="target's region primvar / GeomSubset family (default faceRegion)")
    g.add_argument("--mesh", metavar="PRIMPATH", help="target face mesh, if it has several")
    g.add_argument("--source-mesh", metavar="PRIMPATH", help="source face mesh, if it has several")
    g.add_argument("--shapes", metavar="NAME,...", help="generate only these source shapes")
    g.add_argument("--role", action="append", metavar="MESH=ROLE",
                   help="role of a secondary mesh (prim path or name; upperTeeth, lowerTeeth, teeth, gums, "
                        "tongue, eyeLeft, eyeRight, eyelashes, brows, none), e.g. Wolf3D_Teeth=teeth; repeatable")
    g.add_argument("--no-collision-guard", action="store_true",
                   help="whole characters: keep generated face vertices that go into the teeth or eyeballs "
                        "(only count them)")
    g.add_argument("--name-map", metavar="MAP.json",
                   help='explicit {"source shape": "target shape"} pairs, before the name rule (exact, then '
                        'exporter prefix and case ignored)')
    add_json_options(g)
    add_output_options(g)
    g.add_argument("--debug", action="store_true", help="show tracebacks")
    review.add_generate_option(g)
    return g


def run(args) -> int:
    # Deferred: the job loads pxr, numpy and scipy; the parser must not (start-up time).
    from ..jobs.generate import run as run_job
    from ..jobs.generate import save_result_layer
    from ..usdio.safety import guard_output
    from ..usdio.validate import preflight
    diag = Diagnostics(echo=progress)
    from ..usdio.character import parse_roles
    shapes = parse_names(args.shapes) if args.shapes else None
    roles = parse_roles(args.role)
    inputs = [args.source, args.target, args.markers, None if args.weights == "auto" else args.weights,
              args.name_map]
    # Before any work: the output path, then the same validation as `usdfacekey check`.
    guard_output(args.output, inputs, force=args.force, existing=False)
    review.check_review_animation_path(args.review_animation, [args.output, *inputs], args.force)
    cache = cache_choice(args, True)
    if args.json_file:
        check_json_output(args.json_file, inputs + [args.output], args.force)
    t_check = time.perf_counter()
    report = preflight(args.source, args.target, markers=args.markers, region_primvar=args.region_primvar,
                       source_mesh=args.source_mesh, target_mesh=args.mesh,
                       load_payloads=not args.no_payloads, method=args.method, shapes=shapes,
                       name_map=args.name_map)
    source_stage, target_stage = report.stages
    for w in report.warnings:      # one Diagnostics: every warning printed once and counted in the summary
        diag.warn(w.message, w.file, w.prim, w.code)
    check_seconds = time.perf_counter() - t_check
    write_path = guard_output(args.output, inputs, report.stages, force=args.force)
    review.check_review_animation_path(args.review_animation, [args.output, *inputs], args.force, report.stages)
    t = time.perf_counter()
    result = run_job(source_stage, target_stage, write_path, method=args.method, weights=args.weights,
                     markers=args.markers, region_primvar=args.region_primvar, target_mesh=args.mesh,
                     source_mesh=args.source_mesh, shapes=shapes, diagnostics=diag, progress=progress,
                     cache=cache, name_map=args.name_map, roles=roles,
                     collision_guard=not args.no_collision_guard)
    # Again just before writing: the output may have appeared meanwhile.
    write_path = guard_output(args.output, inputs, report.stages, force=args.force)
    save_result_layer(result.layer, write_path, cache)
    s = result.summary
    s["output"] = args.output
    s["timings"]["write"] = round(time.perf_counter() - t - sum(s["timings"].values()), 3)
    s["timings"]["check"] = round(check_seconds, 3)
    s["check"] = {"errors": 0, "warnings": len(report.warnings),
                  "warning_messages": [w.headline() for w in report.warnings],
                  "warning_codes": sorted({w.code for w in report.warnings})}
    progress(f"wrote {args.output}")
    if args.review_animation:
        s["review_animation"] = review.write_review_animation(args.output, args.review_animation,
                                                              mesh=args.mesh, inputs=inputs, force=args.force)
    if args.json_file:
        write_json(args.json_file, s, inputs + [args.output], args.force)
    if args.json:
        print(json.dumps(s, indent=2, sort_keys=True))
    else:
        meshes = s.get("secondary", {}).get("meshes", [])
        parts = (f"; {sum(len(m['generated']) for m in meshes)} shapes on "
                 f"{sum(bool(m['generated']) for m in meshes)} of {len(meshes)} secondary meshes") if meshes else ""
        print(f"{args.output}: {len(s['generated'])} shapes generated ({s['method']}) from "
              f"{len(s['training'])} training shapes ({', '.join(s['training']) or 'none'}), "
              f"{len(s['regions'])} regions, {s['warnings']} warnings{parts}")
        for m in meshes:
            print(f"  {m['mesh']} ({m['role'] or 'no role'}): {len(m['generated'])} shapes, {m['how']}")
        if "secondary" in s:
            c = s["secondary"]["collisions"]
            print(f"  new collisions: teeth {c['teeth_total']}, eyes {c['eyes_total']}")
    return EXIT_OK
