"""What ``run_campaign.py dry-run | run | resume | status`` do, end to end.

A *session* is one execution of a campaign into a run directory: open the instruments (real,
or simulated for a dry run), run the plan, record what happened, close everything safely. A
resumed session re-opens the run directory, checks every capture on disk, and measures only
what is missing.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acquisition.campaign import (
    CampaignAborted,
    CampaignRunner,
    DiskFullError,
    PromptPerson,
    RunOutcome,
    executor_for,
)
from acquisition.config import BistaticCampaign, Campaign, parse_config
from acquisition.integrity import CaptureVerdict, capture_record_from_disk, set_aside, verify_run
from acquisition.lab import Backends, open_lab, open_role
from acquisition.monitor.events import Observer
from acquisition.plan import Plan, build_plan
from acquisition.preflight import prepare
from acquisition.recorder import discard_incomplete
from acquisition.run_dir import RunDirectory, RunDirectoryError
from instruments.validation import read_yaml

log = logging.getLogger("mmsense.session")


@dataclass
class CaptureState:
    """Which planned captures are complete and verified on disk, and which are missing."""

    verified: list[str]
    missing: list[str]  # everything resume must measure (the damaged ones included)
    unrecorded: list[str]  # verified on disk but absent from the manifest (crash in between)
    discarded: list[str]  # partial data files removed
    damaged: list[CaptureVerdict] = field(default_factory=list)  # complete once, not intact now
    verdicts: dict[str, CaptureVerdict] = field(default_factory=dict)  # acquisition.integrity


def default_out_dir(campaign: Campaign) -> Path:
    return Path("runs") / f"{campaign.name}-{time.strftime('%Y%m%d-%H%M%S')}"


def capture_state(run_dir: RunDirectory, plan: Plan, *, repair: bool = True) -> CaptureState:
    """Verify every planned capture (:func:`acquisition.integrity.verify_run`: metadata, length,
    sha512 against the metadata and the manifest). With ``repair``, partial files of captures
    that never completed are removed; damaged captures are left for :func:`resume`."""
    planned = [c.capture_id for c in plan.captures()]
    report = verify_run(run_dir, planned)
    verified, missing, unrecorded, discarded, damaged = [], [], [], [], []
    for cid in planned:
        verdict = report.verdicts[cid]
        if verdict.intact:
            verified.append(cid)
            if not verdict.recorded:
                unrecorded.append(cid)
            continue
        missing.append(cid)
        if verdict.damaged:
            damaged.append(verdict)
        elif repair and discard_incomplete(run_dir.captures, cid):
            discarded.append(cid)
    return CaptureState(verified, missing, unrecorded, discarded, damaged, report.verdicts)


def set_aside_damaged(run_dir: RunDirectory, state: CaptureState) -> dict[str, dict[str, Any]]:
    """Move the damaged captures' files under ``captures/damaged/`` and turn their manifest
    records into ``damaged`` records, so they are measured again and the evidence is kept."""
    retired: dict[str, dict[str, Any]] = {}
    for v in state.damaged:
        moved = set_aside(run_dir, v.capture_id)
        retired[v.capture_id] = {
            **v.to_record(),
            "moved_to": [str(p.relative_to(run_dir.path)) for p in moved],
        }
        log.warning("%s is %s (%s): set aside, measured again", v.capture_id, v.status, v.reason)
    run_dir.manifest.retire_captures(retired)
    return retired


def _execute(
    campaign: Campaign,
    run_dir: RunDirectory,
    *,
    dry: bool,
    scenario_path: Path | None,
    done: set[str],
    live: bool | None,
    observer: Observer | None = None,
) -> RunOutcome:
    plan = build_plan(campaign)
    sim: Any = None
    stack = contextlib.ExitStack()
    with stack:
        if dry:
            from acquisition.dry_run import SimulatedLab
            from acquisition.scenario import load_scenario

            sim = stack.enter_context(
                SimulatedLab(campaign, load_scenario(scenario_path), scenario_path=scenario_path)
            )
            backends, person, hooks = sim.backends, sim, sim
        else:
            backends, person, hooks = Backends(), PromptPerson(), None
        kw: dict[str, Any] = {}
        if isinstance(campaign, BistaticCampaign):
            from acquisition.bistatic import open_node_role

            kw["reopen"] = lambda role: open_node_role(campaign, role, backends)
            if campaign.instruments.bs_agent:
                kw["bs"] = _remote_bs(campaign, run_dir, stack, sim)
        else:
            kw["reopen"] = lambda role: open_role(campaign, role, backends)
        lab = stack.enter_context(open_lab(campaign, backends))
        # what was measured with: each instrument's identity and settings as the run starts
        run_dir.manifest.append({"type": "instrument_snapshot", "roles": lab.snapshot()})
        executor = executor_for(campaign, lab, run_dir, person, **kw)
        runner = CampaignRunner(
            plan,
            executor,
            run_dir,
            policy=campaign.faults,
            hooks=hooks,
            live=live,
            observer=observer,
            clock=backends.clock,
        )
        try:
            return runner.run(done=done)
        finally:
            problems = lab.make_safe()
            if "bs" in kw:
                problems += kw["bs"].make_safe()
            if observer is not None:
                observer.emit({"type": "safe", "problems": problems})
            for p in problems:
                log.error("could not confirm safe state: %s", p)
            if sim is not None:
                try:
                    sim.write_truth(run_dir.truth)
                except OSError as exc:  # a full disk: the run's own error says so
                    log.error("could not write the dry run's truth/: %s", exc)
    raise AssertionError("unreachable")


def _remote_bs(
    campaign: BistaticCampaign,
    run_dir: RunDirectory,
    stack: contextlib.ExitStack,
    sim: Any,
) -> Any:
    """The BS half in a node agent: started here for a dry run, reached at the configured
    endpoint for a lab run. Closed with ``stack``."""
    from acquisition.node import AgentProcess, NodeClient, RemoteBs, client_keys_from_env

    endpoint = campaign.instruments.bs_agent
    assert endpoint is not None
    if sim is not None:
        agent_dir = run_dir.path / "agent"
        agent = stack.enter_context(
            AgentProcess(
                allow_simulation=True,
                restart=True,
                ready_file=agent_dir / "ready.json",
                log_file=agent_dir / "agent.log",
            ).start()
        )
        client = stack.enter_context(
            NodeClient(agent.endpoint, pub_endpoint=agent.pub_endpoint).start()
        )
        sim.attach_agent(client)
        simulation = sim.agent_simulation()
    else:
        client = stack.enter_context(NodeClient(endpoint, **client_keys_from_env()).start())
        simulation = None
    return RemoteBs(client, campaign, simulation=simulation)


def start(
    config_path: str | Path,
    out: str | Path | None = None,
    *,
    dry: bool,
    live: bool | None = None,
    observer: Observer | None = None,
) -> tuple[RunDirectory, RunOutcome]:
    """A new run of the campaign in ``config_path`` into ``out`` (``runs/NAME-TIME`` if None).

    ``observer`` (e.g. :class:`acquisition.monitor.publisher.EventPublisher`) receives the
    campaign's live events."""
    config_path = Path(config_path)
    prepared = prepare(config_path)  # refuses whatever ``check`` refuses (ConfigError)
    campaign, scenario_path = prepared.campaign, prepared.scenario_path
    resolved = campaign.model_dump(mode="json")
    resolved["scenario"] = str(scenario_path)
    run_dir = RunDirectory.create(out or default_out_dir(campaign), resolved)
    run_dir.log_run_event("start", mode="dry-run" if dry else "run", config=str(config_path))
    return run_dir, _finish(
        run_dir,
        campaign,
        dry=dry,
        scenario_path=scenario_path,
        done=set(),
        live=live,
        observer=observer,
    )


