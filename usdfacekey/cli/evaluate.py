"""``usdfacekey evaluate SOURCE TRUTH --train NAME,...``: leave-out evaluation against an artist's set.

    usdfacekey evaluate SOURCE TRUTH --train NAME,NAME,... [--markers M.json]
                        [--variants mapped,transfer,...] [--regions authored|auto] [--count N]
                        [--json | --json-file OUT.json] [--preview DIR] [--curve]
"""

from __future__ import annotations

import json
import os
import sys

from ..engine.options import VARIANTS
from ..errors import Diagnostics, UsdFaceKeyError
from ..names import parse_names
from ..regions import DEFAULT_SEGMENTER, SEGMENTERS
from .common import add_cache_options, cache_choice, check_json_output, clean_json, note, progress, write_json

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.jobs.evaluate",)


def add_parser(subparsers):
    e = subparsers.add_parser("evaluate", help="leave-out evaluation against an artist's full shape set")
    e.add_argument("source", help="source character with the full shape set")
    e.add_argument("truth", help="target character with the artist's FULL shape set (the truth)")
    e.add_argument("--train", required=True, metavar="NAME,...",
                   help="truth shapes the methods may learn from; every other shape is held out")
    e.add_argument("--markers", metavar="MARKERS.json", help="landmark pairs (different topology)")
    e.add_argument("--variants", metavar="NAME,...", default="",
                   help=f"more methods besides transfer and mapped: {', '.join(VARIANTS)}")
    e.add_argument("--regions", choices=["authored", "auto"], default="authored",
                   help="regions the methods use: the truth's faceRegion (default) or automatic ones "
                        "(figures are always per the truth's regions)")
    e.add_argument("--count", type=int, default=None, metavar="N", help="clusters for --regions auto")
    e.add_argument("--algorithm", choices=tuple(SEGMENTERS), default=None,
                   help=f"segmentation for --regions auto (default {DEFAULT_SEGMENTER})")
    e.add_argument("--region-primvar", metavar="NAME",
                   help="truth's region primvar / GeomSubset family (default faceRegion)")
    add_cache_options(e, "none")
    e.add_argument("--json", nargs="?", const=True, default=None, metavar="FILE", dest="json",
                   help="print every figure as JSON on stdout (the old spelling --json FILE writes FILE, "
                        "like --json-file)")
    e.add_argument("--json-file", metavar="FILE", help="write every figure as JSON to FILE")
    e.add_argument("--force", action="store_true",
                   help="replace an existing --json-file that is not a JSON report or a --preview picture "
                        "usdfacekey did not write, or write through a link")
    e.add_argument("--preview", metavar="DIR", help="write PNG contact sheets and plots (needs matplotlib)")
    e.add_argument("--curve", action="store_true",
                   help="compute the learning curve (K = 0, 2, 4, 8, 16) even without --preview")
    e.add_argument("--max-sheets", type=int, default=None, metavar="N",
                   help="contact sheets for at most N held-out shapes (default all)")
    e.add_argument("--sheets", metavar="NAME,...", help="contact sheets only for these held-out shapes")
    e.add_argument("--debug", action="store_true", help="show tracebacks")
    return e


def run(args) -> int:
    # Deferred: the job loads pxr, numpy and scipy; the parser must not (start-up time).
    from ..jobs.evaluate import evaluate_files, format_table, learning_curve
    if not parse_names(args.train):
        raise UsdFaceKeyError("--train needs at least one shape name", code="usage")
    if args.count is not None and args.count < 1:
        raise UsdFaceKeyError("--count must be at least 1", code="usage")
    preview = None
    if args.preview:
        from ..review import pictures as preview_mod  # deferred: matplotlib is optional
        preview_mod.require_matplotlib()
        if os.path.lexists(args.preview) and not os.path.isdir(args.preview):
            raise UsdFaceKeyError("--preview exists and is not a folder", file=args.preview, code="output")
        try:
            os.makedirs(args.preview, exist_ok=True)
        except OSError as e:
            raise UsdFaceKeyError(f"cannot create the --preview folder ({e.strerror})", file=args.preview,
                                  code="output") from None
        preview = preview_mod
    json_out = args.json_file
    if isinstance(args.json, str):
        note("--json FILE is the old spelling of --json-file FILE (--json alone prints JSON on stdout)")
        if json_out:
            raise UsdFaceKeyError("give --json FILE or --json-file FILE, not both", code="usage")
        json_out = args.json
    inputs = [args.source, args.truth, args.markers]
    if json_out:
        if not os.path.isdir(os.path.dirname(os.path.abspath(json_out))):
            raise UsdFaceKeyError("folder of the JSON output does not exist", file=json_out, code="output")
        check_json_output(json_out, inputs, args.force)
    cache = cache_choice(args, None) or None
    diag = Diagnostics(echo=progress)
    report, pair, predictions = evaluate_files(
        args.source, args.truth, args.train, markers=args.markers, variants=args.variants,
        auto_regions=args.regions == "auto", region_count=args.count, progress=progress,
        region_algorithm=args.algorithm,
        region_primvar=args.region_primvar, diagnostics=diag, cache_path=cache)
    if args.curve or preview is not None:
        report["curve"] = learning_curve(pair, report["training"], progress=progress)
    out = sys.stderr if args.json is True else sys.stdout     # stdout holds only the JSON then
    print(format_table(report), file=out)
    if "curve" in report:
        c = report["curve"]
        print(f"\nlearning curve (mean RMS mm on {len(c['held_out'])} shapes outside the first "
              f"{max(c['counts'])} of the fixed order; 0 = plain transfer):", file=out)
        print("  K      " + " ".join(f"{k:>7d}" for k in c["counts"]), file=out)
        print("  mapped " + " ".join(f"{v:7.3f}" for v in c["rms"]), file=out)
    if preview is not None:
        sheets = parse_names(args.sheets) if args.sheets else None
        bad = [n for n in (sheets or []) if n not in report["held_out"]]
        if bad:
            raise UsdFaceKeyError(f"--sheets names shapes that are not held out: {', '.join(bad)}", code="usage")
        written = preview.write_report_previews(args.preview, report, pair, predictions,
                                                max_sheets=args.max_sheets, progress=progress, sheets=sheets,
                                                protected=inputs, force=args.force)
        report["preview"] = {"folder": args.preview, "files": written}
        progress(f"wrote {len(written)} PNG files to {args.preview}")
    report["warnings"] = len(diag.warnings)
    if json_out:
        write_json(json_out, report, inputs, args.force)
        progress(f"wrote {json_out}")
    if args.json is True:
        print(json.dumps(clean_json(report), indent=1, sort_keys=True))
    return 0
