"""Bad input never crashes and nothing is lost (issue 6).

Every case of ``make_corpus.build_corpus`` is run through the command line
(most in-process through ``usdfacekey.cli.main.main``, a few as a subprocess):
the exit code is non-zero, stderr holds exactly one clear error line and no
traceback or raw USD diagnostics, no output file (nor a temporary file) is
left, a file already at the output path is unchanged, and every input file
is byte-identical. Then: the valid pair works (reruns replace usdfacekey's
own layer, --force), handled problems are warnings counted in the summary,
``check`` exit codes, and interrupts (SIGINT in a subprocess, an interrupt
and an exception in the middle) leave no partial file and the previous
output intact.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.cli import main as cli  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
_ROOT = tempfile.mkdtemp(prefix="usdfacekey-corpus-")
atexit.register(shutil.rmtree, _ROOT, True)
CASES = {c.name: c for c in make_corpus.build_corpus(_ROOT)}
BASE = make_corpus.describe(os.path.join(_ROOT, "_base", "src.usda"),
                           os.path.join(_ROOT, "_base", "tgt.usda"))
SUBPROCESS = {"truncated_usdc", "nan_points", "output_handmade_exists", "no_common_names",
              "point_indices_negative"}
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def _digest(path):
    if os.path.islink(path):
        return "link:" + os.readlink(path)
    if os.path.isdir(path):
        return "dir"
    if not stat.S_ISREG(os.stat(path).st_mode):       # a FIFO: never opened (it would block)
        return "special"
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _snapshot(folder):
    out = {}
    for dirpath, dirnames, names in os.walk(folder):
        for n in names + [d for d in dirnames if os.path.islink(os.path.join(dirpath, d))]:
            full = os.path.join(dirpath, n)
            out[os.path.relpath(full, folder)] = _digest(full)
    return out


def _run_inprocess_out(args, cwd, capfd):
    old = os.getcwd()
    os.chdir(cwd)
    try:
        rc = cli.main(list(args))
    finally:
        os.chdir(old)
    captured = capfd.readouterr()
    return rc, captured.err, captured.out


def _run_inprocess(args, cwd, capfd):
    rc, err, _ = _run_inprocess_out(args, cwd, capfd)
    return rc, err


def _check_recovery(case, folder, before, rc, err, out_text):
    """A recovery case: exit 0, no traceback, a complete output, inputs intact, stale temps gone."""
    name = case.name
    assert rc == 0, f"{name}: exit {rc}, stderr:\n{err[-3000:]}"
    assert "Traceback" not in err and "internal error" not in err
    assert case.stderr_has.lower() in err.lower(), f"{name}: stderr lacks {case.stderr_has!r}:\n{err}"
    assert case.stdout_has in out_text, f"{name}: stdout lacks {case.stdout_has!r}:\n{out_text}"
    if case.max_stderr:
        assert len(err.encode()) <= case.max_stderr, f"{name}: {len(err)} bytes on stderr"
    if case.output and case.output.endswith((".usda", ".usdc", ".usd")):
        from pxr import Sdf
        layer = Sdf.Layer.OpenAsAnonymous(os.path.join(folder, case.output))
        assert layer is not None and "usdfacekey" in dict(layer.customLayerData)
    elif case.output and case.output.endswith(".html"):
        from usdfacekey.cli.view import PAGE_MARKER
        assert PAGE_MARKER in Path(folder, case.output).read_bytes()
    elif case.output and case.output.endswith(".png"):
        from usdfacekey.review.pictures import PNG_MARKER
        data = Path(folder, case.output).read_bytes()
        assert data.startswith(b"\x89PNG") and PNG_MARKER in data
    elif case.output:
        json.loads(Path(folder, case.output).read_text())
    for gone in case.gone:
        assert not os.path.lexists(os.path.join(folder, gone)), f"{name}: {gone} survived"
    after = _snapshot(folder)
    keep = set(case.changes) | set(case.gone) | ({case.output} if case.output else set())
    changed = sorted(k for k in (set(before) | set(after)) - keep if before.get(k) != after.get(k))
    assert not changed, f"{name}: inputs changed: {changed}"
    out_dir = os.path.dirname(os.path.join(folder, case.output or "x"))
    stray = [f for f in os.listdir(out_dir) if f.startswith(".") and ".tmp" in f and not os.path.islink(
        os.path.join(out_dir, f)) and f not in case.gone]
    assert not stray, f"{name}: temporary files left: {stray}"


def _check_failed_target(case, folder, before, rc, err, out_text):
    """A batch whose target is refused: exit 1, the batch goes on, the refusal is that target's
    error in the summary and the report, its file and every input untouched."""
    name = case.name
    assert rc == cli.EXIT_DIFFERENT, f"{name}: exit {rc}, stderr:\n{err[-3000:]}"
    assert "Traceback" not in err and "internal error" not in err
    assert case.expect.lower() in (out_text + err).lower(), f"{name}: no {case.expect!r} in:\n{out_text}\n{err}"
    report = json.loads(Path(folder, "outd", "report.json").read_text())
    failed = [r for r in report["targets"] if r["status"] == "failed"]
    assert len(failed) == 1 and case.expect.lower() in failed[0]["error"].lower(), report["targets"]
    assert failed[0]["output"] == os.path.basename(case.output)
    after = _snapshot(folder)
    changed = sorted(k for k in (set(before) | set(after)) - set(case.changes) if before.get(k) != after.get(k))
    assert not changed, f"{name}: files changed: {changed}"


def _run_subprocess(args, cwd, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "usdfacekey.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120, **kw)


def _error_lines(stderr):
    return [ln for ln in stderr.splitlines() if "error:" in ln.lower()]


def _run_api(case, folder, capfd):
    """An API misuse case: it must raise UsdFaceKeyError (the API's exit 2)."""
    from usdfacekey.errors import UsdFaceKeyError
    try:
        make_corpus.API_CASES[case.api](folder)
    except UsdFaceKeyError as e:
        capfd.readouterr()
        return cli.EXIT_BAD_INPUT, f"usdfacekey: error: {e}\n", ""
    return 0, capfd.readouterr().err, ""


@pytest.mark.parametrize("name", sorted(CASES))
def test_corpus_case(name, capfd):
    case = CASES[name]
    if case.skip_if_root and IS_ROOT:
        pytest.skip("running as root: permissions do not stop root from writing")
    folder = os.path.join(_ROOT, name)
    before = _snapshot(folder)
    out_text = ""
    if case.api:
        rc, err, out_text = _run_api(case, folder, capfd)
    elif name in SUBPROCESS:
        proc = _run_subprocess(case.args, folder)
        rc, err, out_text = proc.returncode, proc.stderr, proc.stdout
    else:
        rc, err, out_text = _run_inprocess_out(case.args, folder, capfd)
    if case.exit == 0:
        _check_recovery(case, folder, before, rc, err, out_text)
        return
    if case.exit == 1:
        _check_failed_target(case, folder, before, rc, err, out_text)
        return
    assert rc == cli.EXIT_BAD_INPUT, f"{name}: exit {rc}, stderr:\n{err}"
    assert "Traceback" not in err
    errors = _error_lines(err)
    assert len(errors) == 1, f"{name}: expected one error line, got:\n{err}"
    assert case.expect.lower() in errors[0].lower(), f"{name}: {errors[0]!r} lacks {case.expect!r}"
    for ln in err.splitlines():   # no raw USD diagnostics leak through
        assert not ln.lstrip().startswith(("Error in", "Warning: in", "Coding Error", "Runtime Error"))
    after = _snapshot(folder)
    if case.output:
        out = os.path.join(folder, case.output)
        if case.preexisting:
            assert after.get(case.output, "dir") == before.get(case.output, "dir")
        else:
            assert not os.path.lexists(out), f"{name}: output {out} was written"
        out_dir = os.path.dirname(out)
        if os.path.isdir(out_dir):
            stray = [f for f in os.listdir(out_dir) if f.startswith("." + os.path.basename(out))]
            assert not stray, f"{name}: temporary files left: {stray}"
    assert after == before, f"{name}: files changed: " + ", ".join(
        sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k)))


