"""The ``usdfacekey`` command: the parser and the dispatch.

    usdfacekey generate SOURCE TARGET -o OUT [--method mapped|transfer] [--weights auto|W.json]
                        [--markers M.json] [--no-cache] [--region-primvar NAME] [--mesh PRIMPATH]
                        [--source-mesh PRIMPATH] [--shapes A,B,...] [--json] [--debug]
                        [--force] [--no-payloads]
    usdfacekey check FILE [FILE2] [--markers M.json] [--json] [--region-primvar NAME]
    usdfacekey inspect FILE [--source SOURCE] [--json]
    usdfacekey cat FILE [--flatten]
    usdfacekey diff A B [--flatten] [--tolerance T]
    usdfacekey evaluate SOURCE TRUTH --train NAME,... [...]
    usdfacekey regions SOURCE TARGET -o OUT [...]
    usdfacekey view LAYER [--compare L2 ...] [--truth T] [--source S] [-o review.html] [--usd R.usda] [--force]
    usdfacekey preview LAYER -o DIR [--shapes A,B,...] [--compare L2 ...] [--truth T] [--force]
    usdfacekey batch MANIFEST -o OUTDIR [--executor local|dask] [--scheduler tcp://HOST:PORT] [...]
    usdfacekey plugin-path [--export]      # the folder for PXR_PLUGINPATH_NAME

Exit codes (``usdfacekey.errors``): 0 success; 1 ``diff`` found differences,
``check`` found problems, ``batch`` had a failing target; 2 bad input or usage (one line on stderr naming
file, prim and problem; for ``check``: a file could not be read); 3 internal
error; 130 interrupted (nothing written, a previous output left as it was).
Progress goes to stderr, results (and ``--json`` summaries) to stdout.

Each subcommand is a module of this package with ``add_parser(subparsers)``
and ``run(args) -> int``; ``SUBCOMMANDS`` lists them in help order. The
modules import only light code at the top, and their ``run`` loads the
jobs (pxr, numpy, scipy), so that building the parser stays fast.
"""

from __future__ import annotations

import signal

#: The signals that interrupt a run (SIGTERM is made to unwind like Ctrl-C).
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)

if __name__ == "__main__" and hasattr(signal, "pthread_sigmask"):
    # python -m usdfacekey.cli.main: hold the interrupts before the imports below, so that a
    # Ctrl-C during them waits for console() (a clean exit 130) instead of a traceback.
    # (The console script holds them in usdfacekey.cli.entry, before importing this module.)
    signal.pthread_sigmask(signal.SIG_BLOCK, INTERRUPTS)

if __name__ == "__main__":
    # Before numpy is imported, as cli.entry does.
    from .blas import prefer_one_blas_thread

    prefer_one_blas_thread()

import argparse  # noqa: E402 - after the hold, on purpose
import sys  # noqa: E402
from importlib import import_module  # noqa: E402

from .. import __version__  # noqa: E402
from ..engine.parallel import forked_pieces, processes_wanted, thread_count  # noqa: E402
from ..engine.solver_choice import requested_solver  # noqa: E402
from ..errors import (  # noqa: E402
    EXIT_BAD_INPUT,
    EXIT_DIFFERENT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    UsdFaceKeyError,
)

__all__ = ["main", "EXIT_OK", "EXIT_DIFFERENT", "EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_INTERRUPTED"]

