"""Landmark markers between source and target: the one reader of MARKERS.json and of
the ``facekey:marker*`` attributes of FaceKeySettingsAPI.

MARKERS.json: ``{"markers": [{"name": "...", "source": i, "target": j}, ...]}``
(the format of ``markers_ict_makehuman.json``), point indices into the source
and target face meshes. ``parse_markers_json`` keeps going past bad entries
(the validator reports them all); ``read_markers_json`` refuses the first.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..engine.correspondence import Markers
from ..errors import UsdFaceKeyError
from .jsonfile import load_json
from .stage import attribute_value

#: The marker attributes on the target mesh (FaceKeySettingsAPI, ``schemas/schema.usda``).
MARKER_ATTRS = ("facekey:markerSourceIndices", "facekey:markerTargetIndices", "facekey:markerNames")

FORMAT = '{"markers": [{"name", "source", "target"}, ...]} with integer point indices'


@dataclass
class MarkerPairs:
    """Landmark pairs, from a MARKERS.json or authored in USD."""

    source_indices: np.ndarray     # (p,) int64, into the source mesh
    target_indices: np.ndarray     # (p,) int64, into the target mesh
    names: tuple                   # p names (generated if not given)
    file: str | None = None
    prim_path: str | None = None

    def as_markers(self) -> Markers:
        """The engine's ``Markers`` (checked there: lengths, names)."""
        return Markers(self.source_indices, self.target_indices, self.names)


@dataclass
class ParsedMarkers:
    """What a MARKERS.json holds: the good entries as ``pairs (p, 2)`` int64 with their
    ``names``, the positions of the entries without two integer point indices, and the
    ``(source, target)`` file names it says it pairs (each None when not a string)."""

    pairs: np.ndarray
    names: list
    bad_entries: list
    named_files: tuple = (None, None)


def _point_index(value):
    """A JSON point index: an integer (or integral float) that fits an int64, else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float) and (not np.isfinite(value) or value != int(value)):
        return None
    value = int(value)
    return value if -(1 << 62) < value < (1 << 62) else None


def parse_markers_json(path) -> ParsedMarkers:
    """Read a MARKERS.json; raises ``UsdFaceKeyError`` (``file.*``, ``markers.json``,
    ``markers.format``) when the file as a whole cannot be used."""
    data = load_json(path, "markers")
    if not isinstance(data, dict) or not isinstance(data.get("markers"), list):
        raise UsdFaceKeyError(f"markers must be {FORMAT}", file=os.fspath(path), code="markers.format")
    pairs, names, bad = [], [], []
    for k, entry in enumerate(data["markers"]):
        ends = [_point_index(entry.get(side)) for side in ("source", "target")] \
            if isinstance(entry, dict) else [None, None]
        if None in ends:
            bad.append(k)
            continue
        pairs.append(ends)
        names.append(str(entry.get("name", f"marker{k}")))
    named = tuple(data.get(side) if isinstance(data.get(side), str) else None for side in ("source", "target"))
    return ParsedMarkers(np.asarray(pairs, dtype=np.int64).reshape(-1, 2), names, bad, named)


def read_markers_json(path) -> MarkerPairs:
    """A MARKERS.json as ``MarkerPairs``; every entry must be good."""
    parsed = parse_markers_json(path)
    if parsed.bad_entries:
        raise UsdFaceKeyError(f"{len(parsed.bad_entries)} marker(s) lack integer 'source' and 'target' "
                              f"point indices (entries {', '.join(map(str, parsed.bad_entries[:10]))}); "
                              f"markers must be {FORMAT}", file=os.fspath(path), code="markers.format")
    return MarkerPairs(parsed.pairs[:, 0].copy(), parsed.pairs[:, 1].copy(), tuple(parsed.names),
                       os.fspath(path), None)


def read_marker_attributes(prim, file, path) -> MarkerPairs | None:
    """The mesh's authored marker pairs, or None when neither index array is authored."""
    values = []
    for name in MARKER_ATTRS:
        attr = prim.GetAttribute(name)
        values.append(attribute_value(attr) if attr and attr.HasAuthoredValue() else None)
    src, dst, names = values
    if src is None and dst is None:
        return None
    if src is None or dst is None:
        missing = MARKER_ATTRS[0] if src is None else MARKER_ATTRS[1]
        raise UsdFaceKeyError(f"markers: {missing} is not authored (both index arrays are needed)",
                              file, path, code="markers.format")
    src = np.asarray(src, dtype=np.int64).ravel()
    dst = np.asarray(dst, dtype=np.int64).ravel()
    if src.size != dst.size:
        raise UsdFaceKeyError(f"markers: {MARKER_ATTRS[0]} has {src.size} entries but "
                              f"{MARKER_ATTRS[1]} has {dst.size}", file, path, code="markers.format")
    names = tuple(str(n) for n in names) if names is not None and len(names) else \
        tuple(f"marker{i}" for i in range(src.size))
    if len(names) != src.size:
        raise UsdFaceKeyError(f"markers: {MARKER_ATTRS[2]} has {len(names)} entries for "
                              f"{src.size} markers", file, path, code="markers.format")
    return MarkerPairs(src, dst, names, file, path)


def has_marker_attributes(prim) -> bool:
    """The mesh carries marker pairs through the schema (``facekey:marker*``)."""
    attr = prim.GetAttribute(MARKER_ATTRS[0]) if prim else None
    return bool(attr and attr.HasAuthoredValue())
