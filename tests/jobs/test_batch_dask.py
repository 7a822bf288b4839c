"""``batch --executor dask`` on a real ``dask.distributed.LocalCluster`` (2 worker processes, loopback).

Skipped with a reason outside CI when dask.distributed is missing; in CI
(``CI=true``) it is part of the test extra and must be there.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from batch_assets import sample_cast, write_manifest
from usd_helpers import check_written_layer

from usdfacekey.jobs.batch import run_batch
from usdfacekey.jobs.manifest import load_manifest
from usdfacekey.usdio.safety import written_by_usdfacekey

if os.environ.get("CI") == "true":
    import dask.distributed as dd
else:
    dd = pytest.importorskip("dask.distributed", reason="dask.distributed is not installed "
                             "(pip install 'usdfacekey[dask]'); CI runs this test")


@pytest.fixture(scope="module")
def cluster():
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=None, silence_logs=40) as cl:
        with dd.Client(cl) as client:
            client.wait_for_workers(2, timeout=60)
            yield cl, client


@pytest.fixture(scope="module")
def cast(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dask_cast")
    source, targets = sample_cast(folder, 4)
    manifest = write_manifest(folder / "m.toml", source, targets, defaults={"method": "transfer"})
    return folder, load_manifest(manifest)


def _comparable(report):
    """The report without what differs between any two runs (times, whether a cache was warm)."""
    out = dict(report)
    out["targets"] = [{k: v for k, v in t.items() if k not in ("timings", "cached_correspondence")}
                      for t in report["targets"]]
    return out


def test_a_batch_on_a_local_cluster_matches_the_local_executor(cluster, cast):
    cl, client = cluster
    folder, manifest = cast
    on_dask = run_batch(manifest, folder / "out_dask", executor="dask", scheduler=cl.scheduler_address)
    local = run_batch(manifest, folder / "out_local", executor="local", workers=1)
    assert on_dask.failed == 0 and [t["status"] for t in on_dask.report["targets"]] == ["ok"] * 4
    assert _comparable(on_dask.report) == _comparable(local.report)
    for t in manifest.targets:
        name = t.output_name()
        assert (folder / "out_dask" / name).read_bytes() == (folder / "out_local" / name).read_bytes()


def test_a_worker_killed_mid_batch_is_retried_and_every_output_is_valid(cluster, cast):
    cl, client = cluster
    folder, manifest = cast
    outdir = folder / "out_killed"
    pids = client.run(os.getpid)
    killed = []

    def kill_a_busy_worker(record, done, total):
        if killed:
            return
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            busy = [w for w, keys in client.processing().items() if keys and w in pids]
            if busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(busy[0])
                return
            time.sleep(0.05)

    result = run_batch(manifest, outdir, executor="dask", scheduler=client, force=True,
                       on_record=kill_a_busy_worker)
    assert killed, "no worker was busy after the first target: nothing was killed"
    assert result.failed == 0 and [t["status"] for t in result.report["targets"]] == ["ok"] * 4
    for t in manifest.targets:
        path = outdir / t.output_name()
        assert written_by_usdfacekey(path)
        check_written_layer(path, t.path)
    assert sorted(p.name for p in outdir.iterdir() if p.is_file()) == sorted(
        [t.output_name() for t in manifest.targets] + ["report.json"])
    client.wait_for_workers(2, timeout=30)   # the nanny restarts the killed worker