def test_corpus_is_large_enough():
    assert len(CASES) >= 100       # 60 of issue 6, 40+ of issue 16
    assert sum(c.exit == 0 for c in CASES.values()) >= 10 and sum(bool(c.api) for c in CASES.values()) >= 4


# --------------------------------------------------------------------------- the valid pair


@pytest.fixture()
def pair(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    return tmp_path, src, tgt


def _generate(folder, capfd, *extra, out="out.usda"):
    return _run_inprocess(["generate", "src.usda", "tgt.usda", "-o", out, *extra], folder, capfd)


def test_valid_pair_generates_and_reruns(pair, capfd):
    folder, src, tgt = pair
    before = _snapshot(folder)
    rc, err = _generate(folder, capfd, "--json")
    assert rc == 0, err
    out = folder / "out.usda"
    first = out.read_bytes()
    rc, err = _generate(folder, capfd)        # our own layer: replaced without --force
    assert rc == 0, err
    assert out.read_bytes() == first          # deterministic
    snap = _snapshot(folder)
    snap.pop("out.usda")
    assert snap == before                     # inputs untouched
    from pxr import Usd, UsdSkel
    stage = Usd.Stage.Open(str(out))
    shapes = [UsdSkel.BlendShape(p) for p in stage.Traverse() if p.IsA(UsdSkel.BlendShape)]
    assert len(shapes) == len(make_corpus.SOURCE_SHAPES)
    for bs in shapes:
        assert np.all(np.isfinite(np.array(bs.GetOffsetsAttr().Get())))


def test_bad_thread_setting_is_a_usage_error(pair, capfd, monkeypatch):
    folder, src, tgt = pair
    before = _snapshot(folder)
    monkeypatch.setenv("USDFACEKEY_THREADS", "lots")
    rc, err = _generate(folder, capfd)
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == ["usdfacekey: error: USDFACEKEY_THREADS must be a whole number of at least 1, got 'lots'"]
    assert _snapshot(folder) == before                    # nothing read further, nothing written
    monkeypatch.setenv("USDFACEKEY_THREADS", "1")
    rc, err = _generate(folder, capfd)
    assert rc == 0, err


def test_summary_reports_guards_and_warnings(pair, capfd):
    folder, src, tgt = pair
    # Two zero-area faces on the target: handled (left out of the energy), a warning, not an error.
    from pxr import Usd, Vt
    stage = Usd.Stage.Open(tgt)
    mesh = stage.GetPrimAtPath("/Target/Geom/Face")
    p = np.array(mesh.GetAttribute("points").Get())
    p[make_corpus.GRID * 4 + 4] = p[make_corpus.GRID * 4 + 3]      # squash the middle quads
    p[make_corpus.GRID * 5 + 4] = p[make_corpus.GRID * 5 + 3]
    mesh.GetAttribute("points").Set(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
    stage.GetRootLayer().Save()
    del stage
    capfd.readouterr()
    old = os.getcwd()
    os.chdir(folder)
    try:
        rc = cli.main(["generate", "src.usda", "tgt.usda", "-o", "out.usda", "--json"])
    finally:
        os.chdir(old)
    io = capfd.readouterr()
    assert rc == 0, io.err
    summary = json.loads(io.out)
    assert summary["check"]["warnings"] >= 1
    assert "mesh.zero_area_faces" in summary["check"]["warning_codes"] or \
        "mesh.repeated_vertex_faces" in summary["check"]["warning_codes"]
    assert "warning:" in io.err
    assert set(summary["guards"]) >= {"degenerate_source_triangles", "degenerate_target_triangles",
                                      "invalid_mappings", "non_finite_shapes"}
    assert summary["guards"]["degenerate_target_triangles"] >= 1


def test_force_replaces_handmade_and_follows_symlink(pair, capfd):
    folder, src, tgt = pair
    make_corpus._make_handmade(str(folder / "hand.usda"))
    rc, err = _generate(folder, capfd, out="hand.usda")
    assert rc == 2 and "--force" in err
    rc, err = _generate(folder, capfd, "--force", out="hand.usda")
    assert rc == 0, err
    make_corpus._make_handmade(str(folder / "real.usda"))
    os.symlink("real.usda", folder / "link.usda")
    rc, err = _generate(folder, capfd, "--force", out="link.usda")
    assert rc == 0, err
    assert os.path.islink(folder / "link.usda")
    assert "usdfacekey" in (folder / "real.usda").read_text()


def test_no_payloads_option(pair, capfd):
    folder, src, tgt = pair
    rc, err = _generate(folder, capfd, "--no-payloads")
    assert rc == 0, err


# --------------------------------------------------------------------------- check


def test_check_exit_codes(pair, capfd):
    folder, src, tgt = pair
    rc, _ = _run_inprocess(["check", "src.usda", "tgt.usda"], folder, capfd)
    assert rc == 0
    rc, _ = _run_inprocess(["check", "tgt.usda"], folder, capfd)
    assert rc == 0
    case = os.path.join(_ROOT, "point_indices_negative")
    old = os.getcwd()
    os.chdir(case)
    try:
        capfd.readouterr()
        rc = cli.main(["check", "src.usda", "tgt.usda", "--json"])
        report = json.loads(capfd.readouterr().out)
    finally:
        os.chdir(old)
    assert rc == 1 and not report["ok"]
    codes = {f["code"] for f in report["findings"]}
    assert "offsets.point_indices_range" in codes
    finding = next(f for f in report["findings"] if f["code"] == "offsets.point_indices_range")
    assert finding["prim"].endswith("/" + BASE.generated[1]) and finding["location"]["items"] == [-1]
    rc, _ = _run_inprocess(["check", os.path.join(_ROOT, "garbage_usdc", "tgt.usdc")], folder, capfd)
    assert rc == 2
    rc, err = _run_inprocess(["check", os.path.join(_ROOT, "names_targets_length", "src.usda")],
                             folder, capfd)
    assert rc == 1


def test_check_collects_several_problems(tmp_path):
    from usdfacekey.usdio.validate import check_asset
    folder = os.path.join(_ROOT, "face_in_two_regions")
    report = check_asset(os.path.join(folder, "tgt.usda"))
    found = [f for f in report if f.code == "regions.face_in_two_regions"]
    assert found and found[0].location["count"] == 3
    assert report.exit_code == 1
    assert json.loads(report.to_json())["counts"]["error"] >= 1
    assert "face" in report.format()


def test_missing_meters_per_unit_is_a_warning(tmp_path):
    from usdfacekey.usdio.validate import check_asset
    src, _ = make_corpus.write_valid_pair(tmp_path)
    text = Path(src).read_text().replace("metersPerUnit = 0.01\n", "")
    Path(src).write_text(text)
    report = check_asset(src)
    (w,) = [f for f in report if f.code == "units.missing_meters_per_unit"]
    assert w.severity == "warning" and "0.01" in w.message and report.exit_code == 0


# --------------------------------------------------------------------------- interrupts


def _previous_output(folder, capfd):
    rc, err = _generate(folder, capfd)
    assert rc == 0, err
    return (folder / "out.usda").read_bytes()


def test_interrupt_while_writing_keeps_previous_output(pair, capfd, monkeypatch):
    folder, src, tgt = pair
    previous = _previous_output(folder, capfd)
    from usdfacekey.usdio import write

    def interrupted(a, b):
        raise KeyboardInterrupt

    monkeypatch.setattr(write.os, "replace", interrupted)
    rc, err = _generate(folder, capfd)
    monkeypatch.undo()
    assert rc == 130 and "interrupted" in err and "Traceback" not in err
    assert (folder / "out.usda").read_bytes() == previous
    assert not [f for f in os.listdir(folder) if f.startswith(".out.usda")]


def test_exception_midway_keeps_previous_output(pair, capfd, monkeypatch):
    folder, src, tgt = pair
    previous = _previous_output(folder, capfd)
    import usdfacekey.jobs.generate as job

    def broken(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(job, "generate_shapes", broken)
    rc, err = _generate(folder, capfd)
    monkeypatch.undo()
    assert rc == cli.EXIT_INTERNAL and "solver exploded" in err and "Traceback" not in err
    assert (folder / "out.usda").read_bytes() == previous
    assert not [f for f in os.listdir(folder) if f.startswith(".out.usda")]


def test_writer_refuses_non_finite_offsets(pair):
    folder, src, tgt = pair
    from usdfacekey.errors import UsdFaceKeyError
    from usdfacekey.usdio.read import read_character
    from usdfacekey.usdio.write import GeneratedShape, author_layer
    target = read_character(tgt)
    bad = np.zeros_like(target.points)
    bad[3, 1] = np.nan
    with pytest.raises(UsdFaceKeyError, match="bad offsets"):
        author_layer(target, [GeneratedShape("blink", bad)], str(folder / "o.usda"))
    ib = [("half", 0.5, np.full_like(target.points, np.inf))]
    with pytest.raises(UsdFaceKeyError, match="inbetween"):
        author_layer(target, [GeneratedShape("blink", np.zeros_like(target.points), ib)],
                     str(folder / "o.usda"))


def test_sigint_during_generate_leaves_no_partial_file(tmp_path, capfd):
    """Kill a real (several-second) generate with SIGINT once it is generating."""
    from shared_data import data_path
    source = data_path("makehuman_head.usdc")
    target = data_path("makehuman_stylized_train.usdc")
    make_corpus.write_valid_pair(tmp_path)
    previous = _previous_output(tmp_path, capfd)     # a layer usdfacekey wrote: may be replaced
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "usdfacekey.cli.main", "generate", str(source),
                             str(target), "-o", "out.usda"], cwd=tmp_path, env=env,
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    seen = []
    deadline = time.time() + 60
    for line in proc.stderr:
        seen.append(line)
        if "generating" in line or time.time() > deadline:
            break
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)[1], None
    err = "".join(seen) + (rest or "")
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert (tmp_path / "out.usda").read_bytes() == previous
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".out.usda")]


