"""The node agent over ZMQ: loopback unless CURVE-keyed, unknown keys refused, a killed agent
detected by its missing heartbeats, and a dry run that pauses and resumes across an agent
restart with every capture verified."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zmq

from acquisition import session
from acquisition.bistatic import BsNode
from acquisition.config import load_config
from acquisition.node import (
    AgentLost,
    InsecureBindError,
    NodeAgent,
    NodeClient,
    RemoteBs,
    create_curve_keys,
    is_loopback_endpoint,
    serve_agent,
)
from acquisition.plan import build_plan
from acquisition.recorder import verify_capture
from instruments.base import InstrumentDisconnected

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- security


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp://127.0.0.1:5555", True),
        ("tcp://127.3.2.1:5555", True),
        ("tcp://localhost:5555", True),
        ("tcp://[::1]:5555", True),
        ("ipc:///tmp/mmsense-agent", True),
        ("tcp://0.0.0.0:5555", False),
        ("tcp://*:5555", False),
        ("tcp://192.168.40.2:5555", False),
        ("tcp://eth0:5555", False),
    ],
)
def test_loopback_endpoints_are_told_from_network_ones(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback


@pytest.mark.parametrize("bind", ["tcp://0.0.0.0:5555", "tcp://*:5555", "tcp://192.168.40.2:5555"])
def test_non_loopback_bind_without_keys_is_refused(
    bind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(InsecureBindError, match="needs CURVE keys"):
        NodeAgent(bind)
    assert serve_agent(bind, curve_secret_key_file=None, allow_clients_file=None) == 2
    assert "not a loopback address" in capsys.readouterr().err
    with pytest.raises(InsecureBindError, match="CURVE keys"):
        NodeClient(bind)


def test_half_a_curve_setup_is_refused(tmp_path: Path) -> None:
    _, secret = create_curve_keys(tmp_path, "agent")
    with pytest.raises(InsecureBindError, match="both curve_secret_key_file"):
        NodeAgent("tcp://127.0.0.1:*", curve_secret_key_file=secret)


def _serve_in_thread(agent: NodeAgent) -> threading.Thread:
    thread = threading.Thread(target=agent.serve, daemon=True)
    thread.start()
    return thread


def _raw_hello(endpoint: str, keys: tuple[bytes, bytes, bytes] | None, wait_s: float) -> bool:
    """Send 'hello' on a bare REQ socket (CURVE client keys: server, public, secret)."""
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    if keys is not None:
        sock.curve_serverkey, sock.curve_publickey, sock.curve_secretkey = keys
    sock.connect(endpoint)
    sock.send(json.dumps({"op": "hello", "args": {}}).encode())
    answered = bool(sock.poll(int(wait_s * 1000)))
    sock.close(linger=0)
    ctx.term()
    return answered


def test_curve_agent_admits_listed_keys_and_refuses_others(tmp_path: Path) -> None:
    server_pub, server_secret = create_curve_keys(tmp_path / "agent", "agent")
    _, good_secret = create_curve_keys(tmp_path / "allowed", "controller")
    _, bad_secret = create_curve_keys(tmp_path / "other", "intruder")
    # a loopback bind *with* CURVE: authentication is exercised without leaving the host
    agent = NodeAgent(
        "tcp://127.0.0.1:*",
        pub_bind="tcp://127.0.0.1:*",
        curve_secret_key_file=server_secret,
        allow_clients_file=tmp_path / "allowed",
        heartbeat_interval_s=0.1,
    )
    thread = _serve_in_thread(agent)

    def client(secret: Path) -> NodeClient:
        return NodeClient(
            agent.endpoint,
            pub_endpoint=agent.pub_endpoint,
            server_public_key_file=server_pub,
            client_secret_key_file=secret,
        ).start()

    try:
        with client(good_secret) as good:
            assert good.wait_alive(5.0)
            assert good.request("hello")["instance"] == agent.instance
        with client(bad_secret) as bad:
            assert not bad.wait_alive(1.0)  # not even the heartbeats reach an unknown key
            with pytest.raises(AgentLost):
                bad.request("hello")
        server_key = zmq.auth.load_certificate(str(server_pub))[0]
        intruder = zmq.auth.load_certificate(str(bad_secret))
        assert not _raw_hello(agent.endpoint, (server_key, *intruder), 1.0)
        assert not _raw_hello(agent.endpoint, None, 1.0)  # no CURVE at all
        allowed = zmq.auth.load_certificate(str(good_secret))
        assert _raw_hello(agent.endpoint, (server_key, *allowed), 5.0)
        assert agent.allowed is not None and agent.allowed.denied >= 2
    finally:
        agent.stop()
        thread.join(timeout=5)
        agent.close()


# ----------------------------------------------------------------------------- heartbeats


def _start_agent(ready: Path, bind: str = "tcp://127.0.0.1:*", pub: str = "tcp://127.0.0.1:*"):
    code = (
        "from acquisition.node import serve_agent; raise SystemExit(serve_agent("
        f"{bind!r}, curve_secret_key_file=None, allow_clients_file=None, pub_bind={pub!r}, "
        f"heartbeat_interval_s=0.1, ready_file={str(ready)!r}))"
    )
    with contextlib.suppress(FileNotFoundError):
        ready.unlink()
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    deadline = time.monotonic() + 30
    while not ready.is_file():
        assert proc.poll() is None, "the agent exited before listening"
        assert time.monotonic() < deadline, "the agent did not start listening"
        time.sleep(0.02)
    return proc, json.loads(ready.read_text())


def test_a_stalled_controller_does_not_take_its_own_stall_for_a_lost_agent(
    tmp_path: Path,
) -> None:
    """The controller's monitor thread held up longer than the heartbeat timeout (a loaded host,
    a long call holding the GIL): the heartbeats sent meanwhile wait in the socket, so the agent
    is still alive and a request goes through."""
    timeout_s = 1.0
    proc, info = _start_agent(tmp_path / "ready.json")
    try:
        with NodeClient(
            info["endpoint"], pub_endpoint=info["pub_endpoint"], heartbeat_timeout_s=timeout_s
        ).start() as client:
            assert client.wait_alive(10.0)
            take, stalled, resumed = client._take, threading.Event(), threading.Event()

            def stall_once(sub: zmq.Socket) -> bool:
                if not stalled.is_set():
                    stalled.set()
                    time.sleep(2.5 * timeout_s)  # the stall itself, longer than the timeout
                    resumed.set()
                return take(sub)

            client._take = stall_once  # type: ignore[method-assign]
            assert stalled.wait(5.0)
            checks = 0
            while not resumed.wait(0.05):  # all through the stall
                assert client.alive, f"lost after {client.silent_s():.2f} s of a stall"
                checks += 1
            assert checks > 0
            assert client.request("hello")["pid"] == proc.pid
            assert client.silent_s() <= timeout_s
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_heartbeats_detect_a_killed_agent_and_its_restart(tmp_path: Path) -> None:
    timeout_s = 1.0
    proc, info = _start_agent(tmp_path / "ready.json")
    restarted = None
    try:
        with NodeClient(
            info["endpoint"], pub_endpoint=info["pub_endpoint"], heartbeat_timeout_s=timeout_s
        ).start() as client:
            assert client.wait_alive(10.0)
            assert client.request("hello")["pid"] == proc.pid
            client.configured_instance = client.instance  # as RemoteBs.prepare records it
            os.kill(proc.pid, signal.SIGKILL)
            killed_at = time.monotonic()
            proc.wait(timeout=10)
            while client.alive:
                assert time.monotonic() - killed_at < timeout_s + 1.0
                time.sleep(0.01)
            detected_s = time.monotonic() - killed_at
            assert detected_s <= timeout_s + 0.2  # the last beat was at most 0.1 s before
            with pytest.raises(AgentLost) as lost:
                client.request("time_now_s")
            assert isinstance(lost.value, InstrumentDisconnected)
            assert lost.value.instrument == "bs_agent"
            # the agent comes back on the same endpoints: a new instance, to be set up again
            restarted, again = _start_agent(
                tmp_path / "ready.json", info["endpoint"], info["pub_endpoint"]
            )
            assert client.wait_alive(10.0)
            assert client.instance == again["instance"] != info["instance"]
            with pytest.raises(AgentLost, match="restarted"):
                client.request("time_now_s")
            assert client.request("hello")["pid"] == restarted.pid
    finally:
        for p in (proc, restarted):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)


class _FakeStation:
    """Stands in for the BS half: records when the agent makes it safe."""

    def __init__(self) -> None:
        self.prepared = True
        self.made_safe_at: float | None = None

    def make_safe(self) -> list[str]:
        self.prepared = False
        self.made_safe_at = time.monotonic()
        return []


def test_agent_makes_the_bs_safe_when_the_controller_goes_silent() -> None:
    agent = NodeAgent(
        "tcp://127.0.0.1:*",
        pub_bind="tcp://127.0.0.1:*",
        heartbeat_interval_s=0.05,
        controller_timeout_s=0.5,
    )
    station = _FakeStation()
    agent.station = station  # type: ignore[assignment]
    thread = _serve_in_thread(agent)
    try:
        with NodeClient(
            agent.endpoint, pub_endpoint=agent.pub_endpoint, heartbeat_interval_s=0.05
        ).start() as client:
            assert client.wait_alive(5.0)
            time.sleep(1.5)  # three controller timeouts, but the client's pings keep arriving
            assert station.made_safe_at is None and station.prepared
        closed_at = time.monotonic()
        deadline = closed_at + 3.0
        while station.made_safe_at is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert station.made_safe_at is not None, "the agent never noticed the silence"
        assert station.made_safe_at - closed_at <= 0.5 + 0.3
        assert agent.state == "controller_lost"
    finally:
        agent.station = None
        agent.stop()
        thread.join(timeout=5)
        agent.close()


# ----------------------------------------------------------------------------- a dry run


def agent_config(
    tmp_path: Path,
    name: str = "hall-agent",
    *,
    local: bool = False,
    faults: list[dict] | None = None,
) -> Path:
    """The agent dry-run config cut to 2 UE points x 2 orientation pairs (4 captures);
    ``local`` drops ``bs_agent`` (both halves in the controller)."""
    data = yaml.safe_load((ROOT / "configs" / "hall_slam_agent_dry_run.yaml").read_text())
    data["name"] = name
    if local:
        del data["instruments"]["bs_agent"]
    data["simulation"]["inject_faults"] = faults or []
    data["plan"]["ue_tracks"] = [{"name": "a", "points_m": [[3.267, 3.090], [4.067, 3.090]]}]
    data["plan"]["orientations"] = [
        {"ue_deg": -45.0, "bs_deg": 135.0},
        {"ue_deg": 45.0, "bs_deg": 225.0},
    ]
    data["instruments"]["bs_rotator"]["slew_deg_s"] = 30.0
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.slow
def test_dry_run_pauses_and_resumes_across_an_agent_restart(tmp_path: Path) -> None:
    run_path = tmp_path / "run"
    killed: list[int] = []

    def kill_agent_after_first_capture() -> None:
        manifest = run_path / "manifest.jsonl"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if manifest.exists() and '"type": "capture"' in manifest.read_text():
                pid = json.loads((run_path / "agent" / "ready.json").read_text())["pid"]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
            time.sleep(0.02)

    watcher = threading.Thread(target=kill_agent_after_first_capture, daemon=True)
    watcher.start()
    run, outcome = session.start(agent_config(tmp_path), run_path, dry=True, live=False)
    watcher.join(timeout=5)
    assert killed, "the agent was never killed"
    assert outcome.interrupted is None and not outcome.skipped
    plan = build_plan(load_config(run.config_path))
    reading = run.manifest.read()
    assert sorted(reading.completed_captures()) == sorted(plan.capture_ids())
    assert all(verify_capture(run.captures, cid) for cid in plan.capture_ids())
    lost = [f for f in reading.faults() if f["error"]["instrument"] == "bs_agent"]
    # the loss, then possibly more met while re-configuring the new agent on a loaded host
    # (recorded as "recover", the next attempt decides): never a skip or an abort
    assert lost and lost[0]["action"] == "retry"
    assert {f["action"] for f in lost} <= {"retry", "recover"}
    assert {f["error"]["type"] for f in lost} <= {"AgentLost", "AgentNotReady"}
    restarted = json.loads((run_path / "agent" / "ready.json").read_text())
    assert restarted["pid"] != killed[0]  # the supervisor brought up a new agent


@pytest.mark.slow
def test_bs_half_in_the_agent_records_what_the_local_one_does(tmp_path: Path) -> None:
    """The same plan with the BS in the agent and in the controller: the same I/Q, byte for
    byte, in every capture the fault did not touch; a TX underflow injected into the agent's
    simulated radio comes back as the BS radio's BurstError and is retried."""
    faults = [{"instrument": "bs_usrp", "fault": "underflow", "at_capture": 2}]
    remote, outcome = session.start(
        agent_config(tmp_path, "remote", faults=faults), tmp_path / "remote", dry=True, live=False
    )
    local, _ = session.start(
        agent_config(tmp_path, "local", local=True), tmp_path / "local", dry=True, live=False
    )
    assert outcome.interrupted is None and not outcome.skipped
    ids = build_plan(load_config(remote.config_path)).capture_ids()
    assert all(verify_capture(remote.captures, cid) for cid in ids)
    for cid in (ids[0], ids[1], ids[3]):  # their slots saw no fault
        a = (remote.captures / f"{cid}.sigmf-data").read_bytes()
        b = (local.captures / f"{cid}.sigmf-data").read_bytes()
        assert a == b, cid
    faults_seen = [
        (f["error"]["instrument"], f["error"]["type"]) for f in remote.manifest.read().faults()
    ]
    assert faults_seen == [("bs_usrp", "BurstError")]


