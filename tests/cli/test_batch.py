"""``usdfacekey batch``: outputs as ``generate`` writes them, the report, failures, resume, the manifest."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from batch_assets import sample_cast, warped_copy, write_manifest
from usd_helpers import check_written_layer, sha

from usdfacekey.cli.main import main
from usdfacekey.jobs.manifest import load_manifest
from usdfacekey.usdio.safety import written_by_usdfacekey


def _batch(args, capsys):
    rc = main(["batch"] + [str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def cast(tmp_path_factory):
    """The sample source, the sample target and two warped copies (same topology)."""
    folder = tmp_path_factory.mktemp("cast")
    source, targets = sample_cast(folder, 3)
    return folder, source, targets


def _report(outdir):
    return json.loads((Path(outdir) / "report.json").read_text())


def test_outputs_are_byte_identical_to_generate(cast, tmp_path, capsys):
    folder, source, targets = cast
    manifest = write_manifest(folder / "ident.toml", source,
                              [targets[0], {"path": targets[1].name, "name": "warped", "method": "transfer"}])
    outdir = folder / "out_ident"
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)
    assert rc == 0, err
    report = _report(outdir)
    assert [t["name"] for t in report["targets"]] == ["char00", "warped"]
    assert all(t["status"] == "ok" and t["generated"] for t in report["targets"])
    assert report["counts"]["ok"] == 2 and "char00" in out and "warped" in out
    # The same targets through `usdfacekey generate`, to a sibling folder (same relative paths).
    single = folder / "out_single"
    single.mkdir(exist_ok=True)
    assert main(["generate", str(source), str(targets[0]), "-o", str(single / "char00.usda")]) == 0
    assert main(["generate", str(source), str(targets[1]), "-o", str(single / "warped.usda"),
                 "--method", "transfer"]) == 0
    capsys.readouterr()
    for name in ("char00.usda", "warped.usda"):
        assert (outdir / name).read_bytes() == (single / name).read_bytes(), name


def test_a_broken_target_fails_alone_and_the_rerun_resumes(cast, tmp_path, capsys):
    folder, source, targets = cast
    work = tmp_path / "w"
    work.mkdir()
    shutil.copyfile(source, work / "source.usda")
    for t in targets[:2]:
        shutil.copyfile(t, work / t.name)
    (work / "broken.usda").write_text("#usda 1.0\n(\n this is not a layer\n")
    manifest = write_manifest(work / "m.json", work / "source.usda",
                              ["char00.usda", "broken.usda", {"path": "char01.usda", "method": "transfer"}],
                              fmt="json")
    inputs = {p.name: sha(p) for p in work.iterdir()}
    outdir = work / "out"
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)
    assert rc == 1
    report = _report(outdir)
    status = {t["name"]: t for t in report["targets"]}
    assert [t["name"] for t in report["targets"]] == ["char00", "broken", "char01"]
    assert status["broken"]["status"] == "failed" and "broken.usda" in status["broken"]["error"]
    assert "\n" not in status["broken"]["error"] and status["broken"]["code"].startswith("file")
    assert "broken" in err and "failed" in err
    for name in ("char00", "char01"):
        assert status[name]["status"] == "ok"
        check_written_layer(outdir / f"{name}.usda", work / f"{name}.usda")
        assert written_by_usdfacekey(outdir / f"{name}.usda")
    assert not (outdir / "broken.usda").exists()
    assert not [p for p in outdir.iterdir() if p.name.startswith(".") and p.is_file()]   # no temporary files
    assert {p.name: sha(p) for p in work.iterdir() if p.is_file()} == inputs          # inputs untouched
    stamps = {n: os.stat(outdir / f"{n}.usda").st_mtime_ns for n in ("char00", "char01")}

    # Rerun: up-to-date outputs are skipped (and keep what their run reported), the broken one fails again.
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)
    again = {t["name"]: t for t in _report(outdir)["targets"]}
    assert rc == 1 and again["char00"]["status"] == again["char01"]["status"] == "skipped"
    assert again["char00"]["generated"] == status["char00"]["generated"]
    assert {n: os.stat(outdir / f"{n}.usda").st_mtime_ns for n in stamps} == stamps

    # A changed input is redone; --force redoes everything.
    warped_copy(work / "char01.usda", work / "char01.usda", 0.02, seed=5)
    (work / "broken.usda").unlink()
    shutil.copyfile(work / "char00.usda", work / "broken.usda")
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)
    third = {t["name"]: t["status"] for t in _report(outdir)["targets"]}
    assert rc == 0 and third == {"char00": "skipped", "broken": "ok", "char01": "ok"}
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1", "--force", "--json"], capsys)
    lines = [json.loads(line) for line in out.splitlines()]
    assert rc == 0 and [x["event"] for x in lines] == ["target"] * 3 + ["done"]
    assert {x["name"]: x["status"] for x in lines[:3]} == {"char00": "ok", "broken": "ok", "char01": "ok"}
    assert lines[-1]["report"] == _report(outdir)


def test_fail_fast_stops_at_the_first_failure(cast, tmp_path, capsys):
    folder, source, targets = cast
    (tmp_path / "bad.usda").write_text("not usd")
    shutil.copyfile(source, tmp_path / "source.usda")
    shutil.copyfile(targets[0], tmp_path / "good.usda")
    manifest = write_manifest(tmp_path / "m.toml", tmp_path / "source.usda", ["bad.usda", "good.usda"])
    rc, out, err = _batch([manifest, "-o", tmp_path / "out", "-j", "1", "--fail-fast"], capsys)
    report = _report(tmp_path / "out")
    assert rc == 1 and [t["status"] for t in report["targets"]] == ["failed", "not_run"]
    assert not (tmp_path / "out" / "good.usda").exists()


def test_globs_defaults_and_names(cast, tmp_path):
    folder, source, targets = cast
    crowd = tmp_path / "crowd"
    crowd.mkdir()
    for t in targets:
        shutil.copyfile(t, crowd / t.name)
    shutil.copyfile(source, tmp_path / "s.usda")
    path = tmp_path / "m.toml"
    path.write_text('[source]\npath = "s.usda"\n[defaults]\nmethod = "transfer"\nformat = "usdc"\n'
                    '[[targets]]\nglob = "crowd/*.usda"\n[[targets]]\npath = "crowd/char00.usda"\n'
                    'name = "hero"\nmethod = "mapped"\n')
    m = load_manifest(path)
    assert [(t.name, t.method, t.format) for t in m.targets] == [
        ("char00", "transfer", "usdc"), ("char01", "transfer", "usdc"), ("char02", "transfer", "usdc"),
        ("hero", "mapped", "usdc")]
    assert all(os.path.isabs(t.path) for t in m.targets) and m.source == str(tmp_path / "s.usda")


@pytest.mark.parametrize("text, expect", [
    ('[source]\npath = "s.usda"\n[[targets]]\npath = "t.usda"\ncolour = "red"\n', "unknown key 'colour'"),
    ('[source]\npath = "s.usda"\n[[targets]]\nglob = "nothing/*.usda"\n', "matches no file"),
    ('[source]\npath = "s.usda"\n[[targets]]\npath = "t.usda"\n[[targets]]\npath = "t.usda"\n', "same output"),
    ('[source]\npath = "s.usda"\n[[targets]]\npath = "t.usda"\nmethod = "magic"\n', "unknown method"),
    ('[source]\npath = "nope.usda"\n[[targets]]\npath = "t.usda"\n', "source 'nope.usda' does not exist"),
    ('[source]\npath = "s.usda"\n', "no targets"),
    ('[source]\npath = "s.usda"\n[[targets]]\npath = "t.usda"\nmarkers = "m.json"\n', "markers 'm.json'"),
    ('[source\n', "cannot parse"),
    ('[source]\npath = "s.usda"\n[[targets]]\npath = "t.usda"\nshapes = "jawOpen"\n', "list of names"),
])
def test_a_bad_manifest_is_one_line_and_nothing_runs(cast, tmp_path, capsys, text, expect):
    folder, source, targets = cast
    shutil.copyfile(source, tmp_path / "s.usda")
    shutil.copyfile(targets[0], tmp_path / "t.usda")
    (tmp_path / "m.toml").write_text(text)
    rc, out, err = _batch([tmp_path / "m.toml", "-o", tmp_path / "out"], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("usdfacekey: error:") and expect in lines[0], err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_dask_without_a_scheduler_is_a_usage_error(cast, tmp_path, capsys):
    folder, source, targets = cast
    manifest = write_manifest(folder / "d.toml", source, [targets[0]])
    rc, out, err = _batch([manifest, "-o", tmp_path / "out", "--executor", "dask"], capsys)
    assert rc == 2 and "--scheduler" in err and not (tmp_path / "out").exists()


def test_an_interrupted_batch_keeps_what_finished(cast, tmp_path, capsys, monkeypatch):
    import usdfacekey.jobs.batch as batch
    folder, source, targets = cast
    manifest = write_manifest(folder / "interrupt.toml", source, [targets[0], targets[1], targets[2]],
                              defaults={"method": "transfer"})
    real = batch.run_target
    calls = []

    def interrupted_on_the_second(task):
        calls.append(task.spec.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(task)
    monkeypatch.setattr(batch, "run_target", interrupted_on_the_second)
    outdir = tmp_path / "out"
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)
    assert rc == 130 and "interrupted" in err and "Traceback" not in err
    report = _report(outdir)
    assert [t["status"] for t in report["targets"]] == ["ok", "not_run", "not_run"]
    check_written_layer(outdir / "char00.usda", targets[0])
    assert sorted(p.name for p in outdir.iterdir() if p.is_file()) == ["char00.usda", "report.json"]
    monkeypatch.setattr(batch, "run_target", real)
    rc, out, err = _batch([manifest, "-o", outdir, "-j", "1"], capsys)     # the rerun resumes
    assert rc == 0 and [t["status"] for t in _report(outdir)["targets"]] == ["skipped", "ok", "ok"]
