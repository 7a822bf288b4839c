"""The name-matching rule (issue 16; ``usdfacekey.names``): shapes named ``JawOpen`` or
``Wolf3D_Head.eyeBlinkLeft`` train and generate exactly what the ARKit-named ones do; a
--name-map pairs names the rule cannot; inspect and check report the pairs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Usd, UsdSkel
from usd_helpers import copy_samples, generated_shape_specs

from usdfacekey import pipeline
from usdfacekey.cli.main import main
from usdfacekey.names import match_names, normalised_name

RENAME = {0: lambda n: n[0].upper() + n[1:], 1: lambda n: "Wolf3D_Head." + n, 2: lambda n: "blendShape1." + n}


def _rename_tokens(path, rename):
    """Rename the skel:blendShapes tokens (and the animation's) of ``path``; prims keep their names."""
    stage = Usd.Stage.Open(str(path))
    for prim in stage.Traverse():
        if prim.HasAPI(UsdSkel.BindingAPI) and UsdSkel.BindingAPI(prim).GetBlendShapesAttr().HasAuthoredValue():
            attr = UsdSkel.BindingAPI(prim).GetBlendShapesAttr()
            attr.Set([rename(i, n) for i, n in enumerate(attr.Get())])
        if prim.IsA(UsdSkel.Animation):
            attr = UsdSkel.Animation(prim).GetBlendShapesAttr()
            if attr.HasAuthoredValue():
                attr.Set([rename(i, n) for i, n in enumerate(attr.Get())])
    stage.GetRootLayer().Save()


def _generated(layer):
    """{sourceShape: offsets} of the generated BlendShapes of a layer."""
    return {spec.attributes["facekey:sourceShape"].default:
            (np.array(spec.attributes["offsets"].default), np.array(spec.attributes["pointIndices"].default))
            for spec in generated_shape_specs(layer)}


def test_rule():
    assert normalised_name("Wolf3D_Head.JawOpen") == normalised_name("jawOpen") == "jawopen"
    assert normalised_name("head|blendShape1.jawOpen") == "jawopen"
    m = match_names(["jawOpen", "eyeBlinkLeft", "smile"], ["JawOpen", "Wolf3D_Head.eyeBlinkLeft", "Smile", "smile"])
    assert m.pairs == {"jawOpen": "JawOpen", "eyeBlinkLeft": "Wolf3D_Head.eyeBlinkLeft", "smile": "smile"}
    assert m.how == {"jawOpen": "rule", "eyeBlinkLeft": "rule", "smile": "exact"}
    amb = match_names(["a"], ["x.A", "y.a"])
    assert amb.pairs == {} and amb.ambiguous


@pytest.mark.parametrize("side", ["target", "source"])
def test_renamed_character_generates_what_the_arkit_named_one_does(tmp_path, side):
    src, tgt = copy_samples(tmp_path)
    plain = pipeline.run(str(src), str(tgt), str(tmp_path / "plain.usda"))
    renamed = tmp_path / f"renamed_{side}.usda"
    shutil.copyfile(tgt if side == "target" else src, renamed)
    _rename_tokens(renamed, lambda i, n: RENAME[i % 3](n))
    args = (str(src), str(renamed)) if side == "target" else (str(renamed), str(tgt))
    other = pipeline.run(*args, str(tmp_path / "other.usda"))
    assert len(other.summary["training"]) == len(plain.summary["training"]) > 0
    assert other.summary["name_matches"]
    a, b = _generated(plain.layer), _generated(other.layer)
    if side == "source":   # generated shapes carry the source's (renamed) names
        from usdfacekey.names import normalised_name as key
        b = {next(n for n in a if key(n) == key(m)): v for m, v in b.items()}
    assert sorted(a) == sorted(b)
    for name in a:
        assert np.array_equal(a[name][1], b[name][1]) and np.array_equal(a[name][0], b[name][0]), name


def test_name_map_and_reports(tmp_path, capsys):
    src, tgt = copy_samples(tmp_path)
    plain = pipeline.run(str(src), str(tgt), str(tmp_path / "plain.usda"))
    first = plain.summary["training"][0]
    _rename_tokens(tgt, lambda i, n: "artist_take_7" if n == first else n)
    without = pipeline.run(str(src), str(tgt), str(tmp_path / "w.usda"))
    assert first not in without.summary["training"]
    name_map = tmp_path / "map.json"
    name_map.write_text(json.dumps({first: "artist_take_7"}))
    mapped = pipeline.run(str(src), str(tgt), str(tmp_path / "m.usda"), name_map=str(name_map))
    assert mapped.summary["training"] == plain.summary["training"]
    a, b = _generated(plain.layer), _generated(mapped.layer)
    assert sorted(a) == sorted(b) and all(np.array_equal(a[n][0], b[n][0]) for n in a)
    assert main(["inspect", str(tgt), "--source", str(src), "--name-map", str(name_map), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    assert {"source": first, "target": "artist_take_7", "how": "map"} in plan["name_matches"]
    assert main(["check", str(src), str(tgt), "--name-map", str(name_map), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert any(f["code"] == "names.matched" for f in report["findings"])
    name_map.write_text(json.dumps({"noSuchShape": "artist_take_7"}))
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "x.usda"), "--name-map", str(name_map)]) == 2
    assert "not a source shape" in capsys.readouterr().err
