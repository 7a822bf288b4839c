"""The provenance usdfacekey records in a layer it wrote (``customLayerData["usdfacekey"]``)."""

from __future__ import annotations

import os

from pxr import Sdf

from .stage import captured_stderr_fd
from .write import PROVENANCE_KEY

#: Value of ``customLayerData["usdfacekey"]["tool"]`` in layers the tool wrote.
TOOL_NAME = "usdfacekey"


def _plain(value):
    """VtDictionary / VtArray values as plain Python (dicts, lists, str, numbers)."""
    if hasattr(value, "items"):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) or type(value).__name__.startswith("Vt"):
        try:
            return [_plain(v) for v in value]
        except TypeError:
            return value
    return value


def read_provenance(path) -> dict | None:
    """The usdfacekey provenance of the layer at ``path`` (metadata only), or None
    (absent, unreadable, or not written by usdfacekey)."""
    try:
        with captured_stderr_fd():
            layer = Sdf.Layer.OpenAsAnonymous(os.fspath(path), True)
    except Exception:  # noqa: BLE001 - unreadable: no provenance
        return None
    if layer is None:
        return None
    record = dict(layer.customLayerData or {}).get(PROVENANCE_KEY)
    if not hasattr(record, "items"):
        return None
    record = _plain(record)
    return record if record.get("tool") == TOOL_NAME else None
