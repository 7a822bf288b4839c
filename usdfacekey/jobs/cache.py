"""The correspondence cache: a sidecar ``.npz`` reused when its content key matches.

Only plain arrays are stored (``np.load(..., allow_pickle=False)``); anything
unreadable, truncated or foreign is recomputed, since it is only a cache.
"""

from __future__ import annotations

import os

import numpy as np

from ..engine.correspondence import Correspondence
from ..files import remove_stale_temps, write_atomic
from .cache_check import cache_problem

#: Suffix of the correspondence cache written next to the output (``OUT.facekey-corr.npz``).
CACHE_SUFFIX = ".facekey-corr.npz"


def correspondence_cache_path(output_path) -> str:
    """``keys.usdc`` -> ``keys.facekey-corr.npz`` (shared by .usda/.usdc outputs of one name)."""
    return os.path.splitext(os.fspath(output_path))[0] + CACHE_SUFFIX


def cache_file(path, key) -> str:
    """The cache file of ``key``: ``path`` itself, or ``path/<key>.facekey-corr.npz`` when ``path``
    is a folder (``batch``'s shared cache: one file per content key, reused across targets and runs)."""
    path = os.fspath(path)
    return os.path.join(path, f"{key}{CACHE_SUFFIX}") if os.path.isdir(path) else path


def load_cached(path, key, sizes=None, warn=None) -> Correspondence | None:
    """The cached correspondence of ``key`` at ``path``, or None (absent, other key, unreadable).

    ``sizes = (n_s, m_s, n_t, m_t)`` (points and triangles of source and target): the arrays
    are checked against them (``cache_check.cache_problem``) before use; a cache whose key
    matches but whose arrays do not pass is reported through ``warn(message)`` and recomputed.
    """
    # A cache is input: checked, never trusted; only regular files are opened.
    if path:
        remove_stale_temps(path)        # of earlier runs killed while writing this cache
    if not path or not os.path.isfile(path) or os.path.islink(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if "key" not in z.files or str(z["key"]) != key:
                return None
            arrays = {k: z[k] for k in z.files}
    except Exception:   # unreadable, truncated, foreign or pickled objects: recompute (it is only a cache)
        return None
    problem = cache_problem(arrays, *sizes) if sizes is not None else None
    if problem is None:
        try:
            return Correspondence.from_arrays(arrays)
        except Exception as e:  # noqa: BLE001 - any inconsistency means "do not trust it"
            problem = f"{type(e).__name__}"
    if warn is not None:
        warn(f"correspondence cache {path} matches the inputs' key but is damaged ({problem}); "
             f"recomputing it")
    return None


def is_cache_file(path) -> bool:
    """True when ``path`` is a cache usdfacekey wrote (an .npz with a ``key`` entry, its arrays
    possibly damaged): only those may be replaced; any other file of that name is left alone."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return "key" in z.files
    except Exception:  # noqa: BLE001 - anything unreadable is not ours
        return False


def save_cache(path, corr: Correspondence, protected=(), warn=None) -> bool:
    """Write ``corr`` atomically (exclusive temp file, fsync, rename); False when it was not written.

    Not written (with a ``warn(message)``): a ``path`` among ``protected`` (real paths of the inputs
    and their layers), a symbolic link or non-regular file there, or an existing file that is
    not a usdfacekey cache; nor when the folder is not writable or the disk is full.
    """
    path = os.fspath(path)
    real = os.path.realpath(path)
    reason = None
    if real in {os.path.realpath(p) for p in protected}:
        reason = "it is one of the inputs"
    elif os.path.islink(path):
        reason = "a symbolic link is there"
    elif os.path.lexists(path) and not os.path.isfile(path):
        reason = "something other than a file is there"
    elif os.path.isfile(path) and not is_cache_file(path):
        reason = "a file that is not a usdfacekey cache is there"
    if reason:
        if warn is not None:
            warn(f"correspondence cache not written to {path}: {reason}")
        return False
    arrays = corr.to_arrays()
    try:
        write_atomic(path, lambda f: np.savez(f, **arrays))
    except OSError:   # e.g. a read-only folder or a full disk: run without caching
        return False
    return True
