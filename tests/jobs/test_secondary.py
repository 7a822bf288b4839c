"""Whole characters: teeth, tongue and eyes follow the face (jobs.secondary through generate and evaluate)."""

import json

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdSkel, UsdUtils
from shared_data import TRAINING, data_path
from usd_helpers import SAMPLES, SOURCE, TARGET, sha, validation_messages

from usdfacekey.engine import rigid
from usdfacekey.engine.mesh import bounding_box_diagonal
from usdfacekey.jobs.evaluate import evaluate_files, format_table
from usdfacekey.jobs.generate import generate_file, run
from usdfacekey.usdio.read import read_character

SOURCE_FULL = SAMPLES / "sample_source_full.usda"
TARGET_FULL = SAMPLES / "sample_target_full.usda"
HELD_JAW = ("jawLeft", "jawRight", "jawForward")


def motion(mesh, offsets):
    return rigid.fit_rigid(mesh.points, mesh.points + offsets)


def check_lists(char):
    """Every mesh's names and targets pair up; the animation lists every name of every mesh."""
    stage = char.stage
    anim = UsdSkel.Animation(stage.GetPrimAtPath(char.animation_path))
    anim_names = list(anim.GetBlendShapesAttr().Get())
    weights = anim.GetBlendShapeWeightsAttr().Get()
    assert len(weights) == len(anim_names)
    for path in [char.mesh_path] + [m.path for m in char.secondary]:
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(path))
        names = list(binding.GetBlendShapesAttr().Get() or [])
        targets = binding.GetBlendShapeTargetsRel().GetTargets()
        assert len(names) == len(targets) and len(set(names)) == len(names)
        assert set(names) <= set(anim_names)
        for name, target in zip(names, targets):
            assert stage.GetPrimAtPath(target).IsA(UsdSkel.BlendShape)
            assert target.name == Sdf.Path(target).name and name in target.name


# --- sample characters (always run) ------------------------------------------------------------

@pytest.fixture(scope="module")
def sample_out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sample_full")
    out = folder / "keys.usda"
    result = generate_file(str(SOURCE_FULL), str(TARGET_FULL), str(out))
    return out, result


def test_sample_whole_character(sample_out):
    out, result = sample_out
    char = read_character(str(out))
    check_lists(char)
    parts = {m.name: m for m in char.secondary}
    src = {m.name: m for m in read_character(str(SOURCE_FULL)).secondary}
    assert parts["LowerTeeth"].shape_names == ["jawOpen", "jawForward", "jawLeft", "jawRight"]
    assert parts["UpperTeeth"].shape_names == []
    assert set(parts["EyeLeft"].shape_names) == {n for n in src["EyeLeft"].shape_names}
    # Rigid: every generated part shape is a rigid motion of its mesh.
    for m in parts.values():
        size = bounding_box_diagonal(m.points)
        for s in m.shapes:
            assert rigid.rigid_residual(m.points, s.offsets, motion(m, s.offsets)) < 1e-5 * size
    # The eyeballs turn about their own centre by the source's angle (12 degrees sideways).
    centre, _ = rigid.fit_sphere(parts["EyeLeft"].points)
    look = motion(parts["EyeLeft"], parts["EyeLeft"].shape("eyeLookOutLeft").offsets)
    assert np.linalg.norm(look.apply(centre) - centre) < 1e-5 and look.angle_deg == pytest.approx(12.0, abs=0.01)
    assert look.offsets(parts["EyeLeft"].points)[:, 0].max() > 0          # the front turns towards +x
    # The artist's jawOpen opens the teeth 12 degrees where the source's open 10: learned, 1.2.
    block = {m["mesh"]: m for m in result.summary["secondary"]["meshes"]}
    assert block["/SampleTarget/Geom/LowerTeeth"]["style_gains"]["rotation"] == pytest.approx(1.2, abs=1e-3)
    c = result.summary["secondary"]["collisions"]
    assert c["teeth_total"] == 0 and c["eyes_total"] == 0
    # Pixar's validators find nothing new; UsdSkel evaluates every shape of every mesh as read.
    assert validation_messages(out) - validation_messages(TARGET_FULL) == set()
    stage = Usd.Stage.Open(str(out))
    for m in parts.values():
        query = UsdSkel.BindingAPI(stage.GetPrimAtPath(m.path))
        names = list(query.GetBlendShapesAttr().Get() or [])
        for name, target in zip(names, query.GetBlendShapeTargetsRel().GetTargets()):
            bs = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
            dense = np.zeros_like(m.points)
            dense[np.asarray(bs.GetPointIndicesAttr().Get())] = np.asarray(bs.GetOffsetsAttr().Get())
            assert np.allclose(dense, m.shape(name).offsets, atol=1e-6)


