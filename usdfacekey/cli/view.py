"""``usdfacekey view``: one self-contained HTML review page.

    usdfacekey view LAYER.usda [--compare OTHER.usda ...] [--truth TRUTH.usd]
                    [--source SOURCE.usd] [-o review.html] [--shapes A,B,...] [--mesh PRIMPATH]
                    [--usd REVIEW.usda [--frames-per-shape F]] [--force] [--debug]

Also here: ``generate --review-animation PATH`` (:func:`write_review_animation`).
Bad input: one ``usdfacekey: error:`` line and exit 2, like every subcommand.
"""

from __future__ import annotations

import os

from .common import progress as _progress

#: What every page ``view`` writes carries in its head (review/assets/viewer.html): an existing
#: file without it is not replaced without ``--force``.
PAGE_MARKER = b'<meta name="generator" content="usdfacekey'


def _names(text):
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.usdio.review", "usdfacekey.review.viewer")


def add_parser(subparsers):
    v = subparsers.add_parser("view", help="write a self-contained HTML page to look at the shapes "
                              "(WebGL2, opens from disk)")
    v.add_argument("layer", help="the generated layer (or any character file) to review")
    v.add_argument("--compare", action="append", default=[], metavar="OTHER.usda",
                   help="another layer over the same target, shown beside it (repeatable)")
    v.add_argument("--truth", metavar="TRUTH.usd", help="the artist's full shape set")
    v.add_argument("--source", metavar="SOURCE.usd",
                   help="the source character (default: the one the layer's provenance records)")
    v.add_argument("-o", "--output", default="review.html", help="page to write (default review.html)")
    v.add_argument("--shapes", metavar="NAME,...", help="only these shapes")
    v.add_argument("--mesh", metavar="PRIMPATH", help="face mesh, if the layer has several")
    v.add_argument("--usd", metavar="REVIEW.usda",
                   help="also write a review animation layer (every generated shape in turn) here")
    v.add_argument("--frames-per-shape", type=int, default=None, metavar="F",
                   help="frames per shape of the review animation (even, default 6)")
    v.add_argument("--force", action="store_true",
                   help="replace a page (or review layer) usdfacekey did not write, or write through a "
                        "symbolic link at the output")
    v.add_argument("--debug", action="store_true", help="show tracebacks")
    return v


def add_generate_option(generate_parser):
    """``generate --review-animation PATH`` (cli/generate.py calls this on its parser)."""
    generate_parser.add_argument("--review-animation", metavar="PATH",
                                 help="also write a separate small layer with a SkelAnimation that "
                                      "steps through every generated shape (for usdview)")


def check_review_animation_path(path, inputs, force=False, stages=None):
    """Before writing anything: the review animation's path is writable and is not an input. With
    the input ``stages`` (open), also not a layer they use nor a file usdfacekey did not write."""
    from ..usdio.safety import guard_output
    if path:
        guard_output(path, inputs, stages or (), force=force, existing=stages is not None)


def write_review_animation(layer_path, path, frames_per_shape=None, mesh=None, inputs=(), force=False):
    """Author the review animation layer over ``layer_path`` at ``path``; returns its table."""
    from pxr import Usd

    from ..errors import UsdFaceKeyError
    from ..usdio.animation import FRAMES_PER_SHAPE, review_animation_layer
    from ..usdio.safety import guard_output
    from ..usdio.write import save_layer
    if os.path.realpath(os.path.abspath(path)) == os.path.realpath(os.path.abspath(layer_path)):
        raise UsdFaceKeyError("the review animation must go to its own file, not the layer it "
                              "animates", file=path, code="output")
    stage = Usd.Stage.Open(os.fspath(layer_path))
    write_path = guard_output(path, [*inputs, layer_path], [stage], force=force)
    layer, table = review_animation_layer(layer_path, write_path,
                                          frames_per_shape or FRAMES_PER_SHAPE, mesh=mesh)
    save_layer(layer, write_path)
    first, last = table["frameRange"]
    _progress(f"wrote {path}: review animation {table['animation']}, {len(table['order'])} shapes, "
              f"frames {first:g}-{last:g} ({table['framesPerShape']} per shape)")
    return table


def _is_our_page(path) -> bool:
    from ..files import file_starts_with
    return file_starts_with(path, PAGE_MARKER)


def page_path(path, inputs=(), force=False) -> str:
    """The output rules for the review page (``files.guard_plain_output``): the path to write."""
    from ..errors import UsdFaceKeyError
    from ..files import guard_plain_output
    if not path.lower().endswith((".html", ".htm")):
        raise UsdFaceKeyError("output must end in .html", file=path, code="output")
    return guard_plain_output(path, inputs, force=force, ours=_is_our_page, label="review page")


def run(args) -> int:
    from ..errors import Diagnostics, UsdFaceKeyError
    from ..files import write_output
    from ..review.viewer import build_html
    from ..usdio.review import review_data
    out = args.output
    inputs = [p for p in (args.layer, *args.compare, args.truth, args.source) if p]
    if args.frames_per_shape is not None and not args.usd:
        raise UsdFaceKeyError("--frames-per-shape needs --usd", code="usage")
    page_path(out, inputs, args.force)            # before any work, and again before writing
    if args.usd:
        from ..usdio.stage import open_stage
        layer_stage = open_stage(args.layer, "layer").stage     # the layers it uses are inputs too
        check_review_animation_path(args.usd, inputs, args.force, stages=[layer_stage])
    diag = Diagnostics(echo=_progress)
    data = review_data(args.layer, args.compare, truth=args.truth, source=args.source,
                       mesh=args.mesh, anchor=os.path.dirname(os.path.abspath(out)),
                       diagnostics=diag, progress=_progress, shapes=_names(args.shapes))
    html = build_html(data)
    write_output(page_path(out, inputs, args.force), html.encode("utf-8"), "review page")
    shapes = len({s.name for p in data.panes for s in p.shapes})
    print(f"{out}: {shapes} shapes, {len(data.panes)} panes "
          f"({', '.join(p.key for p in data.panes)}), {len(html.encode()) / 1e6:.1f} MB; "
          f"open it in a browser")
    if args.usd:
        write_review_animation(args.layer, args.usd, args.frames_per_shape, mesh=args.mesh,
                               inputs=inputs, force=args.force)
    return 0
