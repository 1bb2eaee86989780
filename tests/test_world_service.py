"""A world served over ZMQ: a transmitter in another process reaches a local receiver."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from builders import ROOT

from acquisition.scenario import Scenario
from sims.world import SimulationError, World
from sims.world_service import RemoteWorld, WorldServer

FS, FC = 122.88e6, 28e9


def make_world() -> World:
    w = World(Scenario(name="free"), carrier_hz=FC, seed=1)
    w.add_node("bs", (0.0, 0.0), 0.0)
    w.add_node("ue", (4.0, 3.0), 180.0)
    return w


def test_remote_calls_equal_local_calls() -> None:
    local, served = make_world(), make_world()
    x = np.exp(1j * np.linspace(0, 40, 5000))
    local.transmit("bs", 1e-3, x, FS, FC)
    with WorldServer(served) as server:
        remote = RemoteWorld(server.endpoint, timeout_s=5)
        remote.transmit("bs", 1e-3, x, FS, FC)
        remote.advance_to(0.5)
        assert remote.now_s() == 0.5
        y_remote = remote.receive("ue", 1e-3, 6000, FS, FC)
        remote.close()
    assert np.array_equal(y_remote, local.receive("ue", 1e-3, 6000, FS, FC))


def test_remote_errors_are_typed_and_unserved_methods_refused() -> None:
    with WorldServer(make_world()) as server:
        remote = RemoteWorld(server.endpoint, timeout_s=5)
        with pytest.raises(SimulationError, match="no phased array"):
            remote.set_beam("bs", 0.0, 2)
        with pytest.raises(SimulationError, match="not served"):
            remote._call("truth")
        remote.close()


def test_silent_service_times_out() -> None:
    remote = RemoteWorld("tcp://127.0.0.1:9", timeout_s=0.2)  # nothing listens there
    with pytest.raises(SimulationError, match="did not answer"):
        remote.now_s()
    remote.close()


def test_non_loopback_bind_refused() -> None:
    with pytest.raises(ValueError, match="loopback"):
        WorldServer(make_world(), "tcp://0.0.0.0:*")


def test_transmitter_in_another_process() -> None:
    world = make_world()
    with WorldServer(world) as server:
        code = textwrap.dedent(f"""
            import numpy as np
            from sims.world_service import RemoteWorld
            w = RemoteWorld({server.endpoint!r})
            w.transmit("bs", 0.0, np.ones(20000, complex), {FS}, {FC})
            w.close()
        """)
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)
        y = world.receive("ue", 0.0, 20000, FS, FC, noise=False)
    # 5 m of free space: |y|^2 = (lambda / 4 pi d)^2 for a unit-power CW
    lam = 299_792_458.0 / FC
    assert np.mean(np.abs(y[1000:19000]) ** 2) == pytest.approx(
        (lam / (4 * np.pi * 5)) ** 2, rel=1e-3
    )