def test_sample_face_is_the_face_only_result(sample_out, tmp_path):
    """The teeth and eyes change nothing on the face where nothing collides."""
    out, result = sample_out
    face_only = run(str(SOURCE), str(TARGET), str(tmp_path / "face.usda"))
    whole = read_character(str(out))
    assert not face_only.target.secondary
    assert "secondary" not in face_only.summary
    face_only.layer.Export(str(tmp_path / "face.usda"))
    face = read_character(str(tmp_path / "face.usda"))
    assert face.shape_names == whole.shape_names
    # The collision guard may push a face vertex out of the teeth (issue 15's default:
    # one vertex of mouthRight on the samples); every other shape is the face-only one.
    pushed = result.summary["secondary"]["collisions"].get("guard_pushed_vertices", {})
    assert sum(pushed.values()) <= 2
    for s in face.shapes:
        if s.name not in pushed:
            assert np.array_equal(s.offsets, whole.shape(s.name).offsets)


def test_sample_output_is_deterministic(sample_out, tmp_path):
    out, _ = sample_out
    again = tmp_path / "keys.usda"
    generate_file(str(SOURCE_FULL), str(TARGET_FULL), str(again))
    a = out.read_text().replace(str(out.parent), "")
    assert a == again.read_text().replace(str(tmp_path), "")


def test_sample_inputs_not_modified(tmp_path):
    before = sha(TARGET_FULL), sha(SOURCE_FULL)
    generate_file(str(SOURCE_FULL), str(TARGET_FULL), str(tmp_path / "x.usda"), shapes=["jawLeft"])
    assert (sha(TARGET_FULL), sha(SOURCE_FULL)) == before


# --- shared data ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ict_makehuman(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ict_mh")
    cache = folder / "corr.npz"
    markers = str(data_path("markers_ict_makehuman.json"))
    src = str(data_path("ict_full_source.usdc"))
    out = folder / "keys.usda"
    result = generate_file(src, str(data_path("makehuman_full_train.usdc")), str(out), markers=markers,
                           cache=str(cache))
    report, _, _ = evaluate_files(src, str(data_path("makehuman_full.usdc")), list(TRAINING), markers=markers,
                                  cache_path=str(cache))
    unguarded = run(src, str(data_path("makehuman_full_train.usdc")), str(folder / "raw.usda"), markers=markers,
                    cache=str(cache), collision_guard=False)
    return out, result, report, unguarded


def test_ict_to_makehuman_layer(ict_makehuman):
    out, result, _, unguarded = ict_makehuman
    char = read_character(str(out))
    check_lists(char)
    truth = read_character(str(data_path("makehuman_full.usdc")))
    parts = {m.name: m for m in char.secondary}
    # Every secondary mesh that the artist moves AND the source's part of that role moves gets shapes.
    assert set(HELD_JAW) <= set(parts["LowerTeeth"].shape_names)
    assert set(HELD_JAW) <= set(parts["Tongue"].shape_names)
    assert "jawOpen" in parts["LowerTeeth"].shape_names                    # the artist's, kept
    assert [m.name for m in truth.secondary if m.shapes] == ["LowerTeeth", "Tongue", "EyeLeft", "EyeRight"]
    # ICT's eyeballs do not turn: the target's stay still (no eyeLook shapes on them).
    assert not [n for n in parts["EyeLeft"].shape_names + parts["EyeRight"].shape_names if n.startswith("eyeLook")]
    c = result.summary["secondary"]["collisions"]
    assert c["teeth_total"] == 0 and c["eyes_total"] == 0
    assert c["before_guard"]["teeth_total"] >= c["teeth_total"]
    # Without the guard the generated lips and lids do collide (the guard is what removes it), and
    # the face shapes are the ones the guard started from.
    raw = unguarded.summary["secondary"]["collisions"]
    assert "before_guard" not in raw and raw["teeth_total"] == c["before_guard"]["teeth_total"] > 0
    assert raw["eyes_total"] == c["before_guard"]["eyes_total"]


