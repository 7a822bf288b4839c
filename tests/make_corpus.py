"""Build a corpus of malformed inputs for ``usdfacekey generate``.

    python tests/make_corpus.py DIR        # writes DIR/<case>/... and DIR/cases.json

Every case starts from a small VALID same-topology pair, the project's
sample assets (``sample_assets/sample_source.usda`` and
``sample_target.usda``; if they are missing, a 9x9-point grid pair built here
with pxr), and breaks one thing. Each case lives in its
own folder with its own copies of the inputs, so a test can check that every
input byte stays as it was. ``CASES`` lists them with the problem each one
exercises (the note the issue asks for).

A case is a :class:`Case`: ``args`` is the argv after ``usdfacekey`` (paths
relative to the case folder), ``output`` the output path generate is given,
``preexisting`` whether a file is at the output path before the run (it must
then be unchanged afterwards), ``expect`` a fragment the one-line error
message must contain.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

GRID = 9                 # points per side; (GRID-1)^2 quad faces
SOURCE_SHAPES = ["jawOpen", "smile", "blink", "browUp"]
TRAINING = ["jawOpen", "smile"]


@dataclass
class Case:
    name: str
    problem: str
    args: list
    output: str | None = "out.usda"
    preexisting: bool = False
    expect: str = ""
    skip_if_root: bool = False
    inputs: list = field(default_factory=list)


# --------------------------------------------------------------------------- valid pair


def grid(n=GRID, size=10.0, bulge=1.0):
    """Points (n*n, 3), faceVertexCounts, faceVertexIndices of a gently curved grid."""
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u)
    z = bulge * (1 - (x ** 2 + y ** 2) / (size ** 2))
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    quads = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            quads.append([a, a + 1, a + n + 1, a + n])
    quads = np.array(quads)
    return points, np.full(len(quads), 4), quads.ravel()


def shape_offsets(points, name, gain=1.0):
    """A smooth bump per shape name, (n, 3)."""
    centres = {"jawOpen": (0, -3), "smile": (3, -2), "blink": (-2, 3), "browUp": (2, 4)}
    dirs = {"jawOpen": (0, -1, 0.2), "smile": (0.5, 0.5, 0), "blink": (0, -0.4, 0.1),
            "browUp": (0, 0.6, 0)}
    name = name if name in centres else SOURCE_SHAPES[len(name) % len(SOURCE_SHAPES)]
    c = np.array(centres[name], dtype=float)
    w = np.exp(-np.sum((points[:, :2] - c) ** 2, axis=1) / 4.0)
    return gain * w[:, None] * np.array(dirs[name], dtype=float)[None]


def write_face(path, root="Face", names=SOURCE_SHAPES, gain=1.0, bulge=1.0, n=GRID,
               meters_per_unit=0.01, regions=True):
    """Write a valid UsdSkel face asset (usda or usdc by extension)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
    if os.path.exists(path):
        os.remove(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    skel_root = UsdSkel.Root.Define(stage, f"/{root}")
    stage.SetDefaultPrim(skel_root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, f"/{root}/Skel")
    skel.CreateJointsAttr(["root"])
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, f"/{root}/Skel/Anim")
    anim.CreateBlendShapesAttr(list(names))
    anim.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.0] * len(names)))
    UsdSkel.BindingAPI.Apply(skel_root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])
    UsdSkel.BindingAPI(skel_root.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    UsdGeom.Xform.Define(stage, f"/{root}/Geom")
    mesh = UsdGeom.Mesh.Define(stage, f"/{root}/Geom/Face")
    points, counts, indices = grid(n, bulge=bulge)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    targets = []
    for name in names:
        bs = UsdSkel.BlendShape.Define(stage, f"/{root}/Geom/Face/{name}")
        off = shape_offsets(points, name, gain)
        keep = np.flatnonzero(np.linalg.norm(off, axis=1) > 1e-6)
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(off[keep].astype(np.float32)))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(keep.astype(np.int32)))
        targets.append(bs.GetPath())
    binding.CreateBlendShapesAttr(list(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    if regions:
        faces = len(counts)
        centres_x = points[indices.reshape(-1, 4)].mean(axis=1)[:, 0]
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar(
            "faceRegion", Sdf.ValueTypeNames.TokenArray, UsdGeom.Tokens.uniform)
        pv.Set(["left", "right"])
        pv.SetIndices(Vt.IntArray.FromNumpy((centres_x < 0).astype(np.int32)))
        assert faces == len(centres_x)
    stage.GetRootLayer().Save()
    return str(path)


def write_valid_pair(folder):
    """``src.usda`` (4 shapes) and ``tgt.usda`` (different shape, 2 training shapes); returns paths."""
    os.makedirs(folder, exist_ok=True)
    src = write_face(os.path.join(folder, "src.usda"), "Source")
    tgt = write_face(os.path.join(folder, "tgt.usda"), "Target", names=TRAINING, gain=1.3, bulge=1.6)
    return src, tgt


# --------------------------------------------------------------------------- mutations


def _edit(path, edit):
    """Open ``path`` as a stage, run ``edit(stage)``, save."""
    from pxr import Usd
    stage = Usd.Stage.Open(path)
    edit(stage)
    stage.GetRootLayer().Save()


def _mesh(stage):
    from pxr import UsdGeom
    return next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))


