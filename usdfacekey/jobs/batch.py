"""The ``batch`` job: one source, many targets, the same layer ``generate`` writes for each.

``run_batch(manifest, outdir)`` plans one :class:`TargetTask` per target and
runs them on an executor (``jobs.executors``: a local process pool or a Dask
cluster); every task is :func:`run_target`, a plain function of picklable
data, so that the report is the same whichever executor ran it.

- Per target it does what ``usdfacekey generate`` does (preflight, read,
  correspond, generate, author, atomic save), so the layer is byte-identical
  to a ``generate`` run of the same target to the same path.
- Source-only work (opening, checking the hash and reading the source) is done
  once per worker process and reused by every target that process runs
  (``_SOURCES``); the correspondence is cached per content key (source, target,
  markers, parameters) in one shared folder (``OUTDIR/.facekey-cache`` by
  default), reused across the batch and across runs.
- Resume: a target whose output exists, was written by usdfacekey and records
  the same sha256 for every input (and the same method) is skipped; ``force``
  redoes it. Outputs are saved atomically (temporary file, rename): an
  interrupted batch leaves every finished output valid and no partial one.
- A failing target becomes a ``failed`` record with its one-line error; the
  others go on (unless ``fail_fast``).
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field

from .. import __version__
from ..errors import Diagnostics, UsdFaceKeyError
from ..files import guard_plain_output, remove_stale_temps, write_output
from ..usdio.character import parse_roles
from ..usdio.provenance import read_provenance
from ..usdio.read import file_sha256, read_character
from ..usdio.safety import guard_output
from ..usdio.stage import open_stage
from ..usdio.validate import preflight
from ..usdio.weights import weights_file
from ..usdio.write import save_layer
from .executors import run_tasks
from .generate import run as run_job
from .manifest import Manifest, TargetSpec

#: The report's file name in OUTDIR.
REPORT_NAME = "report.json"
#: Default correspondence cache folder in OUTDIR (shared by every target and run).
CACHE_FOLDER = ".facekey-cache"
#: Guards whose non-zero value flags a target in the report's ``quality`` list.
FLAGGED_GUARDS = ("non_finite_shapes", "flips_remaining", "flips_after_guard", "invalid_mappings",
                  "gated_shapes")
#: Below this share of non-rest faces covered by the correspondence a target is flagged.
LOW_COVERAGE = 0.9
#: Statuses of a target record.
STATUSES = ("ok", "skipped", "failed", "not_run")


@dataclass(frozen=True)
class TargetTask:
    """Everything one target's job needs (plain data: sent to worker processes and Dask workers)."""

    index: int
    spec: TargetSpec
    source: str
    source_mesh: str | None
    source_sha256: str
    outdir: str
    cache_dir: str | None
    manifest_dir: str
    force: bool = False
    #: Every input of the batch (the manifest, the source, each target's files): no output may be one.
    protected: tuple = ()

    @property
    def output(self) -> str:
        return os.path.join(self.outdir, self.spec.output_name())


@dataclass
class BatchResult:
    """What :func:`run_batch` returns: the report (as written) and the exit status."""

    report: dict
    failed: int = 0
    records: list = field(default_factory=list)


# --- one target ---------------------------------------------------------------------------------

#: Per process: ``(source path, mesh, sha256, payloads) -> (stage, Character, warnings)``.
_SOURCES: dict = {}
_SOURCES_LOCK = threading.Lock()


def _source(task: TargetTask):
    """The source stage and Character of this process, read once (the source-only work)."""
    key = (task.source, task.source_mesh, task.source_sha256, not task.spec.no_payloads, task.spec.roles)
    with _SOURCES_LOCK:
        if key not in _SOURCES:
            _SOURCES.clear()     # one source per batch: keep at most one in memory
            diag = Diagnostics()
            stage = open_stage(task.source, "source", not task.spec.no_payloads).stage
            char = read_character(stage, mesh_path=task.source_mesh, diagnostics=diag, role="source",
                                  read_regions=False, roles=parse_roles(task.spec.roles))
            _SOURCES[key] = (stage, char, list(diag.warnings))
        return _SOURCES[key]


