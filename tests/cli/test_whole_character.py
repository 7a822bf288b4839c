"""The command line on whole characters: --role, inspect's secondary meshes, generate's summary."""

from __future__ import annotations

import json
import shutil

from usd_helpers import SAMPLES

from usdfacekey.cli.main import main

SOURCE_FULL = SAMPLES / "sample_source_full.usda"
TARGET_FULL = SAMPLES / "sample_target_full.usda"


def copies(tmp_path):
    src, tgt = tmp_path / "source.usda", tmp_path / "target.usda"
    shutil.copyfile(SOURCE_FULL, src)
    shutil.copyfile(TARGET_FULL, tgt)
    return src, tgt


def test_inspect_lists_secondary_meshes(tmp_path, capsys):
    src, tgt = copies(tmp_path)
    assert main(["inspect", str(tgt), "--source", str(src)]) == 0
    out = capsys.readouterr().out
    assert "secondary meshes 4" in out
    assert "/SampleTarget/Geom/LowerTeeth" in out and "lowerTeeth" in out and "jawOpen" in out
    assert "turns about its own centre, as the source's /SampleSource/Geom/EyeLeft" in out
    assert main(["inspect", str(tgt), "--json", "--role", "EyeLeft=none"]) == 0
    info = json.loads(capsys.readouterr().out)
    eye = [m for m in info["secondary"] if m["mesh"].endswith("EyeLeft")][0]
    assert eye["role"] is None and eye["role_origin"] == "--role" and "untouched" in eye["plan"]


def test_generate_whole_character_summary_and_role(tmp_path, capsys):
    src, tgt = copies(tmp_path)
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "a.usda")]) == 0
    out = capsys.readouterr().out
    assert "24 shapes generated" in out and "/SampleTarget/Geom/LowerTeeth (lowerTeeth): 3 shapes" in out
    assert "new collisions: teeth 0, eyes 0" in out
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "b.usda"), "--json",
                 "--role", "EyeLeft=none", "--role", "EyeRight=none"]) == 0
    summary = json.loads(capsys.readouterr().out)
    meshes = {m["mesh"]: m for m in summary["secondary"]["meshes"]}
    assert meshes["/SampleTarget/Geom/EyeLeft"]["generated"] == []
    assert meshes["/SampleTarget/Geom/LowerTeeth"]["generated"] == ["jawForward", "jawLeft", "jawRight"]


def test_bad_role_is_a_usage_error(tmp_path, capsys):
    src, tgt = copies(tmp_path)
    assert main(["generate", str(src), str(tgt), "-o", str(tmp_path / "a.usda"), "--role", "EyeLeft"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usdfacekey: error:") and "MESH=ROLE" in err and "Traceback" not in err
    assert not (tmp_path / "a.usda").exists()