def _shape(stage, name):
    from pxr import UsdSkel
    mesh = _mesh(stage)
    return UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild(name)))


def _set_points(stage, fn):
    from pxr import Vt
    m = _mesh(stage)
    p = np.array(m.GetPointsAttr().Get(), dtype=np.float32)
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(fn(p).astype(np.float32)))


def _set_offsets(stage, name, fn, indices_fn=None):
    from pxr import Vt
    bs = _shape(stage, name)
    off = np.array(bs.GetOffsetsAttr().Get(), dtype=np.float32)
    bs.GetOffsetsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(fn(off), dtype=np.float32)))
    if indices_fn:
        pi = np.array(bs.GetPointIndicesAttr().Get(), dtype=np.int32)
        bs.GetPointIndicesAttr().Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(indices_fn(pi),
                                                                                  dtype=np.int32)))


def _binding(stage):
    from pxr import UsdSkel
    return UsdSkel.BindingAPI(_mesh(stage).GetPrim())


def _region_pv(stage):
    from pxr import UsdGeom
    return UsdGeom.PrimvarsAPI(_mesh(stage).GetPrim()).GetPrimvar("faceRegion")


def _subsets(overlap=False, gap=False):
    def edit(stage):
        from pxr import UsdGeom, Vt
        m = _mesh(stage)
        pv = _region_pv(stage)
        idx = np.array(pv.GetIndices())
        m.GetPrim().RemoveProperty(pv.GetAttr().GetName())
        m.GetPrim().RemoveProperty(pv.GetAttr().GetName() + ":indices")
        left = np.flatnonzero(idx == idx[0])
        right = np.flatnonzero(idx != idx[0])
        if overlap:
            left = np.concatenate([left, right[:3]])
        if gap:
            right = right[2:]
        img = UsdGeom.Imageable(m.GetPrim())
        for name, faces in (("left", left), ("right", right)):
            UsdGeom.Subset.CreateGeomSubset(img, name, UsdGeom.Tokens.face,
                                            Vt.IntArray([int(f) for f in faces]), "faceRegion",
                                            UsdGeom.Tokens.partition)
    return edit


def _drop_last_face(stage):
    from pxr import Vt
    m = _mesh(stage)
    counts = list(m.GetFaceVertexCountsAttr().Get())
    indices = list(m.GetFaceVertexIndicesAttr().Get())
    m.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts[:-1]))
    m.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices[:-counts[-1]]))
    pv = _region_pv(stage)
    if pv:
        pv.SetIndices(Vt.IntArray(list(pv.GetIndices())[:-1]))


def _text_replace(path, old, new):
    with open(path, encoding="utf-8") as f:
        text = f.read()
    assert old in text, (path, old)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text.replace(old, new, 1))


def _write_markers(path, pairs):
    with open(path, "w", encoding="utf-8") as f:
        json.dump({"source": "src.usda", "target": "tgt.usda",
                   "markers": [{"name": f"m{i}", "source": s, "target": t}
                               for i, (s, t) in enumerate(pairs)]}, f)


def _make_handmade(path):
    from pxr import Sdf
    layer = Sdf.Layer.CreateNew(path)
    layer.customLayerData = {"note": "hand-made by an artist"}
    Sdf.PrimSpec(layer, "ArtistWork", Sdf.SpecifierDef, "Xform")
    layer.Save()


GEN = ["generate", "src.usda", "tgt.usda", "-o", "out.usda"]


def _gen(*extra, src="src.usda", tgt="tgt.usda", out="out.usda"):
    return ["generate", src, tgt, "-o", out, *extra]


SAMPLES = Path(__file__).resolve().parents[1] / "sample_assets"


