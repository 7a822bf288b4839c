"""The transfer's factorization backends at 1x, 4x, 16x points: which one ``engine.spd`` should use.

    PYTHONPATH=. python benchmarks/bench_solver.py [--rounds 2] [--solves 60]

The reduced cotangent Laplacian of ``TransferSolver`` on the ICT face
subdivided 0, 1, 2 times (9k, 37k, 148k points; ``bench_memory.subdivide_quads``)
is factored by every available backend: scipy SuperLU with the ordering
``engine.spd`` picks (minimum degree up to 50k unknowns, COLAMD above),
and CHOLMOD (scikit-sparse, optional) when installed. Each then does
``--solves`` 3-column solves (one per expression, as the transfer does;
about what the default method does on 53 shapes with 8 training shapes).
Prints seconds per factorization, per solve and in total, and the largest
difference between the backends' solutions (relative).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_memory import read_source, subdivide_quads, warp  # noqa: E402

from usdfacekey.engine import spd  # noqa: E402
from usdfacekey.engine.mesh import (  # noqa: E402
    TriangleMesh,
    degenerate_triangles,
    triangle_areas,
    vertex_components,
)
from usdfacekey.engine.transfer import gradient_operator  # noqa: E402


def laplacian_of(points, quads):
    """The matrix ``TransferSolver`` factors: ``D^T A D`` without one pinned vertex per component."""
    mesh = TriangleMesh.from_polygons(points, np.full(len(quads), 4), quads.ravel())
    rest = warp(points)[0]
    degenerate = degenerate_triangles(rest, mesh.triangles)
    operator = gradient_operator(rest, mesh.triangles, degenerate)
    areas = np.tile(triangle_areas(rest, mesh.triangles) * ~degenerate, 3)
    lap = (operator.T @ sp.diags(areas) @ operator).tocsc()
    _, labels = vertex_components(mesh.triangles[~degenerate], len(rest))
    _, first = np.unique(labels, return_index=True)
    free = np.setdiff1d(np.arange(len(rest)), first)
    return lap[free][:, free].tocsc()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--solves", type=int, default=60)
    args = ap.parse_args(argv)
    points, quads, _, _, _ = read_source()
    backends = ["superlu"] + (["cholmod"] if spd._cholmod_cholesky is not None else [])
    rows = []
    for level in range(args.rounds + 1):
        if level:
            points, quads, _ = subdivide_quads(points, quads)
        lap = laplacian_of(points, quads)
        rhs = np.asfortranarray(np.random.default_rng(0).normal(size=(lap.shape[0], 3)))
        row = {"points": len(points), "unknowns": lap.shape[0]}
        solutions = {}
        for name in backends:
            os.environ[spd.SOLVER_VARIABLE] = name
            t = time.perf_counter()
            factor = spd.factor_spd(lap)
            factor_s = time.perf_counter() - t
            t = time.perf_counter()
            for _ in range(args.solves):
                x = factor.solve(rhs)
            solve_s = (time.perf_counter() - t) / args.solves
            solutions[name] = x
            row[name] = {"factor_s": round(factor_s, 3), "solve_ms": round(1000 * solve_s, 2),
                         "total_s": round(factor_s + args.solves * solve_s, 2)}
        if len(solutions) > 1:
            a, b = solutions["superlu"], solutions["cholmod"]
            row["max_relative_difference"] = float(np.abs(a - b).max() / np.abs(a).max())
        rows.append(row)
        print(json.dumps(row), flush=True)
    os.environ.pop(spd.SOLVER_VARIABLE, None)
    print(json.dumps({"backends": backends, "auto": spd.solver_backend(), "sizes": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
