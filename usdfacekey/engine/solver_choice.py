"""Which sparse factorization the engine uses, from ``USDFACEKEY_SOLVER`` (light: no scipy import).

"auto" (default): CHOLMOD (scikit-sparse, an optional dependency) when it is
installed, else scipy's SuperLU; "superlu" or "cholmod" force one. Anything
else, or "cholmod" without scikit-sparse, is a usage error of the command
line (checked before any work, like ``USDFACEKEY_THREADS``).
"""

from __future__ import annotations

import os
from importlib.util import find_spec

#: The environment variable.
SOLVER_VARIABLE = "USDFACEKEY_SOLVER"
#: Backends ``engine.spd.factor_spd`` can use.
SOLVER_BACKENDS = ("superlu", "cholmod")


def cholmod_installed() -> bool:
    return find_spec("sksparse") is not None


def requested_solver(auto: str = "cholmod") -> str:
    """The backend to use: ``USDFACEKEY_SOLVER``, or ``auto`` (CHOLMOD if installed, else SuperLU)."""
    value = os.environ.get(SOLVER_VARIABLE, "").strip().lower() or "auto"
    if value == "auto":
        return auto if auto != "cholmod" or cholmod_installed() else "superlu"
    if value not in SOLVER_BACKENDS:
        raise ValueError(f"{SOLVER_VARIABLE} must be auto, superlu or cholmod, got {value!r}")
    if value == "cholmod" and not cholmod_installed():
        raise ValueError(f"{SOLVER_VARIABLE}=cholmod needs scikit-sparse (pip install scikit-sparse)")
    return value