def base_pair(folder, use_samples=True):
    """The valid pair every case starts from: the sample assets, else the grid pair."""
    os.makedirs(folder, exist_ok=True)
    s, t = SAMPLES / "sample_source.usda", SAMPLES / "sample_target.usda"
    if use_samples and s.is_file() and t.is_file():
        shutil.copy(s, os.path.join(folder, "src.usda"))
        shutil.copy(t, os.path.join(folder, "tgt.usda"))
        return os.path.join(folder, "src.usda"), os.path.join(folder, "tgt.usda")
    return write_valid_pair(folder)


@dataclass
class BaseInfo:
    """What the mutations need to know about the base pair."""

    src_mesh: str
    tgt_mesh: str
    src_names: list
    tgt_names: list
    generated: list
    training: list
    faces: int
    points: int


def describe(src, tgt):
    from pxr import Usd
    s, t = Usd.Stage.Open(src), Usd.Stage.Open(tgt)
    sm, tm = _mesh(s), _mesh(t)
    sn = list(_binding(s).GetBlendShapesAttr().Get())
    tn = list(_binding(t).GetBlendShapesAttr().Get())
    return BaseInfo(str(sm.GetPath()), str(tm.GetPath()), sn, tn, [x for x in sn if x not in tn],
                    [x for x in sn if x in tn], len(tm.GetFaceVertexCountsAttr().Get()),
                    len(tm.GetPointsAttr().Get()))


