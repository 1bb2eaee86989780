#!/usr/bin/env python3
"""mmsense command line: check, run, dry-run, resume, process and inspect campaigns.

    python run_campaign.py check CONFIG [--figure PATH]  # validate and show the plan
    python run_campaign.py schema                        # JSON Schema of configs
    python run_campaign.py dry-run CONFIG [--out DIR]    # simulated instruments, then processing
    python run_campaign.py run CONFIG [--out DIR]        # real instruments
    python run_campaign.py resume RUN_DIR                # finish an interrupted run (--monitor)
    python run_campaign.py process RUN_DIR... [--workers N | --scheduler ADDRESS]  # on Dask
    python run_campaign.py status RUN_DIR                # what is done, missing, faulted
    python run_campaign.py agent --bind ENDPOINT         # remote node (bistatic BS side)
    python run_campaign.py monitor RUN_DIR | --connect E # live monitor page (--http, --token)

Exit status: 0 success, 1 a campaign or instrument failure (or captures still missing),
2 bad input (config, arguments, run directory), 130 interrupted (resume finishes the run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# One BLAS thread per process unless the environment says otherwise. mmsense runs in parallel
# over locations (Dask workers, one thread each) and the ray tracer's own thread; a second
# OpenBLAS thread only spins in sched_yield between the mid-size products of the charts and the
# simulator. Measured: charts of 11 paper-size locations in one process 3.4-4.2 s wall either
# way, CPU 6.8-8.3 -> 3.6-3.9 s; a 5-location copy of the paper dry run 14.9 -> 12.3 s wall.
# Set before numpy (which loads OpenBLAS) is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def _console():
    from rich.console import Console

    return Console(highlight=False, soft_wrap=True)


def _format_bytes(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError


def _format_duration(s: float) -> str:
    s = round(s)
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {sec:02d} s" if m else f"{sec} s"


def _channel_status(channel: str) -> str:
    """Which channel backend a config's dry runs use, and whether it can run here."""
    if channel == "image":
        return "image (2-D image method, sims.channel)"
    from sims.raytrace import raytrace_available

    ok, why = raytrace_available()
    return f"raytrace: available ({why})" if ok else f"raytrace: NOT AVAILABLE here: {why}"


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a config and its scenario, then print the plan."""
    from rich.table import Table
    from rich.text import Text

    from acquisition.plan_summary import summarize
    from acquisition.preflight import prepare
    from instruments.validation import ConfigError

    console = _console()
    config_path = Path(args.config)
    try:
        prepared = prepare(config_path)  # dry-run and run check the same (acquisition.preflight)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    campaign, scenario_path = prepared.campaign, prepared.scenario_path
    scenario, plan = prepared.scenario, prepared.plan
    s = summarize(campaign, plan)

    def add(t: Table, *cells: str) -> None:
        t.add_row(*(Text(c) for c in cells))  # paths and resources are not rich markup

    table = Table(title=f"{campaign.name} ({campaign.kind})", show_header=False)
    table.add_column(style="bold")
    table.add_column()
    add(table, "config", str(config_path))
    add(table, "scenario (dry runs)", f"{scenario.name}  [{scenario_path}]")
    add(table, "channel (dry runs)", _channel_status(campaign.simulation.channel))
    add(table, "carrier", f"{campaign.carrier_hz / 1e9:g} GHz")
    add(table, "locations", str(s.locations))
    add(table, "orientations", str(s.orientations))
    label = "scan directions" if s.kind == "monostatic" else "beam pairs per capture"
    add(table, label, str(s.directions_per_location))
    add(table, "captures", str(s.captures))
    add(
        table,
        "samples per capture",
        f"{s.samples_per_capture:,} ({s.capture_duration_s * 1e3:.3f} ms at "
        f"{s.sample_rate_hz / 1e6:g} MS/s)",
    )
    add(table, "samples in all", f"{s.samples:,}")
    add(table, "on disk (ci16)", _format_bytes(s.bytes_on_disk))
    add(table, "estimated wall time", _format_duration(s.wall_time_s))
    for note in s.notes:
        add(table, "", note)
    console.print(table)

    inst = Table(title="instruments it will open")
    for col in ("role", "driver", "resource / port"):
        inst.add_column(col)
    for use in s.instruments:
        add(inst, use.role, use.driver, use.address)
    console.print(inst)
    if args.steps:
        console.print(Text(plan.describe()))

    if args.figure:
        from processing.plan_figure import plan_figure

        try:
            plan_figure(campaign, scenario, args.figure)
        except (OSError, ValueError) as exc:  # an unwritable path or an unknown image format
            print(f"{args.figure}: cannot write the figure: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        console.print(f"figure written: {args.figure}")
    console.print("[green]config valid[/green]")
    return EXIT_OK


def cmd_schema(args: argparse.Namespace) -> int:
    from acquisition.config import json_schema

    json.dump(json_schema(), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return EXIT_OK


def cmd_monitor(args: argparse.Namespace) -> int:
    """The live monitor page: of a campaign's event stream, or of a run directory."""
    from acquisition.monitor.cli import run_monitor_command

    return run_monitor_command(args)


