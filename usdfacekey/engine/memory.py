"""Give the memory the engine has freed back to the operating system.

numpy's big arrays come from the C heap. After a phase that allocated and
freed many of them from several threads (the style fit's solves, a batch's
gradients), glibc keeps much of the freed memory in its per-thread arenas, so
the resident size stays near the phase's peak and the next phase's arrays
are added on top: on the 148k-point benchmark face the process held 1.85 GiB
after the training fit, of which ``malloc_trim`` returned 0.6 GiB (to
1.25 GiB). ``release_freed_memory`` asks glibc to trim its heaps; elsewhere
(macOS, Windows, musl) it does nothing. It never changes a result.
"""

from __future__ import annotations

import ctypes
import sys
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
