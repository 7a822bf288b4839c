"""engine/memory.py: the huge-page switch comes back as it was, whoever nests it."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from usdfacekey.engine import memory
from usdfacekey.engine.memory import release_freed_memory, small_pages

switch = memory._hugepage_switch()
needs_switch = pytest.mark.skipif(switch is None, reason="this numpy has no _set_madvise_hugepage")


def hint() -> bool:
    """numpy's current huge-page hint (read by setting it back to what it was)."""
    before = switch(True)
    switch(before)
    return bool(before)


@pytest.fixture(autouse=True)
def hint_on(monkeypatch):
    """Each test starts with the hint on and no NUMPY_MADVISE_HUGEPAGE, and leaves it as found."""
    if switch is None:
        yield
        return
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    found = switch(True)
    yield
    switch(found)


@needs_switch
def test_off_within_and_restored_after_even_on_error():
    with small_pages():
        assert not hint()
    assert hint()
    with pytest.raises(RuntimeError):
        with small_pages():
            raise RuntimeError("inside")
    assert hint()


@needs_switch
def test_an_off_hint_stays_off():
    switch(False)
    with small_pages():
        assert not hint()
    assert not hint()


@needs_switch
def test_decorated_function_runs_without_the_hint():
    @small_pages()
    def inside():
        return hint()
    assert inside() is False and inside() is False
    assert hint()


@needs_switch
def test_overlapping_threads_restore_when_the_last_leaves():
    # Thread a enters first and leaves first: the hint must stay off for b until b leaves.
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def a():
        with small_pages():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def b():
        a_in.wait(5)
        with small_pages():
            b_in.set()
            a_out.wait(5)
            seen["b after a left"] = hint()

    threads = [threading.Thread(target=a), threading.Thread(target=b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen == {"b after a left": False}
    assert hint()


@needs_switch
def test_the_users_numpy_setting_is_left_alone(monkeypatch):
    monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
    with small_pages():
        assert hint()


def test_release_freed_memory_never_fails():
    assert release_freed_memory() in (True, False)


# ``keep_freed_memory`` changes this process's allocator for good: each case runs in a fresh interpreter.
_FAULTS = """
import resource, sys
import numpy as np
from usdfacekey.engine import memory
kept = memory.keep_freed_memory()

def faults_of_a_new_array():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    array = np.ones(8 << 20)            # 64 MB: glibc maps it on its own by default
    after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    del array
    return after - before

first, again = faults_of_a_new_array(), faults_of_a_new_array()
print(kept, memory.release_freed_memory(), first, again)
"""


def _faults(env_extra: dict) -> tuple:
    env = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES" and not k.startswith("MALLOC_")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True, text=True, check=True)
    kept, released, first, again = out.stdout.split()
    return kept == "True", released == "True", int(first), int(again)


glibc_only = pytest.mark.skipif(memory._malloc_trim() is None, reason="glibc's allocator only (Linux)")


@glibc_only
def test_a_kept_heap_serves_the_next_array_from_freed_pages():
    kept, released, first, again = _faults({})
    assert kept and not released           # between phases the pages stay for the next arrays
    assert first > 0 and again < 0.1 * first, (first, again)


@glibc_only
@pytest.mark.parametrize("setting", [{"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}, {"MALLOC_ARENA_MAX": "2"}])
def test_an_allocator_the_user_set_is_left_alone(setting):
    kept, released, first, again = _faults(setting)
    assert not kept and released           # trimmed as before
    assert again > 0.5 * first, (first, again)   # the next big array is mapped and faulted in again


def test_the_console_script_keeps_its_heap_and_a_library_caller_does_not():
    script = ("import sys; from usdfacekey.engine import memory; import usdfacekey.cli.main as cli\n"
              "cli.main(['plugin-path']); print('kept', memory._heap_kept)\n"
              "sys.argv = ['usdfacekey', 'plugin-path']\n"
              "try:\n    cli.console()\nexcept SystemExit:\n    pass\n"
              "print('kept', memory._heap_kept)\n")
    env = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES" and not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    kept = [line.split()[1] for line in out.stdout.splitlines() if line.startswith("kept ")]
    # ``main`` (the Python API's way in) leaves the allocator as it is; the console script keeps its heap.
    assert kept == ["False", str(memory._malloc_trim() is not None)]
