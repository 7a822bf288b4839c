"""The secondary meshes of a whole character: teeth, gums, tongue, eyeballs, lashes and brows.

A whole character is its face mesh (``read_character``) plus every other Mesh
bound with ``SkelBindingAPI``. Each secondary mesh gets a role, from (first
that applies): ``--role MESH=ROLE`` (``roles``, keyed by prim path or prim
name), the ``facekey:role`` attribute (FaceKeySettingsAPI), the ``facial:role``
attribute (the shared data's convention), or its prim name (:data:`NAME_RULES`).
A mesh with no role is left untouched (a warning says so).

The role decides how generate treats the mesh (:data:`HANDLING`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from pxr import UsdGeom, UsdSkel

from ..engine.mesh import MeshError, TriangleMesh
from ..errors import UsdFaceKeyError
from .stage import attribute_value, authored_role

#: Every role a secondary mesh can have, and how generate treats it:
#: ``rigid`` moves as one body (per-shape rigid motion), ``eyeball`` turns about its
#: fitted sphere's centre, ``smooth`` follows the jaw (or the source's own mesh) point by
#: point, ``attached`` (lashes, brows) takes the motion of the nearest face point.
HANDLING = {
    "upperTeeth": "rigid", "lowerTeeth": "rigid", "teeth": "rigid",
    "gums": "smooth", "tongue": "smooth",
    "eyeLeft": "eyeball", "eyeRight": "eyeball",
    "eyelashes": "attached", "brows": "attached",
}
ROLES = ("face",) + tuple(HANDLING)

#: Prim-name rules (case-insensitive regular expressions, first match wins) for meshes
#: without a role attribute: the names of MakeHuman/MPFB helpers, ICT-FaceKit, Ready Player
#: Me (Wolf3D_Teeth, EyeLeft), MetaHuman (teeth_lod0, eyeLeft_lod0) and Audio2Face.
NAME_RULES = (
    (r"lash", "eyelashes"),
    (r"brow", "brows"),
    (r"tongue", "tongue"),
    (r"gum", "gums"),
    (r"(upper|top|up)[^a-z]?teeth|teeth[^a-z]?(upper|top|up)", "upperTeeth"),
    (r"(lower|bottom|low)[^a-z]?teeth|teeth[^a-z]?(lower|bottom|low)", "lowerTeeth"),
    (r"teeth|tooth", "teeth"),
    (r"eye.*(left|[^a-z]l$|[^a-z]l[^a-z])|(left|(^|[^a-z])l[^a-z]).*eye", "eyeLeft"),
    (r"eye.*(right|[^a-z]r$|[^a-z]r[^a-z])|(right|(^|[^a-z])r[^a-z]).*eye", "eyeRight"),
)


def role_from_name(name: str):
    """The role a prim name suggests, or None."""
    low = name.lower()
    for pattern, role in NAME_RULES:
        if re.search(pattern, low):
            return role
    return None


class NamedShapes:
    """Lookup of ``self.shapes`` (a list of ``Shape``) by name, for the characters' meshes."""

    @property
    def shape_names(self) -> list:
        return [s.name for s in self.shapes]

    def shape(self, name):
        for s in self.shapes:
            if s.name == name:
                return s
        raise KeyError(name)


@dataclass
class SecondaryMesh(NamedShapes):
    """A bound mesh of the character other than the face.

    Attributes
    ----------
    path : str
    role : str or None
        One of :data:`ROLES` (None: not classified, left untouched).
    role_origin : str
        ``"--role"``, ``"facekey:role"``, ``"facial:role"``, ``"name"`` or ``"none"``.
    points : (n, 3) float64
    mesh : TriangleMesh
    shapes : list of usdfacekey.usdio.read.Shape
        In ``skel:blendShapes`` order.
    """

    path: str
    role: str | None
    role_origin: str
    points: np.ndarray
    mesh: TriangleMesh
    shapes: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    @property
    def handling(self) -> str:
        return HANDLING.get(self.role, "untouched")

    @property
    def point_count(self) -> int:
        return int(len(self.points))


def parse_roles(items) -> dict:
    """``["MESH=ROLE", ...]`` (command line) -> ``{MESH: ROLE}``; a bad item is a usage error."""
    roles = {}
    for item in items or ():
        mesh, sep, role = str(item).partition("=")
        if not sep or not mesh or role not in ROLES + ("none",):
            raise UsdFaceKeyError(f"--role {item!r}: expected MESH=ROLE with ROLE one of "
                                  f"{', '.join(ROLES)} or none", code="usage")
        roles[mesh] = role
    return roles


def read_secondary(stage, file, face_path, roles=None, diag=None, read_shapes=None) -> list:
    """Every bound Mesh of ``stage`` except ``face_path``, as :class:`SecondaryMesh` (stage order).

    ``roles`` ``{prim path or name: role}`` overrides the authored roles (``"none"``: leave the
    mesh alone). ``read_shapes(stage, prim, n, file, diag)`` reads a mesh's BlendShapes."""
    roles = dict(roles or {})
    found = []
    for prim in stage.Traverse():
        path = str(prim.GetPath())
        if path == face_path or not prim.IsA(UsdGeom.Mesh) or not prim.HasAPI(UsdSkel.BindingAPI):
            continue
        override = roles.get(path, roles.get(prim.GetName()))
        if override is not None:
            role, origin = (None if override == "none" else override), "--role"
        else:
            role, origin = authored_role(prim)
            if role == "none":
                override = "none"
                role = None
            elif role is not None and role not in ROLES:
                if diag is not None:
                    diag.warn(f"unknown role '{role}' in {origin}; the mesh is left untouched", file, path,
                              code="mesh.role")
                role = None
            if role is None and override != "none":
                role, origin = role_from_name(prim.GetName()), "name"
        if role == "face":
            if diag is not None:
                diag.warn("a second mesh has the role face; it is left untouched (pick the face with --mesh)",
                          file, path, code="mesh.role")
            role = None
        if role is None:
            origin = "none" if origin != "--role" else origin
            if diag is not None and override != "none":
                diag.warn("cannot tell what this bound mesh is (no facekey:role / facial:role, name not "
                          "recognised); it is left untouched (use --role MESH=ROLE)", file, path, code="mesh.role")
        mesh = UsdGeom.Mesh(prim)
        pts = attribute_value(mesh.GetPointsAttr())
        points = np.asarray(pts if pts is not None else [], dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(attribute_value(mesh.GetFaceVertexCountsAttr()) or [], dtype=np.int64)
        indices = np.asarray(attribute_value(mesh.GetFaceVertexIndicesAttr()) or [], dtype=np.int64)
        if len(points) == 0 or counts.size == 0 or not np.all(np.isfinite(points)):
            if diag is not None:
                diag.warn("secondary mesh has no usable points or faces; left untouched", file, path,
                          code="mesh.role")
            continue
        left = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
        try:
            tri = TriangleMesh.from_polygons(points, counts, indices, left_handed=left)
        except MeshError as e:
            if diag is not None:
                diag.warn(f"secondary mesh has bad topology ({e}); left untouched", file, path, code="mesh.role")
            continue
        shapes = read_shapes(stage, prim, len(points), file, diag) if read_shapes else []
        found.append(SecondaryMesh(path, role, origin, points, tri, shapes))
    return found
