"""Read a UsdSkel face character into arrays.

``read_character(path_or_stage)`` finds the face Mesh (the Mesh with
SkelBindingAPI that has blend shapes), and returns a :class:`Character`:
points, polygons, orientation, units, every BlendShape (sparse offsets made
dense, inbetweens), the face-region partition and the SkelAnimation that
drives the mesh. Every inconsistency is a :class:`~usdfacekey.errors.UsdFaceKeyError`
naming the file and the prim; non-fatal findings go to ``Diagnostics``.

Arrays follow the math modules: ``points (n, 3) float64``, offsets
``(n, 3) float64`` per shape (zero where the sparse offsets give nothing).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from ..engine.mesh import MeshError, TriangleMesh
from ..errors import Diagnostics, UsdFaceKeyError
from .budget import bounded_reads
from .character import NamedShapes, read_secondary
from .markers import MarkerPairs, read_marker_attributes
from .stage import attribute_value, choose_mesh, open_stage, summarise

#: UsdGeom's fallback when a stage has no metersPerUnit (centimetres).
DEFAULT_METERS_PER_UNIT = 0.01
#: Default name of the region primvar / GeomSubset family.
DEFAULT_REGION_PRIMVAR = "faceRegion"
#: Name of the single region used when the asset has no region data.
WHOLE_FACE_REGION = "face"


@dataclass
class Inbetween:
    """An inbetween of a BlendShape: ``name``, ``weight`` and dense ``offsets (n, 3)``."""

    name: str
    weight: float
    offsets: np.ndarray


@dataclass
class Shape:
    """One BlendShape of a character.

    Attributes
    ----------
    name : str
        The name in ``skel:blendShapes``.
    prim_path : str
        The BlendShape prim targeted in ``skel:blendShapeTargets``.
    offsets : (n, 3) float64
        Dense offsets (sparse ``pointIndices`` expanded, zeros elsewhere).
    inbetweens : list of Inbetween
        Sorted by weight.
    """

    name: str
    prim_path: str
    offsets: np.ndarray
    inbetweens: list = field(default_factory=list)


@dataclass
class Character(NamedShapes):
    """A face character read from a USD stage.

    Keeps a reference to its ``stage`` so that prims stay valid.

    Attributes
    ----------
    file : str or None
        The path it was read from (as given), None for an in-memory stage.
    stage : Usd.Stage
    mesh_path : str
    points : (n, 3) float64
    face_vertex_counts : (f,) int64
    face_vertex_indices : (sum(counts),) int64
    left_handed : bool
    meters_per_unit : float
    mesh : TriangleMesh
        Right-handed fan triangulation with ``triangle_face``.
    shapes : list of Shape
        In ``skel:blendShapes`` order.
    region_names : list of str
    face_regions : (f,) int64
        Region id (index into ``region_names``) per face.
    region_source : str
        Where the regions came from (``"primvar faceRegion"``, ``"GeomSubset family ..."``
        or ``"none"``).
    animation_path : str or None
        The SkelAnimation driving the mesh, if any.
    content_hash : str or None
        sha256 of the root layer file's bytes.
    """

    file: str | None
    stage: Usd.Stage
    mesh_path: str
    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    left_handed: bool
    meters_per_unit: float
    mesh: TriangleMesh
    shapes: list
    region_names: list
    face_regions: np.ndarray
    region_source: str
    animation_path: str | None = None
    content_hash: str | None = None
    #: Landmark pairs authored on the mesh (FaceKeySettingsAPI), or None:
    #: ``MarkerPairs(source_indices, target_indices, names)``.
    markers: "MarkerPairs | None" = None
    #: The character's other bound meshes (teeth, eyes, ...): ``usdio.character.SecondaryMesh``.
    secondary: list = field(default_factory=list)

    @property
    def point_count(self) -> int:
        return int(len(self.points))

    @property
    def face_count(self) -> int:
        return int(len(self.face_vertex_counts))

    @property
    def triangle_regions(self) -> np.ndarray:
        """Region id per triangle, ``(m,) int64`` (faces spread to their triangles)."""
        return self.face_regions[self.mesh.triangle_face]

    def region_face_counts(self) -> dict:
        counts = np.bincount(self.face_regions, minlength=len(self.region_names))
        return {name: int(c) for name, c in zip(self.region_names, counts)}


def file_sha256(path) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_offsets(attr, point_indices, n, file, path, what):
    value = attribute_value(attr)
    if value is None:
        raise UsdFaceKeyError(f"{what} has no value", file, path, code="offsets")
    off = np.asarray(value, dtype=np.float64).reshape(-1, 3)
    if point_indices is None:
        if len(off) != n:
            raise UsdFaceKeyError(f"{what} has {len(off)} entries but the mesh has {n} points "
                                  f"(and no pointIndices)", file, path, code="offsets")
        dense = off.copy()
    else:
        if len(off) != len(point_indices):
            raise UsdFaceKeyError(f"{what} has {len(off)} entries but pointIndices has "
                                  f"{len(point_indices)}", file, path, code="offsets")
        # Summed where indices repeat, in their order, from +0: the numbers of ``np.add.at``
        # (which took 7 ms per 148k-point shape).
        dense = np.stack([np.bincount(point_indices, off[:, c], minlength=n) for c in range(3)], axis=1)
    if not np.all(np.isfinite(dense)):
        raise UsdFaceKeyError(f"{what} contains NaN or infinite values", file, path, code="offsets")
    return dense


def _read_shapes(stage, mesh_prim, n, file, diag):
    mesh_path = str(mesh_prim.GetPath())
    binding = UsdSkel.BindingAPI(mesh_prim)
    names_attr = binding.GetBlendShapesAttr()
    names = list(names_attr.Get() or []) if names_attr else []
    rel = binding.GetBlendShapeTargetsRel()
    targets = [str(t) for t in (rel.GetForwardedTargets() if rel else [])]
    if len(names) != len(targets):
        raise UsdFaceKeyError(f"skel:blendShapes has {len(names)} names but skel:blendShapeTargets "
                              f"has {len(targets)} targets (they must pair up one to one)",
                              file, mesh_path, code="blendshape.names_targets_length")
    dupes = sorted({x for x in names if names.count(x) > 1})
    if dupes:
        raise UsdFaceKeyError(f"duplicate names in skel:blendShapes: {summarise(dupes)}",
                              file, mesh_path, code="blendshape.names_targets_length")
    shapes = []
    for name, target in zip(names, targets):
        prim = stage.GetPrimAtPath(target)
        if not prim or not prim.IsValid():
            raise UsdFaceKeyError(f"blend shape '{name}' targets a missing prim", file, target,
                                  code="blendshape.missing_prim")
        if not prim.IsA(UsdSkel.BlendShape):
            raise UsdFaceKeyError(f"blend shape '{name}' targets a {prim.GetTypeName() or 'typeless'} "
                                  f"prim, not a BlendShape", file, target, code="blendshape.not_a_blendshape")
        bs = UsdSkel.BlendShape(prim)
        pi = attribute_value(bs.GetPointIndicesAttr())
        if pi is not None:
            pi = np.asarray(pi, dtype=np.int64)
            bad = np.flatnonzero((pi < 0) | (pi >= n))
            if bad.size:
                raise UsdFaceKeyError(f"pointIndices out of range [0, {n}): "
                                      f"{summarise(pi[bad].tolist())}", file, target,
                                      code="offsets.point_indices_range")
        offsets = _read_offsets(bs.GetOffsetsAttr(), pi, n, file, target, "offsets")
        if bs.GetNormalOffsetsAttr().HasAuthoredValue():
            diag.warn("normalOffsets are ignored (normals are recomputed from the points)",
                      file, target, code="blendshape.normal_offsets_ignored")
        inbetweens = []
        for ib in bs.GetInbetweens():
            w = ib.GetWeight()
            attr = ib.GetAttr()
            if w is None:
                raise UsdFaceKeyError(f"inbetween {attr.GetName()} has no weight", file, target,
                                      code="inbetween")
            off = _read_offsets(attr, pi, n, file, target, f"inbetween {attr.GetName()}")
            if ib.GetNormalOffsetsAttr() and ib.GetNormalOffsetsAttr().HasAuthoredValue():
                diag.warn(f"normalOffsets of inbetween {attr.GetName()} are ignored", file, target,
                          code="blendshape.normal_offsets_ignored")
            ib_name = attr.GetName().split(":", 1)[1]
            inbetweens.append(Inbetween(ib_name, float(w), off))
        inbetweens.sort(key=lambda x: (x.weight, x.name))
        shapes.append(Shape(name, target, offsets, inbetweens))
    return shapes


def _faces_error(file, path, what, faces, code="regions"):
    faces = np.asarray(faces).tolist()
    return UsdFaceKeyError(f"{len(faces)} face(s) {what}: {summarise(faces)}", file, path,
                           code=code, details={"faces": faces[:1000]})


def _read_regions(mesh_prim, face_count, file, primvar_name, diag):
    path = str(mesh_prim.GetPath())
    pv = UsdGeom.PrimvarsAPI(mesh_prim).GetPrimvar(primvar_name)
    if pv and pv.HasValue():
        where = f"{path}.{pv.GetAttr().GetName()}"
        interp = pv.GetInterpolation()
        if interp != UsdGeom.Tokens.uniform:
            raise UsdFaceKeyError(f"region primvar '{primvar_name}' has interpolation '{interp}', "
                                  f"expected 'uniform' (one value per face)", file, where,
                                  code="regions")
        values = list(pv.Get() or [])
        type_name = pv.GetTypeName()
        if pv.IsIndexed():
            indices = np.asarray(pv.GetIndices() or [], dtype=np.int64)
        else:
            indices = None
        if type_name.scalarType in (Sdf.ValueTypeNames.Token, Sdf.ValueTypeNames.String):
            values = [str(v) for v in values]
            if indices is None:
                names = sorted(set(values))
                lookup = {v: i for i, v in enumerate(names)}
                regions = np.array([lookup[v] for v in values], dtype=np.int64)
            else:
                names, regions = _dedupe_names(values, indices)
        elif type_name.scalarType in (Sdf.ValueTypeNames.Int, Sdf.ValueTypeNames.UInt,
                                      Sdf.ValueTypeNames.Int64, Sdf.ValueTypeNames.UChar):
            ints = np.asarray(values, dtype=np.int64)
            if indices is not None:
                bad = np.flatnonzero((indices < 0) | (indices >= len(ints)))
                if bad.size:
                    raise _faces_error(file, where, f"have region indices out of range [0, "
                                       f"{len(ints)})", bad)
                ints = ints[indices]
            ids = sorted(set(ints.tolist()))
            names = [f"region{i}" for i in ids]
            lookup = {v: k for k, v in enumerate(ids)}
            regions = np.array([lookup[v] for v in ints.tolist()], dtype=np.int64)
            indices = None
        else:
            raise UsdFaceKeyError(f"region primvar '{primvar_name}' has type {type_name}; expected "
                                  f"token[], string[] or int[]", file, where, code="regions")
        if indices is not None:
            bad = np.flatnonzero((indices < 0) | (indices >= len(values)))
            if bad.size:
                raise _faces_error(file, where, "are in no region (index out of range [0, "
                                   f"{len(values)}))", bad)
        if len(regions) != face_count:
            raise UsdFaceKeyError(f"region primvar '{primvar_name}' has {len(regions)} values but the "
                                  f"mesh has {face_count} faces", file, where, code="regions")
        return names, regions, f"primvar {primvar_name}"

    subsets = UsdGeom.Subset.GetGeomSubsets(UsdGeom.Imageable(mesh_prim), UsdGeom.Tokens.face,
                                            primvar_name)
    if subsets:
        family_type = UsdGeom.Subset.GetFamilyType(UsdGeom.Imageable(mesh_prim), primvar_name)
        if family_type != UsdGeom.Tokens.partition:
            diag.warn(f"GeomSubset family '{primvar_name}' has familyType '{family_type}'; it is "
                      f"used as a partition", file, path, code="regions")
        owner = np.full(face_count, -1, dtype=np.int64)
        twice = set()
        names = []
        for k, subset in enumerate(sorted(subsets, key=lambda s: s.GetPrim().GetName())):
            names.append(subset.GetPrim().GetName())
            idx = np.asarray(subset.GetIndicesAttr().Get() or [], dtype=np.int64)
            bad = idx[(idx < 0) | (idx >= face_count)]
            if bad.size:
                raise UsdFaceKeyError(f"GeomSubset indices out of range [0, {face_count}): "
                                      f"{summarise(bad.tolist())}", file,
                                      str(subset.GetPath()), code="regions")
            twice.update(idx[owner[idx] >= 0].tolist())
            owner[idx] = k
        if twice:
            raise _faces_error(file, path, f"are in two regions of GeomSubset family "
                               f"'{primvar_name}'", sorted(twice))
        none = np.flatnonzero(owner < 0)
        if none.size:
            raise _faces_error(file, path, f"are in no region of GeomSubset family "
                               f"'{primvar_name}'", none)
        return names, owner, f"GeomSubset family {primvar_name}"

    diag.warn(f"no region data (primvar or GeomSubset family '{primvar_name}'); the whole face "
              f"is one region", file, path, code="regions.none")
    return [WHOLE_FACE_REGION], np.zeros(face_count, dtype=np.int64), "none"


def _dedupe_names(values, indices):
    """Indexed token primvar -> (unique names in first-listed order, region per face)."""
    names, remap = [], []
    for v in values:
        if v not in names:
            names.append(v)
        remap.append(names.index(v))
    remap = np.asarray(remap, dtype=np.int64)
    safe = np.clip(indices, 0, max(len(values) - 1, 0))
    return names, (remap[safe] if len(values) else np.zeros_like(indices))


def _find_animation(mesh_prim):
    """Path of the SkelAnimation that drives the mesh (through its skeleton binding)."""
    root = UsdSkel.Root.Find(mesh_prim)
    if not root:
        return None
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel = UsdSkel.BindingAPI(mesh_prim).GetInheritedSkeleton()
    if not skel:
        return None
    query = cache.GetSkelQuery(skel)
    anim = query.GetAnimQuery() if query else None
    if anim and anim.GetPrim() and anim.GetPrim().IsA(UsdSkel.Animation):
        return str(anim.GetPrim().GetPath())
    return None


@bounded_reads   # declared sizes bounded by the file size
def read_character(path_or_stage, mesh_path=None, region_primvar=None, diagnostics=None,
                   role="input", read_regions=True, load_payloads=True, roles=None) -> Character:
    """Read the face character of a USD file or stage.

    Parameters
    ----------
    path_or_stage : str, os.PathLike or Usd.Stage
    mesh_path : str, optional
        The face Mesh; needed only when the stage has several candidates.
    region_primvar : str, optional
        Name of the region primvar / GeomSubset family. Default: the mesh's
        ``facekey:regionPrimvar`` (FaceKeySettingsAPI) if authored, else ``faceRegion``.
    diagnostics : Diagnostics, optional
        Collects warnings (missing metersPerUnit, ignored normalOffsets, no regions).
    role : str
        "source" or "target", used in messages.
    read_regions : bool
        False: skip the region data (one region, no warning), e.g. for a source.
    load_payloads : bool
        False opens a path with ``Usd.Stage.LoadNone`` (a stage is used as given).
    roles : dict, optional
        ``{mesh path or name: role}`` for the secondary meshes (``--role``; see usdio.character).

    Raises
    ------
    UsdFaceKeyError
    """
    diag = diagnostics if diagnostics is not None else Diagnostics()
    opened = open_stage(path_or_stage, role, load_payloads)
    stage, file = opened.stage, opened.file
    prim = choose_mesh(stage, file, mesh_path)
    path = str(prim.GetPath())
    mesh = UsdGeom.Mesh(prim)

    if stage.HasAuthoredMetadata(UsdGeom.Tokens.metersPerUnit):
        mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
        if not mpu > 0 or not np.isfinite(mpu):
            raise UsdFaceKeyError(f"metersPerUnit is {mpu}; it must be positive", file,
                                  code="units")
    else:
        mpu = DEFAULT_METERS_PER_UNIT
        diag.warn(f"stage has no metersPerUnit; assuming the UsdGeom default "
                  f"{DEFAULT_METERS_PER_UNIT} (centimetres)", file, code="units.missing_meters_per_unit")

    pts = attribute_value(mesh.GetPointsAttr())
    if pts is None or len(pts) == 0:
        raise UsdFaceKeyError("mesh has no points", file, path, code="mesh")
    points = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
        raise UsdFaceKeyError(f"points contain NaN or infinite values at {summarise(bad.tolist())}",
                              file, path, code="mesh")
    counts = np.asarray(attribute_value(mesh.GetFaceVertexCountsAttr()) or [], dtype=np.int64)
    indices = np.asarray(attribute_value(mesh.GetFaceVertexIndicesAttr()) or [], dtype=np.int64)
    if counts.size == 0:
        raise UsdFaceKeyError("mesh has no faces (faceVertexCounts is empty)", file, path, code="mesh")
    orientation = mesh.GetOrientationAttr().Get()
    left = orientation == UsdGeom.Tokens.leftHanded
    try:
        tri = TriangleMesh.from_polygons(points, counts, indices, left_handed=left)
    except MeshError as e:
        raise UsdFaceKeyError(f"bad topology: {e}", file, path, code="mesh") from None
    if tri.triangle_count == 0:
        raise UsdFaceKeyError("mesh has no triangles (every face has fewer than 3 vertices)",
                              file, path, code="mesh")

    if region_primvar is None:
        attr = prim.GetAttribute("facekey:regionPrimvar")
        region_primvar = (attr.Get() if attr and attr.HasAuthoredValue() else None) \
            or DEFAULT_REGION_PRIMVAR
    shapes = _read_shapes(stage, prim, len(points), file, diag)
    if read_regions:
        names, regions, source = _read_regions(prim, len(counts), file, region_primvar, diag)
    else:
        names, regions, source = [WHOLE_FACE_REGION], np.zeros(len(counts), np.int64), "not read"
    return Character(file=file, stage=stage, mesh_path=path, points=points,
                     face_vertex_counts=counts, face_vertex_indices=indices, left_handed=left,
                     meters_per_unit=mpu, mesh=tri, shapes=shapes, region_names=list(names),
                     face_regions=np.asarray(regions, dtype=np.int64), region_source=source,
                     animation_path=_find_animation(prim),
                     content_hash=file_sha256(file) if file and os.path.isfile(file) else None,
                     markers=read_marker_attributes(prim, file, path),
                     secondary=read_secondary(stage, file, path, roles, diag, _read_shapes))
