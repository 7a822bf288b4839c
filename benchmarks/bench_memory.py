"""Peak memory of ``usdfacekey generate`` on a ~150k-point target (issue 6: < 4 GB).

    PYTHONPATH=. python benchmarks/bench_memory.py [--rounds 2] [--keep DIR | --assets DIR] [--method mapped]
                                                   [--one-thread]

Builds, in a temporary folder, a source and a target of the same topology by
subdividing ``../shared/data/ict_source.usdc`` (9409 points, 9230 quads)
twice with linear 1->4 quad subdivision (new points at edge midpoints and
face centres; the shapes' offsets are interpolated the same way): about
148k points and 147k quads (295k triangles). The source carries all 53 ICT
shapes; the target is a smoothly warped copy of the neutral carrying 8
training shapes (the source's, warped by the same map's Jacobian, i.e. a
character with its own proportions). Then it runs ``python -m usdfacekey.cli.main
generate SOURCE TARGET -o OUT --json`` for every shape in a child process and
reports the child's peak resident set size (``getrusage(RUSAGE_CHILDREN)``: the
largest single process), the peak of its process tree's summed PSS (sampled every
0.2 s from ``/proc``; what counts with the command's forked batch worker, which shares
most of its pages with the command), the wall time and the guards
of the JSON summary.

Result (2-core machine shared with other jobs, default mapped method with flip
repair, 45 shapes in 12 batches of 4, training fitted once, the style on a coarse
proxy of the mesh, ``engine/proxy.py``, the source offsets held once): with CHOLMOD
(scikit-sparse installed, "auto") 86.3 s wall and peak RSS 1.78 GiB at load ~1.2-1.3
(``--assets`` on the assets built once), after the blocked geometry passes, the flip repair
by component and the fit's and batches' repeated work done once (before them: 102.5 s and
1.94 GiB at load ~1.0-1.4; 120.9-127.4 s and 1.85-1.87 GiB at load ~1.6-3.0 before main's
locality-once and acting blend scores). Under the 4 GB limit
and the issue's 2 GiB; its goal of < 30 s is not met. (Earlier: 183.5-193.8 s, 2.37-2.42 GiB with CHOLMOD
and 193.7 s, 2.59 GiB with ``USDFACEKEY_SOLVER=superlu`` before the proxy; 3.00 GiB
and 128 s on a quiet machine before the style stage compared four models;
823 s before the engine streamed its expressions, solved the style field by
conjugate gradients and factored big meshes with COLAMD; without the
pipeline's batching the same job once passed 11.8 GB.) The JSON's
``solver`` says which factorization the big systems used. ``--assets DIR`` runs
on a ``source.usdc`` and ``target.usdc`` built before (``--keep DIR``) and only
reads them. ``--one-thread`` runs the job a second time with ``USDFACEKEY_THREADS=1`` and
adds ``one_thread`` (its wall, CPU and peak summed PSS), the speed-up of the threads over it
and the CPU budget of the goal (``GOAL_SECONDS`` times the cores): the work one thread does
is what the cores must share, so a job whose one-thread CPU is above the budget cannot meet
the goal on this machine by scheduling alone.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DATA = (REPO / ".." / "shared" / "data").resolve()
LIMIT_BYTES = 4 * 1024 ** 3
#: Issue 13's goal for the default method on the 148k-point target.
GOAL_SECONDS = 30.0
sys.path.insert(0, str(REPO))
from usdfacekey.engine.solver_choice import requested_solver  # noqa: E402 (light: no scipy)

TRAINING = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel",
            "mouthPucker", "mouthSmileLeft", "mouthSmileRight"]


def subdivide_quads(points, quads, fields=()):
    """One round of linear 1->4 subdivision of a quad mesh.

    Parameters
    ----------
    points : (n, 3)
    quads : (f, 4) int
    fields : sequence of (n, 3) arrays interpolated like the points (offsets)

    Returns
    -------
    points : (n + e + f, 3), quads : (4f, 4), fields : list of (n + e + f, 3)
    """
    n, f = len(points), len(quads)
    edges = np.stack([quads, np.roll(quads, -1, axis=1)], axis=2).reshape(-1, 2)   # (4f, 2)
    key = np.sort(edges, axis=1)
    uniq, inverse = np.unique(key[:, 0] * n + key[:, 1], return_inverse=True)
    ea, eb = uniq // n, uniq % n
    e = len(uniq)
    edge_id = (n + inverse).reshape(f, 4)          # midpoint of edge (q[i], q[i+1])
    face_id = n + e + np.arange(f)

    def lift(a):
        return np.concatenate([a, 0.5 * (a[ea] + a[eb]), a[quads].mean(axis=1)])

    new = []
    for i in range(4):
        new.append(np.stack([quads[:, i], edge_id[:, i], face_id, edge_id[:, (i - 1) % 4]], axis=1))
    return lift(points), np.concatenate(new), [lift(x) for x in fields]


def subdivided_style_pair(src, tgt, level):
    """The ICT source and a same-topology target (``shared_data.load_face`` faces) subdivided
    ``level`` times, with every source shape transferred: ``(target (n, 3), triangles (m, 3),
    triangle regions (m,), transfer (k, n, 3), artist (k, n, 3))``."""
    # Imported here: the benchmark's own process stays light (it measures its child's memory).
    from usdfacekey.engine.method import plain_transfer
    from usdfacekey.engine.transfer import TransferSolver
    points, target, triangles, regions, offsets, artist = subdivided_faces(src, tgt, level)
    solver = TransferSolver(target, triangles)
    transfer = np.concatenate([plain_transfer(solver, points, triangles, offsets[i:i + 8])[0]
                               for i in range(0, len(offsets), 8)])
    return target, triangles, regions, transfer, artist


def subdivided_faces(src, tgt, level):
    """A source and a same-topology target (``shared_data.load_face`` faces, quads) subdivided
    ``level`` times, their shapes interpolated the same way: ``(source points (n, 3), target
    points (n, 3), triangles (m, 3), triangle regions (m,), source offsets (k, n, 3), artist
    offsets (k, n, 3))``."""
    points, faces, offsets = src.points, src.indices.reshape(-1, 4), list(src.offsets)
    target, artist, regions = tgt.points, list(tgt.offsets), src.face_regions
    for _ in range(level):
        points, next_faces, offsets = subdivide_quads(points, faces, offsets)
        target, _, artist = subdivide_quads(target, faces, artist)
        faces, regions = next_faces, np.tile(regions, 4)
    triangles = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    return points, target, triangles, np.concatenate([regions, regions]), np.stack(offsets), np.stack(artist)


def warp(points):
    """A smooth, injective warp (wider lower face, narrower top) and its Jacobian per point."""
    c = points.mean(axis=0)
    scale = np.ptp(points, axis=0).max()
    y = (points[:, 1] - c[1]) / scale
    sx = 1.0 + 0.15 * np.tanh(-2 * y)              # x scaled by sx(y)
    out = points.copy()
    out[:, 0] = c[0] + (points[:, 0] - c[0]) * sx
    jac = np.zeros((len(points), 3, 3))
    jac[:, 0, 0] = sx
    jac[:, 0, 1] = (points[:, 0] - c[0]) * 0.15 * (-2 / scale) / np.cosh(-2 * y) ** 2
    jac[:, 1, 1] = 1
    jac[:, 2, 2] = 1
    return out, jac


def read_source():
    from pxr import Usd, UsdGeom, UsdSkel
    stage = Usd.Stage.Open(str(DATA / "ict_source.usdc"))
    prim = stage.GetPrimAtPath("/IctFace/Geom/Face")
    mesh = UsdGeom.Mesh(prim)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    assert (counts == 4).all()
    quads = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 4)
    binding = UsdSkel.BindingAPI(prim)
    names = list(binding.GetBlendShapesAttr().Get())
    offsets = []
    for t in binding.GetBlendShapeTargetsRel().GetTargets():
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(t))
        d = np.zeros_like(points)
        d[np.array(bs.GetPointIndicesAttr().Get())] = np.array(bs.GetOffsetsAttr().Get())
        offsets.append(d)
    return points, quads, names, offsets, UsdGeom.GetStageMetersPerUnit(stage)


def read_regions():
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(str(DATA / "ict_source.usdc"))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/IctFace/Geom/Face")).GetPrimvar("faceRegion")
    return list(pv.Get()), np.array(pv.GetIndices())


def build(folder, rounds=2):
    points, quads, names, offsets, mpu = read_source()
    region_names, face_regions = read_regions()
    for _ in range(rounds):
        points, quads, offsets = subdivide_quads(points, quads, offsets)
        face_regions = np.tile(face_regions, 4)      # child i of face f is at i*f + f
    tpoints, jac = warp(points)
    toffsets = [np.einsum("nij,nj->ni", jac, offsets[names.index(t)]) for t in TRAINING]
    src = os.path.join(folder, "source.usdc")
    tgt = os.path.join(folder, "target.usdc")
    # The sample assets' writer: the shared data's layout (SkelRoot, Skel, Anim, sparse offsets).
    sys.path.insert(0, str(REPO / "sample_assets"))
    from make_samples import write_character
    write_character(src, "Source", mpu, points, quads, dict(zip(names, offsets)))
    write_character(tgt, "Target", mpu, tpoints, quads, dict(zip(TRAINING, toffsets)),
                    regions=face_regions, region_names=region_names)
    return src, tgt, len(points), len(quads), len(names)


def asset_counts(path):
    """Points, faces and shapes of the first mesh of an asset ``build`` wrote."""
    from pxr import Usd, UsdGeom, UsdSkel
    stage = Usd.Stage.Open(path)
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    mesh = UsdGeom.Mesh(prim)
    names = UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get() or []
    return len(mesh.GetPointsAttr().Get()), len(mesh.GetFaceVertexCountsAttr().Get()), len(names)


def _tree_pss_bytes(root: int) -> int:
    """Summed PSS (``/proc/PID/smaps_rollup``) of ``root`` and its descendants: pages shared by a
    forked worker and its parent are counted once, split between them."""
    total, pids = 0, [root]
    while pids:
        pid = pids.pop()
        try:
            with open(f"/proc/{pid}/task/{pid}/children") as f:
                pids.extend(int(child) for child in f.read().split())
            with open(f"/proc/{pid}/smaps_rollup") as f:
                total += next(int(line.split()[1]) for line in f if line.startswith("Pss:")) * 1024
        except (OSError, StopIteration, ValueError):
            continue                    # the process ended meanwhile
    return total


def watch_memory(proc, interval: float = 0.2):
    """``(stdout, stderr, peak)``: ``proc``'s output once it ends and the peak of its process tree's
    summed PSS sampled every ``interval`` seconds (None where ``/proc`` has no ``smaps_rollup``).
    ``ru_maxrss`` is the largest single process's peak: with the command's forked batch worker
    (``parallel.forked_pieces``) it would leave the worker's share out."""
    import threading
    out = {}
    reader = threading.Thread(target=lambda: out.update(zip(("stdout", "stderr"), proc.communicate())))
    reader.start()
    peak = None if not os.path.exists(f"/proc/{os.getpid()}/smaps_rollup") else 0
    while reader.is_alive():
        if peak is not None:
            peak = max(peak, _tree_pss_bytes(proc.pid))
        reader.join(interval)
    return out.get("stdout", ""), out.get("stderr", ""), peak


