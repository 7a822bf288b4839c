"""``usdfacekey regions SOURCE TARGET -o OUT``: automatic face regions as a new layer."""

from __future__ import annotations

import json

from ..errors import Diagnostics, UsdFaceKeyError
from ..regions import DEFAULT_SEGMENTER, SEGMENTERS
from .common import (
    add_cache_options,
    add_json_options,
    add_output_options,
    cache_choice,
    check_json_output,
    clean_json,
    progress,
    write_json,
)

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.jobs.regions",)


def add_parser(subparsers):
    r = subparsers.add_parser("regions", help="segment the target's faces by how they move; new layer")
    r.add_argument("source", help="source character with the full shape set")
    r.add_argument("target", help="target character to segment")
    r.add_argument("-o", "--output", required=True, help="new layer to write (.usda or .usdc)")
    r.add_argument("--markers", metavar="MARKERS.json", help="landmark pairs (different topology)")
    r.add_argument("--count", type=int, default=None, metavar="N",
                   help="motion clusters before the left/right split (default 6)")
    add_cache_options(r, "none")
    r.add_argument("--mesh", metavar="PRIMPATH", help="target face mesh, if it has several")
    r.add_argument("--source-mesh", metavar="PRIMPATH", help="source face mesh, if it has several")
    r.add_argument("--algorithm", choices=tuple(SEGMENTERS), default=DEFAULT_SEGMENTER,
                   help="; ".join(f"{name}: {SEGMENTERS[name][2]}" for name in SEGMENTERS)
                   + f" (default {DEFAULT_SEGMENTER})")
    r.add_argument("--region-primvar", "--primvar", dest="primvar", default="faceRegion", metavar="NAME",
                   help="region primvar to author (default faceRegion; --primvar is the old spelling)")
    add_json_options(r)
    add_output_options(r)
    r.add_argument("--debug", action="store_true", help="show tracebacks")
    return r


def run(args) -> int:
    from ..jobs.regions import regions_file  # deferred: pxr, numpy, scipy (start-up time)
    if args.count is not None and args.count < 1:
        raise UsdFaceKeyError("--count must be at least 1", code="usage")
    diag = Diagnostics(echo=progress)
    inputs = [args.source, args.target, args.markers]
    if args.json_file:
        check_json_output(args.json_file, inputs + [args.output], args.force)
    summary = regions_file(args.source, args.target, args.output, markers=args.markers, count=args.count,
                           primvar=args.primvar, diagnostics=diag, progress=progress,
                           cache_path=cache_choice(args, None) or None, algorithm=args.algorithm,
                           force=args.force, target_mesh=args.mesh, source_mesh=args.source_mesh,
                           load_payloads=not args.no_payloads)
    summary["warnings"] = len(diag.warnings)
    if args.json_file:
        write_json(args.json_file, summary, inputs + [args.output], args.force)
    if args.json:
        print(json.dumps(clean_json(summary), indent=2, sort_keys=True))
    else:
        counts = ", ".join(f"{k} {v}" for k, v in summary["regions"].items())
        print(f"{args.output}: {len(summary['regions'])} regions ({counts})")
    return 0
