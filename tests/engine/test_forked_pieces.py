"""``parallel.map_ahead`` inside ``forked_pieces``: the pieces run here and in a forked worker, with
the same results in the same order as on threads; a piece's error is raised here with its own
type; a worker that dies is made up for here; threads whenever forking is not safe or not wanted."""

from __future__ import annotations

import functools
import os
import sys
import threading

import numpy as np
import pytest
from forked_scenarios import run_in_fresh_process

from usdfacekey.engine import parallel

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked pieces are Linux-only")

PARENT = os.getpid()


def _piece(item):
    """The piece's own numbers, where it ran and with which share of the memory."""
    rows = np.random.default_rng(item).standard_normal((200, 3))
    return item, float(np.linalg.norm(rows @ rows.T)), os.getpid(), parallel.side_by_side(), parallel.thread_count()


def _run(items):
    return list(parallel.map_ahead(_piece, items, at_most=2))


def _fresh(scenario, *args, **env):
    run_in_fresh_process("engine/test_forked_pieces", scenario, *args,
                         **{"USDFACEKEY_THREADS": "2", "USDFACEKEY_PROCESSES": "1", **env})


def test_pieces_run_in_other_processes_with_the_same_results():
    _fresh("same_results")


def same_results():
    items = list(range(7))
    on_threads = _run(items)
    with parallel.forked_pieces():
        forked = _run(items)
    assert [r[:2] for r in forked] == [r[:2] for r in on_threads]          # same numbers, same order
    assert {r[2] for r in on_threads} == {PARENT}
    # Some pieces here, the others in one forked worker.
    assert PARENT in {r[2] for r in forked} and len({r[2] for r in forked}) == 2
    assert {r[3:] for r in forked} == {r[3:] for r in on_threads} == {(2, 1)}   # a share, one thread inside


def test_threads_when_processes_are_not_wanted(monkeypatch):
    _fresh("on_threads", USDFACEKEY_PROCESSES="0")
    _fresh("on_threads", USDFACEKEY_PROCESSES="")           # the default
    monkeypatch.setenv("USDFACEKEY_PROCESSES", "yes")
    with pytest.raises(ValueError, match="USDFACEKEY_PROCESSES must be 0 or 1"):
        parallel.processes_wanted()


def on_threads():
    with parallel.forked_pieces():
        assert {r[2] for r in _run(range(4))} == {PARENT}


def test_threads_while_another_thread_is_alive():
    _fresh("beside_a_thread")


def beside_a_thread():
    # Forking beside a running thread could copy a lock it holds into the child, locked for good.
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        with parallel.forked_pieces():
            assert {r[2] for r in _run(range(4))} == {PARENT}
    finally:
        stop.set()
        other.join()


class PieceError(ValueError):
    pass


def _failing(item, bad):
    if item == bad:
        raise PieceError(f"piece {item} failed in {'the parent' if os.getpid() == PARENT else 'a worker'}")
    return item


@pytest.mark.parametrize("bad", [0, 1, 3, 4])       # pieces of the worker (the first two) and of either
def test_a_failing_piece_raises_its_own_error_here(bad):
    _fresh("failing_piece", str(bad))


def failing_piece(bad):
    bad = int(bad)
    seen = []
    with parallel.forked_pieces(), pytest.raises(PieceError, match=f"piece {bad} failed in the parent"):
        for value in parallel.map_ahead(functools.partial(_failing, bad=bad), range(6), at_most=2):
            seen.append(value)
    assert seen == list(range(bad))


def _dies_in_a_worker(item):
    if item == 3 and os.getpid() != PARENT:
        os._exit(9)                     # as if killed (e.g. for memory)
    return item * item


def test_a_dead_worker_is_made_up_for_here():
    _fresh("dead_worker")


def dead_worker():
    with parallel.forked_pieces():
        assert list(parallel.map_ahead(_dies_in_a_worker, range(6), at_most=2)) == [0, 1, 4, 9, 16, 25]


def test_no_fork_possible_runs_every_piece_here():
    _fresh("fork_refused")


def fork_refused():
    from concurrent.futures import ProcessPoolExecutor

    def refuse(self, *args, **kwargs):
        raise OSError(11, "Resource temporarily unavailable")     # fork's EAGAIN (a process limit)
    ProcessPoolExecutor.submit = refuse
    with parallel.forked_pieces():
        results = _run(range(5))
    assert [r[0] for r in results] == list(range(5)) and {r[2] for r in results} == {PARENT}
