"""The output contract of ``generate`` on the sample characters (real engine)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdSkel
from usd_helpers import (
    BASELINE,
    SOURCE,
    TARGET,
    check_written_layer,
    copy_samples,
    no_absolute_paths,
    sha,
    validation_messages,
)

from usdfacekey import pipeline
from usdfacekey.errors import UsdFaceKeyError
from usdfacekey.usdio.diff import diff_layers, open_layer
from usdfacekey.usdio.read import read_character

GOLDEN = BASELINE / "sample_mapped.usda"
GOLDEN_SHAPES = ["mouthLeft", "mouthPucker", "mouthStretchLeft"]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Both methods, .usda and .usdc, from copies of the samples; input hashes before."""
    folder = tmp_path_factory.mktemp("gen")
    src, tgt = copy_samples(folder)
    hashes = {p: sha(p) for p in (src, tgt)}
    out = {}
    for method in ("mapped", "transfer"):
        for ext in ("usda", "usdc"):
            path = folder / "out" / f"{method}.{ext}"
            path.parent.mkdir(exist_ok=True)
            result = pipeline.generate_file(src, tgt, path, method=method)
            out[method, ext] = (path, result)
    return folder, src, tgt, hashes, out


def test_inputs_unchanged(written):
    folder, src, tgt, hashes, _ = written
    assert {p: sha(p) for p in (src, tgt)} == hashes


@pytest.mark.parametrize("method", ["mapped", "transfer"])
@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_output_contract(written, method, ext):
    folder, src, tgt, _, out = written
    path, result = out[method, ext]
    target = read_character(tgt)
    source = read_character(src, read_regions=False)
    stage, mesh, names, evaluated = check_written_layer(path, tgt)
    # Full lists: the target's order kept, the new shapes appended, every source shape present.
    assert names[:len(target.shape_names)] == target.shape_names
    assert set(names) == set(source.shape_names)
    generated = names[len(target.shape_names):]
    assert generated == result.summary["generated"]
    layer = Sdf.Layer.FindOrOpen(str(path))
    assert list(layer.subLayerPaths) == ["../target.usda"]
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == 0.1
    assert layer.pseudoRoot.GetInfo("upAxis") == "Y"
    # Artist shapes are never re-authored.
    for s in target.shapes:
        assert layer.GetPrimAtPath(s.prim_path) is None
    mesh_spec = layer.GetPrimAtPath(target.mesh_path)
    assert mesh_spec.relationships["skel:blendShapeTargets"].targetPathList.isExplicit
    out_char = read_character(path)
    for name in generated:
        prim = stage.GetPrimAtPath(f"{target.mesh_path}/{name}")
        assert prim.HasAPI("FaceKeyGeneratedAPI")
        assert prim.GetAttribute("facekey:method").Get() == method
        weights = json.loads(prim.GetAttribute("facekey:regionWeights").Get())
        assert (weights != {}) == (method == "mapped")
        assert np.abs(evaluated[name] - out_char.shape(name).offsets).max() < 1e-6
        assert np.all(np.isfinite(out_char.shape(name).offsets))
    # Inbetweens come along.
    ib = UsdSkel.BlendShape(stage.GetPrimAtPath(f"{target.mesh_path}/mouthPucker")).GetInbetweens()
    assert [(i.GetAttr().GetName(), i.GetWeight()) for i in ib] == [("inbetweens:half", 0.5)]
    # The animation stays aligned, every time sample re-authored.
    anim = stage.GetPrimAtPath("/SampleTarget/Skel/Anim")
    assert list(anim.GetAttribute("blendShapes").Get()) == names
    w_attr = anim.GetAttribute("blendShapeWeights")
    assert w_attr.GetTimeSamples() == [1.0, 12.0, 24.0]
    w12 = dict(zip(names, w_attr.Get(12)))
    assert w12["jawOpen"] == 1.0 and sum(w12.values()) == 1.0
    assert len(w_attr.Get(Usd.TimeCode.Default())) == len(names)
    # Provenance, no absolute paths, no time stamps.
    prov = layer.customLayerData["usdfacekey"]
    assert prov["method"] == method and prov["version"]
    assert prov["inputs"]["target"]["sha256"] == sha(tgt)
    assert prov["inputs"]["source"]["file"] == "../source.usda"
    no_absolute_paths(path, folder, os.getcwd())
    # Pixar's validators report nothing that the input did not already have.
    assert validation_messages(path) - validation_messages(tgt) == set()


