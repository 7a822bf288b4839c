"""The authored contact override: ``int[] facekey:contact:<margin>`` on a face mesh.

Where the automatic eyelid margins or lip lines (``engine.contacts``) are wrong
for a mesh, an artist authors the margins as ordered point-index paths from one
corner to the other, e.g.::

    uniform int[] facekey:contact:upperLidLeft = [3190, 3201, ..., 3176]
    uniform int[] facekey:contact:lowerLidLeft = [3190, 3160, ..., 3176]

Margins: ``upperLidLeft``, ``lowerLidLeft``, ``upperLidRight``,
``lowerLidRight``, ``upperLip``, ``lowerLip`` (``engine.contacts.MARGINS``);
both margins of a feature are authored together (FaceKeySettingsAPI).
"""

from __future__ import annotations

import numpy as np

from ..engine.contacts import MARGINS
from ..errors import UsdFaceKeyError

PREFIX = "facekey:contact:"


def read_contact_overrides(character) -> dict:
    """``{margin: (p,) int64}`` authored on the character's mesh (empty when none).

    Raises UsdFaceKeyError for an index outside the mesh, a path shorter than 2
    or an attribute of another name under ``facekey:contact:``.
    """
    prim = character.stage.GetPrimAtPath(character.mesh_path)
    out = {}
    for attr in prim.GetAttributes():
        name = attr.GetName()
        if not name.startswith(PREFIX) or not attr.HasAuthoredValue():
            continue
        margin = name[len(PREFIX):]
        if margin not in MARGINS:
            raise UsdFaceKeyError(f"{name}: unknown contact margin (use one of {', '.join(MARGINS)})",
                                  character.file, character.mesh_path, code="mesh.contact_unknown")
        value = attr.Get()
        try:
            path = np.asarray(value, dtype=np.int64).ravel()
        except (TypeError, ValueError):
            raise UsdFaceKeyError(f"{name} must be an int[] of point indices", character.file,
                                  character.mesh_path, code="mesh.contact_type") from None
        if path.size < 2:
            raise UsdFaceKeyError(f"{name} needs at least 2 point indices, got {path.size}", character.file,
                                  character.mesh_path, code="mesh.contact_short")
        bad = path[(path < 0) | (path >= character.point_count)]
        if bad.size:
            raise UsdFaceKeyError(f"{name}: point index {int(bad[0])} is outside [0, {character.point_count})",
                                  character.file, character.mesh_path, code="mesh.contact_index")
        out[margin] = path
    return out
