"""Independent pieces of work on a few threads.

numpy releases the GIL inside its elementwise loops, so per-expression
blends and per-block gradients run side by side on a small thread pool
(measured 1.9x for elementwise work on 2 cores). SuperLU's solves run on the
calling thread; ``pipelined`` prepares the next batch (gradients, blends)
on a worker meanwhile (measured: 45 blends and 45 solves in 345 ms
overlapped, 435 ms one after the other). Every piece computes the same
numbers whatever the thread count: results do not depend on it.

The thread count is ``USDFACEKEY_THREADS`` when set (1 runs everything
inline), else the machine's cores, at most ``MAX_THREADS``. ``map_ahead`` runs
whole pieces side by side instead (a job's batches), each single-threaded
inside: a thread working on one of them counts 1.

With ``USDFACEKEY_PROCESSES=1``, inside ``forked_pieces()`` (the command
line's jobs), ``map_ahead`` runs its pieces in this process and a forked
worker instead of on threads, on Linux, from a main thread with no other
thread alive: the pieces hold the GIL for much of their time (CHOLMOD's
solves, Python between numpy calls), so two threads use ~1.8 cores. The
worker starts from the parent's memory as it is (the fitted model is shared
copy-on-write, never pickled) and returns its result pickled; the numbers are
the same as on a thread. Not the default: at 148k points it was 1.2 s faster
on average over seven alternating pairs (-9 to +6.5 s: within the host's
noise) and peaked 0.13-0.24 GiB higher (summed over both processes), up to
1.94 GiB against the 2 GiB the default keeps well under. A library caller's
process (a DCC's Python, a Dask worker) keeps threads unless it asks:
forking a process whose other threads hold locks can deadlock the child.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import os
import sys
import threading
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable, Iterator, Sequence, TypeVar

from .memory import release_freed_memory

T = TypeVar("T")
R = TypeVar("R")

#: Beyond a few threads the Python-level steps between numpy calls dominate.
MAX_THREADS = 4

#: ``share`` is set on the threads of ``map_ahead``: the pieces run side by side (their work runs inline).
_piece = threading.local()


def thread_count() -> int:
    """Threads to use: ``USDFACEKEY_THREADS`` or the cores, capped at ``MAX_THREADS``; 1 on a
    thread of ``map_ahead`` (the other pieces use the other cores)."""
    if side_by_side() > 1:
        return 1
    value = os.environ.get("USDFACEKEY_THREADS", "").strip()
    if value:
        try:
            count = int(value)
        except ValueError:
            count = 0
        if count < 1:
            raise ValueError(f"USDFACEKEY_THREADS must be a whole number of at least 1, got {value!r}")
        return count
    return max(1, min(MAX_THREADS, os.cpu_count() or 1))


def processes_wanted() -> bool:
    """``USDFACEKEY_PROCESSES``: 1, pieces may run in processes (``forked_pieces``); unset or 0, threads."""
    value = os.environ.get("USDFACEKEY_PROCESSES", "").strip()
    if value not in ("", "0", "1"):
        raise ValueError(f"USDFACEKEY_PROCESSES must be 0 or 1, got {value!r}")
    return value == "1"


#: Set by ``forked_pieces``: ``map_ahead`` may fork.
_forking = False


@contextlib.contextmanager
def forked_pieces():
    """Within (on the calling thread's ``map_ahead`` calls): pieces in forked processes, see the module's
    docstring. For a process that owns its threads, such as the command line's."""
    global _forking
    before, _forking = _forking, True
    try:
        yield
    finally:
        _forking = before


def _may_fork() -> bool:
    return (_forking and processes_wanted() and sys.platform.startswith("linux")
            and threading.current_thread() is threading.main_thread() and threading.active_count() == 1)


def side_by_side() -> int:
    """How many pieces of work ``map_ahead`` runs at once beside the calling thread's (itself
    included; 1 outside ``map_ahead``): a piece's share of a memory budget is that fraction."""
    return getattr(_piece, "share", 1)


def map_threads(function: Callable[[T], R], items: Iterable[T]) -> list:
    """``[function(item) for item in items]``, on ``thread_count()`` threads when that is above 1."""
    items = list(items)
    threads = min(thread_count(), len(items))
    if threads <= 1:
        return [function(item) for item in items]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(function, items))


def pipelined(produce: Callable[[T], R], consume: Callable[[T, R], None], items: Sequence[T]) -> None:
    """``consume(item, produce(item))`` for every item, in order.

    With more than one thread, ``produce`` of the next item runs on a worker
    while the current item is consumed on the calling thread; at most two
    produced items are alive at once.
    """
    items = list(items)
    if thread_count() <= 1 or len(items) <= 1:
        for item in items:
            consume(item, produce(item))
        return
    with ThreadPoolExecutor(max_workers=1) as pool:
        upcoming = pool.submit(produce, items[0])
        for position, item in enumerate(items):
            produced = upcoming.result()
            if position + 1 < len(items):
                upcoming = pool.submit(produce, items[position + 1])
            consume(item, produced)


def _side_by_side(function: Callable[[T], R], share: int) -> Callable[[T], R]:
    """``function`` with ``side_by_side()`` ``share`` (and so ``thread_count()`` 1) on the thread that runs it."""
    def run(item):
        _piece.share = share
        try:
            return function(item)
        finally:
            _piece.share = 1
    return run


