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


ENTRIES = {"main": ("-m", "usdfacekey.cli.main"), "package": ("-m", "usdfacekey.cli")}


def _before_our_code(rc, err) -> bool:
    """The signal came before usdfacekey's first line ran: Python was starting (site.py, the
    editable install's finder) or runpy was still locating the module. Nothing of ours can act
    then, and nothing has been read or written."""
    if rc == -signal.SIGINT and not err:      # before Python installed its own SIGINT handler
        return True
    if "init_import_site" in err:
        return True
    return "Traceback" in err and str(REPO / "usdfacekey") not in err


@pytest.mark.parametrize("entry", sorted(ENTRIES))
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_at_any_moment_exit_130_without_a_traceback(tmp_path, sig, entry):
    """Both ``python -m`` entries, signals from the first milliseconds (the imports) to the write:
    exit 130 with the interrupt line, or 0 if the run had finished; never a traceback, never
    killed by the signal (exit -2/-15)."""
    make_corpus.write_valid_pair(tmp_path)
    rng = random.Random(int(sig) * 7 + len(entry))
    cmd = [sys.executable, *ENTRIES[entry], "generate", "src.usda", "tgt.usda", "-o", "out.usda"]
    for k in range(6):
        out = tmp_path / "out.usda"
        if out.exists():
            out.unlink()
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.03, 0.5) if k % 2 == 0 else rng.uniform(0.5, 2.5))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if _before_our_code(proc.returncode, err):
            continue
        assert "Traceback" not in err and "Exception ignored" not in err, err
        assert proc.returncode in (0, 130), (proc.returncode, err)
        if out.exists():                 # the output appeared: never "nothing was written"
            assert "nothing was written" not in err, err
            assert "usdfacekey" in out.read_text()
        if proc.returncode == 130:
            assert "interrupted" in err
        assert _temps(tmp_path) == [], _temps(tmp_path)


def _python_in(folder, *args):
    """``python ARGS`` run in ``folder``, with the modules written there importable."""
    env = _env()
    env["PYTHONPATH"] = str(folder) + os.pathsep + env["PYTHONPATH"]
    return subprocess.run([sys.executable, *args], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=120)


def test_interrupt_inside_code_run_from_a_string_still_exits_130(tmp_path):
    """Under ``python -m``, a KeyboardInterrupt that surfaces inside ``exec``-of-text code (what
    dataclasses and namedtuple run while a module imports) made CPython kill the process with
    SIGINT at exit (-2) after the clean message, whatever exit code was given."""
    make_corpus.write_valid_pair(tmp_path)
    (tmp_path / "interrupted_in_exec.py").write_text(
        "import usdfacekey.cli.main as m\n"
        "def interrupted(argv=None):\n"
        "    exec('raise KeyboardInterrupt', {})\n"
        "m._main = interrupted\n"
        "m.console()\n")
    proc = _python_in(tmp_path, "-m", "interrupted_in_exec")
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert "interrupted; nothing was written" in proc.stderr and "Traceback" not in proc.stderr


def test_a_signal_inside_the_heavy_imports_waits_for_them(tmp_path):
    """The subcommand's PRELOAD (numpy, scipy, the jobs) is imported with interrupts held: a SIGINT
    that lands inside it (where numpy's loader turned it into an ImportError, exit 3) lets the
    import finish and is then a clean interrupt."""
    make_corpus.write_valid_pair(tmp_path)
    (tmp_path / "slow_preload.py").write_text(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(0.05)\n"
        "open('imported', 'w').write('whole')\n")
    code = ("import sys\n"
            "import usdfacekey.cli.cat as cat\n"
            "cat.PRELOAD = ('slow_preload',)\n"
            "from usdfacekey.cli.main import console\n"
            "sys.argv = ['usdfacekey', 'cat', 'tgt.usda']\n"
            "console()\n")
    proc = _python_in(tmp_path, "-c", code)
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert "interrupted" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "imported").read_text() == "whole"
    assert proc.stdout == ""            # cat never ran


def test_the_console_module_holds_interrupts_until_console_runs(tmp_path):
    """``usdfacekey.cli.entry`` (the console script) holds SIGINT from its first line: a SIGINT
    sent before ``console()`` runs is delivered by it as a clean interrupt."""
    code = ("import os, signal\n"
            "from usdfacekey.cli.entry import console\n"
            "os.kill(os.getpid(), signal.SIGINT)\n"     # held: nothing happens yet
            "import sys; sys.argv = ['usdfacekey', '--help']\n"
            "console()\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert "interrupted" in proc.stderr and "Traceback" not in proc.stderr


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
