"""``usdfacekey diff A B [--flatten] [--tolerance T]``: structural comparison (exit 1 if different)."""

from __future__ import annotations

from ..errors import EXIT_DIFFERENT, EXIT_OK

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.usdio.diff",)


def add_parser(subparsers):
    d = subparsers.add_parser("diff", help="compare two USD files structurally (exit 1 if different)")
    d.add_argument("a", help="first USD file")
    d.add_argument("b", help="second USD file")
    d.add_argument("--flatten", action="store_true", help="compare the composed stages")
    d.add_argument("--tolerance", type=float, default=1e-6,
                   help="relative and absolute float tolerance (default 1e-6)")
    d.add_argument("--debug", action="store_true", help="show tracebacks")
    return d


def run(args) -> int:
    from ..usdio.budget import input_bytes, read_budget
    from ..usdio.diff import diff_files  # deferred: pxr (start-up time)
    with read_budget(input_bytes([args.a, args.b]), args.a):   # declared sizes bounded by the file sizes
        lines = diff_files(args.a, args.b, composed=args.flatten, rtol=args.tolerance, atol=args.tolerance)
    if not lines:
        print(f"{args.a} and {args.b} are equivalent (tolerance {args.tolerance:g})")
        return EXIT_OK
    print(f"--- {args.a}\n+++ {args.b}\n{len(lines)} difference(s):")
    for line in lines:
        print(f"  {line}")
    return EXIT_DIFFERENT
