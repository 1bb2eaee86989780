"""The monitor's web page: an aiohttp server pushing the campaign's state to browsers (SSE).

Why aiohttp: one well-kept dependency that is both the HTTP server and its test client, with
streaming responses for Server-Sent Events (the browser's ``EventSource`` reconnects by
itself), static files, and an asyncio loop that also runs the ZMQ subscriber
(``zmq.asyncio``). Why SSE rather than WebSocket: the page only reads, so a one-way stream
is all it needs.

Routes (all GET; nothing here can reach an instrument)
------------------------------------------------------
``/``                 the page (``static/index.html``; its script and style are shipped in the
                      package and served from ``/static``: no CDN, no internet)
``/api/state``        the state so far (JSON)
``/api/events``       SSE: a ``snapshot`` of the state, then ``patch`` messages with the
                      top-level keys that changed
``/chart.png``        the latest range-angle charts (monostatic)
``/rsrp.png``         the latest RSRP matrix (bistatic)
``/floorplan.png``    the floor plan with the planned and visited poses and the map points,
                      drawn with matplotlib (as ``processed/figures`` are) when they change

Many browsers, none of which can slow anything: every SSE client has a bounded queue; a
client whose queue is full loses its pending patches (counted) and is sent a fresh snapshot
instead, so it catches up without holding memory. The campaign is not in this process at all
when it runs with ``--monitor`` or is followed with ``--connect``.

Security: the server binds to loopback unless given a token; a non-loopback bind without one
is refused before anything listens. With a token every request must carry it (``Authorization:
Bearer TOKEN``, ``?token=TOKEN`` -- which sets a cookie so the page's own requests carry it --
or that cookie); anything else is answered 401.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import io
import ipaddress
import json
import logging
from collections.abc import Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import web

from acquisition.monitor.events import MonitorState
from acquisition.monitor.publisher import InsecureMonitorBind

log = logging.getLogger("mmsense.monitor")

COOKIE = "mmsense_monitor_token"
CLIENT_QUEUE = 64  # patches a browser may lag behind before it is sent a snapshot instead
STATIC = resources.files("acquisition.monitor") / "static"
HEARTBEAT_S = 10.0  # an SSE comment this often keeps proxies and the browser's stream alive


def is_loopback_host(host: str) -> bool:
    """True for a loopback address or ``localhost``; False for 0.0.0.0, '' and interfaces."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_http(text: str) -> tuple[str, int]:
    """``HOST:PORT`` of ``--http`` (port 0: any free port)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--http must be HOST:PORT, like 127.0.0.1:8765, got {text!r}")
    return host.strip("[]"), int(port)


class _Client:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[str, dict[str, Any]]] = asyncio.Queue(CLIENT_QUEUE)
        self.resets = 0


class Hub:
    """The state the page shows, and the browsers following it."""

    def __init__(self) -> None:
        self.state = MonitorState()
        self.clients: set[_Client] = set()
        self.dropped_patches = 0
        self.source: dict[str, Any] = {}

    def full(self) -> dict[str, Any]:
        return {**self.state.to_json(), "source": self.source, "server": self.counts()}

    def counts(self) -> dict[str, int]:
        return {"browsers": len(self.clients), "dropped_patches": self.dropped_patches}

    def publish(self, changed: set[str]) -> None:
        """Send the ``changed`` keys of the state to every browser (never waits)."""
        if not changed or not self.clients:
            return
        full = self.full()
        patch = {k: full[k] for k in changed | {"seq", "server", "source"} if k in full}
        for client in list(self.clients):
            try:
                client.queue.put_nowait(("patch", patch))
            except asyncio.QueueFull:
                self.dropped_patches += 1
                client.resets += 1
                while not client.queue.empty():
                    client.queue.get_nowait()
                client.queue.put_nowait(("snapshot", self.full()))


# ----------------------------------------------------------------------------- sources


async def follow_stream(hub: Hub, endpoint: str) -> None:
    """Feed ``hub`` from a publisher's stream (``monitor --connect``)."""
    from acquisition.monitor.publisher import MonitorClient

    client = MonitorClient(endpoint)
    hub.source = {"mode": "live", "endpoint": endpoint, "connected": False}
    async for changed in client.follow():
        hub.state = client.state
        hub.source = {
            "mode": "live",
            "endpoint": endpoint,
            "connected": client.connected,
            "snapshots": client.snapshots,
            "gaps": client.gaps,
        }
        hub.publish(changed | {"source"})


