"""Ground truth of the dry runs (sims.truth): physics of the channel, no processing parameter."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from acquisition.config import parse_config
from acquisition.dry_run import SimulatedLab, monostatic_link
from acquisition.scenario import Scenario, load_scenario
from instruments.antennas import HornAntenna, cart_antenna_positions
from instruments.validation import ConfigError
from sims.channel import Paths, trace_paths, wavelength_m
from sims.truth import BistaticLink, MonostaticLink, bistatic_features, in_sector, monostatic_truth
from tests.test_config import corridor, hall

CARRIER_HZ = 28e9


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


def _link(
    sector: tuple[float, float] = (-180.0, 180.0), link_db: float = 119.0, max_range_m: float = 30.0
) -> MonostaticLink:
    horn = HornAntenna(20.0, 17.0)
    return MonostaticLink(
        sector_deg=sector,
        max_range_m=max_range_m,
        beamwidth_deg=17.0,
        horn_gain_dbi=horn.gain_dbi,
        link_db=link_db,
        range_resolution_m=0.375,
    )


def _points(records: list[dict]) -> set[tuple[float, float]]:
    return {(round(t["x"], 6), round(t["y"], 6)) for t in records}


def _one_wall_one_scatterer() -> Scenario:
    return Scenario.model_validate(
        {
            "name": "one-wall",
            "walls": [{"a": [-10.0, 2.0], "b": [10.0, 2.0], "material": "drywall"}],
            "scatterers": [{"name": "box", "position": [3.0, -1.0], "rcs_dbsm": 0.0}],
        }
    )


def _truth_at(scenario: Scenario, centre, heading_deg: float, link: MonostaticLink) -> dict:
    tx, rx = cart_antenna_positions(centre, heading_deg, 0.6)
    paths = trace_paths(scenario, tx, rx, carrier_hz=CARRIER_HZ, max_reflection_order=2)
    return monostatic_truth(scenario, paths, tx, rx, heading_deg, link)


def test_one_wall_and_one_scatterer_give_exactly_their_interaction_points() -> None:
    """Cart at the origin facing +x, horns at (0, +-0.3): the wall y = 2 reflects specularly
    at (0, 2), the scatterer is its own interaction point; nothing else is a target, and the
    wall's diffuse returns are kept apart, on the wall."""
    scenario = _one_wall_one_scatterer()
    seen = _truth_at(scenario, (0.0, 0.0), 0.0, _link())
    assert _points(seen["targets"]) == {(0.0, 2.0), (3.0, -1.0)}
    kinds = {(t["kind"], t.get("wall"), t.get("scatterer")) for t in seen["targets"]}
    assert kinds == {("reflection", 0, None), ("scatterer", None, "box")}
    assert seen["diffuse"]
    assert all(d["wall"] == 0 and d["y"] == pytest.approx(2.0) for d in seen["diffuse"])
    # diffuse cells are one range resolution long: distinct cells along the wall
    cells = [d["cell"] for d in seen["diffuse"]]
    assert len(cells) == len(set(cells))
    assert all(
        d["cell"] * 0.375 <= d["x"] + 10.0 < (d["cell"] + 1) * 0.375 for d in seen["diffuse"]
    )
    wall_point = next(t for t in seen["targets"] if t["kind"] == "reflection")
    assert wall_point["cell"] == 26  # 10 m from the wall's a end, cells of 0.375 m


def test_scan_sector_and_range_bound_the_truth() -> None:
    scenario = _one_wall_one_scatterer()
    # the wall point is at +90 deg, the scatterer at -18.4 deg from the heading
    front = _truth_at(scenario, (0.0, 0.0), 0.0, _link(sector=(-50.0, 50.0)))
    assert _points(front["targets"]) == {(3.0, -1.0)}
    near = _truth_at(scenario, (0.0, 0.0), 0.0, _link(max_range_m=2.5))
    assert _points(near["targets"]) == {(0.0, 2.0)}  # the scatterer is 3.2 m away


