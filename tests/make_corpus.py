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
    # issue 16: cases that must RECOVER (exit 0) and what they must show
    exit: int = 2                                        # expected exit code (2: a clean error; 0: recovery)
    changes: list = field(default_factory=list)          # files allowed to change (a recomputed cache)
    gone: list = field(default_factory=list)             # files that must not exist afterwards (stale temps)
    stderr_has: str = ""                                 # for exit 0: a fragment stderr must contain
    stdout_has: str = ""                                 # for exit 0: a fragment stdout must contain
    api: str | None = None                               # run API_CASES[api](folder) instead of the CLI
    max_stderr: int = 0                                  # stderr at most this many bytes (0: no limit)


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

    import usdfacekey.usdio  # noqa: F401 - registers the FaceKey schemas before any stage is opened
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
             skip_if_root=False, **extra):
        folder = os.path.join(root, name)
        if os.path.exists(folder):
            shutil.rmtree(folder)
        os.makedirs(folder)
        shutil.copy(src0, os.path.join(folder, "src.usda"))
        shutil.copy(tgt0, os.path.join(folder, "tgt.usda"))
        if setup:
            setup(folder)
        cases.append(Case(name, problem, list(args or GEN), output, preexisting, expect,
                          skip_if_root, **extra))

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

    hardening_cases(case, root, info, crate_bytes, tgt_text)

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
                if os.path.relpath(full, folder) in c.gone:
                    continue
                files.append(os.path.relpath(full, folder))
        c.inputs = sorted(files)
    assert src_bytes  # the base pair was written
    with open(os.path.join(root, "cases.json"), "w", encoding="utf-8") as f:
        json.dump([asdict(c) for c in cases], f, indent=1)
    return cases


# --------------------------------------------------------------------------- issue 16: hostile inputs


TOPO_FINE = GRID + 2          # a finer grid of the same extent: a different topology
#: Grid points both grids share (corners, centre, edge midpoints) as (i, j) per grid.
_SHARED = [((0, 0), (0, 0)), ((0, 8), (0, 10)), ((8, 0), (10, 0)), ((8, 8), (10, 10)), ((4, 4), (5, 5)),
           ((0, 4), (0, 5)), ((4, 0), (5, 0)), ((8, 4), (10, 5)), ((4, 8), (5, 10))]


def write_topology_pair(folder):
    """``src.usda`` (9x9 grid, 4 shapes), ``tgt.usda`` (11x11, 2 training shapes) and ``m.json``."""
    os.makedirs(folder, exist_ok=True)
    src = write_face(os.path.join(folder, "src.usda"), "Source")
    tgt = write_face(os.path.join(folder, "tgt.usda"), "Target", names=TRAINING, gain=1.3, n=TOPO_FINE)
    pairs = [(j * GRID + i, jj * TOPO_FINE + ii) for (i, j), (ii, jj) in _SHARED]
    _write_markers(os.path.join(folder, "m.json"), pairs)
    return src, tgt, os.path.join(folder, "m.json")


def _tamper_cache(name, fn):
    def setup(d):
        path = os.path.join(d, "out.facekey-corr.npz")
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        arrays[name] = fn(np.array(arrays[name]))
        np.savez(path, **arrays)
    return setup


def _object_cache(d):
    path = os.path.join(d, "out.facekey-corr.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["deformed_source"] = np.array([{"evil": 1}], dtype=object)
    np.savez(path, **arrays)


def _add_inbetween(path, shape, name, scale, weight=0.5):
    def edit(stage):
        bs = _shape(stage, shape)
        ib = bs.CreateInbetween(name)
        ib.SetWeight(weight)
        ib.SetOffsets([o * scale for o in bs.GetOffsetsAttr().Get()])
    _edit(path, edit)


def _add_token_shape(path, token, prim_name):
    from pxr import UsdSkel, Vt

    def edit(stage):
        mesh = _mesh(stage)
        binding = UsdSkel.BindingAPI(mesh.GetPrim())
        points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
        bs = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(prim_name))
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy((2 * shape_offsets(points, "browUp")).astype(np.float32)))
        binding.GetBlendShapesAttr().Set(list(binding.GetBlendShapesAttr().Get()) + [token])
        binding.GetBlendShapeTargetsRel().AddTarget(bs.GetPath())
    _edit(path, edit)