#: Subcommand name -> module of this package (help order).
SUBCOMMANDS = {"generate": "generate", "check": "check", "inspect": "inspect", "cat": "cat",
               "diff": "diff", "evaluate": "evaluate", "regions": "regions", "view": "view",
               "preview": "preview", "batch": "batch", "plugin-path": "plugin_path"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's convention)
        self.print_usage(sys.stderr)
        raise SystemExit(_fail(f"{message}"))


def _fail(message):
    print(f"usdfacekey: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def subcommand(name: str):
    """The module of subcommand ``name``."""
    return import_module(f"{__package__}.{SUBCOMMANDS[name]}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="usdfacekey", description="Generate a character's facial key shapes "
                "(UsdSkel BlendShapes) from another character's, as a new USD layer.")
    p.add_argument("--version", action="version", version=f"usdfacekey {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in SUBCOMMANDS:
        subcommand(name).add_parser(sub)
    return p


#: Subcommands that never load USD.
LIGHT_COMMANDS = ("plugin-path",)


#: The USD stack every subcommand but the light ones loads first.
USD_MODULES = ("pxr.Tf", "pxr.Gf", "pxr.Vt", "pxr.Sdf", "pxr.Usd", "pxr.UsdGeom", "pxr.UsdSkel", "usdfacekey.usdio")


def _import_quietly(names):
    """Import ``names`` with SIGINT/SIGTERM held. A signal that lands inside a compiled module's
    import is not always a KeyboardInterrupt when it comes out: USD's C++ module loader catches
    it, prints a traceback and goes on half-loaded; numpy's turns it into an ImportError (an
    "internal error", exit 3). Held, it is delivered right after, as a clean interrupt. Threads
    those modules start (OpenBLAS's, TBB's) keep the mask they were made with: they never take
    the signal from the main thread."""
    held = INTERRUPTS
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, ValueError, OSError):  # pragma: no cover - no signal masks here
        held, old = (), None
    try:
        for name in names:
            try:
                import_module(name)
            except ImportError:   # a missing dependency: the subcommand says so
                pass
    finally:
        if held:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _terminate_as_interrupt():
    """SIGTERM unwinds like Ctrl-C, so that temporary files are removed on the way out."""
    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not in the main thread
        pass


def main(argv=None) -> int:
    """Entry point of the ``usdfacekey`` console script; returns the exit code."""
    from .. import files
    del files.COMMITTED[:], files.CREATED[:]     # outputs renamed into place by THIS command
    try:
        return _main(argv)
    except KeyboardInterrupt:       # before the subcommand runs (parsing, imports): nothing started
        print("usdfacekey: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED


def _interrupted_message() -> str:
    from .. import files
    if files.COMMITTED:
        return (f"usdfacekey: interrupted after {', '.join(files.COMMITTED)} was written completely "
                f"(renamed into place); anything after it was not done")
    return "usdfacekey: interrupted; nothing was written (an existing output is left as it was)"


def _main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0) if not isinstance(e.code, str) else EXIT_BAD_INPUT
    debug = getattr(args, "debug", False)
    try:
        thread_count()       # a bad USDFACEKEY_THREADS is a usage error, before any work
        processes_wanted()   # and USDFACEKEY_PROCESSES
        requested_solver()   # so is a bad USDFACEKEY_SOLVER
    except ValueError as e:
        return _fail(str(e))
    _terminate_as_interrupt()
    try:
        module = subcommand(args.command)
        if args.command not in LIGHT_COMMANDS:
            # what the subcommand imports first (its PRELOAD: numpy, scipy, the jobs), under the same hold
            _import_quietly(USD_MODULES + tuple(getattr(module, "PRELOAD", ())))
        with forked_pieces():        # this process owns its threads: a job's batches may fork
            return module.run(args)
    except UsdFaceKeyError as e:
        if debug:
            raise
        return _fail(str(e))
    except KeyboardInterrupt:
        if debug:
            raise
        print(_interrupted_message(), file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except MemoryError:
        if debug:
            raise
        print("usdfacekey: error: out of memory (see README \"Memory\"; fewer --shapes per run need less)",
              file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as e:  # noqa: BLE001 - the command line never shows a traceback
        if debug:
            raise
        if type(e).__name__ == "ErrorException" and type(e).__module__.startswith("pxr"):
            # USD refused data of an input it was reading (a damaged crate value, ...): bad input.
            from ..usdio.stage import usd_detail
            return _fail(f"USD could not read an input ({usd_detail(e)})")
        print(f"usdfacekey: internal error: {type(e).__name__}: {e} (run with --debug for the "
              f"traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _release_interrupts():
    """Deliver the interrupts held since the command's first line (a no-op if none were held)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, INTERRUPTS)


def _reset_unhandled_interrupt_flag():
    """Clear CPython's "unhandled KeyboardInterrupt" flag before the interpreter exits.

    CPython sets that flag whenever code compiled from a string (``exec``/``eval`` of text:
    dataclasses' and namedtuple's generated methods, USD's module loader) ends with a
    KeyboardInterrupt, even one caught afterwards; under ``python -m`` the interpreter then
    kills itself with SIGINT at exit (exit -2) whatever code ``sys.exit`` was given. The flag is
    reset at the start of every evaluation of a string, so evaluating one does it.
    """
    eval("None")


def console() -> None:
    """The console script and ``python -m``: :func:`main`, then exit without being interrupted on the way out.

    The interrupts, held since the first line, are released once SIGTERM unwinds like Ctrl-C, so
    a signal during the imports is a clean interrupt. Once the command is done, SIGINT/SIGTERM are
    ignored: a signal while Python joins its worker threads at exit would otherwise print
    "Exception ignored in threading._shutdown", and a signal that lands just after ``main``
    returned does not change its exit code.
    """
    rc, done = EXIT_INTERRUPTED, False
    try:
        _terminate_as_interrupt()
        _release_interrupts()
        rc = main()
        done = True
    except KeyboardInterrupt:
        if not done:
            print(_interrupted_message(), file=sys.stderr)
    finally:
        for sig in INTERRUPTS:
            try:
                signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError, KeyboardInterrupt):  # pragma: no cover
                pass
    _reset_unhandled_interrupt_flag()
    try:
        sys.stdout.flush()
    except (BrokenPipeError, OSError):
        pass
    sys.exit(rc)


if __name__ == "__main__":
    console()