def input_hashes(task: TargetTask) -> dict:
    """sha256 of every input file of a target: ``{"source", "target"[, "markers"][, "weights"]}``."""
    spec = task.spec
    out = {"source": task.source_sha256, "target": file_sha256(spec.path)}
    if spec.markers:
        out["markers"] = file_sha256(spec.markers)
    if weights_file(spec.weights):
        out["weights"] = file_sha256(spec.weights)
    return out


def up_to_date(output, hashes: dict, method: str) -> bool:
    """The output exists, usdfacekey wrote it, for ``method``, from inputs of these sha256."""
    if not os.path.isfile(output):
        return False
    prov = read_provenance(output)
    if prov is None or prov.get("method") != method:
        return False
    inputs = prov.get("inputs", {})
    recorded = {role: rec.get("sha256") for role, rec in inputs.items() if isinstance(rec, dict)}
    # Markers authored on the target are part of the target's hash; a MARKERS.json is an input.
    return recorded == hashes


def quality_flags(summary: dict, warnings) -> list:
    """Short flags of what a reviewer should look at (guards that fired, low coverage, warnings)."""
    guards = summary.get("guards", {})
    flags = [name for name in FLAGGED_GUARDS if guards.get(name, 0)]
    coverage = summary.get("correspondence", {}).get("coverage_non_rest_faces")
    if coverage is not None and coverage < LOW_COVERAGE:
        flags.append("low_coverage")
    if warnings:
        flags.append("warnings")
    return flags


def _record(task: TargetTask, status: str, **extra) -> dict:
    spec = task.spec
    rec = {"name": spec.name, "target": os.path.relpath(spec.path, task.manifest_dir),
           "output": spec.output_name(), "method": spec.method, "status": status, "error": None,
           "code": None, "generated": [], "training": [], "guards": {}, "warnings": [], "quality": [],
           "correspondence": None, "timings": {}}
    rec.update(extra)
    return rec


def lost_target(task: TargetTask, message: str) -> dict:
    """The record of a target whose task never came back (e.g. its Dask worker died every retry)."""
    return _record(task, "failed", error=message, code="internal")


def run_target(task: TargetTask) -> dict:
    """Run one target as ``usdfacekey generate`` would; never raises for a bad input.

    Returns the target's report record (JSON-able): ``status`` "ok", "skipped"
    or "failed" (with ``error``, one line, and its ``code``).
    """
    t0 = time.perf_counter()
    try:
        return _run_target(task, t0)
    except UsdFaceKeyError as e:
        return _record(task, "failed", error=str(e), code=e.code,
                       timings={"total": round(time.perf_counter() - t0, 3)})
    except MemoryError:
        return _record(task, "failed", error="out of memory", code="internal",
                       timings={"total": round(time.perf_counter() - t0, 3)})
    except Exception as e:  # noqa: BLE001 - one target's internal error must not stop the batch
        return _record(task, "failed", error=f"internal error: {type(e).__name__}: {e}", code="internal",
                       timings={"total": round(time.perf_counter() - t0, 3)})


