"""Generated shapes of a target with authored normals: normalOffsets where UsdSkel can apply them
(per-point normals), a warning where it cannot (faceVarying, uniform).

The deformed normals are evaluated from the written layer the way UsdSkel's
``BlendShapeQuery::ComputeDeformedNormals`` does (its Python binding lacks that call):
``BlendShapeQuery.ComputeSubShapeWeights`` gives each weighted sub-shape, whose normal
offsets (the BlendShape's or its inbetween's) are added at the blend shape's point indices.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey import pipeline  # noqa: E402
from usdfacekey.engine.mesh import triangulate  # noqa: E402
from usdfacekey.engine.normals import vertex_normals  # noqa: E402
from usdfacekey.errors import Diagnostics  # noqa: E402


def _target_with_normals(tmp_path, interpolation="vertex", tilt=0.0, primvar=False):
    """The corpus pair whose target authors normals: its computed ones, tilted by ``tilt``
    radians about x where x > 0 (custom normals), with ``interpolation``."""
    from pxr import Sdf, Usd, UsdGeom, Vt
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    make_corpus._add_inbetween(src, make_corpus.SOURCE_SHAPES[2], "half", 0.5)
    stage = Usd.Stage.Open(tgt)
    mesh = make_corpus._mesh(stage)
    points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    triangles, _ = triangulate(mesh.GetFaceVertexCountsAttr().Get(), mesh.GetFaceVertexIndicesAttr().Get())
    normals = vertex_normals(points, triangles)
    angle = np.where(points[:, 0] > 0, tilt, 0.0)
    c, s = np.cos(angle), np.sin(angle)
    normals = np.stack([normals[:, 0], c * normals[:, 1] - s * normals[:, 2],
                        s * normals[:, 1] + c * normals[:, 2]], axis=1)
    if interpolation == "faceVarying":
        normals = np.repeat(normals[:1], len(mesh.GetFaceVertexIndicesAttr().Get()), axis=0)
    value = Vt.Vec3fArray.FromNumpy(normals.astype(np.float32))
    if primvar:
        UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray,
                                                          interpolation).Set(value)
    else:
        mesh.CreateNormalsAttr(value)
        mesh.SetNormalsInterpolation(interpolation)
    stage.GetRootLayer().Save()
    return src, tgt, points, triangles, normals


def _deformed(layer_path, name, weight):
    """(deformed points, deformed normals) of the mesh with shape ``name`` at ``weight``, through
    UsdSkel's BlendShapeQuery (normals as ComputeDeformedNormals adds them)."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt
    stage = Usd.Stage.Open(str(layer_path))
    mesh_prim = make_corpus._mesh(stage).GetPrim()
    binding = UsdSkel.BindingAPI(mesh_prim)
    query = UsdSkel.BlendShapeQuery(binding)
    names = list(binding.GetBlendShapesAttr().Get())
    weights = Vt.FloatArray([weight if n == name else 0.0 for n in names])
    sub_weights, shape_indices, sub_indices = query.ComputeSubShapeWeights(weights)
    point_indices = query.ComputeBlendShapePointIndices()
    points = Vt.Vec3fArray(UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get())
    query.ComputeDeformedPoints(sub_weights, shape_indices, sub_indices, point_indices,
                                query.ComputeSubShapePointOffsets(), points)
    normals = np.asarray(UsdGeom.Mesh(mesh_prim).GetNormalsAttr().Get(), dtype=np.float64)
    for w, b, s in zip(sub_weights, shape_indices, sub_indices):
        if w == 0:
            continue
        inbetween = query.GetInbetween(int(s))
        offsets = inbetween.GetNormalOffsets() if inbetween else \
            query.GetBlendShape(int(b)).GetNormalOffsetsAttr().Get()
        assert offsets is not None, f"{names[b]} (sub-shape {s}) has no normalOffsets"
        normals[np.asarray(point_indices[b])] += w * np.asarray(offsets, dtype=np.float64)
    return np.asarray(points, dtype=np.float64), normals


