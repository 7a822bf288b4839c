"""Authored normals on a target mesh: generated shapes carry no ``normalOffsets``.

UsdSkel applies a BlendShape's ``normalOffsets`` to the mesh's authored normals;
usdfacekey authors point offsets only, so where the target has authored normals
(``normals`` or ``primvars:normals``) a renderer that uses them shades every
generated shape with the rest pose's normals. :func:`authored_normals` finds
them so the job can say so (a warning, ``mesh.authored_normals``).
"""

from __future__ import annotations

from pxr import UsdGeom


def authored_normals(stage, mesh_path) -> str | None:
    """The name of the authored normals attribute of the mesh at ``mesh_path``, or None."""
    prim = stage.GetPrimAtPath(str(mesh_path)) if stage is not None else None
    if not prim:
        return None
    mesh = UsdGeom.Mesh(prim)
    if mesh.GetNormalsAttr().HasAuthoredValue():
        return "normals"
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        return "primvars:normals"
    return None