async def follow_run_dir(hub: Hub, run_path: str | Path, *, poll_s: float = 1.0) -> None:
    """Feed ``hub`` from a run directory (a replay, which follows a run still being written)."""
    from acquisition.monitor.replay import RunReplay

    loop = asyncio.get_running_loop()
    replay = RunReplay(run_path)
    hub.source = {"mode": "replay", "run_dir": str(replay.run.path)}
    while True:
        events = await loop.run_in_executor(None, replay.poll)
        changed: set[str] = set()
        for event in events:
            hub.state.seq += 1
            event["seq"] = hub.state.seq
            changed |= hub.state.apply(event)
        hub.publish(changed)
        await asyncio.sleep(poll_s)


# ----------------------------------------------------------------------------- the app


def _token_middleware(token: str) -> Callable[..., Awaitable[web.StreamResponse]]:
    expected = token.encode()

    @web.middleware
    async def check(
        request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        given = request.query.get("token")
        via_query = given is not None
        if given is None:
            auth = request.headers.get("Authorization", "")
            given = auth[7:] if auth.startswith("Bearer ") else request.cookies.get(COOKIE)
        if given is None or not hmac.compare_digest(given.encode(), expected):
            return web.Response(status=401, text="401: this monitor needs its token\n")
        response = await handler(request)
        if via_query and not response.prepared:
            response.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
        return response

    return check


def _read_static(name: str) -> bytes:
    return (STATIC / name).read_bytes()


def floor_plan_png(state: dict[str, Any], floor_plan: Any) -> bytes:
    """The floor plan, the planned poses (grey), those visited (green), the map points and,
    for a bistatic run, the BS."""
    from matplotlib.figure import Figure

    from processing.plan_figure import draw_floor_plan

    fig = Figure(figsize=(9, 3.2))
    ax = fig.add_subplot(1, 1, 1)
    if floor_plan is not None:
        draw_floor_plan(ax, floor_plan)
    planned, done, points = (
        state.get(k) or [] for k in ("poses_planned", "poses_done", "map_points")
    )
    if planned:
        ax.plot(*zip(*planned, strict=True), "o", color="0.75", ms=4, label="planned")
    if done:
        ax.plot(
            *zip(*done, strict=True), "o-", color="tab:green", ms=5, label=f"done ({len(done)})"
        )
        ax.plot(*done[-1], "*", color="tab:green", ms=14)
    if points:
        ax.plot(
            *zip(*points, strict=True), ".", color="tab:red", ms=4, label=f"map ({len(points)})"
        )
    bs = state.get("bs_position_m")
    if bs:
        ax.plot(*bs[:2], "^", color="tab:blue", ms=9, label="BS")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if planned or done or points or bs:
        ax.legend(fontsize=7, loc="upper right")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=80)
    return buf.getvalue()


