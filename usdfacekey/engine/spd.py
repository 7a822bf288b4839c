"""Sparse symmetric positive definite solves: one direct factorization, or CG.

``factor_spd`` is for a matrix solved many times (the transfer's Laplacian,
the correspondence fit): SuperLU in symmetric mode without pivoting. Its
fill-reducing ordering depends on the size; measured (factor / 3-column
solve; for the correspondence, all its factorizations):

=============================  =========================  ======================
matrix                         minimum degree of A^T + A  column approximate m.d.
=============================  =========================  ======================
Laplacian, 9,409 points        24 ms / 1.1 ms             35 ms / 1.6 ms
Laplacian, 37,280 points       486 ms / 12.0 ms           244 ms / 11.6 ms
Laplacian, 148,402 points      6.4 s / 76 ms              2.8 s / 85 ms
correspondence, 27,820 rows    2.7 s                      5.0 s
=============================  =========================  ======================

CHOLMOD (scikit-sparse, optional; ``USDFACEKEY_SOLVER``) against SuperLU on the
same Laplacians: see ``CHOLMOD_MIN_UNKNOWNS`` ("auto" uses it above 30k unknowns).

``solve_spd`` is for a system solved once and well conditioned (a diagonal
plus a smoothness Laplacian, as in the style fit): Jacobi-preconditioned
conjugate gradients, 0.15 s where a factorization takes 2.5 s on the
148k-point face, with a direct factorization when CG does not converge.
"""

from __future__ import annotations

import os

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .solver_choice import SOLVER_VARIABLE, requested_solver  # noqa: F401 (SOLVER_VARIABLE: re-exported)

try:   # optional: CHOLMOD (scikit-sparse), a supernodal Cholesky
    from sksparse.cholmod import cholesky as _cholmod_cholesky
except ImportError:   # the scipy path is the fallback
    _cholmod_cholesky = None


#: Above this many unknowns the column ordering (COLAMD) is used: it factors
#: big meshes faster (see the table above; the crossover depends on the matrix).
MINIMUM_DEGREE_LIMIT = 50000

#: What "auto" picks when scikit-sparse is installed (measured: see the module docstring).
SOLVER_AUTO_PREFERS = "cholmod"
#: "auto" uses CHOLMOD above this many unknowns. ``benchmarks/bench_solver.py`` (load ~2.7,
#: factor / 3-column solve): 9,409 points 25 ms / 1.2 ms SuperLU against 19-25 ms / 1.6 ms
#: CHOLMOD; 37,280 points 0.56 s / 12.4 ms against 0.08-0.11 s / 6.8 ms; 148,402 points
#: 2.4 s / 78-83 ms against 0.52-0.55 s / 44-67 ms. SuperLU's solve grows 10x from 9k to 37k
#: points (CHOLMOD's 4.3x), which broke the transfer's n log n scaling at 37k when "auto" kept
#: SuperLU up to 50k unknowns. 30k: from 37k points on CHOLMOD; the usual face meshes (9k-20k)
#: and the shared pair's correspondence (27,820 unknowns) keep SuperLU's exact results.
CHOLMOD_MIN_UNKNOWNS = 30000

#: Relative residual at which conjugate gradients stop.
CG_TOLERANCE = 1e-12


def solver_backend() -> str:
    """The factorization ``factor_spd`` uses for big systems ("superlu" or "cholmod"; see
    ``engine.solver_choice``; "auto" keeps SuperLU up to ``CHOLMOD_MIN_UNKNOWNS``)."""
    backend = requested_solver(SOLVER_AUTO_PREFERS)
    return backend if _cholmod_cholesky is not None else "superlu"


def _use_cholmod(unknowns: int) -> bool:
    """CHOLMOD for this system: when forced (``USDFACEKEY_SOLVER=cholmod``), or by "auto" above
    ``CHOLMOD_MIN_UNKNOWNS`` (below, SuperLU's results are kept bit for bit)."""
    value = os.environ.get(SOLVER_VARIABLE, "").strip().lower() or "auto"
    return value == "cholmod" or (value == "auto" and unknowns > CHOLMOD_MIN_UNKNOWNS)


class _Cholmod:
    """A CHOLMOD factor with SuperLU's ``.solve(b)`` (b (n,) or (n, c)); solving many columns at
    once is faster per column (``many_columns``), unlike SuperLU's."""

    many_columns = True

    def __init__(self, matrix):
        self._factor = _cholmod_cholesky(matrix)

    def solve(self, b):
        return self._factor(np.asarray(b, dtype=np.float64))


def factor_spd(matrix: sp.spmatrix):
    """Factorization of a symmetric positive definite sparse matrix (``.solve(b)``): SuperLU, or
    CHOLMOD when ``solver_backend()`` says so."""
    matrix = sp.csc_matrix(matrix)
    if _cholmod_cholesky is not None and _use_cholmod(matrix.shape[0]):
        return _Cholmod(matrix)
    ordering = "MMD_AT_PLUS_A" if matrix.shape[0] <= MINIMUM_DEGREE_LIMIT else "COLAMD"
    return spla.splu(matrix, permc_spec=ordering, diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def solve_spd(matrix: sp.spmatrix, rhs: np.ndarray) -> np.ndarray:
    """``matrix^-1 rhs`` for a symmetric positive definite sparse matrix and ``(n,)`` right-hand side."""
    matrix = sp.csr_matrix(matrix)
    rhs = np.asarray(rhs, dtype=np.float64)
    diagonal = matrix.diagonal()
    if np.all(diagonal > 0) and np.any(rhs):
        solution, info = spla.cg(matrix, rhs, rtol=CG_TOLERANCE, atol=0.0, maxiter=10 * int(np.sqrt(len(rhs))) + 100,
                                 M=sp.diags(1.0 / diagonal))
        if info == 0 and np.all(np.isfinite(solution)):
            return solution
    return factor_spd(matrix).solve(rhs)
