"""Read a generated layer (and what to compare it with) into the review page's arrays.

``review_data(layer, compare=[...], truth=..., source=...)`` reads each file with
:func:`usdfacekey.usdio.read.read_character` and returns a pxr-free
:class:`usdfacekey.review.viewer.ReviewData`: points and offsets in
millimetres (``metersPerUnit`` of each stage), y up (a z-up stage is turned),
and per shape the facts the layer records: for a BlendShape with
``FaceKeyGeneratedAPI`` every ``facekey:*`` attribute (source shape, method,
weights per region as parsed JSON, and any other recorded value such as a
confidence), for the others that they are the asset's own shapes. The layer's
``customLayerData["usdfacekey"]`` provenance is the page's layer facts.

The source character is ``source`` if given, else the file the provenance
records (``inputs.source.file``, relative to the layer), if it exists.
"""

from __future__ import annotations

import json
import os

import numpy as np
from pxr import UsdGeom

from ..errors import Diagnostics, UsdFaceKeyError
from ..review.viewer import ReviewData, ReviewMesh, ReviewPane, ReviewShape
from .read import read_character
from .write import GENERATED_API, PROVENANCE_KEY


def plain(value):
    """USD dictionary values -> JSON-like Python (Vt arrays -> lists, JSON strings kept)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in sorted(value.items())}
    if isinstance(value, (list, tuple)) or type(value).__module__.startswith("pxr.Vt"):
        try:
            return [plain(v) for v in list(value)]
        except TypeError:
            return str(value)
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def provenance(stage):
    """The root layer's ``customLayerData["usdfacekey"]`` as plain Python, or None."""
    data = dict(stage.GetRootLayer().customLayerData)
    return plain(data[PROVENANCE_KEY]) if PROVENANCE_KEY in data else None


def _to_y_up(stage, a):
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        a = np.asarray(a)
        return np.stack([a[..., 0], a[..., 2], -a[..., 1]], axis=-1)
    return a


def shape_facts(char, shape):
    """What the file records about one shape (JSON-like)."""
    prim = char.stage.GetPrimAtPath(shape.prim_path)
    stack = prim.GetPrimStack() if prim else []
    where = os.path.basename(stack[0].layer.realPath or stack[0].layer.identifier) if stack else None
    if not prim or GENERATED_API not in prim.GetAppliedSchemas():
        facts = {"kind": "artist", "prim": shape.prim_path}
        if where:
            facts["defined in"] = where
        return facts
    facts = {"kind": "generated", "prim": shape.prim_path}
    if where:
        facts["defined in"] = where
    for attr in sorted(prim.GetAttributes(), key=lambda a: a.GetName()):
        name = attr.GetName()
        if not name.startswith("facekey:") or not attr.HasAuthoredValue():
            continue
        value = attr.Get()
        key = name.split(":", 1)[1]
        if key == "regionWeights":
            try:
                value = json.loads(value)
            except (TypeError, ValueError):
                pass
        facts[key] = plain(value) if not isinstance(value, dict) else value
    return facts


def _pane_shapes(char, scale, facts=True, only=None):
    out = []
    for s in char.shapes:
        if only is not None and s.name not in only:
            continue
        out.append(ReviewShape(
            s.name, _to_y_up(char.stage, s.offsets * scale),
            [(ib.name, ib.weight, _to_y_up(char.stage, ib.offsets * scale)) for ib in s.inbetweens],
            shape_facts(char, s) if facts else {}))
    return out


def _rel(path, anchor):
    try:
        return os.path.relpath(os.path.abspath(path), os.path.abspath(anchor)).replace(os.sep, "/")
    except ValueError:  # another drive
        return os.path.basename(path)


def recorded_source(layer_path, prov):
    """The source file the provenance records (absolute), or None."""
    try:
        rel = prov["inputs"]["source"]["file"]
    except (KeyError, TypeError):
        return None
    return os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(layer_path)), rel))