def test_ict_to_makehuman_tongue_follows_the_lower_jaw(ict_makehuman):
    out = ict_makehuman[0]
    char = read_character(str(out))
    parts = {m.name: m for m in char.secondary}
    teeth, tongue = parts["LowerTeeth"], parts["Tongue"]
    for name in HELD_JAW:
        jaw = motion(teeth, teeth.shape(name).offsets)
        moved = tongue.shape(name).offsets
        carried = jaw.offsets(tongue.points)
        cos = (moved * carried).sum() / (np.linalg.norm(moved) * np.linalg.norm(carried))
        assert cos > 0.95, name


def test_ict_to_makehuman_held_out_lower_teeth(ict_makehuman):
    report = ict_makehuman[2]
    block = report["secondary"]
    teeth = block["meshes"]["/MakeHumanHead/Geom/LowerTeeth"]["shapes"]
    for name in HELD_JAW:
        r = teeth[name]
        assert r["generated"] and abs(r["amplitude_ratio"] - 1.0) <= 0.15, (name, r)
        assert r["rotation_error_deg"] <= 5.0, (name, r)
    # The jaw-opening mouth shapes: in both sets only jaw* move the lower teeth; none is generated.
    opening = [n for n in report["held_out"] if n.startswith("mouth") and n in teeth]
    assert opening == []
    eyes = block["meshes"]["/MakeHumanHead/Geom/EyeLeft"]["shapes"]
    assert all(not r["generated"] for r in eyes.values())
    assert block["collisions"]["teeth_total"] == 0 and block["collisions"]["eyes_total"] == 0
    # The report is JSON (evaluate --json) and its table has the secondary meshes.
    assert json.loads(json.dumps(report))["secondary"]["meshes"].keys() == block["meshes"].keys()
    table = format_table(report)
    assert "secondary meshes" in table and "/MakeHumanHead/Geom/LowerTeeth (lowerTeeth, rigid)" in table


def training_copy_without(path, folder, drop):
    """An over-layer on ``path`` whose meshes and animation lack the shapes ``drop(name)`` is true for."""
    out = folder / "train_copy.usda"
    layer = Sdf.Layer.CreateNew(str(out))
    UsdUtils.CopyLayerMetadata(Sdf.Layer.FindOrOpen(str(path)), layer)
    layer.subLayerPaths.append(str(path))
    layer.Save()
    stage = Usd.Stage.Open(layer)
    for prim in stage.Traverse():
        if prim.HasAPI(UsdSkel.BindingAPI) and prim.GetTypeName() == "Mesh":
            binding = UsdSkel.BindingAPI(prim)
            names = list(binding.GetBlendShapesAttr().Get() or [])
            targets = binding.GetBlendShapeTargetsRel().GetTargets()
            keep = [i for i, n in enumerate(names) if not drop(n)]
            binding.GetBlendShapesAttr().Set([names[i] for i in keep])
            binding.GetBlendShapeTargetsRel().SetTargets([targets[i] for i in keep])
        if prim.IsA(UsdSkel.Animation):
            anim = UsdSkel.Animation(prim)
            names = [n for n in anim.GetBlendShapesAttr().Get() if not drop(n)]
            anim.GetBlendShapesAttr().Set(names)
            anim.GetBlendShapeWeightsAttr().Set([0.0] * len(names))
    layer.Save()
    return out


def test_makehuman_eyes_and_jaw_move_exactly_as_the_source(tmp_path):
    full = data_path("makehuman_full.usdc")
    target = training_copy_without(full, tmp_path, lambda n: n.startswith(("eyeLook", "jaw")))
    out = tmp_path / "keys.usda"
    generate_file(str(full), str(target), str(out))
    got = {m.name: m for m in read_character(str(out)).secondary}
    truth = {m.name: m for m in read_character(str(full)).secondary}
    checked = 0
    for name in ("LowerTeeth", "EyeLeft", "EyeRight"):
        for s in truth[name].shapes:
            est = motion(got[name], got[name].shape(s.name).offsets)
            tru = motion(truth[name], s.offsets)
            assert rigid.rotation_angle_deg(est.rotation @ tru.rotation.T) < 0.5, (name, s.name)
            checked += 1
    assert checked == 12


