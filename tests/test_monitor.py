"""The live monitor: the runner's events, the ZMQ stream with its snapshot for late joiners,
the replay of a run directory, the page server's token check, and captures that are byte for
byte the same with and without a monitor (or with a stalled one)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import builders
import pytest
import yaml
import zmq

from acquisition import session
from acquisition.config import load_config
from acquisition.monitor.events import EventLog, MonitorState
from acquisition.monitor.publisher import EventPublisher, InsecureMonitorBind, MonitorClient
from acquisition.monitor.replay import RunReplay
from acquisition.monitor.server import Hub, check_bind, follow_run_dir, make_app
from acquisition.plan import build_plan

ROOT = Path(__file__).resolve().parents[1]
FAULT = {"instrument": "lo_tx", "fault": "no_reply", "at_capture": 1}


def monitor_config(
    tmp_path: Path, *, locations: int = 2, directions: int = 3, name: str = "mon"
) -> Path:
    """The runner tests' small corridor dry run cut to ``locations`` x ``directions`` captures
    (10 deg apart), a VISA timeout of the TX LO injected at capture 1, and coarser charts."""
    path = builders.corridor_config(tmp_path, faults=[FAULT], name=name)
    data = yaml.safe_load(path.read_text())
    data["plan"]["locations"]["count"] = locations
    half = 5.0 * (directions - 1)
    data["plan"]["scan"] = {"start_deg": -half, "stop_deg": half, "step_deg": 10.0}
    data["processing"].update({"range_cells": 131, "angle_cells": 41})
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ----------------------------------------------------------------------------- runner events


def test_runner_events_fold_into_what_the_page_shows(tmp_path: Path) -> None:
    config = monitor_config(tmp_path)
    log = EventLog()
    _, outcome = session.start(config, tmp_path / "run", dry=True, live=False, observer=log)
    assert not outcome.skipped
    plan = build_plan(load_config(config))
    kinds = [e["type"] for e in log.events]
    assert kinds[0] == "start" and kinds[-2:] == ["end", "safe"]
    assert kinds.count("step") == len(plan.steps)
    captures = [e for e in log.events if e["type"] == "capture"]
    assert [e["capture_id"] for e in captures] == plan.capture_ids()
    assert [e["progress"]["done"] for e in captures] == list(range(1, 7))
    assert all(e["progress"]["total"] == 6 for e in captures)
    assert captures[-1]["progress"]["eta_s"] == 0.0
    assert kinds.count("location_done") == 2

    state = MonitorState()
    during = None
    for e in log.events:
        state.apply(e)
        if e["type"] == "capture" and during is None:
            during = json.loads(json.dumps(state.to_json()["instruments"]))
    assert during is not None and during["lo_tx"]["rf_on"] is True
    assert during["lo_tx"]["frequency_hz"] == pytest.approx(24.5e9)
    assert during["rotator_tx"]["azimuth_deg"] == pytest.approx(during["rotator_tx"]["target_deg"])
    final = state.to_json()
    assert final["status"] == "finished"
    assert all(not v["rf_on"] for v in final["instruments"].values() if "rf_on" in v)
    faults = [f for f in final["faults"] if f["type"] == "fault"]
    assert [(f["error"]["instrument"], f["error"]["type"]) for f in faults] == [
        ("lo_tx", "InstrumentTimeout")
    ]
    recovered = [f for f in final["faults"] if f["type"] == "recovered"]
    assert recovered and recovered[0]["capture_id"] == faults[0]["capture_id"]
    assert final["poses_done"] == [[40.0, 1.0], [41.0, 1.0]] == final["poses_planned"]


# ----------------------------------------------------------------------------- the stream


def test_emit_never_blocks_a_full_queue_drops_and_counts() -> None:
    publisher = EventPublisher(queue_size=3, summaries=False)  # not started: nothing drains
    for i in range(10):
        publisher.emit({"type": "step", "index": i})
    assert publisher.dropped_events == 7


def test_non_loopback_stream_is_refused() -> None:
    with pytest.raises(InsecureMonitorBind, match="not a loopback endpoint"):
        EventPublisher("tcp://0.0.0.0:*")


def _follow(endpoint: str, until: int, out: list[MonitorState], stop: threading.Event) -> None:
    async def main() -> None:
        client = MonitorClient(endpoint)
        async for _ in client.follow():
            out.append(client.state)
            if client.state.seq >= until or stop.is_set():
                return

    asyncio.run(main())


def test_late_subscriber_catches_up_from_a_snapshot() -> None:
    with EventPublisher(summaries=False, heartbeat_s=0.1) as publisher:
        publisher.emit({"type": "start", "name": "x", "kind": "monostatic", "run_dir": None})
        publisher.emit({"type": "instruments", "roles": {"lo_tx": {"rf_on": True}}})
        publisher.emit({"type": "fault", "error": {"type": "InstrumentTimeout"}, "step": "c"})
        deadline = time.monotonic() + 5
        while publisher.state.seq < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        states: list[MonitorState] = []
        stop = threading.Event()
        follower = threading.Thread(
            target=_follow, args=(publisher.endpoint, 10**9, states, stop), daemon=True
        )
        follower.start()
        while not states and time.monotonic() < deadline:
            time.sleep(0.01)
        first = states[0].to_json()  # the snapshot: everything before it joined
        assert first["instruments"]["lo_tx"]["rf_on"] is True
        assert first["faults"][0]["error"]["type"] == "InstrumentTimeout"
        publisher.emit({"type": "instruments", "roles": {"lo_tx": {"rf_on": False}}})
        while time.monotonic() < deadline and states[-1].data["instruments"]["lo_tx"]["rf_on"]:
            time.sleep(0.01)
        assert states[-1].data["instruments"]["lo_tx"]["rf_on"] is False
        stop.set()
        follower.join(timeout=5)

        ctx = zmq.Context.instance()
        req = ctx.socket(zmq.REQ)
        req.setsockopt(zmq.LINGER, 0)
        req.connect(publisher.endpoint)
        req.send_json({"op": "configure", "args": {"lo_tx": {"rf_on": True}}})
        assert req.poll(5000)
        reply = req.recv_json()
        req.close()
        assert reply["ok"] is False and "read-only" in reply["error"]


@contextlib.contextmanager
def _stalled_clients(publisher: EventPublisher) -> Iterator[None]:
    """A subscriber that never reads and a snapshot request never collected."""
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVHWM, 1)
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(publisher.pub_endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    req = ctx.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.connect(publisher.endpoint)
    req.send_json({"op": "snapshot"})  # its reply is never received
    try:
        yield
    finally:
        sub.close()
        req.close()
        ctx.term()


def test_captures_are_byte_identical_with_and_without_a_monitor(data_bytes, tmp_path: Path) -> None:
    config = monitor_config(tmp_path)
    plain, _ = session.start(config, tmp_path / "plain", dry=True, live=False)

    with EventPublisher(drain_timeout_s=0) as publisher:
        states: list[MonitorState] = []
        stop = threading.Event()
        follower = threading.Thread(
            target=_follow, args=(publisher.endpoint, 10**9, states, stop), daemon=True
        )
        follower.start()
        watched, _ = session.start(
            config, tmp_path / "watched", dry=True, live=False, observer=publisher
        )
        stop.set()
    follower.join(timeout=10)
    assert states and states[-1].data["progress"]["done"] >= 1

    with EventPublisher(drain_timeout_s=0) as publisher, _stalled_clients(publisher):
        stalled, _ = session.start(
            config, tmp_path / "stalled", dry=True, live=False, observer=publisher
        )
        assert publisher.state.data["status"] == "finished"

    reference = data_bytes(plain.path)
    assert len(reference) == 6
    assert data_bytes(watched.path) == reference
    assert data_bytes(stalled.path) == reference
    for run in (watched, stalled):
        sha = {r["capture_id"]: r["sha512"] for r in run.manifest.read().of_type("capture")}
        assert sha == {
            r["capture_id"]: r["sha512"] for r in plain.manifest.read().of_type("capture")
        }


# ----------------------------------------------------------------------------- replay


@pytest.fixture(scope="module")
def processed_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished, processed dry run with one recovered fault."""
    from processing.monostatic import process_run

    tmp = tmp_path_factory.mktemp("monitor-replay")
    run, _ = session.start(monitor_config(tmp), tmp / "run", dry=True, live=False)
    process_run(run.path, workers=1)
    return run.path


