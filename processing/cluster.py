"""Processing on Dask (``dask.distributed``): the parts of a run as tasks, its finish as one.

    part(job_1) ... part(job_n)      one task per location (monostatic) / UE point (bistatic)
            \\      |      /
           finish(plan, results)      one task per run: tracking, smoothing, SLAM, processed/

Many runs submitted to one client share its cluster: every run is its own small graph, all
of them in flight at once, each ending in its own ``processed/``. A worker that dies (killed,
out of memory, a lost machine) loses its tasks and the results it held; the scheduler runs
them again elsewhere (up to ``distributed.scheduler.allowed-failures`` times, 3 by default),
and because every stage is a pure function of the files on disk, the outputs are the same.

Where the cluster is. Without an address, :func:`local_client` starts a ``LocalCluster`` of
worker processes on this machine (one single-threaded worker per core: the stages are NumPy
code that holds the GIL between calls). With one (``tcp://host:8786``), :func:`open_client`
connects to a running scheduler; its workers need mmsense installed (the same version) and
must see the run directories **at the same path** as the machine that submits (a shared
filesystem: NFS, CephFS, Lustre... mounted at the same mount point). Workers read the captures
from there and write ``processed/`` there; no sample crosses the network through Dask.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

from processing.pipeline import Pipeline, RunPlan

log = logging.getLogger("mmsense.processing.cluster")


@dataclass(frozen=True)
class RunFutures:
    """The Dask futures of one submitted run: its parts and its finish (the metrics)."""

    run_path: str
    parts: list[Any]
    result: Any


def machine_workers() -> int:
    """Worker processes for a local cluster: the cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextmanager
def local_client(workers: int | None = None) -> Iterator[Any]:
    """A ``LocalCluster`` of ``workers`` single-threaded worker processes (default: one per
    core) and a client of it, both closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    n = workers or machine_workers()
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {n}")
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers; setting it at all turns off
    # glibc's dynamic mmap threshold, so every NumPy temporary over 128 KiB is mmapped and
    # unmapped again: a paper-size location then took 3x the CPU (12.8 s against 4.3 s for three
    # locations, 15 M against 0.08 M minor page faults). Leave glibc's default in our workers.
    with (
        dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # a free port: several clusters may run on one machine
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster, set_as_default=False) as client,
    ):
        yield client


@contextmanager
def client_in_background(
    scheduler: str | None = None, workers: int | None = None
) -> Iterator[Callable[[], Any]]:
    """:func:`open_client` on a background thread, so that the caller verifies and plans its
    runs while the cluster starts (a local cluster of 2 workers takes about 3 s to start,
    verifying the paper campaign's 6161 captures about 6 s). Yields a function that waits for
    the client and returns it (or raises what starting it raised); the client and its cluster
    are closed on exit, also when the function was never called."""
    box: dict[str, Any] = {}
    stack = ExitStack()

    def start() -> None:
        try:
            box["client"] = stack.enter_context(open_client(scheduler, workers))
        except BaseException as exc:  # re-raised by get() on the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=start, name="mmsense-cluster-start", daemon=True)
    thread.start()

    def get() -> Any:
        thread.join()
        if "error" in box:
            raise box["error"]
        return box["client"]

    try:
        yield get
    finally:
        thread.join()
        stack.close()


@contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A client of the running scheduler at ``scheduler``, or of a local cluster of
    ``workers`` processes (:func:`local_client`) without one."""
    if scheduler is None:
        with local_client(workers) as client:
            yield client
        return
    from distributed import Client

    try:
        client = Client(scheduler, set_as_default=False, timeout="30s")
    except OSError as exc:  # refused, unreachable, timed out
        raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        yield client
    finally:
        client.close()


def dashboard_link(client: Any) -> str | None:
    """The Dask dashboard's address, or None when it cannot be served here (no bokeh)."""
    try:
        import bokeh  # noqa: F401  (the dashboard's plotting library)
    except ImportError:
        return None
    return str(client.dashboard_link)


def worker_threads(client: Any) -> int:
    """Tasks the cluster runs at once (sum of its workers' threads)."""
    workers = client.scheduler_info(n_workers=-1)["workers"].values()
    return int(sum(w.get("nthreads", 1) for w in workers)) or 1


def submit(client: Any, pipeline: Pipeline, plan: RunPlan) -> RunFutures:
    """Submit one run: a task per part, then its finish fed by all of them."""
    name = os.path.basename(os.path.normpath(plan.run_path))
    token = os.urandom(4).hex()  # a run processed again gets new keys: never an old result
    parts = client.map(
        pipeline.part,
        list(plan.parts),
        key=[f"{pipeline.kind}-part-{name}-{i}-{token}" for i in range(len(plan.parts))],
    )
    result = client.submit(
        pipeline.finish,
        plan,
        parts,
        worker_threads(client),
        key=f"{pipeline.kind}-finish-{name}-{token}",
    )
    return RunFutures(plan.run_path, parts, result)


def process_many(
    client: Any, runs: Sequence[tuple[Pipeline, RunPlan]]
) -> Iterator[tuple[RunPlan, dict[str, Any] | BaseException]]:
    """Submit every run at once, then yield (plan, metrics or the error it raised) in order."""
    submitted = [(plan, submit(client, pipeline, plan)) for pipeline, plan in runs]
    for plan, futures in submitted:
        try:
            yield plan, futures.result.result()
        except Exception as exc:  # the run's own error (a ProcessingError...), re-raised here
            yield plan, exc
