"""Killed, interrupted and starved runs (issue 16): kill -9 during writes leaves the previous
output intact and no temp survives the next run; a signal right after the rename is not
reported as "nothing was written"; SIGINT at any moment prints no traceback and no
"Exception ignored"; a full disk says "no space left on device" and leaves no orphan cache."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.cli.main import main  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def _cmd(folder, *extra):
    return [sys.executable, "-m", "usdfacekey.cli.main", "generate", "src.usda", "tgt.usda", "-o", "out.usda", *extra]


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _temps(folder):
    return [f for f in os.listdir(folder) if f.startswith(".out.usda")]


def test_kill_9_loop_keeps_the_previous_output_and_the_next_run_cleans(tmp_path):
    src, tgt = make_corpus.base_pair(tmp_path)
    first = subprocess.run(_cmd(tmp_path), cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    previous = (tmp_path / "out.usda").read_bytes()
    rng = random.Random(16)
    for _ in range(8):
        proc = subprocess.Popen(_cmd(tmp_path), cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.3, 3.0))
        proc.kill()
        proc.wait()
        assert (tmp_path / "out.usda").read_bytes() == previous      # intact (or the same bytes again)
    # Plant what a kill during the write leaves (our temp and USD's inner temp, dead writer).
    for name in (".out.usda.tmp999999999-0badf00d.usda", ".out.usda.tmp999999999-0badf00d.Xy12Zq"):
        (tmp_path / name).write_text("partial")
    again = subprocess.run(_cmd(tmp_path), cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "out.usda").read_bytes() == previous
    assert _temps(tmp_path) == []


def test_interrupt_right_after_the_rename_says_it_was_written(tmp_path, capfd, monkeypatch):
    make_corpus.write_valid_pair(tmp_path)
    from usdfacekey import files
    real = files.fsync_path

    def interrupt_after_rename(path, directory=False):   # the folder's fsync comes after the rename
        real(path, directory)
        if directory:
            raise KeyboardInterrupt

    monkeypatch.setattr(files, "fsync_path", interrupt_after_rename)
    old = os.getcwd()
    os.chdir(tmp_path)
    try:
        rc = main(["generate", "src.usda", "tgt.usda", "-o", "out.usda"])
    finally:
        os.chdir(old)
    monkeypatch.undo()
    err = capfd.readouterr().err
    assert rc == 130 and "nothing was written" not in err and "written completely" in err
    assert "usdfacekey" in (tmp_path / "out.usda").read_text()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_at_any_moment_print_no_traceback(tmp_path, sig):
    make_corpus.write_valid_pair(tmp_path)
    rng = random.Random(int(sig))
    for k in range(6):
        out = tmp_path / "out.usda"
        if out.exists():
            out.unlink()
        proc = subprocess.Popen(_cmd(tmp_path), cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.15, 2.5))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if "init_import_site" in err:    # Python itself was still starting (site.py): not our code yet
            continue
        assert "Traceback" not in err and "Exception ignored" not in err, err
        if out.exists():                 # the output appeared: never "nothing was written"
            assert "nothing was written" not in err, err
            assert "usdfacekey" in out.read_text()
        if proc.returncode == 130:
            assert "interrupted" in err
        assert _temps(tmp_path) == [], _temps(tmp_path)


def test_disk_full_is_reported_and_leaves_no_orphan_cache(tmp_path, capfd, monkeypatch):
    """The USD exporter failing on a full disk: 'no space left on device', no output, no new sidecar."""
    folder = tmp_path
    src, tgt, markers = make_corpus.write_topology_pair(folder)
    from pxr import Tf

    from usdfacekey.usdio import write

    def full_disk(layer, tmp):
        Tf.RaiseRuntimeError("Corrupt asset <>: exception thrown unpacking a value")

    class Full:
        f_bavail, f_frsize = 0, 4096

    monkeypatch.setattr(write, "_export", full_disk)
    monkeypatch.setattr(write.os, "statvfs", lambda p: Full())
    old = os.getcwd()
    os.chdir(folder)
    try:
        rc = main(["generate", "src.usda", "tgt.usda", "-o", "out.usda", "--markers", "m.json"])
    finally:
        os.chdir(old)
    monkeypatch.undo()
    err = capfd.readouterr().err
    assert rc == 2 and "no space left on device" in err and "Corrupt asset" not in err, err
    assert not (folder / "out.usda").exists()
    assert not (folder / "out.facekey-corr.npz").exists()      # no orphan sidecar
    assert not [f for f in os.listdir(folder) if f.startswith(".")]
