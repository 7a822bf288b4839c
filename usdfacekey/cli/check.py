"""``usdfacekey check FILE [FILE2] [--markers M.json] [--json] [--region-primvar NAME]``.

Validates one asset, or a source/target pair, without generating anything.
Exit codes: 0 no problems (warnings allowed), 1 problems, 2 a file could not
be read. Registered by ``usdfacekey.cli`` with two lines::

    from .check import add_check_parser, run_check
    add_check_parser(subparsers)      # sets func=run_check

:func:`preflight` is the same validation for ``generate``: it returns the
opened stages (reused by the pipeline, so nothing is read twice) or raises
one located :class:`~usdfacekey.errors.UsdFaceKeyError`.
"""

from __future__ import annotations

import sys

from ..errors import UsdFaceKeyError

EXIT_OK, EXIT_PROBLEMS, EXIT_UNREADABLE = 0, 1, 2


def add_check_parser(subparsers):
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
    c.add_argument("--method", choices=["mapped", "transfer"], default="mapped",
                   help="the method generate would use (no common shape names is an error "
                        "only for mapped)")
    c.add_argument("--no-payloads", action="store_true", help="open inputs without loading payloads")
    c.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    c.add_argument("-q", "--quiet", action="store_true", help="leave out notes (info)")
    c.add_argument("--debug", action="store_true", help="show tracebacks")
    c.set_defaults(func=run_check)
    return c


def build_report(args):
    from ..usdio.validate import Report, check_asset, check_markers, check_pair
    primvar = args.region_primvar or "faceRegion"
    load = not getattr(args, "no_payloads", False)
    if args.file2:
        return check_pair(args.file, args.file2, markers=args.markers, region_primvar=primvar,
                          source_mesh=getattr(args, "source_mesh", None),
                          target_mesh=getattr(args, "mesh", None), load_payloads=load,
                          method=getattr(args, "method", "mapped"))
    report = check_asset(args.file, region_primvar=primvar, mesh_path=getattr(args, "mesh", None),
                         load_payloads=load)
    if args.markers:
        extra = Report()
        check_markers(args.markers, extra)
        extra.info("markers.pair_needed", "marker index ranges are checked only for a pair "
                   "(check SOURCE TARGET --markers M.json)", args.markers)
        report.extend(extra)
    return report


def run_check(args):
    """Run ``check``; print the report; return 0, 1 or 2."""
    report = build_report(args)
    if args.json:
        print(report.to_json(indent=2))
    else:
        print(report.format(verbose=not getattr(args, "quiet", False)))
    return report.exit_code


def preflight(source, target, markers=None, region_primvar=None, source_mesh=None,
              target_mesh=None, load_payloads=True, method="mapped", shapes=None, warn=None):
    """Validate a generate job before any work.

    Returns
    -------
    report : usdfacekey.validate.Report
        ``report.stages`` holds the opened (source, target) stages.

    Raises
    ------
    UsdFaceKeyError
        The first error, located (file, prim, problem), with the count of the others.
    """
    from ..usdio.validate import check_pair
    report = check_pair(source, target, markers=markers, region_primvar=region_primvar or "faceRegion",
                        source_mesh=source_mesh, target_mesh=target_mesh,
                        load_payloads=load_payloads, method=method, shapes=shapes)
    errors = report.errors
    if errors:
        first = errors[0]
        more = (f" (and {len(errors) - 1} more problem(s); run 'usdfacekey check SOURCE TARGET' "
                f"for the full report)") if len(errors) > 1 else ""
        loc = first.location
        where = ""
        if loc and loc.get("items"):
            items = ", ".join(str(i) for i in loc["items"][:5])
            where = f" [{loc['kind']}: {items}{', ...' if loc['count'] > 5 else ''}]"
        raise UsdFaceKeyError(first.message + where + more, file=first.file, prim_path=first.prim,
                              code=first.code, details={"report": report.to_json()})
    if warn is not None:
        for w in report.warnings:
            warn(f"warning: {w.headline()}")
    return report


def main(argv=None):  # pragma: no cover - the real entry point is usdfacekey.cli
    import argparse
    p = argparse.ArgumentParser(prog="usdfacekey")
    sub = p.add_subparsers(dest="command")
    add_check_parser(sub)
    args = p.parse_args(["check"] + list(sys.argv[1:] if argv is None else argv))
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