def test_makehuman_reproduces_every_shape_of_every_mesh(tmp_path):
    full = data_path("makehuman_full.usdc")
    out = tmp_path / "keys.usda"
    generate_file(str(full), str(data_path("makehuman_full_train.usdc")), str(out))
    got, truth = read_character(str(out)), read_character(str(full))
    pairs = [(got, truth)] + list(zip(got.secondary, truth.secondary))
    for a, b in pairs:
        diag = bounding_box_diagonal(b.points)
        assert set(a.shape_names) == set(b.shape_names)
        for s in b.shapes:
            assert np.abs(a.shape(s.name).offsets - s.offsets).max() < 1e-6 * diag, s.name


def merge_teeth(path, out):
    """A copy of a sample whole character whose two teeth meshes are one ``Teeth`` mesh (role teeth, named
    like Ready Player Me's ``Wolf3D_Teeth`` holds both rows), with the lower row's shapes."""
    from usdfacekey.usdio.read import read_character as read
    char = read(str(path))
    upper, lower = [m for m in char.secondary if m.role == "upperTeeth"][0], \
        [m for m in char.secondary if m.role == "lowerTeeth"][0]
    layer = Sdf.Layer.FindOrOpen(str(path))
    copy = Sdf.Layer.CreateNew(str(out))
    copy.TransferContent(layer)
    stage = Usd.Stage.Open(copy)
    root = str(stage.GetDefaultPrim().GetPath())
    geom_u = stage.GetPrimAtPath(upper.path)
    counts = list(geom_u.GetAttribute("faceVertexCounts").Get())
    indices = list(geom_u.GetAttribute("faceVertexIndices").Get())
    geom_l = stage.GetPrimAtPath(lower.path)
    counts += list(geom_l.GetAttribute("faceVertexCounts").Get())
    indices += [i + upper.point_count for i in geom_l.GetAttribute("faceVertexIndices").Get()]
    points = np.concatenate([upper.points, lower.points])
    Sdf.CopySpec(copy, lower.path, copy, f"{root}/Geom/Teeth")
    teeth = stage.GetPrimAtPath(f"{root}/Geom/Teeth")
    teeth.GetAttribute("points").Set(points.astype(np.float32).tolist())
    teeth.GetAttribute("faceVertexCounts").Set(counts)
    teeth.GetAttribute("faceVertexIndices").Set(indices)
    teeth.GetAttribute("facial:role").Set("teeth")
    binding = UsdSkel.BindingAPI(teeth)
    targets = []
    for s in lower.shapes:
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(f"{root}/Geom/Teeth/{s.name}"))
        bs.GetOffsetsAttr().Set(s.offsets.astype(np.float32).tolist())
        bs.GetPointIndicesAttr().Set(list(range(upper.point_count, upper.point_count + lower.point_count)))
        targets.append(bs.GetPath())
    binding.GetBlendShapeTargetsRel().SetTargets(targets)
    stage.RemovePrim(upper.path)
    stage.RemovePrim(lower.path)
    copy.Save()
    return out, upper.point_count


def test_one_mesh_with_both_rows_of_teeth(tmp_path, sample_out):
    """A target whose teeth are one mesh: the lower row follows the source's lower teeth, the upper stays;
    the same from a source whose teeth are one mesh."""
    separate = {m.name: m for m in read_character(str(sample_out[0])).secondary}
    target, n_upper = merge_teeth(TARGET_FULL, tmp_path / "target.usda")
    generate_file(str(SOURCE_FULL), str(target), str(tmp_path / "a.usda"))
    teeth = {m.name: m for m in read_character(str(tmp_path / "a.usda")).secondary}["Teeth"]
    source, _ = merge_teeth(SOURCE_FULL, tmp_path / "source.usda")
    generate_file(str(source), str(TARGET_FULL), str(tmp_path / "b.usda"))
    lower = {m.name: m for m in read_character(str(tmp_path / "b.usda")).secondary}["LowerTeeth"]
    for name in HELD_JAW:
        off = teeth.shape(name).offsets
        assert np.abs(off[:n_upper]).max() == 0
        assert np.allclose(off[n_upper:], separate["LowerTeeth"].shape(name).offsets, atol=1e-6)
        assert np.allclose(lower.shape(name).offsets, separate["LowerTeeth"].shape(name).offsets, atol=1e-6)
