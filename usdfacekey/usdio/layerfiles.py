"""Before USD opens an input: every layer file it names must be a regular file.

USD blocks forever on a FIFO (a sublayer, reference or payload that is a named
pipe) and reads ``/dev/zero`` until memory runs out. :func:`check_layer_files`
walks the layer graph with ``Sdf.Layer.FindOrOpen`` (the layers stay in USD's
registry, so the stage open that follows reuses them: nothing is parsed twice)
and refuses any dependency that is not a regular file before it is opened.
"""

from __future__ import annotations

import os
import stat

from pxr import Sdf, Tf

from ..errors import UsdFaceKeyError
from .jsonfile import file_kind

#: Layers walked at most (a generous bound for real assets; beyond it the stage open decides).
MAX_LAYERS = 10000


def _regular(path, role, named_by=None):
    try:
        st = os.stat(path)
    except OSError:
        return False            # missing: USD reports it (a composition warning or an error)
    if not stat.S_ISREG(st.st_mode):
        where = f" (named by {named_by})" if named_by else ""
        raise UsdFaceKeyError(f"{role} layer {path}{where} is {file_kind(st.st_mode)}, not a USD file",
                              file=named_by or path, code="file.not_regular")
    return True


def check_layer_files(path, role="input") -> list:
    """Raise ``UsdFaceKeyError`` (``file.not_regular``) when ``path`` or a layer it names, transitively,
    is not a regular file; returns the opened layers (keep them alive until the stage is open)."""
    path = os.path.abspath(os.fspath(path))
    _regular(path, role)
    held, seen, queue = [], {path}, [(path, None)]
    while queue and len(seen) <= MAX_LAYERS:
        current, _ = queue.pop()
        try:
            layer = Sdf.Layer.FindOrOpen(current)
        except Tf.ErrorException:
            layer = None
        if layer is None:
            continue
        held.append(layer)
        try:
            assets = list(layer.GetCompositionAssetDependencies())
        except Exception:  # noqa: BLE001 - exotic layers: the stage open decides
            continue
        for asset in assets:
            if not asset or asset.startswith("anon:"):
                continue
            dep = layer.ComputeAbsolutePath(asset)
            if not dep or dep in seen or "://" in dep:
                continue
            seen.add(dep)
            if _regular(dep, role, named_by=current):
                queue.append((dep, current))
    return held
