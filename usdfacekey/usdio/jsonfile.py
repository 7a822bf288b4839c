"""JSON side files (MARKERS.json, WEIGHTS.json): read with one error vocabulary."""

from __future__ import annotations

import json
import os

from ..errors import UsdFaceKeyError


def load_json(path, what: str):
    """The parsed JSON of ``path``; ``what`` ("markers", "weights") names the file in messages and codes."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise UsdFaceKeyError(f"{what} file does not exist", file=path, code="file.missing") from None
    except IsADirectoryError:
        raise UsdFaceKeyError(f"{what} file is a directory", file=path, code="file.directory") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsdFaceKeyError(f"cannot read {what} file ({e})", file=path, code="file.unreadable") from None
    except json.JSONDecodeError as e:
        raise UsdFaceKeyError(f"{what} file is not valid JSON (line {e.lineno}: {e.msg})",
                              file=path, code=f"{what}.json") from None
