"""A batch's mapped solves are grouped as a job alone would group them, not by the memory share of
the thread it runs on: CHOLMOD's solution of a column depends (by a few ulps on OpenBLAS) on how many
columns its call has, so a grouping by share made a batch run beside another (``generate``) differ
from the same batch run alone (a batch worker's single thread)."""

import numpy as np
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine import method, parallel
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import apply_fitted, fit_training
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import TransferSolver

TRAINING = ("e0", "e1")


class _ColumnCountSensitive:
    """A factor whose solution depends on its call's column count, as CHOLMOD's does (exaggerated
    to ~1e-12 relative so that any regrouping shows)."""

    many_columns = True

    def __init__(self, factor):
        self._factor = factor
        self.widths = []

    def solve(self, b):
        b = np.asarray(b, dtype=np.float64)
        width = 1 if b.ndim == 1 else b.shape[1]
        self.widths.append(width)
        return self._factor.solve(b) * (1.0 + width * 2.0 ** -40)


def _job():
    points, counts, indices = grid_patch(14, 15)
    tris = TriangleMesh.from_polygons(points, counts, indices).triangles
    target = smooth_warp(points, 0.2)
    rng = np.random.default_rng(3)
    names = [f"e{e}" for e in range(6)]
    offsets = np.stack([bump_offsets(points, np.append(rng.uniform(-0.5, 0.5, 2), 0.0), 0.35,
                                     rng.normal(size=3) * 0.1) for _ in names])
    training = {n: 1.2 * smooth_warp(points + offsets[i], 0.2) - 1.2 * target for i, n in enumerate(names)
                if n in TRAINING}
    return target, tris, points, offsets, names, training


def test_mapped_solves_do_not_depend_on_the_memory_share(monkeypatch):
    target, tris, points, offsets, names, training = _job()
    solver = TransferSolver(target, tris)
    sensitive = _ColumnCountSensitive(solver._lu)
    solver._lu = sensitive
    # Gradients of two expressions per chunk alone, one beside another batch: the share changes
    # how many are blended at once.
    monkeypatch.setattr(method, "_CHUNK_BYTES", 2 * 72 * len(tris))
    assert [len(b) for b in method._batches(4, len(tris))] == [2, 2]
    options = MethodOptions.published()
    train_names = [n for n in names if n in training]
    fitted = fit_training(target, tris, points, tris, offsets[:len(train_names)], train_names, training,
                          options=options, solver=solver)

    def apply(_):
        sensitive.widths.clear()
        result = apply_fitted(fitted, target, tris, points, tris, offsets, names, training)
        return result.offsets, list(sensitive.widths)
    alone, alone_widths = apply(None)
    beside, beside_widths = parallel._side_by_side(apply, 2)(None)
    assert parallel.side_by_side() == 1
    assert alone_widths == beside_widths
    assert alone.tobytes() == beside.tobytes()
    # The four generated shapes' mapped solves are two calls of 6 columns (the groups a job alone
    # blends at once) either way.
    assert alone_widths.count(6) >= 2