def _run_target(task: TargetTask, t0: float) -> dict:
    spec, output = task.spec, task.output
    hashes = input_hashes(task)
    if not task.force and up_to_date(output, hashes, spec.method):
        return _record(task, "skipped", timings={"total": round(time.perf_counter() - t0, 3)})
    weights = spec.weights or "auto"
    inputs = [task.source, spec.path, spec.markers, weights_file(weights), *task.protected]
    guard_output(output, inputs, force=task.force, existing=False)
    src_stage, src_char, src_warnings = _source(task)
    check_warnings = []
    t_check = time.perf_counter()
    # The same validation as `usdfacekey generate` (the source's stage is reused, not reopened).
    report = preflight(src_stage, spec.path, markers=spec.markers, region_primvar=spec.region_primvar,
                       source_mesh=task.source_mesh, target_mesh=spec.mesh,
                       load_payloads=not spec.no_payloads, method=spec.method,
                       shapes=list(spec.shapes) if spec.shapes is not None else None,
                       warn=check_warnings.append)
    check_seconds = time.perf_counter() - t_check
    target_stage = report.stages[1]
    write_path = guard_output(output, inputs, report.stages, force=task.force)
    diag = Diagnostics()
    diag.warnings.extend(src_warnings)
    result = run_job(src_char, target_stage, write_path, method=spec.method, weights=weights,
                     markers=spec.markers, region_primvar=spec.region_primvar, target_mesh=spec.mesh,
                     source_mesh=task.source_mesh, shapes=list(spec.shapes) if spec.shapes is not None else None,
                     diagnostics=diag, cache=task.cache_dir or False, roles=parse_roles(spec.roles),
                     collision_guard=not spec.no_collision_guard)
    write_path = guard_output(output, inputs, report.stages, force=task.force)
    t_write = time.perf_counter()
    save_layer(result.layer, write_path)
    s = result.summary
    timings = dict(s["timings"], check=round(check_seconds, 3), write=round(time.perf_counter() - t_write, 3))
    corr = dict(s["correspondence"])
    for k in ("seconds", "compute_seconds"):       # timings, not results: kept apart
        if k in corr:
            timings[f"correspondence_{k}"] = corr.pop(k)
    corr.pop("cached", None)
    timings["total"] = round(time.perf_counter() - t0, 3)
    warnings = [w.replace("warning: ", "", 1) for w in check_warnings] + list(s["warning_messages"])
    return _record(task, "ok", generated=list(s["generated"]), training=list(s["training"]),
                   guards=dict(s["guards"]), warnings=warnings, quality=quality_flags(s, warnings),
                   correspondence=corr, timings=timings,
                   cached_correspondence=bool(s["correspondence"].get("cached", False)))


# --- the batch ----------------------------------------------------------------------------------

def plan(manifest: Manifest, outdir, cache_dir=None, force=False) -> list:
    """One :class:`TargetTask` per target of ``manifest`` (in manifest order)."""
    outdir = os.path.abspath(os.fspath(outdir))
    if cache_dir is None:
        cache_dir = os.path.join(outdir, CACHE_FOLDER)
    cache_dir = os.path.abspath(os.fspath(cache_dir)) if cache_dir else None
    sha = file_sha256(manifest.source)
    base = os.path.dirname(manifest.file)
    protected = manifest_inputs(manifest)
    return [TargetTask(i, spec, manifest.source, manifest.source_mesh, sha, outdir, cache_dir, base, force,
                       protected) for i, spec in enumerate(manifest.targets)]


def manifest_inputs(manifest: Manifest) -> tuple:
    """Every file the batch reads: the manifest, the source, each target's file, markers and weights."""
    files = [manifest.file, manifest.source]
    for spec in manifest.targets:
        files += [spec.path, spec.markers, weights_file(spec.weights)]
    return tuple(sorted({os.path.abspath(os.fspath(f)) for f in files if f}))


def remove_stale_temporaries(tasks):
    """Temporary files of this batch's outputs that a killed worker left (``files.remove_stale_temps``:
    only usdfacekey's own temporary names, regular files whose writer is gone; never a link or
    anything else planted there); called when every task is over, so none is being written."""
    for task in tasks:
        remove_stale_temps(task.output)


def prepare_outdir(outdir, cache_dir):
    """Create OUTDIR (and the cache folder); one clear error when that is impossible."""
    for folder in (outdir, cache_dir):
        if not folder:
            continue
        if os.path.exists(folder) and not os.path.isdir(folder):
            raise UsdFaceKeyError("exists and is not a folder", file=folder, code="output")
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            raise UsdFaceKeyError(f"cannot create the folder ({e.strerror})", file=folder, code="output") from None
        if not os.access(folder, os.W_OK):
            raise UsdFaceKeyError("folder is not writable", file=folder, code="output")


def _previous_results(path) -> dict:
    """``{name: record}`` of the targets an earlier run of this OUTDIR finished ("ok" or "skipped")."""
    try:
        with open(path, encoding="utf-8") as f:
            old = json.load(f)
        return {r["name"]: r for r in old.get("targets", []) if r.get("status") in ("ok", "skipped")}
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return {}


