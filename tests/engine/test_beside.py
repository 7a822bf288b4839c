"""``parallel.Beside``: pieces made in order on a background thread while the caller works; each
piece is made once, by that thread or by the caller (``take`` gives None); at most ``at_most``
results wait; a piece that fails there is left to the caller; ``stop`` starts no more."""

from __future__ import annotations

import threading
import time

import pytest

from usdfacekey.engine import parallel


def _wait_until(condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the background thread did not get there"
        time.sleep(0.005)


class _Recorder:
    """A piece function that records who made which item and can be held at a gate."""

    def __init__(self, fail=()):
        self.made, self.fail, self.gate = [], set(fail), threading.Event()
        self.gate.set()
        self._lock = threading.Lock()

    def __call__(self, item):
        self.gate.wait(30)
        with self._lock:
            self.made.append((item, threading.current_thread().name, parallel.side_by_side(),
                              parallel.thread_count()))
        if item in self.fail:
            raise RuntimeError(f"piece {item} failed")
        return item * 10


def _take_all(beside, function, items):
    """What a caller does: every result, made beside or here."""
    out = []
    for position, item in enumerate(items):
        made = beside.take(position)
        out.append(function(item) if made is None else made)
    return out


def test_every_piece_is_made_once_and_waiting_results_are_bounded():
    record, items = _Recorder(), list(range(7))
    beside = parallel.Beside(record, items, at_most=3)
    _wait_until(lambda: len(record.made) == 3)
    time.sleep(0.05)                 # room for a fourth, which must not start: three wait untaken
    assert [m[0] for m in record.made] == [0, 1, 2]
    assert all(name == "usdfacekey-beside" for _, name, _, _ in record.made)
    # Made beside: single-threaded inside, as one of two pieces side by side.
    assert {(share, threads) for _, _, share, threads in record.made} == {(2, 1)}
    assert _take_all(beside, record, items) == [10 * i for i in items]
    assert sorted(m[0] for m in record.made) == items            # once each, whoever made it
    beside.stop()


def test_a_piece_taken_before_it_starts_is_the_callers():
    record, items = _Recorder(), list(range(4))
    record.gate.clear()              # the thread is held inside piece 0
    beside = parallel.Beside(record, items, at_most=4)
    _wait_until(lambda: beside._state[0] == parallel.Beside._RUNNING)
    assert beside.take(2) is None    # not started: claimed by the caller, never made beside
    assert beside.take(3) is None
    record.gate.set()
    assert beside.take(0) == 0 and beside.take(1) == 10
    beside.stop()
    beside._thread.join(30)
    assert sorted(m[0] for m in record.made) == [0, 1]


def test_a_piece_that_fails_beside_is_left_to_the_caller():
    record = _Recorder(fail={1})
    beside = parallel.Beside(record, [0, 1, 2], at_most=3)
    _wait_until(lambda: len(record.made) == 3)
    assert beside.take(0) == 0
    assert beside.take(1) is None    # the caller makes it again and meets its error there
    with pytest.raises(RuntimeError, match="piece 1 failed"):
        record(1)
    assert beside.take(2) == 20
    beside.stop()


def test_stop_starts_no_more_pieces():
    record, items = _Recorder(), list(range(5))
    record.gate.clear()
    beside = parallel.Beside(record, items, at_most=5)
    _wait_until(lambda: beside._state[0] == parallel.Beside._RUNNING)
    beside.stop()
    record.gate.set()
    beside._thread.join(30)
    assert not beside._thread.is_alive()
    assert [m[0] for m in record.made] == [0]       # the running piece finished, no other began
    assert _take_all(beside, record, items) == [10 * i for i in items]