def cmd_agent(args: argparse.Namespace) -> int:
    """The BS node agent: serves its half of bistatic campaigns to a controller."""
    from acquisition.node import run_agent_command

    return run_agent_command(args)


def _session_errors():
    from acquisition.campaign import CampaignAborted, DiskFullError
    from acquisition.run_dir import RunDirectoryError
    from acquisition.scenario import ScenarioNotFoundError
    from instruments.base import InstrumentError
    from instruments.validation import ConfigError

    failed = (InstrumentError, DiskFullError)
    return CampaignAborted, (ConfigError, RunDirectoryError, ScenarioNotFoundError), failed


def _report(run_dir, outcome) -> int:
    console = _console()
    if outcome.interrupted:
        console.print(
            f"interrupted by {outcome.interrupted}: {len(outcome.completed)} capture(s) done "
            f"this session; finish with: python run_campaign.py resume {run_dir.path}"
        )
        return EXIT_INTERRUPTED
    console.print(
        f"{run_dir.path}: {len(outcome.completed)} capture(s) recorded, "
        f"{len(outcome.skipped)} skipped, {outcome.faults} fault(s) recovered or recorded"
    )
    if outcome.skipped:
        console.print(f"missing captures remain: python run_campaign.py resume {run_dir.path}")
        return EXIT_FAILED
    return EXIT_OK