def test_payloads_followed_unless_no_payloads(tmp_path, capfd):
    """The target's face is in a payload: followed by default, not with --no-payloads."""
    src, tgt = make_corpus.base_pair(tmp_path)
    info = make_corpus.describe(src, tgt)
    root = info.tgt_mesh.split("/")[1]
    (tmp_path / "shell.usda").write_text(
        f'#usda 1.0\n(\n    defaultPrim = "{root}"\n    metersPerUnit = 0.1\n    upAxis = "Y"\n)\n'
        f'def SkelRoot "{root}" (\n    prepend payload = @./tgt.usda@</{root}>\n)\n{{\n}}\n')
    before = _snapshot(tmp_path)
    # The payload's layer is protected even when it is not loaded.
    from pxr import Usd

    from usdfacekey.errors import UsdFaceKeyError
    from usdfacekey.usdio.safety import guard_output
    unloaded = Usd.Stage.Open(str(tmp_path / "shell.usda"), Usd.Stage.LoadNone)
    with pytest.raises(UsdFaceKeyError, match="one of the inputs"):
        guard_output(str(tmp_path / "tgt.usda"), [], [unloaded])
    rc, err = _run_inprocess(["generate", "src.usda", "shell.usda", "-o", "out.usda",
                              "--no-payloads"], tmp_path, capfd)
    assert rc == 2 and "no Mesh" in err and not (tmp_path / "out.usda").exists()
    assert _snapshot(tmp_path) == before
    rc, err = _run_inprocess(["generate", "src.usda", "shell.usda", "-o", "out.usda"],
                             tmp_path, capfd)
    assert rc == 0, err


