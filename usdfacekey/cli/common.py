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


def write_json(path, data):
    """Write ``data`` as JSON at ``path`` (temp file + rename)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UsdFaceKeyError("folder of the JSON output does not exist", file=path, code="output")
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(clean_json(data), f, indent=1, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)
