"""Where ``batch``'s per-target tasks run: a local process pool or a Dask cluster.

Both run the task function they are given (``jobs.batch`` passes :func:`~usdfacekey.jobs.batch.run_target`) on the same
:class:`~usdfacekey.jobs.batch.TargetTask` values and hand each record back
to ``finished(index, record)`` (which returns True to stop: ``--fail-fast``),
so the report does not depend on the executor. No scheduling of our own
beyond keeping the local pool inside the machine's memory: Dask schedules
its cluster itself.

- ``local``: ``concurrent.futures.ProcessPoolExecutor`` (spawned processes:
  the engine's thread pools do not survive a fork) with as many workers as
  cores, fewer when the targets are few; a target is started only while the
  estimated memory of the running ones plus its own fits in the available
  memory (:func:`estimate_bytes`), so big targets do not run together; one
  worker runs the tasks in this process.
- ``dask``: ``dask.distributed.Client(scheduler)``; one task per target
  (``retries``: a task whose worker dies is run again elsewhere; Dask itself
  reschedules tasks of a lost worker). OUTDIR and the cache folder must be
  paths every worker can write (a shared file system), the inputs paths every
  worker can read.
"""

from __future__ import annotations

import multiprocessing
import os
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from pxr import Usd, UsdGeom

from ..errors import UsdFaceKeyError
from ..usdio.stage import choose_mesh
from .generate import BATCH_MEMORY_BYTES, BYTES_PER_EXPRESSION_TRIANGLE

#: Executors of ``batch --executor``.
EXECUTORS = ("local", "dask")
#: Resident memory of a worker before any target (Python, pxr, numpy, scipy), bytes.
BASE_BYTES = 400 << 20
#: Memory per target triangle besides the expression batches: the mesh, the
#: factorization and the correspondence (measured on the 295k-triangle benchmark
#: face: ~0.6 GiB of the peak did not scale with the batch size).
BYTES_PER_TRIANGLE = 2200
#: Share of the available memory the running targets may use together.
MEMORY_SHARE = 0.8
#: Times Dask runs a task again after its worker died.
DASK_RETRIES = 3


def available_bytes() -> int:
    """The memory available to new work (``MemAvailable``), else the physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def estimate_bytes(triangles: int, expressions: int = 64) -> int:
    """Peak memory of one target of ``triangles`` triangles (``jobs.generate``'s batch budget bounds
    the expressions' part: ``BYTES_PER_EXPRESSION_TRIANGLE`` per expression and triangle)."""
    batches = min(BATCH_MEMORY_BYTES, triangles * BYTES_PER_EXPRESSION_TRIANGLE * expressions)
    return BASE_BYTES + triangles * BYTES_PER_TRIANGLE + batches


def target_triangles(task) -> int:
    """Triangles of a target's face mesh (counts only; 0 when unreadable: the task will say why)."""
    try:
        stage = Usd.Stage.Open(task.spec.path, Usd.Stage.LoadNone if task.spec.no_payloads else Usd.Stage.LoadAll)
        prim = choose_mesh(stage, task.spec.path, task.spec.mesh)
        counts = UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get()
        return int(sum(max(0, c - 2) for c in counts)) if counts else 0
    except Exception:  # noqa: BLE001 - any problem is the task's to report
        return 0


def admits(running, need: int, budget: float, workers: int) -> bool:
    """Whether a target needing ``need`` bytes may start beside ``running`` (their needs): a free
    worker, and the memory of all within ``budget`` (a target alone always starts)."""
    if len(running) >= workers:
        return False
    return not running or sum(running) + need <= budget


def default_workers(count: int) -> int:
    return max(1, min(os.cpu_count() or 1, count))


def run_tasks(tasks, finished, run, lost, executor="local", scheduler=None, workers=None):
    """Run ``run(task) -> record`` for every task on ``executor``; ``finished(index, record) -> stop``;
    ``lost(task, message) -> record`` for a task that never came back."""
    if executor == "local":
        return run_local(tasks, finished, run, workers)
    if executor == "dask":
        if not scheduler:
            raise UsdFaceKeyError("--executor dask needs --scheduler tcp://HOST:PORT", code="usage")
        return run_dask(tasks, finished, run, lost, scheduler)
    raise UsdFaceKeyError(f"unknown executor '{executor}' (use {' or '.join(EXECUTORS)})", code="usage")


def _worker_init(threads: int):
    # The engine's threads share the cores with the other workers.
    os.environ["USDFACEKEY_THREADS"] = str(threads)


def run_local(tasks, finished, run, workers=None):
    """The tasks on a process pool of ``workers`` (default: the cores), inside the memory."""
    workers = default_workers(len(tasks)) if workers is None else max(1, int(workers))
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            if finished(task.index, run(task)):
                return
        return
    budget = MEMORY_SHARE * available_bytes()
    need = {t.index: estimate_bytes(target_triangles(t)) for t in tasks}
    threads = max(1, (os.cpu_count() or 1) // workers)
    pending = list(tasks)
    running = {}
    stop = False
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_worker_init, initargs=(threads,)) as pool:
        try:
            while (pending and not stop) or running:
                # Start what fits: the next target in order while the workers and the memory allow
                # (a target bigger than the budget runs alone).
                while pending and not stop and admits([need[t.index] for t in running.values()],
                                                      need[pending[0].index], budget, workers):
                    task = pending.pop(0)
                    running[pool.submit(run, task)] = task
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in done:
                    task = running.pop(fut)
                    record = fut.result()
                    stop = finished(task.index, record) or stop
        except BaseException:
            for fut in running:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)
            raise


def run_dask(tasks, finished, run, lost, scheduler):
    """The tasks as Dask tasks on the cluster of ``scheduler`` (``tcp://HOST:PORT`` or a ``Client``)."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise UsdFaceKeyError("--executor dask needs dask.distributed (pip install 'usdfacekey[dask]')",
                              code="dependency") from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError) as e:
        raise UsdFaceKeyError(f"cannot reach the Dask scheduler ({e})", file=str(scheduler),
                              code="usage") from None
    try:
        batch_id = uuid.uuid4().hex[:12]
        futures = {client.submit(run, task, key=f"usdfacekey-{batch_id}-{task.index}", pure=False,
                                 retries=DASK_RETRIES): task for task in tasks}
        pending = set(futures)
        for fut in as_completed(list(futures)):
            pending.discard(fut)
            task = futures[fut]
            try:
                record = fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. KilledWorker after the retries: this target failed
                record = lost(task, f"dask: {type(e).__name__}: {e}")
            if finished(task.index, record):
                client.cancel(list(pending))
                return
    finally:
        if own:
            client.close()