def test_a_target_below_the_noise_after_processing_gain_is_not_truth() -> None:
    """SNR = |a|^2 + G_tx + G_rx + link: the scatterer's |a|^2 by the radar equation, with the
    link set 3 dB either side of what makes its SNR 0 dB."""
    scenario = _one_wall_one_scatterer()
    tx, rx = cart_antenna_positions((0.0, 0.0), 0.0, 0.6)
    lam = wavelength_m(CARRIER_HZ)
    r_tx = np.hypot(3.0 - tx[0], -1.0 - tx[1])
    r_rx = np.hypot(3.0 - rx[0], -1.0 - rx[1])
    gain_db = 10 * math.log10(1.0 * lam**2 / ((4 * math.pi) ** 3 * r_tx**2 * r_rx**2))
    zero_snr_link_db = -(gain_db + 2 * 20.0)
    above = _truth_at(
        scenario, (0.0, 0.0), 0.0, _link(sector=(-50, 50), link_db=zero_snr_link_db + 3)
    )
    below = _truth_at(
        scenario, (0.0, 0.0), 0.0, _link(sector=(-50, 50), link_db=zero_snr_link_db - 3)
    )
    assert [t["snr_db"] for t in above["targets"]] == [pytest.approx(3.0, abs=1e-6)]
    assert below["targets"] == []


def _paths(kinds, surfaces, points, z, zod, power_db) -> Paths:
    n = len(kinds)
    tx = np.array([0.0, 0.3])
    pts = [np.asarray(p, float).reshape(1, 2) for p in points]
    lengths = [2 * float(np.hypot(*(p[0] - tx))) for p in pts]
    return Paths(
        kind=np.array(kinds),
        order=np.ones(n, dtype=int),
        delay_s=np.array(lengths) / 3e8,
        aod_deg=np.zeros(n),
        aoa_deg=np.zeros(n),
        gain=10 ** (np.array(power_db, float) / 20) + 0j,
        length_m=np.array(lengths),
        interactions=tuple(pts),
        wall_index=tuple(() for _ in range(n)),
        scatterer=np.array([""] * n),
        zod_deg=np.array(zod, float),
        zoa_deg=np.array(zod, float),
        interaction_z_m=tuple(np.array([v]) for v in z),
        surfaces=tuple((s,) for s in surfaces),
    )


def test_elevation_beam_and_objects_on_a_traced_world() -> None:
    """3-D paths (the ray tracer's kind): the floor bounce under the cart is outside the horns'
    elevation beam; an object is one target at its strongest path, its power summed."""
    scenario = _one_wall_one_scatterer()
    paths = _paths(
        ["reflection", "reflection", "reflection", "diffuse", "diffuse"],
        ["floor", "floor", "object:cabinet", "object:cabinet", "object:cabinet"],
        [(0.0, 0.0), (9.0, 0.0), (4.0, 1.0), (4.2, 1.1), (4.1, 0.8)],
        [0.0, 0.0, 1.2, 1.3, 1.1],
        [-70.0, -8.0, 0.0, 1.0, -9.0],  # the last is outside +-8.5 deg
        [-60.0, -100.0, -100.0, -110.0, -90.0],
    )
    link = _link(link_db=80.0)
    seen = monostatic_truth(scenario, paths, (0.0, 0.3), (0.0, -0.3), 0.0, link)
    by = {t["surface"]: t for t in seen["targets"]}
    assert set(by) == {"floor", "object:cabinet"}
    assert (by["floor"]["x"], by["floor"]["y"]) == (9.0, 0.0)  # the far floor point, -8 deg
    cab = by["object:cabinet"]
    assert (cab["x"], cab["y"], cab["z_m"], cab["object"], cab["n_paths"]) == (
        4.0,
        1.0,
        1.2,
        "cabinet",
        2,
    )
    g = HornAntenna(20.0, 17.0).gain_dbi
    snr = [-100.0 + 2 * g(0.0) + 80.0, -110.0 + 2 * g(1.0) + 80.0]
    assert cab["snr_db"] == pytest.approx(10 * np.log10(np.sum(10 ** (np.array(snr) / 10))))