def test_replay_of_a_finished_run(processed_run: Path) -> None:
    replay = RunReplay(processed_run)
    state = MonitorState()
    for event in replay.poll():
        state.apply(event)
    d = state.to_json()
    assert d["status"] == "finished"
    assert (d["progress"]["done"], d["progress"]["total"]) == (6, 6)
    assert [f["error"]["instrument"] for f in d["faults"] if f["type"] == "fault"] == ["lo_tx"]
    assert [f["type"] for f in d["faults"]] == ["fault", "recovered"]  # its retry succeeded
    assert d["faults"][1]["capture_id"] == d["faults"][0]["capture_id"]
    charts = sorted((processed_run / "processed" / "figures").glob("charts_location_*.png"))
    assert state.blobs["chart"] == charts[-1].read_bytes()
    with open(processed_run / "processed" / "detections.csv") as f:
        assert len(d["map_points"]) == sum(1 for _ in f) - 1
    assert d["instruments"]["lo_tx"]["rf_on"] is False  # truth/instruments.json
    assert d["poses_done"] == [[40.0, 1.0], [41.0, 1.0]]
    assert (
        d["spectrum"]["capture_id"]
        == build_plan(load_config(processed_run / "config.yaml")).capture_ids()[-1]
    )
    assert d["spectrum"]["unit"] == "dBm" and len(d["spectrum"]["psd_db"]) == 256
    assert replay.poll() == []  # nothing new


