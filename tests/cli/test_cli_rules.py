"""One vocabulary and one set of output rules across subcommands (issue 16): flags and help,
warnings counted as printed, swapped arguments, regions/evaluate/JSON/API writers follow
generate's output rules, plugin-path."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.cli.main import build_parser, main  # noqa: E402
from usdfacekey.errors import UsdFaceKeyError  # noqa: E402


def _subparsers():
    p = build_parser()
    return next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices


def _flags(sp):
    return {s for a in sp._actions for s in a.option_strings}


def test_every_argument_has_help():
    for name, sp in _subparsers().items():
        for a in sp._actions:
            assert a.help or isinstance(a, argparse._HelpAction), f"{name} {a.dest} has no help"


def test_one_flag_vocabulary():
    subs = _subparsers()
    for name in ("generate", "evaluate", "regions"):
        assert {"--cache", "--cache-dir", "--no-cache"} <= _flags(subs[name]), name
    for name in ("generate", "check", "inspect", "evaluate", "regions"):
        assert "--json" in _flags(subs[name]), name
    for name in ("generate", "evaluate", "regions"):
        assert "--json-file" in _flags(subs[name]), name
    assert {"--force", "--mesh", "--source-mesh", "--no-payloads", "--region-primvar", "--primvar"} \
        <= _flags(subs["regions"])
    assert {"--region-primvar", "--force", "--no-payloads", "--name-map"} <= _flags(subs["generate"])


def test_plugin_path(capsys):
    assert main(["plugin-path"]) == 0
    folder = Path(capsys.readouterr().out.strip())
    assert (folder / "plugInfo.json").is_file() and (folder / "generatedSchema.usda").is_file()


@pytest.fixture()
def pair(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    return tmp_path, Path(src), Path(tgt)


def _run(folder, args, capfd):
    old = os.getcwd()
    os.chdir(folder)
    try:
        rc = main(list(args))
    finally:
        os.chdir(old)
    io = capfd.readouterr()
    return rc, io.out, io.err


def _printed_warnings(err):
    return [ln for ln in err.splitlines() if ln.startswith("usdfacekey: warning:")]


@pytest.mark.parametrize("extra", [[], ["--method", "transfer"], ["--shapes", "jawOpen"]])
def test_warnings_are_counted_as_printed(pair, capfd, extra):
    folder, src, tgt = pair
    src.write_text(src.read_text().replace("metersPerUnit = 0.01\n", ""))
    rc, out, err = _run(folder, ["generate", "src.usda", "tgt.usda", "-o", "out.usda", "--json", *extra], capfd)
    assert rc == 0, err
    summary = json.loads(out)
    printed = _printed_warnings(err)
    assert len(printed) == summary["warnings"] == len(summary["warning_messages"]) >= 1
    assert len(set(printed)) == len(printed)
    assert sum("metersPerUnit" in ln for ln in printed) == 1


def test_swapped_arguments_get_a_hint(pair, capfd):
    folder, src, tgt = pair
    rc, out, err = _run(folder, ["generate", "tgt.usda", "src.usda", "-o", "out.usda"], capfd)
    assert rc == 2 and "swapped" in err and not (folder / "out.usda").exists()


def _sublayering_shell(folder):
    (folder / "shell.usda").write_text('#usda 1.0\n(\n    metersPerUnit = 0.01\n    subLayers = [@./tgt.usda@]\n)\n')


def test_regions_follows_the_output_rules(pair, capfd):
    folder, src, tgt = pair
    _sublayering_shell(folder)
    before = tgt.read_bytes()
    rc, _, err = _run(folder, ["regions", "src.usda", "shell.usda", "-o", "tgt.usda", "--count", "2"], capfd)
    assert rc == 2 and "one of the inputs" in err and tgt.read_bytes() == before
    make_corpus._make_handmade(str(folder / "hand.usda"))
    hand = (folder / "hand.usda").read_bytes()
    rc, _, err = _run(folder, ["regions", "src.usda", "tgt.usda", "-o", "hand.usda", "--count", "2"], capfd)
    assert rc == 2 and "--force" in err and (folder / "hand.usda").read_bytes() == hand
    os.symlink("hand.usda", folder / "link.usda")
    rc, _, err = _run(folder, ["regions", "src.usda", "tgt.usda", "-o", "link.usda", "--count", "2"], capfd)
    assert rc == 2 and "symbolic link" in err and (folder / "hand.usda").read_bytes() == hand
    rc, _, err = _run(folder, ["regions", "src.usda", "tgt.usda", "-o", "hand.usda", "--count", "2", "--force",
                               "--mesh", "/Target/Geom/Face", "--no-payloads", "--region-primvar", "zones"], capfd)
    assert rc == 0, err
    assert "primvars:zones" in (folder / "hand.usda").read_text()
    rc, _, err = _run(folder, ["regions", "src.usda", "tgt.usda", "-o", "hand.usda", "--count", "2"], capfd)
    assert rc == 0, err          # usdfacekey's own layer now: replaced without --force


def test_json_writer_rules(tmp_path):
    from usdfacekey.cli.common import write_json
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    os.symlink(victim, tmp_path / "report.json.tmp")            # the old fixed temp name
    write_json(str(tmp_path / "report.json"), {"a": 1})
    assert victim.read_text() == "precious" and json.loads((tmp_path / "report.json").read_text()) == {"a": 1}
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".report.json")]
    with pytest.raises(UsdFaceKeyError, match="one of the inputs"):
        write_json(str(victim), {}, inputs=[str(victim)])
    with pytest.raises(UsdFaceKeyError, match="not a JSON report"):
        write_json(str(victim), {})
    os.symlink(victim, tmp_path / "link.json")
    with pytest.raises(UsdFaceKeyError, match="symbolic link"):
        write_json(str(tmp_path / "link.json"), {})
    assert victim.read_text() == "precious"


def test_evaluate_json_file_never_over_an_input(pair, capfd):
    folder, src, tgt = pair
    before = tgt.read_bytes()
    for flag in ("--json-file", "--json"):
        rc, _, err = _run(folder, ["evaluate", "src.usda", "tgt.usda", "--train", "jawOpen", flag, "tgt.usda"], capfd)
        assert rc == 2 and "one of the inputs" in err and tgt.read_bytes() == before


def test_api_save_layer_never_over_an_input(pair):
    folder, src, tgt = pair
    from usdfacekey import pipeline
    before = tgt.read_bytes()
    layer = pipeline.generate(str(src), str(tgt))               # no output_path: sublayers tgt as given
    with pytest.raises(UsdFaceKeyError, match="one of the inputs|sublayers"):
        pipeline.save_layer(layer, str(tgt))
    assert tgt.read_bytes() == before
    layer = pipeline.generate(str(src), str(tgt), output_path=str(folder / "keys.usda"))
    (folder / "sub").mkdir()
    with pytest.raises(UsdFaceKeyError, match="does not exist relative"):
        pipeline.save_layer(layer, str(folder / "sub" / "keys.usda"))   # its ./tgt.usda would dangle
    make_corpus._make_handmade(str(folder / "keys.usda"))
    with pytest.raises(UsdFaceKeyError, match="force"):
        pipeline.save_layer(layer, str(folder / "keys.usda"))
    assert pipeline.save_layer(layer, str(folder / "keys.usda"), force=True)
    from usdfacekey.usdio.write import save_layer
    with pytest.raises(UsdFaceKeyError, match="sublayers"):
        save_layer(layer, str(folder / "tgt.usda"))              # even the low-level writer
    assert tgt.read_bytes() == before


def test_shared_cache_folder_serves_every_output(tmp_path, capfd):
    """--cache-dir DIR (and --cache DIR): one cache per content key, reused by a second output."""
    src, tgt, markers = make_corpus.write_topology_pair(tmp_path)
    (tmp_path / "caches").mkdir()
    base = ["generate", "src.usda", "tgt.usda", "--markers", "m.json", "--json"]
    rc, out, err = _run(tmp_path, base + ["-o", "a.usda", "--cache-dir", "caches"], capfd)
    assert rc == 0, err
    assert json.loads(out)["correspondence"]["cached"] is False
    assert len(os.listdir(tmp_path / "caches")) == 1 and not (tmp_path / "a.facekey-corr.npz").exists()
    rc, out, err = _run(tmp_path, base + ["-o", "b.usda", "--cache", "caches"], capfd)
    assert rc == 0, err
    assert json.loads(out)["correspondence"]["cached"] is True
    rc, _, err = _run(tmp_path, base + ["-o", "c.usda", "--cache-dir", "nope"], capfd)
    assert rc == 2 and "cache folder does not exist" in err
    rc, _, err = _run(tmp_path, base + ["-o", "c.usda", "--no-cache", "--cache", "caches"], capfd)
    assert rc == 2 and "--no-cache" in err
