"""The default job's per-batch geometry stages on a big mesh, in process (issue 13).

    PYTHONPATH=. python benchmarks/bench_transfer_stages.py [--rounds 2] [--repeat 2]

Builds ``bench_scaling``'s job (the ICT face of ../shared/data subdivided
``--rounds`` times: 148k points, 295k triangles at 2; the warped target) and
times, single-threaded is the fair setting (``USDFACEKEY_THREADS=1
OPENBLAS_NUM_THREADS=1``), what the default 148k job does per batch: the plain
transfer with flip repair of its 45 generated shapes in 12 batches of 4
(``method.plain_transfer`` on one solver, as ``apply_fitted`` calls it), then
the flip masks the guards take of those batches (``metrics.flipped_triangles``),
the fold checks (``flips.folded_triangles``) and the batches' source gradients
(``gradients.gradient_components``). Prints every run's seconds and the
median per stage, and a SHA-1 of the transferred offsets so that two trees can
be compared for identical results. Report the load (``uptime``) with the figures.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_memory import TRAINING, read_regions, read_source, subdivide_quads  # noqa: E402
from bench_scaling import job  # noqa: E402

from usdfacekey.engine.flips import folded_triangles  # noqa: E402
from usdfacekey.engine.gradients import gradient_components, inverse_frames  # noqa: E402
from usdfacekey.engine.method import plain_transfer  # noqa: E402
from usdfacekey.engine.metrics import flipped_triangles  # noqa: E402
from usdfacekey.engine.transfer import TransferSolver  # noqa: E402

BATCH = 4


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="subdivision rounds (2: 148k points)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of every stage (the median is kept)")
    args = ap.parse_args(argv)
    points, quads, names, offsets, _ = read_source()
    region_names, face_regions = read_regions()
    for _ in range(args.rounds):
        points, quads, offsets = subdivide_quads(points, quads, offsets)
        face_regions = np.tile(face_regions, 4)
    target, tri, source, off, names, *_ = job(points, quads, names, offsets, region_names, face_regions)
    todo = [i for i, name in enumerate(names) if name not in TRAINING]
    batches = [todo[s:s + BATCH] for s in range(0, len(todo), BATCH)]
    solver = TransferSolver(target, tri)
    inverse = inverse_frames(source, tri)
    runs = {"transfer": [], "flipped": [], "folded": [], "gradients": []}
    for _ in range(args.repeat):
        start = time.perf_counter()
        transferred = [plain_transfer(solver, source, tri, off[b])[0] for b in batches]
        runs["transfer"].append(time.perf_counter() - start)
        start = time.perf_counter()
        for shapes in transferred:
            flipped_triangles(target, tri, shapes)
        runs["flipped"].append(time.perf_counter() - start)
        start = time.perf_counter()
        for shapes in transferred:
            folded_triangles(target, tri, shapes)
        runs["folded"].append(time.perf_counter() - start)
        start = time.perf_counter()
        for b in batches:
            gradient_components(inverse, source[None] + off[b], tri)
        runs["gradients"].append(time.perf_counter() - start)
    print(json.dumps({"points": len(target), "triangles": len(tri), "batches": len(batches),
                      "runs": {k: [round(t, 2) for t in v] for k, v in runs.items()},
                      "median": {k: round(float(np.median(v)), 2) for k, v in runs.items()},
                      "offsets_sha1": hashlib.sha1(np.concatenate(transferred).tobytes()).hexdigest()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