def test_batched_engine_runs_agree_with_one_batch(tmp_path, monkeypatch):
    """Memory batching (jobs.generate.BATCH_MEMORY_BYTES) does not change the results."""
    import usdfacekey.jobs.generate as pl
    src, tgt = make_corpus.base_pair(tmp_path)
    one = pl.run(src, tgt, str(tmp_path / "o.usda"))
    info = make_corpus.describe(src, tgt)
    per = info.faces * 2 * pl.BYTES_PER_EXPRESSION_TRIANGLE
    monkeypatch.setattr(pl, "BATCH_MEMORY_BYTES", per * (len(info.training) + 3))
    messages = []
    many = pl.run(src, tgt, str(tmp_path / "o.usda"), progress=messages.append)
    assert sum("batch" in m for m in messages) >= 3
    assert one.summary["generated"] == many.summary["generated"]
    assert one.summary["guards"] == many.summary["guards"]
    from pxr import Sdf
    a, b = one.layer, many.layer
    for name in one.summary["generated"]:
        path = Sdf.Path(info.tgt_mesh).AppendChild(name).AppendProperty("offsets")
        x = np.array(a.GetAttributeAtPath(path).default)
        y = np.array(b.GetAttributeAtPath(path).default)
        assert x.shape == y.shape and np.allclose(x, y, rtol=1e-5, atol=1e-6 * np.abs(x).max())