# ----------------------------------------------------------------------------- the page server


@contextlib.contextmanager
def _serve(run_path: Path, host: str, token: str | None) -> Iterator[int]:
    """The page over a replay of ``run_path`` on ``host``, in a thread; yields the port."""
    from aiohttp import web

    port = builders.free_tcp_port()
    ready = threading.Event()
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    hub = Hub()

    async def main() -> None:
        runner = web.AppRunner(make_app(hub, token=token))
        await runner.setup()
        await web.TCPSite(runner, host, port).start()
        task = asyncio.create_task(follow_run_dir(hub, run_path, poll_s=0.2))
        ready.set()
        await stop.wait()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await runner.cleanup()

    thread = threading.Thread(target=lambda: loop.run_until_complete(main()), daemon=True)
    thread.start()
    assert ready.wait(10)
    deadline = time.monotonic() + 20
    while hub.state.data["status"] != "finished" and time.monotonic() < deadline:
        time.sleep(0.05)  # the replay has read the run
    try:
        yield port
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(timeout=5)


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, bytes, dict[str, str]]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), dict(exc.headers)


def test_a_request_without_the_token_is_refused(processed_run: Path) -> None:
    with pytest.raises(InsecureMonitorBind, match="needs a token"):
        check_bind("0.0.0.0", None)
    check_bind("127.0.0.1", None)
    token = "s3cret-monitor-token"
    with _serve(processed_run, "0.0.0.0", token) as port:
        base = f"http://127.0.0.1:{port}"
        for path in ("/", "/api/state", "/chart.png", "/static/monitor.js"):
            assert _get(base + path)[0] == 401
            assert _get(base + path, {"Authorization": "Bearer wrong"})[0] == 401
        status, body, _ = _get(base + "/api/state", {"Authorization": f"Bearer {token}"})
        assert status == 200 and json.loads(body)["campaign"]["name"] == "mon"
        status, _, headers = _get(base + f"/?token={token}")
        assert status == 200 and "mmsense_monitor_token=" in headers.get("Set-Cookie", "")
        cookie = {"Cookie": f"mmsense_monitor_token={token}"}
        status, png, _ = _get(base + "/chart.png", cookie)
        assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
        post = urllib.request.Request(base + "/api/state", data=b"{}", headers=cookie)
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(post, timeout=10)
        assert err.value.code == 405  # read-only: no route takes a command