def test_second_run_is_byte_identical(written, tmp_path):
    folder, src, tgt, _, out = written
    for (method, ext), (path, _) in out.items():
        again = path.with_name(f"again_{method}.{ext}")
        pipeline.generate_file(src, tgt, again, method=method)
        assert again.read_bytes() == path.read_bytes(), (method, ext)


def test_mapped_carries_the_style(written):
    out = written[4]
    mapped = read_character(out["mapped", "usda"][0])
    plain = read_character(out["transfer", "usda"][0])
    diag = np.linalg.norm(mapped.points.max(0) - mapped.points.min(0))
    left = np.abs(mapped.shape("mouthStretchLeft").offsets - plain.shape("mouthStretchLeft").offsets)
    assert left.max() > 0.02 * diag      # visibly different from plain transfer


def test_units_are_converted(tmp_path):
    """A source in decimetres instead of centimetres gives the same output."""
    src, tgt = copy_samples(tmp_path)
    stage = Usd.Stage.Open(str(src))
    layer = stage.GetRootLayer()
    layer.pseudoRoot.SetInfo("metersPerUnit", 0.1)
    for prim in stage.Traverse():
        for name in ("points", "offsets", "inbetweens:half"):
            a = prim.GetAttribute(name)
            if a and a.HasAuthoredValue():
                a.Set(type(a.Get()).FromNumpy((np.asarray(a.Get()) / 10.0).astype(np.float32)))
    dm = tmp_path / "source_dm.usda"
    layer.Export(str(dm))
    a = read_character(pipeline.generate_file(src, tgt, tmp_path / "a.usda", method="transfer")
                       .summary["output"])
    b = read_character(pipeline.generate_file(dm, tgt, tmp_path / "b.usda", method="transfer")
                       .summary["output"])
    for name in a.shape_names:
        assert np.abs(a.shape(name).offsets - b.shape(name).offsets).max() < 1e-5


def test_python_api_takes_stages_and_returns_an_unsaved_layer(tmp_path):
    src, tgt = copy_samples(tmp_path)
    s_stage, t_stage = Usd.Stage.Open(str(src)), Usd.Stage.Open(str(tgt))
    layer = pipeline.generate(s_stage, t_stage, output_path=tmp_path / "api.usda",
                              shapes=["mouthLeft"])
    assert isinstance(layer, Sdf.Layer) and layer.anonymous
    assert not (tmp_path / "api.usda").exists()
    pipeline.save_layer(layer, tmp_path / "api.usda")
    _, _, names, _ = check_written_layer(tmp_path / "api.usda", tgt)
    assert names[-1] == "mouthLeft" and len(names) == 5


def test_failure_leaves_nothing(tmp_path):
    src, tgt = copy_samples(tmp_path)
    out = tmp_path / "out"
    out.mkdir()

    def broken_engine(*args, **kwargs):
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        pipeline.generate_file(src, tgt, out / "x.usda", engine=broken_engine)
    assert list(out.iterdir()) == []
    # An existing output stays as it was when a later run fails.
    pipeline.generate_file(src, tgt, out / "x.usda", shapes=["mouthLeft"])
    before = sha(out / "x.usda")
    with pytest.raises(RuntimeError):
        pipeline.generate_file(src, tgt, out / "x.usda", engine=broken_engine)
    assert sha(out / "x.usda") == before and len(list(out.iterdir())) == 1


def test_refuses_to_overwrite_an_input(tmp_path):
    src, tgt = copy_samples(tmp_path)
    before = sha(tgt)
    with pytest.raises(UsdFaceKeyError, match="input"):
        pipeline.generate_file(src, tgt, tgt)
    assert sha(tgt) == before


def test_golden_layer():
    """Regenerate with:
    PYTHONPATH=. python -m usdfacekey.cli.main generate sample_assets/sample_source.usda
        sample_assets/sample_target.usda -o tests/baseline/sample_mapped.usda
        --shapes mouthLeft,mouthPucker,mouthStretchLeft
    """
    layer = pipeline.generate(SOURCE, TARGET,
                              output_path=GOLDEN, shapes=GOLDEN_SHAPES)
    differences = diff_layers(layer, open_layer(str(GOLDEN)), rtol=1e-5, atol=1e-6)
    assert differences == [], "\n".join(differences[:20])
