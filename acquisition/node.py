"""The remote node agent of the bistatic system (the BS host) and its client, over ZMQ.

In the lab each node of the angle-SLAM system is its own host (a USRP-RIO with its phased
array, ``angle-based-slam-5g-mmwave.txt`` sec. III-A); the controller runs on the UE side. The
*node agent* runs on the BS host and carries out the BS half of the campaign: the BS node's
one interface (:class:`acquisition.bistatic.BsNode`), implemented over ZMQ by :class:`RemoteBs`
on the controller and dispatched by the agent to its :class:`acquisition.bistatic.LocalBs`. It
opens the BS radio, array and rotator, prepares
them, joins the shared PPS timebase, and for every capture queues the BS beam words and the TX
burst at the frame start the controller chose.

Sockets (all JSON, one frame per message)
-----------------------------------------
* **Control**, REP on ``bind``: the controller's requests ``{"op": ..., "args": {...}}`` and
  the agent's replies ``{"ok": true, "result": ..., "instance": ...}`` or ``{"ok": false,
  "error": {type, instrument, command, reply, message, mro}, "instance": ...}``. An
  instrument fault inside the agent comes back to the controller as the same
  ``InstrumentError`` class (or its nearest base), so the campaign runner retries it exactly
  as a local fault. Operations: the agent's own ``hello``, ``ping``, ``configure`` (the
  resolved config, and for dry runs the simulation to use; opens and prepares the BS),
  ``recover`` (re-open a lost BS instrument), ``make_safe``, ``inject`` (dry runs only); and
  the BS node's calls by their :class:`~acquisition.bistatic.BsNode` names
  (``BsNode.REMOTE_CALLS``: ``time_now_s``, ``arm_pps`` / ``wait_pps``, the two halves of a
  common ``set_time_next_pps``, ``start_orient`` / ``wait_orient`` / ``rotator_deg``,
  ``start_sweep`` / ``finish_sweep``), with the method's arguments.
* **Monitor**, PUB on ``pub_bind`` (by default the control port + 1): ``heartbeat`` every
  ``heartbeat_interval_s`` (with the agent's *instance* id, new at every start), ``status``
  changes, and a ``sweep`` summary per capture (frame start, GPIO words, burst ACK). Any
  number of live monitors may subscribe.

Heartbeats, both ways
---------------------
The agent publishes heartbeats; :class:`NodeClient` declares the agent lost when none arrived
for ``heartbeat_timeout_s`` (or a reply does not come), and raises :class:`AgentLost`, an
``InstrumentDisconnected``: the runner records the fault and retries, and the executor's
recovery waits for the agent to come back (the campaign pauses), configures it again and puts
both radios on the timebase again before the capture is retried. The client pings the agent
every ``heartbeat_interval_s``; an agent that hears nothing from its controller for
``controller_timeout_s`` makes the BS safe (TX gain to minimum, array to receive, rotator
stopped) and waits to be configured again. An agent that restarted (new instance id) is
configured again too: nothing it held survives a restart.

Security
--------
The agent binds to loopback unless told otherwise. Any other bind (an interface address,
``*``, ``0.0.0.0``) requires CURVE: the agent's secret key (``curve_secret_key_file``, a
``zmq.auth`` certificate) and the public keys of the controllers allowed to connect
(``allow_clients_file``); a ``zmq.auth.thread.ThreadAuthenticator`` admits exactly those keys,
so an unauthenticated or unknown peer never completes the handshake and gets no reply. A
non-loopback bind without keys is refused with :class:`InsecureBindError` before anything
listens. Create key pairs with :func:`create_curve_keys` (``zmq.auth.create_certificates``).

On loopback without CURVE, every process of the host can reach the agent and call
``configure`` or ``make_safe``. The key-less local mode closes that: ``--token-file FILE`` (a
secret made by :func:`create_token_file`, readable by its owner only) makes the agent answer
only requests that carry that token (compared in constant time); the controller reads the same
file from ``MMSENSE_AGENT_TOKEN_FILE``. The token travels in clear over loopback, which only the
host's own processes see, and keeps out the processes that cannot read the file; the monitor
socket (heartbeats, status) stays readable by all of them. Off loopback, use CURVE.

Bad requests: a control message larger than :data:`MAX_REQUEST_BYTES` is refused by ZMQ itself
(``MAXMSGSIZE``: the sender is disconnected, the agent never reads it); one nested deeper than
:data:`MAX_REQUEST_DEPTH` is answered with an error. Either way the agent keeps serving.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hmac
import inspect
import ipaddress
import json
import logging
import math
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from acquisition.bistatic import BS_ROLES, BsNode, LocalBs, open_node_role
from acquisition.config import BistaticCampaign, parse_config
from acquisition.lab import Backends, Lab
from instruments.base import InstrumentDisconnected, InstrumentError

__all__ = [
    "DEFAULT_CONTROLLER_TIMEOUT_S",
    "DEFAULT_HEARTBEAT_INTERVAL_S",
    "DEFAULT_HEARTBEAT_TIMEOUT_S",
    "AgentLost",
    "AgentNotReady",
    "AgentProcess",
    "AgentRefused",
    "InsecureBindError",
    "NodeAgent",
    "NodeClient",
    "RemoteBs",
    "client_keys_from_env",
    "create_curve_keys",
    "create_token_file",
    "is_loopback_endpoint",
    "main",
    "serve_agent",
]

log = logging.getLogger("mmsense.node")

DEFAULT_HEARTBEAT_INTERVAL_S = 0.25
DEFAULT_HEARTBEAT_TIMEOUT_S = 1.5
DEFAULT_CONTROLLER_TIMEOUT_S = 5.0
DEFAULT_REQUEST_TIMEOUT_S = 30.0
DEFAULT_RECONNECT_TIMEOUT_S = 60.0
_POLL_S = 0.05
ENV_SERVER_KEY = "MMSENSE_AGENT_SERVER_KEY"
ENV_CLIENT_KEY = "MMSENSE_AGENT_CLIENT_KEY"
ENV_TOKEN_FILE = "MMSENSE_AGENT_TOKEN_FILE"
MAX_REQUEST_BYTES = 16 << 20  # a resolved config is tens of kB; configs are bounded at 1 MiB
MAX_REQUEST_DEPTH = 32  # the deepest request the operations take is a config: about 8 levels
MIN_TOKEN_CHARS = 32
ROOT = Path(__file__).resolve().parents[1]


# ============================================================================ errors


class InsecureBindError(ValueError):
    """A non-loopback bind (or connect) without CURVE keys, or with only half of them."""


class AgentLost(InstrumentDisconnected):
    """The node agent stopped answering (no heartbeat, no reply) or restarted."""


class AgentNotReady(InstrumentDisconnected):
    """The node agent is up but its BS half is not set up (not configured, or made safe)."""


class AgentRefused(InstrumentError):
    """The node agent refused a request it does not allow (e.g. simulation in a lab agent)."""


# ============================================================================ endpoints


def _split_tcp(endpoint: str) -> tuple[str, str] | None:
    """(host, port) of a ``tcp://HOST:PORT`` endpoint; None for ipc:// and inproc://."""
    if not isinstance(endpoint, str) or "://" not in endpoint:
        raise ValueError(f"endpoint must look like 'tcp://127.0.0.1:5555', got {endpoint!r}")
    scheme, rest = endpoint.split("://", 1)
    if scheme in ("ipc", "inproc"):
        return None
    if scheme != "tcp":
        raise ValueError(f"endpoint scheme must be tcp, ipc or inproc, got {endpoint!r}")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port:
        raise ValueError(
            f"endpoint must name a host and a port, like 'tcp://127.0.0.1:5555', got {endpoint!r}"
        )
    return host.strip("[]"), port


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for ``tcp://`` on a loopback address (127.0.0.0/8, ::1, localhost) and for the
    host-local transports ``ipc://`` and ``inproc://``; False for anything reachable from
    the network (an interface address, ``*``, ``0.0.0.0``)."""
    split = _split_tcp(endpoint)
    if split is None:
        return True
    host = split[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # '*', an interface name or a host name: not provably loopback


def _pub_endpoint_for(bind: str) -> str:
    """The monitor socket's endpoint by convention: the control port + 1 on the same host."""
    split = _split_tcp(bind)
    if split is None:
        return bind + ".pub"
    host, port = split
    host_text = f"[{host}]" if ":" in host else host
    if port == "*":
        return f"tcp://{host_text}:*"
    return f"tcp://{host_text}:{int(port) + 1}"