def map_ahead(function: Callable[[T], R], items: Sequence[T], at_most: int | None = None) -> Iterator[R]:
    """``function(item)`` for every item, yielded in order.

    With more than one thread, ``thread_count()`` items (at most ``at_most``) are computed at once,
    each on its own thread and single-threaded inside (its ``map_threads`` and
    ``pipelined`` run inline; ``side_by_side()`` says how many share the
    memory): for big pieces of mostly sequential work, such as a job's
    batches, side by side. The next item starts when a result has
    been taken (the generator resumed), so at most that many items are computed
    or held at once, besides the one the caller holds.
    """
    items = list(items)
    threads = min(thread_count(), len(items), at_most or len(items))
    if threads <= 1:
        for item in items:
            yield function(item)
        return
    if _may_fork():
        yield from _map_forked(function, items, threads)
        return
    run = _side_by_side(function, threads)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        pending = deque(pool.submit(run, item) for item in items[:threads])
        upcoming = threads
        try:
            while pending:
                yield pending.popleft().result()
                if upcoming < len(items):
                    pending.append(pool.submit(run, items[upcoming]))
                    upcoming += 1
        finally:
            for future in pending:      # the caller stopped (an error): start nothing more
                future.cancel()


#: What the forked workers of ``_map_forked`` run: ``(function, items, share)``, set before they fork.
_forked_work = None


def _run_forked(position: int):
    function, items, share = _forked_work
    try:
        return _side_by_side(function, share)(items[position])
    finally:
        release_freed_memory()     # a worker's freed heap back to the system between pieces, as the parent's


def _map_forked(function: Callable[[T], R], items: list, workers: int) -> Iterator[R]:
    """``map_ahead`` on this process and ``workers - 1`` forked ones: the same results, in order, at most
    ``workers`` computed at once. The workers take the pieces in order, each with one piece waiting
    (so that it never idles while this process works); this process computes the next piece itself
    whenever the first one due is still in a worker (its heap, freed by the work before, serves them:
    every piece in workers measured ~0.1 GiB more at 148k points). Its finished pieces wait, small,
    until their turn. A piece that fails in a worker (its error, or the worker killed, e.g. for
    memory) is run again here, and so is every later one: an error is raised here with its own
    traceback, as on a thread."""
    global _forked_work
    _forked_work = (function, items, workers)
    run = _side_by_side(function, workers)
    gc.collect()      # cyclic garbage first: frozen, it would stay alive (and be inherited)
    gc.freeze()       # the collector does not touch (and so copy) the objects the workers inherit
    pool = ProcessPoolExecutor(max_workers=workers - 1, mp_context=multiprocessing.get_context("fork"),
                               initializer=release_freed_memory)
    # (position, a worker's Future, [the result made here], the error it raised here, or None: no
    # worker could be forked, this process makes it and every later one), in order.
    due = deque()
    taken = done = 0
    try:
        while done < len(items):
            while taken < len(items) and sum(isinstance(w, Future) and not w.done() for _, w in due) \
                    < 2 * (workers - 1):
                try:
                    due.append((taken, pool.submit(_run_forked, taken)))
                except (OSError, BrokenProcessPool):    # no fork here (limits, memory): this process alone
                    due.append((taken, None))
                taken += 1
            work = due[0][1]
            if isinstance(work, Future) and not work.done() and taken < len(items):
                try:
                    made = [run(items[taken])]
                except Exception as error:      # noqa: BLE001 (raised in its turn, after the pieces before it)
                    made = error
                due.append((taken, made))
                taken += 1
                continue
            due.popleft()
            if isinstance(work, Exception):
                raise work
            if work is None:
                break
            if isinstance(work, list):
                result = work[0]
            else:
                try:
                    result = work.result()
                except Exception:       # noqa: BLE001 (any failure there is the piece's to raise here)
                    break
            done += 1
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        _forked_work = None
        gc.unfreeze()
    due.clear()
    for item in items[done:]:
        yield run(item)


class Beside:
    """``function(item)`` for the items in order, on one background thread while the caller does other
    work (e.g. a job's batches' plain transfers while the fit runs), each piece at most once.

    The caller ``take``s each position when it needs it: the piece's result when made (waiting for
    it while it runs), or None when it was not started (the caller makes it itself; so is a piece
    that failed here: its error is raised where the caller makes it). At most ``at_most`` results
    wait to be taken; ``stop`` starts no more. The thread runs its pieces single-threaded inside,
    as one of two side by side (``side_by_side``).
    """

    _WAITING, _RUNNING, _MADE, _CLAIMED = range(4)

    def __init__(self, function: Callable[[T], R], items: Sequence[T], at_most: int):
        self._function, self._items, self._at_most = _side_by_side(function, 2), list(items), at_most
        self._state = [self._WAITING] * len(self._items)
        self._results = {}
        self._stopped = False
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="usdfacekey-beside", daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            with self._changed:
                self._changed.wait_for(lambda: self._stopped or len(self._results) < self._at_most)
                position = next((p for p, s in enumerate(self._state) if s == self._WAITING), None)
                if self._stopped or position is None:
                    return
                self._state[position] = self._RUNNING
            try:
                result = self._function(self._items[position])
            except Exception:       # noqa: BLE001 (the caller makes the piece again and raises its error)
                result = None
            with self._changed:
                self._state[position], self._results[position] = self._MADE, result
                self._changed.notify_all()

    def take(self, position: int):
        """The result of the piece at ``position`` (once), or None: the caller makes it."""
        with self._changed:
            if self._state[position] == self._WAITING:
                self._state[position] = self._CLAIMED
                return None
            self._changed.wait_for(lambda: self._state[position] != self._RUNNING)
            self._state[position] = self._CLAIMED
            result = self._results.pop(position, None)
            self._changed.notify_all()
            return result

    def stop(self) -> None:
        """Start no more pieces (the one running finishes; its result can still be taken). Where
        ``map_ahead`` may fork, the thread is joined first: it forks only with no other thread alive."""
        with self._changed:
            self._stopped = True
            self._changed.notify_all()
        if _forking and processes_wanted():
            self._thread.join()