def _rename_tokens(path, rename):
    from pxr import UsdSkel

    def edit(stage):
        for prim in stage.Traverse():
            if prim.HasAPI(UsdSkel.BindingAPI):
                attr = UsdSkel.BindingAPI(prim).GetBlendShapesAttr()
                if attr.HasAuthoredValue():
                    attr.Set([rename(n) for n in attr.Get()])
            if prim.IsA(UsdSkel.Animation):
                attr = UsdSkel.Animation(prim).GetBlendShapesAttr()
                if attr.HasAuthoredValue():
                    attr.Set([rename(n) for n in attr.Get()])
    _edit(path, edit)


def _patched_crate(crate_bytes, value, occurrence=None):
    """The crate with every (or the n-th) little-endian uint64 equal to ``value`` set to 2^31."""
    import struct
    data = bytearray(crate_bytes)
    key = struct.pack("<Q", value)
    spots = [i for i in range(len(data) - 7) if data[i:i + 8] == key]
    for k, i in enumerate(spots):
        if occurrence is None or k == occurrence:
            data[i:i + 8] = struct.pack("<Q", 1 << 31)
    return bytes(data)


def _fifo(name):
    return lambda d: os.mkfifo(os.path.join(d, name))


def _text(name, text):
    def setup(d):
        with open(os.path.join(d, name), "w", encoding="utf-8") as f:
            f.write(text)
    return setup


def _all(*setups):
    def setup(d):
        for s in setups:
            s(d)
    return setup


def _api_save_over_target(folder):
    from usdfacekey import pipeline
    layer = pipeline.generate(os.path.join(folder, "src.usda"), os.path.join(folder, "tgt.usda"))
    pipeline.save_layer(layer, os.path.join(folder, "tgt.usda"))


def _api_save_dangling(folder):
    from usdfacekey import pipeline
    layer = pipeline.generate(os.path.join(folder, "src.usda"), os.path.join(folder, "tgt.usda"),
                              output_path=os.path.join(folder, "out.usda"))
    pipeline.save_layer(layer, os.path.join(folder, "sub", "out.usda"))


def _api_save_over_handmade(folder):
    from usdfacekey import pipeline
    layer = pipeline.generate(os.path.join(folder, "src.usda"), os.path.join(folder, "tgt.usda"),
                              output_path=os.path.join(folder, "out.usda"))
    pipeline.save_layer(layer, os.path.join(folder, "out.usda"))


def _api_generate_file_over_sublayer(folder):
    from usdfacekey import pipeline
    pipeline.generate_file(os.path.join(folder, "src.usda"), os.path.join(folder, "shell.usda"),
                           os.path.join(folder, "tgt.usda"))


def _api_low_level_writer_over_sublayer(folder):
    from usdfacekey import pipeline
    from usdfacekey.usdio.write import save_layer
    layer = pipeline.generate(os.path.join(folder, "src.usda"), os.path.join(folder, "tgt.usda"),
                              output_path=os.path.join(folder, "out.usda"))
    save_layer(layer, os.path.join(folder, "tgt.usda"))


#: API misuse cases: each must raise UsdFaceKeyError and change nothing.
API_CASES = {"save_over_target": _api_save_over_target, "save_dangling": _api_save_dangling,
             "save_over_handmade": _api_save_over_handmade,
             "generate_file_over_sublayer": _api_generate_file_over_sublayer,
             "writer_over_sublayer": _api_low_level_writer_over_sublayer}

SHELL = '#usda 1.0\n(\n    metersPerUnit = 0.01\n    subLayers = [@./tgt.usda@]\n)\n'