def _angles(a, b):
    cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


@pytest.mark.parametrize("tilt", [0.0, 0.3])
def test_vertex_normals_follow_every_shape_and_inbetween(tmp_path, tilt):
    src, tgt, rest, triangles, authored = _target_with_normals(tmp_path, tilt=tilt)
    out = tmp_path / "out.usda"
    diag = Diagnostics()
    result = pipeline.generate_file(src, tgt, str(out), diagnostics=diag)
    assert "mesh.authored_normals" not in [w.code for w in diag.warnings]
    rest_angle = _angles(authored, vertex_normals(rest, triangles))
    inbetween_shape = make_corpus.SOURCE_SHAPES[2]
    checked = 0
    for name in result.summary["generated"]:
        for weight in ((0.5, 1.0) if name == inbetween_shape else (1.0,)):
            points, normals = _deformed(out, name, weight)
            # weight 1 is the shape, 0.5 its inbetween's own weight: both exact poses, unit normals
            assert np.abs(np.linalg.norm(normals, axis=1) - 1.0).max() < 1e-4, (name, weight)
            computed = vertex_normals(points, triangles)
            moved = np.linalg.norm(points - rest, axis=1).max()
            assert moved > 0
            # the authored normal keeps its angle to the computed normal (0 where they were equal)
            assert np.abs(_angles(normals, computed) - rest_angle).max() < 2e-3, (name, weight)
            checked += 1
    assert checked == len(result.summary["generated"]) + 1


def test_normal_offsets_share_the_point_indices_of_the_offsets(tmp_path):
    from pxr import Usd, UsdSkel
    src, tgt, *_ = _target_with_normals(tmp_path, primvar=True)
    out = tmp_path / "out.usda"
    pipeline.generate_file(src, tgt, str(out))
    stage = Usd.Stage.Open(str(out))
    shapes = [UsdSkel.BlendShape(p) for p in stage.Traverse() if p.IsA(UsdSkel.BlendShape)
              and p.HasAPI("FaceKeyGeneratedAPI")]
    assert shapes
    for bs in shapes:
        n = len(bs.GetPointIndicesAttr().Get())
        assert len(bs.GetOffsetsAttr().Get()) == n == len(bs.GetNormalOffsetsAttr().Get())
        for ib in bs.GetInbetweens():
            assert len(ib.GetNormalOffsets()) == n


@pytest.mark.parametrize("primvar", [False, True])
def test_face_varying_normals_are_a_warning_and_get_no_offsets(tmp_path, primvar):
    from pxr import Usd, UsdSkel
    src, tgt, *_ = _target_with_normals(tmp_path, interpolation="faceVarying", primvar=primvar)
    out = tmp_path / "out.usda"
    diag = Diagnostics()
    result = pipeline.generate_file(src, tgt, str(out), diagnostics=diag)
    warned = [w for w in diag.warnings if w.code == "mesh.authored_normals"]
    assert len(warned) == 1 and "faceVarying" in warned[0].message
    assert result.summary["warnings"] == len(diag.warnings)
    stage = Usd.Stage.Open(str(out))
    generated = [UsdSkel.BlendShape(p) for p in stage.Traverse() if p.HasAPI("FaceKeyGeneratedAPI")]
    assert generated and not any(bs.GetNormalOffsetsAttr().HasAuthoredValue() for bs in generated)


def test_no_authored_normals_no_normal_offsets_no_warning(tmp_path):
    from pxr import Usd, UsdSkel
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    out = tmp_path / "out.usda"
    diag = Diagnostics()
    pipeline.generate_file(src, tgt, str(out), diagnostics=diag)
    assert "mesh.authored_normals" not in [w.code for w in diag.warnings]
    stage = Usd.Stage.Open(str(out))
    assert not any(UsdSkel.BlendShape(p).GetNormalOffsetsAttr().HasAuthoredValue()
                   for p in stage.Traverse() if p.IsA(UsdSkel.BlendShape))
