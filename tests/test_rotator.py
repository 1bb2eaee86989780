"""Rotator drivers (GS-232B, FLIR PTU, rotctld) against their protocol simulators.

Every assertion about where the rotator went is made on the simulator's mechanics (what the
"hardware" did), not on what the driver believes. Expected values come from the geometry
(slew time = distance / rate, the cable-wrap choice worked out by hand) and the protocols'
own numbers (PTU positions = deg * 3600 / PR, GS-232B ``?>``, Hamlib ``RPRT -9``).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from instruments.base import (
    BadReply,
    CommandRejected,
    InstrumentDisconnected,
    InstrumentTimeout,
    SafetyLimitError,
)
from instruments.rotator import (
    GS232Rotator,
    MoveTimeout,
    PTURotator,
    Rotator,
    RotctldError,
    RotctldRotator,
    equivalent_azimuths_deg,
    nearest_equivalent_deg,
    open_rotator,
)
from instruments.serial_transport import SerialTransport
from sims.rotator_sim import (
    PORT_DIR_PREFIX,
    GS232Simulator,
    PTUSimulator,
    RotatorSimulator,
    RotctldSimulator,
    SimulatedRotor,
    remove_stale_port_dirs,
)

pytestmark = pytest.mark.timeout(30)

DRIVERS = ["gs232b", "ptu", "rotctld"]
FAST_DEG_S = 400.0
POLL_S = 0.01
LINK_TIMEOUT_S = 0.25

# a move command in each protocol, as the simulator receives it
MOVE_COMMAND = {
    "gs232b": re.compile(r"^[MW]\d{3}"),
    "ptu": re.compile(r"^PP-?\d+$", re.IGNORECASE),
    "rotctld": re.compile(r"^(P|\\set_pos) "),
}
# each protocol's refusal, as the instrument sends it
REJECTION_REPLY = {
    "gs232b": "?>",
    "ptu": "! Illegal command argument",
    "rotctld": "RPRT -9",
}
# resolution of the commanded target: GS-232B whole degrees, PTU one position, rotctld %f
QUANTUM_DEG = {"gs232b": 0.5, "ptu": 185.1428 / 3600 / 2, "rotctld": 1e-6}


def make_sim(
    driver: str,
    *,
    slew_rate_deg_s: float = FAST_DEG_S,
    initial_azimuth_deg: float = 0.0,
    wide: bool = False,
    **kw: object,
) -> RotatorSimulator:
    """A simulator; ``wide`` gives PTU and rotctld -180..540 deg of travel (GS-232B: 0..450)."""
    common = dict(slew_rate_deg_s=slew_rate_deg_s, initial_azimuth_deg=initial_azimuth_deg)
    if driver == "gs232b":
        return GS232Simulator(**common, **kw)
    if wide:
        kw.setdefault("soft_limits_deg", (-180.0, 540.0))
    if driver == "ptu":
        return PTUSimulator(**common, **kw)
    return RotctldSimulator(**common, **kw)


@pytest.fixture
def rig() -> Iterator[Callable[..., tuple[RotatorSimulator, Rotator]]]:
    """Factory: rig(driver, limits_deg=..., **sim_kw) -> (started simulator, open driver)."""
    opened: list[tuple[RotatorSimulator, Rotator | None]] = []

    def build(
        driver: str, *, limits_deg: tuple[float, float] | None = None, **sim_kw: object
    ) -> tuple[RotatorSimulator, Rotator]:
        sim = make_sim(driver, **sim_kw).start()
        opened.append((sim, None))
        rot = open_rotator(
            driver,
            sim.port,
            limits_deg=limits_deg,
            timeout_s=LINK_TIMEOUT_S,
            poll_interval_s=POLL_S,
        )
        opened[-1] = (sim, rot)
        return sim, rot

    yield build
    for sim, rot in opened:
        if rot is not None:
            rot.close()
        sim.stop()


def moves_received(sim: RotatorSimulator, driver: str) -> list[str]:
    return [c for c in sim.received if MOVE_COMMAND[driver].match(c)]


# =========================================================================== moving


def _wait_until_still(sim, timeout_s: float = 5.0) -> None:
    """Until the simulated rotor has finished its commanded move (or ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while sim.rotor.moving and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not sim.rotor.moving, "the simulated rotor never finished its move"


@pytest.mark.parametrize("driver", DRIVERS)
def test_move_lands_within_tolerance_on_the_rotator(rig, driver):
    sim, rot = rig(driver)
    rot.move_to(37.0, tolerance_deg=0.5)
    # move_to returns once the read-back is within tolerance (the rotor may finish the last
    # fraction of a degree after that, on a loaded machine)
    assert abs(sim.azimuth_deg - 37.0) <= 0.5
    _wait_until_still(sim)
    # and the rotor really is where the driver says (read-back, not a cache)
    assert abs(rot.azimuth_deg - sim.azimuth_deg) <= QUANTUM_DEG[driver] + 1e-9


@pytest.mark.parametrize("driver", DRIVERS)
def test_move_to_waits_for_the_slew(rig, driver):
    rate, distance, tol = 100.0, 30.0, 0.5
    _sim, rot = rig(driver, slew_rate_deg_s=rate)
    t0 = time.monotonic()
    rot.move_to(distance, tolerance_deg=tol)
    elapsed = time.monotonic() - t0
    # it cannot be within tolerance before the rotor has covered distance - tol at `rate`
    assert elapsed >= (distance - tol) / rate - 0.01
    assert elapsed <= distance / rate + 0.3  # polling and scheduling overhead


@pytest.mark.parametrize("driver", DRIVERS)
def test_move_without_wait_returns_while_turning(rig, driver):
    sim, rot = rig(driver, slew_rate_deg_s=50.0)
    t0 = time.monotonic()
    rot.move_to(40.0, wait=False)
    assert time.monotonic() - t0 < 0.4  # 40 deg at 50 deg/s takes 0.8 s
    assert sim.rotor.moving
    assert 0.0 <= sim.azimuth_deg < 40.0


@pytest.mark.parametrize("driver", DRIVERS)
def test_soft_limit_raises_before_anything_moves(rig, driver):
    sim, rot = rig(driver, limits_deg=(0.0, 90.0))
    with pytest.raises(SafetyLimitError, match=r"outside the soft limits \[0, 90\]"):
        rot.move_to(120.0)
    with pytest.raises(SafetyLimitError):
        rot.move_to(-45.0)  # 315 mod 360, also outside
    assert moves_received(sim, driver) == []
    assert sim.rotor.targets_deg == []
    assert sim.azimuth_deg == 0.0


@pytest.mark.parametrize("driver", DRIVERS)
def test_cable_wrap_goes_forward_through_north_when_the_range_allows(rig, driver):
    # 350 -> 10: forward 20 deg to 370, not 340 deg back to 10
    limits = (0.0, 450.0) if driver == "gs232b" else (-180.0, 540.0)
    sim, rot = rig(driver, limits_deg=limits, initial_azimuth_deg=350.0, wide=True)
    target = rot.move_to(10.0)
    assert abs(target - 370.0) <= QUANTUM_DEG[driver]
    assert len(sim.rotor.targets_deg) == 1
    assert abs(sim.rotor.targets_deg[0] - 370.0) <= QUANTUM_DEG[driver]
    assert abs(sim.azimuth_deg - 370.0) <= 0.5


@pytest.mark.parametrize("driver", DRIVERS)
def test_cable_wrap_turns_back_when_the_range_is_one_turn(rig, driver):
    sim, rot = rig(
        driver,
        limits_deg=(0.0, 360.0),
        initial_azimuth_deg=350.0,
        wide=True,
        slew_rate_deg_s=1500.0,  # a 340 deg move
    )
    rot.move_to(10.0)
    assert len(sim.rotor.targets_deg) == 1
    assert abs(sim.rotor.targets_deg[0] - 10.0) <= QUANTUM_DEG[driver]
    assert abs(sim.azimuth_deg - 10.0) <= 0.5


def _midway_to_90(rig, driver, after_s: float) -> tuple[RotatorSimulator, Rotator]:
    """A rig whose rotator has been turning towards 90 deg at 50 deg/s for ``after_s``."""
    sim, rot = rig(driver, slew_rate_deg_s=50.0)
    rot.move_to(90.0, wait=False)
    time.sleep(after_s)
    return sim, rot


@pytest.mark.parametrize("driver", DRIVERS)
def test_stop_halts_a_move_midway(rig, driver):
    sim, rot = _midway_to_90(rig, driver, 0.2)
    rot.stop()
    here = sim.azimuth_deg
    time.sleep(0.15)
    assert sim.azimuth_deg == here
    assert not sim.rotor.moving
    assert 2.0 < here < 30.0  # about 0.2 s at 50 deg/s, far short of 90


@pytest.mark.parametrize("driver", DRIVERS)
def test_close_stops_motion(rig, driver):
    sim, rot = _midway_to_90(rig, driver, 0.05)
    rot.close()
    assert rot.closed
    assert not sim.rotor.moving
    assert sim.azimuth_deg < 90.0


# =========================================================================== faults


@pytest.mark.parametrize("driver", DRIVERS)
def test_rejected_query_raises_with_the_instruments_reply(rig, driver):
    sim, rot = rig(driver)
    sim.inject("reject")
    with pytest.raises(CommandRejected) as err:
        _ = rot.azimuth_deg
    assert err.value.reply == REJECTION_REPLY[driver]
    if driver == "rotctld":
        assert isinstance(err.value, RotctldError) and err.value.code == -9
        assert "command rejected" in str(err.value)
    assert rot.azimuth_deg == pytest.approx(0.0, abs=1e-9)  # the next command works again


@pytest.mark.parametrize("driver", DRIVERS)
def test_rejected_move_raises_and_the_rotor_stays(rig, driver):
    sim, rot = rig(driver, limits_deg=(0.0, 150.0))  # one candidate: the move is sent first
    sim.inject("reject")
    with pytest.raises(CommandRejected) as err:
        rot.move_to(45.0)
    assert MOVE_COMMAND[driver].match(err.value.command)
    assert err.value.reply == REJECTION_REPLY[driver]
    assert sim.rotor.targets_deg == []
    assert sim.azimuth_deg == 0.0


@pytest.mark.parametrize("driver", DRIVERS)
def test_silence_raises_timeout_within_the_link_timeout(rig, driver):
    sim, rot = rig(driver)
    sim.inject("no_reply")
    t0 = time.monotonic()
    with pytest.raises(InstrumentTimeout) as err:
        _ = rot.azimuth_deg
    elapsed = time.monotonic() - t0
    assert LINK_TIMEOUT_S - 0.01 <= elapsed <= LINK_TIMEOUT_S + 0.2
    assert err.value.command is not None  # names the command that got no answer
    assert err.value.retryable
    assert rot.azimuth_deg == pytest.approx(0.0, abs=1e-9)  # recovers on the next command


@pytest.mark.parametrize("driver", DRIVERS)
def test_garbage_raises_bad_reply(rig, driver):
    sim, rot = rig(driver)
    sim.inject("garbage")
    with pytest.raises(BadReply, match="not valid ascii"):
        _ = rot.azimuth_deg


@pytest.mark.parametrize("driver", DRIVERS)
def test_stall_raises_timeout_carrying_the_last_position(rig, driver):
    sim, rot = rig(driver)
    sim.inject("stall")  # stops 3 deg short
    with pytest.raises(MoveTimeout) as err:
        rot.move_to(20.0, timeout_s=5.0)
    assert isinstance(err.value, InstrumentTimeout)
    assert err.value.stalled
    assert abs(sim.azimuth_deg - 17.0) <= 2 * QUANTUM_DEG[driver] + 1e-9
    assert abs(err.value.last_azimuth_deg - sim.azimuth_deg) <= QUANTUM_DEG[driver] + 1e-9
    assert f"{err.value.last_azimuth_deg:.3f}" in str(err.value)
    assert f"{err.value.last_azimuth_deg:.3f}" in err.value.reply


@pytest.mark.parametrize("driver", DRIVERS)
def test_slow_rotator_raises_timeout_not_stall(rig, driver):
    sim, rot = rig(driver, slew_rate_deg_s=60.0)
    with pytest.raises(MoveTimeout) as err:
        rot.move_to(120.0, timeout_s=0.3)  # needs 2 s
    assert not err.value.stalled
    assert 5.0 < err.value.last_azimuth_deg < 40.0
    assert not sim.rotor.moving  # stopped before raising


@pytest.mark.parametrize("driver", DRIVERS)
def test_disconnect_raises_disconnected_and_close_still_works(rig, driver):
    sim, rot = rig(driver)
    sim.inject("disconnect")
    with pytest.raises(InstrumentDisconnected):
        _ = rot.azimuth_deg
    rot.close()  # cannot stop a vanished rotator, but must not raise
    assert rot.closed
    with pytest.raises(InstrumentDisconnected, match="closed"):
        _ = rot.azimuth_deg


def test_unknown_fault_name_is_refused():
    sim = GS232Simulator()
    with pytest.raises(ValueError, match="no_reply"):
        sim.inject("smoke")
    with pytest.raises(ValueError, match="count"):
        sim.inject("stall", count=0)


# =========================================================================== PTU specifics


@pytest.mark.parametrize("resolution_arcsec", [185.1428, 46.2857])
def test_ptu_positions_follow_the_reported_resolution(rig, resolution_arcsec):
    sim, rot = rig("ptu", resolution_arcsec=resolution_arcsec)
    deg_per_position = resolution_arcsec / 3600.0
    assert rot.resolution_deg == pytest.approx(deg_per_position, rel=1e-12)
    target = rot.move_to(45.0)
    n = round(45.0 * 3600.0 / resolution_arcsec)  # 875 at 185.1428"/pos, 3500 at 46.2857"
    assert moves_received(sim, "ptu") == [f"PP{n}"]
    assert target == pytest.approx(n * deg_per_position, abs=1e-12)
    # move_to returns once within its tolerance: the rotor then finishes the commanded move
    assert sim.rotor.targets_deg[-1] == pytest.approx(n * deg_per_position, abs=1e-12)
    _wait_until_still(sim)
    assert sim.azimuth_deg == pytest.approx(n * deg_per_position, abs=1e-12)
    assert rot.azimuth_deg == pytest.approx(n * deg_per_position, abs=1e-12)


def test_ptu_limits_come_from_pn_px(rig):
    sim, rot = rig("ptu")  # default soft limits +-159 deg
    pn, px = sim.position_limits
    r = 185.1428 / 3600.0
    assert rot.limits_deg == pytest.approx((pn * r, px * r), abs=1e-12)
    assert px * r <= 159.0 < (px + 1) * r
    with pytest.raises(ValueError, match="exceed"):
        PTURotator(sim.port, limits_deg=(-180.0, 180.0), timeout_s=LINK_TIMEOUT_S)


def test_ptu_waits_for_the_power_up_reset():
    with PTUSimulator(startup_s=0.4) as sim:
        t0 = time.monotonic()
        with PTURotator(sim.port, timeout_s=0.1, startup_timeout_s=3.0) as rot:
            assert time.monotonic() - t0 >= 0.4 - 0.01
            assert rot.azimuth_deg == 0.0


def test_ptu_gives_up_when_the_unit_never_answers():
    with PTUSimulator(startup_s=30.0) as sim:
        t0 = time.monotonic()
        with pytest.raises(InstrumentTimeout, match="startup_timeout_s"):
            PTURotator(sim.port, timeout_s=0.1, startup_timeout_s=0.3)
        assert time.monotonic() - t0 < 1.5


def test_ptu_reset_on_open_calibrates_to_home():
    with PTUSimulator(initial_azimuth_deg=30.0, reset_duration_s=0.1) as sim:
        with PTURotator(sim.port, timeout_s=LINK_TIMEOUT_S, reset_on_open=True) as rot:
            assert "R" in sim.received
            assert sim.azimuth_deg == 0.0
            assert rot.azimuth_deg == 0.0


# =========================================================================== driver setup


def test_gs232_limits_must_fit_the_protocol_range():
    with GS232Simulator() as sim:
        with pytest.raises(ValueError, match=r"\[0, 450\]"):
            GS232Rotator(sim.port, limits_deg=(-180.0, 540.0))
        with pytest.raises(ValueError, match="min < max"):
            GS232Rotator(sim.port, limits_deg=(90.0, 10.0))
        with pytest.raises(TypeError, match="pair"):
            GS232Rotator(sim.port, limits_deg=90.0)


def test_rotctld_limits_must_fit_the_daemon_range():
    with RotctldSimulator(soft_limits_deg=(-180.0, 180.0)) as sim:
        with pytest.raises(ValueError, match=r"\[-180, 180\]"):
            RotctldRotator(sim.port, limits_deg=(0.0, 360.0))
        with RotctldRotator(sim.port) as rot:
            assert rot.limits_deg == (-180.0, 180.0)
            assert "rotctld" in rot.identify()


def test_open_rotator_names_the_choices():
    with pytest.raises(ValueError, match=r"'foo'.*gs232b, ptu, rotctld"):
        open_rotator("foo", "loop://")


@pytest.mark.parametrize("driver", DRIVERS)
def test_bad_move_arguments_are_refused(rig, driver):
    sim, rot = rig(driver)
    with pytest.raises(TypeError):
        rot.move_to("north")
    with pytest.raises(ValueError, match="finite"):
        rot.move_to(math.nan)
    with pytest.raises(ValueError, match="tolerance_deg"):
        rot.move_to(10.0, tolerance_deg=0.0)
    assert moves_received(sim, driver) == []


# =========================================================================== pure pieces


def test_equivalent_azimuths_are_the_turns_inside_the_limits():
    np.testing.assert_allclose(equivalent_azimuths_deg(10.0, (-180.0, 540.0)), [10.0, 370.0])
    np.testing.assert_allclose(equivalent_azimuths_deg(-170.0, (-180.0, 540.0)), [-170.0, 190.0])
    np.testing.assert_allclose(equivalent_azimuths_deg(360.0, (0.0, 360.0)), [0.0, 360.0])
    assert equivalent_azimuths_deg(120.0, (0.0, 90.0)).size == 0


def test_nearest_equivalent_minimises_the_turn():
    assert nearest_equivalent_deg(10.0, (-180.0, 540.0), 350.0) == pytest.approx(370.0)
    assert nearest_equivalent_deg(10.0, (0.0, 360.0), 350.0) == pytest.approx(10.0)
    assert nearest_equivalent_deg(190.0, (-180.0, 540.0), 0.0) == pytest.approx(-170.0)
    # half a turn either way: take the one nearer the middle of the range (180)
    assert nearest_equivalent_deg(270.0, (-180.0, 540.0), 90.0) == pytest.approx(270.0)


def test_rotor_mechanics_follow_the_slew_law():
    now = [100.0]
    rotor = SimulatedRotor(slew_rate_deg_s=6.0, initial_azimuth_deg=10.0, clock=lambda: now[0])
    seen = []
    rotor.on_change(seen.append)
    rotor.move_to(40.0)  # 30 deg at 6 deg/s: 5 s
    assert seen[-1].start_deg == 10.0 and seen[-1].target_deg == 40.0
    now[0] = 102.5
    assert rotor.azimuth_deg == pytest.approx(25.0, abs=1e-12)
    assert seen[-1].arrival_s == pytest.approx(105.0, abs=1e-12)
    now[0] = 103.0
    rotor.stop()  # at 28 deg
    now[0] = 110.0
    assert rotor.azimuth_deg == pytest.approx(28.0, abs=1e-12)
    # the history answers for past sample times, vectorised
    t = np.array([99.0, 100.0, 101.0, 102.5, 103.0, 107.0])
    np.testing.assert_allclose(
        rotor.azimuth_at(t), [10.0, 10.0, 16.0, 25.0, 28.0, 28.0], atol=1e-12
    )


def test_rotor_stops_at_its_hard_limit():
    now = [0.0]
    rotor = SimulatedRotor(slew_rate_deg_s=10.0, hard_limits_deg=(0.0, 90.0), clock=lambda: now[0])
    assert rotor.move_to(120.0) == 90.0
    now[0] = 60.0
    assert rotor.azimuth_deg == 90.0


def test_serial_transport_timeout_names_the_command_and_decodes_strictly():
    with SerialTransport("loop://", timeout_s=0.1) as link:
        assert link.query("AZ=123") == "AZ=123"  # loop-back echoes the command
        link.write("C2")
        link.read()
        with pytest.raises(InstrumentTimeout, match="'C2'"):
            link.read()
        link._serial.write(b"\xff\r")
        with pytest.raises(BadReply):
            link.read()
        link.write("a")
        link.write("b")
        assert link.read_lines(2) == ["a", "b"]
    with pytest.raises(InstrumentDisconnected, match="closed"):
        link.read()
    with pytest.raises(InstrumentDisconnected, match="cannot open"):
        SerialTransport("/dev/nonexistent-rotator-port")
    with pytest.raises(ValueError, match="timeout_s"):
        SerialTransport("loop://", timeout_s=0)


@pytest.mark.parametrize("driver", DRIVERS)
def test_every_link_error_names_the_role_not_the_port(driver):
    """The runner re-opens a lost instrument by the name in its error: a rotctld that hung
    up used to be reported as 'socket://127.0.0.1:...' and was never re-opened."""
    for fault, error in (("disconnect", InstrumentDisconnected), ("no_reply", InstrumentTimeout)):
        with make_sim(driver).start() as sim:
            port = sim.port
            rot = open_rotator(
                driver,
                sim.port,
                name="bs_rotator",
                timeout_s=LINK_TIMEOUT_S,
                poll_interval_s=POLL_S,
            )
            sim.inject(fault)
            with pytest.raises(error) as info:
                _ = rot.azimuth_deg
            assert info.value.instrument == "bs_rotator"
            assert sim.port in str(info.value)  # the address stays in the message
            rot.close()
        with pytest.raises(InstrumentDisconnected) as info:  # the port is gone now
            open_rotator(driver, port, name="bs_rotator", timeout_s=LINK_TIMEOUT_S)
        assert info.value.instrument == "bs_rotator"


# =========================================================================== GS-232B variants


@pytest.mark.parametrize("setting_reply", [True, False])
def test_gs232b_driver_accepts_a_cr_or_nothing_after_a_setting(setting_reply):
    """Controllers that answer settings with CR (the manual) and with nothing (what Hamlib's
    gs232b.c expects of W) both work; a refusal is still a refusal."""
    with GS232Simulator(slew_rate_deg_s=FAST_DEG_S, setting_reply=setting_reply) as sim:
        rot = open_rotator("gs232b", sim.port, timeout_s=LINK_TIMEOUT_S, poll_interval_s=POLL_S)
        try:
            t0 = time.monotonic()
            rot.move_to(30.0, timeout_s=10.0)
            assert sim.azimuth_deg == pytest.approx(30.0, abs=0.5)
            rot.stop()
            assert rot.azimuth_deg == pytest.approx(30.0, abs=0.5)  # no stale reply misread
            assert time.monotonic() - t0 < 10 * LINK_TIMEOUT_S
            sim.inject("reject")
            with pytest.raises(CommandRejected):
                rot.move_to(60.0)
        finally:
            rot.close()


def _raw_lines(port: str, data: bytes, wait_s: float = 0.3) -> bytes:
    import serial

    with serial.serial_for_url(port, timeout=0.05) as link:
        link.write(data)
        time.sleep(wait_s)
        return link.read(link.in_waiting or 1)


def test_gs232b_simulator_answers_the_commands_hamlib_sends():
    """X1..X4 (speed), U/D (elevation), L/R, W with Hamlib's doubled CR: accepted with a CR
    each, not '?>'; the speed level sets the slew rate (level n: n/4 of the full rate)."""
    with GS232Simulator(slew_rate_deg_s=40.0) as sim:
        assert _raw_lines(sim.port, b"X2\r") == b"\r" and sim.speed_level == 2
        assert sim.rotor.slew_rate_deg_s == pytest.approx(20.0)
        assert _raw_lines(sim.port, b"X4\r") == b"\r" and sim.rotor.slew_rate_deg_s == 40.0
        assert _raw_lines(sim.port, b"U\r") == b"\r" and sim.elevation_deg == 180.0
        assert _raw_lines(sim.port, b"D\r") == b"\r" and sim.elevation_deg == 0.0
        assert _raw_lines(sim.port, b"W010 045\r\r") == b"\r"  # the bare CR is ignored
        assert sim.elevation_deg == 45.0
        assert _raw_lines(sim.port, b"X9\r") == b"?>\r\n"
        assert "" not in sim.received


@pytest.mark.skipif(shutil.which("rotctl") is None, reason="Hamlib's rotctl is not installed")
@pytest.mark.parametrize("setting_reply", [True, False])
def test_hamlib_rotctl_drives_the_gs232b_simulator(setting_reply):
    """Hamlib's own client (model 603, GS-232B) against the simulator: set and read the
    position, move (X speed then U), stop."""

    def rotctl(*args: str) -> str:
        done = subprocess.run(
            ["rotctl", "-m", "603", "-r", sim.port, "-s", "9600", *args],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert done.returncode == 0, done.stderr
        return done.stdout

    with GS232Simulator(slew_rate_deg_s=400.0, setting_reply=setting_reply) as sim:
        rotctl("P", "90", "0")
        time.sleep(0.5)
        assert sim.azimuth_deg == pytest.approx(90.0)
        az, el = (float(v) for v in rotctl("p").split())
        assert (az, el) == (90.0, 0.0)
        rotctl("M", "2", "50")  # ROT_MOVE_UP at 50 %: Hamlib sends X2, then U
        assert sim.speed_level == 2 and sim.elevation_deg == 180.0
        rotctl("S")
        assert sim.received[:2] == ["W090 000", "C2"]
        assert sim.received[-3:] == ["X2", "U", "S"]


def test_port_folders_of_killed_simulators_are_swept_and_live_ones_kept(tmp_path):
    """A pty simulator's port folder names its owner pid; a new link removes the folders whose
    owner is gone (killed before it could clean up), never a live process's or an old name."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # its pid no longer runs
    stale = tmp_path / f"{PORT_DIR_PREFIX}{gone.pid}-abc123"
    live = tmp_path / f"{PORT_DIR_PREFIX}{os.getpid()}-def456"
    old_style = tmp_path / f"{PORT_DIR_PREFIX}q1w2e3r4"
    for d in (stale, live, old_style):
        d.mkdir()
        (d / "ttySIM").symlink_to("/dev/null")
    assert remove_stale_port_dirs(str(tmp_path)) == [stale.name]
    assert not stale.exists() and live.exists() and old_style.exists()

    sim = GS232Simulator().start()
    try:
        folder = os.path.dirname(sim.port)
        assert os.path.basename(folder).startswith(f"{PORT_DIR_PREFIX}{os.getpid()}-")
    finally:
        sim.stop()
    assert not os.path.exists(folder)  # a simulator that stops removes its own