def test_page_and_stream_of_a_replay(processed_run: Path) -> None:
    with _serve(processed_run, "127.0.0.1", None) as port:
        base = f"http://127.0.0.1:{port}"
        status, page, _ = _get(base + "/")
        assert status == 200 and b"static/monitor.js" in page and b"http" not in page.lower()
        for asset in ("monitor.js", "monitor.css"):
            assert _get(base + "/static/" + asset)[0] == 200
        assert _get(base + "/static/../server.py")[0] == 404
        state = json.loads(_get(base + "/api/state")[1])
        assert state["status"] == "finished" and state["source"]["mode"] == "replay"
        status, png, _ = _get(base + "/floorplan.png")
        assert status == 200 and png[:4] == b"\x89PNG"
        with (
            urllib.request.urlopen(base + "/api/events", timeout=10) as first,
            urllib.request.urlopen(base + "/api/events", timeout=10) as second,
        ):
            for stream in (first, second):  # several browsers at once
                assert stream.headers["Content-Type"].startswith("text/event-stream")
                assert stream.readline() == b"event: snapshot\n"
                snapshot = json.loads(stream.readline().removeprefix(b"data: "))
                assert snapshot["progress"]["done"] == 6
            assert json.loads(_get(base + "/api/state")[1])["server"]["browsers"] == 2


def test_a_lagging_browser_gets_a_snapshot_instead_of_a_backlog() -> None:
    from acquisition.monitor.server import CLIENT_QUEUE, _Client

    async def main() -> None:
        hub = Hub()
        slow, fast = _Client(), _Client()
        hub.clients |= {slow, fast}
        for i in range(CLIENT_QUEUE + 5):
            hub.state.apply({"type": "step", "seq": i + 1, "index": i, "describe": f"s{i}"})
            hub.publish({"step"})
            while not fast.queue.empty():  # the fast browser reads everything
                kind, patch = fast.queue.get_nowait()
                assert kind == "patch" and patch["step"]["index"] == i
        assert hub.dropped_patches == 1 and slow.resets == 1
        kinds = [slow.queue.get_nowait()[0] for _ in range(slow.queue.qsize())]
        assert kinds[0] == "snapshot" and set(kinds[1:]) == {"patch"}
        assert len(kinds) <= CLIENT_QUEUE

    asyncio.run(main())


def test_monitor_command_refuses_a_public_bind_without_a_token(processed_run: Path) -> None:
    env = {"PATH": "/usr/bin:/bin"}
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "run_campaign.py"),
            "monitor",
            str(processed_run),
            "--http",
            "0.0.0.0:0",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=ROOT,
    )
    assert result.returncode == 2
    assert "needs a token" in result.stderr and "Traceback" not in result.stderr


# ----------------------------------------------------------------------------- bistatic


