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
import re
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from ..errors import Diagnostics, UsdFaceKeyError
from ..engine.mesh import MeshError, TriangleMesh

#: UsdGeom's fallback when a stage has no metersPerUnit (centimetres).
DEFAULT_METERS_PER_UNIT = 0.01
#: Default name of the region primvar / GeomSubset family.
DEFAULT_REGION_PRIMVAR = "faceRegion"
#: Name of the single region used when the asset has no region data.
WHOLE_FACE_REGION = "face"
#: How many offending items an error message lists before "...".
_LIST_MAX = 10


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
class Character:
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

    @property
    def point_count(self) -> int:
        return int(len(self.points))

    @property
    def face_count(self) -> int:
        return int(len(self.face_vertex_counts))

    @property
    def shape_names(self) -> list:
        return [s.name for s in self.shapes]

    def shape(self, name):
        for s in self.shapes:
            if s.name == name:
                return s
        raise KeyError(name)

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


def _summarise(items):
    items = [int(i) if isinstance(i, (np.integer, int)) else i for i in items]
    head = ", ".join(str(i) for i in items[:_LIST_MAX])
    return head + (f", ... ({len(items)} in all)" if len(items) > _LIST_MAX else "")


def tf_message(error, path=None):
    """The first human message of a Tf.ErrorException, without C++ locations."""
    text = str(error)
    found = re.findall(r" : '(.*?)'\s*(?=\n\s*Error in|$)", text, flags=re.S)
    msg = (found[0] if found else text.strip().splitlines()[-1] if text.strip() else "unknown error")
    msg = " ".join(msg.split())
    if path:
        for p in sorted({os.path.abspath(path), os.path.realpath(path), path}, key=len, reverse=True):
            msg = msg.replace(p + ":", "line ").replace(f"@{p}@", "the file")
    return msg


def open_stage(path_or_stage, role="input"):
    """Open a stage read-only-in-spirit (never saved). Returns ``(stage, file)``."""
    if isinstance(path_or_stage, Usd.Stage):
        layer = path_or_stage.GetRootLayer()
        real = layer.realPath or None
        return path_or_stage, (real if real else None)
    path = os.fspath(path_or_stage)
    if not os.path.exists(path):
        raise UsdFaceKeyError(f"{role} file does not exist", file=path, code="missing-file")
    if os.path.isdir(path):
        raise UsdFaceKeyError(f"{role} is a directory, not a USD file", file=path, code="missing-file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as e:
        raise UsdFaceKeyError(f"cannot open as a USD stage ({tf_message(e, path)})",
                              file=path, code="unreadable") from None
    if stage is None:
        raise UsdFaceKeyError("cannot open as a USD stage", file=path, code="unreadable")
    return stage, path


def find_face_meshes(stage):
    """Paths of candidate face meshes: Meshes with SkelBindingAPI that have blend shapes."""
    with_shapes, bound = [], []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or not prim.HasAPI(UsdSkel.BindingAPI):
            continue
        binding = UsdSkel.BindingAPI(prim)
        names = binding.GetBlendShapesAttr().Get() if binding.GetBlendShapesAttr() else None
        targets = binding.GetBlendShapeTargetsRel().GetTargets() if binding.GetBlendShapeTargetsRel() else []
        (with_shapes if (names or targets) else bound).append(str(prim.GetPath()))
    return with_shapes, bound


def _choose_mesh(stage, file, mesh_path):
    if mesh_path:
        prim = stage.GetPrimAtPath(mesh_path)
        if not prim or not prim.IsValid():
            raise UsdFaceKeyError("no prim at the given mesh path", file, mesh_path, code="mesh")
        if not prim.IsA(UsdGeom.Mesh):
            raise UsdFaceKeyError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh",
                                  file, mesh_path, code="mesh")
        return prim
    with_shapes, bound = find_face_meshes(stage)
    candidates = with_shapes or bound
    if not candidates:
        raise UsdFaceKeyError("no Mesh with SkelBindingAPI found (the face mesh must be bound "
                              "with UsdSkel.BindingAPI)", file, code="mesh")
    if len(candidates) > 1:
        raise UsdFaceKeyError(f"several face meshes ({_summarise(candidates)}); choose one with "
                              f"--mesh PRIMPATH", file, code="mesh",
                              details={"candidates": candidates})
    return stage.GetPrimAtPath(candidates[0])


def _get(attr):
    """Attribute value at the default time, else its earliest sample."""
    if not attr:
        return None
    value = attr.Get(Usd.TimeCode.Default())
    if value is None and attr.GetNumTimeSamples():
        value = attr.Get(Usd.TimeCode.EarliestTime())
    return value


