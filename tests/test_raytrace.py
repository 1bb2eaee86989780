"""The ray-traced backend (sims.raytrace) against independent physics: the image method's
geometry, Fresnel reflection from the ITU-R P.2040 material formula, the heights of the
3-D scene, and the horn's elevation pattern."""

from __future__ import annotations

import math

import numpy as np
import pytest

from acquisition.scenario import Scenario, load_scenario
from instruments.antennas import HornAntenna
from instruments.codebook import DftCodebook
from sims.channel import SPEED_OF_LIGHT_M_S, Paths, path_amplitudes, trace_paths, wavelength_m
from sims.raytrace import raytrace_available
from sims.world import World

FC = 28e9
AVAILABLE, WHY = raytrace_available()
needs_sionna = pytest.mark.skipif(not AVAILABLE, reason=f"sionna-rt not usable here: {WHY}")


def _tracer(scenario: Scenario, **kw):
    from sims.raytrace import RayTracer

    return RayTracer(scenario, carrier_hz=FC, **kw)


def _itu_eta(a: float, b: float, c: float, d: float, f_hz: float) -> complex:
    """ITU-R P.2040 complex relative permittivity: eps' = a f^b, sigma = c f^d (f in GHz)."""
    f_ghz = f_hz / 1e9
    eps0 = 8.8541878128e-12
    return a * f_ghz**b - 1j * (c * f_ghz**d) / (2 * math.pi * f_hz * eps0)


def _fresnel_te(eta: complex, cos_i: float) -> complex:
    """Reflection coefficient of a half space for the E field normal to the incidence plane."""
    root = np.sqrt(eta - (1.0 - cos_i**2))
    return complex((cos_i - root) / (cos_i + root))


# ---------------------------------------------------------------------------------------
# one flat wall: geometry of the image method, Fresnel of the ITU material
# ---------------------------------------------------------------------------------------


@needs_sionna
def test_flat_wall_specular_path_matches_image_method_and_fresnel() -> None:
    # A concrete wall along y = 0 (ITU concrete: eps' = 5.24, sigma = 0.0462 f^0.7822).
    wall = Scenario.model_validate(
        {
            "name": "flat-wall",
            "walls": [{"a": [-20.0, 0.0], "b": [20.0, 0.0], "material": "concrete"}],
        }
    )
    tx, rx = np.array([-1.0, 2.0]), np.array([1.5, 1.0])
    traced = _tracer(wall, max_depth=1, diffuse=False).trace(tx, rx)
    image = trace_paths(wall, tx, rx, carrier_hz=FC, max_reflection_order=1, include_diffuse=False)
    ref = image.of_kind("reflection")
    assert len(ref) == 1
    on_wall = [i for i, s in enumerate(traced.surfaces) if s == ("wall:0",)]
    assert len(on_wall) == 1
    p = traced.select(on_wall)
    assert p.kind[0] == "reflection" and p.order[0] == 1
    assert abs(p.delay_s[0] - ref.delay_s[0]) < 1e-12  # 1 ps
    assert abs(p.aod_deg[0] - ref.aod_deg[0]) < 0.1
    assert abs(p.aoa_deg[0] - ref.aoa_deg[0]) < 0.1
    assert abs(p.zod_deg[0]) < 0.1 and abs(p.zoa_deg[0]) < 0.1
    np.testing.assert_allclose(p.interactions[0], ref.interactions[0], atol=1e-4)
    assert p.interaction_z_m[0][0] == pytest.approx(wall.antenna_height_m, abs=1e-4)

    # Gain: lambda/(4 pi L) Gamma_TE(theta_i) sqrt(1 - S^2) (vertical polarisation on a vertical
    # wall is TE). Sionna models a 0.1 m slab; in concrete at 28 GHz the field decays by
    # exp(-51 Np/m x 0.2 m) = 4e-5 over the internal round trip, so the slab is a half space
    # to 1e-4. Tolerance 1e-3 of |a| (Sionna computes in float32).
    length = float(np.hypot(rx[0] - tx[0], rx[1] + tx[1]))  # unfolded, from the TX image
    cos_i = (tx[1] + rx[1]) / length
    gamma = _fresnel_te(_itu_eta(5.24, 0.0, 0.0462, 0.7822, FC), cos_i)
    s = wall.materials["concrete"].scattering
    expected = wavelength_m(FC) / (4 * math.pi * length) * gamma * math.sqrt(1 - s**2)
    assert abs(p.gain[0] - expected) < 1e-3 * abs(expected)
    # and LOS is Friis, with the image method's delay
    los = traced.of_kind("los")
    assert len(los) == 1
    assert abs(los.gain[0] - image.of_kind("los").gain[0]) < 1e-3 * abs(los.gain[0])
    assert abs(los.delay_s[0] - image.of_kind("los").delay_s[0]) < 1e-12


