"""Give the memory the engine has freed back to the operating system.

numpy's big arrays come from the C heap. After a phase that allocated and
freed many of them from several threads (the style fit's solves, a batch's
gradients), glibc keeps much of the freed memory in its per-thread arenas, so
the resident size stays near the phase's peak and the next phase's arrays
are added on top: on the 148k-point benchmark face the process held 1.85 GiB
after the training fit, of which ``malloc_trim`` returned 0.6 GiB (to
1.25 GiB). ``release_freed_memory`` asks glibc to trim its heaps; elsewhere
(macOS, Windows, musl) it does nothing. It never changes a result.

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
    """Return the C heap's free pages to the system (glibc ``malloc_trim(0)``); True if it could."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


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
