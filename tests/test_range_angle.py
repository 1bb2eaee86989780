"""Range-angle charts and target detection (mmwave-mobile-sensing-and-mapping, sec. III, VI-A).

World captures: a wall-free scenario, the monostatic cart (two 20 dBi / 17 deg horns 0.6 m
apart, both turned to each scan direction), 21 directions -50..50 deg in 5 deg steps, the NR
uplink radar waveform with N = 3168 subcarriers (the paper's 0.39 m resolution) but M = 4
symbols instead of 28, transmitted periodically at 0 dBm and received through
``World.receive`` with kTBF noise, demodulated with ``ofdm_demodulate``. The charts use the
paper's cell sizes (0.077 m, 391 cells to 30 m) but only to 12 m (157 cells) and 1 deg angle
cells (101), to keep the sparse solver quick.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from acquisition.nr import UplinkRadarWaveform, ofdm_demodulate
from acquisition.scenario import Scenario
from instruments.antennas import HornAntenna
from processing.detection import (
    DETECTIONS_CSV_COLUMNS,
    detect_targets,
    detections_to_rows,
    noise_lambda,
)
from processing.range_angle import (
    SPEED_OF_LIGHT_M_S,
    RangeAngleGrid,
    RangeAngleModel,
    cells_to_xy,
    coherent_integration,
    delay_from_range,
    estimate_noise_variance,
    explicit_dictionary,
    fista_chart,
    ista_chart,
    ls_chart,
    ls_noise_std,
    objective,
    objective_eq14,
    pattern_matrix,
    range_from_delay,
    soft_threshold,
    stack_observations,
)
from sims.channel import BOLTZMANN_J_K, wavelength_m
from sims.world import NOISE_TEMPERATURE_K, World, cart_antenna_positions

CARRIER_HZ = 28e9
D_ANT_M = 0.6
SCS_HZ = 120e3
SCAN_DEG = np.arange(-50.0, 50.1, 5.0)
CART_XY_M = (1.0, 2.0)
CART_HEADING_DEG = 30.0
# the scatterer, placed off the grid: 6.3 m from the cart centre at 17.3 deg off the heading
TARGET_RANGE_M = 6.3
TARGET_ANGLE_DEG = 17.3
TARGET_RCS_DBSM = 10.0
TEST_GRID = RangeAngleGrid(max_range_m=12.0, n_range=157, n_angle=101, sector_deg=(-50.0, 50.0))


def target_xy_m() -> np.ndarray:
    x, y = cells_to_xy(TARGET_RANGE_M, TARGET_ANGLE_DEG, CART_XY_M, CART_HEADING_DEG)
    return np.array([float(x), float(y)])


def isolation_wall() -> dict:
    """A 0.2 m screen between the horns, along the heading: it blocks the TX-RX coupling."""
    h = np.deg2rad(CART_HEADING_DEG)
    a = np.asarray(CART_XY_M) - 0.1 * np.array([np.cos(h), np.sin(h)])
    b = np.asarray(CART_XY_M) + 0.1 * np.array([np.cos(h), np.sin(h)])
    return {"a": a.tolist(), "b": b.tolist(), "material": "metal"}


def world_capture(
    scatterers: list[dict], walls: list[dict] | None = None
) -> tuple[UplinkRadarWaveform, np.ndarray, World]:
    """Y (D, M, N) of one scan of the cart through the simulated world."""
    wf = UplinkRadarWaveform(n_active=3168, fft_size=4096, n_symbols=4, seed=7)
    scenario = Scenario(name="scan", walls=walls or [], scatterers=scatterers)
    world = World(scenario, seed=2)
    tx_xy, rx_xy = cart_antenna_positions(CART_XY_M, CART_HEADING_DEG, D_ANT_M)
    world.add_node("tx", tx_xy, CART_HEADING_DEG, antenna=HornAntenna(20, 17))
    world.add_node("rx", rx_xy, CART_HEADING_DEG, antenna=HornAntenna(20, 17))
    fs = wf.sample_rate_hz
    world.transmit("tx", 0.0, wf.time_samples(), fs, CARRIER_HZ, periodic=True)
    period_s = wf.n_samples / fs
    y = np.empty((SCAN_DEG.size, wf.n_symbols, wf.n_active), dtype=complex)
    for i, phi in enumerate(SCAN_DEG):
        world.set_pose("tx", heading_deg=CART_HEADING_DEG + phi)
        world.set_pose("rx", heading_deg=CART_HEADING_DEG + phi)
        samples = world.receive("rx", (i + 1) * period_s, wf.n_samples, fs, CARRIER_HZ)
        y[i] = ofdm_demodulate(samples, wf.numerology, wf.n_symbols, wf.n_active)
    return wf, y, world


class Processed:
    """LS chart, ISTA chart and the noise floor of one capture."""

    def __init__(self, scatterers: list[dict], walls: list[dict] | None = None) -> None:
        self.wf, self.y, self.world = world_capture(scatterers, walls)
        self.model = RangeAngleModel.build(TEST_GRID, self.wf.subcarrier_offsets_hz, SCAN_DEG)
        self.z = coherent_integration(self.y, self.wf.symbols_freq)
        self.ls = ls_chart(self.z, self.model)
        self.noise_variance = estimate_noise_variance(self.y, self.wf.symbols_freq)
        self.noise_std = ls_noise_std(self.model, self.noise_variance, self.wf.symbols_freq)
        self.ista = ista_chart(self.z, self.model, tol=1e-3, max_iter=150)

    def detections(self, chart: np.ndarray, *, floor: bool = True) -> list:
        return detect_targets(
            chart,
            TEST_GRID,
            d_ant_m=D_ANT_M,
            ue_xy_m=CART_XY_M,
            ue_heading_deg=CART_HEADING_DEG,
            reference_chart=self.ls,
            noise_std=self.noise_std if floor else None,
            rss_offset_db=20 * math.log10(self.model.boresight_gain),
        )


@pytest.fixture(scope="module")
def one_scatterer() -> Processed:
    xy = target_xy_m()
    return Processed([{"name": "s", "position": [xy[0], xy[1]], "rcs_dbsm": TARGET_RCS_DBSM}])


@pytest.fixture(scope="module")
def empty_scene() -> Processed:
    """No targets; the horns still couple directly (0.6 m apart, through their side lobes)."""
    return Processed([])


@pytest.fixture(scope="module")
def isolated_empty_scene() -> Processed:
    """No targets and the direct coupling screened off: thermal noise only."""
    return Processed([], [isolation_wall()])


def true_cell() -> tuple[int, int]:
    tx_xy, rx_xy = cart_antenna_positions(CART_XY_M, CART_HEADING_DEG, D_ANT_M)
    xy = target_xy_m()
    tau_s = (np.linalg.norm(xy - tx_xy) + np.linalg.norm(xy - rx_xy)) / SPEED_OF_LIGHT_M_S
    return int(TEST_GRID.delay_index(tau_s)), int(TEST_GRID.angle_index(TARGET_ANGLE_DEG))


def peak_cell(chart: np.ndarray) -> tuple[int, int]:
    p, q = np.unravel_index(np.argmax(np.abs(chart)), chart.shape)
    return int(p), int(q)


# ------------------------------------------------------------------ geometry: eq. (4), (15)


def test_eq4_range_delay_round_trip_and_cart_geometry() -> None:
    rng = np.random.default_rng(1)
    ranges_m = rng.uniform(0.2, 30.0, 200)
    angles_deg = rng.uniform(-180.0, 180.0, 200)
    tau_s = delay_from_range(ranges_m, angles_deg, D_ANT_M)
    # the delay is the two legs from the cart's actual horn positions (sims.world layout)
    heading = 0.0
    tx_xy, rx_xy = cart_antenna_positions((0.0, 0.0), heading, D_ANT_M)
    points = (
        ranges_m[:, None] * np.c_[np.cos(np.deg2rad(angles_deg)), np.sin(np.deg2rad(angles_deg))]
    )
    legs_m = np.linalg.norm(points - tx_xy, axis=1) + np.linalg.norm(points - rx_xy, axis=1)
    np.testing.assert_allclose(tau_s, legs_m / SPEED_OF_LIGHT_M_S, rtol=0, atol=1e-17)
    # eq. (4) (the ellipse) inverts it: range -> delay -> range
    np.testing.assert_allclose(range_from_delay(tau_s, angles_deg, D_ANT_M), ranges_m, atol=1e-9)
    # straight ahead the legs are equal: rho = sqrt((c tau)^2 - d^2) / 2, e.g. 5 m
    tau_ahead = 2 * math.hypot(5.0, D_ANT_M / 2) / SPEED_OF_LIGHT_M_S
    assert float(range_from_delay(tau_ahead, 0.0, D_ANT_M)) == pytest.approx(5.0, abs=1e-12)
    # along the baseline (90 deg, towards the TX) the path is 2 rho exactly
    assert float(range_from_delay(2 * 5.0 / SPEED_OF_LIGHT_M_S, 90.0, D_ANT_M)) == pytest.approx(
        5.0, abs=1e-12
    )
    # co-located horns: rho = c tau / 2; shorter than the direct TX-RX path: no range
    assert float(range_from_delay(40e-9, 33.0, 0.0)) == pytest.approx(
        SPEED_OF_LIGHT_M_S * 40e-9 / 2, rel=1e-15
    )
    assert np.isnan(range_from_delay(0.5 * D_ANT_M / SPEED_OF_LIGHT_M_S, 0.0, D_ANT_M))


def test_eq15_cells_to_xy_hand_computed() -> None:
    # UE at (2, 3) facing 30 deg; a cell 5 m away at +60 deg is due north (global 90 deg)
    x, y = cells_to_xy(5.0, 60.0, (2.0, 3.0), 30.0)
    assert (float(x), float(y)) == pytest.approx((2.0, 8.0), abs=1e-12)
    # ... and one 2 m away at -120 deg is due south
    x, y = cells_to_xy(2.0, -120.0, (2.0, 3.0), 30.0)
    assert (float(x), float(y)) == pytest.approx((2.0, 1.0), abs=1e-12)
    # 3-4-5 triangle: global angle atan2(4, 3) = 53.13 deg from a UE facing 10 deg
    x, y = cells_to_xy(5.0, math.degrees(math.atan2(4, 3)) - 10.0, (-1.0, 1.0), 10.0)
    assert (float(x), float(y)) == pytest.approx((2.0, 5.0), abs=1e-12)


def test_grid_matches_the_paper_cells() -> None:
    grid = RangeAngleGrid()  # 30 m, 391 x 221, -50..50 deg
    assert grid.range_step_m == pytest.approx(30.0 / 390, rel=1e-15)
    np.testing.assert_allclose(SPEED_OF_LIGHT_M_S * grid.delays_s / 2, grid.ranges_m, atol=1e-12)
    assert grid.delays_s[-1] == pytest.approx(2 * 30.0 / SPEED_OF_LIGHT_M_S, rel=1e-15)
    assert grid.angles_deg[[0, 110, 220]] == pytest.approx([-50.0, 0.0, 50.0], abs=1e-12)
    # rows below the direct-path delay d_ant / c have no physical range
    rho = grid.cell_ranges_m(D_ANT_M)
    assert np.all(np.isnan(rho[grid.ranges_m < D_ANT_M / 2]))
    assert np.all(np.isfinite(rho[grid.ranges_m > D_ANT_M / 2]))


# ------------------------------------------------------------------ the LS chart, eq. (34)


def small_model(n: int, c_r: int, c_phi: int, scan_deg: np.ndarray, delay_step_s: float):
    f_hz = (np.arange(n) - n // 2) * SCS_HZ
    max_range_m = SPEED_OF_LIGHT_M_S * delay_step_s * (c_r - 1) / 2
    grid = RangeAngleGrid(max_range_m, c_r, c_phi, (float(scan_deg[0]), float(scan_deg[-1])))
    return RangeAngleModel.build(grid, f_hz, scan_deg)


def test_matched_range_compression_is_exactly_the_windowed_matrix_product() -> None:
    # paper size in range (N = 3168, 391 cells to 30 m: not on the DFT grid): the chirp-z
    # evaluation must equal (sum w)^-1 C^H diag(w) Z with C[n, p] = exp(-j 2 pi f_n tau_p).
    # G = I isolates the range step (the matched pattern correlation is then the identity).
    wf = UplinkRadarWaveform()
    grid = RangeAngleGrid(30.0, 391, 3, (-5.0, 5.0))
    f_hz = np.asarray(wf.subcarrier_offsets_hz)
    steering = np.exp(-2j * np.pi * f_hz[:, None] * grid.delays_s[None, :])
    model = RangeAngleModel(grid, f_hz, grid.angles_deg, steering, np.eye(3, dtype=complex), 1.0)
    rng = np.random.default_rng(3)
    z = rng.standard_normal((3168, 3)) + 1j * rng.standard_normal((3168, 3))
    w = np.hamming(3168)
    expected = (steering.conj().T @ (w[:, None] * z)) / w.sum()
    got = ls_chart(z, model, window="hamming")
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10 * np.abs(expected).max())


def test_matched_range_compression_equals_the_inverse_on_the_dft_grid() -> None:
    # delays on the DFT grid tau_p = p / (N Δf): C^H C = N I, so (C^H C)^-1 C^H = C^H / N
    n = 128
    model = small_model(n, 40, 5, np.arange(-10.0, 10.1, 5.0), 1.0 / (n * SCS_HZ))
    np.testing.assert_allclose(model.gram_range, n * np.eye(40), atol=1e-9)
    rng = np.random.default_rng(4)
    z = rng.standard_normal((n, 5)) + 1j * rng.standard_normal((n, 5))
    kw = {"window": None, "pattern_correlation": "inverse"}
    matched = ls_chart(z, model, range_compression="matched", **kw)
    inverse = ls_chart(z, model, range_compression="inverse", **kw)
    np.testing.assert_allclose(matched, inverse, rtol=0, atol=1e-10 * np.abs(inverse).max())


def test_matched_ls_chart_peaks_at_the_target_near_the_sector_edge() -> None:
    # a normalised correlation peaks at the target's own cell (Cauchy-Schwarz), even where
    # fewer scan directions see it; the chart is calibrated (reads back b) inside the sector
    wf = UplinkRadarWaveform(n_active=256, fft_size=512)
    grid = RangeAngleGrid(12.0, 20, 221)
    model = RangeAngleModel.build(grid, wf.subcarrier_offsets_hz, np.linspace(-50, 50, 101))
    for angle_deg, expected_amplitude in ((46.0, None), (-48.0, None), (0.0, 1.0), (-20.0, 1.0)):
        chart = np.zeros(grid.shape, dtype=complex)
        q0 = int(grid.angle_index(angle_deg))
        chart[5, q0] = 1.0
        ls = ls_chart(model.synthesize(chart), model, window=None)
        assert peak_cell(ls) == (5, q0)
        if expected_amplitude is not None:
            assert abs(ls[5, q0]) == pytest.approx(expected_amplitude, rel=1e-3)


def ls_problem(modulation: str, m: int, seed: int = 5):
    """A problem small enough for Phi: N = 64, I = 7, C_R = 6, C_phi = 5, noisy."""
    n, scan = 64, np.arange(-15.0, 15.1, 5.0)
    model = small_model(n, 6, 5, scan, 0.7 / (n * SCS_HZ))
    rng = np.random.default_rng(seed)
    wf = UplinkRadarWaveform(n_active=n, fft_size=128, n_symbols=m, modulation=modulation)
    x = np.asarray(wf.symbols_freq)
    b = rng.standard_normal(model.grid.shape) + 1j * rng.standard_normal(model.grid.shape)
    clean = model.synthesize(b).T  # (I, N)
    noise = 0.3 * (
        rng.standard_normal((scan.size, m, n)) + 1j * rng.standard_normal((scan.size, m, n))
    )
    y = x[None] * clean[:, None, :] + noise
    return model, x, y


def eq33_exact(model: RangeAngleModel, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    phi = explicit_dictionary(x, model)
    b_vec = np.linalg.lstsq(phi, stack_observations(y), rcond=None)[0]
    return b_vec.reshape(model.grid.shape, order="F")


def eq34(model: RangeAngleModel, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    z = coherent_integration(y, x)
    return ls_chart(
        z, model, window=None, range_compression="inverse", pattern_correlation="inverse"
    )


def test_eq34_is_the_exact_ls_solution_of_eq33_for_constant_modulus_symbols() -> None:
    # QPSK: sum_m diag(|x_m|^2) = M I exactly, so (35) -> (36) and thus (34) are identities
    model, x, y = ls_problem("qpsk", 3)
    exact = eq33_exact(model, x, y)
    np.testing.assert_allclose(eq34(model, x, y), exact, rtol=0, atol=1e-9 * np.abs(exact).max())


def test_eq34_is_only_a_law_of_large_numbers_approximation_for_16qam() -> None:
    def error(m: int) -> float:
        model, x, y = ls_problem("16qam", m)
        exact = eq33_exact(model, x, y)
        return float(np.linalg.norm(eq34(model, x, y) - exact) / np.linalg.norm(exact))

    few, many = error(2), error(32)
    assert few > 1e-3  # not exact: |x|^2 varies (0.2, 1.0, 1.8)
    assert many < few / 2  # and it improves as M grows (36)


def test_objective_in_kronecker_form_equals_eq14() -> None:
    # (1/M) ||y - Phi b||^2 = ||Z - C B G||^2 + kappa for unit-modulus symbols
    model, x, y = ls_problem("qpsk", 3)
    m = x.shape[0]
    z = coherent_integration(y, x)
    rng = np.random.default_rng(6)
    b = rng.standard_normal(model.grid.shape) + 1j * rng.standard_normal(model.grid.shape)
    lam = 0.7
    kappa = np.sum(np.abs(y) ** 2) / m - np.sum(np.abs(z) ** 2)
    eq14 = objective_eq14(
        b.ravel(order="F"), stack_observations(y), explicit_dictionary(x, model), m * lam
    )
    assert objective(b, z, model, lam) == pytest.approx(eq14 / m - kappa, rel=1e-11)


def test_ls_noise_std_matches_monte_carlo() -> None:
    # 16-QAM (non-constant modulus) and both forms of eq. (34): var B = |R|^2 S |P|^2 exactly
    n, scan = 64, np.arange(-10.0, 10.1, 5.0)
    model = small_model(n, 10, 9, scan, 0.4 / (n * SCS_HZ))
    x = np.asarray(
        UplinkRadarWaveform(n_active=n, fft_size=128, n_symbols=3, modulation="16qam").symbols_freq
    )
    rng = np.random.default_rng(9)
    noise = rng.standard_normal((2, 800, scan.size, 3, n))
    noise = np.sqrt(0.5) * (noise[0] + 1j * noise[1])  # unit variance per RE
    for kw in (
        {},
        {"window": None, "range_compression": "inverse", "pattern_correlation": "inverse"},
    ):
        charts = np.array([ls_chart(coherent_integration(v, x), model, **kw) for v in noise])
        ratio = np.mean(np.abs(charts) ** 2, axis=0) / ls_noise_std(model, 1.0, x, **kw) ** 2
        assert np.mean(ratio) == pytest.approx(1.0, abs=0.05)
        assert np.all(np.abs(ratio - 1.0) < 0.25)


# ------------------------------------------------------------------ the sparse chart


def test_soft_threshold_eq17_on_complex_values() -> None:
    got = soft_threshold(np.array([3 + 4j, 0.6j, 0.0, -2.0]), 1.0)
    np.testing.assert_allclose(got, [2.4 + 3.2j, 0.0, 0.0, -1.0], atol=1e-15)


def test_ista_and_fista_reach_the_same_lasso_minimum() -> None:
    n, scan = 256, np.arange(-30.0, 30.1, 5.0)
    model = small_model(n, 48, scan.size, scan, 0.5 / (n * SCS_HZ))  # range cells 2x oversampled
    rng = np.random.default_rng(8)
    b = np.zeros(model.grid.shape, dtype=complex)
    b[16, 4], b[32, 8] = 1e-3, 4e-4 * np.exp(1j)
    z = model.synthesize(b) + 1e-3 * (
        rng.standard_normal((n, scan.size)) + 1j * rng.standard_normal((n, scan.size))
    )
    ista = ista_chart(z, model, tol=1e-13, max_iter=5000)
    fista = fista_chart(z, model, tol=1e-13, max_iter=5000)
    assert ista.converged and fista.converged
    assert ista.final_objective == pytest.approx(fista.final_objective, rel=1e-6)
    assert fista.iterations < ista.iterations
    # beta = 1/2 (step 1/L): ISTA decreases the objective monotonically
    assert np.all(np.diff(ista.objective_history) <= 1e-12 * ista.objective_history[0])
    # the history is F itself (Gram form) and both satisfy the LASSO optimality conditions:
    # grad = 2 (C^H C B G G^H - C^H Z G^H) = -lambda sgn(B) on the support, |grad| <= lambda
    # off it
    for result in (ista, fista):
        chart = result.chart
        assert result.final_objective == pytest.approx(
            objective(chart, z, model, result.lam), rel=1e-10
        )
        grad = 2 * (model.normal_operator(chart) - model.back_projection(z))
        support = chart != 0
        assert support.any()
        sgn = chart[support] / np.abs(chart[support])
        assert np.max(np.abs(grad[support] + result.lam * sgn)) < 1e-4 * result.lam
        assert np.max(np.abs(grad[~support])) <= result.lam * (1 + 1e-6)
    # the strongest true target is where the sparse chart peaks
    assert peak_cell(fista.chart) == (16, 4)


def test_structured_normal_operator_equals_the_dense_gram_product() -> None:
    # Toeplitz FFT (most rows occupied) and the occupied-rows/columns product (sparse chart)
    # against the dense C^H C B G G^H; a non-Toeplitz C (random delays) falls back to dense
    model = RangeAngleModel.build(TEST_GRID, UplinkRadarWaveform().subcarrier_offsets_hz, SCAN_DEG)
    rng = np.random.default_rng(3)
    dense = rng.standard_normal(model.grid.shape) + 1j * rng.standard_normal(model.grid.shape)
    sparse = dense * (rng.random(model.grid.shape) < 0.002)
    assert model._range_spectrum is not None
    # C^H C from its first column (Toeplitz on the uniform delay grid) is the dense product
    dense_gram = model.steering.conj().T @ model.steering
    np.testing.assert_allclose(model.gram_range, dense_gram, atol=1e-12 * np.abs(dense_gram).max())
    for chart in (dense, sparse, np.zeros(model.grid.shape, dtype=complex)):
        ref = model.gram_range @ chart @ model.gram_pattern
        np.testing.assert_allclose(
            model.normal_operator(chart), ref, rtol=0, atol=1e-12 * max(np.max(np.abs(ref)), 1)
        )
    f = (np.arange(64) - 32) * SCS_HZ
    steering = np.exp(
        -2j * np.pi * f[:, None] * np.sort(rng.random(TEST_GRID.n_range))[None] * 1e-7
    )
    pattern = RangeAngleModel.build(TEST_GRID, f, SCAN_DEG).pattern
    odd = RangeAngleModel(TEST_GRID, f, SCAN_DEG, steering, pattern, 100.0)
    assert odd._range_spectrum is None
    ref = odd.gram_range @ dense @ odd.gram_pattern
    np.testing.assert_allclose(odd.normal_operator(dense), ref, rtol=1e-12)
    # the single-precision copy of the factors (the mixed-precision FISTA's) computes the same
    # product in complex64, to complex64 rounding, by each of the three routes (G's rank-I
    # factors; the Toeplitz product on C_phi columns when I >= C_phi / 2; the dense C^H C);
    # the model's own operator stays complex128
    wide = RangeAngleModel.build(TEST_GRID, f, np.linspace(-50.0, 50.0, 60))
    for m in (model, wide, odd):
        ref = m.gram_range @ dense @ m.gram_pattern
        single = m._factors_single.apply(dense.astype(np.complex64))
        assert single.dtype == np.complex64 and m.normal_operator(dense).dtype == np.complex128
        np.testing.assert_allclose(single, ref, rtol=0, atol=1e-5 * np.max(np.abs(ref)))
    # the chirp-z back-projection is the matrix product C^H Z G^H
    z = rng.standard_normal((f.size, SCAN_DEG.size)) + 0j
    uniform = RangeAngleModel.build(TEST_GRID, f, SCAN_DEG)
    ref = uniform.steering.conj().T @ z @ uniform.pattern.conj().T
    np.testing.assert_allclose(uniform.back_projection(z), ref, atol=1e-9 * np.max(np.abs(ref)))


def test_coherent_integration_and_noise_estimate_equal_their_formulas() -> None:
    rng = np.random.default_rng(4)
    y = rng.standard_normal((5, 6, 32)) + 1j * rng.standard_normal((5, 6, 32))
    for x in (np.exp(2j * np.pi * rng.random((6, 32))), rng.standard_normal((5, 6, 32)) + 1j):
        xa = np.broadcast_to(x, y.shape)
        np.testing.assert_allclose(
            coherent_integration(y, x), np.mean(np.conj(xa) * y, axis=1).T, rtol=1e-14
        )
        h = np.sum(np.conj(xa) * y, axis=1) / np.sum(np.abs(xa) ** 2, axis=1)
        expected = np.sum(np.abs(y - xa * h[:, None, :]) ** 2) / (5 * 32 * 5)
        assert estimate_noise_variance(y, x) == pytest.approx(expected, rel=1e-12)
    y[2, 3, 7] = np.nan
    for fn in (coherent_integration, estimate_noise_variance):
        with pytest.raises(ValueError, match="y must be finite"):
            fn(y, x)


def test_working_set_fista_reaches_the_full_grid_minimum() -> None:
    # the same LASSO as above on the paper's oversampling (cells a fifth of the resolution)
    n, scan = 256, np.arange(-30.0, 30.1, 5.0)
    model = small_model(n, 60, scan.size, scan, 0.2 / (n * SCS_HZ))
    rng = np.random.default_rng(9)
    b = np.zeros(model.grid.shape, dtype=complex)
    b[20, 4], b[41, 9], b[44, 2] = 1e-3, 5e-4 * np.exp(1j), 2e-4j
    z = model.synthesize(b) + 1e-4 * (
        rng.standard_normal((n, scan.size)) + 1j * rng.standard_normal((n, scan.size))
    )
    ref = fista_chart(z, model, tol=1e-12, max_iter=20000, working_set=False)
    fast = fista_chart(z, model, tol=1e-12, max_iter=20000)
    ista = ista_chart(z, model, tol=1e-12, max_iter=100000)
    assert ref.converged and fast.converged and ista.converged
    for result in (fast, ista):
        assert result.final_objective == pytest.approx(ref.final_objective, rel=1e-6)
        assert result.final_objective == pytest.approx(
            objective(result.chart, z, model, result.lam), rel=1e-10
        )
    # stopped on the objective of Algorithm 1 (as bench/range_angle.py compares them)
    loose = ista_chart(z, model, tol=1e-3, max_iter=5000)
    to_target = fista_chart(z, model, tol=0.0, target_objective=loose.final_objective)
    assert to_target.converged and to_target.final_objective <= loose.final_objective
    assert to_target.iterations < loose.iterations
    # and the rule of Algorithm 1 (tol 1e-3) stops FISTA below ISTA's objective
    rule = fista_chart(z, model, tol=1e-3, max_iter=5000)
    assert rule.converged and rule.final_objective <= loose.final_objective


def test_fast_and_reference_solvers_detect_the_same_targets(one_scatterer: Processed) -> None:
    # the pipeline's settings (tol 1e-3, at most 150 iterations): the working-set FISTA stops
    # by its rule, below Algorithm 1's objective, and reports what Algorithm 1 and the
    # full-grid FISTA report
    kw = {"tol": 1e-3, "max_iter": 150}
    fast = fista_chart(one_scatterer.z, one_scatterer.model, **kw)
    full = fista_chart(one_scatterer.z, one_scatterer.model, working_set=False, **kw)
    assert fast.converged and fast.final_objective <= one_scatterer.ista.final_objective
    found = [
        [(d.range_m, d.angle_deg) for d in one_scatterer.detections(c.chart)]
        for c in (fast, full, one_scatterer.ista)
    ]
    assert len(found[0]) == 1 and found[0] == found[1] == found[2]


# ------------------------------------------------------------------ world captures


def test_noise_variance_estimate_is_ktbf_per_resource_element(one_scatterer: Processed) -> None:
    # world noise kT fs F over the sampled band; an RE holds the fraction N / fft_size of it
    wf = one_scatterer.wf
    per_sample_mw = BOLTZMANN_J_K * NOISE_TEMPERATURE_K * wf.sample_rate_hz * 10**0.8 * 1e3
    expected = per_sample_mw * wf.n_active / wf.fft_size
    assert one_scatterer.noise_variance == pytest.approx(expected, rel=0.02)


def test_ls_and_ista_charts_peak_at_the_scatterer(one_scatterer: Processed) -> None:
    p_true, q_true = true_cell()
    for chart in (one_scatterer.ls, one_scatterer.ista.chart):
        p, q = peak_cell(chart)
        assert abs(p - p_true) <= 1
        assert abs(q - q_true) <= 1


def test_detection_position_and_rss_of_the_scatterer(one_scatterer: Processed) -> None:
    dets = one_scatterer.detections(one_scatterer.ista.chart)
    assert len(dets) == 1
    det = dets[0]
    assert np.hypot(det.x - target_xy_m()[0], det.y - target_xy_m()[1]) <= TEST_GRID.range_step_m
    assert det.range_m == pytest.approx(TARGET_RANGE_M, abs=TEST_GRID.range_step_m)
    assert det.global_angle_deg == pytest.approx(TARGET_ANGLE_DEG + CART_HEADING_DEG, abs=1.0)
    # RSS: the bistatic radar equation, P = sigma lambda^2 G_t G_r / ((4 pi)^3 R_t^2 R_r^2) at
    # 0 dBm, with each horn's gain at the angle it sees the target when both point along the
    # bearing from the cart centre (the 0.6 m baseline costs ~0.3 dB of gain per horn)
    tx_xy, rx_xy = cart_antenna_positions(CART_XY_M, CART_HEADING_DEG, D_ANT_M)
    xy = target_xy_m()
    r_t, r_r = np.linalg.norm(xy - tx_xy), np.linalg.norm(xy - rx_xy)
    bearing = TARGET_ANGLE_DEG + CART_HEADING_DEG
    horn = HornAntenna(20, 17)
    g_t = horn.gain_dbi(math.degrees(math.atan2(*(xy - tx_xy)[::-1])) - bearing)
    g_r = horn.gain_dbi(math.degrees(math.atan2(*(xy - rx_xy)[::-1])) - bearing)
    lam_m = wavelength_m(CARRIER_HZ)
    radar_eq_dbm = (
        TARGET_RCS_DBSM
        + 20 * math.log10(lam_m)
        - 30 * math.log10(4 * math.pi)
        - 20 * math.log10(r_t * r_r)
        + g_t
        + g_r
    )
    assert det.rss_db == pytest.approx(radar_eq_dbm, abs=0.25)
    assert det.snr_db > 40.0
    rows = detections_to_rows(3, dets)
    assert tuple(rows[0]) == DETECTIONS_CSV_COLUMNS
    assert rows[0]["location"] == 3 and rows[0]["x"] == det.x


def test_empty_scene_gives_no_detection(empty_scene: Processed) -> None:
    # the coupling is a real echo at range 0; the sparse chart explains it near range 0
    assert len(empty_scene.world.paths("tx", "rx")) == 1
    assert empty_scene.detections(empty_scene.ista.chart) == []


def test_noise_only_chart_is_stopped_by_the_absolute_floor(isolated_empty_scene: Processed) -> None:
    scene = isolated_empty_scene
    assert len(scene.world.paths("tx", "rx")) == 0  # the screen leaves thermal noise only
    assert scene.detections(scene.ista.chart) == []
    assert scene.detections(scene.ls) == []
    # what removes them is the noise floor: with a relative lambda the sparse chart of pure
    # noise keeps its strongest noise peaks, and they pass the relative (-60 dB) threshold
    assert len(scene.detections(scene.ista.chart, floor=False)) >= 1
    assert len(scene.detections(scene.ls, floor=False)) == 10


# ------------------------------------------------------------------ detection rule


def synthetic_chart(cells: dict[tuple[float, float], float]) -> np.ndarray:
    chart = np.zeros(TEST_GRID.shape, dtype=complex)
    for (range_m, angle_deg), amp in cells.items():
        tau = delay_from_range(range_m, angle_deg, D_ANT_M)
        chart[TEST_GRID.delay_index(tau), TEST_GRID.angle_index(angle_deg)] = amp
    return chart


def test_detection_separation_count_and_dynamic_range() -> None:
    chart = synthetic_chart(
        {
            (5.0, 0.0): 1.0,
            (6.0, 5.0): 0.5,  # within 2.3 m and 20 deg of the strongest: suppressed
            (5.0, 25.0): 0.3,  # 25 deg away: a separate target
            (7.5, 0.0): 0.2,  # 2.5 m away in range: a separate target
            (10.0, -30.0): 1e-4,  # -80 dB: below the dynamic range
            (11.0, -30.0): 2e-3,  # -54 dB: kept
            (0.5, 0.0): 10.0,  # in the direct-coupling blind zone: ignored, not the reference
        }
    )
    dets = detect_targets(chart, TEST_GRID, d_ant_m=D_ANT_M)
    got = [(round(d.range_m, 1), round(d.angle_deg)) for d in dets]
    assert got == [(5.0, 0), (5.0, 25), (7.5, 0), (11.0, -30)]
    assert dets[0].rss_db == pytest.approx(0.0, abs=1e-12)
    two = detect_targets(chart, TEST_GRID, d_ant_m=D_ANT_M, max_targets=2)
    assert [(round(d.range_m, 1), round(d.angle_deg)) for d in two] == got[:2]


def test_bad_inputs_are_named() -> None:
    model = small_model(64, 6, 5, np.arange(-10.0, 10.1, 5.0), 1e-9)
    with pytest.raises(ValueError, match=r"z must be the coherent integration of shape \(N, I\)"):
        ls_chart(np.zeros((64, 4)), model)
    with pytest.raises(ValueError, match=r"beta must be <= 0.5 for FISTA"):
        fista_chart(np.zeros((64, 5)), model, beta=0.9)
    with pytest.raises(ValueError, match="lam_scale"):
        ista_chart(np.zeros((64, 5)), model, lam_scale="db")
    with pytest.raises(ValueError, match="n_range must be >= 2"):
        RangeAngleGrid(n_range=1)
    with pytest.raises(ValueError, match="x must be"):
        coherent_integration(np.zeros((5, 3, 64)), np.zeros((2, 64)))
    with pytest.raises(ValueError, match="d_ant_m is the TX-RX separation"):
        range_from_delay(1e-8, 0.0, -0.6)
    with pytest.raises(ValueError, match="dynamic_range_db"):
        detect_targets(np.zeros(TEST_GRID.shape), TEST_GRID, d_ant_m=D_ANT_M, dynamic_range_db=60)


def test_working_set_solver_returns_the_empty_chart_when_lambda_empties_it(
    one_scatterer: Processed,
) -> None:
    # B = 0 is optimal iff max |2 C^H Z G^H| <= lambda: above that bound both solvers must
    # return the all-zero chart, converged (the working set then never holds a cell)
    z, model = one_scatterer.z, one_scatterer.model
    bound = 2.0 * float(np.max(np.abs(model.back_projection(z))))
    for working_set in (True, False):
        chart = fista_chart(z, model, lam=1.01 * bound, lam_scale="absolute", tol=1e-3,
                            max_iter=50, working_set=working_set)  # fmt: skip
        assert chart.converged and not np.any(chart.chart)
    # just below it, the strongest cell enters and the chart is no longer empty
    below = fista_chart(z, model, lam=0.9 * bound, lam_scale="absolute", tol=1e-3, max_iter=50)
    assert np.any(below.chart)


def diffuse_wall_capture(noise_variance: float, seed: int = 5):
    """Z (N, I) of a diffuse wall 6 m ahead across the sector (400 Rayleigh scatterers off
    the grid) plus white noise of ``noise_variance`` per entry, on TEST_GRID's model: a
    physically dense chart, as the paper campaign's ray-traced diffuse returns are."""
    wf = UplinkRadarWaveform(n_active=3168, fft_size=4096, n_symbols=4, seed=7)
    model = RangeAngleModel.build(TEST_GRID, wf.subcarrier_offsets_hz, SCAN_DEG)
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-45.0, 45.0, 400)
    rho = 6.0 / np.cos(np.deg2rad(phi))
    phi, rho = phi[rho < 11.5], rho[rho < 11.5]
    tau = delay_from_range(rho, phi, D_ANT_M)
    amp = 1e-4 * (rng.standard_normal(phi.size) + 1j * rng.standard_normal(phi.size))
    f = np.asarray(wf.subcarrier_offsets_hz)
    h = np.exp(-2j * np.pi * f[:, None] * tau[None, :]) @ (
        amp[:, None] * pattern_matrix(phi, SCAN_DEG)
    )
    noise = rng.standard_normal((2, *h.shape))
    return model, h + math.sqrt(noise_variance / 2) * (noise[0] + 1j * noise[1])


