"""Scenarios that fork (``parallel.forked_pieces``), run by ``run_in_fresh_process`` in a new
interpreter: forking needs a process with no other thread alive, and an earlier test (a Dask
cluster's, a server's) may have left one in the test process, where the pieces would rightly
stay on threads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def run_in_fresh_process(module: str, scenario: str, *args: str, **env: str) -> None:
    """``module.scenario(*args)`` in a new interpreter with ``env`` added (tests/ on its path);
    fails with the scenario's output if it raised."""
    code = (f"import sys; sys.path[:0] = [{str(TESTS)!r}, {str(TESTS / Path(module).parent)!r}]; "
            f"import {Path(module).name} as m; m.{scenario}(*sys.argv[1:])")
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, **env))
    assert proc.returncode == 0, f"{scenario} failed:\n{proc.stdout}\n{proc.stderr}"
