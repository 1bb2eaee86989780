"""A processing pipeline as named stages: plan, independent parts, sequential finish.

Every kind of run is processed by one :class:`Pipeline` (``monostatic``:
:data:`processing.monostatic.PIPELINE`, ``bistatic_ssb``: :data:`processing.bistatic.PIPELINE`):

    plan(run_path, **options) -> RunPlan            on the caller, reads only metadata
    part(job) -> result                             per location / per UE point, independent
    finish(plan, [result, ...], workers) -> metrics sequential stages; writes processed/

Each is a module-level function of picklable inputs (the plan carries the run's pydantic
config), so the same stages run in this process (:func:`run_in_process`) or as Dask tasks
(:mod:`processing.cluster`), with the same outputs. Inside ``part`` and ``finish`` the
pipeline modules call their smaller stages by name (and time them, ``metrics.json``
``seconds``); each can be run and tested alone.

Adding a kind of run: a module with its plan/part/finish/summary and one entry in
:data:`PIPELINES`.
"""

from __future__ import annotations

import importlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from acquisition.config import parse_config
from acquisition.run_dir import RunDirectory
from instruments.validation import read_yaml
from processing.floorplan import FloorPlan, load_floor_plan
from processing.outputs import StageClock

C = TypeVar("C")
J = TypeVar("J")


class RunPlan(Protocol):
    """What a run's processing needs, made by ``Pipeline.plan``: picklable, sent to workers."""

    @property
    def run_path(self) -> str: ...

    @property
    def parts(self) -> Sequence[Any]: ...


@dataclass(frozen=True)
class PlannedRun(Generic[C, J]):
    """What the pipelines' ``plan`` makes (a :class:`RunPlan`): the run, its config, its
    independent parts (jobs ``J``) and what the finish needs beside them."""

    run_path: str
    campaign: C = field(repr=False)
    parts: tuple[J, ...] = field(repr=False)
    damaged: tuple[dict[str, Any], ...]  # captures left out, for metrics.json
    figures: bool
    planned_unix_s: float  # the parts' wall time is measured from here to the finish

    def open_finish(self, parts_stage: str) -> tuple[StageClock, RunDirectory]:
        """The finish's first step: a clock holding the parts' wall time (plan to now) as
        stage ``parts_stage``, and the run directory, its ``processed/`` made."""
        clock = StageClock({parts_stage: time.time() - self.planned_unix_s})
        run_dir = RunDirectory(self.run_path)
        run_dir.processed.mkdir(exist_ok=True)
        return clock, run_dir

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """The finish's last step: ``processed/metrics.json``, the damaged captures (left out:
        not intact) added."""
        metrics["damaged_captures"] = list(self.damaged)
        out = RunDirectory(self.run_path).processed / "metrics.json"
        out.write_text(json.dumps(metrics, indent=2))


@dataclass(frozen=True)
class Pipeline:
    """The stages of one kind of run (module docstring)."""

    kind: str
    error: type[Exception]  # what plan/part/finish raise for a run that cannot be processed
    plan: Callable[..., RunPlan]
    part: Callable[[Any], Any]
    finish: Callable[[Any, Sequence[Any], int], dict[str, Any]]
    summary: Callable[[Mapping[str, Any]], dict[str, Any]]  # the figures the CLI prints


PIPELINES: dict[str, str] = {
    "monostatic": "processing.monostatic:PIPELINE",
    "bistatic_ssb": "processing.bistatic:PIPELINE",
}
"""Campaign kind -> ``module:attribute`` of its pipeline (imported on first use)."""


def load_run(
    run_path: str | Path, campaign_type: type[C], kind: str, error: type[Exception]
) -> tuple[RunDirectory, C]:
    """The run directory (``RunDirectory``) and its resolved config, which must be a
    ``campaign_type`` (campaign ``kind``); an unreadable run or another kind of run is an
    ``error`` naming it."""
    try:
        run_dir = RunDirectory.open(Path(run_path).resolve())  # workers may have another cwd
    except (OSError, ValueError) as exc:
        raise error(f"{run_path}: not a run directory ({exc})") from exc
    campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
    if not isinstance(campaign, campaign_type):
        raise error(f"{run_dir.path} is a {campaign.kind} run; expected a {kind} run")
    return run_dir, campaign


def run_floor_plan(run_dir: RunDirectory, scenario: str) -> FloorPlan | None:
    """The floor plan of a run: the scenario its dry run recorded (``truth/scenario.yaml``),
    else the config's ``scenario`` file; None when neither is there (lab runs without one)."""
    for candidate in (run_dir.truth / "scenario.yaml", Path(scenario)):
        if candidate.is_file():
            return load_floor_plan(candidate)
    return None


def pipeline_for(kind: str) -> Pipeline:
    """The pipeline of a campaign ``kind``; an unknown kind is a ``ValueError`` naming it."""
    try:
        module, attr = PIPELINES[kind].split(":")
    except KeyError:
        raise ValueError(
            f"no processing pipeline for runs of kind {kind!r}; expected one of {sorted(PIPELINES)}"
        ) from None
    pipeline = getattr(importlib.import_module(module), attr)
    if not isinstance(pipeline, Pipeline):
        raise TypeError(f"{PIPELINES[kind]} is not a Pipeline")
    return pipeline


def run_in_process(pipeline: Pipeline, plan: RunPlan) -> dict[str, Any]:
    """Every stage of one run in this process, one part after the other."""
    return pipeline.finish(plan, [pipeline.part(job) for job in plan.parts], 1)


def process(
    pipeline: Pipeline,
    plan: RunPlan | Callable[[], RunPlan],
    *,
    workers: int | None = None,
    client: Any = None,
) -> dict[str, Any]:
    """One run: on ``client`` (a ``dask.distributed.Client``) if given; in this process for
    ``workers == 1`` or a single part; otherwise on a local Dask cluster of ``workers``
    processes (default: one per core) made for this call.

    ``plan`` is the run's plan or a function that makes it (``pipeline.plan`` with its
    arguments bound): given a function and a local cluster to make, the cluster starts on a
    background thread while the plan verifies the captures
    (:func:`processing.cluster.client_in_background`)."""
    from processing.cluster import client_in_background, submit

    def planned() -> RunPlan:
        return plan() if callable(plan) else plan

    if client is not None:
        return submit(client, pipeline, planned()).result.result()
    if workers == 1 or (not callable(plan) and len(plan.parts) <= 1):
        return run_in_process(pipeline, planned())
    with client_in_background(None, workers) as local:
        made = planned()
        if len(made.parts) <= 1:
            return run_in_process(pipeline, made)
        return submit(local(), pipeline, made).result.result()
