"""JSON side files (MARKERS.json, WEIGHTS.json): read with one error vocabulary.

Only a regular file is opened (a FIFO would block forever, ``/dev/zero`` never
ends), at most :data:`MAX_JSON_BYTES` of it, and nesting deeper than Python's
parser allows is a format error of the file, not a crash.
"""

from __future__ import annotations

import json
import os
import stat

from ..errors import UsdFaceKeyError

#: Largest side file read (bytes). A MARKERS.json of 10^5 markers is ~6 MB, a
#: WEIGHTS.json for 500 shapes x 20 regions x 50 training shapes ~30 MB.
MAX_JSON_BYTES = 64 << 20


def file_kind(mode: int) -> str:
    """``"a FIFO"``, ``"a device"``, ``"a socket"``, ... for a non-regular ``st_mode``."""
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a directory"
    return "not a regular file"


def load_json(path, what: str):
    """The parsed JSON of ``path``; ``what`` ("markers", "weights") names the file in messages and codes."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise UsdFaceKeyError(f"{what} file does not exist", file=path, code="file.missing") from None
    except OSError as e:
        raise UsdFaceKeyError(f"cannot read {what} file ({e.strerror or e})", file=path,
                              code="file.unreadable") from None
    if stat.S_ISDIR(st.st_mode):
        raise UsdFaceKeyError(f"{what} file is a directory", file=path, code="file.directory")
    if not stat.S_ISREG(st.st_mode):
        raise UsdFaceKeyError(f"{what} file is {file_kind(st.st_mode)}, not a regular file", file=path,
                              code="file.not_regular")
    if st.st_size > MAX_JSON_BYTES:
        raise UsdFaceKeyError(f"{what} file is {st.st_size} bytes, more than the {MAX_JSON_BYTES >> 20} MB a "
                              f"{what} file may have", file=path, code="file.too_large")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_JSON_BYTES + 1)
        if len(data) > MAX_JSON_BYTES:
            raise UsdFaceKeyError(f"{what} file is larger than {MAX_JSON_BYTES >> 20} MB", file=path,
                                  code="file.too_large")
        return json.loads(data.decode("utf-8"), parse_constant=_no_constant)
    except (OSError, UnicodeDecodeError) as e:
        raise UsdFaceKeyError(f"cannot read {what} file ({e})", file=path, code="file.unreadable") from None
    except json.JSONDecodeError as e:
        raise UsdFaceKeyError(f"{what} file is not valid JSON (line {e.lineno}: {e.msg})",
                              file=path, code=f"{what}.json") from None
    except RecursionError:
        raise UsdFaceKeyError(f"{what} file is nested too deeply to be a {what} file", file=path,
                              code=f"{what}.json") from None
    except ValueError as e:     # e.g. an integer of more digits than Python converts
        raise UsdFaceKeyError(f"{what} file is not valid JSON ({str(e)[:200]})", file=path,
                              code=f"{what}.json") from None


def _no_constant(name):
    """NaN, Infinity and -Infinity are not JSON."""
    raise ValueError(f"{name} is not a JSON number")