def test_mixed_precision_full_grid_gives_the_float64_result() -> None:
    # a dense chart (support far past the 512-cell working set): the full-grid continuation
    # runs in complex64 and is polished in float64; at the pipeline's settings (noise lambda,
    # tol 1e-3, at most 150 iterations) it must stop where the float64 path stops
    sigma2 = 1e-3
    model, z = diffuse_wall_capture(sigma2)
    x = np.ones((1, model.n_subcarriers))  # Z is one symbol's worth: per-entry noise sigma2
    lam = noise_lambda(model, sigma2, x)
    kw = {"lam": lam, "lam_scale": "absolute", "tol": 1e-3, "max_iter": 150}
    fast = fista_chart(z, model, **kw)
    ref = fista_chart(z, model, mixed_precision=False, **kw)
    assert fast.converged and ref.converged
    assert np.count_nonzero(ref.chart) > 512 and np.count_nonzero(fast.chart) > 512
    # the single-precision path was taken, and the float64 polish after it
    assert ref.float32_iterations == 0
    assert 0 < fast.float32_iterations < fast.iterations
    assert fast.chart.dtype == np.complex128
    assert fast.final_objective == pytest.approx(ref.final_objective, rel=1e-6)
    # the last history entry is F in float64 (the direct evaluation, not the Gram form)
    assert fast.final_objective == pytest.approx(objective(fast.chart, z, model, lam), rel=1e-10)
    ls = ls_chart(z, model)
    noise_std = ls_noise_std(model, sigma2, x)
    found = [
        [(d.range_index, d.angle_index) for d in detect_targets(
            c.chart, TEST_GRID, d_ant_m=D_ANT_M, reference_chart=ls, noise_std=noise_std
        )]
        for c in (fast, ref)
    ]  # fmt: skip
    assert len(found[0]) >= 2 and found[0] == found[1]


