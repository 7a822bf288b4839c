"""``usdfacekey cat FILE [--flatten]``: print a USD file as usda text (like usdcat)."""

from __future__ import annotations

import sys

from ..errors import EXIT_OK

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.usdio.diff",)


def add_parser(subparsers):
    c = subparsers.add_parser("cat", help="print a USD file as usda text (like usdcat)")
    c.add_argument("file", help="a USD file (.usd, .usda, .usdc)")
    c.add_argument("--flatten", action="store_true", help="compose the stage and flatten it")
    c.add_argument("--debug", action="store_true", help="show tracebacks")
    return c


def run(args) -> int:
    from ..usdio.budget import input_bytes, read_budget
    from ..usdio.diff import flattened_layer, open_layer  # deferred: pxr (start-up time)
    with read_budget(input_bytes([args.file]), args.file):    # declared sizes bounded by the file size
        layer = flattened_layer(args.file) if args.flatten else open_layer(args.file)
        text = layer.ExportToString()
    sys.stdout.write(text)
    return EXIT_OK
