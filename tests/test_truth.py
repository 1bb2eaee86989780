"""Ground truth of the monostatic dry runs (sims.truth) and the simulation knobs it depends on."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from acquisition.config import parse_config
from acquisition.dry_run import SimulatedLab
from instruments.antennas import cart_antenna_positions
from instruments.validation import ConfigError
from sims.scenario import load_scenario
from sims.truth import in_sector, monostatic_targets
from tests.test_config import corridor


@pytest.mark.parametrize(
    ("bearing", "lo", "hi", "inside"),
    [
        (0.0, -50.0, 50.0, True),
        (50.0, -50.0, 50.0, True),
        (60.0, -50.0, 50.0, False),
        (-60.0, -50.0, 50.0, False),
        (180.0, -180.0, 180.0, True),
        (-180.0, -180.0, 180.0, True),
        (175.0, -180.0, 170.0, False),
        (-175.0, -180.0, 170.0, True),
        (-170.0, 170.0, 190.0, True),  # a sector across the +-180 seam
        (160.0, 170.0, 190.0, False),
    ],
)
def test_in_sector_wraps_bearings(bearing: float, lo: float, hi: float, inside: bool) -> None:
    assert in_sector(bearing, lo, hi) is inside


def _corridor_truth(x_m: float, sector_deg: tuple[float, float]) -> set[tuple[float, float]]:
    tx, rx = cart_antenna_positions((x_m, 1.0), 0.0, 0.6)
    targets = monostatic_targets(
        load_scenario("tampere_corridor"),
        tx,
        rx,
        0.0,
        sector_deg=sector_deg,
        max_range_m=30.0,
        carrier_hz=28e9,
    )
    return {(round(t["x"], 2), round(t["y"], 2)) for t in targets if t["kind"] != "diffuse"}


def test_full_circle_truth_holds_side_walls_and_the_wall_behind() -> None:
    """From x = 26 m the side walls' specular points are at +-90 deg and the west end wall's
    at 180 deg, 26 m away: all in a full-circle scan's truth, none in a -50..50 deg one."""
    full = _corridor_truth(26.0, (-180.0, 180.0))
    assert {(26.0, 0.0), (26.0, 2.0), (0.0, 1.0)} <= full
    front = _corridor_truth(26.0, (-50.0, 50.0))
    assert not {(26.0, 0.0), (26.0, 2.0), (0.0, 1.0)} & front
    assert (42.0, 0.45) in front  # locker D, 16 m ahead


def test_full_circle_dry_run_truth_includes_the_seam(tmp_path: Path) -> None:
    """A -180..170 deg scan in 10 deg steps covers the circle: the dry run's truth must hold the
    west end wall straight behind the cart (bearing 180 deg, past the last scan direction)."""
    data = corridor()
    data["plan"]["scan"] = {"start_deg": -180.0, "stop_deg": 170.0, "step_deg": 10.0}
    for role in ("rotator_tx", "rotator_rx"):
        data["instruments"][role]["limits_deg"] = [0.0, 360.0]
    campaign = parse_config(data, "corridor.yaml")
    with SimulatedLab(campaign, load_scenario(campaign.scenario)) as lab:
        lab.write_truth(tmp_path)
    first = json.loads((tmp_path / "targets.jsonl").read_text().splitlines()[0])
    assert first["location"] == 0
    points = {(round(t["x"], 2), round(t["y"], 2)) for t in first["targets"]}
    assert (0.0, 1.0) in points  # cart at x = 26 m: 26 m behind, inside max range 30 m


def test_reflection_order_reaches_the_simulated_world() -> None:
    data = corridor()
    data["simulation"]["max_reflection_order"] = 4
    campaign = parse_config(data, "corridor.yaml")
    with SimulatedLab(campaign, load_scenario(campaign.scenario)) as lab:
        assert lab.world.trace_options["max_reflection_order"] == 4


def test_reflection_order_beyond_the_tracer_is_a_config_error() -> None:
    data = corridor()
    data["simulation"]["max_reflection_order"] = 6
    with pytest.raises(ConfigError) as err:
        parse_config(data, "corridor.yaml")
    assert "simulation.max_reflection_order" in str(err.value)