def make_report(manifest: Manifest, records) -> dict:
    """The report: every target in manifest order, with status counts."""
    counts = {s: sum(1 for r in records if r["status"] == s) for s in STATUSES}
    return {"tool": "usdfacekey", "version": __version__,
            "manifest": os.path.basename(manifest.file),
            "source": os.path.relpath(manifest.source, os.path.dirname(manifest.file)),
            "targets": list(records), "counts": counts}


def is_batch_report(path) -> bool:
    """True when ``path`` is a report a batch wrote (a JSON object whose ``tool`` is usdfacekey)."""
    try:
        with open(path, "rb") as f:
            data = json.loads(f.read(64 << 20))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and data.get("tool") == "usdfacekey"


def report_path(outdir, protected=(), force=False) -> str:
    """OUTDIR/report.json under the output rules (``files.guard_plain_output``): never an input,
    never through a link nor over a file that is not a batch report without ``force``."""
    return guard_plain_output(os.path.join(outdir, REPORT_NAME), protected, force, ours=is_batch_report,
                              label="batch report")


def write_report(path, report: dict):
    """Write the report atomically (``files.write_output``: exclusive temporary file, fsync, rename)."""
    text = json.dumps(report, indent=1, sort_keys=True) + "\n"
    write_output(path, text.encode("utf-8"), "batch report")


def run_batch(manifest: Manifest, outdir, *, executor="local", scheduler=None, workers=None, cache_dir=None,
              force=False, fail_fast=False, on_record=None) -> BatchResult:
    """Run every target of ``manifest`` into ``outdir``; write ``outdir/report.json``.

    ``on_record(record, done, total)`` is called as each target finishes (in
    completion order); the report lists the targets in manifest order, the
    ones a ``fail_fast`` stop left out as ``not_run``. The report is rewritten
    after every target, so an interrupted batch leaves a valid report of what finished.
    """
    outdir = os.path.abspath(os.fspath(outdir))
    tasks = plan(manifest, outdir, cache_dir, force)
    prepare_outdir(outdir, tasks[0].cache_dir if tasks else None)
    records = [_record(t, "not_run") for t in tasks]
    report_file = report_path(outdir, manifest_inputs(manifest), force)
    previous = _previous_results(report_file)
    done = 0
    written = None

    def write(report):
        nonlocal written
        if report != written:
            write_report(report_file, report)
            written = report

    def finished(index, record):
        nonlocal done
        done += 1
        if record["status"] == "skipped" and record["name"] in previous:
            # An up-to-date output keeps what its run reported (shapes, guards, flags).
            record = {**previous[record["name"]], "status": "skipped", "timings": record["timings"]}
        records[index] = record
        write(make_report(manifest, records))
        if on_record is not None:
            on_record(record, done, len(tasks))
        return fail_fast and record["status"] == "failed"

    run_tasks(tasks, finished, run_target, lost_target, executor=executor, scheduler=scheduler, workers=workers)
    remove_stale_temporaries(tasks)
    report = make_report(manifest, records)
    write(report)  # a no-op unless no target finished: the last target's write is this report
    failed = sum(1 for r in records if r["status"] in ("failed", "not_run"))
    return BatchResult(report, failed, records)


def summary_table(report: dict) -> str:
    """The human summary: one row per target (name, status, shapes, seconds, flags or error)."""
    rows = [("target", "status", "shapes", "seconds", "notes")]
    for r in report["targets"]:
        notes = r["error"] if r["status"] == "failed" else ", ".join(r["quality"])
        seconds = r["timings"].get("total")
        rows.append((r["name"], r["status"], str(len(r["generated"])) if r["status"] == "ok" else "-",
                     f"{seconds:.1f}" if seconds is not None else "-", notes or ""))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row[:4], widths)) + "  " + row[4] for row in rows]
    c = report["counts"]
    lines.append(f"{len(report['targets'])} targets: {c['ok']} ok, {c['skipped']} skipped (up to date), "
                 f"{c['failed']} failed" + (f", {c['not_run']} not run" if c["not_run"] else ""))
    return "\n".join(line.rstrip() for line in lines)