def create_curve_keys(directory: str | os.PathLike[str], name: str) -> tuple[Path, Path]:
    """A CURVE key pair as ``zmq.auth`` certificates: (``NAME.key``, ``NAME.key_secret``)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    public, secret = zmq.auth.create_certificates(d, name)
    return Path(public), Path(secret)


def _load_certificate(path: str | os.PathLike[str], what: str) -> tuple[bytes, bytes | None]:
    try:
        return zmq.auth.load_certificate(str(path))
    except (OSError, ValueError) as exc:
        raise InsecureBindError(
            f"{what} {str(path)!r} is not a readable CURVE certificate: {exc}"
        ) from None


def _load_secret(path: str | os.PathLike[str], what: str) -> tuple[bytes, bytes]:
    public, secret = _load_certificate(path, what)
    if not secret:
        raise InsecureBindError(
            f"{what} {str(path)!r} holds no secret key; expected the '.key_secret' file "
            "written by zmq.auth.create_certificates"
        )
    return public, secret


def _load_public(path: str | os.PathLike[str], what: str) -> bytes:
    return _load_certificate(path, what)[0]


def load_allowed_client_keys(path: str | os.PathLike[str]) -> frozenset[bytes]:
    """Z85 public keys of the controllers allowed to connect: a directory of ``zmq.auth``
    certificates, one certificate, or a text file with one 40-character Z85 key per line."""
    p = Path(path)
    keys: set[bytes] = set()
    if p.is_dir():
        for cert in sorted(p.iterdir()):
            if cert.is_file() and cert.suffix == ".key":
                keys.add(_load_public(cert, "allow_clients_file entry"))
    elif p.is_file():
        text = p.read_text(encoding="utf-8", errors="replace")
        if "public-key" in text:
            keys.add(_load_public(p, "allow_clients_file"))
        else:
            for n, line in enumerate(text.splitlines(), 1):
                key = line.strip()
                if not key or key.startswith("#"):
                    continue
                if len(key) != 40:
                    raise InsecureBindError(
                        f"{p}:{n}: {key!r} is not a 40-character Z85 CURVE public key"
                    )
                keys.add(key.encode("ascii"))
    else:
        raise InsecureBindError(f"allow_clients_file {str(p)!r} does not exist")
    if not keys:
        raise InsecureBindError(f"allow_clients_file {str(p)!r} lists no client public key")
    return frozenset(keys)


class _AllowedKeys:
    """ZAP credentials provider for ``ThreadAuthenticator.configure_curve_callback``."""

    def __init__(self, keys: frozenset[bytes]):
        self.keys = keys
        self.denied = 0

    def callback(self, domain: str, key: bytes) -> bool:
        ok = key in self.keys
        if not ok:
            self.denied += 1
            log.warning(
                "refused a CURVE client with unknown key %s", key.decode("ascii", "replace")
            )
        return ok


def client_keys_from_env() -> dict[str, str]:
    """CURVE key files for :class:`NodeClient` from ``MMSENSE_AGENT_SERVER_KEY`` (the agent's
    public certificate) and ``MMSENSE_AGENT_CLIENT_KEY`` (this controller's secret one), and
    the local mode's token file from ``MMSENSE_AGENT_TOKEN_FILE``."""
    out: dict[str, str] = {}
    if os.environ.get(ENV_SERVER_KEY):
        out["server_public_key_file"] = os.environ[ENV_SERVER_KEY]
    if os.environ.get(ENV_CLIENT_KEY):
        out["client_secret_key_file"] = os.environ[ENV_CLIENT_KEY]
    if os.environ.get(ENV_TOKEN_FILE):
        out["token_file"] = os.environ[ENV_TOKEN_FILE]
    return out


def create_token_file(path: str | os.PathLike[str]) -> Path:
    """A new random token (256 bits, URL-safe text) in ``path``, readable by its owner only."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(32) + "\n")
    return p


def read_token_file(path: str | os.PathLike[str]) -> str:
    """The token in ``path``; refused (InsecureBindError) if others may read the file or the
    token is too short to be a secret."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        token = p.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise InsecureBindError(f"token file {str(p)!r}: cannot read it ({exc})") from None
    if mode & 0o077:
        raise InsecureBindError(
            f"token file {str(p)!r} can be read by other users (mode {mode & 0o777:o}); "
            f"chmod 600 {p}"
        )
    if len(token) < MIN_TOKEN_CHARS:
        raise InsecureBindError(
            f"token file {str(p)!r} holds {len(token)} characters; expected a secret of at least "
            f"{MIN_TOKEN_CHARS} (make one with acquisition.node.create_token_file)"
        )
    return token


def _depth_exceeds(value: Any, limit: int) -> bool:
    """Whether ``value`` nests lists/dicts deeper than ``limit`` (iterative, no recursion)."""
    stack = [(value, 1)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, dict | list):
            if depth > limit:
                return True
            stack.extend((c, depth + 1) for c in (v.values() if isinstance(v, dict) else v))
    return False


# ============================================================================ errors on the wire


_BASE_ERROR_FIELDS = frozenset({"message", "instrument", "command", "reply"})


def _plain(value: Any) -> bool:
    if isinstance(value, bool | int | float | str) or value is None:
        return True
    return isinstance(value, list | tuple) and all(_plain(v) for v in value)


def _error_record(exc: BaseException) -> dict[str, Any]:
    """A fault as it travels to the controller: the manifest record, the class's MRO names,
    and the exception's plain (JSON) attributes (e.g. a MoveTimeout's ``target_deg``)."""
    if isinstance(exc, InstrumentError):
        record = exc.to_record()
        record["attributes"] = {
            k: v for k, v in vars(exc).items() if k not in _BASE_ERROR_FIELDS and _plain(v)
        }
    else:
        record = {"type": type(exc).__name__, "message": str(exc), "instrument": "bs_agent"}
    record["mro"] = [c.__name__ for c in type(exc).__mro__]
    return record


def _instrument_error_classes() -> dict[str, type[InstrumentError]]:
    import instruments.phased_array
    import instruments.rotator
    import instruments.usrp  # noqa: F401 - their error classes join the registry

    found: dict[str, type[InstrumentError]] = {}
    todo: list[type[InstrumentError]] = [InstrumentError]
    while todo:
        cls = todo.pop()
        found.setdefault(cls.__name__, cls)
        todo.extend(cls.__subclasses__())
    return found


def _rebuild_error(record: dict[str, Any], op: str) -> Exception:
    """The exception an agent reported, as the controller raises it: the same InstrumentError
    class (the first of its MRO known here) with the same message, instrument, command and
    reply, and its plain attributes; attributes that are objects (a BurstError's ``stats``)
    do not travel. ValueError/TypeError stay what they were (bad input)."""
    message = str(record.get("message", "?"))
    names = list(record.get("mro") or [record.get("type", "InstrumentError")])
    fields = {
        "instrument": str(record.get("instrument") or "bs_agent"),
        "command": record.get("command") or op,
        "reply": record.get("reply"),
    }
    known = _instrument_error_classes()
    cls = next((known[n] for n in names if n in known), None)
    if cls is not None:
        try:
            exc = cls(message, **fields)
        except TypeError:  # a constructor that wants more (stats, target_deg, ...)
            exc = cls.__new__(cls)
            InstrumentError.__init__(exc, message, **fields)
        for key, value in dict(record.get("attributes") or {}).items():
            if key not in _BASE_ERROR_FIELDS and not hasattr(type(exc), key):
                setattr(exc, key, value)
        return exc
    if "TypeError" in names:
        return TypeError(f"node agent, {op}: {message}")
    if "ValueError" in names:
        return ValueError(f"node agent, {op}: {message}")
    return InstrumentError(f"{record.get('type')}: {message}", instrument="bs_agent", command=op)


# ============================================================================ the agent


class NodeAgent:
    """The BS node agent: control REP socket, monitor PUB socket, heartbeats, the BS half.

    ``allow_simulation`` lets a controller configure simulated instruments (dry runs only;
    the agent then imports ``acquisition.dry_run``). ``parent_pid``: exit when that process
    is gone (an agent a dry run started must not outlive it).
    """

    def __init__(
        self,
        bind: str = "tcp://127.0.0.1:5555",
        *,
        pub_bind: str | None = None,
        curve_secret_key_file: str | os.PathLike[str] | None = None,
        allow_clients_file: str | os.PathLike[str] | None = None,
        heartbeat_interval_s: float = DEFAULT_HEARTBEAT_INTERVAL_S,
        controller_timeout_s: float = DEFAULT_CONTROLLER_TIMEOUT_S,
        allow_simulation: bool = False,
        parent_pid: int | None = None,
        token_file: str | os.PathLike[str] | None = None,
    ):
        pub_bind = pub_bind or _pub_endpoint_for(bind)
        self.token = read_token_file(token_file) if token_file is not None else None
        secured = curve_secret_key_file is not None or allow_clients_file is not None
        if secured and (curve_secret_key_file is None or allow_clients_file is None):
            raise InsecureBindError(
                "CURVE needs both curve_secret_key_file (the agent's secret certificate) and "
                "allow_clients_file (the controllers' public keys); got only one"
            )
        for what, ep in (("bind", bind), ("pub_bind", pub_bind)):
            if not secured and not is_loopback_endpoint(ep):
                raise InsecureBindError(
                    f"{what} {ep!r} is not a loopback address: a node agent reachable from the "
                    "network needs CURVE keys (curve_secret_key_file and allow_clients_file); "
                    "bind to tcp://127.0.0.1:PORT for local use"
                )
        for name, value in (
            ("heartbeat_interval_s", heartbeat_interval_s),
            ("controller_timeout_s", controller_timeout_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        self.heartbeat_interval_s = float(heartbeat_interval_s)
        self.controller_timeout_s = float(controller_timeout_s)
        self.allow_simulation = bool(allow_simulation)
        self.parent_pid = parent_pid
        self.instance = uuid.uuid4().hex[:12]
        self.ctx = zmq.Context()
        self.auth: ThreadAuthenticator | None = None
        self.allowed: _AllowedKeys | None = None
        self._stop = threading.Event()
        self._pub_lock = threading.Lock()
        self.lab = Lab()
        self.station: LocalBs | None = None
        self.simulation: Any = None
        self.state = "idle"
        self._last_contact = time.monotonic()
        self._sweep: dict[str, Any] = {}
        try:
            curve: tuple[bytes, bytes] | None = None
            if secured:
                assert curve_secret_key_file is not None and allow_clients_file is not None
                curve = _load_secret(curve_secret_key_file, "curve_secret_key_file")
                self.allowed = _AllowedKeys(load_allowed_client_keys(allow_clients_file))
                self.auth = ThreadAuthenticator(self.ctx)
                self.auth.start()
                self.auth.configure_curve_callback(domain="*", credentials_provider=self.allowed)
            self.rep = self._socket(zmq.REP, curve)
            self.rep.bind(bind)
            self.endpoint = self.rep.getsockopt_string(zmq.LAST_ENDPOINT)
            self.pub = self._socket(zmq.PUB, curve)
            self.pub.bind(pub_bind)
            self.pub_endpoint = self.pub.getsockopt_string(zmq.LAST_ENDPOINT)
        except BaseException:
            self.close()
            raise
        self._heartbeat = threading.Thread(target=self._beat, name="agent-heartbeat", daemon=True)

    def _socket(self, kind: int, curve: tuple[bytes, bytes] | None) -> zmq.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_REQUEST_BYTES)
        if curve is not None:
            sock.curve_publickey, sock.curve_secretkey = curve
            sock.curve_server = True
        return sock

    # ------------------------------------------------------------------ monitor socket
    def publish(self, topic: str, **payload: Any) -> None:
        message = {"topic": topic, "instance": self.instance, "time": time.time(), **payload}
        with self._pub_lock:
            with contextlib.suppress(zmq.ZMQError):
                self.pub.send_multipart([topic.encode(), json.dumps(message).encode()])

    def _beat(self) -> None:
        n = 0
        while not self._stop.wait(self.heartbeat_interval_s if n else 0.0):
            n += 1
            self.publish("heartbeat", seq=n, state=self.state, pid=os.getpid())

    def _set_state(self, state: str, **detail: Any) -> None:
        if state != self.state:
            self.state = state
            self.publish("status", state=state, **detail)

    # ------------------------------------------------------------------ the loop
    def serve(self) -> None:
        """Answer requests until :meth:`stop` (or a signal, via :func:`serve_agent`)."""
        self._heartbeat.start()
        poller = zmq.Poller()
        poller.register(self.rep, zmq.POLLIN)
        log.info(
            "node agent %s listening on %s (monitor %s)",
            self.instance,
            self.endpoint,
            self.pub_endpoint,
        )
        try:
            while not self._stop.is_set():
                if poller.poll(int(_POLL_S * 1000)):
                    raw = self.rep.recv()
                    self._last_contact = time.monotonic()
                    self.rep.send(self._encode(self._answer(raw)))
                    self._last_contact = time.monotonic()
                    continue
                self._check_controller()
                if self.parent_pid is not None and not _process_alive(self.parent_pid):
                    log.warning("parent process %d is gone: stopping", self.parent_pid)
                    break
        finally:
            self._close_station()
            self._stop.set()

    def _encode(self, reply: dict[str, Any]) -> bytes:
        try:
            return json.dumps(reply, default=_jsonable).encode()
        except (TypeError, ValueError) as exc:  # a result JSON cannot carry: report, go on
            log.exception("cannot encode the reply")
            error = {"ok": False, "instance": self.instance, "error": _error_record(exc)}
            return json.dumps(error).encode()

    def _check_controller(self) -> None:
        silent_s = time.monotonic() - self._last_contact
        if (
            self.station is not None
            and self.station.prepared
            and silent_s > self.controller_timeout_s
        ):
            log.warning("no word from the controller for %.1f s: making the BS safe", silent_s)
            problems = self.station.make_safe()
            self._set_state("controller_lost", silent_s=silent_s, problems=problems)

    def stop(self) -> None:
        self._stop.set()

    def _refuse(self, exc: Exception) -> dict[str, Any]:
        return {"ok": False, "instance": self.instance, "error": _error_record(exc)}

    def _answer(self, raw: bytes) -> dict[str, Any]:
        try:
            request = json.loads(raw)
        except RecursionError:  # the C decoder unwinds cleanly; nothing else is affected
            return self._refuse(
                ValueError(f"request nested deeper than {MAX_REQUEST_DEPTH} levels: refused")
            )
        except ValueError:
            return self._refuse(ValueError(f"malformed request {raw[:200]!r}"))
        if _depth_exceeds(request, MAX_REQUEST_DEPTH):
            return self._refuse(
                ValueError(f"request nested deeper than {MAX_REQUEST_DEPTH} levels: refused")
            )
        try:
            op = request["op"]
            args = request.get("args") or {}
            if not isinstance(op, str) or not isinstance(args, dict):
                raise TypeError
        except (KeyError, TypeError, AttributeError):
            return self._refuse(ValueError(f"malformed request {raw[:200]!r}"))
        if self.token is not None:
            given = request.get("token")
            if not isinstance(given, str) or not hmac.compare_digest(
                given.encode(), self.token.encode()
            ):
                log.warning("refused a %r request without the right token", op[:40])
                return self._refuse(
                    AgentRefused(
                        "this agent needs its token (MMSENSE_AGENT_TOKEN_FILE on the controller)",
                        instrument="bs_agent",
                        command=op[:40],
                    )
                )
        handler = getattr(self, f"_op_{op}", None)
        if handler is None and op in BsNode.REMOTE_CALLS:
            handler = functools.partial(self._call, op)
        if handler is None:
            err = ValueError(
                f"unknown operation {op!r}; expected one of {sorted(self.operations())}"
            )
            return {"ok": False, "instance": self.instance, "error": _error_record(err)}
        try:
            result = handler(**args)
        except InstrumentError as exc:
            log.warning("%s failed: %s", op, exc)
            return {"ok": False, "instance": self.instance, "error": _error_record(exc)}
        except Exception as exc:  # the agent outlives any one bad request
            log.exception("%s failed", op)
            return {"ok": False, "instance": self.instance, "error": _error_record(exc)}
        if self.state == "controller_lost":
            self._set_state(
                "ready" if self.station is not None and self.station.prepared else "idle"
            )
        return {"ok": True, "instance": self.instance, "result": result}

    @classmethod
    def operations(cls) -> list[str]:
        return sorted([n[4:] for n in dir(cls) if n.startswith("_op_")] + [*BsNode.REMOTE_CALLS])

    # ------------------------------------------------------------------ operations
    def _station(self, op: str) -> LocalBs:
        if self.station is None:
            raise AgentNotReady(
                "the agent has not been configured", instrument="bs_agent", command=op
            )
        return self.station

    def _op_hello(self) -> dict[str, Any]:
        return {
            "instance": self.instance,
            "pid": os.getpid(),
            "state": self.state,
            "allow_simulation": self.allow_simulation,
            "operations": self.operations(),
        }

    def _op_ping(self) -> dict[str, Any]:
        return {"state": self.state}

    def _op_configure(
        self,
        config: dict[str, Any],
        simulation: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Open and prepare the BS half of ``config`` (the controller's resolved config)."""
        campaign = parse_config(config, "config from the controller")
        if not isinstance(campaign, BistaticCampaign):
            raise ValueError(f"the node agent runs bistatic campaigns, not {campaign.kind!r}")
        if simulation is not None and not self.allow_simulation:
            raise AgentRefused(
                "this agent drives real instruments; it was not started with --allow-simulation",
                instrument="bs_agent",
                command="configure",
            )
        self._close_station()
        self._set_state("configuring")
        try:
            if simulation is not None:
                from acquisition.dry_run import RemoteNodeSimulation

                self.simulation = RemoteNodeSimulation(campaign, simulation)
                backends = self.simulation.backends
            else:
                backends = Backends()
            for role in BS_ROLES:
                if role == "bs_rotator" and campaign.instruments.bs_rotator is None:
                    continue
                self.lab.add(role, open_node_role(campaign, role, backends))
            self.station = LocalBs(
                campaign,
                self.lab,
                reopen=functools.partial(open_node_role, campaign, backends=backends),
            )
            info = self.station.prepare()
        except BaseException:
            self._close_station()
            self._set_state("idle")
            raise
        self._set_state("ready", campaign=campaign.name)
        return {"instance": self.instance, **info}

    def _call(self, op: str, **args: Any) -> Any:
        """One of the BS node's calls (``BsNode.REMOTE_CALLS``), on the local BS half. A BS
        half made safe since it was configured (the controller was lost) is not swept with:
        the controller must configure it again."""
        station = self._station(op)
        if op == "start_sweep" and not station.prepared:
            raise AgentNotReady(
                "the BS half was made safe (controller lost); configure again",
                instrument="bs_agent",
                command=op,
            )
        result = getattr(station, op)(**args)
        if op == "wait_pps":
            self.publish("status", state=self.state, pps_time_s=args.get("t_s"))
        elif op == "start_sweep":
            self._sweep = result
        elif op == "finish_sweep":
            self.publish("sweep", **self._sweep, **result)
        return result

    def _op_recover(self, role: str, error_type: str = "") -> bool:
        """Re-open a lost BS instrument and prepare again; True when the radio restarted."""
        log.warning("%s lost (%s)", role, error_type or "a fault")
        return self._station("recover").reopen_role(str(role))

    def _op_make_safe(self) -> list[str]:
        if self.station is None:
            return []
        problems = self.station.make_safe()
        self._set_state("safe")
        return problems

    def _op_inject(self, role: str, fault: str, count: int = 1) -> None:
        if self.simulation is None:
            raise AgentRefused(
                "fault injection needs simulated instruments (a dry run)",
                instrument="bs_agent",
                command="inject",
            )
        self.simulation.inject(str(role), str(fault), int(count))

    # ------------------------------------------------------------------ lifecycle
    def _close_station(self) -> None:
        if self.station is not None:
            self.station.make_safe()
        self.station = None
        self.lab.close()
        self.lab = Lab()
        if self.simulation is not None:
            self.simulation.close()
            self.simulation = None

    def close(self) -> None:
        self._stop.set()
        if self._heartbeat_started():
            self._heartbeat.join(timeout=2.0)
        self._close_station()
        for name in ("rep", "pub"):
            sock = getattr(self, name, None)
            if sock is not None:
                sock.close(linger=0)
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        self.ctx.destroy(linger=0)

    def _heartbeat_started(self) -> bool:
        hb = getattr(self, "_heartbeat", None)
        return hb is not None and hb.is_alive()


def _process_alive(pid: int) -> bool:
    """Is process ``pid`` still there? (Our parent: is it still our parent.)"""
    if os.getppid() == pid:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def serve_agent(
    bind: str,
    *,
    curve_secret_key_file: str | None,
    allow_clients_file: str | None,
    pub_bind: str | None = None,
    heartbeat_interval_s: float = DEFAULT_HEARTBEAT_INTERVAL_S,
    controller_timeout_s: float = DEFAULT_CONTROLLER_TIMEOUT_S,
    allow_simulation: bool = False,
    ready_file: str | os.PathLike[str] | None = None,
    parent_pid: int | None = None,
    token_file: str | os.PathLike[str] | None = None,
) -> int:
    """Run a node agent until SIGTERM/SIGINT; returns the exit status (0, or 2 for a refused
    bind or bad keys, which are printed to stderr).

    ``bind``: the control endpoint (loopback unless CURVE keys are given). ``pub_bind``: the
    monitor endpoint (default: control port + 1). ``ready_file``: once listening, the agent
    writes ``{"endpoint", "pub_endpoint", "pid", "instance"}`` there (atomically), so a
    supervisor knows the ports an ephemeral bind (``tcp://127.0.0.1:*``) got.
    """
    try:
        agent = NodeAgent(
            bind,
            pub_bind=pub_bind,
            curve_secret_key_file=curve_secret_key_file,
            allow_clients_file=allow_clients_file,
            heartbeat_interval_s=heartbeat_interval_s,
            controller_timeout_s=controller_timeout_s,
            allow_simulation=allow_simulation,
            parent_pid=parent_pid,
            token_file=token_file,
        )
    except (InsecureBindError, ValueError) as exc:
        print(f"node agent: {exc}", file=sys.stderr)
        return 2
    except zmq.ZMQError as exc:
        print(f"node agent: cannot bind {bind!r}: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, frame: Any) -> None:
        agent.stop()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        if ready_file is not None:
            _write_ready(Path(ready_file), agent)
        agent.serve()
    finally:
        agent.close()
        for s, h in previous.items():
            signal.signal(s, h)
    return 0


def _write_ready(path: Path, agent: NodeAgent) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(
        json.dumps(
            {
                "endpoint": agent.endpoint,
                "pub_endpoint": agent.pub_endpoint,
                "pid": os.getpid(),
                "instance": agent.instance,
            }
        )
    )
    os.replace(tmp, path)


# ============================================================================ the client


class NodeClient:
    """The controller's side of a node agent: requests, heartbeats, loss detection.

    ``endpoint`` is the agent's control socket, ``pub_endpoint`` its monitor socket (default:
    control port + 1). For a non-loopback agent give ``server_public_key_file`` (the agent's
    public certificate) and ``client_secret_key_file`` (this controller's secret one).
    :meth:`start` connects and starts the heartbeat threads; :attr:`alive` says whether a
    heartbeat arrived within ``heartbeat_timeout_s``; :meth:`request` raises
    :class:`AgentLost` when the agent is (or goes) silent and re-raises the agent's faults.
    """

    def __init__(
        self,
        endpoint: str,
        *,
        pub_endpoint: str | None = None,
        name: str = "bs_agent",
        heartbeat_interval_s: float = DEFAULT_HEARTBEAT_INTERVAL_S,
        heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S,
        request_timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S,
        server_public_key_file: str | os.PathLike[str] | None = None,
        client_secret_key_file: str | os.PathLike[str] | None = None,
        token_file: str | os.PathLike[str] | None = None,
    ):
        self.token = read_token_file(token_file) if token_file is not None else None
        self.endpoint = endpoint
        self.pub_endpoint = pub_endpoint or _pub_endpoint_for(endpoint)
        self.name = name
        self.heartbeat_interval_s = float(heartbeat_interval_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.request_timeout_s = float(request_timeout_s)
        keys = (server_public_key_file, client_secret_key_file)
        if any(k is not None for k in keys) and not all(k is not None for k in keys):
            raise InsecureBindError(
                "CURVE needs both server_public_key_file (the agent's public certificate) and "
                "client_secret_key_file (this controller's secret certificate)"
            )
        self._curve: tuple[bytes, bytes, bytes] | None = None
        if server_public_key_file is not None and client_secret_key_file is not None:
            server = _load_public(server_public_key_file, "server_public_key_file")
            public, secret = _load_secret(client_secret_key_file, "client_secret_key_file")
            self._curve = (server, public, secret)
        for ep in (self.endpoint, self.pub_endpoint):
            if self._curve is None and not is_loopback_endpoint(ep):
                raise InsecureBindError(
                    f"node agent endpoint {ep!r} is not on loopback: connecting needs CURVE keys "
                    f"(server_public_key_file and client_secret_key_file, or ${ENV_SERVER_KEY} "
                    f"and ${ENV_CLIENT_KEY})"
                )
        self.ctx = zmq.Context()
        self._lock = threading.Lock()
        self._req: zmq.Socket | None = None
        self._stop = threading.Event()
        self._last_beat: float | None = None
        # when the monitor thread last finished draining the SUB socket: silence is counted
        # only up to then, so a controller too busy to run that thread (GIL, a loaded host)
        # does not mistake its own stall for the agent's
        self._listened: float | None = None
        self._instance: str | None = None
        self.configured_instance: str | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=256)
        self._threads: list[threading.Thread] = []

    def _socket(self, kind: int) -> zmq.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        if self._curve is not None:
            server, public, secret = self._curve
            sock.curve_serverkey = server
            sock.curve_publickey = public
            sock.curve_secretkey = secret
        return sock

    def start(self) -> NodeClient:
        for target, name in ((self._monitor, "agent-monitor"), (self._ping, "agent-ping")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    # ------------------------------------------------------------------ heartbeats
    def _monitor(self) -> None:
        sub = self._socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(self.pub_endpoint)
        try:
            while not self._stop.is_set():
                if sub.poll(int(_POLL_S * 1000)):
                    while self._take(sub):  # drain what queued while this thread waited
                        pass
                self._listened = time.monotonic()
        finally:
            sub.close(linger=0)

    def _take(self, sub: zmq.Socket) -> bool:
        """One queued monitor message (heartbeat or event), if any."""
        try:
            frames = sub.recv_multipart(zmq.NOBLOCK)
        except zmq.ZMQError:  # zmq.Again: nothing queued
            return False
        try:
            message = json.loads(frames[-1])
        except ValueError:
            return True
        if not isinstance(message, dict):
            return True
        if message.get("topic") == "heartbeat":
            self._last_beat = time.monotonic()
            self._instance = message.get("instance")
        else:
            self.events.append(message)
        return True

    def _ping(self) -> None:
        while not self._stop.wait(self.heartbeat_interval_s):
            if not self.alive or not self._lock.acquire(blocking=False):
                continue  # a request in progress is contact enough
            try:
                self._request_locked("ping", {}, self.heartbeat_timeout_s)
            except (AgentLost, InstrumentError, ValueError, TypeError):
                pass
            finally:
                self._lock.release()

    @property
    def alive(self) -> bool:
        """A heartbeat arrived within ``heartbeat_timeout_s`` of listening."""
        return self.silent_s() <= self.heartbeat_timeout_s

    @property
    def instance(self) -> str | None:
        """The agent's instance id from its last heartbeat (new at every agent start)."""
        return self._instance

    def silent_s(self) -> float:
        """How long the monitor thread has listened without a heartbeat (infinite before the
        first). Time this process did not get to listen (the thread starved) is not counted:
        heartbeats sent meanwhile are still queued in the socket."""
        beat, listened = self._last_beat, self._listened
        if beat is None:
            return math.inf
        return max(0.0, (listened if listened is not None else beat) - beat)

    def wait_alive(self, timeout_s: float) -> bool:
        """Wait until heartbeats arrive (the agent is back); False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self.alive:
            if time.monotonic() >= deadline or self._stop.is_set():
                return False
            time.sleep(_POLL_S)
        return True

    # ------------------------------------------------------------------ requests
    def _lost(self, message: str, op: str) -> AgentLost:
        return AgentLost(message, instrument=self.name, command=op)

    def _reset_req(self) -> None:
        if self._req is not None:
            self._req.close(linger=0)
            self._req = None

    def request(self, op: str, *, timeout_s: float | None = None, **args: Any) -> Any:
        """Send ``op`` with ``args``; the agent's result, or its fault re-raised here."""
        with self._lock:
            return self._request_locked(
                op, args, self.request_timeout_s if timeout_s is None else timeout_s
            )

    def _request_locked(self, op: str, args: dict[str, Any], timeout_s: float) -> Any:
        if not self.alive:
            raise self._lost(
                f"no heartbeat from the agent at {self.endpoint} for {self.silent_s():.1f} s", op
            )
        if op not in ("hello", "ping", "configure") and self.configured_instance not in (
            None,
            self._instance,
        ):
            raise self._lost(
                f"the agent restarted (instance {self._instance}, configured "
                f"{self.configured_instance}): its BS half must be set up again",
                op,
            )
        if self._req is None:
            self._req = self._socket(zmq.REQ)
            self._req.connect(self.endpoint)
        sock = self._req
        try:
            request: dict[str, Any] = {"op": op, "args": args}
            if self.token is not None:
                request["token"] = self.token
            sock.send(json.dumps(request, default=_jsonable).encode())
            deadline = time.monotonic() + timeout_s
            while not sock.poll(int(_POLL_S * 1000)):
                if time.monotonic() >= deadline:
                    raise self._lost(f"no reply to {op!r} within {timeout_s:g} s", op)
                if not self.alive or self._stop.is_set():
                    raise self._lost(
                        f"the agent went silent during {op!r} "
                        f"(no heartbeat for {self.silent_s():.1f} s)",
                        op,
                    )
            reply = json.loads(sock.recv())
        except zmq.ZMQError as exc:
            self._reset_req()
            raise self._lost(f"ZMQ error during {op!r}: {exc}", op) from None
        except BaseException:
            # no reply taken (lost agent, Ctrl-C): a REQ socket in that state is stuck
            self._reset_req()
            raise
        answered_by = reply.get("instance")
        if (
            op not in ("hello", "ping", "configure")
            and self.configured_instance is not None
            and answered_by != self.configured_instance
        ):
            raise self._lost(
                f"{op!r} was answered by agent instance {answered_by}, not the configured "
                f"{self.configured_instance}: the agent restarted",
                op,
            )
        if reply.get("ok"):
            return reply.get("result")
        raise _rebuild_error(reply.get("error") or {}, op)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        with self._lock:
            self._reset_req()
        self.ctx.destroy(linger=0)  # never blocks, even if a thread is still winding down

    def __enter__(self) -> NodeClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RemoteBs(BsNode):
    """The BS half (:class:`acquisition.bistatic.BsNode`) carried out by a node agent.

    ``simulation`` (dry runs) is what the agent needs to simulate the BS instruments
    (``SimulatedLab.agent_simulation()``). ``reconnect_timeout_s`` bounds how long a recovery
    waits for a lost agent to come back.
    """

    def __init__(
        self,
        client: NodeClient,
        campaign: BistaticCampaign,
        *,
        simulation: dict[str, Any] | None = None,
        reconnect_timeout_s: float = DEFAULT_RECONNECT_TIMEOUT_S,
        startup_timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S,
    ):
        self.client = client
        self.c = campaign
        self.simulation = simulation
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self.startup_timeout_s = float(startup_timeout_s)
        rot = campaign.instruments.bs_rotator
        self._orient_timeout_s = (rot.timeout_s if rot is not None else 0.0) + 10.0

    def prepare(self) -> dict[str, Any]:
        """Configure the agent with this campaign (it opens and prepares the BS half)."""
        if not self.client.alive and not self.client.wait_alive(self.startup_timeout_s):
            raise self.client._lost(
                f"no node agent answers at {self.client.endpoint} (no heartbeat within "
                f"{self.startup_timeout_s:g} s)",
                "configure",
            )
        result = self.client.request(
            "configure",
            config=self.c.model_dump(mode="json"),
            simulation=self.simulation,
            timeout_s=max(self.client.request_timeout_s, 120.0),
        )
        self.client.configured_instance = result["instance"]
        return result

    def time_now_s(self) -> float:
        return float(self.client.request("time_now_s"))

    def arm_pps(self, t_s: float) -> None:
        self.client.request("arm_pps", t_s=t_s)

    def wait_pps(self, t_s: float) -> float:
        return float(self.client.request("wait_pps", t_s=t_s))

    def start_orient(self, azimuth_deg: float) -> float | None:
        return self.client.request("start_orient", azimuth_deg=azimuth_deg)

    def wait_orient(self) -> None:
        self.client.request("wait_orient", timeout_s=self._orient_timeout_s)

    def rotator_deg(self) -> float | None:
        return self.client.request("rotator_deg")

    def start_sweep(self, capture_id: str, t0_s: float) -> dict[str, Any]:
        return self.client.request("start_sweep", capture_id=capture_id, t0_s=t0_s)

    def finish_sweep(self, *, raise_on_error: bool = True) -> dict[str, Any]:
        return self.client.request("finish_sweep", raise_on_error=raise_on_error)

    def recover(self, error: InstrumentError) -> bool:
        """After a lost or restarted agent: wait for it (the campaign pauses), configure it
        again. After a lost BS instrument inside the agent: the agent re-opens it. Returns
        True when the BS radio restarted (the timebase must be set again); raises AgentLost
        when the agent did not come back within ``reconnect_timeout_s``."""
        if isinstance(error, AgentLost | AgentNotReady) or error.instrument == self.client.name:
            log.warning(
                "node agent lost (%s): waiting up to %.0f s for it", error, self.reconnect_timeout_s
            )
            if not self.client.wait_alive(self.reconnect_timeout_s):
                raise self.client._lost(
                    f"the node agent did not come back within {self.reconnect_timeout_s:g} s",
                    "recover",
                )
            self.prepare()
            return True
        if isinstance(error, InstrumentDisconnected) and error.instrument in BS_ROLES:
            return bool(
                self.client.request(
                    "recover", role=error.instrument, error_type=type(error).__name__
                )
            )
        return False

    def make_safe(self) -> list[str]:
        if not self.client.alive:
            return [
                f"{self.client.name}: not answering; the agent makes the BS safe itself after "
                "losing the controller"
            ]
        try:
            return list(self.client.request("make_safe", timeout_s=10.0) or [])
        except InstrumentError as exc:
            return [f"{self.client.name}: {exc}"]


# ============================================================================ a local agent process


class AgentProcess:
    """A node agent in a child process on loopback (dry runs and tests), optionally restarted
    when it dies, as a service manager on the BS host would. The first start binds ephemeral
    ports; restarts bind the same ones, so the controller's client reconnects by itself."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        allow_simulation: bool = False,
        restart: bool = False,
        restart_delay_s: float = 0.5,
        ready_file: str | os.PathLike[str] | None = None,
        log_file: str | os.PathLike[str] | None = None,
        heartbeat_interval_s: float = DEFAULT_HEARTBEAT_INTERVAL_S,
        controller_timeout_s: float = DEFAULT_CONTROLLER_TIMEOUT_S,
        extra_args: Sequence[str] = (),
    ):
        if not is_loopback_endpoint(f"tcp://{host}:0"):
            raise InsecureBindError(f"AgentProcess runs agents on loopback only, not {host!r}")
        self.host = host
        self.allow_simulation = allow_simulation
        self.restart = restart
        self.restart_delay_s = restart_delay_s
        self.ready_file = Path(ready_file) if ready_file is not None else None
        self.log_file = Path(log_file) if log_file is not None else None
        self.heartbeat_interval_s = heartbeat_interval_s
        self.controller_timeout_s = controller_timeout_s
        self.extra_args = list(extra_args)
        self.endpoint: str | None = None
        self.pub_endpoint: str | None = None
        self.proc: subprocess.Popen[bytes] | None = None
        self.restarts = 0
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._tmpdir: Any = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _command(self, bind: str, pub_bind: str, ready: Path) -> list[str]:
        cmd = [
            sys.executable,
            "-m",
            "acquisition.node",
            "--bind",
            bind,
            "--pub-bind",
            pub_bind,
            "--ready-file",
            str(ready),
            "--heartbeat-interval",
            str(self.heartbeat_interval_s),
            "--controller-timeout",
            str(self.controller_timeout_s),
            "--parent-pid",
            str(os.getpid()),
        ]
        if self.allow_simulation:
            cmd.append("--allow-simulation")
        return cmd + self.extra_args

    def _launch(self, bind: str, pub_bind: str, timeout_s: float) -> None:
        ready = self._ready_path()
        with contextlib.suppress(FileNotFoundError):
            ready.unlink()
        out: Any = subprocess.DEVNULL
        if self.log_file is not None:
            self.log_file.parent.mkdir(parents=True, exist_ok=True)
            out = open(self.log_file, "ab")  # the child writes it; closed here after the fork
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
        try:
            self.proc = subprocess.Popen(
                self._command(bind, pub_bind, ready), cwd=ROOT, env=env, stdout=out, stderr=out
            )
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        deadline = time.monotonic() + timeout_s
        while True:
            if ready.is_file():
                info = json.loads(ready.read_text())
                self.endpoint, self.pub_endpoint = info["endpoint"], info["pub_endpoint"]
                return
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"the node agent exited with status {self.proc.returncode} before listening"
                    + (f"; see {self.log_file}" if self.log_file else "")
                )
            if time.monotonic() >= deadline:
                self.proc.kill()
                raise RuntimeError(f"the node agent did not start listening within {timeout_s:g} s")
            time.sleep(_POLL_S)

    def _ready_path(self) -> Path:
        if self.ready_file is not None:
            return self.ready_file
        if self._tmpdir is None:
            import tempfile

            self._tmpdir = tempfile.TemporaryDirectory(prefix="mmsense-agent-")
        return Path(self._tmpdir.name) / "ready.json"

    def start(self, timeout_s: float = 60.0) -> AgentProcess:
        self._launch(f"tcp://{self.host}:*", f"tcp://{self.host}:*", timeout_s)
        if self.restart:
            self._supervisor = threading.Thread(
                target=self._supervise, name="agent-supervisor", daemon=True
            )
            self._supervisor.start()
        return self

    def _supervise(self) -> None:
        while not self._stopping.wait(_POLL_S):
            proc = self.proc
            if proc is None or proc.poll() is None:
                continue
            if self._stopping.wait(self.restart_delay_s):
                return
            log.warning(
                "node agent (pid %d) exited with %s: restarting it", proc.pid, proc.returncode
            )
            assert self.endpoint is not None and self.pub_endpoint is not None
            try:
                self._launch(self.endpoint, self.pub_endpoint, 60.0)
                self.restarts += 1
            except RuntimeError as exc:
                log.error("could not restart the node agent: %s", exc)

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=timeout_s)
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def __enter__(self) -> AgentProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


# ============================================================================ command line


def add_agent_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``agent`` command's options (``run_campaign.py agent``, ``-m acquisition.node``),
    each stored under the name of the :func:`serve_agent` argument it sets."""
    parser.add_argument("--bind", default="tcp://127.0.0.1:5555", help="control endpoint (REP)")
    parser.add_argument("--pub-bind", default=None, help="monitor endpoint (PUB); default port+1")
    parser.add_argument(
        "--curve-secret-key",
        dest="curve_secret_key_file",
        metavar="FILE",
        default=None,
        help="the agent's CURVE secret certificate",
    )
    parser.add_argument(
        "--allow-clients",
        dest="allow_clients_file",
        metavar="PATH",
        default=None,
        help="allowed controllers' public keys (file or directory)",
    )
    parser.add_argument(
        "--heartbeat-interval",
        dest="heartbeat_interval_s",
        metavar="S",
        type=float,
        default=DEFAULT_HEARTBEAT_INTERVAL_S,
    )
    parser.add_argument(
        "--controller-timeout",
        dest="controller_timeout_s",
        metavar="S",
        type=float,
        default=DEFAULT_CONTROLLER_TIMEOUT_S,
    )
    parser.add_argument(
        "--allow-simulation", action="store_true", help="dry runs: accept simulated instruments"
    )
    parser.add_argument(
        "--ready-file", default=None, help="write the bound endpoints here once listening"
    )
    parser.add_argument(
        "--parent-pid", type=int, default=None, help="exit when this process is gone"
    )
    parser.add_argument(
        "--token-file",
        default=None,
        help="loopback without CURVE: answer only requests carrying the secret in this file "
        f"(mode 600; the controller reads it from ${ENV_TOKEN_FILE})",
    )


def run_agent_command(args: argparse.Namespace) -> int:
    """Run the agent from parsed :func:`add_agent_arguments` options."""
    names = inspect.signature(serve_agent).parameters
    return serve_agent(**{name: getattr(args, name) for name in names})


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m acquisition.node", description="mmsense node agent (bistatic BS side)"
    )
    add_agent_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return run_agent_command(args)


if __name__ == "__main__":
    raise SystemExit(main())
