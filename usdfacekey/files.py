"""Atomic, durable writes and their temporary files (pure Python: no pxr, no numpy).

Every file usdfacekey writes (output layers, the correspondence cache, JSON
reports) goes to a temporary file in the destination folder, created
exclusively (``O_CREAT | O_EXCL | O_NOFOLLOW``: never an existing file, never
through a planted symbolic link), is flushed to disk (``fsync``), renamed over
the destination, and the folder is synced after the rename, so that neither a
crash nor a power loss leaves a partial or empty output.

Temporary names carry the writer's process id, ``.OUT.tmp<pid>-<random><ext>``
(USD's own exporter then adds ``.<6 chars>`` to the stem while it writes): a run
killed with SIGKILL leaves such files behind, and the next write to the same
output removes those whose process is gone (:func:`remove_stale_temps`), and
the ``.OUT.<8 chars><ext>`` names of older versions.

:data:`COMMITTED` lists the outputs renamed into place by this process, so that
an interrupt that arrives after a rename is not reported as "nothing written".

:func:`guard_plain_output` holds the output rules of every writer for the files that
are not USD layers (review pages, pictures, batch reports; USD layers go through
``usdio.safety.guard_output``, which also knows the layers the inputs use).
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import signal
import stat

from .errors import UsdFaceKeyError

#: Outputs renamed into place by this process (absolute paths, in order), and those of
#: them that did not exist before (so a failed job can remove a cache it created).
COMMITTED: list = []
CREATED: list = []


def _pattern(path) -> re.Pattern:
    base = re.escape(os.path.basename(path))
    ext = re.escape(os.path.splitext(path)[1])
    # ours: .OUT.tmp<pid>-<hex><ext>, USD's inner .OUT.tmp<pid>-<hex>.XXXXXX;
    # older versions: .OUT.<8 mkstemp chars><ext> and .OUT.<8>.XXXXXX
    return re.compile(rf"^\.{base}\.(?:tmp(?P<pid>\d+)-[0-9a-f]+|[A-Za-z0-9_]{{8}})(?:{ext}|\.[A-Za-z0-9_]{{6}})$")


def temp_name(path) -> str:
    """A fresh temporary path beside ``path`` (``.OUT.tmp<pid>-<random><ext>``)."""
    folder = os.path.dirname(os.path.abspath(path))
    ext = os.path.splitext(path)[1]
    return os.path.join(folder, f".{os.path.basename(path)}.tmp{os.getpid()}-{secrets.token_hex(4)}{ext}")


def create_exclusive(path) -> tuple:
    """``(fd, temp path)``: a new temporary file beside ``path``, created with O_EXCL | O_NOFOLLOW
    (mode 0666 minus the umask, like any new file)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(16):
        tmp = temp_name(path)
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:       # a planted file or link at that name: pick another
            continue
    raise FileExistsError(errno.EEXIST, "could not create a temporary file", path)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:       # someone else's process
        return True
    return True


def remove_stale_temps(path) -> list:
    """Remove temporary files of earlier writes to ``path`` whose writer is gone; returns them.

    Only regular files owned by this user with the names above are touched
    (never a symbolic link or anything else planted at such a name).
    """
    folder = os.path.dirname(os.path.abspath(path))
    pattern = _pattern(path)
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = pattern.match(name)
        if not m or (m.group("pid") and _alive(int(m.group("pid")))):
            continue
        full = os.path.join(folder, name)
        try:
            st = os.lstat(full)
            if stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid():
                os.unlink(full)
                removed.append(full)
        except OSError:
            pass
    return removed