# ---------------------------------------------------------------------------------------
# the Tampere corridor: walls as the image method, floor and ceiling at their heights
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def corridor():
    if not AVAILABLE:
        pytest.skip(f"sionna-rt not usable here: {WHY}")
    sc = load_scenario("tampere_corridor")
    return sc, _tracer(sc, max_depth=1, diffuse=False)


@needs_sionna
@pytest.mark.parametrize("x_m", [3.0, 7.0, 15.2, 33.0, 47.5])
def test_corridor_first_order_wall_paths_are_the_image_methods(corridor, x_m: float) -> None:
    sc, tracer = corridor
    tx, rx = np.array([x_m, 1.3]), np.array([x_m, 0.7])  # the cart's horns, 0.6 m apart
    traced = tracer.trace(tx, rx)
    image = trace_paths(sc, tx, rx, carrier_hz=FC, max_reflection_order=1, include_diffuse=False)
    image_walls = {w[0]: d for w, d in zip(image.wall_index, image.delay_s, strict=True) if w}
    wall_paths = [
        i for i, s in enumerate(traced.surfaces) if len(s) == 1 and s[0].startswith("wall:")
    ]
    traced_walls = {traced.wall_index[i][0]: traced.delay_s[i] for i in wall_paths}
    assert set(image_walls) <= set(traced_walls)  # every image-method wall path is found
    for w, delay in image_walls.items():
        assert abs(traced_walls[w] - delay) < 1e-12
    # floor and ceiling: mirror images at -h and 2H - h, so L = sqrt(d^2 + (2 h)^2)
    d = float(np.linalg.norm(rx - tx))
    h, ceiling = sc.antenna_height_m, sc.ceiling_height_m
    for surface, rise_m, z in (("floor", 2 * h, 0.0), ("ceiling", 2 * (ceiling - h), ceiling)):
        sel = [i for i, s in enumerate(traced.surfaces) if s == (surface,)]
        assert len(sel) == 1, surface
        i = sel[0]
        assert traced.delay_s[i] == pytest.approx(
            math.hypot(d, rise_m) / SPEED_OF_LIGHT_M_S, abs=1e-12
        )
        assert traced.interaction_z_m[i][0] == pytest.approx(z, abs=1e-4)
        elevation = math.degrees(math.atan2(rise_m, d)) * (1 if surface == "ceiling" else -1)
        assert traced.zod_deg[i] == pytest.approx(elevation, abs=0.1)
        assert traced.zoa_deg[i] == pytest.approx(elevation, abs=0.1)


# ---------------------------------------------------------------------------------------
# a 2-D scenario file runs under both backends
# ---------------------------------------------------------------------------------------


FS_HZ = 122.88e6
# TX at the hall's PA facing -y, RX facing +y, two samples of delay apart: an integer delay,
# so the band-limited channel carries the LOS without interpolation loss
SEPARATION_M = 2 * SPEED_OF_LIGHT_M_S / FS_HZ  # 4.88 m
TX_XY, RX_XY = (5.667, 6.29), (5.667, 6.29 - SEPARATION_M)


def _matched_filter(channel: str) -> np.ndarray:
    """|<y, x delayed by k samples>| / |x|^2 for k = 0..15, through World.receive."""
    sc = load_scenario("empty_hall")  # a file without any 3-D field: the defaults apply
    w = World(sc, carrier_hz=FC, seed=2, channel=channel)
    horn = HornAntenna()
    w.add_node("tx", TX_XY, -90.0, antenna=horn)
    w.add_node("rx", RX_XY, 90.0, antenna=horn)
    assert w.paths("tx", "rx") is w.paths("tx", "rx")  # traced once per pose, then cached
    rng = np.random.default_rng(5)
    n = 20_000
    x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / math.sqrt(2)
    w.transmit("tx", 0.0, x, FS_HZ, FC)
    y = w.receive("rx", 0.0, n, FS_HZ, FC, noise=False)
    core = slice(100, n - 100)
    ref = x[core]
    return np.array(
        [abs(np.vdot(np.roll(x, k)[core], y[core])) / np.vdot(ref, ref).real for k in range(16)]
    )