def build_corpus(root, use_samples=True):
    """Write every case under ``root``; return the list of :class:`Case`."""
    from pxr import Sdf, UsdGeom, Vt
    root = os.path.abspath(root)
    base = os.path.join(root, "_base")
    src0, tgt0 = base_pair(base, use_samples)
    info = describe(src0, tgt0)
    G1, G2, T1 = info.generated[0], info.generated[1], info.training[0]
    BIG = 10 ** 6
    with open(src0, "rb") as f:
        src_bytes = f.read()
    # A crate copy of the target, for byte-level truncation.
    crate = os.path.join(base, "tgt.usdc")
    Sdf.Layer.FindOrOpen(tgt0).Export(crate)

    cases = []

    def case(name, problem, args=None, setup=None, expect="", output="out.usda", preexisting=False,
             skip_if_root=False):
        folder = os.path.join(root, name)
        if os.path.exists(folder):
            shutil.rmtree(folder)
        os.makedirs(folder)
        shutil.copy(src0, os.path.join(folder, "src.usda"))
        shutil.copy(tgt0, os.path.join(folder, "tgt.usda"))
        if setup:
            setup(folder)
        cases.append(Case(name, problem, list(args or GEN), output, preexisting, expect,
                          skip_if_root))

    def tgt_edit(fn):
        return lambda d: _edit(os.path.join(d, "tgt.usda"), fn)

    def src_edit(fn):
        return lambda d: _edit(os.path.join(d, "src.usda"), fn)

    def write_bytes(name, data):
        def setup(d):
            with open(os.path.join(d, name), "wb") as f:
                f.write(data)
        return setup

    with open(crate, "rb") as f:
        crate_bytes = f.read()
    with open(tgt0, "rb") as f:
        tgt_text = f.read()

    # --- unreadable files
    case("truncated_usdc", "target .usdc cut to half its bytes", _gen(tgt="tgt.usdc"),
         write_bytes("tgt.usdc", crate_bytes[: len(crate_bytes) // 2]), "cannot open")
    case("truncated_usda", "target .usda cut in the middle of a prim", None,
         write_bytes("tgt.usda", tgt_text[: len(tgt_text) // 2]), "cannot open")
    case("garbage_usdc", "random bytes named .usdc", _gen(tgt="tgt.usdc"),
         write_bytes("tgt.usdc", bytes(np.random.default_rng(0).integers(0, 256, 4096,
                                                                          dtype=np.uint8))),
         "cannot open")
    case("garbage_usda", "plain text that is not usda", None,
         write_bytes("tgt.usda", b"this is not a USD file\n\x00\x01\x02"), "cannot open")
    case("empty_file", "0-byte source", None, write_bytes("src.usda", b""), "empty")
    case("syntax_error", ".usda with a syntax error (unterminated attribute)", None,
         lambda d: _text_replace(os.path.join(d, "tgt.usda"), 'uniform token subdivisionScheme = "none"',
                                 'uniform token subdivisionScheme = '), "cannot open")
    case("missing_input", "target file does not exist", _gen(tgt="nope.usda"), None, "does not exist")
    case("directory_input", "source is a directory", _gen(src="adir"),
         lambda d: os.makedirs(os.path.join(d, "adir")), "directory")
    case("missing_sublayer_mesh", "target's mesh lives in a sublayer that is missing",
         _gen(tgt="shell.usda"),
         write_bytes("shell.usda", b'#usda 1.0\n(\n    metersPerUnit = 0.01\n    subLayers = [@./gone.usda@]\n)\n'),
         "no Mesh")

    # --- mesh
    case("mesh_without_points", "mesh has an empty points array", None,
         tgt_edit(lambda s: _mesh(s).GetPointsAttr().Set(Vt.Vec3fArray())), "no points")
    case("mesh_points_attr_removed", "mesh's points attribute removed", None,
         tgt_edit(lambda s: _mesh(s).GetPrim().RemoveProperty("points")), "no points")
    case("no_mesh", "stage with no Mesh at all", _gen(tgt="xform.usda"),
         write_bytes("xform.usda", b'#usda 1.0\n(\n    metersPerUnit = 0.01\n)\ndef Xform "Nothing"\n{\n}\n'),
         "no Mesh")
    case("mesh_without_binding", "face mesh lacks SkelBindingAPI", None,
         tgt_edit(lambda s: _mesh(s).GetPrim().RemoveAPI(__import__("pxr").UsdSkel.BindingAPI)),
         "SkelBindingAPI")
    case("nan_points", "target points contain NaN", None,
         tgt_edit(lambda s: _set_points(s, lambda p: np.where(np.arange(len(p))[:, None] == 5,
                                                               np.nan, p))), "NaN")
    case("inf_points_source", "source points contain inf", None,
         src_edit(lambda s: _set_points(s, lambda p: np.where(np.arange(len(p))[:, None] == 7,
                                                               np.inf, p))), "NaN or infinite")
    case("collapsed_mesh", "every point at the origin: every face has zero area", None,
         tgt_edit(lambda s: _set_points(s, lambda p: 0 * p)), "degenerate")
    case("face_index_out_of_range", "faceVertexIndices refers to a point that does not exist", None,
         tgt_edit(lambda s: _mesh(s).GetFaceVertexIndicesAttr().Set(
             Vt.IntArray([999] + list(_mesh(s).GetFaceVertexIndicesAttr().Get())[1:]))),
         "topology")
    case("face_counts_sum_mismatch", "faceVertexCounts sums to more than faceVertexIndices", None,
         tgt_edit(lambda s: _mesh(s).GetFaceVertexCountsAttr().Set(
             Vt.IntArray(list(_mesh(s).GetFaceVertexCountsAttr().Get()) + [4]))), "topology")
    case("several_face_meshes", "two bound meshes with shapes and no --mesh", None,
         tgt_edit(lambda s: s.DefinePrim(info.tgt_mesh + "2").GetReferences().AddInternalReference(
             info.tgt_mesh)), "several")
    case("mesh_path_missing", "--mesh names a prim that does not exist", _gen("--mesh", "/Nope"),
         None, "no prim")

    # --- units
    case("meters_per_unit_zero", "metersPerUnit = 0", None,
         tgt_edit(lambda s: UsdGeom.SetStageMetersPerUnit(s, 0.0)), "metersPerUnit")
    case("meters_per_unit_negative", "metersPerUnit = -1 on the source", None,
         src_edit(lambda s: UsdGeom.SetStageMetersPerUnit(s, -1.0)), "metersPerUnit")

    # --- blend shape lists
    case("names_targets_length", "skel:blendShapes has one name more than skel:blendShapeTargets",
         None, src_edit(lambda s: _binding(s).GetBlendShapesAttr().Set(info.src_names + ["extra"])),
         "names but")
    case("missing_target_prim", "skel:blendShapeTargets points at a prim that does not exist", None,
         src_edit(lambda s: _binding(s).GetBlendShapeTargetsRel().SetTargets(
             list(_binding(s).GetBlendShapeTargetsRel().GetTargets()[:-1])
             + [Sdf.Path(info.src_mesh + "/ghost")])), "missing prim")
    case("target_not_blendshape", "a blend shape target is an Xform", None,
         src_edit(lambda s: _binding(s).GetBlendShapeTargetsRel().SetTargets(
             list(_binding(s).GetBlendShapeTargetsRel().GetTargets()[:-1])
             + [Sdf.Path(info.src_mesh).GetParentPath()])), "not a BlendShape")
    case("duplicate_names", "skel:blendShapes names one shape twice", None,
         src_edit(lambda s: _binding(s).GetBlendShapesAttr().Set(
             info.src_names[:-1] + [info.src_names[0]])), "duplicate")

    # --- offsets
    case("point_indices_out_of_range", "pointIndices holds an index >= point count", None,
         src_edit(lambda s: _set_offsets(s, G1, lambda o: o,
                                         lambda pi: np.concatenate([pi[:-1], [BIG]]))),
         "out of range")
    case("point_indices_negative", "pointIndices holds -1", None,
         src_edit(lambda s: _set_offsets(s, G2, lambda o: o,
                                         lambda pi: np.concatenate([[-1], pi[1:]]))), "out of range")
    case("offsets_shorter_than_indices", "offsets has fewer entries than pointIndices", None,
         src_edit(lambda s: _set_offsets(s, G1, lambda o: o[:-3])), "entries but")
    case("dense_offsets_wrong_length", "offsets without pointIndices, not one per point", None,
         src_edit(lambda s: (_shape(s, G1).GetPrim().RemoveProperty("pointIndices"),
                             _set_offsets(s, G1, lambda o: o[:10]))), "entries but")
    case("nan_offsets", "a source offset is NaN", None,
         src_edit(lambda s: _set_offsets(s, G1, lambda o: np.where(
             np.arange(len(o))[:, None] == 0, np.nan, o))), "NaN")
    case("inf_offsets_training", "a target training offset is inf", None,
         tgt_edit(lambda s: _set_offsets(s, T1, lambda o: np.where(
             np.arange(len(o))[:, None] == 0, np.inf, o))), "NaN or infinite")
    case("absurd_offsets", "an offset 1e6 units long (10^5 mesh diagonals)", None,
         src_edit(lambda s: _set_offsets(s, G2, lambda o: np.where(
             np.arange(len(o))[:, None] == 0, 1e6, o))), "diagonal")
    case("inbetween_nan_weight", "an inbetween with a NaN weight", None,
         src_edit(lambda s: _shape(s, G1).CreateInbetween("corpusHalf").SetOffsets(
             _shape(s, G1).GetOffsetsAttr().Get()) or
             _shape(s, G1).GetInbetween("corpusHalf").SetWeight(float("nan"))), "weight")
    case("inbetween_wrong_length", "an inbetween's offsets do not match pointIndices", None,
         src_edit(lambda s: (_shape(s, G1).CreateInbetween("corpusHalf").SetWeight(0.5),
                             _shape(s, G1).GetInbetween("corpusHalf").SetOffsets(
                                 list(_shape(s, G1).GetOffsetsAttr().Get())[:2]))),
         "entries but")

    # --- regions
    case("face_in_two_regions", "GeomSubset partition where 3 faces are in two regions", None,
         tgt_edit(_subsets(overlap=True)), "two regions")
    case("face_in_no_region", "GeomSubset partition that misses 2 faces", None,
         tgt_edit(_subsets(gap=True)), "no region")
    case("region_primvar_short", "region primvar indices shorter than the face count", None,
         tgt_edit(lambda s: _region_pv(s).SetIndices(Vt.IntArray(list(_region_pv(s).GetIndices())[:-5]))),
         "faces")
    case("region_primvar_vertex_interp", "region primvar with vertex interpolation", None,
         tgt_edit(lambda s: _region_pv(s).SetInterpolation(UsdGeom.Tokens.vertex)), "interpolation")
    case("region_index_out_of_range", "region primvar index past its value list", None,
         tgt_edit(lambda s: _region_pv(s).SetIndices(Vt.IntArray([BIG] + list(_region_pv(s).GetIndices())[1:]))),
         "no region")
    case("region_primvar_float", "region primvar (chosen by --region-primvar) of type float[]",
         _gen("--region-primvar", "zones"),
         tgt_edit(lambda s: UsdGeom.PrimvarsAPI(_mesh(s).GetPrim()).CreatePrimvar(
             "zones", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform).Set(
             Vt.FloatArray([0.5] * info.faces))), "type")

    # --- pair
    case("no_common_names", "target shapes renamed unlike any source shape", None,
         tgt_edit(lambda s: _binding(s).GetBlendShapesAttr().Set(
             [f"artist{i}" for i in range(len(info.tgt_names))])), "no shape names in common")
    case("topology_mismatch_no_markers", "target has one face fewer, no --markers", None,
         tgt_edit(_drop_last_face), "topologies differ")
    case("unknown_shapes_option", "--shapes names a shape the source lacks", _gen("--shapes", "nope"),
         None, "source does not have")

    # --- markers
    case("markers_out_of_range", "a marker's target index is past the point count",
         _gen("--markers", "m.json"),
         lambda d: _write_markers(os.path.join(d, "m.json"), [(0, 0), (10, 10), (20, 30), (40, BIG)]),
         "out of range")
    case("markers_negative", "a marker's source index is negative", _gen("--markers", "m.json"),
         lambda d: _write_markers(os.path.join(d, "m.json"), [(0, 0), (10, 10), (20, 30), (-3, 40)]),
         "out of range")
    case("markers_duplicates", "two markers use the same target point", _gen("--markers", "m.json"),
         lambda d: _write_markers(os.path.join(d, "m.json"), [(0, 0), (10, 10), (20, 30), (40, 10)]),
         "several markers")
    case("markers_too_few", "three markers: check and generate both need four (one MIN_MARKERS)",
         _gen("--markers", "m.json"),
         lambda d: _write_markers(os.path.join(d, "m.json"), [(0, 0), (10, 10), (20, 30)]),
         "at least 4")
    case("markers_bad_json", "markers file is not JSON", _gen("--markers", "m.json"),
         write_bytes("m.json", b"{not json"), "not valid JSON")
    case("markers_wrong_format", "markers file lacks the markers list", _gen("--markers", "m.json"),
         write_bytes("m.json", b'{"pairs": [[0, 0]]}'), "markers must be")
    case("markers_missing", "--markers file does not exist", _gen("--markers", "gone.json"), None,
         "does not exist")
    case("weights_bad_json", "--weights file is not JSON", _gen("--weights", "w.json"),
         write_bytes("w.json", b"[1, 2"), "JSON")

    # --- output path
    case("output_missing_folder", "output in a folder that does not exist",
         _gen(out="missing/out.usda"), None, "does not exist", output="missing/out.usda")
    case("output_equals_target", "output path is the target file", _gen(out="tgt.usda"), None,
         "one of the inputs", output=None)
    case("output_equals_source_other_spelling", "output path is the source, spelled ./src.usda",
         _gen(out="./src.usda"), None, "one of the inputs", output=None)
    case("output_is_inputs_sublayer", "output is a layer the target sublayers",
         _gen(tgt="shell.usda", out="tgt.usda"),
         write_bytes("shell.usda", b'#usda 1.0\n(\n    metersPerUnit = 0.01\n    subLayers = [@./tgt.usda@]\n)\n'),
         "one of the inputs", output=None)
    case("output_handmade_exists", "a hand-made layer is at the output path, no --force", None,
         lambda d: _make_handmade(os.path.join(d, "out.usda")), "--force", preexisting=True)
    case("output_symlink", "the output path is a symbolic link, no --force", None,
         lambda d: (_make_handmade(os.path.join(d, "real.usda")),
                    os.symlink("real.usda", os.path.join(d, "out.usda"))), "symbolic link",
         preexisting=True)
    case("output_is_directory", "the output path is a directory", None,
         lambda d: os.makedirs(os.path.join(d, "out.usda")), "directory", preexisting=True)
    case("output_bad_extension", "output named .txt", _gen(out="out.txt"), None, ".usda",
         output="out.txt")
    case("output_unwritable_folder", "output folder is read-only", _gen(out="ro/out.usda"),
         lambda d: (os.makedirs(os.path.join(d, "ro")), os.chmod(os.path.join(d, "ro"), 0o555)),
         "not writable", output="ro/out.usda", skip_if_root=True)

    # Record the input files of each case (everything in its folder but the output).
    for c in cases:
        folder = os.path.join(root, c.name)
        files = []
        for dirpath, _, names in os.walk(folder):
            for n in names:
                full = os.path.join(dirpath, n)
                if os.path.islink(full) or (c.output and os.path.abspath(full) ==
                                            os.path.abspath(os.path.join(folder, c.output))):
                    continue
                files.append(os.path.relpath(full, folder))
        c.inputs = sorted(files)
    assert src_bytes  # the base pair was written
    with open(os.path.join(root, "cases.json"), "w", encoding="utf-8") as f:
        json.dump([asdict(c) for c in cases], f, indent=1)
    return cases


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "corpus"
    built = build_corpus(out)
    print(f"{len(built)} cases in {out}")
    for c in built:
        print(f"  {c.name:<40} {c.problem}")