def fsync_path(path, directory=False):
    """``fsync`` a file (or a folder, for a rename in it); best effort where unsupported."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp, path):
    """Rename the complete ``tmp`` over ``path`` durably: fsync the file, rename, fsync the folder.

    Signals are held from the rename until :data:`COMMITTED` records it, so an
    interrupt is reported against the right state.
    """
    fsync_path(tmp)
    held = (signal.SIGINT, signal.SIGTERM)
    masked = False
    try:
        signal.pthread_sigmask(signal.SIG_BLOCK, held)
        masked = True
    except (AttributeError, ValueError, OSError):
        pass
    existed = os.path.lexists(path)
    try:
        os.replace(tmp, path)
        COMMITTED.append(os.path.abspath(path))
        if not existed:
            CREATED.append(os.path.abspath(path))
    finally:
        if masked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, held)
    fsync_path(os.path.dirname(os.path.abspath(path)), directory=True)


def remove_created(path) -> bool:
    """Remove ``path`` if this process created it (e.g. the correspondence cache of a job whose
    output could not be written: no orphan sidecar); True when removed."""
    path = os.path.abspath(os.fspath(path))
    if path not in CREATED:
        return False
    CREATED.remove(path)
    if path in COMMITTED:
        COMMITTED.remove(path)
    try:
        os.unlink(path)
    except OSError:
        return False
    return True


def no_space(error: BaseException | None = None, folder=None) -> bool:
    """True when ``error`` is ENOSPC/EDQUOT, or ``folder``'s file system has (almost) no room left."""
    if isinstance(error, OSError) and error.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", -1)):
        return True
    if folder:
        try:
            st = os.statvfs(folder)
            return st.f_bavail * st.f_frsize < (1 << 20)
        except OSError:
            return False
    return False


def write_atomic(path, write):
    """``write(binary file)`` into an exclusive temporary file beside ``path``, then :func:`commit`
    it to ``path``; the temporary file never survives (stale ones of killed runs are removed first)."""
    remove_stale_temps(path)
    fd, tmp = create_exclusive(path)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        commit(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path, data: bytes):
    """Write ``data`` at ``path`` through an exclusive temporary file and :func:`commit`."""
    write_atomic(path, lambda f: f.write(data))


def guard_plain_output(path, protected=(), force=False, ours=None, label="output") -> str:
    """The output rules for a file that is not a USD layer; returns the path to write.

    Refused (``UsdFaceKeyError``, code ``"output"``): a missing folder; a path among
    ``protected`` (the inputs and the layers they use; even with ``force``); a folder or
    another non-regular file there; a symbolic link, unless ``force`` (then its target is
    written and the link kept); an existing file that ``ours(path)`` does not recognise
    as written by usdfacekey, unless ``force``. ``label`` names the file in the messages.
    """
    path = os.fspath(path)
    if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise UsdFaceKeyError(f"the {label}'s folder does not exist", file=path, code="output")
    guarded = {os.path.realpath(os.fspath(p)) for p in protected if p is not None}
    if os.path.realpath(path) in guarded:
        raise UsdFaceKeyError(f"{label} path is one of the inputs (or a layer they use); refusing to "
                              f"overwrite an input, choose another output", file=path, code="output")
    write_path = path
    if os.path.islink(path):
        if not force:
            raise UsdFaceKeyError(f"{label} path is a symbolic link (to {os.readlink(path)}); refusing "
                                  f"to write through it without --force", file=path, code="output")
        write_path = os.path.realpath(path)
        if not os.path.isdir(os.path.dirname(write_path)):
            raise UsdFaceKeyError(f"the folder the {label}'s link points into does not exist",
                                  file=path, code="output")
    if os.path.lexists(write_path) and not os.path.isfile(write_path):
        raise UsdFaceKeyError(f"{label} path exists and is not a regular file", file=path, code="output")
    if os.path.isfile(write_path) and not force and ours is not None and not ours(write_path):
        raise UsdFaceKeyError(f"{label} file exists and was not written by usdfacekey; refusing to "
                              f"replace it without --force", file=path, code="output")
    return write_path


def file_starts_with(path, marker: bytes, limit: int = 1 << 16) -> bool:
    """True when ``marker`` occurs in the first ``limit`` bytes of the regular file ``path``
    (how the writers recognise their own pages and pictures)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        return marker in os.read(fd, limit)
    finally:
        os.close(fd)


def write_output(path, data: bytes, label="output"):
    """:func:`write_bytes_atomic` with a write failure as one ``UsdFaceKeyError`` line
    (a full disk says "no space left on device")."""
    try:
        write_bytes_atomic(path, data)
    except OSError as e:
        raise write_error(path, e, label) from None


def write_error(path, error: OSError, label="output") -> UsdFaceKeyError:
    """The one-line error of a failed write of ``label`` at ``path`` (a full disk says so)."""
    reason = "no space left on device" if no_space(error) else (error.strerror or str(error))
    return UsdFaceKeyError(f"could not write the {label} ({reason})", file=path, code="output")
