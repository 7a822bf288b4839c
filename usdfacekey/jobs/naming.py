"""The name-matching rule applied to a read pair (``usdfacekey.names``; README "Shape names").

``name_match`` pairs the source's shapes with the target's (a MAP.json, exact
names, then exporter prefixes and case ignored); ``as_source_names`` gives the
target with its matched shapes under their source names, which is what the
planning and the engine see (the writer keeps the target's own names).
"""

from __future__ import annotations

import dataclasses
import os

from ..errors import Diagnostics, UsdFaceKeyError
from ..names import NameMatch, check_name_map, match_names
from ..usdio.jsonfile import load_json
from ..usdio.read import Character


def load_name_map(name_map, source: Character, target: Character) -> dict:
    """``{source name: target name}`` from a MAP.json path or a dict, checked against the pair."""
    if name_map is None:
        return {}
    path = os.fspath(name_map) if isinstance(name_map, (str, os.PathLike)) else None
    data = load_json(path, "names") if path else name_map
    problems = check_name_map(data, source.shape_names, target.shape_names)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise UsdFaceKeyError(problems[0] + more, file=path, code="names.map")
    return dict(data)


def name_match(source: Character, target: Character, name_map=None,
               diagnostics: Diagnostics | None = None) -> NameMatch:
    """The pairs of the rule; ambiguous normalised names are a warning."""
    match = match_names(source.shape_names, target.shape_names, load_name_map(name_map, source, target))
    if diagnostics is not None:
        for key, ss, ts in match.ambiguous:
            diagnostics.warn(f"shape names {', '.join(ss)} (source) and {', '.join(ts)} (target) match only "
                             f"ignoring prefix and case, ambiguously ('{key}'); none of them is paired "
                             f"(pair them with --name-map)", target.file, target.mesh_path, code="names.ambiguous")
    return match


def as_source_names(target: Character, match: NameMatch) -> Character:
    """``target`` whose matched shapes carry their source shape's name (shared arrays, no copies)."""
    renamed = {t: s for s, t in match.pairs.items() if s != t}
    if not renamed:
        return target
    shapes = [dataclasses.replace(sh, name=renamed[sh.name]) if sh.name in renamed else sh for sh in target.shapes]
    return dataclasses.replace(target, shapes=shapes)
