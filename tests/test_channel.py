"""The geometric channel against closed-form physics (image method, Friis, radar equation)."""

from __future__ import annotations

import numpy as np
import pytest

from acquisition.scenario import Scenario
from sims.channel import (
    SPEED_OF_LIGHT_M_S,
    Paths,
    frequency_response,
    received_power_dbm,
    thermal_noise_dbm,
    trace_paths,
    wrap_deg,
)

C = 299_792_458.0
F_C = 28e9
LAM = C / F_C
N_SC = 3168
SCS_HZ = 120e3
FREQS_HZ = F_C + (np.arange(N_SC) - N_SC // 2) * SCS_HZ  # 400 MHz NR grid around 28 GHz


def iso(theta_deg: np.ndarray) -> np.ndarray:
    return np.ones_like(theta_deg, dtype=complex)


def gaussian_beam(gain_dbi: float, beamwidth_deg: float):
    """Field of a Gaussian beam: power gain G exp(-4 ln2 (θ/θ3dB)^2)."""
    g = 10 ** (gain_dbi / 10)
    return lambda th: np.sqrt(g) * np.exp(-2 * np.log(2) * (np.asarray(th) / beamwidth_deg) ** 2)


# Room 0..W x 0..H; wall order: left (x=0), right (x=W), bottom (y=0), top (y=H).
W_M, H_M = 8.0, 5.0
LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3


def room(material: str = "concrete", extra_walls: list[dict] | None = None) -> Scenario:
    walls = [
        {"a": [0, 0], "b": [0, H_M], "material": material},
        {"a": [W_M, 0], "b": [W_M, H_M], "material": material},
        {"a": [0, 0], "b": [W_M, 0], "material": material},
        {"a": [0, H_M], "b": [W_M, H_M], "material": material},
    ]
    return Scenario.model_validate({"name": "room", "walls": walls + (extra_walls or [])})


def mirror_x(p, x0):
    return np.array([2 * x0 - p[0], p[1]])


def mirror_y(p, y0):
    return np.array([p[0], 2 * y0 - p[1]])


def azimuth_deg(v) -> float:
    return float(np.degrees(np.arctan2(v[1], v[0])))


TX = np.array([2.0, 1.5])
RX = np.array([6.2, 3.7])


def specular(scenario: Scenario, tx=TX, rx=RX, order: int = 2) -> Paths:
    return trace_paths(
        scenario, tx, rx, carrier_hz=F_C, max_reflection_order=order, include_diffuse=False
    )


def by_walls(paths: Paths) -> dict[tuple[int, ...], int]:
    return {w: i for i, w in enumerate(paths.wall_index) if paths.kind[i] == "reflection"}


# -- image method ------------------------------------------------------------------------


def test_first_order_delays_equal_image_distances_in_a_rectangular_room() -> None:
    paths = specular(room(), order=1)
    images = {
        LEFT: mirror_x(TX, 0.0),
        RIGHT: mirror_x(TX, W_M),
        BOTTOM: mirror_y(TX, 0.0),
        TOP: mirror_y(TX, H_M),
    }
    found = by_walls(paths)
    assert sorted(found) == [(LEFT,), (RIGHT,), (BOTTOM,), (TOP,)]  # 4 in a convex room
    gamma = 10 ** (-4.0 / 20) * np.sqrt(1 - 0.2**2)  # concrete, ER-reduced specular
    for wall, image in images.items():
        i = found[(wall,)]
        d = np.linalg.norm(image - RX)
        assert abs(paths.delay_s[i] - d / C) < 1e-12
        # λ/(4π L) · (−|Γ|√(1−S²)): reflection phase π, spreading over the unfolded length
        assert paths.gain[i] == pytest.approx(-gamma * LAM / (4 * np.pi * d), rel=1e-9)


def test_second_order_paths_have_double_image_delays() -> None:
    paths = specular(room(), order=2)
    found = by_walls(paths)
    second = [w for w in found if len(w) == 2]
    # Two parallel pairs give both orders; each right-angle corner gives exactly one order.
    assert len(second) == 2 * 2 + 4
    cases = {
        (LEFT, RIGHT): mirror_x(mirror_x(TX, 0.0), W_M),
        (RIGHT, LEFT): mirror_x(mirror_x(TX, W_M), 0.0),
        (BOTTOM, TOP): mirror_y(mirror_y(TX, 0.0), H_M),
        (TOP, BOTTOM): mirror_y(mirror_y(TX, H_M), 0.0),
    }
    for walls, image in cases.items():
        i = found[walls]
        assert abs(paths.delay_s[i] - np.linalg.norm(image - RX) / C) < 1e-12
    # a corner double bounce: its double image is the point reflection through the corner
    corner = [w for w in second if set(w) == {LEFT, BOTTOM}]
    assert len(corner) == 1
    i = found[corner[0]]
    assert abs(paths.delay_s[i] - np.linalg.norm(-TX - RX) / C) < 1e-12


def test_interaction_points_lie_on_their_walls_and_obey_the_reflection_law() -> None:
    sc = room()
    walls = sc.walls_array()
    paths = specular(sc, order=2)
    for i in np.flatnonzero(paths.kind == "reflection"):
        pts = paths.interactions[i]
        nodes = np.vstack([TX, pts, RX])
        for k, w in enumerate(paths.wall_index[i]):
            a, b = walls[w]
            t = np.dot(pts[k] - a, b - a) / np.dot(b - a, b - a)
            off = abs(np.cross(b - a, pts[k] - a)) / np.linalg.norm(b - a)
            assert 0.0 <= t <= 1.0 and off < 1e-9
            # angle of incidence = angle of reflection about the wall direction
            e = (b - a) / np.linalg.norm(b - a)
            u_in = (nodes[k + 1] - nodes[k]) / np.linalg.norm(nodes[k + 1] - nodes[k])
            u_out = (nodes[k + 2] - nodes[k + 1]) / np.linalg.norm(nodes[k + 2] - nodes[k + 1])
            assert np.dot(u_in, e) == pytest.approx(np.dot(u_out, e), abs=1e-12)
        length = np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()
        assert paths.length_m[i] == pytest.approx(length, abs=1e-12)


def test_reflection_off_the_end_of_a_short_wall_is_absent() -> None:
    tx, rx = np.array([2.0, 1.0]), np.array([6.0, 1.0])  # specular point would be at x = 4
    long = {"a": [3.5, 3.0], "b": [5.0, 3.0], "material": "metal"}
    for short in (
        {"a": [4.01, 3.0], "b": [5.0, 3.0], "material": "metal"},  # point 1 cm before a
        {"a": [3.0, 3.0], "b": [3.99, 3.0], "material": "metal"},  # point 1 cm beyond b
    ):
        sc_short = Scenario.model_validate({"name": "s", "walls": [short]})
        assert len(specular(sc_short, tx, rx).of_kind("reflection")) == 0
    sc_long = Scenario.model_validate({"name": "l", "walls": [long]})
    refl = specular(sc_long, tx, rx).of_kind("reflection")
    assert len(refl) == 1
    assert refl.interactions[0][0] == pytest.approx([4.0, 3.0], abs=1e-12)


def test_wall_between_tx_and_rx_blocks_los() -> None:
    tx, rx = np.array([2.0, 2.0]), np.array([6.0, 2.0])
    blocker = {"a": [4.0, 1.0], "b": [4.0, 3.0], "material": "drywall"}
    assert specular(room(), tx, rx).counts()["los"] == 1
    assert specular(room(extra_walls=[blocker]), tx, rx).counts()["los"] == 0


def test_wall_across_one_leg_blocks_only_that_reflection() -> None:
    tx, rx = np.array([2.0, 2.0]), np.array([6.0, 2.0])
    # crosses the leg TX -> (4, 0) of the floor bounce at (2.8, 1.2), nothing else of interest
    blocker = {"a": [2.5, 1.2], "b": [3.5, 1.2], "material": "drywall"}
    before = by_walls(specular(room(), tx, rx, order=1))
    after_paths = specular(room(extra_walls=[blocker]), tx, rx, order=1)
    after = by_walls(after_paths)
    assert (BOTTOM,) in before and (BOTTOM,) not in after
    assert {(LEFT,), (RIGHT,), (TOP,)} <= set(after)
    assert after_paths.counts()["los"] == 1


# -- angles --------------------------------------------------------------------------------


def test_los_and_reflection_angles_are_geometric() -> None:
    paths = specular(room(), order=1)
    los = paths.of_kind("los")
    assert abs(los.aod_deg[0] - azimuth_deg(RX - TX)) < 1e-9
    assert abs(los.aoa_deg[0] - azimuth_deg(TX - RX)) < 1e-9
    # floor reflection point from similar triangles
    p = np.array([TX[0] + (RX[0] - TX[0]) * TX[1] / (TX[1] + RX[1]), 0.0])
    i = by_walls(paths)[(BOTTOM,)]
    assert paths.interactions[i][0] == pytest.approx(p, abs=1e-12)
    assert abs(paths.aod_deg[i] - azimuth_deg(p - TX)) < 1e-9
    assert abs(paths.aoa_deg[i] - azimuth_deg(p - RX)) < 1e-9


def test_wrap_deg_range_is_half_open() -> None:
    assert wrap_deg(180.0) == 180.0
    assert wrap_deg(-180.0) == 180.0
    assert wrap_deg(-179.5) == -179.5
    assert wrap_deg(540.25) == pytest.approx(180.25 - 360.0)
    assert np.allclose(wrap_deg(np.array([370.0, -370.0])), [10.0, -10.0])


# -- power: Friis and the radar equation ---------------------------------------------------


def test_free_space_los_power_follows_friis() -> None:
    empty = Scenario.model_validate({"name": "free"})
    tx, rx = np.array([0.0, 0.0]), np.array([7.3, 2.1])
    paths = trace_paths(empty, tx, rx, carrier_hz=F_C)
    d = np.hypot(7.3, 2.1)
    friis_db = 20 * np.log10(LAM / (4 * np.pi * d))
    p = received_power_dbm(
        paths, tx_power_dbm=10.0, tx_field=iso, rx_field=iso, tx_heading_deg=0, rx_heading_deg=0
    )
    assert abs(p - (10.0 + friis_db)) < 0.01
    # 20 dBi horns pointed at each other add 40 dB
    horn = gaussian_beam(20.0, 17.0)
    los_deg = azimuth_deg(rx - tx)
    p_horns = received_power_dbm(
        paths,
        tx_power_dbm=10.0,
        tx_field=horn,
        rx_field=horn,
        tx_heading_deg=los_deg,
        rx_heading_deg=los_deg + 180.0,
    )
    assert abs(p_horns - (10.0 + friis_db + 40.0)) < 0.01
    # the phase slope across the band is the delay: -dφ/dω = d/c
    h = frequency_response(
        paths, FREQS_HZ, tx_field=iso, rx_field=iso, tx_heading_deg=0.0, rx_heading_deg=0.0
    )
    slope = np.polyfit(2 * np.pi * FREQS_HZ, np.unwrap(np.angle(h)), 1)[0]
    assert abs(-slope - d / C) < 1e-12
    assert np.allclose(np.abs(h), LAM / (4 * np.pi * d), rtol=1e-12)


@pytest.mark.parametrize("d_ant_m", [0.0, 0.6])
def test_point_scatterer_peaks_in_its_range_bin_with_radar_equation_power(d_ant_m: float) -> None:
    target = np.array([11.3, 1.7])
    rcs_dbsm = 7.0
    sc = Scenario.model_validate(
        {
            "name": "one target",
            "scatterers": [{"name": "t", "position": target.tolist(), "rcs_dbsm": rcs_dbsm}],
        }
    )
    tx = np.array([0.0, -d_ant_m / 2])
    rx = np.array([0.0, d_ant_m / 2])
    paths = trace_paths(sc, tx, rx, carrier_hz=F_C).of_kind("scatterer")
    assert len(paths) == 1
    r_tx, r_rx = np.linalg.norm(target - tx), np.linalg.norm(target - rx)
    tau = (r_tx + r_rx) / C
    assert abs(paths.delay_s[0] - tau) < 1e-15

    h = frequency_response(
        paths, FREQS_HZ, tx_field=iso, rx_field=iso, tx_heading_deg=0.0, rx_heading_deg=0.0
    )
    oversample = 8
    profile = np.fft.ifft(h, oversample * N_SC) * oversample  # delay profile, unit-gain peak
    k_peak = np.argmax(np.abs(profile))
    delay_bin_s = 1.0 / (N_SC * SCS_HZ)  # range bin c / (2B), B = N Δf
    assert round(k_peak / oversample) == round(tau / delay_bin_s)
    assert abs(k_peak / oversample - tau / delay_bin_s) <= 1.0 / oversample
    expected_db = 10 * np.log10(
        LAM**2 * 10 ** (rcs_dbsm / 10) / ((4 * np.pi) ** 3 * r_tx**2 * r_rx**2)
    )
    assert abs(20 * np.log10(np.abs(profile[k_peak])) - expected_db) < 0.1
    p = received_power_dbm(
        paths, tx_power_dbm=0.0, tx_field=iso, rx_field=iso, tx_heading_deg=0, rx_heading_deg=0
    )
    assert abs(p - expected_db) < 0.01


def test_scan_over_headings_peaks_at_the_target_direction() -> None:
    target = np.array([6.0, 3.5])
    sc = Scenario.model_validate(
        {"name": "t", "scatterers": [{"name": "t", "position": target.tolist(), "rcs_dbsm": 0.0}]}
    )
    tx, rx = np.array([0.0, -0.3]), np.array([0.0, 0.3])
    paths = trace_paths(sc, tx, rx, carrier_hz=F_C).of_kind("scatterer")
    horn = gaussian_beam(20.0, 17.0)
    headings = np.linspace(-50.0, 50.0, 101)
    h = frequency_response(
        paths,
        FREQS_HZ[:64],
        tx_field=horn,
        rx_field=horn,
        tx_heading_deg=headings,
        rx_heading_deg=headings,
    )
    assert h.shape == (101, 64)
    power = np.mean(np.abs(h) ** 2, axis=1)
    # the best heading is the one closest to the mean of the TX and RX look angles
    look = 0.5 * (azimuth_deg(target - tx) + azimuth_deg(target - rx))
    assert abs(headings[np.argmax(power)] - look) <= 0.5
    # a row of the vectorised scan is the single-heading response
    single = frequency_response(
        paths,
        FREQS_HZ[:64],
        tx_field=horn,
        rx_field=horn,
        tx_heading_deg=headings[7],
        rx_heading_deg=headings[7],
    )
    assert np.allclose(h[7], single, rtol=1e-12, atol=0)
    # local angles are aod − heading, counterclockwise: a pattern that only radiates to the
    # left of boresight sees the target when boresight is turned clockwise of it
    left_only = lambda th: np.where(np.asarray(th) > 0.0, 1.0, 0.0)  # noqa: E731
    aod = azimuth_deg(target - tx)
    kw = {"tx_field": left_only, "rx_field": iso, "rx_heading_deg": 0.0}
    assert np.abs(frequency_response(paths, FREQS_HZ[:1], tx_heading_deg=aod - 5.0, **kw)[0]) > 0
    assert np.abs(frequency_response(paths, FREQS_HZ[:1], tx_heading_deg=aod + 5.0, **kw)[0]) == 0


# -- diffuse scattering ----------------------------------------------------------------------


def test_diffuse_patch_power_is_lambertian_and_glass_does_not_scatter() -> None:
    sc = Scenario.model_validate(
        {
            "name": "two walls",
            "walls": [
                {"a": [0.0, 0.0], "b": [4.0, 0.0], "material": "drywall"},
                {"a": [0.0, 5.0], "b": [4.0, 5.0], "material": "glass"},
            ],
        }
    )
    tx, rx = np.array([1.0, 2.0]), np.array([3.0, 1.5])
    diff = trace_paths(sc, tx, rx, carrier_hz=F_C, diffuse_patch_m=0.5).of_kind("diffuse")
    assert len(diff) == 8  # the 4 m drywall in 0.5 m patches; none on glass (S = 0)
    assert all(w == (0,) for w in diff.wall_index)
    s, gamma = 0.2, 10 ** (-6.0 / 20)
    for i in range(len(diff)):
        c = diff.interactions[i][0]
        d1, d2 = np.linalg.norm(tx - c), np.linalg.norm(rx - c)
        cos_in, cos_out = tx[1] / d1, rx[1] / d2  # wall normal is +y
        sigma = 4 * s**2 * gamma**2 * (0.5 * 0.5) * cos_in * cos_out  # Lambertian RCS
        p_expected = LAM**2 * sigma / ((4 * np.pi) ** 3 * d1**2 * d2**2)
        assert abs(np.abs(diff.gain[i]) ** 2 / p_expected - 1) < 1e-9
        assert abs(diff.delay_s[i] - (d1 + d2) / C) < 1e-15


def test_no_diffuse_from_a_wall_between_tx_and_rx() -> None:
    sc = Scenario.model_validate(
        {"name": "w", "walls": [{"a": [-5.0, 0.0], "b": [5.0, 0.0], "material": "concrete"}]}
    )
    across = trace_paths(sc, [0.0, -1.0], [0.0, 1.0], carrier_hz=F_C)
    assert len(across) == 0  # blocked LOS, no reflection, no same-side diffuse


def test_same_seed_is_identical_and_seed_changes_phases_not_powers() -> None:
    sc = room("drywall")
    a = trace_paths(sc, TX, RX, carrier_hz=F_C, seed=3).of_kind("diffuse")
    b = trace_paths(sc, TX, RX, carrier_hz=F_C, seed=3).of_kind("diffuse")
    c = trace_paths(sc, TX, RX, carrier_hz=F_C, seed=4).of_kind("diffuse")
    assert len(a) > 20
    assert np.array_equal(a.gain, b.gain) and np.array_equal(a.delay_s, b.delay_s)
    assert np.allclose(np.abs(a.gain), np.abs(c.gain), rtol=1e-12, atol=0)
    assert np.array_equal(a.delay_s, c.delay_s)
    dphi = np.abs(wrap_deg(np.degrees(np.angle(a.gain) - np.angle(c.gain))))
    assert np.median(dphi) > 10.0


def test_to_records_carries_ground_truth() -> None:
    recs = specular(room(), order=1).to_records()
    assert {r["kind"] for r in recs} == {"los", "reflection"}
    floor = next(r for r in recs if r["walls"] == [BOTTOM])
    assert floor["interactions"][0][1] == 0.0
    assert floor["delay_s"] * SPEED_OF_LIGHT_M_S == pytest.approx(floor["length_m"], abs=1e-12)


# -- noise and bad input -----------------------------------------------------------------


def test_thermal_noise_is_ktb_plus_noise_figure() -> None:
    per_hz = thermal_noise_dbm(1.0, 0.0)
    assert abs(per_hz - 10 * np.log10(1.380649e-23 * 290.0 * 1e3)) < 1e-9
    assert abs(per_hz - (-173.98)) < 0.01  # the "−174 dBm/Hz" of link budgets
    assert abs(thermal_noise_dbm(400e6, 5.0) - (-82.95)) < 0.01
    assert abs(thermal_noise_dbm(1.0, 0.0, temperature_k=580.0) - per_hz - 3.0103) < 1e-3


def test_bad_input_gets_clear_errors() -> None:
    sc = room()
    with pytest.raises(ValueError, match="tx_xy_m"):
        trace_paths(sc, [1.0, 2.0, 3.0], RX, carrier_hz=F_C)
    with pytest.raises(ValueError, match="carrier_hz"):
        trace_paths(sc, TX, RX, carrier_hz=-1.0)
    with pytest.raises(ValueError, match="max_reflection_order"):
        trace_paths(sc, TX, RX, carrier_hz=F_C, max_reflection_order=9)
    with pytest.raises(TypeError, match="Scenario"):
        trace_paths({"walls": []}, TX, RX, carrier_hz=F_C)
    paths = specular(sc)
    with pytest.raises(ValueError, match="same length"):
        frequency_response(
            paths,
            FREQS_HZ,
            tx_field=iso,
            rx_field=iso,
            tx_heading_deg=np.zeros(3),
            rx_heading_deg=np.zeros(4),
        )
    with pytest.raises(ValueError, match="freqs_hz"):
        frequency_response(
            paths, [], tx_field=iso, rx_field=iso, tx_heading_deg=0.0, rx_heading_deg=0.0
        )
    with pytest.raises(ValueError, match="kind"):
        paths.of_kind("echo")
    with pytest.raises(ValueError, match="noise_figure_db"):
        thermal_noise_dbm(1e6, -3.0)