def hardening_cases(case, root, info, crate_bytes, tgt_text):
    """The issue-16 cases: hostile caches, killed runs' temps, API misuse, every writer's output
    rules, separators, bad weights/markers/devices, patched crates, deep nesting, swapped
    arguments, names needing the rule. Recovery cases expect exit 0."""
    G1, T1 = info.generated[0], info.training[0]
    base = os.path.join(root, "_topo")
    write_topology_pair(base)
    from usdfacekey import pipeline
    pipeline.generate_file(os.path.join(base, "src.usda"), os.path.join(base, "tgt.usda"),
                           os.path.join(base, "out.usda"), markers=os.path.join(base, "m.json"))
    cache0 = os.path.join(base, "out.facekey-corr.npz")
    topo_args = ["generate", "src.usda", "tgt.usda", "-o", "out.usda", "--markers", "m.json"]
    cache_file = "out.facekey-corr.npz"

    def topo_case(name, problem, tamper, stderr_has="damaged", gone=()):
        def setup(d):
            for f in ("src.usda", "tgt.usda", "m.json"):
                shutil.copy(os.path.join(base, f), os.path.join(d, f))
            shutil.copy(cache0, os.path.join(d, cache_file))
            tamper(d)
        case(name, problem, topo_args, setup, exit=0, changes=[cache_file], stderr_has=stderr_has, gone=list(gone))

    # --- tampered caches with a valid key: recomputed with a warning (never a crash)
    topo_case("cache_triangle_indices_shifted", "cache: triangle map column indices shifted out of range",
              _tamper_cache("triangles_indices", lambda v: v + 10 ** 7))
    topo_case("cache_vertex_indices_negative", "cache: vertex map indices negative",
              _tamper_cache("vertices_indices", lambda v: v - 10 ** 6))
    topo_case("cache_indptr_broken", "cache: CSR row pointers past the data",
              _tamper_cache("triangles_indptr", lambda v: np.concatenate([v[:-1], [v[-1] + 9]])))
    topo_case("cache_weights_nan", "cache: NaN weights", _tamper_cache(
        "vertices_data", lambda v: np.where(np.arange(len(v)) == 0, np.nan, v)))
    topo_case("cache_row_sums", "cache: rows summing to 5", _tamper_cache("triangles_data", lambda v: v * 5))
    topo_case("cache_deformed_short", "cache: deformed source one row short",
              _tamper_cache("deformed_source", lambda v: v[:-1]))
    topo_case("cache_shape_lie", "cache: CSR shape claims more columns",
              _tamper_cache("vertices_shape", lambda v: v + 7))
    topo_case("cache_stats_bad", "cache: stats not JSON", _tamper_cache("stats_json", lambda v: np.array("[")))
    topo_case("cache_object_array", "cache: an object (pickled) array: never unpickled, recomputed",
              _object_cache, stderr_has="")

    # --- stale temporary files of a killed run: removed by the next run; planted links left alone
    dead = "999999999"
    stale = [f".out.usda.tmp{dead}-deadbeef.usda", f".out.usda.tmp{dead}-deadbeef.Ab12Cd", ".out.usda.abcd1234.usda",
             ".out.usda.abcd1234.Zz09Yy"]
    case("stale_temps_removed", "temps of killed runs (dead pid, older versions, USD's inner temp)", None,
         _all(*[_text(n, "partial") for n in stale]), exit=0, gone=stale)
    case("stale_temp_link_not_followed", "a symbolic link planted at a temp name: left, its target intact",
         None, _all(_text("victim.txt", "precious"),
                    lambda d: os.symlink("victim.txt", os.path.join(d, f".out.usda.tmp{dead}-cafe0000.usda"))),
         exit=0)
    topo_case("stale_cache_temps_removed", "temps of a killed cache write are removed",
              _text(f".{cache_file}.tmp{dead}-deadbeef.npz", "partial"), stderr_has="",
              gone=[f".{cache_file}.tmp{dead}-deadbeef.npz"])
    # --- the Python API refuses what the command line refuses
    case("api_save_over_target", "pipeline.save_layer onto the target it sublayers", None, None,
         "one of the inputs", output=None, api="save_over_target")
    case("api_save_dangling", "pipeline.save_layer where its relative sublayer would dangle", None,
         lambda d: os.makedirs(os.path.join(d, "sub")), "does not exist relative", output="sub/out.usda",
         api="save_dangling")
    case("api_save_over_handmade", "pipeline.save_layer over a hand-made layer without force", None,
         lambda d: _make_handmade(os.path.join(d, "out.usda")), "force", preexisting=True,
         api="save_over_handmade")
    case("api_generate_file_over_sublayer", "generate_file onto a layer the target sublayers", None,
         _text("shell.usda", SHELL), "refusing", output=None, api="generate_file_over_sublayer")
    case("api_writer_over_sublayer", "usdio.write.save_layer onto its own sublayer", None, None,
         "sublayers", output=None, api="writer_over_sublayer")

    # --- every writing subcommand follows generate's output rules
    reg = ["regions", "src.usda", "tgt.usda", "--count", "2", "-o"]
    case("regions_onto_sublayer", "regions -o a layer the target sublayers", reg[:2] + ["shell.usda"] + reg[3:]
         + ["tgt.usda"], _text("shell.usda", SHELL), "one of the inputs", output=None)
    case("regions_over_handmade", "regions over a hand-made file without --force", reg + ["out.usda"],
         lambda d: _make_handmade(os.path.join(d, "out.usda")), "--force", preexisting=True)
    case("regions_through_symlink", "regions onto a symbolic link without --force", reg + ["out.usda"],
         lambda d: (_make_handmade(os.path.join(d, "real.usda")), os.symlink("real.usda", os.path.join(d, "out.usda"))),
         "symbolic link", preexisting=True)
    case("regions_over_source", "regions -o the source", reg + ["src.usda"], None, "one of the inputs", output=None)
    case("generate_json_file_over_input", "generate --json-file names the target", _gen("--json-file", "tgt.usda"),
         None, "one of the inputs")
    case("generate_json_file_symlink", "generate --json-file through a symbolic link", _gen("--json-file", "r.json"),
         _all(_text("victim.txt", "precious"), lambda d: os.symlink("victim.txt", os.path.join(d, "r.json"))),
         "symbolic link")
    case("evaluate_json_over_input", "evaluate --json FILE (old spelling) names the truth",
         ["evaluate", "src.usda", "tgt.usda", "--train", T1, "--json", "tgt.usda"], None, "one of the inputs",
         output=None)
    case("evaluate_json_file_handmade", "evaluate --json-file over a file that is not a JSON report",
         ["evaluate", "src.usda", "tgt.usda", "--train", T1, "--json-file", "notes.txt"],
         _text("notes.txt", "my notes"), "not a JSON report", output=None)
    case("evaluate_json_old_temp_link", "a link planted at the old fixed temp name report.json.tmp",
         ["evaluate", "src.usda", "src.usda", "--train", ",".join(info.src_names[:2]), "--json-file", "report.json"],
         _all(_text("victim.txt", "precious"), lambda d: os.symlink("victim.txt", os.path.join(d, "report.json.tmp"))),
         output="report.json", exit=0)
    case("cache_option_names_input", "--cache names an input: not written, warning, input intact",
         topo_args + ["--cache", "tgt.usda"],
         lambda d: [shutil.copy(os.path.join(base, f), os.path.join(d, f)) for f in ("src.usda", "tgt.usda", "m.json")],
         exit=0, stderr_has="not written")

    # --- view, preview, evaluate --preview and batch follow generate's output rules too
    T0 = info.tgt_names[0]
    link = "victim.txt"

    def planted(name):       # a symbolic link at a temporary name (a dead writer's pid)
        return _all(_text(link, "precious"), lambda d: os.symlink(link, os.path.join(d, name)))

    def linked(name):        # the output itself is a symbolic link to a precious file
        def setup(d):
            full = os.path.join(d, name)
            os.makedirs(os.path.dirname(full), exist_ok=True)
            _text(link, "precious")(d)
            os.symlink(os.path.relpath(os.path.join(d, link), os.path.dirname(full)), full)
        return setup

    view = ["view", "tgt.usda", "-o", "r.html"]
    case("view_page_handmade", "view -o over a hand-made page without --force", view,
         _text("r.html", "<html>my notes</html>"), "--force", output="r.html", preexisting=True)
    case("view_page_symlink", "view -o onto a symbolic link without --force", view, linked("r.html"),
         "symbolic link", output="r.html", preexisting=True)
    case("view_page_named_as_input", "view -o names a file also given as an input", view + ["--compare", "r.html"],
         None, "one of the inputs", output="r.html")
    case("view_page_temp_link", "a link planted at the page's temporary name: left, its target intact", view,
         planted(f".r.html.tmp{dead}-cafe0000.html"), output="r.html", exit=0)
    case("view_usd_onto_sublayer", "view --usd names the layer the viewed file sublayers",
         ["view", "shell.usda", "-o", "r.html", "--usd", "tgt.usda"], _text("shell.usda", SHELL),
         "one of the inputs", output="r.html")
    case("view_usd_handmade", "view --usd over a hand-made layer without --force", view + ["--usd", "anim.usda"],
         lambda d: _make_handmade(os.path.join(d, "anim.usda")), "--force", output="r.html")
    case("view_usd_symlink", "view --usd onto a symbolic link without --force", view + ["--usd", "anim.usda"],
         linked("anim.usda"), "symbolic link", output="r.html")
    handmade_png = b"\x89PNG\r\n\x1a\nhand-drawn"
    pre = ["preview", "tgt.usda", "-o", "pics"]
    case("preview_png_handmade", "preview over a hand-made PNG without --force (nothing drawn)", pre,
         lambda d: (os.makedirs(os.path.join(d, "pics")), write_bytes_setup(f"pics/sheet_{T0}.png", handmade_png)(d)),
         "--force", output=f"pics/sheet_{T0}.png", preexisting=True)
    case("preview_png_symlink", "preview onto a symbolic link in DIR without --force", pre,
         linked("pics/overview_layer.png"), "symbolic link", output="pics/overview_layer.png", preexisting=True)
    case("preview_dir_is_input", "preview -o names the target file", ["preview", "tgt.usda", "-o", "tgt.usda"],
         None, "not a folder", output=None)
    case("preview_temp_link", "a link planted at a picture's temporary name: left, its target intact", pre,
         _all(lambda d: os.makedirs(os.path.join(d, "pics")), planted(f"pics/.sheet_{T0}.png.tmp{dead}-cafe0000.png")),
         output=f"pics/sheet_{T0}.png", exit=0,
         changes=["pics/overview_layer.png"] + [f"pics/sheet_{n}.png" for n in info.tgt_names])
    ev = ["evaluate", "src.usda", "src.usda", "--train", ",".join(info.src_names[:2]), "--preview", "pics"]
    case("evaluate_preview_handmade", "evaluate --preview over a hand-made PNG without --force", ev,
         lambda d: (os.makedirs(os.path.join(d, "pics")), write_bytes_setup("pics/regions.png", handmade_png)(d)),
         "--force", output="pics/regions.png", preexisting=True)
    case("evaluate_preview_is_input", "evaluate --preview names the truth file", ev[:-1] + ["src.usda"], None,
         "not a folder", output=None)

    def manifest(targets, name="batch.json"):
        return _text(name, json.dumps({"source": {"path": "src.usda"}, "targets": targets}))

    one = manifest([{"path": "tgt.usda", "name": "a"}])
    outd = lambda d: os.makedirs(os.path.join(d, "outd"), exist_ok=True)
    bat = ["batch", "batch.json", "-o", "outd"]
    case("batch_report_handmade", "batch over a hand-made OUTDIR/report.json without --force", bat,
         _all(one, outd, _text("outd/report.json", '{"mine": 1}')),
         "--force", output="outd/report.json", preexisting=True)
    case("batch_report_symlink", "OUTDIR/report.json is a symbolic link", bat, _all(one, linked("outd/report.json")),
         "symbolic link", output="outd/report.json", preexisting=True)
    case("batch_report_is_input", "OUTDIR/report.json is the target's markers file", bat,
         _all(manifest([{"path": "tgt.usda", "name": "a", "markers": "outd/report.json"}]),
              outd, lambda d: _write_markers(os.path.join(d, "outd", "report.json"), [(0, 0), (1, 1), (2, 2), (3, 3)])),
         "one of the inputs", output="outd/report.json", preexisting=True)
    case("batch_report_temp_link", "a link planted at the report's temporary name", bat,
         _all(one, outd, planted(f"outd/.report.json.tmp{dead}-cafe0000.json")),
         output="outd/a.usda", exit=0, changes=["outd/report.json"])
    case("batch_output_temp_link", "a link planted at a target output's temporary name", bat,
         _all(one, outd, planted(f"outd/.a.usda.tmp{dead}-cafe0000.usda")),
         output="outd/a.usda", exit=0, changes=["outd/report.json"])
    # one target failing does not stop a batch: exit 1, that target's error in the report, its file untouched
    case("batch_output_handmade", "a target's output is a hand-made layer (no --force)", bat,
         _all(one, outd, lambda d: _make_handmade(os.path.join(d, "outd/a.usda"))),
         "--force", output="outd/a.usda", preexisting=True, exit=1, changes=["outd/report.json"])
    case("batch_output_symlink", "a target's output is a symbolic link (no --force)", bat,
         _all(one, linked("outd/a.usda")), "symbolic link", output="outd/a.usda", preexisting=True, exit=1,
         changes=["outd/report.json"])
    case("batch_output_is_other_input", "a target's output is another target's input", bat,
         _all(manifest([{"path": "outd/b.usda", "name": "a"}, {"path": "tgt.usda", "name": "b"}]),
              outd, lambda d: (shutil.copy(os.path.join(d, "tgt.usda"), os.path.join(d, "outd", "b.usda")))),
         "one of the inputs", output="outd/b.usda", preexisting=True, exit=1,
         changes=["outd/report.json", "outd/a.usda"])

    # --- names colliding with internal separators
    case("shape_named_like_inbetween", "a shape named 'G@half' beside G's inbetween 'half'", None,
         lambda d: (_add_inbetween(os.path.join(d, "src.usda"), G1, "half", 0.5),
                    _add_token_shape(os.path.join(d, "src.usda"), f"{G1}@half", "atHalf")), exit=0,
         stdout_has=f"{len(info.generated) + 1} shapes generated")
    case("inbetweens_colon_underscore", "inbetweens named x:y and x_y on one shape", None,
         lambda d: (_add_inbetween(os.path.join(d, "src.usda"), G1, "x:y", 0.5),
                    _add_inbetween(os.path.join(d, "src.usda"), G1, "x_y", 0.25, 0.25)), exit=0)

    # --- bad weights, markers and name maps: numbers, nesting, FIFOs, devices
    for name, text, expect in (("weights_negative", "-0.5", "between 0 and 1"),
                               ("weights_above_one", "1.5", "between 0 and 1"),
                               ("weights_huge", "1e308", "between 0 and 1"),
                               ("weights_400_digits", "9" * 400, "not a finite number"),
                               ("weights_nan_literal", "NaN", "JSON"),
                               ("weights_string", '"0.5"', "not a finite number")):
        case(name, f"--weights with a weight of {text[:20]}", _gen("--weights", "w.json"),
             _text("w.json", '{"%s": {"%s": {"%s": %s}}}' % (G1, _first_region(root), T1, text)), expect)
    case("weights_deep_nesting", "--weights nested 100000 deep", _gen("--weights", "w.json"),
         _text("w.json", "[" * 100000 + "]" * 100000), "nested too deeply")
    case("markers_deep_nesting", "--markers nested 100000 deep", _gen("--markers", "m.json"),
         _text("m.json", '{"markers": ' + "[" * 100000 + "]" * 100000 + "}"), "nested too deeply")
    case("weights_fifo", "--weights is a FIFO (would block forever)", _gen("--weights", "w.json"),
         _fifo("w.json"), "FIFO")
    case("markers_fifo", "--markers is a FIFO", _gen("--markers", "m.json"), _fifo("m.json"), "FIFO")
    case("weights_dev_zero", "--weights /dev/zero (endless)", _gen("--weights", "/dev/zero"), None, "device")
    case("name_map_fifo", "--name-map is a FIFO", _gen("--name-map", "n.json"), _fifo("n.json"), "FIFO")
    case("name_map_unknown_shape", "--name-map names a shape the source lacks", _gen("--name-map", "n.json"),
         _text("n.json", '{"noSuchShape": "%s"}' % T1), "not a source shape")
    for name, value in (("markers_1e30", "1e30"), ("markers_2_63", str(2 ** 63)), ("markers_400_digits", "7" * 400)):
        case(name, f"a marker index of {value[:20]}", _gen("--markers", "m.json"),
             _text("m.json", '{"markers": [{"source": %s, "target": 0}, {"source": 1, "target": 1}, '
                   '{"source": 2, "target": 2}, {"source": 3, "target": 3}]}' % value), "integer")
    case("sublayer_fifo", "the target sublayers a FIFO", _gen(tgt="shell.usda"),
         _all(_fifo("pipe.usda"), _text("shell.usda", SHELL.replace("@./tgt.usda@", "@./pipe.usda@, @./tgt.usda@"))),
         "FIFO")
    case("sublayer_device", "the target sublayers /dev/zero", _gen(tgt="shell.usda"),
         _text("shell.usda", SHELL.replace("@./tgt.usda@", "@/dev/zero@, @./tgt.usda@")), "device")
    case("sublayer_huge_syntax_error", "a 3 MB one-line sublayer with a syntax error: bounded messages",
         _gen(tgt="shell.usda"),
         _all(_text("big.usda", '#usda 1.0\ndef Xform "A" {\n  custom string s = "' + "x" * 3_000_000 + "\n"),
              _text("shell.usda", SHELL.replace("@./tgt.usda@", "@./big.usda@, @./tgt.usda@"))),
         exit=0, max_stderr=20000)

    # --- patched crate sizes (declared counts far beyond the file)
    case("crate_points_count_2_31", "crate: every uint64 equal to the point count patched to 2^31",
         _gen(tgt="tgt.usdc"), write_bytes_setup("tgt.usdc", _patched_crate(crate_bytes, info.points)), "")
    case("crate_indices_count_2_31", "crate: the face index count patched to 2^31", _gen(tgt="tgt.usdc"),
         write_bytes_setup("tgt.usdc", _patched_crate(crate_bytes, 4 * info.faces)), "")
    case("crate_table_count_2_31", "crate: the first uint64 equal to 2 (a section count) patched to 2^31",
         _gen(tgt="tgt.usdc"), write_bytes_setup("tgt.usdc", _patched_crate(crate_bytes, 2, 0)), "")

    # --- deep nesting and topology
    deep = "".join('def Xform "N" {\n' for _ in range(2000))
    case("mesh_2000_prims_deep", "the face mesh 2000 prims deep (the writer's over chain)",
         _gen(tgt="deep.usda"),
         _text("deep.usda", '#usda 1.0\n(\n    metersPerUnit = 0.01\n)\n' + deep
               + 'def "%s" (references = @./tgt.usda@</%s>) {\n}\n' % ((info.tgt_mesh.split("/")[1],) * 2)
               + "}\n" * 2000), exit=0)
    case("face_counts_negative", "negative faceVertexCounts", None,
         lambda d: _edit(os.path.join(d, "tgt.usda"), lambda s: _mesh(s).GetFaceVertexCountsAttr().Set(
             __import__("pxr").Vt.IntArray([-4, 12] + list(_mesh(s).GetFaceVertexCountsAttr().Get())[2:]))),
         "negative")

    # --- swapped arguments
    case("swapped_arguments", "generate TARGET SOURCE", _gen(src="tgt.usda", tgt="src.usda"), None, "swapped")
    case("swapped_arguments_markers", "generate TARGET SOURCE with a markers file naming them",
         _gen("--markers", "m.json", src="tgt.usda", tgt="src.usda"),
         lambda d: _write_markers(os.path.join(d, "m.json"), [(0, 0), (10, 10), (20, 30), (40, 40)]), "swapped")

    # --- names needing the matching rule: trained as if named like the source
    case("names_capitalised", "target shapes capitalised (JawOpen)", None,
         lambda d: _rename_tokens(os.path.join(d, "tgt.usda"), lambda n: n[0].upper() + n[1:]), exit=0,
         stdout_has=f"from {len(info.training)} training shapes")
    case("names_exporter_prefix", "target shapes prefixed Wolf3D_Head. / blendShape1.", None,
         lambda d: _rename_tokens(os.path.join(d, "tgt.usda"), lambda n: "Wolf3D_Head." + n), exit=0,
         stdout_has=f"from {len(info.training)} training shapes")
    case("names_prefixed_source", "source shapes prefixed blendShape1.", None,
         lambda d: _rename_tokens(os.path.join(d, "src.usda"), lambda n: "blendShape1." + n), exit=0,
         stdout_has=f"from {len(info.training)} training shapes")


def _first_region(root):
    """A region name of the base target (its faceRegion primvar or GeomSubset family)."""
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(os.path.join(root, "_base", "tgt.usda"))
    prim = _mesh(stage).GetPrim()
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("faceRegion")
    if pv and pv.Get():
        return str(pv.Get()[0])
    subsets = UsdGeom.Subset.GetGeomSubsets(UsdGeom.Imageable(prim), UsdGeom.Tokens.face, "faceRegion")
    return subsets[0].GetPrim().GetName()


def write_bytes_setup(name, data):
    def setup(d):
        with open(os.path.join(d, name), "wb") as f:
            f.write(data)
    return setup


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "corpus"
    built = build_corpus(out)
    print(f"{len(built)} cases in {out}")
    for c in built:
        print(f"  {c.name:<40} {c.problem}")