def _corridor_truth(x_m: float, sector_deg: tuple[float, float]) -> set[tuple[float, float]]:
    scenario = load_scenario("tampere_corridor")
    seen = _truth_at(scenario, (x_m, 1.0), 0.0, _link(sector=sector_deg))
    return {(round(t["x"], 2), round(t["y"], 2)) for t in seen["targets"]}


def test_full_circle_truth_holds_side_walls_and_the_wall_behind() -> None:
    """From x = 26 m the side walls' specular points are at +-90 deg and the west end wall's
    at 180 deg, 26 m away: all in a full-circle scan's truth, none in a -50..50 deg one."""
    full = _corridor_truth(26.0, (-180.0, 180.0))
    assert {(26.0, 0.0), (26.0, 2.0), (0.0, 1.0)} <= full
    front = _corridor_truth(26.0, (-50.0, 50.0))
    assert not {(26.0, 0.0), (26.0, 2.0), (0.0, 1.0)} & front
    assert (42.0, 0.45) in front  # locker D, 16 m ahead


def _full_circle_corridor() -> dict:
    data = corridor()
    data["plan"]["scan"] = {"start_deg": -180.0, "stop_deg": 170.0, "step_deg": 10.0}
    for role in ("rotator_tx", "rotator_rx"):
        data["instruments"][role]["limits_deg"] = [0.0, 360.0]
    return data


def test_full_circle_dry_run_truth_includes_the_seam(tmp_path: Path) -> None:
    """A -180..170 deg scan in 10 deg steps covers the circle: the dry run's truth must hold the
    west end wall straight behind the cart (bearing 180 deg, past the last scan direction)."""
    campaign = parse_config(_full_circle_corridor(), "corridor.yaml")
    with SimulatedLab(campaign, load_scenario(campaign.scenario)) as lab:
        lab.write_truth(tmp_path)
    first = json.loads((tmp_path / "targets.jsonl").read_text().splitlines()[0])
    assert first["location"] == 0
    points = {(round(t["x"], 2), round(t["y"], 2)) for t in first["targets"]}
    assert (0.0, 1.0) in points  # cart at x = 26 m: 26 m behind, inside max range 30 m


def test_truth_does_not_change_when_a_processing_parameter_changes(tmp_path: Path) -> None:
    data = _full_circle_corridor()
    changed = _full_circle_corridor()
    changed["processing"].update(
        {
            "ista_lambda": 0.5,
            "min_separation_m": 9.0,
            "min_separation_deg": 60.0,
            "max_targets": 1,
            "dynamic_range_db": -5.0,
            "min_range_m": 5.0,
            "measurement_selection": False,
            "d_th_m": 0.1,
            "gospa_c_m": 3.0,
        }
    )
    files = []
    for i, d in enumerate((data, changed)):
        campaign = parse_config(d, "corridor.yaml")
        with SimulatedLab(campaign, load_scenario(campaign.scenario)) as lab:
            lab.write_truth(tmp_path / str(i))
        files.append((tmp_path / str(i) / "targets.jsonl").read_bytes())
    assert files[0] == files[1]
    n = [len(json.loads(line)["targets"]) for line in files[0].decode().splitlines()]
    assert min(n) > 1  # more than "at most 1" target: no detector rule thins the truth


def test_monostatic_link_has_the_waveforms_processing_gain() -> None:
    """10 dB more symbols or TX power is 10 dB more SNR; the horns' beam is the config's."""
    base = parse_config(_full_circle_corridor(), "c.yaml")
    more = _full_circle_corridor()
    more["instruments"]["vst"]["tx_power_dbm"] = -10.0
    low = monostatic_link(parse_config(more, "c.yaml"))
    assert monostatic_link(base).link_db - low.link_db == pytest.approx(10.0)
    assert low.beamwidth_deg == base.horn_beamwidth_deg
    assert low.sector_deg == (-180.0, 180.0)


