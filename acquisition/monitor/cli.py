"""``run_campaign.py monitor (RUN_DIR | --connect ENDPOINT) [--http HOST:PORT] [--token T]``
and the monitor that ``dry-run``/``run --monitor`` start alongside a campaign.

With ``--monitor`` the campaign's process only publishes (:class:`EventPublisher`); the page
is served by a child process (``python -m acquisition.monitor --connect ...``), so neither the
browsers nor the drawing of figures share the campaign's interpreter.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from acquisition.monitor.publisher import EventPublisher, InsecureMonitorBind

DEFAULT_HTTP = "127.0.0.1:8765"
TOKEN_ENV = "MMSENSE_MONITOR_TOKEN"
EXIT_OK, EXIT_BAD_INPUT = 0, 2


def add_monitor_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("run_dir", nargs="?", help="replay (and follow) this run directory")
    src.add_argument(
        "--connect", metavar="ENDPOINT", help="a live campaign's monitor endpoint (tcp://...)"
    )
    add_http_arguments(p)


def add_http_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--http",
        default=DEFAULT_HTTP,
        metavar="HOST:PORT",
        help=f"where to serve the page (default {DEFAULT_HTTP}; beyond loopback needs a token)",
    )
    p.add_argument(
        "--token",
        default=None,
        help=f"required on every request when set (default: ${TOKEN_ENV})",
    )


def token_of(args: argparse.Namespace) -> str | None:
    """``--token``, else ``$MMSENSE_MONITOR_TOKEN``, else none."""
    return args.token or os.environ.get(TOKEN_ENV) or None


def check_http(http: str, token: str | None) -> None:
    """Raise ``ValueError`` for a bad ``--http`` or a non-loopback one without a token."""
    from acquisition.monitor.server import check_bind, parse_http

    host, _ = parse_http(http)
    check_bind(host, token)


def run_monitor_command(args: argparse.Namespace) -> int:
    from acquisition.monitor.server import check_bind, follow_run_dir, follow_stream, parse_http
    from acquisition.run_dir import RunDirectory, RunDirectoryError

    token = token_of(args)
    try:
        host, port = parse_http(args.http)
        check_bind(host, token)
        if args.connect:
            EventPublisher.check_endpoint(args.connect)
            endpoint = args.connect

            async def source(hub):  # type: ignore[no-untyped-def]
                await follow_stream(hub, endpoint)
        else:
            run_path = Path(args.run_dir)
            RunDirectory.open(run_path)

            async def source(hub):  # type: ignore[no-untyped-def]
                await follow_run_dir(hub, run_path)
    except (ValueError, InsecureMonitorBind, RunDirectoryError) as exc:
        print(f"monitor: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    def ready(url: str) -> None:
        print(f"monitor: {url}", flush=True)

    from acquisition.monitor.server import serve

    try:
        asyncio.run(serve(source, host, port, token=token, on_ready=ready))
    except OSError as exc:
        print(f"monitor: cannot serve on {args.http}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m acquisition.monitor")
    add_monitor_arguments(parser)
    return run_monitor_command(parser.parse_args(argv))


@contextlib.contextmanager
def alongside(http: str, token: str | None) -> Iterator[EventPublisher]:
    """A publisher for a campaign in this process and the page served by a child process.

    Bad ``--http``/token input raises ``ValueError`` before anything starts.
    """
    check_http(http, token)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # this checkout, installed or not
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    if token:
        env[TOKEN_ENV] = token  # not on the command line, where ps would show it
    with EventPublisher() as publisher:
        child = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "acquisition.monitor",
                "--connect",
                publisher.endpoint,
                "--http",
                http,
            ],
            env=env,
        )
        print(
            f"monitor stream: {publisher.endpoint} (another page on it: run_campaign.py "
            f"monitor --connect {publisher.endpoint} --http HOST:PORT)",
            file=sys.stderr,
            flush=True,
        )
        try:
            yield publisher
        finally:
            publisher.close()
            child.terminate()
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