@needs_sionna
def test_a_2d_scenario_file_runs_under_both_backends_with_the_same_los() -> None:
    # Horns face each other: LOS at 20 + 20 dBi (Friis). Its matched-filter amplitude is the
    # same in both backends to 0.05 dB (the other paths leak into it at 1/sqrt(N) of their
    # amplitude, N = 2e4 samples: below -60 dB of the LOS).
    friis = wavelength_m(FC) / (4 * math.pi * SEPARATION_M) * 10 ** (40.0 / 20)
    image, traced = _matched_filter("image"), _matched_filter("raytrace")
    assert 20 * math.log10(image[2] / friis) == pytest.approx(0.0, abs=0.05)
    assert 20 * math.log10(traced[2] / friis) == pytest.approx(0.0, abs=0.05)
    # The strongest echo after the LOS is the double bounce floor-plan wall 3 -> wall 1, with
    # both horns on boresight: unfolded length 6.29 + 7.66 + (7.66 - y_rx), at the same lag in
    # both backends (its level differs: the image method's 4 dB loss vs ITU concrete Fresnel).
    lag = round((6.29 + 7.66 + 7.66 - RX_XY[1]) / SPEED_OF_LIGHT_M_S * FS_HZ)
    assert int(np.argmax(image[4:])) + 4 == lag
    assert int(np.argmax(traced[4:])) + 4 == lag


# ---------------------------------------------------------------------------------------
# elevation patterns
# ---------------------------------------------------------------------------------------


def _one_path(zod_deg: float, zoa_deg: float) -> Paths:
    return Paths(
        kind=np.array(["reflection"]),
        order=np.array([1]),
        delay_s=np.array([1e-8]),
        aod_deg=np.array([0.0]),
        aoa_deg=np.array([180.0]),
        gain=np.array([1e-4 + 0j]),
        length_m=np.array([3.0]),
        interactions=(np.zeros((1, 2)),),
        wall_index=((),),
        scatterer=np.array([""]),
        zod_deg=np.array([zod_deg]),
        zoa_deg=np.array([zoa_deg]),
        surfaces=(("floor",),),
    )


@pytest.mark.parametrize("elevation_deg", [-20.0, -8.5, 0.0, 5.0, 12.0])
def test_a_path_at_elevation_gets_the_horns_elevation_gain(elevation_deg: float) -> None:
    horn = HornAntenna(gain_dbi=20.0, beamwidth_3db_deg=17.0)  # PE9851A-20 (V-D)
    w = path_amplitudes(
        _one_path(elevation_deg, elevation_deg),
        tx_field=horn.field,
        rx_field=horn.field,
        tx_heading_deg=0.0,
        rx_heading_deg=180.0,
    )
    # on boresight in azimuth: G = 20 - 12 (e / 17)^2 dBi at each end, -3 dB at +-8.5 deg
    g_db = max(20.0 - 12.0 * (elevation_deg / 17.0) ** 2, 20.0 - 30.0)
    expected = 1e-4 * 10 ** (2 * g_db / 20)
    assert abs(w[0]) == pytest.approx(expected, rel=1e-9)


def test_array_beam_in_elevation_depends_on_the_axis_direction_cosine() -> None:
    # A horizontal ULA sees only u = cos(e) cos(theta) in its array factor: a direction raised
    # by e at the array angle theta' with cos(e) cos(theta') = cos(theta) has the same factor.
    cb = DftCodebook()
    theta, e = 64.8, 25.0
    theta_raised = math.degrees(
        math.acos(math.cos(math.radians(theta)) / math.cos(math.radians(e)))
    )
    for b in range(cb.n_beams):
        flat = cb.pattern(b, theta) / cb._element(theta)
        raised = cb.pattern(b, theta_raised, e) / cb._element(theta_raised, e)
        assert abs(raised - flat) < 1e-12
    # and the element falls off as cos(alpha) with cos(alpha) = cos(e) sin(theta) (q = 1)
    ratio = (cb._element(90.0, 40.0) / cb._element(90.0)) ** 2
    assert ratio == pytest.approx(math.cos(math.radians(40.0)), rel=1e-12)


