"""Reading characters: meshes, shapes, regions, units, and located errors on bad assets."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt
from usd_helpers import SOURCE, TARGET, copy_samples

from usdfacekey.errors import Diagnostics, UsdFaceKeyError
from usdfacekey.usdio.read import read_character


def edited(tmp_path, edit, base=TARGET, name="edited.usda"):
    """A copy of ``base`` changed by ``edit(stage, mesh_prim)``."""
    stage = Usd.Stage.Open(str(base))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    stage = Usd.Stage.Open(layer)
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    edit(stage, mesh)
    path = tmp_path / name
    layer.Export(str(path))
    return path


def test_reads_the_sample_target():
    c = read_character(TARGET)
    assert c.mesh_path == "/SampleTarget/Geom/Face"
    assert (c.point_count, c.face_count, c.mesh.triangle_count) == (725, 672, 1344)
    assert c.meters_per_unit == 0.1 and not c.left_handed
    assert c.shape_names == ["eyeBlinkLeft", "jawOpen", "mouthSmileLeft", "mouthSmileRight"]
    assert c.region_source == "primvar faceRegion" and len(c.region_names) == 10
    assert sum(c.region_face_counts().values()) == c.face_count
    assert c.animation_path == "/SampleTarget/Skel/Anim"
    assert len(c.content_hash) == 64


def test_reads_inbetweens_and_sparse_offsets():
    c = read_character(SOURCE, read_regions=False)
    s = c.shape("mouthPucker")
    assert [(ib.name, ib.weight) for ib in s.inbetweens] == [("half", 0.5)]
    assert s.offsets.shape == (725, 3) and np.count_nonzero(s.offsets.any(axis=1)) < 725


def _mismatched_lists(stage, mesh):
    UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Set(Vt.TokenArray(["a", "b", "c"]))


def _out_of_range(stage, mesh):
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("jawOpen")))
    idx = list(bs.GetPointIndicesAttr().Get())
    idx[0] = 99999
    bs.GetPointIndicesAttr().Set(Vt.IntArray(idx))


def _negative(stage, mesh):
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("jawOpen")))
    idx = list(bs.GetPointIndicesAttr().Get())
    idx[3] = -1
    bs.GetPointIndicesAttr().Set(Vt.IntArray(idx))


def _wrong_length(stage, mesh):
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("jawOpen")))
    bs.GetOffsetsAttr().Set(bs.GetOffsetsAttr().Get()[:-2])


def _missing_target(stage, mesh):
    stage.RemovePrim(mesh.GetPath().AppendChild("jawOpen"))


def _two_regions(stage, mesh):
    for name, idx in (("a", range(0, 400)), ("b", range(300, 672))):
        UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(mesh), name, UsdGeom.Tokens.face,
                                        Vt.IntArray(list(idx)), "parts", UsdGeom.Tokens.partition)
    mesh.RemoveProperty("primvars:faceRegion")
    mesh.RemoveProperty("primvars:faceRegion:indices")


def _region_wrong_length(stage, mesh):
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion")
    pv.SetIndices(Vt.IntArray(list(pv.GetIndices())[:-5]))


def _region_bad_index(stage, mesh):
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion")
    idx = list(pv.GetIndices())
    idx[5] = 99
    pv.SetIndices(Vt.IntArray(idx))


def _region_vertex_interp(stage, mesh):
    UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion").SetInterpolation(UsdGeom.Tokens.vertex)


def _second_mesh(stage, mesh):
    other = Sdf.CopySpec(stage.GetRootLayer(), mesh.GetPath(), stage.GetRootLayer(),
                         mesh.GetPath().GetParentPath().AppendChild("Face2"))
    assert other


@pytest.mark.parametrize("edit, code, text", [
    (_mismatched_lists, "blendshape.names_targets_length", "3 names but skel:blendShapeTargets has 4"),
    (_out_of_range, "offsets.point_indices_range", "99999"),
    (_negative, "offsets.point_indices_range", "-1"),
    (_wrong_length, "offsets", "pointIndices has"),
    (_missing_target, "blendshape.missing_prim", "missing prim"),
    (_region_wrong_length, "regions", "has 667 values but the mesh has 672 faces"),
    (_region_bad_index, "regions", "1 face(s) are in no region"),
    (_region_vertex_interp, "regions", "interpolation 'vertex'"),
    (_second_mesh, "mesh.several", "--mesh"),
])
def test_located_errors(tmp_path, edit, code, text):
    path = edited(tmp_path, edit)
    with pytest.raises(UsdFaceKeyError) as info:
        read_character(path)
    e = info.value
    assert e.code == code and text in str(e), str(e)
    assert e.file == str(path) and str(path) in str(e)
    assert e.to_dict()["message"]


def test_face_in_two_regions_names_the_faces(tmp_path):
    path = edited(tmp_path, _two_regions)
    with pytest.raises(UsdFaceKeyError, match="100 face.*two regions.*300, 301") as info:
        read_character(path, region_primvar="parts")
    assert info.value.details["faces"][:2] == [300, 301]


def test_geomsubset_and_int_regions(tmp_path):
    def subsets(stage, mesh):
        for name, idx in (("upper", range(0, 400)), ("lower", range(400, 672))):
            UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(mesh), name, UsdGeom.Tokens.face,
                                            Vt.IntArray(list(idx)), "parts",
                                            UsdGeom.Tokens.partition)

    def ints(stage, mesh):
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("zone", Sdf.ValueTypeNames.IntArray,
                                                     UsdGeom.Tokens.uniform)
        pv.Set(Vt.IntArray([i % 3 for i in range(672)]))

    c = read_character(edited(tmp_path, subsets), region_primvar="parts")
    assert c.region_face_counts() == {"lower": 272, "upper": 400}
    c = read_character(edited(tmp_path, ints, name="ints.usda"), region_primvar="zone")
    assert c.region_face_counts() == {"region0": 224, "region1": 224, "region2": 224}


def test_warnings_no_regions_no_units_normal_offsets(tmp_path):
    def edit(stage, mesh):
        stage.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("jawOpen")))
        bs.CreateNormalOffsetsAttr(bs.GetOffsetsAttr().Get())

    diag = Diagnostics()
    c = read_character(edited(tmp_path, edit), region_primvar="nothing", diagnostics=diag)
    codes = sorted(w.code for w in diag.warnings)
    assert codes == ["blendshape.normal_offsets_ignored", "regions.none", "units.missing_meters_per_unit"]
    assert c.meters_per_unit == 0.01 and c.region_names == ["face"]


def test_left_handed_is_honoured(tmp_path):
    def edit(stage, mesh):
        UsdGeom.Mesh(mesh).GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)

    right = read_character(TARGET)
    left = read_character(edited(tmp_path, edit))
    assert np.array_equal(left.mesh.triangles, right.mesh.triangles[:, [0, 2, 1]])


def test_unreadable_files(tmp_path):
    bad = tmp_path / "bad.usdc"
    bad.write_bytes(b"garbage\x00")
    syntax = tmp_path / "syntax.usda"
    syntax.write_text('#usda 1.0\ndef Mesh "X" {\n  int a = \n')
    for path, text in ((bad, "cannot open"), (syntax, "line 3"),
                       (tmp_path / "missing.usda", "does not exist")):
        with pytest.raises(UsdFaceKeyError, match=text):
            read_character(path)


def test_choosing_a_mesh(tmp_path):
    path = edited(tmp_path, _second_mesh)
    c = read_character(path, mesh_path="/SampleTarget/Geom/Face2")
    assert c.mesh_path == "/SampleTarget/Geom/Face2"
    with pytest.raises(UsdFaceKeyError, match="not a Mesh"):
        read_character(path, mesh_path="/SampleTarget/Skel")
    copy_samples(tmp_path)


def _repeated_index(stage, mesh):
    """mouthPucker's second point index made its first: that point's two offsets are summed."""
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("mouthPucker")))
    idx = list(bs.GetPointIndicesAttr().Get())
    idx[1] = idx[0]
    bs.GetPointIndicesAttr().Set(Vt.IntArray(idx))


def test_repeated_point_indices_are_summed_and_reported(tmp_path):
    from usdfacekey.usdio.validate import check_asset
    path = edited(tmp_path, _repeated_index, base=SOURCE)
    stage = Usd.Stage.Open(str(path))
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(mesh.GetPath().AppendChild("mouthPucker")))
    idx = np.asarray(bs.GetPointIndicesAttr().Get())
    raw = np.asarray(bs.GetOffsetsAttr().Get(), dtype=np.float64)
    offsets = read_character(path, read_regions=False).shape("mouthPucker").offsets
    assert np.array_equal(offsets[idx[0]], raw[0] + raw[1])          # summed, in order
    rest = np.setdiff1d(np.arange(len(offsets)), idx)
    assert np.all(offsets[rest] == 0) and not np.any(np.signbit(offsets[rest]))
    assert np.array_equal(offsets[idx[2:]], raw[2:])
    found = [f for f in check_asset(path).warnings if f.code == "offsets.duplicate_point_indices"]
    assert len(found) == 1 and "repeat 1 point(s)" in found[0].message
