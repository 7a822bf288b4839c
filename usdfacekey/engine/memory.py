"""Give the memory the engine has freed back to the operating system.

numpy's big arrays come from the C heap. After a phase that allocated and
freed many of them from several threads (the style fit's solves, a batch's
gradients), glibc keeps much of the freed memory in its per-thread arenas, so
the resident size stays near the phase's peak and the next phase's arrays
are added on top: on the 148k-point benchmark face the process held 1.85 GiB
after the training fit, of which ``malloc_trim`` returned 0.6 GiB (to
1.25 GiB). ``release_freed_memory`` asks glibc to trim its heaps; elsewhere
(macOS, Windows, musl) it does nothing. It never changes a result.

``keep_freed_memory`` is for a process that runs jobs and owns its heap (the
command line): glibc then serves every array from one heap that it keeps, so
that each next array reuses freed pages instead of fresh ones the kernel must
fault in and zero. By default it maps every array of 32 MB and more on its
own, gives each thread's arena 64 MB heaps that it unmaps when empty, and
``release_freed_memory`` trimmed the heaps between a job's phases: the
148k-point default job faulted in 2.5 million pages (9.5 GB) and spent 6 s in
the kernel. With one kept heap it faults in 0.4 million and spends 2 s there,
at the same peak (1.78 GiB resident), and ``release_freed_memory`` then keeps
the pages. Never changes a result.

``small_pages`` switches off numpy's transparent-huge-page hint while the
engine works. numpy asks the kernel for huge pages (``madvise``) on every
array of 4 MB and more; where transparent huge pages are on ``madvise`` (with
``defrag`` on ``madvise``, a common Linux default and this project's
machine), each first touch of such an array may stop to compact memory for a
2 MB page. The 148k-point default job allocates thousands of them (gradient
chunks, right-hand sides, per-shape stacks): with the hint it spent 16.9 s in
the kernel, without it 7.1 s, for 0.8 s more user time (48.7 -> 42.8 s in
``timings.generate``, the same layer). Where huge pages are ``always`` or
``never`` the hint changes nothing. A ``NUMPY_MADVISE_HUGEPAGE`` set in the
environment is numpy's documented switch and is left as the user set it.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from contextlib import contextmanager
from functools import lru_cache


@lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's ``malloc_trim``, or None (looked up on first use)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):     # not glibc (musl has no malloc_trim)
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


def release_freed_memory() -> bool:
    """Between a job's phases: the C heap's free pages back to the system (``trim_heap``), unless this
    process keeps them for its next arrays (``keep_freed_memory``); True if they were returned."""
    return False if _heap_kept else trim_heap()


def trim_heap() -> bool:
    """Return the C heap's free pages to the system (glibc ``malloc_trim(0)``); True if it could."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_MAX, _M_ARENA_MAX = -1, -4, -8
#: Environment variables by which a user sets glibc's allocator: then it is left as set.
_ALLOCATOR_VARIABLES = ("MALLOC_ARENA_MAX", "MALLOC_MMAP_MAX_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_",
                        "MALLOC_TOP_PAD_")
_heap_kept = False


def keep_freed_memory() -> bool:
    """For a process that runs jobs and owns its heap (see the module's docstring), called before it
    starts threads: one glibc arena, no separate mappings of big arrays, no trimming, so freed
    pages serve the next arrays. Left alone elsewhere (not glibc) and where the environment sets
    glibc's allocator (``GLIBC_TUNABLES`` with ``glibc.malloc``, ``MALLOC_*``). True if applied."""
    global _heap_kept
    if _heap_kept:
        return True
    if "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", "") or any(v in os.environ for v in _ALLOCATOR_VARIABLES):
        return False
    mallopt = _mallopt()
    if mallopt is None:
        return False
    # All three or none: one arena whose big arrays are mapped and unmapped still faults them in.
    if not (mallopt(_M_ARENA_MAX, 1) and mallopt(_M_MMAP_MAX, 0) and mallopt(_M_TRIM_THRESHOLD, 2 ** 31 - 1)):
        return False
    _heap_kept = True
    return True


@lru_cache(maxsize=1)
def _mallopt():
    """glibc's ``mallopt``, or None."""
    if not sys.platform.startswith("linux") or _malloc_trim() is None:
        return None
    mallopt = ctypes.CDLL("libc.so.6").mallopt
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return mallopt


_pages_lock = threading.Lock()
_pages_users = 0
_pages_hint_before = None


def _hugepage_switch():
    """numpy's ``_set_madvise_hugepage`` (returns the previous setting), or None where it has none."""
    try:
        from numpy._core import multiarray
    except ImportError:         # numpy < 2
        from numpy.core import multiarray
    return getattr(multiarray, "_set_madvise_hugepage", None)


@contextmanager
def small_pages():
    """Within: numpy does not ask for transparent huge pages (see the module's docstring).

    Nested and concurrent uses (batches on several threads) share one switch: the
    hint comes back as it was when the last of them ends. Never changes a result.
    """
    global _pages_users, _pages_hint_before
    switch = _hugepage_switch()
    if switch is None or "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        yield
        return
    with _pages_lock:
        if _pages_users == 0:
            _pages_hint_before = switch(False)
        _pages_users += 1
    try:
        yield
    finally:
        with _pages_lock:
            _pages_users -= 1
            if _pages_users == 0:
                switch(_pages_hint_before)
