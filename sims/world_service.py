"""One simulated world shared by simulated instruments in several processes.

In a bistatic dry run the BS half of the campaign runs in the node agent, a separate process
(as it would on the BS host in the lab), while the UE's receiver runs in the controller. Both
simulated radios must act on the *same* world: the BS's transmissions and beam switches have to
reach the UE's receiver. :class:`WorldServer` serves a :class:`~sims.world.World` over ZMQ on
loopback, and :class:`RemoteWorld` is a drop-in stand-in for it in the other process.

Wire format: a request is a multipart message ``[json header, *array frames]``; the header names
the method and its keyword arguments, each numpy array argument travels as raw bytes in its own
frame (dtype and shape in the header). The reply is ``[json header, *array frames]`` too.
"""

from __future__ import annotations

import functools
import inspect
import json
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import zmq

from sims.world import SimulationError, World

# Methods a remote process may call; everything else stays local to the world's owner.
REMOTE_METHODS = frozenset(
    {"transmit", "stop_transmissions", "set_beam", "set_pose", "receive", "now_s", "advance_to"}
)


def _pack(payload: dict[str, Any]) -> list[bytes]:
    header: dict[str, Any] = {}
    frames: list[bytes] = []
    arrays: dict[str, Any] = {}
    for key, value in payload.items():
        if isinstance(value, np.ndarray):
            arr = np.ascontiguousarray(value)
            arrays[key] = {"dtype": arr.dtype.str, "shape": list(arr.shape), "frame": len(frames)}
            frames.append(arr.tobytes())
        else:
            header[key] = value
    header["__arrays__"] = arrays
    return [json.dumps(header).encode(), *frames]


def _unpack(parts: list[bytes]) -> dict[str, Any]:
    header = json.loads(parts[0])
    arrays = header.pop("__arrays__", {})
    for key, spec in arrays.items():
        buf = parts[1 + spec["frame"]]
        header[key] = np.frombuffer(buf, dtype=np.dtype(spec["dtype"])).reshape(spec["shape"])
    return header


class WorldServer:
    """Serve ``world`` to other processes at a loopback ZMQ endpoint, from a daemon thread."""

    def __init__(self, world: World, endpoint: str = "tcp://127.0.0.1:*"):
        if not endpoint.startswith(("tcp://127.", "tcp://localhost", "ipc://", "inproc://")):
            raise ValueError(f"the world service binds to loopback only, not {endpoint!r}")
        self.world = world
        self._ctx = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.REP)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.bind(endpoint)
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="world-service", daemon=True)

    def start(self) -> WorldServer:
        self._thread.start()
        return self

    def _serve(self) -> None:
        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        while not self._stop.is_set():
            if not poller.poll(100):
                continue
            request = _unpack(self._sock.recv_multipart())
            method = request.pop("method", None)
            try:
                if method not in REMOTE_METHODS:
                    raise SimulationError(f"world service: method {method!r} is not served")
                result = getattr(self.world, method)(**request)
                reply = {"ok": True, "result": None}
                if isinstance(result, np.ndarray):
                    reply["array"] = result
                elif isinstance(result, int | float | str | type(None)):
                    reply["result"] = result
            except (SimulationError, KeyError, ValueError, TypeError) as exc:
                reply = {"ok": False, "error": type(exc).__name__, "message": str(exc)}
            self._sock.send_multipart(_pack(reply))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> WorldServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


#: How an argument of a remote World method travels: converted to the JSON (or array-frame)
#: type its name stands for in every World method (None always travels as null).
_WIRE: dict[str, Callable[[Any], Any]] = {
    "t0_s": float,
    "t_s": float,
    "samples": lambda x: np.asarray(x, dtype=np.complex128),
    "sample_rate_hz": float,
    "rf_center_hz": float,
    "n_samples": int,
    "beam": int,
    "periodic": bool,
    "noise": bool,
    "position_m": lambda xy: [float(v) for v in xy],
}


def _remote(method: str) -> Callable[..., Any]:
    """``RemoteWorld.<method>``: World's method of that name, called in the serving process
    with the arguments bound as World binds them (defaults filled in), each put on the wire."""
    world_method = getattr(World, method)
    signature = inspect.signature(world_method)

    @functools.wraps(world_method)
    def call(self: RemoteWorld, *args: Any, **kwargs: Any) -> Any:
        bound = signature.bind(self, *args, **kwargs)
        bound.apply_defaults()
        del bound.arguments["self"]
        wire = {
            name: value if value is None or name not in _WIRE else _WIRE[name](value)
            for name, value in bound.arguments.items()
        }
        return self._call(method, **wire)

    return call


class RemoteWorld:
    """The parts of :class:`~sims.world.World` a simulated instrument uses, over ZMQ: every
    method of ``REMOTE_METHODS``, with World's signature (set below the class)."""

    def __init__(self, endpoint: str, *, timeout_s: float = 10.0):
        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._ctx = zmq.Context.instance()
        self._sock = self._connect()

    def _connect(self) -> zmq.Socket:
        sock = self._ctx.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, int(self.timeout_s * 1000))
        sock.setsockopt(zmq.SNDTIMEO, int(self.timeout_s * 1000))
        sock.connect(self.endpoint)
        return sock

    def _call(self, method: str, **kwargs: Any) -> Any:
        with self._lock:
            try:
                self._sock.send_multipart(_pack({"method": method, **kwargs}))
                reply = _unpack(self._sock.recv_multipart())
            except zmq.Again:
                # a REQ socket that missed its reply is stuck; start a fresh one
                self._sock.close()
                self._sock = self._connect()
                raise SimulationError(
                    f"world service at {self.endpoint} did not answer {method!r} within "
                    f"{self.timeout_s:g} s"
                ) from None
        if not reply.get("ok"):
            raise SimulationError(f"world service: {reply.get('error')}: {reply.get('message')}")
        return reply["array"] if "array" in reply else reply.get("result")

    def close(self) -> None:
        with self._lock:
            self._sock.close()


for _method in sorted(REMOTE_METHODS):
    setattr(RemoteWorld, _method, _remote(_method))