# ----------------------------------------------------------------------------- bad requests


def _raw_request(endpoint: str, payload: bytes, wait_s: float) -> dict | None:
    """One request on a bare REQ socket: the agent's decoded reply, or None if none came."""
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    sock.send(payload)
    reply = json.loads(sock.recv()) if sock.poll(int(wait_s * 1000)) else None
    sock.close(linger=0)
    ctx.term()
    return reply


def test_a_deeply_nested_or_huge_request_does_not_kill_the_agent() -> None:
    agent = NodeAgent("tcp://127.0.0.1:*", pub_bind="tcp://127.0.0.1:*")
    thread = _serve_in_thread(agent)
    try:
        deep = b'{"op": "hello", "args": {"x": ' + b"[" * 200_000 + b"]" * 200_000 + b"}}"
        reply = _raw_request(agent.endpoint, deep, 5.0)
        assert reply is not None and reply["ok"] is False
        assert "nested deeper than" in reply["error"]["message"]
        # deeper than the operations take, but shallow enough to parse: refused all the same
        nested = {"op": "hello", "args": {"x": json.loads("[" * 100 + "]" * 100)}}
        reply = _raw_request(agent.endpoint, json.dumps(nested).encode(), 5.0)
        assert reply is not None and "nested deeper than" in reply["error"]["message"]
        for junk in (b"\xff\xfe", b"[1, 2]", b'"op"', b'{"op": 3}'):
            reply = _raw_request(agent.endpoint, junk, 5.0)
            assert reply is not None and "malformed request" in reply["error"]["message"]
        huge = b'{"op": "hello", "args": {"x": "' + b"a" * (17 << 20) + b'"}}'
        assert _raw_request(agent.endpoint, huge, 2.0) is None  # ZMQ drops it (MAXMSGSIZE)
        assert thread.is_alive()
        reply = _raw_request(agent.endpoint, b'{"op": "hello", "args": {}}', 5.0)
        assert reply is not None and reply["ok"] and reply["result"]["instance"] == agent.instance
    finally:
        agent.stop()
        thread.join(timeout=5)
        agent.close()


