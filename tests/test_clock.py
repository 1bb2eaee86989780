"""The lab clock (instruments.clock): a virtual clock makes waits take their time at once, the
real drivers still poll the simulators over their protocols and decide arrival, stall and
timeout as on the wall clock, and a dry run on it records the same captures as on the real
clock while reporting the lab time the campaign takes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from acquisition import session
from acquisition.config import load_config
from acquisition.plan import Capture, PointHorns, build_plan
from acquisition.plan_summary import PER_CAPTURE_OVERHEAD_S, estimate_wall_time_s
from instruments.clock import WALL_CLOCK, VirtualClock, clock_from_spec
from instruments.rotator import GS232Rotator, MoveTimeout, PTURotator
from sims.rotator_sim import GS232Simulator, PTUSimulator


def test_virtual_sleep_moves_the_clock_at_once_and_refuses_negative_lengths() -> None:
    clock = VirtualClock(5.0)
    clock.sleep(2.5)
    clock.sleep(0)
    assert clock.monotonic() == 7.5
    with pytest.raises(ValueError, match="zero or positive"):
        clock.sleep(-1.0)
    with pytest.raises(TypeError, match="number of seconds"):
        clock.sleep("1")  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="one process"):
        clock.spec()


def test_a_shared_clock_is_one_time_for_two_processes(tmp_path: Path) -> None:
    clock = VirtualClock(1.0, path=tmp_path / "clock")
    assert clock_from_spec(clock.spec()).monotonic() == 1.0
    other = (
        "import sys; from instruments.clock import clock_from_spec; "
        "c = clock_from_spec({'kind': 'virtual', 'path': sys.argv[1]}); c.sleep(4.25)"
    )
    subprocess.run([sys.executable, "-c", other, str(tmp_path / "clock")], check=True)
    assert clock.monotonic() == 5.25
    clock.close()
    clock.sleep(1.0)  # goes on in this process, no longer shared
    assert clock.monotonic() == 6.25
    assert clock_from_spec({"kind": "virtual", "path": str(tmp_path / "clock")}).monotonic() == 5.25
    assert clock_from_spec(WALL_CLOCK.spec()) is WALL_CLOCK
    with pytest.raises(ValueError, match="lab_clock"):
        clock_from_spec({"kind": "virtual"}, "lab_clock")


def test_a_slew_takes_its_modelled_time_on_the_virtual_clock_and_the_driver_polls_it() -> None:
    clock = VirtualClock()
    with GS232Simulator(slew_rate_deg_s=6.0, initial_azimuth_deg=0.0, clock=clock) as sim:
        with GS232Rotator(sim.port, limits_deg=(0.0, 360.0), clock=clock) as rot:
            rot.move_to(90.0, tolerance_deg=0.5, timeout_s=60.0)
            # 90 deg at 6 deg/s: 15 s, reached within one poll (0.2 s) of it; GS-232B rounds to
            # whole degrees, so "within 0.5 deg" is read up to 1/12 s early
            assert 15.0 - 0.5 / 6.0 - 1e-9 <= clock.monotonic() <= 15.0 + rot.poll_interval_s
            assert sim.azimuth_deg == pytest.approx(90.0, abs=0.5)
    polls = [c for c in sim.received if c == "C2" or c == "C"]
    assert len(polls) >= 15.0 / rot.poll_interval_s - 1  # the driver asked at every poll


def test_stall_and_timeout_are_decided_on_the_virtual_clock() -> None:
    clock = VirtualClock()
    with GS232Simulator(slew_rate_deg_s=6.0, clock=clock) as sim:
        with GS232Rotator(sim.port, limits_deg=(0.0, 360.0), clock=clock) as rot:
            sim.inject("stall")
            with pytest.raises(MoveTimeout) as stalled:
                rot.move_to(30.0, timeout_s=60.0)
            assert stalled.value.stalled
            assert clock.monotonic() < 60.0  # found by the stall test, not the deadline
            start = clock.monotonic()
            with pytest.raises(MoveTimeout) as late:
                rot.move_to(330.0, timeout_s=10.0)  # 300 deg at 6 deg/s: 50 s
            assert not late.value.stalled
            assert 10.0 <= clock.monotonic() - start <= 10.0 + rot.poll_interval_s


def test_a_ptu_still_resetting_at_power_up_is_waited_for_on_the_virtual_clock() -> None:
    clock = VirtualClock()
    with PTUSimulator(startup_s=0.5, clock=clock) as sim:
        with PTURotator(sim.port, limits_deg=(-90.0, 90.0), timeout_s=0.2, clock=clock) as rot:
            assert clock.monotonic() >= 0.5  # every unanswered command took its timeout
            rot.move_to(45.0)
            assert sim.azimuth_deg == pytest.approx(45.0, abs=rot.resolution_deg)


def _timed_config(small_config, tmp_path: Path, clock: str) -> Path:
    where = tmp_path / clock
    where.mkdir(exist_ok=True)
    path = small_config(where, name="clock")  # one name: the metadata records it
    data = yaml.safe_load(path.read_text())
    for role in ("rotator_tx", "rotator_rx"):
        data["instruments"][role]["slew_deg_s"] = 60.0  # short real-time waits for this test
    data["plan"]["relocation_s"] = 0.5
    data["simulation"]["clock"] = clock
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _captures(run: Path) -> list[dict]:
    lines = (run / "manifest.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r.get("type") == "capture"]


def _meta_without_datetime(run: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((run / "captures").glob("*.sigmf-meta")):
        meta = json.loads(p.read_text())
        for seg in meta["captures"]:
            seg.pop("core:datetime", None)
        out[p.stem] = meta
    return out


def test_dry_runs_on_the_real_and_the_virtual_clock_record_the_same_captures(
    small_config,
    data_bytes,
    tmp_path: Path,
) -> None:
    runs = {}
    for clock in ("virtual", "real"):
        config = _timed_config(small_config, tmp_path, clock)
        run_dir, outcome = session.start(config, tmp_path / f"run-{clock}", dry=True, live=False)
        assert outcome.interrupted is None and not outcome.skipped
        runs[clock] = run_dir.path
    assert data_bytes(runs["virtual"]) == data_bytes(runs["real"])
    assert _meta_without_datetime(runs["virtual"]) == _meta_without_datetime(runs["real"])

    # the lab time each run reports: the modelled waits (slews, settles, the cart moves), what
    # check's estimate counts besides the captures themselves
    plan = build_plan(load_config(_timed_config(small_config, tmp_path, "virtual")))
    captures = [s for s in plan.steps if isinstance(s, Capture)]
    modelled_s = estimate_wall_time_s(plan) - sum(
        c.n_samples / c.sample_rate_hz + PER_CAPTURE_OVERHEAD_S for c in captures
    )
    polls = sum(1 for s in plan.steps if isinstance(s, PointHorns))
    virtual, real = _captures(runs["virtual"]), _captures(runs["real"])
    assert virtual[-1]["elapsed_s"] == pytest.approx(sum(r["duration_s"] for r in virtual))
    # each pointing is seen arrived within a poll of the driver (0.2 s) and up to 1/12 s early
    assert modelled_s - polls * 0.1 <= virtual[-1]["elapsed_s"] <= modelled_s + polls * 0.2
    # the wall clock cannot run the rehearsal faster than the physics it waits for
    assert real[-1]["elapsed_s"] >= modelled_s - polls * 0.1
