"""A memory budget for reading an input: declared sizes are checked against the file size.

A crate (.usdc) stores array and table lengths as 64-bit counts; a file whose
count is patched to 2^31 makes USD allocate gigabytes (16 GB measured for a
5 kB file) before it notices the data is not there. While an input is opened
and read, :func:`read_budget` caps the process's address space
(``RLIMIT_AS``) at what it uses now plus

    max(READ_BUDGET_MIN + READ_BUDGET_PER_CORE * cores,
        READ_BUDGET_PER_BYTE * bytes of the input's layer files)

so such an allocation fails at once (USD reports the layer or the value as
corrupt; a ``MemoryError`` becomes a located input error). Real inputs stay far
inside it: crate compression (LZ4 on integer-coded data) stays below ~255:1,
and the 148k-point, 53-shape benchmark face reads in ~0.3 GB. Where
``resource`` or /proc is missing the budget is not applied.
"""

from __future__ import annotations

import functools
import os
from contextlib import contextmanager

from ..errors import UsdFaceKeyError

#: Smallest budget of one read (bytes of address space beyond what the process uses) ...
READ_BUDGET_MIN = 4 << 30
#: ... plus this much per core: USD's worker threads each reserve a stack and a malloc arena
#: (64 MB of address space) when they first run, which the cap must not refuse.
READ_BUDGET_PER_CORE = 96 << 20
#: Budget per byte of the input's layer files (above the crate's largest compression ratio).
READ_BUDGET_PER_BYTE = 300


def _address_space() -> int | None:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def input_bytes(paths) -> int:
    """Total size of the existing regular files among ``paths``."""
    total = 0
    for p in paths:
        try:
            if p and os.path.isfile(p):
                total += os.path.getsize(p)
        except (OSError, TypeError):
            pass
    return total


@contextmanager
def read_budget(size_bytes: int, file=None):
    """Cap the address space for a read of inputs totalling ``size_bytes``; a ``MemoryError``
    inside becomes ``UsdFaceKeyError`` (``file.corrupt``) about ``file``."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        resource = None
    used = _address_space() if resource is not None else None
    old = None
    if used is not None:
        floor = READ_BUDGET_MIN + READ_BUDGET_PER_CORE * (os.cpu_count() or 1)
        want = used + max(floor, READ_BUDGET_PER_BYTE * int(size_bytes))
        try:
            old = resource.getrlimit(resource.RLIMIT_AS)
            soft, hard = old
            if soft == resource.RLIM_INFINITY or soft > want:     # never loosen a stricter outer cap
                new = want if hard == resource.RLIM_INFINITY else min(want, hard)
                resource.setrlimit(resource.RLIMIT_AS, (new, hard))
            else:
                old = None
        except (ValueError, OSError):
            old = None
    try:
        yield
    except MemoryError:
        raise UsdFaceKeyError("the file declares more data than it holds (an array or table size is "
                              "larger than the file allows); it is damaged", file=file,
                              code="file.corrupt") from None
    finally:
        if old is not None:
            try:
                resource.setrlimit(resource.RLIMIT_AS, old)
            except (ValueError, OSError):  # pragma: no cover
                pass


def bounded_reads(function):
    """Decorator for readers whose first argument is a path or a stage: the read runs in a
    :func:`read_budget` sized by the input's layer files."""
    @functools.wraps(function)
    def wrapper(path_or_stage, *args, **kwargs):
        if isinstance(path_or_stage, (str, os.PathLike)):
            paths, file = [os.fspath(path_or_stage)], os.fspath(path_or_stage)
        else:
            try:
                paths = [layer.realPath for layer in path_or_stage.GetUsedLayers()]
                file = path_or_stage.GetRootLayer().realPath
            except Exception:  # noqa: BLE001 - not a stage: no budget
                return function(path_or_stage, *args, **kwargs)
        with read_budget(input_bytes(paths), file):
            return function(path_or_stage, *args, **kwargs)
    return wrapper