def test_local_mode_without_keys_still_needs_the_token(tmp_path: Path) -> None:
    from acquisition.node import AgentRefused, create_token_file

    token = create_token_file(tmp_path / "agent.token")
    loose = tmp_path / "loose.token"
    loose.write_text(token.read_text())
    loose.chmod(0o644)
    with pytest.raises(InsecureBindError, match="chmod 600"):
        NodeAgent("tcp://127.0.0.1:*", token_file=loose)
    agent = NodeAgent(
        "tcp://127.0.0.1:*",
        pub_bind="tcp://127.0.0.1:*",
        token_file=token,
        heartbeat_interval_s=0.1,
    )
    thread = _serve_in_thread(agent)
    try:
        for request in (
            {"op": "make_safe", "args": {}},
            {"op": "make_safe", "args": {}, "token": "guess" * 10},
        ):
            reply = _raw_request(agent.endpoint, json.dumps(request).encode(), 5.0)
            assert reply is not None and reply["ok"] is False
            assert reply["error"]["type"] == "AgentRefused"
        with NodeClient(agent.endpoint, pub_endpoint=agent.pub_endpoint).start() as stranger:
            assert stranger.wait_alive(5.0)  # heartbeats are public
            with pytest.raises(AgentRefused, match="token"):
                stranger.request("hello")
        with NodeClient(
            agent.endpoint, pub_endpoint=agent.pub_endpoint, token_file=token
        ).start() as owner:
            assert owner.wait_alive(5.0)
            assert owner.request("hello")["instance"] == agent.instance
    finally:
        agent.stop()
        thread.join(timeout=5)
        agent.close()


def test_a_recovery_that_waits_in_vain_for_the_agent_fails(tmp_path: Path) -> None:
    """The agent does not come back within ``reconnect_timeout_s``: the recovery raises (the
    runner records it and the next attempt counts against the retries), not a quiet False."""
    campaign = load_config(agent_config(tmp_path))
    with NodeClient("tcp://127.0.0.1:9", heartbeat_timeout_s=0.1) as client:  # never started
        bs = RemoteBs(client, campaign, reconnect_timeout_s=0.2)
        lost = AgentLost("no heartbeat", instrument="bs_agent", command="start_sweep")
        with pytest.raises(AgentLost, match=r"did not come back within 0\.2 s"):
            bs.recover(lost)


def test_every_call_of_the_bs_node_interface_reaches_the_agent() -> None:
    """Each BsNode method is an agent operation: by its own name, or (prepare) as configure."""
    assert BsNode.__abstractmethods__ == {*BsNode.REMOTE_CALLS, "prepare", "recover", "make_safe"}
    assert {*BsNode.REMOTE_CALLS, "configure", "recover", "make_safe"} <= set(
        NodeAgent.operations()
    )
    assert not RemoteBs.__abstractmethods__  # the remote implementation has every call
