"""Processing on Dask (processing.cluster): the same processed/ files as in one process.

Small dry runs (the runner tests' corridor cut to 2 and 3 locations x 3 directions on coarse
charts; the bistatic tests' hall cut to 2 points x 2 orientation pairs) are processed once in
this process, the reference, and then on a LocalCluster of 2 worker processes: the CSV files
must be the same bytes, also when a worker is killed while it holds a task (Dask runs its
tasks again elsewhere), and two runs processed by one ``process`` call each land in their own
``processed/``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import builders
import pytest
import yaml
from distributed import Client, LocalCluster

import run_campaign
from acquisition import session
from processing import bistatic, monostatic
from processing.cluster import submit


def _corridor(tmp: Path, name: str, locations: int) -> Path:
    config = builders.corridor_config(tmp, name=name)
    data = yaml.safe_load(config.read_text())
    data["plan"]["locations"]["count"] = locations
    data["processing"].update({"range_cells": 131, "angle_cells": 41})
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    run, outcome = session.start(config, tmp / f"{name}-run", dry=True, live=False)
    assert not outcome.skipped
    return run.path


def _outputs(run: Path) -> dict[str, bytes]:
    """Every file of processed/ but metrics.json, and metrics.json without its timings."""
    out = run / "processed"
    files = {
        str(p.relative_to(out)): p.read_bytes()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.name != "metrics.json"
    }
    metrics = json.loads((out / "metrics.json").read_text())
    del metrics["seconds"], metrics["workers"]
    files["metrics.json"] = json.dumps(metrics, sort_keys=True).encode()
    return files


def _fresh(run: Path) -> Path:
    shutil.rmtree(run / "processed", ignore_errors=True)
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, bytes]]]:
    """name -> (run directory, its in-process outputs)."""
    tmp = tmp_path_factory.mktemp("dask")
    paths = {"a": _corridor(tmp, "a", 2), "b": _corridor(tmp, "b", 3)}
    config = builders.hall_config(tmp)
    paths["hall"] = session.start(config, tmp / "hall-run", dry=True, live=False)[0].path
    out = {}
    for name, path in paths.items():
        if name == "hall":
            bistatic.process_bistatic_run(path, workers=1, n_particles=2000)
        else:
            monostatic.process_run(path, workers=1, figures=name == "a")
        out[name] = (path, _outputs(path))
    return out


@pytest.fixture(scope="module")
def client():
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        ) as cluster,
        Client(cluster, set_as_default=False) as c,
    ):
        yield c


def test_two_dask_workers_write_the_same_files_as_one_process(runs, client) -> None:
    run, reference = runs["a"]
    metrics = monostatic.process_run(_fresh(run), client=client)
    assert metrics["workers"] == 2
    assert _outputs(run) == reference  # CSVs, figures and metrics, byte for byte
    run, reference = runs["hall"]
    bistatic.process_bistatic_run(_fresh(run), client=client, n_particles=2000)
    assert _outputs(run) == reference


def test_a_killed_worker_is_replaced_and_the_result_is_the_same(runs, client) -> None:
    run, reference = runs["b"]
    plan = monostatic.plan_run(_fresh(run), figures=False)
    futures = submit(client, monostatic.PIPELINE, plan)
    pids = client.run(os.getpid)
    deadline = time.monotonic() + 120
    busy: list[str] = []
    while not busy:  # a worker that holds one of the run's parts
        busy = [w for w, keys in client.processing().items() if any("-part-" in k for k in keys)]
        assert time.monotonic() < deadline and not futures.result.done()
        time.sleep(0.005)
    os.kill(pids[busy[0]], signal.SIGKILL)
    futures.result.result(timeout=300)
    assert busy[0] not in client.scheduler_info(n_workers=-1)["workers"]
    assert _outputs(run) == reference
    client.wait_for_workers(2, timeout=120)  # the nanny started a new one


def test_two_runs_in_one_call_land_in_their_own_processed(runs, client, capsys) -> None:
    (a, ref_a), (b, ref_b) = runs["a"], runs["b"]
    code = run_campaign.main(
        ["process", str(_fresh(a)), str(_fresh(b)), "--scheduler", client.scheduler.address]
    )
    assert code == run_campaign.EXIT_OK
    assert capsys.readouterr().out.count("outputs in ") == 2
    a_out, b_out = _outputs(a), _outputs(b)
    for out, ref in ((a_out, ref_a), (b_out, ref_b)):
        assert {k: v for k, v in out.items() if k.endswith(".csv")} == {
            k: v for k, v in ref.items() if k.endswith(".csv")
        }
    assert a_out["detections.csv"] != b_out["detections.csv"]  # two runs, not one twice


def _malloc_trim_threshold() -> str | None:
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_local_workers_keep_glibc_malloc_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_, which turns off glibc's dynamic mmap threshold
    (every NumPy temporary over 128 KiB mmapped and unmapped: 3x the CPU of a paper-size
    location); the project's local cluster does not set it in its workers. (A default
    LocalCluster earlier in this process leaks it into os.environ, hence the delenv.)"""
    from processing.cluster import local_client

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)

    with local_client(1) as client:
        assert set(client.run(_malloc_trim_threshold).values()) == {None}


def test_a_local_cluster_started_while_planning_gives_the_same_files(runs, tmp_path) -> None:
    """process_run(workers=2) plans (verifying every capture) while its local cluster starts on
    a background thread (processing.cluster.client_in_background): same bytes as one process;
    a run that cannot be planned is its pipeline's error, and the cluster is closed."""
    run, reference = runs["a"]
    metrics = monostatic.process_run(_fresh(run), workers=2)
    assert metrics["workers"] == 2
    assert _outputs(run) == reference
    with pytest.raises(monostatic.ProcessingError, match="not a run directory"):
        monostatic.process_run(tmp_path / "nothing-here", workers=2)
    assert "mmsense-cluster-start" not in {t.name for t in threading.enumerate()}
