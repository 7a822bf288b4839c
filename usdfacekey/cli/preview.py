"""``usdfacekey preview``: shaded contact sheets of the shapes.

    usdfacekey preview LAYER.usda -o DIR [--shapes A,B,...] [--compare OTHER.usda ...]
                       [--truth TRUTH.usd] [--source SOURCE.usd] [--mesh PRIMPATH] [--no-overview] [--force]

Needs matplotlib (``pip install 'usdfacekey[preview]'``): without it, one
``usdfacekey: error:`` line and exit 2, before anything is read or written.
"""

from __future__ import annotations

import os

from .common import progress as _progress

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.usdio.review", "usdfacekey.review.shaded")


def add_parser(subparsers):
    p = subparsers.add_parser("preview", help="write shaded contact sheets (PNG) of the shapes "
                              "(needs matplotlib)")
    p.add_argument("layer", help="the generated layer (or any character file)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the PNG files")
    p.add_argument("--shapes", metavar="NAME,...", help="only these shapes (default all)")
    p.add_argument("--compare", action="append", default=[], metavar="OTHER.usda",
                   help="another layer over the same target, one more row per sheet (repeatable)")
    p.add_argument("--truth", metavar="TRUTH.usd", help="the artist's full set: adds error maps")
    p.add_argument("--source", metavar="SOURCE.usd",
                   help="the source character (default: the one the layer's provenance records)")
    p.add_argument("--mesh", metavar="PRIMPATH", help="face mesh, if the layer has several")
    p.add_argument("--no-overview", action="store_true", help="no overview_*.png grids")
    p.add_argument("--force", action="store_true",
                   help="replace PNG files usdfacekey did not write, or write through symbolic links in DIR")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    return p


def run(args) -> int:
    from ..errors import Diagnostics, UsdFaceKeyError
    from ..review import shaded
    shaded.require_matplotlib()
    folder = args.output
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise UsdFaceKeyError("output exists and is not a folder", file=folder, code="output")
    parent = os.path.dirname(os.path.abspath(folder))
    if not os.path.isdir(parent):
        raise UsdFaceKeyError("the output folder's parent does not exist", file=folder, code="output")
    from ..usdio.review import review_data
    shapes = [s.strip() for s in args.shapes.split(",") if s.strip()] if args.shapes else None
    diag = Diagnostics(echo=_progress)
    # every shape is read: the close-ups are framed by what the mouth and eye shapes move
    data = review_data(args.layer, args.compare, truth=args.truth, source=args.source,
                       mesh=args.mesh, anchor=folder, diagnostics=diag, progress=_progress)
    known = {s.name for s in data.panes[0].shapes}
    missing = [n for n in shapes or () if n not in known]
    if missing:
        raise UsdFaceKeyError(f"no such shapes in the layer: {', '.join(missing)}", args.layer,
                              code="usage")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise UsdFaceKeyError(f"cannot create the folder ({e.strerror})", file=folder, code="output") from None
    inputs = [p for p in (args.layer, *args.compare, args.truth, args.source) if p]
    written = shaded.write_review_pictures(folder, data, shapes, progress=_progress,
                                           overview=not args.no_overview, protected=inputs, force=args.force)
    print(f"{folder}: {len(written)} PNG files ({', '.join(written[:4])}"
          f"{', ...' if len(written) > 4 else ''})")
    return 0