def _read_offsets(attr, point_indices, n, file, path, what):
    value = _get(attr)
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
        dense = np.zeros((n, 3))
        np.add.at(dense, point_indices, off)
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
                              file, mesh_path, code="blendshape-lists")
    dupes = sorted({x for x in names if names.count(x) > 1})
    if dupes:
        raise UsdFaceKeyError(f"duplicate names in skel:blendShapes: {_summarise(dupes)}",
                              file, mesh_path, code="blendshape-lists")
    shapes = []
    for name, target in zip(names, targets):
        prim = stage.GetPrimAtPath(target)
        if not prim or not prim.IsValid():
            raise UsdFaceKeyError(f"blend shape '{name}' targets a missing prim", file, target,
                                  code="blendshape-target")
        if not prim.IsA(UsdSkel.BlendShape):
            raise UsdFaceKeyError(f"blend shape '{name}' targets a {prim.GetTypeName() or 'typeless'} "
                                  f"prim, not a BlendShape", file, target, code="blendshape-target")
        bs = UsdSkel.BlendShape(prim)
        pi = _get(bs.GetPointIndicesAttr())
        if pi is not None:
            pi = np.asarray(pi, dtype=np.int64)
            bad = np.flatnonzero((pi < 0) | (pi >= n))
            if bad.size:
                raise UsdFaceKeyError(f"pointIndices out of range [0, {n}): "
                                      f"{_summarise(pi[bad].tolist())}", file, target,
                                      code="point-indices")
        offsets = _read_offsets(bs.GetOffsetsAttr(), pi, n, file, target, "offsets")
        if bs.GetNormalOffsetsAttr().HasAuthoredValue():
            diag.warn("normalOffsets are ignored (normals are recomputed from the points)",
                      file, target, code="normal-offsets")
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
                          code="normal-offsets")
            ib_name = attr.GetName().split(":", 1)[1]
            inbetweens.append(Inbetween(ib_name, float(w), off))
        inbetweens.sort(key=lambda x: (x.weight, x.name))
        shapes.append(Shape(name, target, offsets, inbetweens))
    return shapes


def _faces_error(file, path, what, faces, code="regions"):
    faces = np.asarray(faces).tolist()
    return UsdFaceKeyError(f"{len(faces)} face(s) {what}: {_summarise(faces)}", file, path,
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
                                      f"{_summarise(bad.tolist())}", file,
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
              f"is one region", file, path, code="no-regions")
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


@dataclass
class MarkerPairs:
    """Landmark pairs authored in USD (``facekey:marker*`` of FaceKeySettingsAPI)."""

    source_indices: np.ndarray     # (p,) int64, into the source mesh
    target_indices: np.ndarray     # (p,) int64, into this mesh
    names: tuple                   # p names (generated if not authored)
    file: str | None = None
    prim_path: str | None = None


MARKER_ATTRS = ("facekey:markerSourceIndices", "facekey:markerTargetIndices", "facekey:markerNames")


def _read_markers(prim, file, path):
    """The mesh's authored marker pairs, or None when neither index array is authored."""
    values = []
    for name in MARKER_ATTRS:
        attr = prim.GetAttribute(name)
        values.append(_get(attr) if attr and attr.HasAuthoredValue() else None)
    src, dst, names = values
    if src is None and dst is None:
        return None
    if src is None or dst is None:
        missing = MARKER_ATTRS[0] if src is None else MARKER_ATTRS[1]
        raise UsdFaceKeyError(f"markers: {missing} is not authored (both index arrays are needed)",
                              file, path, code="markers")
    src = np.asarray(src, dtype=np.int64).ravel()
    dst = np.asarray(dst, dtype=np.int64).ravel()
    if src.size != dst.size:
        raise UsdFaceKeyError(f"markers: {MARKER_ATTRS[0]} has {src.size} entries but "
                              f"{MARKER_ATTRS[1]} has {dst.size}", file, path, code="markers")
    names = tuple(str(n) for n in names) if names is not None and len(names) else \
        tuple(f"marker{i}" for i in range(src.size))
    if len(names) != src.size:
        raise UsdFaceKeyError(f"markers: {MARKER_ATTRS[2]} has {len(names)} entries for "
                              f"{src.size} markers", file, path, code="markers")
    return MarkerPairs(src, dst, names, file, path)


def read_character(path_or_stage, mesh_path=None, region_primvar=None, diagnostics=None,
                   role="input", read_regions=True) -> Character:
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

    Raises
    ------
    UsdFaceKeyError
    """
    diag = diagnostics if diagnostics is not None else Diagnostics()
    stage, file = open_stage(path_or_stage, role)
    prim = _choose_mesh(stage, file, mesh_path)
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
                  f"{DEFAULT_METERS_PER_UNIT} (centimetres)", file, code="units")

    pts = _get(mesh.GetPointsAttr())
    if pts is None or len(pts) == 0:
        raise UsdFaceKeyError("mesh has no points", file, path, code="mesh")
    points = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
        raise UsdFaceKeyError(f"points contain NaN or infinite values at {_summarise(bad.tolist())}",
                              file, path, code="mesh")
    counts = np.asarray(_get(mesh.GetFaceVertexCountsAttr()) or [], dtype=np.int64)
    indices = np.asarray(_get(mesh.GetFaceVertexIndicesAttr()) or [], dtype=np.int64)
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
                     markers=_read_markers(prim, file, path))