@needs_sionna
def test_a_traced_floor_bounce_gets_the_horns_elevation_gain(corridor) -> None:
    sc, tracer = corridor
    tx, rx = np.array([10.0, 1.0]), np.array([14.0, 1.0])  # 4 m apart along the corridor
    traced = tracer.trace(tx, rx)
    i = next(k for k, s in enumerate(traced.surfaces) if s == ("floor",))
    floor = traced.select([i])
    e = math.degrees(math.atan2(2 * sc.antenna_height_m, 4.0))  # 26.6 deg below horizontal
    horn = HornAntenna()
    w = path_amplitudes(
        floor, tx_field=horn.field, rx_field=horn.field, tx_heading_deg=0.0, rx_heading_deg=180.0
    )
    g_db = max(20.0 - 12.0 * (e / 17.0) ** 2, -10.0)
    assert abs(w[0]) == pytest.approx(abs(floor.gain[0]) * 10 ** (2 * g_db / 20), rel=1e-3)


def test_diffuse_aggregation_keeps_the_response_within_its_stated_bound() -> None:
    # Dense synthetic diffuse paths: 4000 paths in a 3 ns x 3 deg patch, random gains.
    from sims.raytrace import DIFFUSE_DELAY_BIN_S, aggregate_diffuse

    rng = np.random.default_rng(3)
    n = 4000
    delay = 20e-9 + rng.uniform(0, 3e-9, n)
    aod = 10.0 + rng.uniform(0, 3.0, n)
    gain = (rng.standard_normal(n) + 1j * rng.standard_normal(n)) * 1e-6
    paths = Paths(
        kind=np.full(n, "diffuse"),
        order=np.ones(n, dtype=int),
        delay_s=delay,
        aod_deg=aod,
        aoa_deg=aod,
        gain=gain,
        length_m=delay * SPEED_OF_LIGHT_M_S,
        interactions=tuple(np.zeros((1, 2)) for _ in range(n)),
        wall_index=((0,),) * n,
        scatterer=np.full(n, ""),
    )
    agg = aggregate_diffuse(paths, FC)
    assert len(agg) <= 30 * 3  # 0.1 ns x 1 deg cells: 30 delay x 3 azimuth cells
    assert np.all(np.diff(agg.delay_s) >= 0)

    def response(p: Paths, f_hz: np.ndarray) -> np.ndarray:
        return np.exp(-2j * np.pi * np.outer(f_hz, p.delay_s)) @ p.gain

    # exact at the carrier; across +-200 MHz each path's phase error is at most pi B dtau
    band = FC + np.linspace(-200e6, 200e6, 41)
    h, h_agg = response(paths, band), response(agg, band)
    assert abs(h_agg[20] - h[20]) < 1e-9 * np.sum(np.abs(gain))
    bound = np.pi * 400e6 * DIFFUSE_DELAY_BIN_S * np.sum(np.abs(gain))
    assert np.max(np.abs(h_agg - h)) < bound


def _check(tmp_path, channel: str, scenario: str | None = None) -> tuple[int, str, str]:
    import contextlib
    import io
    from pathlib import Path

    import yaml

    import run_campaign

    root = Path(__file__).resolve().parents[1]
    data = yaml.safe_load((root / "configs" / "corridor_dry_run.yaml").read_text())
    data["simulation"]["channel"] = channel
    if scenario is not None:
        data["scenario"] = scenario
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(data))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run_campaign.main(["check", str(cfg)])
    return code, " ".join(out.getvalue().split()), err.getvalue()


def test_check_says_which_channel_a_config_uses_and_whether_it_runs(tmp_path) -> None:
    code, out, _ = _check(tmp_path, "image")
    assert code == 0 and "image (2-D image method" in out
    code, out, _ = _check(tmp_path, "raytrace")
    assert code == 0
    assert ("raytrace: available" in out) == AVAILABLE
    assert ("NOT AVAILABLE" in out) == (not AVAILABLE)


def test_check_rejects_a_raytrace_scenario_material_without_an_itu_type(tmp_path) -> None:
    sc = load_scenario("tampere_corridor").model_dump(mode="json")
    sc["materials"]["tile"] = {"reflection_loss_db": 5.0, "scattering": 0.2}
    sc["walls"][0]["material"] = "tile"
    import yaml

    (tmp_path / "sc.yaml").write_text(yaml.safe_dump(sc))
    code, _, err = _check(tmp_path, "raytrace", scenario=str(tmp_path / "sc.yaml"))
    assert code == 2
    assert "'tile' has no itu_type" in err
    code, _, _ = _check(tmp_path, "image", scenario=str(tmp_path / "sc.yaml"))
    assert code == 0  # the image method does not need one