def test_bistatic_features_are_the_images_of_the_paths_found() -> None:
    """In a two-wall corner the BS-UE paths give the PA, one first-order VA per wall (the
    mirror of the PA in it) and second-order VAs (mirrored twice), each with its walls."""
    scenario = Scenario.model_validate(
        {
            "name": "corner",
            "walls": [
                {"name": "south", "a": [-1.0, 0.0], "b": [20.0, 0.0], "material": "concrete"},
                {"name": "west", "a": [0.0, -1.0], "b": [0.0, 20.0], "material": "concrete"},
            ],
        }
    )
    pa = (4.0, 3.0)
    obs = [
        (ue, trace_paths(scenario, pa, ue, carrier_hz=CARRIER_HZ, max_reflection_order=2))
        for ue in [(2.0, 6.0), (6.0, 5.0), (7.0, 2.0)]
    ]
    truth = bistatic_features(scenario, pa, obs, BistaticLink(gains_dbi=20.0, link_db=120.0))
    by = {f["id"]: f for f in truth["features"]}
    assert set(by) == {"pa", "va-south", "va-west"}
    assert (by["va-south"]["x"], by["va-south"]["y"]) == pytest.approx((4.0, -3.0))
    assert (by["va-west"]["x"], by["va-west"]["y"]) == pytest.approx((-4.0, 3.0))
    assert by["va-west"]["order"] == 1 and by["va-west"]["walls"] == ["west"]
    high = {f["id"]: f for f in truth["higher_order_features"]}
    assert set(high) <= {"va-south+west", "va-west+south"} and high
    for f in high.values():
        assert f["order"] == 2 and (f["x"], f["y"]) == pytest.approx((-4.0, -3.0))
    assert truth["reflection_order"] == 2
    # below the noise nothing but the PA remains
    none = bistatic_features(scenario, pa, obs, BistaticLink(gains_dbi=0.0, link_db=0.0))
    assert [f["id"] for f in none["features"]] == ["pa"]


def test_hall_dry_run_truth_keeps_the_papers_virtual_anchor(tmp_path: Path) -> None:
    campaign = parse_config(hall(), "hall.yaml")
    with SimulatedLab(campaign, load_scenario(campaign.scenario)) as lab:
        lab.write_truth(tmp_path)
    truth = json.loads((tmp_path / "features.json").read_text())
    by = {f["id"]: f for f in truth["features"]}
    # the paper states the VA of wall 1 (y = 7.660 m) at (5.667, 9.030) m [V-A]
    assert (by["va-wall-1"]["x"], by["va-wall-1"]["y"]) == pytest.approx((5.667, 9.030))
    assert all(f["order"] == 1 for f in truth["features"] if f["kind"] == "va")
    assert all(f["order"] >= 2 for f in truth["higher_order_features"])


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


def test_collinear_pieces_of_one_wall_are_one_virtual_anchor() -> None:
    """A wall split by a glass section mirrors the PA into one point: one VA, both pieces."""
    scenario = Scenario.model_validate(
        {
            "name": "split",
            "walls": [
                {"name": "s-0", "a": [-5.0, 0.0], "b": [4.0, 0.0], "material": "concrete"},
                {"name": "s-glass", "a": [4.0, 0.0], "b": [20.0, 0.0], "material": "glass"},
            ],
        }
    )
    pa = (4.0, 3.0)
    obs = [
        (ue, trace_paths(scenario, pa, ue, carrier_hz=CARRIER_HZ, max_reflection_order=1))
        for ue in [(0.0, 2.0), (12.0, 2.0)]  # one reflects on each piece
    ]
    truth = bistatic_features(scenario, pa, obs, BistaticLink(gains_dbi=20.0, link_db=120.0))
    vas = [f for f in truth["features"] if f["kind"] == "va"]
    assert len(vas) == 1
    assert (vas[0]["x"], vas[0]["y"]) == pytest.approx((4.0, -3.0))
    assert sorted(map(tuple, vas[0]["merged"])) == [("s-0",), ("s-glass",)]