def review_data(layer, compare=(), truth=None, source=None, mesh=None, anchor=".",
                diagnostics=None, progress=None, shapes=None) -> ReviewData:
    """Read everything the review page shows.

    Parameters
    ----------
    layer : str
        The generated layer (or any character file) to review.
    compare : list of str
        Other layers over the same target (e.g. ``--method transfer``).
    truth : str, optional
        The artist's full shape set.
    source : str, optional
        The source character; default: the one the layer's provenance records.
    mesh : str, optional
        Face mesh prim path (when the layer has several).
    anchor : str
        Folder that file names in the page are relative to (the page's folder).
    shapes : list of str, optional
        Only these shapes (default all).

    Raises
    ------
    UsdFaceKeyError
        On unreadable inputs.
    """
    diag = diagnostics if diagnostics is not None else Diagnostics()
    say = progress or (lambda msg: None)
    say(f"reading {layer}")
    char = read_character(layer, mesh_path=mesh, diagnostics=diag, role="layer", read_regions=False)
    prov = provenance(char.stage)
    if shapes is not None:
        missing = [n for n in shapes if n not in char.shape_names]
        if missing:
            raise UsdFaceKeyError(f"no such shapes in the layer: {', '.join(missing)}", layer,
                                  char.mesh_path, code="usage")
    meshes = []

    def mesh_key(c, pts, default):
        tri = c.mesh.triangles
        for m in meshes:
            if m.triangles.shape == tri.shape and np.array_equal(m.triangles, tri) \
                    and np.allclose(m.points, pts, atol=1e-4, rtol=0):
                return m.key
        meshes.append(ReviewMesh(default, pts, tri))
        return default

    def pane(key, kind, c, path, facts=True):
        scale = 1000.0 * c.meters_per_unit
        pts = _to_y_up(c.stage, c.points * scale)
        mk = mesh_key(c, pts, "target" if not meshes else key)
        info = {"file": _rel(path, anchor), "mesh": c.mesh_path, "points": c.point_count,
                "shapes": len(c.shapes), "metersPerUnit": c.meters_per_unit}
        return ReviewPane(key, os.path.basename(path), kind, mk,
                          _pane_shapes(c, scale, facts, shapes), info)

    panes = [pane("layer", "layer", char, layer)]
    for i, path in enumerate(compare or (), start=1):
        say(f"reading {path}")
        other = read_character(path, mesh_path=mesh, diagnostics=diag, role="compare layer",
                               read_regions=False)
        panes.append(pane(f"compare{i}", "compare", other, path))
    if truth:
        say(f"reading {truth}")
        t = read_character(truth, mesh_path=mesh, diagnostics=diag, role="truth", read_regions=False)
        panes.append(pane("truth", "truth", t, truth, facts=False))
    src_path = source
    if src_path is None and prov:
        recorded = recorded_source(layer, prov)
        if recorded and os.path.isfile(recorded):
            src_path = recorded
        elif recorded:
            diag.warn(f"the source the layer records ({recorded}) is not there; no source pane "
                      f"(pass --source)", layer, code="file.source_missing")
    if src_path:
        say(f"reading {src_path}")
        src_mesh = (prov or {}).get("sourceMesh") if source is None else None
        s = read_character(src_path, mesh_path=src_mesh, diagnostics=diag, role="source",
                           read_regions=False)
        panes.append(pane("source", "source", s, src_path, facts=False))

    facts = {"file": _rel(layer, anchor), "mesh": char.mesh_path, "points": char.point_count,
             "triangles": char.mesh.triangle_count, "metersPerUnit": char.meters_per_unit}
    if prov is None:
        facts["provenance"] = "none (not written by usdfacekey generate)"
    else:
        for key in ("tool", "version", "method", "weights", "training", "regionSource",
                    "unitScale", "guards", "confidence", "correspondence"):
            if key in prov:
                facts[key] = prov[key]
        inputs = prov.get("inputs") or {}
        for role, rec in sorted(inputs.items()):
            if isinstance(rec, dict) and "file" in rec:
                facts[f"{role} file"] = rec["file"]
        if "generated" in prov:
            facts["generated"] = f"{len(prov['generated'])} shapes"
    return ReviewData(f"usdfacekey review: {os.path.basename(layer)}", meshes, panes, facts)

