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
"""

from __future__ import annotations

import os
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterable, Iterator, Sequence, TypeVar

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
