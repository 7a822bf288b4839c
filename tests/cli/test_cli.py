"""The ``usdfacekey`` command: subcommands, exit codes, one-line errors without tracebacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from usd_helpers import ROOT, copy_samples, sha

from usdfacekey.cli.main import main


def run(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "usdfacekey.cli.main", *map(str, args)], cwd=cwd,
                       capture_output=True, text=True, env=env)
    return p.returncode, p.stdout, p.stderr


def test_generate_json_summary(tmp_path):
    src, tgt = copy_samples(tmp_path)
    code, out, err = run("generate", src, tgt, "-o", tmp_path / "o.usda", "--json",
                         "--shapes", "mouthLeft,browDownLeft", cwd=tmp_path)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["generated"] == ["browDownLeft", "mouthLeft"]
    assert summary["training"] == ["eyeBlinkLeft", "jawOpen", "mouthSmileLeft", "mouthSmileRight"]
    assert len(summary["regions"]) == 10 and "timings" in summary and "guards" in summary
    assert summary["warnings"] == 0
    assert "reading source" in err            # progress on stderr


def test_inspect_cat_diff(tmp_path, capsys):
    src, tgt = copy_samples(tmp_path)
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "a.usda"),
                 "--shapes", "mouthLeft"]) == 0
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "b.usdc"),
                 "--shapes", "mouthLeft"]) == 0
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "c.usda"),
                 "--shapes", "mouthLeft", "--method", "transfer"]) == 0
    capsys.readouterr()
    assert main(["inspect", str(tgt), "--source", str(src)]) == 0
    out = capsys.readouterr().out
    assert "725 points, 672 faces" in out and "generate 24" in out and "mouth" in out
    assert main(["inspect", str(tmp_path / "a.usda"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["generated_by_usdfacekey"] and len(info["shapes"]) == 5
    assert main(["cat", str(tmp_path / "b.usdc")]) == 0
    assert capsys.readouterr().out.startswith("#usda 1.0")
    assert main(["cat", str(tmp_path / "a.usda"), "--flatten"]) == 0
    assert 'def Mesh "Face"' in capsys.readouterr().out
    assert main(["diff", str(tmp_path / "a.usda"), str(tmp_path / "b.usdc")]) == 0
    assert "equivalent" in capsys.readouterr().out
    assert main(["diff", str(tmp_path / "a.usda"), str(tmp_path / "c.usda")]) == 1
    report = capsys.readouterr().out
    assert "facekey:method: value differs: mapped vs transfer" in report


def _bad_inputs(tmp):
    src, tgt = copy_samples(tmp)
    garbage = tmp / "garbage.usdc"
    garbage.write_bytes(b"\x00\x01 not usd")
    syntax = tmp / "syntax.usda"
    syntax.write_text('#usda 1.0\ndef Mesh "X" {\n  int a = \n')
    lists = tmp / "lists.usda"
    lists.write_text(tgt.read_text().replace(
        'uniform token[] skel:blendShapes = ["eyeBlinkLeft", ',
        'uniform token[] skel:blendShapes = ["extra", "eyeBlinkLeft", '))
    renamed = tmp / "renamed.usda"
    text = tgt.read_text()
    for name in ("eyeBlinkLeft", "jawOpen", "mouthSmileLeft", "mouthSmileRight"):
        text = text.replace(name, "artist_" + name)
    renamed.write_text(text)
    weights = tmp / "weights.json"
    weights.write_text('{"mouthLeft": {"mouth": {"notATrainingShape": 1}}}')
    return {
        "missing source": (["generate", tmp / "nope.usda", tgt], "does not exist"),
        "garbage source": (["generate", garbage, tgt], "cannot open as a USD stage"),
        "syntax error": (["generate", src, syntax], "line 3"),
        "mismatched lists": (["generate", src, lists], "must pair up"),
        "different topology": (["generate", src, tmp / "other.usda"], "topologies differ"),
        "unknown shape": (["generate", src, tgt, "--shapes", "noSuchShape"], "noSuchShape"),
        "bad weights": (["generate", src, tgt, "--weights", weights], "notATrainingShape"),
        "no training": (["generate", src, renamed], "no training shapes"),
        "missing folder": (["generate", src, tgt, "-o", tmp / "no" / "dir.usda"],
                           "folder does not exist"),
        "bad method": (["generate", src, tgt, "--method", "magic"], "invalid choice"),
    }


@pytest.mark.parametrize("case", ["missing source", "garbage source", "syntax error",
                                        "mismatched lists", "different topology",
                                        "unknown shape", "bad weights", "no training",
                                        "missing folder", "bad method"])
def test_bad_input_is_one_line_no_traceback(tmp_path, case):
    from pxr import Usd, UsdGeom
    cases = _bad_inputs(tmp_path)
    # A target with one face fewer: different topology.
    stage = Usd.Stage.Open(str(tmp_path / "target.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/SampleTarget/Geom/Face"))
    stage.GetRootLayer().Export(str(tmp_path / "other.usda"))
    other = Usd.Stage.Open(str(tmp_path / "other.usda"))
    m = UsdGeom.Mesh(other.GetPrimAtPath("/SampleTarget/Geom/Face"))
    m.GetFaceVertexCountsAttr().Set(mesh.GetFaceVertexCountsAttr().Get()[:-1])
    m.GetFaceVertexIndicesAttr().Set(mesh.GetFaceVertexIndicesAttr().Get()[:-4])
    pv = UsdGeom.PrimvarsAPI(m).GetPrimvar("faceRegion")
    pv.SetIndices(pv.GetIndices()[:-1])
    other.GetRootLayer().Save()
    args, text = cases[case]
    if "-o" not in args:
        args = args + ["-o", tmp_path / "out" / "o.usda"]
    (tmp_path / "out").mkdir(exist_ok=True)
    before = {p: sha(p) for p in tmp_path.iterdir() if p.is_file()}
    code, out, err = run(*args, cwd=tmp_path)
    assert code == 2, (code, err)
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and text in errors[0], err
    assert "Traceback" not in err
    assert list((tmp_path / "out").iterdir()) == []
    assert {p: sha(p) for p in tmp_path.iterdir() if p.is_file()} == before


def test_debug_shows_the_traceback(tmp_path):
    src, tgt = copy_samples(tmp_path)
    code, _, err = run("generate", tmp_path / "nope.usda", tgt, "-o", tmp_path / "o.usda",
                       "--debug")
    assert code != 0 and "Traceback" in err
