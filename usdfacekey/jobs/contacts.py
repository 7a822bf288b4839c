"""Contact features of a job's two characters, and what ``inspect`` shows of them.

    pair = contacts_for(source_char, target_char, source_points, marker_pairs, same_topology)
    info = contacts_summary(character, marker_pairs)     # the inspect command's dict

Hints: the markers (by their standard names, ``engine.contacts.MARKER_HINTS``),
else the meshes' hole loops; the target's authored override
(``facekey:contact:*``, ``usdio.contacts``) wins over both.
"""

from __future__ import annotations

from ..engine import contacts as engine_contacts
from ..usdio.contacts import read_contact_overrides


def _hints(marker_pairs, side):
    """``{marker name: index}`` of one side (``"source"`` / ``"target"``) of ``MarkerPairs``, or None."""
    if marker_pairs is None or not len(getattr(marker_pairs, "names", ()) or ()):
        return None
    indices = marker_pairs.source_indices if side == "source" else marker_pairs.target_indices
    return engine_contacts.marker_hints(marker_pairs.names, indices)


def contacts_for(source_char, target_char, source_points, marker_pairs=None, same_topology=False):
    """``(source Contacts, target Contacts)`` for ``engine.method.generate_shapes(contacts=...)``.

    ``source_points`` are the source's points in the target's frame and units.
    On the same topology the target's margins serve the source too.
    """
    return engine_contacts.contact_pair(
        source_points, source_char.mesh.triangles, target_char.points, target_char.mesh.triangles,
        source_markers=_hints(marker_pairs, "source"), target_markers=_hints(marker_pairs, "target"),
        target_overrides=read_contact_overrides(target_char), same_topology=same_topology)


def missing_message(pair) -> str | None:
    """One line naming the features that could not be found (None when all were)."""
    by_reason = {}      # one reason is said once, with every feature it holds for
    for side, c in zip(("source", "target"), pair):
        for feature, reason in c.problems.items():
            by_reason.setdefault(reason, []).append(f"{feature} on the {side}")
    parts = [f"{', '.join(features)} ({reason})" for reason, features in by_reason.items()]
    return ("contacts not carried over for: " + "; ".join(parts)) if parts else None


def contacts_summary(character, marker_pairs=None, side="target") -> dict:
    """What ``inspect`` shows: per feature how it was found, its margin paths and rest opening in mm.

    ``marker_pairs`` (``MarkerPairs``, optional) give hints; ``side`` says which of
    their index arrays names this character's points.
    """
    found = engine_contacts.find_contacts(character.points, character.mesh.triangles,
                                          _hints(marker_pairs, side), read_contact_overrides(character))
    return found.summary(character.points, character.meters_per_unit)


def format_contacts_summary(summary: dict) -> list:
    """Readable lines of ``contacts_summary`` (what ``inspect`` prints)."""
    lines = []
    for name, f in summary.items():
        if f["found"]:
            rest = "rest lid gap" if name.startswith("eye") else "rest lip opening"
            lines.append(f"contacts  {name:<9} from {f['origin']}: {f['upper_vertices']} upper + "
                         f"{f['lower_vertices']} lower margin points, {rest} {f['rest_mm']:.2f} mm")
        else:
            lines.append(f"contacts  {name:<9} not found: {f['reason']}")
    return lines
