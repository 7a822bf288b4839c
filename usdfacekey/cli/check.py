"""``usdfacekey check FILE [FILE2] [--markers M.json] [--json] [--region-primvar NAME]``.

Validates one asset, or a source/target pair, without generating anything.
Exit codes: 0 no problems (warnings allowed), 1 problems, 2 a file could not
be read. ``usdio.validate.preflight`` is the same validation for ``generate``.
"""

from __future__ import annotations

from ..engine.options import GENERATE_METHODS

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.usdio.validate",)


def add_parser(subparsers):
    """Add the ``check`` subcommand to an argparse subparsers object."""
    c = subparsers.add_parser("check", help="validate an asset or a source/target pair "
                              "(exit 0 ok, 1 problems, 2 unreadable)")
    c.add_argument("file", help="an asset, or the SOURCE of a pair")
    c.add_argument("file2", nargs="?", help="the TARGET of a pair")
    c.add_argument("--markers", metavar="MARKERS.json", help="landmark pairs to check")
    c.add_argument("--region-primvar", metavar="NAME", default=None,
                   help="region primvar / GeomSubset family (default faceRegion)")
    c.add_argument("--mesh", metavar="PRIMPATH", help="(target) face mesh, if there are several")
    c.add_argument("--source-mesh", metavar="PRIMPATH", help="source face mesh of a pair")
    c.add_argument("--method", choices=GENERATE_METHODS, default="mapped",
                   help="the method generate would use (no common shape names is an error "
                        "only for mapped)")
    c.add_argument("--name-map", metavar="MAP.json",
                   help='explicit {"source shape": "target shape"} pairs (a pair), before the name rule')
    c.add_argument("--no-payloads", action="store_true", help="open inputs without loading payloads")
    c.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    c.add_argument("-q", "--quiet", action="store_true", help="leave out notes (info)")
    c.add_argument("--debug", action="store_true", help="show tracebacks")
    return c


def build_report(args):
    from ..usdio.validate import Report, check_asset, check_markers, check_pair  # deferred: pxr (startup)
    primvar = args.region_primvar or "faceRegion"
    load = not getattr(args, "no_payloads", False)
    if args.file2:
        return check_pair(args.file, args.file2, markers=args.markers, region_primvar=primvar,
                          source_mesh=getattr(args, "source_mesh", None),
                          target_mesh=getattr(args, "mesh", None), load_payloads=load,
                          method=getattr(args, "method", "mapped"), name_map=getattr(args, "name_map", None))
    report = check_asset(args.file, region_primvar=primvar, mesh_path=getattr(args, "mesh", None),
                         load_payloads=load)
    if args.markers:
        extra = Report()
        check_markers(args.markers, extra)
        extra.info("markers.pair_needed", "marker index ranges are checked only for a pair "
                   "(check SOURCE TARGET --markers M.json)", args.markers)
        report.extend(extra)
    return report


def run(args):
    """Run ``check``; print the report; return 0, 1 or 2."""
    report = build_report(args)
    if args.json:
        print(report.to_json(indent=2))
    else:
        print(report.format(verbose=not getattr(args, "quiet", False)))
    return report.exit_code
