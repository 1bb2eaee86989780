"""The live event stream of a campaign, over ZMQ, and the client that follows it.

:class:`EventPublisher` is the runner's :class:`~acquisition.monitor.events.Observer`. Its
``emit`` only puts the event on a bounded queue (a full queue drops the event and counts it),
so the campaign never waits for a watcher. A worker thread numbers the events, folds them into
a :class:`~acquisition.monitor.events.MonitorState` and publishes them; the summaries
(:mod:`acquisition.monitor.summaries`) are computed in two niced worker processes
(:mod:`acquisition.monitor.worker`; one for per-capture summaries, one for charts and RSRP
matrices), each with a few jobs at most in flight: a job that would queue behind them is
dropped and counted, so a slow chart never piles up work, and no computation shares the
campaign's interpreter.

Sockets (JSON, one frame per message, like the node agent's monitor socket)
---------------------------------------------------------------------------
* **Stream**, PUB: ``[type, event]`` frames, every event with a ``seq``. A subscriber that
  cannot keep up loses frames at its high-water mark (ZMQ's PUB never blocks).
* **Snapshot**, REP on :attr:`EventPublisher.endpoint` (what ``monitor --connect`` takes):
  ``{"op": "hello"}`` answers the stream's endpoint; ``{"op": "snapshot"}`` answers the state
  so far (and the latest chart/RSRP PNGs) with its ``seq``. That is ZeroMQ's "clone" pattern:
  a monitor started mid-campaign subscribes, waits for its first frame, takes a snapshot, and
  applies only the frames numbered after it; a gap in the numbers makes it take a new one.
  Nothing else is answered: the stream only reads, it cannot command an instrument.

Both sockets are loopback-only: the stream carries no credentials of its own. To watch from
another host, serve the page (:mod:`acquisition.monitor.server`) with a token.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import zmq

from acquisition.monitor.events import MonitorState

log = logging.getLogger("mmsense.monitor")

DEFAULT_QUEUE_SIZE = 10_000
DEFAULT_HEARTBEAT_S = 1.0
POLL_S = 0.02


class InsecureMonitorBind(ValueError):
    """A monitor stream or page asked to listen beyond loopback without a token."""


def _require_loopback(endpoint: str, what: str) -> None:
    from acquisition.node import is_loopback_endpoint

    if not is_loopback_endpoint(endpoint):
        raise InsecureMonitorBind(
            f"{what} {endpoint!r} is not a loopback endpoint: the event stream has no "
            "authentication; bind it to 127.0.0.1 and serve the page with --http HOST:PORT "
            "--token TOKEN to watch from elsewhere"
        )


class _Lane:
    """One summary process (:mod:`acquisition.monitor.worker`) with at most ``depth`` jobs in
    flight. A job beyond that waits in a single slot; a newer one takes the slot and the older
    is dropped and counted, so the newest location or capture is always summarised."""

    def __init__(self, name: str, depth: int, done: Callable[[Any], None]):
        self.name, self.depth, self.done = name, depth, done
        self.proc: subprocess.Popen[str] | None = None
        self.in_flight = 0
        self.dropped = 0
        self.failed = 0
        self._waiting: tuple[str, tuple[Any, ...]] | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Start the worker now (it imports processing while the campaign prepares)."""
        with self._lock:
            if self.proc is not None:
                return
            env = dict(os.environ)
            root = str(Path(__file__).resolve().parents[2])  # this checkout, installed or not
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "acquisition.monitor.worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                env=env,
            )
        threading.Thread(target=self._read, name=f"monitor-{self.name}", daemon=True).start()

    def submit(self, fn: str, *args: Any) -> bool:
        """Send a job (True), or keep it in the waiting slot while ``depth`` are in flight."""
        self.start()
        with self._lock:
            if self.in_flight >= self.depth:
                if self._waiting is not None:
                    self.dropped += 1
                self._waiting = (fn, args)
                return False
            self.in_flight += 1
        return self._send(fn, args)

    def _send(self, fn: str, args: tuple[Any, ...]) -> bool:
        """Write one job (already counted in flight) to the worker."""
        assert self.proc is not None and self.proc.stdin is not None
        try:  # jobs are short lines and at most ``depth`` wait: the pipe never fills
            self.proc.stdin.write(json.dumps({"fn": fn, "args": list(args)}) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            with self._lock:
                self.in_flight -= 1
                self.failed += 1
            return False
        return True

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                answer = json.loads(line)
            except ValueError:
                answer = {"error": f"unreadable answer {line[:80]!r}"}
            if "error" in answer:
                with self._lock:
                    self.failed += 1
                log.warning("monitor %s summary failed: %s", self.name, answer["error"])
            elif answer.get("event") is not None:
                self.done(answer["event"])  # before the job stops counting: close() waits
            with self._lock:
                waiting, self._waiting = self._waiting, None
                if waiting is None:
                    self.in_flight = max(0, self.in_flight - 1)
            if waiting is not None:  # one job done, the waiting one takes its place
                self._send(*waiting)

    def wait_idle(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while (self.in_flight or self._waiting) and time.monotonic() < deadline:
            time.sleep(POLL_S)
        return not (self.in_flight or self._waiting)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            for stream in (self.proc.stdin, self.proc.stdout):
                with contextlib.suppress(OSError):
                    stream.close()  # type: ignore[union-attr]
            self.proc = None


class EventPublisher:
    """Publishes a campaign's events (see the module docstring). Use as a context manager.

    ``summaries``: compute per-capture summaries, charts and RSRP matrices (needs the run
    directory on this host). ``drain_timeout_s``: on close, how long to wait for charts still
    being computed before dropping them.
    """

    def __init__(
        self,
        bind: str = "tcp://127.0.0.1:*",
        *,
        pub_bind: str = "tcp://127.0.0.1:*",
        queue_size: int = DEFAULT_QUEUE_SIZE,
        heartbeat_s: float = DEFAULT_HEARTBEAT_S,
        summaries: bool = True,
        drain_timeout_s: float = 60.0,
    ):
        _require_loopback(bind, "monitor snapshot endpoint")
        _require_loopback(pub_bind, "monitor stream endpoint")
        if queue_size < 1 or heartbeat_s <= 0 or drain_timeout_s < 0:
            raise ValueError(
                "queue_size must be >= 1, heartbeat_s > 0 and drain_timeout_s >= 0, got "
                f"{queue_size}, {heartbeat_s}, {drain_timeout_s}"
            )
        self._bind, self._pub_bind = bind, pub_bind
        self.heartbeat_s, self.summaries, self.drain_timeout_s = (
            heartbeat_s,
            summaries,
            drain_timeout_s,
        )
        self._queue: queue.Queue[dict[str, Any]] = queue.Queue(maxsize=queue_size)
        self._results: queue.Queue[dict[str, Any]] = queue.Queue()
        self.state = MonitorState()
        self.dropped_events = 0
        self.quick = _Lane("capture", 16, self._results.put)
        self.heavy = _Lane("chart", 1, self._results.put)
        self._run_dir: str | None = None
        self._kind: str | None = None
        self._closing = threading.Event()
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None
        self.endpoint = ""
        self.pub_endpoint = ""

    @staticmethod
    def check_endpoint(endpoint: str) -> None:
        """Raise :class:`InsecureMonitorBind` unless ``endpoint`` is loopback."""
        _require_loopback(endpoint, "monitor endpoint")

    # ------------------------------------------------------------------ the runner's side
    def emit(self, event: dict[str, Any]) -> None:
        """Queue ``event`` for publication; never blocks (a full queue drops and counts it)."""
        if self._closing.is_set():
            return
        try:
            self._queue.put_nowait({"time": time.time(), **event})
        except queue.Full:
            self.dropped_events += 1

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> EventPublisher:
        self._ctx = zmq.Context()
        self._pub = self._ctx.socket(zmq.PUB)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._pub.setsockopt(zmq.SNDHWM, 1000)
        self._pub.bind(self._pub_bind)
        self.pub_endpoint = self._pub.getsockopt_string(zmq.LAST_ENDPOINT)
        self._rep = self._ctx.socket(zmq.REP)
        self._rep.setsockopt(zmq.LINGER, 0)
        self._rep.bind(self._bind)
        self.endpoint = self._rep.getsockopt_string(zmq.LAST_ENDPOINT)
        self._thread = threading.Thread(target=self._loop, name="monitor-publisher", daemon=True)
        self._thread.start()
        if self.summaries:
            for lane in (self.quick, self.heavy):
                lane.start()
        return self

    def __enter__(self) -> EventPublisher:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self, drain_timeout_s: float | None = None) -> None:
        """Publish what is queued, wait (bounded) for charts in progress, then stop."""
        if self._thread is None or self._stopped.is_set():
            return
        wait_s = self.drain_timeout_s if drain_timeout_s is None else drain_timeout_s
        self._closing.set()
        deadline = time.monotonic() + wait_s
        while not self._queue.empty() and time.monotonic() < deadline:
            time.sleep(POLL_S)
        for lane in (self.quick, self.heavy):
            lane.wait_idle(max(0.0, deadline - time.monotonic()))
        if self.state.data["status"] == "running":  # a crash, a full disk: no end event came
            self._results.put({"type": "end", "outcome": "stopped", "time": time.time()})
        time.sleep(3 * POLL_S)  # the loop publishes the last results
        self._stopped.set()
        self._thread.join(timeout=5.0)
        for lane in (self.quick, self.heavy):
            lane.close()
        self._pub.close()
        self._rep.close()
        self._ctx.term()

    # ------------------------------------------------------------------ the worker thread
    def counts(self) -> dict[str, int]:
        return {
            "dropped_events": self.dropped_events,
            "dropped_summaries": self.quick.dropped,
            "dropped_charts": self.heavy.dropped,
            "failed_summaries": self.quick.failed + self.heavy.failed,
        }

    def _loop(self) -> None:
        poller = zmq.Poller()
        poller.register(self._rep, zmq.POLLIN)
        next_beat = 0.0
        while not self._stopped.is_set():
            if dict(poller.poll(int(POLL_S * 1000))).get(self._rep):
                self._answer()
            for source in (self._queue, self._results):
                while True:
                    try:
                        event = source.get_nowait()
                    except queue.Empty:
                        break
                    self._publish(event)
                    if source is self._queue:
                        self._summarise(event)
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + self.heartbeat_s
                self._publish({"type": "heartbeat", "time": time.time(), **self.counts()})

    def _answer(self) -> None:
        try:
            request = json.loads(self._rep.recv())
            op = request.get("op") if isinstance(request, dict) else None
        except (ValueError, zmq.ZMQError):
            op = None
        if op == "hello":
            reply: dict[str, Any] = {"ok": True, "pub_endpoint": self.pub_endpoint}
        elif op == "snapshot":
            reply = {"ok": True, "state": self.state.to_json(), "blobs": self.state.blobs_b64()}
        else:
            reply = {
                "ok": False,
                "error": "the monitor stream is read-only: it answers 'hello' and 'snapshot'",
            }
        with contextlib.suppress(zmq.ZMQError):
            self._rep.send(json.dumps(reply).encode())

    def _publish(self, event: dict[str, Any]) -> None:
        event["seq"] = self.state.seq + 1
        self.state.apply(event)
        with contextlib.suppress(zmq.ZMQError):
            self._pub.send_multipart(
                [str(event.get("type")).encode(), json.dumps(event).encode()], zmq.NOBLOCK
            )

    def _summarise(self, event: dict[str, Any]) -> None:
        kind = event.get("type")
        if kind == "start":
            self._run_dir, self._kind = event.get("run_dir"), event.get("kind")
        if not self.summaries or self._run_dir is None:
            return
        if kind == "capture" and event.get("capture_id"):
            captures = os.path.join(self._run_dir, "captures")
            self.quick.submit("capture_summary", captures, event["capture_id"])
            if self._kind == "bistatic_ssb":
                self.heavy.submit("sweep_rsrp", self._run_dir, event["capture_id"])
        elif kind == "location_done" and self._kind == "monostatic":
            location = event.get("location")
            if isinstance(location, int):
                self.heavy.submit("location_chart", self._run_dir, location)


# ----------------------------------------------------------------------------- the client


class MonitorClient:
    """Follows a publisher: snapshot first, then the stream (asyncio, for the page's server).

    ``async for changed in client.follow()`` yields the set of state keys each applied event
    (or new snapshot) changed; :attr:`state` is the state so far.
    """

    def __init__(self, endpoint: str, *, timeout_s: float = 5.0):
        _require_loopback(endpoint, "monitor --connect endpoint")
        self.endpoint, self.timeout_s = endpoint, timeout_s
        self.state = MonitorState()
        self.snapshots = 0
        self.gaps = 0
        self.connected = False

    async def _request(self, ctx: Any, op: str) -> dict[str, Any]:
        sock = ctx.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        try:
            sock.connect(self.endpoint)
            await sock.send(json.dumps({"op": op}).encode())
            if not await sock.poll(int(self.timeout_s * 1000)):
                raise TimeoutError(f"no reply from the monitor stream at {self.endpoint}")
            return json.loads(await sock.recv())
        finally:
            sock.close()

    async def follow(self) -> AsyncIterator[set[str]]:
        import zmq.asyncio

        ctx = zmq.asyncio.Context()
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.RCVHWM, 10_000)
        try:
            while True:
                try:
                    hello = await self._request(ctx, "hello")
                    break
                except TimeoutError:
                    self.connected = False
            sub.connect(hello["pub_endpoint"])
            sub.setsockopt(zmq.SUBSCRIBE, b"")
            pending: deque[dict[str, Any]] = deque()
            pending.append(json.loads((await sub.recv_multipart())[1]))  # joined: take a snapshot
            await self._snapshot(ctx)
            yield set(self.state.to_json())
            while True:
                while pending:
                    event = pending.popleft()
                    seq = int(event.get("seq", 0))
                    if seq <= self.state.seq:
                        continue
                    if seq > self.state.seq + 1:  # frames lost: start again from a snapshot
                        self.gaps += 1
                        pending.clear()
                        await self._snapshot(ctx)
                        yield set(self.state.to_json())
                        break
                    yield self.state.apply(event)
                if await sub.poll(int(3 * DEFAULT_HEARTBEAT_S * 1000)):
                    pending.append(json.loads((await sub.recv_multipart())[1]))
                    self.connected = True
                else:
                    self.connected = False  # the publisher is gone or stalled: keep the state
                    yield {"publisher"}
        finally:
            sub.close()
            ctx.term()

    async def _snapshot(self, ctx: Any) -> None:
        reply = await self._request(ctx, "snapshot")
        self.state = MonitorState.from_snapshot(reply)
        self.snapshots += 1
        self.connected = True
