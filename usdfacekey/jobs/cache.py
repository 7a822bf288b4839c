"""The correspondence cache: a sidecar ``.npz`` reused when its content key matches.

Only plain arrays are stored (``np.load(..., allow_pickle=False)``); anything
unreadable, truncated or foreign is recomputed, since it is only a cache.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from ..engine.correspondence import Correspondence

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


def load_cached(path, key) -> Correspondence | None:
    """The cached correspondence of ``key`` at ``path``, or None (absent, other key, unreadable)."""
    if not path or not os.path.isfile(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if "key" not in z.files or str(z["key"]) != key:
                return None
            return Correspondence.from_arrays({k: z[k] for k in z.files})
    except Exception:   # unreadable, truncated or foreign: recompute (it is only a cache)
        return None


def save_cache(path, corr: Correspondence) -> bool:
    """Write ``corr`` atomically (temp file + rename); False when the folder is not writable."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".npz", dir=folder)
        os.close(fd)
    except OSError:   # e.g. a read-only folder: run without caching
        return False
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        np.savez(tmp, **corr.to_arrays())
        os.replace(tmp, path)
    except OSError:
        return False
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return True
