"""The command runs numpy's BLAS on one thread (``cli.blas``): the engine's own threads use the
cores. The variable is set before numpy is loaded (OpenBLAS reads it then), and a user's setting
is kept."""

import os
import subprocess
import sys

import pytest

# Records OPENBLAS_NUM_THREADS as it is when numpy is first imported, then runs the command.
_PROBE = """
import os, runpy, sys
seen = []
class Probe:
    def find_spec(self, name, path=None, target=None):
        if name == "numpy" and not seen:
            seen.append(os.environ.get("OPENBLAS_NUM_THREADS", "unset"))
        return None
sys.meta_path.insert(0, Probe())
sys.argv = ["usdfacekey", "check", "no-such-file.usda"]   # loads the jobs, numpy with them
try:
    if sys.argv_entry == "console":
        from usdfacekey.cli.entry import console
        console()
    else:
        runpy.run_module("usdfacekey.cli.main", run_name="__main__")
except SystemExit:
    pass
print("numpy" in sys.modules, seen[0])
"""


@pytest.mark.parametrize("entry", ["console", "module"])
@pytest.mark.parametrize("user", [None, "2"])
def test_the_command_sets_one_blas_thread_before_numpy_loads(entry, user):
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user is not None:
        env["OPENBLAS_NUM_THREADS"] = user
    code = _PROBE.replace("sys.argv_entry", repr(entry))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == f"True {user or '1'}"      # numpy loaded, after the setting
