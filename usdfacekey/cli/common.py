"""What every subcommand shares: progress on stderr, JSON output without NaN."""

from __future__ import annotations

import json
import math
import os
import sys

from ..errors import UsdFaceKeyError


def progress(message: str):
    """One progress line on stderr."""
    print(f"usdfacekey: {message}", file=sys.stderr, flush=True)


def clean_json(value):
    """JSON-able values without NaN/inf (they become null)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean_json(v) for v in value]
    if hasattr(value, "item"):
        return clean_json(value.item())
    return value


def write_json(path, data, inputs=(), force=False):
    """Write ``data`` as JSON at ``path`` under the output rules of every writer: never over an
    input (``inputs``), a symbolic link or a non-JSON file without ``force``; through an
    exclusive temporary file (O_EXCL | O_NOFOLLOW), fsync and rename (``usdfacekey.files``)."""
    from ..files import write_output
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UsdFaceKeyError("folder of the JSON output does not exist", file=path, code="output")
    check_json_output(path, inputs, force)
    text = json.dumps(clean_json(data), indent=1, sort_keys=True) + "\n"
    write_output(path, text.encode("utf-8"), "JSON output")


def check_json_output(path, inputs=(), force=False):
    """The output rules for a JSON report, before any work (see :func:`write_json`)."""
    path = os.fspath(path)
    real = os.path.realpath(path)
    if any(p and os.path.realpath(os.fspath(p)) == real for p in inputs):
        raise UsdFaceKeyError("JSON output path is one of the inputs; choose another output", file=path,
                              code="output")
    if os.path.isdir(path):
        raise UsdFaceKeyError("JSON output must be a file, not a folder", file=path, code="output")
    if os.path.islink(path) and not force:
        raise UsdFaceKeyError("JSON output path is a symbolic link; refusing to write through it without "
                              "--force", file=path, code="output")
    if os.path.lexists(path) and not os.path.isfile(path):
        raise UsdFaceKeyError("JSON output path exists and is not a regular file", file=path, code="output")
    if os.path.isfile(path) and not force and not _looks_like_json(path):
        raise UsdFaceKeyError("JSON output file exists and is not a JSON report; refusing to replace it "
                              "without --force", file=path, code="output")


def _looks_like_json(path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16).lstrip()
    except OSError:
        return False
    return head[:1] in (b"{", b"[")


# --------------------------------------------------------------------------- one flag vocabulary
#
# Every subcommand that reads a pair spells these the same way; the old spellings are kept as
# aliases (``regions --primvar``, ``evaluate --json FILE``) and print a note.


def add_cache_options(parser, default: str):
    """``--cache PATH`` (a cache file, or a folder shared by many outputs), ``--cache-dir DIR``
    (the same, the folder must exist) and ``--no-cache``; ``default`` says what happens without them."""
    parser.add_argument("--cache", metavar="PATH",
                        help="correspondence cache (different topology): a .npz file to reuse/refresh, or a "
                             f"folder holding caches named by their content key (default: {default})")
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="folder of correspondence caches shared by every output (named by content key; "
                             "also USDFACEKEY_CACHE_DIR)")
    parser.add_argument("--no-cache", action="store_true",
                        help="compute the correspondence afresh and write no cache")


def cache_choice(args, default):
    """The ``cache`` value of the jobs from the cache options: False, a path, or ``default``."""
    if getattr(args, "no_cache", False):
        if getattr(args, "cache", None) or getattr(args, "cache_dir", None):
            raise UsdFaceKeyError("--no-cache cannot be combined with --cache/--cache-dir", code="usage")
        return False
    folder = getattr(args, "cache_dir", None) or (None if getattr(args, "cache", None)
                                                 else os.environ.get("USDFACEKEY_CACHE_DIR") or None)
    if getattr(args, "cache", None) and getattr(args, "cache_dir", None):
        raise UsdFaceKeyError("give --cache or --cache-dir, not both", code="usage")
    if folder:
        if not os.path.isdir(folder):
            raise UsdFaceKeyError("cache folder does not exist", file=folder, code="usage")
        return folder
    return args.cache if getattr(args, "cache", None) else default


def add_json_options(parser, file_help="write the summary as JSON to FILE"):
    """``--json`` (print the summary as JSON on stdout) and ``--json-file FILE``."""
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.add_argument("--json-file", metavar="FILE", help=file_help)


def add_output_options(parser):
    """``--force`` and ``--no-payloads``: the same meaning for every writing subcommand."""
    parser.add_argument("--force", action="store_true",
                        help="replace an existing output that usdfacekey did not write, or write through a "
                             "symbolic link at the output path (inputs are never replaced)")
    parser.add_argument("--no-payloads", action="store_true",
                        help="open the inputs without loading their payloads (Usd.Stage.LoadNone)")


def note(message: str):
    """A one-line note on stderr (e.g. a deprecated spelling)."""
    print(f"usdfacekey: note: {message}", file=sys.stderr, flush=True)
