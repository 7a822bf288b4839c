"""A cached correspondence is input like any other: its arrays are checked before use.

The cache key (``engine.correspondence.content_key``) says which inputs a
cache belongs to, but not that its arrays are sound: a file edited with the
key kept (indices shifted out of range, NaN, rows of weights summing past 1)
would crash scipy or the solver. :func:`cache_problem` checks every array of
``Correspondence.to_arrays()`` against the sizes of the meshes at hand before
any sparse matrix is built; a cache with a problem is recomputed (with a
warning), never trusted.

Pure numpy (no pxr, no scipy).
"""

from __future__ import annotations

import json

import numpy as np

#: Row sums of the triangle and vertex maps may exceed 1 by this much (float32/64
#: rounding of barycentric weights that sum to 1).
ROW_SUM_SLACK = 1e-6

#: Statistics the jobs read from a correspondence (progress lines, the JSON summary).
STATS_USED = ("coverage", "fit_mean", "fit_p95", "marker_rms")
STATS_OPTIONAL = ("markers_used", "seconds")


def _numeric(a, kind="f") -> bool:
    """A plain numeric array (no objects, no strings); ``kind`` "f" allows ints and bools too."""
    return isinstance(a, np.ndarray) and a.dtype.kind in ("biuf" if kind == "f" else "iu")


def _csr_problem(arrays, prefix, rows, cols) -> str | None:
    data, indices, indptr, shape = (arrays.get(f"{prefix}_{k}") for k in ("data", "indices", "indptr", "shape"))
    if not all(_numeric(a) for a in (data, indices, indptr, shape)):
        return f"{prefix} map is missing or not numeric"
    if shape.shape != (2,) or tuple(int(v) for v in shape) != (rows, cols):
        return f"{prefix} map has shape {tuple(shape.tolist())}, expected {(rows, cols)}"
    if indices.dtype.kind not in "iu" or indptr.dtype.kind not in "iu":
        return f"{prefix} map indices are not integers"
    if data.ndim != 1 or indices.ndim != 1 or indptr.shape != (rows + 1,) or len(data) != len(indices):
        return f"{prefix} map arrays have inconsistent lengths"
    if indptr[0] != 0 or indptr[-1] != len(indices) or np.any(np.diff(indptr) < 0):
        return f"{prefix} map row pointers are not a valid CSR layout"
    if len(indices) and (indices.min() < 0 or indices.max() >= cols):
        return f"{prefix} map column indices are out of range [0, {cols})"
    if not np.all(np.isfinite(data)) or np.any(data < 0):
        return f"{prefix} map weights are negative or not finite"
    sums = np.add.reduceat(data.astype(np.float64), indptr[:-1]) if len(data) else np.zeros(rows)
    sums = np.where(np.diff(indptr) > 0, sums, 0.0)    # reduceat repeats a value on empty rows
    if np.any(sums > 1 + ROW_SUM_SLACK):
        return f"{prefix} map rows sum to more than 1"
    return None


def cache_problem(arrays: dict, source_points: int, source_triangles: int, target_points: int,
                  target_triangles: int) -> str | None:
    """What is wrong with the cached ``arrays`` (``Correspondence.to_arrays()`` names) for meshes
    of these sizes, or None when they are sound.

    Checked: every array present and numeric; similarity scale finite and > 0, rotation (3, 3)
    and translation (3,) finite; ``deformed_source (n_s, 3)`` finite; ``covered_triangles (m_t,)``,
    ``covered_vertices (n_t,)``, ``vertex_fade (n_t,)`` in [0, 1]; the triangle map ``(m_t, m_s)``
    and the vertex map ``(n_t, n_s)`` valid CSR with column indices in range, weights finite,
    non-negative, rows summing to at most 1; ``stats_json`` a JSON object.
    """
    n_s, m_s, n_t, m_t = (int(v) for v in (source_points, source_triangles, target_points, target_triangles))
    expected = {"similarity_scale": (), "similarity_rotation": (3, 3), "similarity_translation": (3,),
                "similarity_reflected": (), "deformed_source": (n_s, 3), "covered_triangles": (m_t,),
                "covered_vertices": (n_t,), "vertex_fade": (n_t,)}
    for name, shape in expected.items():
        a = arrays.get(name)
        if not _numeric(a):
            return f"'{name}' is missing or not numeric"
        if a.shape != shape:
            return f"'{name}' has shape {a.shape}, expected {shape}"
        if not np.all(np.isfinite(a)):
            return f"'{name}' holds NaN or infinite values"
    if not float(arrays["similarity_scale"]) > 0:
        return "similarity scale is not positive"
    rotation = np.asarray(arrays["similarity_rotation"], dtype=np.float64)
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6:
        return "similarity rotation is not a rotation"
    fade = arrays["vertex_fade"]
    if np.any(fade < 0) or np.any(fade > 1):
        return "vertex_fade is outside [0, 1]"
    for flag in ("covered_triangles", "covered_vertices"):
        if not np.all((arrays[flag] == 0) | (arrays[flag] == 1)):
            return f"'{flag}' is not boolean"
    for prefix, rows, cols in (("triangles", m_t, m_s), ("vertices", n_t, n_s)):
        problem = _csr_problem(arrays, prefix, rows, cols)
        if problem:
            return problem
    stats = arrays.get("stats_json")
    try:
        parsed = json.loads(str(stats)) if isinstance(stats, np.ndarray) and stats.dtype.kind == "U" else None
    except (ValueError, RecursionError):
        parsed = None
    if not isinstance(parsed, dict):
        return "'stats_json' is not a JSON object"
    for k in STATS_USED:
        v = parsed.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            return f"statistic '{k}' is missing or not a finite number"
    for k in STATS_OPTIONAL:
        v = parsed.get(k, 0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or abs(v) > 1e12:
            return f"statistic '{k}' is not a finite number"
    key = arrays.get("key")
    if not isinstance(key, np.ndarray) or key.dtype.kind != "U" or key.shape != ():
        return "'key' is not a string"
    return None