def test_single_precision_loop_stops_when_its_objective_stalls() -> None:
    # a LASSO at its minimum, iterated with an operator carrying relative errors of 1e-4 (far
    # coarser than complex64, to make the stall certain): a step from a restart point then
    # raises F, which exact arithmetic cannot; the guard stops there instead of spending the
    # budget (tol 0 never stops it). Far from the minimum (from B = 0) the exact operator
    # decreases F at every restart and the guard never fires.
    from processing import range_angle as ra

    n, scan = 128, np.arange(-20.0, 20.1, 5.0)
    model = small_model(n, 24, scan.size, scan, 0.5 / (n * SCS_HZ))
    b = np.zeros(model.grid.shape, dtype=complex)
    b[8, 3], b[15, 6] = 1e-3, 5e-4j
    z = model.synthesize(b)
    best = fista_chart(z, model, tol=1e-13, max_iter=5000, working_set=False)
    assert best.converged
    prob = ra._Problem(z, model, 0.08, "relative", 0.5, 0.5, 0.0, 200, best.chart)
    rng = np.random.default_rng(1)

    def rounded(chart: np.ndarray) -> np.ndarray:
        out = model.normal_operator(chart)
        return out * (1.0 + 1e-4 * rng.standard_normal(out.shape))

    exact = model.normal_operator
    zero = np.zeros_like(best.chart)
    cases = ((rounded, True, best.chart), (rounded, False, best.chart), (exact, True, zero))
    for apply_h, guard, x in cases:
        history = [prob.value(x, model.normal_operator(x))]
        state = ra._fista_loop(
            apply_h, prob.q, x, apply_h(x), prob, history, 40, True, None, 0.0, prob.eta,
            stall_guard=guard,
        )  # fmt: skip
        stalls = apply_h is rounded and guard
        assert state.stalled == stalls
        assert (state.iterations < 40) == stalls
        assert len(history) == state.iterations + 1
