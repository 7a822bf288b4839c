"""usdio.character and the face choice: secondary meshes of a whole character and their roles."""

import shutil

import pytest
from pxr import Sdf, Usd, UsdGeom
from usd_helpers import SAMPLES

from usdfacekey.errors import Diagnostics, UsdFaceKeyError
from usdfacekey.usdio.character import parse_roles, role_from_name
from usdfacekey.usdio.read import read_character

FULL = SAMPLES / "sample_target_full.usda"


def edited(tmp_path, edit):
    path = tmp_path / "target.usda"
    shutil.copyfile(FULL, path)
    stage = Usd.Stage.Open(str(path))
    edit(stage)
    stage.GetRootLayer().Save()
    return path


def test_whole_character_needs_no_mesh_option():
    diag = Diagnostics()
    char = read_character(FULL, diagnostics=diag)
    assert char.mesh_path == "/SampleTarget/Geom/Face"
    roles = {m.name: (m.role, m.role_origin, m.handling) for m in char.secondary}
    assert roles == {"UpperTeeth": ("upperTeeth", "facial:role", "rigid"),
                     "LowerTeeth": ("lowerTeeth", "facial:role", "rigid"),
                     "EyeLeft": ("eyeLeft", "facial:role", "eyeball"),
                     "EyeRight": ("eyeRight", "facial:role", "eyeball")}
    assert char.secondary[1].shape_names == ["jawOpen"]
    assert not diag.warnings


def test_roles_by_attribute_name_and_option(tmp_path):
    def edit(stage):
        for name in ("UpperTeeth", "LowerTeeth"):
            stage.GetPrimAtPath(f"/SampleTarget/Geom/{name}").RemoveProperty("facial:role")
        eye = stage.GetPrimAtPath("/SampleTarget/Geom/EyeRight")
        eye.CreateAttribute("facekey:role", Sdf.ValueTypeNames.Token, False, Sdf.VariabilityUniform).Set("none")
    path = edited(tmp_path, edit)
    char = read_character(path, roles={"/SampleTarget/Geom/EyeLeft": "eyeRight", "UpperTeeth": "teeth"})
    roles = {m.name: (m.role, m.role_origin) for m in char.secondary}
    assert roles["LowerTeeth"] == ("lowerTeeth", "name")
    assert roles["UpperTeeth"] == ("teeth", "--role")
    assert roles["EyeLeft"] == ("eyeRight", "--role")
    assert roles["EyeRight"][0] is None                        # facekey:role = none wins over facial:role


def test_unclassifiable_mesh_is_left_alone_with_a_warning(tmp_path):
    def edit(stage):
        Sdf.CopySpec(stage.GetRootLayer(), "/SampleTarget/Geom/EyeLeft", stage.GetRootLayer(),
                     "/SampleTarget/Geom/Blob")
        stage.GetPrimAtPath("/SampleTarget/Geom/Blob").RemoveProperty("facial:role")
    diag = Diagnostics()
    char = read_character(edited(tmp_path, edit), diagnostics=diag)
    blob = [m for m in char.secondary if m.name == "Blob"][0]
    assert blob.role is None and blob.handling == "untouched"
    assert any("Blob" in str(w) and "left untouched" in str(w) for w in diag.warnings)


def test_face_is_the_mesh_with_most_shapes_without_roles(tmp_path):
    def edit(stage):
        for prim in stage.Traverse():
            if prim.IsA(UsdGeom.Mesh):
                prim.RemoveProperty("facial:role")
    char = read_character(edited(tmp_path, edit))
    assert char.mesh_path == "/SampleTarget/Geom/Face"


def test_truly_ambiguous_is_still_an_error(tmp_path):
    def edit(stage):
        Sdf.CopySpec(stage.GetRootLayer(), "/SampleTarget/Geom/Face", stage.GetRootLayer(), "/SampleTarget/Geom/Face2")
        for prim in stage.Traverse():
            if prim.IsA(UsdGeom.Mesh) and prim.GetName().startswith("Face"):
                prim.RemoveProperty("facial:role")
    with pytest.raises(UsdFaceKeyError) as info:
        read_character(edited(tmp_path, edit))
    assert info.value.code == "mesh.several" and "--mesh" in str(info.value)


def test_role_option_parsing():
    assert parse_roles(["Wolf3D_Teeth=teeth", "/A/B=none"]) == {"Wolf3D_Teeth": "teeth", "/A/B": "none"}
    for bad in ("teeth", "X=molar", "=teeth"):
        with pytest.raises(UsdFaceKeyError) as info:
            parse_roles([bad])
        assert info.value.code == "usage"


@pytest.mark.parametrize("name, role", [
    ("Wolf3D_Teeth", "teeth"), ("helper-upper-teeth", "upperTeeth"), ("LowerTeeth", "lowerTeeth"),
    ("teeth_lower_lod0", "lowerTeeth"), ("helper-tongue", "tongue"), ("GumsTongue", "tongue"),
    ("EyeLeft", "eyeLeft"), ("helper-r-eye", "eyeRight"), ("eye_L", "eyeLeft"), ("Eyelashes", "eyelashes"),
    ("Wolf3D_Brows", "brows"), ("Hat", None), ("Face", None),
])
def test_role_from_name(name, role):
    assert role_from_name(name) == role