def test_bistatic_sweeps_stream_their_rsrp_matrix_and_los_angles(
    small_hall_config, tmp_path: Path
) -> None:
    import math

    import numpy as np

    from acquisition.lab import codebook_for
    from acquisition.monitor.server import floor_plan_png
    from acquisition.monitor.summaries import floor_plan_of, sweep_rsrp

    config = small_hall_config(tmp_path)
    log = EventLog()
    with EventPublisher() as publisher:
        run, _ = session.start(
            config, tmp_path / "run", dry=True, live=False, observer=_Tee(publisher, log)
        )
    d = publisher.state.data
    assert d["status"] == "finished" and d["rsrp"]["angles"]
    assert publisher.state.blobs["rsrp"][:8] == b"\x89PNG\r\n\x1a\n"
    assert d["rsrp"]["capture_id"] == build_plan(load_config(config)).capture_ids()[-1]
    assert d["spectrum"]["capture_id"] == d["rsrp"]["capture_id"]  # its capture's summary
    assert len(d["spectrum"]["psd_db"]) == 256

    campaign = load_config(config)
    _assert_bistatic_panel(log.events, campaign)
    assert d["campaign"]["bs_position_m"] == list(campaign.plan.bs_position_m)
    assert floor_plan_png(d, floor_plan_of(run.path))[:8] == b"\x89PNG\r\n\x1a\n"  # with the BS
    assert d["instruments"]["bs_usrp"]["rf_on"] is False  # made safe at the end

    replayed = MonitorState()  # the finished run directory shows what the live stream did
    for event in RunReplay(run.path).poll():
        replayed.apply(event)
    r = replayed.to_json()
    assert r["status"] == "finished" and (r["progress"]["done"], r["progress"]["total"]) == (4, 4)
    assert r["poses_done"] == r["poses_planned"] and len(r["poses_done"]) == 2
    assert {k: r["spectrum"][k] for k in ("capture_id", "power_db", "psd_db")} == {
        k: d["spectrum"][k] for k in ("capture_id", "power_db", "psd_db")
    }
    # orientation pair 0 faces both broadsides along the LOS: its strongest path is the LOS,
    # within one step of the arrays' beam dictionary
    event = sweep_rsrp(str(run.path), "a_p000_o0")
    assert event is not None
    strongest = max(event["angles"], key=lambda a: a["rsrp_dbm"])
    ue = campaign.plan.ue_tracks[0].points_m[0]
    bs = campaign.plan.bs_position_m
    los_aod = math.degrees(math.atan2(ue[1] - bs[1], ue[0] - bs[0]))
    los_aoa = math.degrees(math.atan2(bs[1] - ue[1], bs[0] - ue[0]))
    for array, angle, los in (
        (campaign.instruments.bs_array, strongest["aod_deg"], los_aod),
        (campaign.instruments.ue_array, strongest["aoa_deg"], los_aoa),
    ):
        step_deg = float(np.max(np.diff(np.sort(codebook_for(array).dictionary_deg()))))
        assert abs((angle - los + 180) % 360 - 180) <= step_deg, (angle, los, step_deg)


class _Tee:
    """One observer feeding several (the publisher and an in-memory log)."""

    def __init__(self, *observers: Any) -> None:
        self.observers = observers

    def emit(self, event: dict[str, Any]) -> None:
        for observer in self.observers:
            observer.emit(event)


def _assert_bistatic_panel(events: list[dict[str, Any]], campaign: Any) -> None:
    """The instrument panel while the first sweep is saved: the BS radio transmitting at the
    configured power, both radios' RF = IF + LO at the carrier, the arrays resting on the last
    beam of the exhaustive sweep, the rotators at their targets (within tolerance)."""
    from acquisition.schedule import sweep_from_config

    state = MonitorState()
    panel = None
    for event in events:
        state.apply(event)
        if event["type"] == "capture" and panel is None:
            panel = json.loads(json.dumps(state.to_json()["instruments"]))
    assert panel is not None
    bs, ue = panel["bs_usrp"], panel["ue_usrp"]
    assert bs["rf_on"] is True and ue["rf_on"] is False  # the UE only receives (TDD)
    assert bs["tx_power_dbm"] == campaign.waveform.tx_power_dbm
    assert bs["tx_gain_db"] == pytest.approx(campaign.instruments.bs_usrp.tx_gain_db)
    assert bs["burst_acked"] is True and bs["underflows"] == 0
    assert bs["lo_hz"] + bs["tx_if_hz"] == pytest.approx(campaign.carrier_hz)
    assert ue["lo_hz"] + ue["rx_if_hz"] == pytest.approx(campaign.carrier_hz)
    sweep = sweep_from_config(campaign)
    for role, mode, beams in (("bs_array", "tx", sweep.bs_beam), ("ue_array", "rx", sweep.ue_beam)):
        assert panel[role]["mode"] == mode and panel[role]["beam"] == int(beams[-1])
        assert panel[role]["gpio_words"] > 0
    for role in ("bs_rotator", "ue_rotator"):
        cfg = getattr(campaign.instruments, role)
        rot = panel[role]
        assert abs((rot["azimuth_deg"] - rot["target_deg"] + 180) % 360 - 180) <= cfg.tolerance_deg