class _Page:
    """The page's request handlers over one :class:`Hub` (all GET, all read-only)."""

    def __init__(self, hub: Hub):
        self.hub = hub
        self._floor_key: Any = None
        self._floor_png = b""
        self._plan: Any = None
        self._plan_run: str | None = None

    async def index(self, request: web.Request) -> web.Response:
        return web.Response(body=_read_static("index.html"), content_type="text/html")

    async def static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        types = {".js": "application/javascript", ".css": "text/css"}
        suffix = Path(name).suffix
        if "/" in name or suffix not in types or not (STATIC / name).is_file():
            raise web.HTTPNotFound()
        return web.Response(body=_read_static(name), content_type=types[suffix])

    async def state(self, request: web.Request) -> web.Response:
        return web.json_response(self.hub.full())

    def blob(self, name: str) -> Callable[[web.Request], Awaitable[web.Response]]:
        """The handler of the latest ``name`` PNG (``chart`` or ``rsrp``)."""

        async def handler(request: web.Request) -> web.Response:
            data = self.hub.state.blobs.get(name)
            if not data:
                raise web.HTTPNotFound(text=f"no {name} yet")
            return _png_response(data)

        return handler

    async def floorplan(self, request: web.Request) -> web.Response:
        """The floor plan, drawn again (off the loop) only when what it shows has changed."""
        loop = asyncio.get_running_loop()
        d = self.hub.state.data
        run_dir = d.get("campaign", {}).get("run_dir")
        if run_dir and self._plan_run != run_dir:
            from acquisition.monitor.summaries import floor_plan_of

            self._plan = await loop.run_in_executor(None, floor_plan_of, run_dir)
            self._plan_run = run_dir
        key = (run_dir, len(d["poses_planned"]), len(d["poses_done"]), len(d["map_points"]))
        if self._floor_key != key:
            shown: dict[str, Any] = {
                k: list(d[k]) for k in ("poses_planned", "poses_done", "map_points")
            }
            shown["bs_position_m"] = d.get("campaign", {}).get("bs_position_m")
            self._floor_png = await loop.run_in_executor(None, floor_plan_png, shown, self._plan)
            self._floor_key = key
        return _png_response(self._floor_png)

    async def events(self, request: web.Request) -> web.StreamResponse:
        """Server-Sent Events: a snapshot, then patches (or a snapshot after a lag)."""
        response = web.StreamResponse(
            headers={
                "Content-Type": "text/event-stream",
                "Cache-Control": "no-store",
                "X-Accel-Buffering": "no",
            }
        )
        await response.prepare(request)
        client = _Client()
        self.hub.clients.add(client)
        client.queue.put_nowait(("snapshot", self.hub.full()))
        try:
            while True:
                try:
                    kind, data = await asyncio.wait_for(client.queue.get(), HEARTBEAT_S)
                    payload = f"event: {kind}\ndata: {json.dumps(data)}\n\n"
                except TimeoutError:
                    payload = ": keep-alive\n\n"
                await response.write(payload.encode())
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self.hub.clients.discard(client)
        return response


def _png_response(data: bytes) -> web.Response:
    return web.Response(body=data, content_type="image/png", headers={"Cache-Control": "no-store"})


def make_app(hub: Hub, *, token: str | None = None) -> web.Application:
    """The page's application over ``hub`` (with the token check when ``token`` is set)."""
    app = web.Application(middlewares=[_token_middleware(token)] if token else [])
    page = _Page(hub)
    app.router.add_get("/", page.index)
    app.router.add_get("/static/{name}", page.static)
    app.router.add_get("/api/state", page.state)
    app.router.add_get("/api/events", page.events)
    app.router.add_get("/chart.png", page.blob("chart"))
    app.router.add_get("/rsrp.png", page.blob("rsrp"))
    app.router.add_get("/floorplan.png", page.floorplan)
    return app


def check_bind(host: str, token: str | None) -> None:
    """Refuse a non-loopback bind without a token (before anything listens)."""
    if not is_loopback_host(host) and not token:
        raise InsecureMonitorBind(
            f"--http {host}: binding the monitor beyond loopback needs a token "
            "(--token or MMSENSE_MONITOR_TOKEN); anyone who can reach the port could watch"
        )


async def serve(
    source: Callable[[Hub], Awaitable[None]],
    host: str,
    port: int,
    *,
    token: str | None = None,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Serve the page over ``source`` (:func:`follow_stream` or :func:`follow_run_dir`)."""
    check_bind(host, token)
    hub = Hub()
    runner = web.AppRunner(make_app(hub, token=token), handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port, shutdown_timeout=0.5)
    await site.start()
    bound = runner.addresses[0]
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    url = f"http://{shown}:{bound[1]}/" + (f"?token={token}" if token else "")
    if on_ready is not None:
        on_ready(url)
    task = asyncio.create_task(source(hub))
    try:
        await task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        await runner.cleanup()