def run_job(src, tgt, out, method, extra_env=None) -> dict:
    """One ``generate`` child on ``src`` / ``tgt``: its wall and CPU time, its peak RSS (``ru_maxrss``:
    the largest child of this process so far) and summed PSS, and its JSON ``summary``."""
    if os.path.exists(out):
        os.remove(out)
    env = dict(os.environ, PYTHONPATH=str(REPO), **(extra_env or {}))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "usdfacekey.cli.main", "generate", src, tgt, "-o", out,
                             "--method", method, "--json"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    stdout, stderr, peak_pss = watch_memory(proc)
    wall = time.perf_counter() - t
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    peak = usage.ru_maxrss * 1024     # kB on Linux
    if proc.returncode != 0:
        print(stderr, file=sys.stderr)
        raise SystemExit(f"generate failed with exit code {proc.returncode}")
    return {"peak_rss_bytes": peak, "peak_rss_gib": round(peak / 1024 ** 3, 3),
            "peak_pss_bytes": peak_pss, "peak_pss_gib": None if peak_pss is None else round(peak_pss / 1024 ** 3, 3),
            "wall_seconds": round(wall, 1),
            # The job's CPU (its process and any forked worker): on a shared host whose speed moves
            # between runs, with the wall time it tells how much of a change is arithmetic.
            "cpu_user_seconds": round(usage.ru_utime - before.ru_utime, 1),
            "cpu_system_seconds": round(usage.ru_stime - before.ru_stime, 1),
            "summary": json.loads(stdout)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="subdivision rounds (2: ~148k points)")
    ap.add_argument("--method", default="mapped", choices=["mapped", "transfer"])
    ap.add_argument("--keep", help="build the assets in this folder and keep them")
    ap.add_argument("--assets", help="use the source.usdc and target.usdc already built in this folder "
                                     "(read only; the output goes to a temporary folder)")
    ap.add_argument("--one-thread", action="store_true",
                    help="run the job again with USDFACEKEY_THREADS=1 and compare its CPU with the goal's budget")
    args = ap.parse_args(argv)
    folder = args.keep or tempfile.mkdtemp(prefix="usdfacekey-bench-")
    os.makedirs(folder, exist_ok=True)
    t = time.perf_counter()
    if args.assets:
        src, tgt = os.path.join(args.assets, "source.usdc"), os.path.join(args.assets, "target.usdc")
        n, f, k = asset_counts(src)
        print(f"using {src}, {tgt}: {n} points, {f} quads", flush=True)
    else:
        src, tgt, n, f, k = build(folder, args.rounds)
        print(f"built {n} points, {f} quads ({2 * f} triangles), {k} source shapes, "
              f"{len(TRAINING)} training shapes in {time.perf_counter() - t:.1f} s", flush=True)
    out = os.path.join(folder, "out.usdc")
    job = run_job(src, tgt, out, args.method)
    summary = job.pop("summary")
    peak = job["peak_rss_bytes"]       # the largest child so far: read before any second run
    result = {"points": n, "triangles": 2 * f, "source_shapes": k, "solver": requested_solver(),
              "generated": len(summary["generated"]), "method": args.method, **job,
              "timings": summary["timings"],
              "guards": summary["guards"], "limit_gib": 4,
              "within_limit": max(peak, job["peak_pss_bytes"] or 0) < LIMIT_BYTES}
    if args.one_thread:
        # Without its ru_maxrss, which is the largest child of both runs.
        single = {key: value for key, value in run_job(src, tgt, out, args.method, {"USDFACEKEY_THREADS": "1"}).items()
                  if not key.startswith("peak_rss")}
        single_summary = single.pop("summary")
        result["one_thread"] = {**single, "generate_seconds": single_summary["timings"].get("generate"),
                                # the threads change no number: the same guards
                                "same_guards": single_summary["guards"] == summary["guards"]}
        cpu = single["cpu_user_seconds"] + single["cpu_system_seconds"]
        result["thread_speedup"] = round(single["wall_seconds"] / max(job["wall_seconds"], 1e-9), 2)
        result["goal_cpu_budget_seconds"] = round(GOAL_SECONDS * (os.cpu_count() or 1), 1)
        result["one_thread_cpu_over_budget"] = round(cpu / result["goal_cpu_budget_seconds"], 2)
    print(json.dumps(result, indent=2))
    if not args.keep:
        import shutil
        shutil.rmtree(folder, ignore_errors=True)
    return 0 if result["within_limit"] else 1


if __name__ == "__main__":
    sys.exit(main())
