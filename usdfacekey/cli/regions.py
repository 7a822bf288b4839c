"""``usdfacekey regions SOURCE TARGET -o OUT``: automatic face regions as a new layer."""

from __future__ import annotations

import json

from ..errors import Diagnostics, UsdFaceKeyError
from ..regions import DEFAULT_SEGMENTER, SEGMENTERS
from .common import clean_json, progress


def add_parser(subparsers):
    r = subparsers.add_parser("regions", help="segment the target's faces by how they move; new layer")
    r.add_argument("source", help="source character with the full shape set")
    r.add_argument("target", help="target character to segment")
    r.add_argument("-o", "--output", required=True, help="new layer to write (.usda or .usdc)")
    r.add_argument("--markers", metavar="MARKERS.json", help="landmark pairs (different topology)")
    r.add_argument("--count", type=int, default=None, metavar="N",
                   help="motion clusters before the left/right split (default 6)")
    r.add_argument("--cache", metavar="CORR.npz", help="correspondence cache to reuse/refresh (different topology)")
    r.add_argument("--algorithm", choices=tuple(SEGMENTERS), default=DEFAULT_SEGMENTER,
                   help="; ".join(f"{name}: {SEGMENTERS[name][2]}" for name in SEGMENTERS)
                   + f" (default {DEFAULT_SEGMENTER})")
    r.add_argument("--primvar", default="faceRegion", help="primvar to author (default faceRegion)")
    r.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    r.add_argument("--debug", action="store_true", help="show tracebacks")
    return r


def run(args) -> int:
    from ..jobs.regions import regions_file  # deferred: pxr, numpy, scipy (start-up time)
    if args.count is not None and args.count < 1:
        raise UsdFaceKeyError("--count must be at least 1", code="usage")
    diag = Diagnostics(echo=progress)
    summary = regions_file(args.source, args.target, args.output, markers=args.markers, count=args.count,
                           primvar=args.primvar, diagnostics=diag, progress=progress,
                           cache_path=args.cache, algorithm=args.algorithm)
    if args.json:
        print(json.dumps(clean_json(summary), indent=2, sort_keys=True))
    else:
        counts = ", ".join(f"{k} {v}" for k, v in summary["regions"].items())
        print(f"{args.output}: {len(summary['regions'])} regions ({counts})")
    return 0
