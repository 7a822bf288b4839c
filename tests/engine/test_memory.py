"""engine/memory.py: the huge-page switch comes back as it was, whoever nests it."""

from __future__ import annotations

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
