"""The command's BLAS threads: one, unless the user set ``OPENBLAS_NUM_THREADS``.

The engine spreads its work over the cores itself (``engine.parallel``: its threads, and a job's
batches side by side), so the threads of numpy's and scipy's bundled OpenBLAS only compete with
it: their callers wait on them and they spin on the cores the engine's other threads need. On
the 148k-point job (2 cores) one BLAS thread gave the same layer with 52.5-52.8 s of user CPU
instead of 70.3-71.2 s and ``timings.generate`` 49.1 / 54.8 s instead of 55.2 / 73.4 s (alternating
runs under load ~3-4); on a quiet machine the two are level within the noise (README, "Speed").

OpenBLAS reads the variable when it is loaded, so ``prefer_one_blas_thread`` runs before
anything imports numpy (``cli.entry``, ``python -m usdfacekey.cli.main``); a program that
calls the Python API sets the variable itself, before its own first numpy import.
"""

import os

#: The variable OpenBLAS (numpy's, scipy's and Debian's) reads for its thread count.
BLAS_THREADS_VARIABLE = "OPENBLAS_NUM_THREADS"


def prefer_one_blas_thread() -> None:
    """``OPENBLAS_NUM_THREADS=1`` for this process and its workers, unless already set."""
    os.environ.setdefault(BLAS_THREADS_VARIABLE, "1")