def resume(
    run_path: str | Path, *, live: bool | None = None, observer: Observer | None = None
) -> tuple[RunDirectory, RunOutcome]:
    """Finish an interrupted run: verify what is on disk, measure only what is missing."""
    run_dir = RunDirectory.open(run_path)
    torn = run_dir.manifest.repair()
    if torn is not None:
        log.warning("%s: dropped a torn last manifest line: %r", run_dir.manifest.path, torn)
    campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
    starts = [r for r in run_dir.manifest.read().of_type("run") if r.get("event") == "start"]
    if not starts:
        raise RunDirectoryError(f"{run_dir.path}: the manifest has no start record")
    dry = starts[0].get("mode") == "dry-run"
    plan = build_plan(campaign)
    state = capture_state(run_dir, plan)
    retired = set_aside_damaged(run_dir, state)
    steps = {c.capture_id: c for c in plan.captures()}
    for cid in state.unrecorded:  # complete on disk, but the crash came before its line
        record = capture_record_from_disk(run_dir.captures, steps[cid])
        run_dir.manifest.append({"type": "capture", **record, "recovered": True})
    run_dir.log_run_event(
        "resume",
        mode="dry-run" if dry else "run",
        verified=len(state.verified),
        missing=len(state.missing),
        discarded=state.discarded,
        damaged={cid: r["status"] for cid, r in retired.items()},
    )
    scenario_path = Path(campaign.scenario) if dry else None
    return run_dir, _finish(
        run_dir,
        campaign,
        dry=dry,
        scenario_path=scenario_path,
        done=set(state.verified),
        live=live,
        observer=observer,
    )


def _finish(run_dir: RunDirectory, campaign: Campaign, **kw: Any) -> RunOutcome:
    try:
        outcome = _execute(campaign, run_dir, **kw)
    except CampaignAborted as exc:
        run_dir.log_run_event("aborted", error=exc.error.to_record())
        raise
    except DiskFullError as exc:
        with contextlib.suppress(OSError):  # the manifest is on the full disk too
            run_dir.log_run_event("disk_full", error=str(exc), needed_bytes=exc.needed_bytes)
        raise
    except BaseException as exc:
        with contextlib.suppress(OSError):
            run_dir.log_run_event("crashed", error=f"{type(exc).__name__}: {exc}")
        raise
    if outcome.interrupted:
        run_dir.log_run_event("interrupted", signal=outcome.interrupted)
    else:
        run_dir.log_run_event(
            "finished",
            completed=len(outcome.completed),
            skipped=outcome.skipped,
            faults=outcome.faults,
        )
    return outcome