def _with_monitor(args: argparse.Namespace, body) -> int:
    """``body(observer)``; with ``--monitor`` the campaign publishes its events and a child
    process serves the page for as long as the command runs (processing included)."""
    if not args.monitor:
        return body(None)
    from acquisition.monitor.cli import alongside, check_http, token_of

    token = token_of(args)
    try:
        check_http(args.http, token)
    except ValueError as exc:
        print(f"monitor: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    with alongside(args.http, token) as observer:
        return body(observer)


def _run_session(call):
    """``call()``'s (run directory, outcome), or the exit status its error means."""
    aborted, bad_input, instrument_error = _session_errors()
    try:
        return call()
    except bad_input as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    except (aborted, *instrument_error) as exc:
        print(f"campaign failed: {exc}", file=sys.stderr)
        return EXIT_FAILED


def cmd_start(args: argparse.Namespace) -> int:
    """dry-run / run: a new run directory, the campaign, then (dry runs) processing."""
    return _with_monitor(args, lambda observer: _start(args, observer))


def _start(args: argparse.Namespace, observer) -> int:
    from acquisition import session

    ran = _run_session(
        lambda: session.start(
            args.config, args.out, dry=args.command == "dry-run", observer=observer
        )
    )
    if isinstance(ran, int):
        return ran
    run_dir, outcome = ran
    code = _report(run_dir, outcome)
    if code == EXIT_OK and args.command == "dry-run" and not args.no_process:
        from acquisition.config import parse_config
        from instruments.validation import read_yaml

        # the campaign as run (the config file may have been edited since it started)
        config_path = run_dir.config_path
        return _process(run_dir, parse_config(read_yaml(config_path), str(config_path)), None)
    return code


def cmd_resume(args: argparse.Namespace) -> int:
    """resume: what is missing from a run directory, then (dry runs) processing."""
    return _with_monitor(args, lambda observer: _resume(args, observer))


def _resume(args: argparse.Namespace, observer) -> int:
    from acquisition import session
    from acquisition.config import parse_config
    from instruments.validation import read_yaml

    ran = _run_session(lambda: session.resume(args.run_dir, observer=observer))
    if isinstance(ran, int):
        return ran
    run_dir, outcome = ran
    code = _report(run_dir, outcome)
    starts = [r for r in run_dir.manifest.read().of_type("run") if r.get("event") == "start"]
    if code == EXIT_OK and starts and starts[0].get("mode") == "dry-run" and not args.no_process:
        campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
        return _process(run_dir, campaign, None)
    return code


def cmd_process(args: argparse.Namespace) -> int:
    """(Re)process run directories' captures into their processed/ (one cluster for all)."""
    from acquisition.config import parse_config
    from acquisition.run_dir import RunDirectory, RunDirectoryError
    from instruments.validation import ConfigError, read_yaml

    runs = []
    for path in args.run_dir:
        try:
            run_dir = RunDirectory.open(path)
            campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
        except (RunDirectoryError, ConfigError) as exc:
            print(exc, file=sys.stderr)
            return EXIT_BAD_INPUT
        runs.append((run_dir, campaign))
    if args.workers is not None and args.workers < 1:
        print(f"process: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.workers is not None and args.scheduler is not None:
        print("process: --workers sizes the local cluster; not with --scheduler", file=sys.stderr)
        return EXIT_BAD_INPUT
    return _process_runs(runs, args.workers, args.scheduler)


def _process(run_dir, campaign, workers) -> int:
    return _process_runs([(run_dir, campaign)], workers, None)


def _verified(run_dir) -> tuple[int | None, list]:
    """(exit status if the run cannot be processed, its damaged captures)."""
    from acquisition.integrity import describe, verify_run
    from acquisition.run_dir import RunDirectoryError

    try:
        report = verify_run(run_dir)  # sha512 of every capture; processing reads the intact ones
    except RunDirectoryError as exc:  # a manifest damaged other than in its last line
        print(f"process: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT, []
    for line in describe(report.damaged):
        print(f"process: {line}", file=sys.stderr)
    if not report.intact:
        hint = f"; measure them again with: python run_campaign.py resume {run_dir.path}"
        print(
            f"process: {run_dir.path} has no intact capture to process"
            f"{hint if report.damaged else ''}",
            file=sys.stderr,
        )
        return EXIT_FAILED, report.damaged
    return None, report.damaged


def _process_runs(runs, workers, scheduler) -> int:
    """Plan every run, process them all (in this process for one worker or one part, else
    on one Dask cluster: processing.cluster), then report each run. A local cluster starts on
    a background thread while the runs are verified and planned
    (processing.cluster.client_in_background)."""
    from processing.cluster import client_in_background

    if scheduler is not None or workers == 1:
        return _plan_and_process(runs, workers, scheduler, None)
    with client_in_background(None, workers) as local:
        return _plan_and_process(runs, workers, scheduler, local)


def _plan_and_process(runs, workers, scheduler, local) -> int:
    from processing.pipeline import pipeline_for, run_in_process

    console = _console()
    codes, planned = [], []  # planned: (run_dir, pipeline, plan, damaged)
    for run_dir, campaign in runs:
        code, damaged = _verified(run_dir)
        if code is not None:
            codes.append(code)
            continue
        pipeline = pipeline_for(campaign.kind)
        try:
            planned.append((run_dir, pipeline, pipeline.plan(run_dir.path), damaged))
        except pipeline.error as exc:
            print(f"process: {exc}", file=sys.stderr)
            codes.append(EXIT_FAILED)
    if not planned:
        return max(codes, default=EXIT_OK)
    parts = sum(len(plan.parts) for _, _, plan, _ in planned)
    if scheduler is None and (workers == 1 or parts <= 1):
        outcomes = []
        for run_dir, pipeline, plan, _ in planned:
            console.print(f"processing {run_dir.path} ...")
            try:
                outcomes.append(run_in_process(pipeline, plan))
            except pipeline.error as exc:
                outcomes.append(exc)
    else:
        try:
            outcomes = _on_cluster(console, planned, workers, scheduler, local)
        except ConnectionError as exc:
            print(f"process: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    for (run_dir, pipeline, _, damaged), outcome in zip(planned, outcomes, strict=True):
        codes.append(_report_processed(console, run_dir, pipeline, outcome, damaged))
    return max(codes)


def _on_cluster(console, planned, workers, scheduler, local=None) -> list:
    """Process the planned runs on the scheduler's cluster, or on the local cluster that
    ``local()`` returns (already starting), or on a new local one."""
    from contextlib import nullcontext

    from processing.cluster import dashboard_link, open_client, process_many

    cluster = nullcontext(local()) if local is not None else open_client(scheduler, workers)
    with cluster as client:
        link = dashboard_link(client)
        where = scheduler or f"a local cluster of {workers or 'one worker per core'}"
        console.print(f"processing {len(planned)} run(s) on {where}")
        console.print(
            f"Dask dashboard: {link}" if link else "Dask dashboard: install bokeh to see it"
        )
        for run_dir, *_ in planned:
            console.print(f"processing {run_dir.path} ...")
        runs = [(pipeline, plan) for _, pipeline, plan, _ in planned]
        return [outcome for _, outcome in process_many(client, runs)]


def _report_processed(console, run_dir, pipeline, outcome, damaged) -> int:
    import json

    if isinstance(outcome, BaseException):
        if not isinstance(outcome, pipeline.error):
            raise outcome  # a bug, not a run that cannot be processed
        print(f"process: {run_dir.path}: {outcome}", file=sys.stderr)
        return EXIT_FAILED
    console.print(json.dumps(pipeline.summary(outcome), indent=1))
    console.print(f"outputs in {run_dir.processed}")
    if damaged:
        print(
            f"process: {len(damaged)} damaged capture(s) left out (listed in metrics.json "
            f"under damaged_captures); measure them again with: "
            f"python run_campaign.py resume {run_dir.path}",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


def cmd_status(args: argparse.Namespace) -> int:
    """What is done, what is missing, and the faults of a run."""
    from rich.table import Table
    from rich.text import Text

    from acquisition.config import parse_config
    from acquisition.plan import build_plan
    from acquisition.run_dir import RunDirectory, RunDirectoryError
    from acquisition.session import capture_state
    from instruments.validation import ConfigError, read_yaml

    try:
        run_dir = RunDirectory.open(args.run_dir)
        campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
        reading = run_dir.manifest.read()
    except (RunDirectoryError, ConfigError) as exc:
        print(exc, file=sys.stderr)
        return EXIT_BAD_INPUT
    plan = build_plan(campaign)
    state = capture_state(run_dir, plan, repair=False)
    events = list(reading.of_type("run"))
    faults = reading.faults()
    console = _console()
    table = Table(title=f"{run_dir.path} ({campaign.name}, {campaign.kind})", show_header=False)
    table.add_column(style="bold")
    table.add_column()
    bad = [state.verdicts[c] for c in state.missing]
    by_status = {s: [v for v in bad if v.status == s] for s in ("corrupt", "truncated", "missing")}
    rows = [
        ("planned captures", str(len(plan.captures()))),
        ("complete and verified", str(len(state.verified))),
        ("corrupt (sha512 or metadata)", str(len(by_status["corrupt"]))),
        ("truncated", str(len(by_status["truncated"]))),
        ("missing", str(len(by_status["missing"]))),
        ("set aside and measured again", str(len(reading.damaged()))),
        ("faults recorded", str(len(faults))),
        ("last event", f"{events[-1]['event']} ({events[-1].get('mode', '')})" if events else "-"),
    ]
    if reading.torn_line is not None:
        rows.append(("manifest", "torn last line (a crash); resume repairs it"))
    for k, v in rows:
        table.add_row(Text(k), Text(v))
    console.print(table)
    for status, verdicts in by_status.items():
        shown = verdicts if status != "missing" else verdicts[:8]
        for v in shown:
            console.print(Text(f"{status}: {v.capture_id} ({v.reason})"))
        if len(shown) < len(verdicts):
            console.print(Text(f"{status}: ... and {len(verdicts) - len(shown)} more"))
    if bad:
        console.print(
            Text(f"resume measures these again: python run_campaign.py resume {run_dir.path}")
        )
    if faults:
        ft = Table(title="faults")
        for col in ("step", "capture", "attempt", "error", "action"):
            ft.add_column(col)
        for f in faults[-20:]:
            err = f.get("error", {})
            ft.add_row(
                *(
                    Text(str(x))
                    for x in (
                        f.get("step"),
                        f.get("capture_id") or "",
                        f.get("attempt"),
                        f"{err.get('type')}: {err.get('instrument')}: {err.get('message')}",
                        f.get("action"),
                    )
                )
            )
        console.print(ft)
    return EXIT_OK


def _add_monitor_option(p: argparse.ArgumentParser) -> None:
    from acquisition.monitor.cli import add_http_arguments

    p.add_argument(
        "--monitor", action="store_true", help="serve the live monitor page (see --http)"
    )
    add_http_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        # the console script is "mmsense"; every other way in is this file
        prog="mmsense" if sys.argv and Path(sys.argv[0]).name == "mmsense" else "run_campaign.py",
        description="mmsense: 28 GHz radio-sensing campaigns, real or simulated.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every command")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("check", help="validate a config and print its plan")
    p.add_argument("config", help="campaign config YAML")
    p.add_argument("--figure", metavar="PATH", help="also draw the scenario and plan to PATH")
    p.add_argument("--steps", action="store_true", help="also list the plan's steps by kind")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("schema", help="print the JSON Schema of campaign configs")
    p.set_defaults(func=cmd_schema)

    for name, what in (("dry-run", "simulated instruments"), ("run", "real instruments")):
        p = sub.add_parser(name, help=f"run a campaign on {what}")
        p.add_argument("config")
        p.add_argument("--out", metavar="DIR")
        if name == "dry-run":
            p.add_argument("--no-process", action="store_true", help="skip processing")
        _add_monitor_option(p)
        p.set_defaults(func=cmd_start, no_process=False)
    p = sub.add_parser("resume", help="finish an interrupted run")
    p.add_argument("run_dir")
    p.add_argument("--no-process", action="store_true", help="dry runs: skip processing")
    _add_monitor_option(p)
    p.set_defaults(func=cmd_resume)
    p = sub.add_parser("process", help="(re)process runs' captures (on Dask)")
    p.add_argument("run_dir", nargs="+", help="run directories, processed on one cluster")
    p.add_argument(
        "--workers",
        type=int,
        help="worker processes of the local Dask cluster (default: one per core; 1: no cluster)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786); its workers must see the run "
        "directories at the same paths",
    )
    p.set_defaults(func=cmd_process)
    p = sub.add_parser("status", help="what is done, missing and faulted in a run")
    p.add_argument("run_dir")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser("monitor", help="live monitor page of a campaign or a run directory")
    from acquisition.monitor.cli import add_monitor_arguments

    add_monitor_arguments(p)
    p.set_defaults(func=cmd_monitor)
    p = sub.add_parser("agent", help="remote node agent (bistatic BS side)")
    from acquisition.node import add_agent_arguments

    add_agent_arguments(p)
    p.set_defaults(func=cmd_agent)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.verbose:
        import logging

        logging.basicConfig(level=logging.DEBUG, format="%(name)s %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
