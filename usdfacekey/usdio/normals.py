"""Authored normals on a mesh, and whether UsdSkel can offset them.

UsdSkel adds a BlendShape's ``normalOffsets`` to the mesh's authored normals, point by
point, so only normals with ``vertex`` or ``varying`` interpolation (one per point) can
follow a shape. :func:`read_authored_normals` reads them (``primvars:normals`` wins over
``normals``, as in USD); the writer computes ``normalOffsets`` for those
(``engine.normals``), and the job warns (``mesh.authored_normals``) when a target's
normals are faceVarying or uniform: its generated shapes then carry no normalOffsets and a
renderer that uses those normals shades every shape with the rest pose's normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom

#: Interpolations with one normal per point: the only ones UsdSkel's normalOffsets apply to.
PER_POINT = ("vertex", "varying")


@dataclass(frozen=True)
class AuthoredNormals:
    """The authored normals of a mesh.

    ``values`` is ``(n, 3)`` float64 (flattened if indexed) when UsdSkel can offset them,
    else None with the ``reason``.
    """

    attribute: str            # "primvars:normals" or "normals"
    interpolation: str
    values: np.ndarray | None = None
    reason: str = ""


def _value(attr):
    """The default value, else the first time sample (normals rarely vary over time)."""
    value = attr.Get(Usd.TimeCode.Default())
    if value is None:
        samples = attr.GetTimeSamples()
        value = attr.Get(samples[0]) if samples else None
    return value


def read_authored_normals(prim, point_count: int) -> AuthoredNormals | None:
    """The authored normals of the mesh ``prim`` (a ``Usd.Prim``), or None when it has none."""
    if not prim:
        return None
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if pv and pv.HasAuthoredValue():
        name, interpolation = "primvars:normals", pv.GetInterpolation()
        if interpolation in PER_POINT:
            value = pv.ComputeFlattened(Usd.TimeCode.Default())
            if value is None and pv.GetAttr().GetTimeSamples():
                value = pv.ComputeFlattened(pv.GetAttr().GetTimeSamples()[0])
        else:
            value = None
    else:
        mesh = UsdGeom.Mesh(prim)
        attr = mesh.GetNormalsAttr()
        if not attr.HasAuthoredValue():
            return None
        name, interpolation = "normals", mesh.GetNormalsInterpolation()
        value = _value(attr) if interpolation in PER_POINT else None
    if interpolation not in PER_POINT:
        return AuthoredNormals(name, interpolation, None, f"{interpolation} normals (UsdSkel offsets "
                               f"only per-point normals: vertex or varying)")
    values = np.asarray(value, dtype=np.float64).reshape(-1, 3) if value is not None else np.zeros((0, 3))
    if len(values) != point_count or not np.all(np.isfinite(values)):
        return AuthoredNormals(name, interpolation, None, f"{len(values)} {interpolation} normals for "
                               f"{point_count} points" if len(values) != point_count else "non-finite normals")
    return AuthoredNormals(name, interpolation, values)


def authored_normals(stage, mesh_path, point_count: int) -> AuthoredNormals | None:
    """:func:`read_authored_normals` of the mesh at ``mesh_path`` on ``stage`` (of ``point_count`` points)."""
    prim = stage.GetPrimAtPath(str(mesh_path)) if stage is not None else None
    if not prim:
        return None
    return read_authored_normals(prim, point_count)
