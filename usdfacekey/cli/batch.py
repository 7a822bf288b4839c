"""``usdfacekey batch MANIFEST -o OUTDIR``: one source, many targets (see ``jobs.manifest``)."""

from __future__ import annotations

import json
import sys

from ..errors import EXIT_DIFFERENT, EXIT_INTERRUPTED, EXIT_OK
from .common import progress

#: Executors (kept here too so that building the parser imports no job code).
EXECUTORS = ("local", "dask")


#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.jobs.batch",)


def add_parser(subparsers):
    b = subparsers.add_parser("batch", help="generate the key shapes of many targets from one source (a manifest)")
    b.add_argument("manifest", help="MANIFEST.toml or MANIFEST.json: the source, the targets and defaults")
    b.add_argument("-o", "--outdir", required=True, help="folder of the outputs (OUTDIR/<name>.usda) and "
                   "OUTDIR/report.json; with --executor dask a path every worker can write")
    b.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local (default): a process pool on this machine; dask: the tasks on a Dask cluster")
    b.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="the Dask scheduler (--executor dask)")
    b.add_argument("-j", "--jobs", type=int, metavar="N",
                   help="local worker processes (default: the cores, fewer when memory is short)")
    b.add_argument("--cache-dir", metavar="DIR",
                   help="correspondence cache folder shared by the targets and reruns (default "
                        "OUTDIR/.facekey-cache)")
    b.add_argument("--no-cache", action="store_true", help="compute every correspondence afresh, cache nothing")
    b.add_argument("--force", action="store_true", help="redo targets whose output is up to date, and replace "
                   "outputs (or a report.json) usdfacekey did not write or that are symbolic links")
    b.add_argument("--fail-fast", action="store_true", help="stop at the first failing target")
    b.add_argument("--json", action="store_true",
                   help="machine-readable progress: one JSON object per finished target on stdout, then the report")
    b.add_argument("--debug", action="store_true", help="show tracebacks")
    return b


class _Bar:
    """An overall progress bar on a terminal (tqdm, optional); plain lines otherwise."""

    def __init__(self, total, enabled):
        self.bar = None
        if enabled and sys.stderr.isatty():
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="target", file=sys.stderr, leave=False)
            except ImportError:
                pass

    def line(self, text):
        if self.bar is not None:
            self.bar.write(f"usdfacekey: {text}", file=sys.stderr)
            self.bar.update(1)
        else:
            progress(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _line(record, done, total) -> str:
    head = f"[{done}/{total}] {record['name']}: {record['status']}"
    seconds = record["timings"].get("total")
    if record["status"] == "ok":
        head += f", {len(record['generated'])} shapes"
    if seconds is not None:
        head += f", {seconds:.1f} s"
    if record["status"] == "failed":
        head += f": {record['error']}"
    elif record["quality"]:
        head += f" ({', '.join(record['quality'])})"
    return head


def run(args) -> int:
    # Deferred: the jobs load pxr, numpy and scipy.
    from ..errors import UsdFaceKeyError
    from ..jobs.batch import REPORT_NAME, run_batch, summary_table
    from ..jobs.manifest import load_manifest
    if args.jobs is not None and args.jobs < 1:
        raise UsdFaceKeyError("--jobs must be at least 1", code="usage")
    if args.executor == "dask" and not args.scheduler:
        raise UsdFaceKeyError("--executor dask needs --scheduler tcp://HOST:PORT", code="usage")
    manifest = load_manifest(args.manifest)      # checked before any work
    bar = _Bar(len(manifest.targets), not args.json)

    def on_record(record, done, total):
        if args.json:
            print(json.dumps({"event": "target", "done": done, "total": total, **record}, sort_keys=True),
                  flush=True)
        else:
            bar.line(_line(record, done, total))

    try:
        result = run_batch(manifest, args.outdir, executor=args.executor, scheduler=args.scheduler,
                           workers=args.jobs, cache_dir=False if args.no_cache else args.cache_dir,
                           force=args.force, fail_fast=args.fail_fast, on_record=on_record)
    except KeyboardInterrupt:
        if args.debug:
            raise
        bar.close()
        print(f"usdfacekey: interrupted; the finished targets' outputs are kept and listed in "
              f"{args.outdir.rstrip('/')}/{REPORT_NAME}, no partial output was written (rerun to resume)",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        bar.close()
    if args.json:
        print(json.dumps({"event": "done", "report": result.report}, sort_keys=True))
    else:
        print(summary_table(result.report))
        progress(f"wrote {args.outdir.rstrip('/')}/{REPORT_NAME}")
    return EXIT_DIFFERENT if result.failed else EXIT_OK
