"""The ``usdfacekey`` command.

    usdfacekey generate SOURCE TARGET -o OUT [--method mapped|transfer] [--weights auto|W.json]
                        [--markers M.json] [--no-cache] [--region-primvar NAME] [--mesh PRIMPATH]
                        [--source-mesh PRIMPATH] [--shapes A,B,...] [--json] [--debug]
                        [--force] [--no-payloads]
    usdfacekey check FILE [FILE2] [--markers M.json] [--json] [--region-primvar NAME]
    usdfacekey inspect FILE [--source SOURCE] [--json]
    usdfacekey cat FILE [--flatten]
    usdfacekey diff A B [--flatten] [--tolerance T]

Exit codes: 0 success; 1 ``diff`` found differences, ``check`` found problems;
2 bad input or usage (one line on stderr naming file, prim and problem; for
``check``: a file could not be read); 3 internal error; 130 interrupted
(nothing written, a previous output left as it was).
Progress goes to stderr, results (and ``--json`` summaries) to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys

from .. import __version__
from .check import add_check_parser, run_check

EXIT_OK, EXIT_DIFFERENT, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's convention)
        self.print_usage(sys.stderr)
        raise SystemExit(_fail(f"{message}"))


def _fail(message):
    print(f"usdfacekey: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _progress(msg):
    print(f"usdfacekey: {msg}", file=sys.stderr, flush=True)


def _parser():
    p = _Parser(prog="usdfacekey", description="Generate a character's facial key shapes "
                "(UsdSkel BlendShapes) from another character's, as a new USD layer.")
    p.add_argument("--version", action="version", version=f"usdfacekey {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    g = sub.add_parser("generate", help="generate the target's missing key shapes into a new layer")
    g.add_argument("source", help="source character (.usd/.usda/.usdc) with the full shape set")
    g.add_argument("target", help="target character, with a few artist-made training shapes")
    g.add_argument("-o", "--output", required=True, help="new layer to write (.usda or .usdc)")
    g.add_argument("--method", choices=["mapped", "transfer"], default="mapped",
                   help="mapped (default): learned per-region mappings; transfer: plain "
                        "deformation transfer")
    g.add_argument("--weights", default="auto", metavar="auto|WEIGHTS.json",
                   help="region weights: automatic, or {shape: {region: {training: weight}}}")
    g.add_argument("--markers", metavar="MARKERS.json",
                   help="landmark pairs (different topology; default: facekey:marker* on the "
                        "target mesh)")
    g.add_argument("--no-cache", action="store_true",
                   help="compute the correspondence afresh and write no OUT.facekey-corr.npz")
    g.add_argument("--region-primvar", metavar="NAME",
                   help="target's region primvar / GeomSubset family (default faceRegion)")
    g.add_argument("--mesh", metavar="PRIMPATH", help="target face mesh, if it has several")
    g.add_argument("--source-mesh", metavar="PRIMPATH", help="source face mesh, if it has several")
    g.add_argument("--shapes", metavar="NAME,...", help="generate only these source shapes")
    g.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    g.add_argument("--force", action="store_true",
                   help="replace an existing output that usdfacekey did not write, or write "
                        "through a symbolic link at the output path")
    g.add_argument("--no-payloads", action="store_true",
                   help="open the inputs without loading their payloads (Usd.Stage.LoadNone)")
    g.add_argument("--debug", action="store_true", help="show tracebacks")

    add_check_parser(sub)

    i = sub.add_parser("inspect", help="describe a character and what generate would do")
    i.add_argument("file")
    i.add_argument("--source", help="a source character: list training and generated shapes")
    i.add_argument("--mesh", metavar="PRIMPATH")
    i.add_argument("--region-primvar", metavar="NAME")
    i.add_argument("--json", action="store_true")
    i.add_argument("--debug", action="store_true")

    c = sub.add_parser("cat", help="print a USD file as usda text (like usdcat)")
    c.add_argument("file")
    c.add_argument("--flatten", action="store_true", help="compose the stage and flatten it")
    c.add_argument("--debug", action="store_true")

    d = sub.add_parser("diff", help="compare two USD files structurally (exit 1 if different)")
    d.add_argument("a")
    d.add_argument("b")
    d.add_argument("--flatten", action="store_true", help="compare the composed stages")
    d.add_argument("--tolerance", type=float, default=1e-6,
                   help="relative and absolute float tolerance (default 1e-6)")
    d.add_argument("--debug", action="store_true")
    _evaluate_commands().add_evaluate_parser(sub)
    _evaluate_commands().add_regions_parser(sub)
    return p


def _cmd_generate(args):
    import time
    from ..errors import Diagnostics
    from ..pipeline import run
    from ..usdio.safety import guard_output
    from ..usdio.write import save_layer
    from .check import preflight
    diag = Diagnostics(echo=_progress)
    shapes = [s.strip() for s in args.shapes.split(",") if s.strip()] if args.shapes else None
    inputs = [args.source, args.target, args.markers,
              None if args.weights == "auto" else args.weights]
    # Before any work: the output path, then the same validation as `usdfacekey check`.
    guard_output(args.output, inputs, force=args.force, existing=False)
    t_check = time.perf_counter()
    report = preflight(args.source, args.target, markers=args.markers,
                       region_primvar=args.region_primvar, source_mesh=args.source_mesh,
                       target_mesh=args.mesh, load_payloads=not args.no_payloads,
                       method=args.method, shapes=shapes, warn=_progress)
    source_stage, target_stage = report.stages
    check_seconds = time.perf_counter() - t_check
    write_path = guard_output(args.output, inputs, report.stages, force=args.force)
    t = time.perf_counter()
    result = run(source_stage, target_stage, write_path, method=args.method,
                 weights=args.weights, markers=args.markers,
                 region_primvar=args.region_primvar, target_mesh=args.mesh,
                 source_mesh=args.source_mesh, shapes=shapes, diagnostics=diag,
                 progress=_progress, cache=not args.no_cache)
    # Again just before writing: the output may have appeared meanwhile.
    write_path = guard_output(args.output, inputs, report.stages, force=args.force)
    save_layer(result.layer, write_path)
    s = result.summary
    s["output"] = args.output
    s["timings"]["write"] = round(time.perf_counter() - t - sum(s["timings"].values()), 3)
    s["timings"]["check"] = round(check_seconds, 3)
    s["check"] = {"errors": 0, "warnings": len(report.warnings),
                  "warning_messages": [w.headline() for w in report.warnings],
                  "warning_codes": sorted({w.code for w in report.warnings})}
    _progress(f"wrote {args.output}")
    if args.json:
        print(json.dumps(s, indent=2, sort_keys=True))
    else:
        print(f"{args.output}: {len(s['generated'])} shapes generated ({s['method']}) from "
              f"{len(s['training'])} training shapes ({', '.join(s['training']) or 'none'}), "
              f"{len(s['regions'])} regions, {s['warnings']} warnings")
    return EXIT_OK


def _describe(path, source=None, mesh=None, region_primvar=None):
    from ..errors import Diagnostics
    from ..usdio.read import find_face_meshes, read_character
    from ..usdio.write import PROVENANCE_KEY
    diag = Diagnostics()
    char = read_character(path, mesh_path=mesh, region_primvar=region_primvar, diagnostics=diag)
    with_shapes, bound = find_face_meshes(char.stage)
    info = {
        "file": path, "mesh": char.mesh_path, "face_meshes": with_shapes or bound,
        "points": char.point_count, "faces": char.face_count,
        "triangles": char.mesh.triangle_count,
        "orientation": "leftHanded" if char.left_handed else "rightHanded",
        "meters_per_unit": char.meters_per_unit,
        "up_axis": str(char.stage.GetMetadata("upAxis")),
        "shapes": [{"name": s.name, "prim": s.prim_path,
                    "moving_points": int((abs(s.offsets).sum(axis=1) > 0).sum()),
                    "inbetweens": [{"name": ib.name, "weight": ib.weight} for ib in s.inbetweens]}
                   for s in char.shapes],
        "regions": char.region_face_counts(), "region_source": char.region_source,
        "animation": char.animation_path,
        "markers": None if char.markers is None else len(char.markers.source_indices),
        "generated_by_usdfacekey": PROVENANCE_KEY in dict(char.stage.GetRootLayer().customLayerData),
        "warnings": [str(w) for w in diag.warnings],
    }
    if source:
        from ..pipeline import same_topology
        src = read_character(source, diagnostics=diag, role="source", read_regions=False)
        names = set(char.shape_names)
        info["plan"] = {
            "source": source,
            "training": [n for n in src.shape_names if n in names],
            "would_generate": [n for n in src.shape_names if n not in names],
            "target_only": [n for n in char.shape_names if n not in set(src.shape_names)],
            "same_topology": same_topology(src, char),
            "unit_scale": src.meters_per_unit / char.meters_per_unit,
        }
    return info


def _cmd_inspect(args):
    info = _describe(args.file, args.source, args.mesh, args.region_primvar)
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True))
        return EXIT_OK
    mm = info["meters_per_unit"] * 1000
    print(f"{info['file']}")
    print(f"  mesh      {info['mesh']}  ({info['points']} points, {info['faces']} faces, "
          f"{info['triangles']} triangles, {info['orientation']})")
    if len(info["face_meshes"]) > 1:
        print(f"  other face meshes: {', '.join(m for m in info['face_meshes'] if m != info['mesh'])}")
    print(f"  units     metersPerUnit {info['meters_per_unit']:g} (1 unit = {mm:g} mm), "
          f"upAxis {info['up_axis']}")
    print(f"  shapes    {len(info['shapes'])}")
    for s in info["shapes"]:
        ib = (", inbetweens " + ", ".join(f"{x['name']}@{x['weight']:g}" for x in s["inbetweens"])
              if s["inbetweens"] else "")
        print(f"    {s['name']:<22} {s['moving_points']:>6} moving points{ib}")
    print(f"  regions   {len(info['regions'])} ({info['region_source']})")
    for name, count in info["regions"].items():
        print(f"    {name:<22} {count:>6} faces")
    print(f"  animation {info['animation'] or '(none)'}")
    if info["generated_by_usdfacekey"]:
        print("  this layer was written by usdfacekey (see customLayerData)")
    for w in info["warnings"]:
        print(f"  warning: {w}")
    plan = info.get("plan")
    if plan:
        print(f"  generate {plan['source']} -> this file would:")
        print(f"    train on {len(plan['training'])}: {', '.join(plan['training']) or '(none)'}")
        print(f"    generate {len(plan['would_generate'])}: "
              f"{', '.join(plan['would_generate']) or '(none)'}")
        if plan["target_only"]:
            print(f"    leave alone {len(plan['target_only'])}: {', '.join(plan['target_only'])}")
        if not plan["same_topology"]:
            print("    topologies differ: markers are needed (--markers, or facekey:marker* "
                  "authored on the target mesh: " + (f"{info['markers']} present)"
                                                     if info["markers"] is not None
                                                     else "absent)"))
        if not plan["same_topology"]:
            print("    the similarity fitted to the markers brings the source into this file's "
                  "frame and units")
        elif plan["unit_scale"] != 1:
            print(f"    scale the source by {plan['unit_scale']:g} into the target's units")
    else:
        print("  as a target, its shapes would be training samples for the source shapes of the "
              "same names; pass --source SOURCE to see the plan")
    return EXIT_OK


def _cmd_cat(args):
    from ..usdio.diff import flattened_layer, open_layer
    layer = flattened_layer(args.file) if args.flatten else open_layer(args.file)
    sys.stdout.write(layer.ExportToString())
    return EXIT_OK


def _cmd_diff(args):
    from ..usdio.diff import diff_files
    lines = diff_files(args.a, args.b, composed=args.flatten, rtol=args.tolerance,
                       atol=args.tolerance)
    if not lines:
        print(f"{args.a} and {args.b} are equivalent (tolerance {args.tolerance:g})")
        return EXIT_OK
    print(f"--- {args.a}\n+++ {args.b}\n{len(lines)} difference(s):")
    for line in lines:
        print(f"  {line}")
    return EXIT_DIFFERENT


_COMMANDS = {"generate": _cmd_generate, "inspect": _cmd_inspect, "cat": _cmd_cat,
             "diff": _cmd_diff, "check": run_check,
             "evaluate": lambda a: _evaluate_commands().run_evaluate(a),
             "regions": lambda a: _evaluate_commands().run_regions(a)}


def _evaluate_commands():
    from . import evaluate as cli_evaluate  # imported on use: it pulls in the evaluation and segmentation code
    return cli_evaluate


def _terminate_as_interrupt():
    """SIGTERM unwinds like Ctrl-C, so that temporary files are removed on the way out."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not in the main thread
        pass


def main(argv=None) -> int:
    """Entry point of the ``usdfacekey`` console script; returns the exit code."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0) if not isinstance(e.code, str) else EXIT_BAD_INPUT
    debug = getattr(args, "debug", False)
    from ..errors import UsdFaceKeyError
    from ..engine.parallel import thread_count
    try:
        thread_count()       # a bad USDFACEKEY_THREADS is a usage error, before any work
    except ValueError as e:
        return _fail(str(e))
    _terminate_as_interrupt()
    try:
        return _COMMANDS[args.command](args)
    except UsdFaceKeyError as e:
        if debug:
            raise
        return _fail(str(e))
    except KeyboardInterrupt:
        if debug:
            raise
        print("usdfacekey: interrupted; nothing was written (an existing output is left as it "
              "was)", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as e:  # noqa: BLE001 - the command line never shows a traceback
        if debug:
            raise
        print(f"usdfacekey: internal error: {type(e).__name__}: {e} (run with --debug for the "
              f"traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
