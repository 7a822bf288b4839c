"""The review page: one self-contained HTML file (plain WebGL2, no library, no network).

:func:`build_html` turns a :class:`ReviewData` (numpy arrays in millimetres,
read from USD by :mod:`usdfacekey.usdio.review`) into the page. The geometry
travels in the page as one base64 blob described by a JSON manifest:

- per mesh: rest points ``float32 (n, 3)`` and right-handed triangles
  ``uint32 (m, 3)``;
- per shape of a pane: a bitmask of the points it moves (``ceil(n / 8)``
  bytes: a point is kept when its offset, or an inbetween's, is longer than
  :data:`DROP_MM`), then per sub-shape (the full shape at weight 1 and each
  inbetween) the kept offsets as ``int16 (k, 3)`` with one scale
  (``max |component| / 32767``), so the rounding error is at most
  ``scale / 2`` per component (recorded per shape as ``qerr`` mm);
- identical chunks are stored once (an artist shape seen in the layer, its
  compare layers and the truth is one chunk).

The page (``assets/viewer.html`` + ``assets/viewer.js``) deforms on the CPU
(UsdSkel's rule for inbetweens: piecewise linear in the weight between 0,
the inbetweens' weights and 1), recomputes normals, and draws each visible
pane in its own viewport. It sets ``window.__reviewReady = true`` and
``<html data-review-ready="1">`` once the first frame is drawn, and
``window.review`` is a small API (see the README). Errors go into
``#review-errors`` and ``<html data-review-errors="N">``.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

#: Offsets shorter than this (mm), in the shape and in all its inbetweens, are dropped.
DROP_MM = 5e-4
#: Shape groups of the page, in display order (first matching name prefix wins).
GROUPS = ("brow", "eye", "jaw", "mouth", "cheek", "nose", "other")
#: Colours of the heat map's bins, low to high (a "turbo"-like ramp; the legend shows them).
HEAT_COLORS = ("#30123b", "#4454c4", "#3e9bfe", "#18d6cb", "#46f884", "#a2fc3c",
               "#e1dd37", "#fea331", "#ef5911", "#c22402")


def shape_group(name: str) -> str:
    """The page's group of a shape name: ``brow``, ``eye``, ``jaw``, ``mouth``, ``cheek``,
    ``nose`` or ``other`` (by prefix, case-insensitive)."""
    low = name.lower()
    for g in GROUPS[:-1]:
        if low.startswith(g):
            return g
    return "other"


@dataclass
class ReviewMesh:
    """A mesh of the page.

    Attributes
    ----------
    key : str
        ``"target"`` or ``"source"`` (panes name their mesh by key).
    points : (n, 3) float
        Rest points in millimetres, y up, the face looking down +z.
    triangles : (m, 3) int
        Right-handed triangles.
    """

    key: str
    points: np.ndarray
    triangles: np.ndarray


@dataclass
class ReviewShape:
    """A shape of a pane: ``offsets (n, 3)`` mm, ``inbetweens`` = list of
    ``(name, weight, (n, 3) offsets mm)``, and the per-shape ``facts`` (JSON-like)."""

    name: str
    offsets: np.ndarray
    inbetweens: list = field(default_factory=list)
    facts: dict = field(default_factory=dict)


@dataclass
class ReviewPane:
    """One side-by-side pane: this layer, a compare layer, the truth or the source.

    Attributes
    ----------
    key : str
        Unique, used in the URL hash and the JS API (``layer``, ``compare1``, ``truth``, ``source``).
    label : str
        Shown above the pane (usually the file name).
    kind : str
        ``layer``, ``compare``, ``truth`` or ``source``.
    mesh : str
        Key of its :class:`ReviewMesh`.
    shapes : list of ReviewShape
    info : dict
        Facts about the pane's file (JSON-like), shown in the page.
    """

    key: str
    label: str
    kind: str
    mesh: str
    shapes: list
    info: dict = field(default_factory=dict)


@dataclass
class ReviewData:
    """Everything the page shows: meshes, panes (the first is the reviewed layer) and
    the layer-level ``facts`` (its provenance)."""

    title: str
    meshes: list
    panes: list
    facts: dict = field(default_factory=dict)


class _Blob:
    """Binary chunks, 4-byte aligned, each identical chunk stored once."""

    def __init__(self):
        self.parts, self.size, self.seen = [], 0, {}

    def add(self, array, dtype):
        data = np.ascontiguousarray(array, dtype=dtype)
        raw = data.tobytes()
        key = (np.dtype(dtype).str, hashlib.sha256(raw).hexdigest())
        if key in self.seen:
            return self.seen[key]
        ref = [np.dtype(dtype).name, self.size, int(data.size)]
        self.parts.append(raw)
        pad = (-len(raw)) % 4
        if pad:
            self.parts.append(b"\0" * pad)
        self.size += len(raw) + pad
        self.seen[key] = ref
        return ref

    def base64(self):
        return base64.b64encode(b"".join(self.parts)).decode("ascii")


def quantise(offsets, inbetweens=(), drop_mm=DROP_MM):
    """Sparse int16 encoding of a shape and its inbetweens.

    Parameters
    ----------
    offsets : (n, 3) float
        Millimetres.
    inbetweens : list of (name, weight, (n, 3) float)

    Returns
    -------
    keep : (n,) bool
        The points kept.
    subs : list of (weight, name, (k, 3) int16, scale)
        The full shape (weight 1, name ``""``) first, then the inbetweens.
    max_error : float
        Largest rounding error of a kept component, mm (dropped points: below ``drop_mm``).
    """
    arrays = [(1.0, "", np.asarray(offsets, dtype=np.float64))]
    arrays += [(float(w), str(n), np.asarray(o, dtype=np.float64)) for n, w, o in inbetweens]
    keep = np.zeros(len(arrays[0][2]), dtype=bool)
    for _, _, a in arrays:
        keep |= np.linalg.norm(a, axis=1) > drop_mm
    subs, err = [], 0.0
    for w, n, a in arrays:
        kept = a[keep]
        peak = float(np.abs(kept).max()) if kept.size else 0.0
        scale = peak / 32767.0
        q = np.zeros(kept.shape, dtype=np.int16) if scale == 0 else \
            np.clip(np.rint(kept / scale), -32767, 32767).astype(np.int16)
        if kept.size:
            err = max(err, float(np.abs(q * scale - kept).max()))
        subs.append((w, n, q, scale))
    return keep, subs, err


def _clean(value):
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def build_manifest(data: ReviewData):
    """``(manifest dict, base64 blob)`` of the page's data (deterministic)."""
    blob = _Blob()
    meshes = {}
    for mesh in data.meshes:
        pts = np.asarray(mesh.points, dtype=np.float64)
        tri = np.asarray(mesh.triangles, dtype=np.int64)
        if pts.ndim != 2 or pts.shape[1] != 3 or tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"mesh {mesh.key}: points (n, 3) and triangles (m, 3) expected")
        if tri.size and (tri.min() < 0 or tri.max() >= len(pts)):
            raise ValueError(f"mesh {mesh.key}: triangle indices out of range")
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        meshes[mesh.key] = {
            "n": int(len(pts)), "m": int(len(tri)),
            "points": blob.add(pts, np.float32), "triangles": blob.add(tri, np.uint32),
            "center": [round(float(c), 4) for c in (lo + hi) / 2],
            "radius": round(float(np.linalg.norm(hi - lo) / 2), 4),
            "half": [round(float(h), 4) for h in (hi - lo) / 2],
        }
    order, facts = [], {}
    panes = []
    for pane in data.panes:
        if pane.mesh not in meshes:
            raise ValueError(f"pane {pane.key}: unknown mesh {pane.mesh}")
        n = meshes[pane.mesh]["n"]
        shapes = {}
        for shape in pane.shapes:
            offsets = np.asarray(shape.offsets, dtype=np.float64)
            if offsets.shape != (n, 3):
                raise ValueError(f"pane {pane.key}, shape {shape.name}: offsets {offsets.shape}, "
                                 f"expected ({n}, 3)")
            keep, subs, err = quantise(offsets, shape.inbetweens)
            shapes[shape.name] = {
                "mask": blob.add(np.packbits(keep, bitorder="little"), np.uint8),
                "count": int(keep.sum()), "qerr": float(f"{err:.3g}"),
                "peak": round(float(np.linalg.norm(offsets, axis=1).max()), 4) if n else 0.0,
                "subs": [{"w": w, "name": name, "q": blob.add(q, np.int16), "scale": scale}
                         for w, name, q, scale in sorted(subs, key=lambda s: s[0])],
            }
            if shape.name not in facts:
                order.append(shape.name)
                facts[shape.name] = {}
            if shape.facts:
                facts[shape.name][pane.key] = shape.facts
        panes.append({"key": pane.key, "label": pane.label, "kind": pane.kind, "mesh": pane.mesh,
                      "info": pane.info, "shapes": shapes})
    keys = [p["key"] for p in panes]
    if len(set(keys)) != len(keys):
        raise ValueError(f"pane keys must be unique: {keys}")
    manifest = {
        "version": 1, "title": data.title, "units": "mm",
        "meshes": meshes, "panes": panes, "facts": data.facts,
        "shapes": [{"name": s, "group": shape_group(s), "facts": facts[s]} for s in order],
        "groups": list(GROUPS), "heatColors": list(HEAT_COLORS), "dropMm": DROP_MM,
        "blobBytes": blob.size,
    }
    return _clean(manifest), blob.base64()


def _asset(name):
    return resources.files(__package__).joinpath("assets", name).read_text(encoding="utf-8")


def _script_json(value):
    """JSON safe inside a <script> element."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def build_html(data: ReviewData) -> str:
    """The whole page as a string (deterministic for the same data)."""
    manifest, blob = build_manifest(data)
    page = _asset("viewer.html")
    title = (data.title.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))
    parts = {"__REVIEW_TITLE__": title, "__REVIEW_MANIFEST__": _script_json(manifest),
             "__REVIEW_DATA__": blob, "__REVIEW_SCRIPT__": _asset("viewer.js")}
    for key, value in parts.items():
        if page.count(key) != 1:
            raise RuntimeError(f"viewer.html must hold {key} exactly once")
    # one pass, so that nothing inserted is itself searched for placeholders
    return re.sub("|".join(map(re.escape, parts)), lambda m: parts[m.group(0)], page)
