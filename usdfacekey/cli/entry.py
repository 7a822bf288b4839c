"""The ``usdfacekey`` console script's module (and ``python -m usdfacekey.cli``'s).

Its first line holds SIGINT/SIGTERM, before the command's modules are imported, so that a
Ctrl-C during those imports waits for :func:`~usdfacekey.cli.main.console`, which releases
them once it can turn them into a clean interrupt (exit 130, no traceback). Import it only to
run the command: the signals stay held until ``console()`` runs. It also sets the command's
BLAS threads (``cli.blas``) before numpy is loaded.
"""

import signal

if hasattr(signal, "pthread_sigmask"):
    signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGINT, signal.SIGTERM))

from .blas import prefer_one_blas_thread  # noqa: E402 - light: before numpy is imported

prefer_one_blas_thread()

from .main import console  # noqa: E402 - after the hold, on purpose

__all__ = ["console"]
