"""User names never collide with internal ones (issue 16): a shape named ``blink@half`` is
generated from its own offsets, not from ``blink``'s inbetween ``half``; inbetweens named
``x:y`` and ``x_y`` on one shape are both written."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402
from usd_helpers import generated_shape_spec  # noqa: E402

from usdfacekey import pipeline  # noqa: E402


def _add_shape(path, token, prim_name, offsets_of):
    """Append a BlendShape prim ``prim_name`` listed under the token ``token`` (any string)."""
    from pxr import Usd, UsdSkel, Vt
    stage = Usd.Stage.Open(str(path))
    mesh = make_corpus._mesh(stage)
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    bs = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(prim_name))
    bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offsets_of(points).astype(np.float32)))
    names = list(binding.GetBlendShapesAttr().Get()) + [token]
    binding.GetBlendShapesAttr().Set(names)
    binding.GetBlendShapeTargetsRel().AddTarget(bs.GetPath())
    stage.GetRootLayer().Save()


def _add_inbetween(path, shape, name, scale):
    from pxr import Usd
    stage = Usd.Stage.Open(str(path))
    bs = make_corpus._shape(stage, shape)
    ib = bs.CreateInbetween(name)
    ib.SetWeight(0.5)
    ib.SetOffsets([o * scale for o in bs.GetOffsetsAttr().Get()])
    stage.GetRootLayer().Save()


def _offsets(result, name):
    """``(offsets, pointIndices)`` of the generated BlendShape whose facekey:sourceShape is ``name``."""
    spec = generated_shape_spec(result.layer, name)
    return np.array(spec.attributes["offsets"].default), np.array(spec.attributes["pointIndices"].default)


def test_at_sign_in_a_shape_name_is_not_an_inbetween(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    bump = lambda p: make_corpus.shape_offsets(p, "browUp", 2.0)  # noqa: E731
    for folder, token in ((a, "blink@half"), (b, "blinkAtHalf")):
        src, tgt = make_corpus.write_valid_pair(folder)
        _add_inbetween(src, "blink", "half", 0.5)
        _add_shape(src, token, "pucker", bump)
    ra = pipeline.run(str(a / "src.usda"), str(a / "tgt.usda"), str(a / "out.usda"))
    rb = pipeline.run(str(b / "src.usda"), str(b / "tgt.usda"), str(b / "out.usda"))
    assert "blink@half" in ra.summary["generated"]
    got, idx = _offsets(ra, "blink@half")
    want, widx = _offsets(rb, "blinkAtHalf")
    assert np.array_equal(idx, widx) and np.array_equal(got, want)
    assert np.abs(got).max() > 0
    # and blink's inbetween "half" is its own too, in either order of the names
    ib_a = _inbetween(ra, "blink", "half")
    ib_b = _inbetween(rb, "blink", "half")
    assert np.array_equal(ib_a, ib_b)


def _inbetween(result, shape, name):
    return np.array(generated_shape_spec(result.layer, shape).attributes[f"inbetweens:{name}"].default)


def test_inbetweens_differing_only_by_colon_and_underscore(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    _add_inbetween(src, "blink", "x:y", 0.5)
    _add_inbetween(src, "blink", "x_y", 0.25)
    out = tmp_path / "out.usda"
    pipeline.generate_file(src, tgt, out)
    from pxr import Usd, UsdSkel
    stage = Usd.Stage.Open(str(out))
    mesh = make_corpus._mesh(stage)
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    names = list(binding.GetBlendShapesAttr().Get())
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    bs = UsdSkel.BlendShape(stage.GetPrimAtPath(targets[names.index("blink")]))
    ibs = sorted(ib.GetAttr().GetName() for ib in bs.GetInbetweens())
    assert ibs == ["inbetweens:x:y", "inbetweens:x_y"]
    assert os.path.getsize(out) > 0


def test_work_scales_with_the_shapes_asked_for(tmp_path):
    """--shapes naming one of many source shapes: the engine sees the training shapes and that one."""
    names = make_corpus.SOURCE_SHAPES + [f"extra{i}" for i in range(300)]
    src = make_corpus.write_face(str(tmp_path / "src.usda"), "Source", names=names)
    tgt = make_corpus.write_face(str(tmp_path / "tgt.usda"), "Target", names=make_corpus.TRAINING, gain=1.3)
    seen = []

    def spy(*args, **kwargs):
        from usdfacekey.engine.method import generate_shapes
        seen.append(list(args[5]))
        return generate_shapes(*args, **kwargs)

    result = pipeline.run(src, tgt, str(tmp_path / "o.usda"), shapes=["blink"], engine=spy)
    assert result.summary["generated"] == ["blink"]
    assert seen == [list(make_corpus.TRAINING) + ["blink"]]
