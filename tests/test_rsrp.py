"""SSB timing, eq. (5) RSRP, the RSRP matrices of eq. (8) and Angle-Extract (Algorithm 1).

The end-to-end case is a free-space World with a BS and a UE phased array (DftCodebook):
the BS transmits one frame of the 64-SSB burst while both arrays switch beams per the
``ssb_sweep`` schedule, and the UE captures one frame starting 137 samples before the frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from acquisition.nr import (
    SSB_PSS_SUBCARRIERS,
    Numerology,
    pss,
    ssb_start_symbols,
    subcarrier_fft_bins,
)
from acquisition.scenario import Scenario
from acquisition.schedule import ssb_sweep
from acquisition.ssb_waveform import ssb_burst_waveform
from instruments.codebook import DftCodebook
from processing.angle_extract import (
    ANGLES_CSV_COLUMNS,
    angle_extract,
    paths_to_rows,
    successive_cancellation,
)
from processing.rsrp import (
    SSB_CORRUPTED,
    SSB_MISSING,
    RsrpMatrix,
    adjacent_product_rsrp,
    estimate_frame_timing,
    group_rsrp_matrices,
    measure_sweep_rsrp,
    rsrp_matrix,
)
from sims.channel import path_amplitudes
from sims.world import World

N_ID_CELL = 17  # N_ID2 = 2, DM-RS offset v = 1
FC_HZ = 28e9
OFFSET_SAMPLES = 137
FRAME_T_S = 1e-3  # 122 880 samples: on the sample grid
TX_AMPLITUDE = 10.0  # +20 dBm on the PBCH symbols, -3.8 dBm per RE
EQ7_DICTIONARY_DEG = np.array([50.4, 64.8, 77.7, 90.0, 102.3, 115.2, 129.6, 148.3])
EQ8_BEAM_ORDER = np.array([5, 6, 7, 0, 1, 2, 3, 4])

# LOS geometry: BS array orientation alpha = 0 (broadside +y), UE 5 m away at AoD 103 deg;
# the UE array is turned so the arrival is at array angle 66 deg (alpha_u = -143 deg).
BS_ALPHA_DEG = 0.0
UE_ALPHA_DEG = -143.0
AOD_DEG = 103.0
DISTANCE_M = 5.0


@pytest.fixture(scope="module")
def numerology() -> Numerology:
    return Numerology(120, 1024)


@pytest.fixture(scope="module")
def sweep(numerology):
    return ssb_sweep(numerology, "paper")


@pytest.fixture(scope="module")
def wave(numerology) -> np.ndarray:
    return TX_AMPLITUDE * ssb_burst_waveform(numerology, "paper", N_ID_CELL)


def tx_power_per_re_mw(wave: np.ndarray, sweep) -> float:
    """Per-RE power of the transmitted PSS: |FFT / N|^2 of SSB 0's PSS useful samples."""
    n = sweep.numerology.fft_size
    start = int(sweep.start_sample[0] + sweep.first_cp_samples[0])
    spectrum = np.fft.fft(wave[start : start + n]) / n
    bins = subcarrier_fft_bins(240, n)[SSB_PSS_SUBCARRIERS]
    return float(np.mean(np.abs(spectrum[bins]) ** 2))


def angle_diff_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b wrapped to [-180, 180)."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def noisy(x: np.ndarray, noise_mw: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size)
    return x + n * math.sqrt(noise_mw / 2)


def synthetic_capture(wave: np.ndarray, offset: int, *, cfo_hz: float = 0.0, seed: int = 5):
    """One frame's worth of samples with the frame starting at ``offset`` (may be < 0)."""
    y = np.zeros(wave.size, dtype=complex)
    if offset >= 0:
        y[offset:] = wave[: wave.size - offset]
    else:
        y[: wave.size + offset] = wave[-offset:]
    fs = 122.88e6
    y *= np.exp(2j * np.pi * cfo_hz * np.arange(y.size) / fs)
    return noisy(y, 1e-6, seed)  # -60 dBm per sample, SNR ~ 60 dB per RE


@pytest.fixture(scope="module")
def los_world(numerology, sweep, wave):
    cb = DftCodebook()
    world = World(Scenario(name="free", walls=[], scatterers=[]), carrier_hz=FC_HZ, seed=2)
    ue_xy = DISTANCE_M * np.array(
        [math.cos(math.radians(AOD_DEG)), math.sin(math.radians(AOD_DEG))]
    )
    # a node's heading is its broadside azimuth, the paper's alpha + 90 deg
    world.add_node("bs", (0.0, 0.0), BS_ALPHA_DEG + 90.0, codebook=cb)
    world.add_node("ue", ue_xy, UE_ALPHA_DEG + 90.0, codebook=cb)
    for side in ("bs", "ue"):
        for t_s, beam in sweep.events(FRAME_T_S, side):
            world.set_beam(side, t_s, beam)
    world.transmit("bs", FRAME_T_S, wave, numerology.sample_rate_hz, FC_HZ)
    return world


def receive(world, numerology, *, rx_center_hz: float = FC_HZ) -> np.ndarray:
    fs = numerology.sample_rate_hz
    t0 = FRAME_T_S - OFFSET_SAMPLES / fs
    return world.receive("ue", t0, numerology.samples_per_frame, fs, rx_center_hz)


@pytest.fixture(scope="module")
def los_capture(los_world, numerology):
    return receive(los_world, numerology)


@pytest.fixture(scope="module")
def los_rsrp(los_capture, sweep):
    return measure_sweep_rsrp(los_capture, sweep, N_ID_CELL)


@pytest.fixture(scope="module")
def expected_rsrp_dbm(los_world, wave, sweep) -> np.ndarray:
    """r_{i,j} the world implies: |path amplitude with both beam patterns|^2 x per-RE TX power."""
    cb = DftCodebook()
    paths = los_world.paths("bs", "ue")
    p_re = tx_power_per_re_mw(wave, sweep)
    out = np.empty((8, 8))
    for i in range(8):
        for j in range(8):
            a = path_amplitudes(
                paths,
                tx_field=cb.beam(i).field,
                rx_field=cb.beam(j).field,
                tx_heading_deg=BS_ALPHA_DEG + 90.0,
                rx_heading_deg=UE_ALPHA_DEG + 90.0,
            )
            out[i, j] = 10.0 * math.log10(float(np.sum(np.abs(a) ** 2)) * p_re)
    return out


# ============================================================================ eq. (5)


def test_eq5_is_channel_power_for_a_delayed_flat_channel() -> None:
    s = pss(2)
    k = np.arange(s.size)
    gain = 3e-4 * np.exp(1j * 0.7)
    y = gain * np.exp(-2j * np.pi * k * 120e3 * 37e-9) * s  # 37 ns delay: a phase ramp
    assert adjacent_product_rsrp(y, s) == pytest.approx(abs(gain) ** 2, rel=1e-12)


def test_eq5_avoids_the_noise_bias_of_mean_power() -> None:
    rng = np.random.default_rng(11)
    s = pss(0)
    noise = (rng.standard_normal((400, s.size)) + 1j * rng.standard_normal((400, s.size))) / 2**0.5
    y = s + noise  # 0 dB SNR per RE, unit channel power
    mean_power = np.mean(np.abs(y) ** 2, axis=1)
    r = adjacent_product_rsrp(y, s)
    assert 10 * np.log10(np.mean(mean_power)) == pytest.approx(3.01, abs=0.1)  # S + N
    assert 10 * np.log10(np.mean(r)) == pytest.approx(0.0, abs=0.15)  # S alone


# ============================================================================ timing, SSBs


def test_los_capture_timing_includes_offset_and_propagation_delay(los_rsrp, los_world) -> None:
    delay_samples = los_world.paths("bs", "ue").delay_s[0] * 122.88e6  # 2.05 samples
    assert los_rsrp.frame_start_sample == OFFSET_SAMPLES + round(delay_samples)
    assert abs(los_rsrp.cfo_hz) < 50.0
    assert los_rsrp.missing.size == 0 and los_rsrp.corrupted.size == 0


@pytest.mark.parametrize("offset", [137, -137, 0, 1000])
def test_pss_timing_recovers_the_inserted_offset_exactly(wave, numerology, offset) -> None:
    timing = estimate_frame_timing(synthetic_capture(wave, offset), numerology, "paper", N_ID_CELL)
    assert timing.frame_start_sample == offset
    assert np.all(timing.detected)


def test_frequency_offset_is_estimated_and_removed(los_world, numerology, sweep, los_rsrp) -> None:
    y = receive(los_world, numerology, rx_center_hz=FC_HZ - 40e3)  # UE LO 40 kHz low
    m = measure_sweep_rsrp(y, sweep, N_ID_CELL)
    assert m.frame_start_sample == los_rsrp.frame_start_sample
    assert m.cfo_hz == pytest.approx(40e3, abs=100.0)
    strong = los_rsrp.snr_db >= 20.0
    assert np.max(np.abs(m.rsrp_dbm[strong] - los_rsrp.rsrp_dbm[strong])) < 0.1


def test_blanked_ssb_is_reported_missing(wave, sweep) -> None:
    blank = wave.copy()
    blank[sweep.start_sample[21] : sweep.end_sample[21]] = 0.0
    m = measure_sweep_rsrp(synthetic_capture(blank, OFFSET_SAMPLES), sweep, N_ID_CELL)
    assert m.frame_start_sample == OFFSET_SAMPLES
    assert m.missing.tolist() == [21]
    assert m.status[21] == SSB_MISSING and "PSS" in m.reason[21]
    assert np.isnan(m.rsrp_dbm[21]) and np.isnan(m.pair_rsrp_dbm()[21 % 8, 21 // 8])
    assert np.count_nonzero(m.valid) == 63


def test_ssb_outside_the_capture_is_missing(wave, sweep) -> None:
    short = synthetic_capture(wave, OFFSET_SAMPLES)[: OFFSET_SAMPLES + sweep.end_sample[62]]
    m = measure_sweep_rsrp(short, sweep, N_ID_CELL)
    assert m.missing.tolist() == [63]
    assert "inside the capture" in m.reason[63]


def test_power_step_nan_and_clipping_inside_an_ssb_are_corrupted(wave, sweep, numerology) -> None:
    bad = wave.copy()
    symbol_starts = numerology.symbol_start_samples().ravel()
    sym2 = symbol_starts[ssb_start_symbols("paper")[40] + 2]  # SSS symbol of SSB 40
    bad[sym2 : sweep.end_sample[40]] *= 10 ** (-6 / 20)  # -6 dB from symbol 2 on
    y = synthetic_capture(bad, OFFSET_SAMPLES)
    y[OFFSET_SAMPLES + sweep.start_sample[50] + 3000] = np.nan
    y[OFFSET_SAMPLES + sweep.start_sample[55] + 2000] = 1000.0  # one sample at the clip level
    m = measure_sweep_rsrp(y, sweep, N_ID_CELL, clip_amplitude=1000.0)
    assert m.corrupted.tolist() == [40, 50, 55]
    assert all(m.status[k] == SSB_CORRUPTED for k in (40, 50, 55))
    assert "6.0 dB" in m.reason[40]
    assert "non-finite" in m.reason[50] and "clip" in m.reason[55]
    assert m.missing.size == 0 and np.all(np.isnan(m.rsrp_dbm[[40, 50, 55]]))


def test_noise_only_capture_has_no_timing_and_every_ssb_missing(sweep) -> None:
    y = noisy(np.zeros(sweep.numerology.samples_per_frame, dtype=complex), 1e-9, 3)
    m = measure_sweep_rsrp(y, sweep, N_ID_CELL)
    assert m.frame_start_sample is None
    assert m.missing.size == 64 and np.all(np.isnan(m.rsrp_dbm))


# ============================================================================ RSRP values


def test_los_rsrp_matches_the_simulated_received_power(
    los_rsrp, los_world, numerology, expected_rsrp_dbm
) -> None:
    expected = expected_rsrp_dbm[los_rsrp.bs_beam, los_rsrp.ue_beam]  # per SSB k
    # thermal noise per RE: kT F x fs / N, the noise of one FFT bin (one subcarrier)
    noise_re_mw = los_world.noise_power_mw("ue", numerology.sample_rate_hz) / numerology.fft_size
    strong = expected - 10 * math.log10(noise_re_mw) >= 20.0
    assert np.count_nonzero(strong) >= 40
    assert np.max(np.abs(los_rsrp.rsrp_dbm[strong] - expected[strong])) < 0.1
    assert np.max(np.abs(los_rsrp.rsrp_dbm - expected)) < 1.0  # every pair, down to ~0 dB SNR
    measured_noise_dbm = np.mean(los_rsrp.noise_dbm_per_re)
    assert measured_noise_dbm == pytest.approx(10 * math.log10(noise_re_mw), abs=0.3)


def test_full_scale_calibration_shifts_rsrp_by_the_stated_dbm(los_capture, sweep, los_rsrp) -> None:
    # the same signal as full-scale samples 1000 x smaller (-60 dB) with +60 dBm full scale
    m = measure_sweep_rsrp(los_capture / 1000.0, sweep, N_ID_CELL, dbm_per_full_scale=60.0)
    assert np.allclose(m.rsrp_dbm, los_rsrp.rsrp_dbm, atol=1e-9)


# ============================================================================ eq. (8), R


def test_eq8_layout_and_orientation_compensation() -> None:
    r = np.arange(64, dtype=float).reshape(8, 8)  # r[i, j] = 8 i + j: BS beam i, UE beam j
    m = rsrp_matrix(r, ue_orientation_deg=90.0, bs_orientation_deg=243.4)
    # eq. (8): first row r_{5,5} r_{6,5} r_{7,5} r_{0,5} ..., first column r_{5,5} r_{5,6} ...
    assert m.rsrp_dbm[0].tolist() == [8 * i + 5 for i in EQ8_BEAM_ORDER]
    assert m.rsrp_dbm[:, 0].tolist() == [8 * 5 + j for j in EQ8_BEAM_ORDER]
    assert m.rsrp_dbm[3, 3] == 0.0  # r_{0,0}
    assert m.ue_beam.tolist() == EQ8_BEAM_ORDER.tolist() == m.bs_beam.tolist()
    # rows: eq. (7) dictionary + alpha_u; columns: + alpha_pa, wrapped to (-180, 180]
    assert np.all((m.aoa_deg > -180.0) & (m.aoa_deg <= 180.0))
    assert np.max(np.abs(angle_diff_deg(m.aoa_deg, EQ7_DICTIONARY_DEG + 90.0))) < 0.06
    assert np.max(np.abs(angle_diff_deg(m.aod_deg, EQ7_DICTIONARY_DEG + 243.4))) < 0.06
    assert m.aod_deg[-1] == pytest.approx(148.25 + 243.4 - 360.0, abs=0.01)


def test_los_matrix_peaks_at_the_nearest_dictionary_pair(los_rsrp, los_world) -> None:
    paths = los_world.paths("bs", "ue")
    m = rsrp_matrix(los_rsrp, ue_orientation_deg=UE_ALPHA_DEG, bs_orientation_deg=BS_ALPHA_DEG)
    row, col = np.unravel_index(np.nanargmax(m.rsrp_dbm), m.shape)
    local_aoa = (paths.aoa_deg[0] - UE_ALPHA_DEG) % 360.0  # array angle, 66 deg
    local_aod = (paths.aod_deg[0] - BS_ALPHA_DEG) % 360.0  # 103 deg
    assert row == np.argmin(np.abs(EQ7_DICTIONARY_DEG - local_aoa))  # 64.8 deg, beam 6
    assert col == np.argmin(np.abs(EQ7_DICTIONARY_DEG - local_aod))  # 102.3 deg, beam 1
    assert (m.ue_beam[row], m.bs_beam[col]) == (6, 1)
    assert abs(m.aoa_deg[row] - paths.aoa_deg[0]) < 2.0
    assert abs(m.aod_deg[col] - paths.aod_deg[0]) < 2.0


def test_angle_extract_on_the_los_sweep(los_rsrp, los_world, expected_rsrp_dbm) -> None:
    paths = los_world.paths("bs", "ue")
    m = rsrp_matrix(los_rsrp, ue_orientation_deg=UE_ALPHA_DEG, bs_orientation_deg=BS_ALPHA_DEG)
    found = angle_extract(m, epsilon_re_fraction=0.2)
    assert len(found) == 1
    los = found[0]
    assert abs(los.aod_deg - paths.aod_deg[0]) < 2.0 and abs(los.aoa_deg - paths.aoa_deg[0]) < 2.0
    assert los.rsrp_dbm == pytest.approx(expected_rsrp_dbm.max(), abs=0.1)
    rows = paths_to_rows(found, ue="ue1", step=3)
    assert list(rows[0]) == list(ANGLES_CSV_COLUMNS) and rows[0]["step"] == 3


def test_grouping_table_ii_pairs_shares_repeated_orientations() -> None:
    r = np.full((8, 8), -90.0)
    pairs = [
        (0.0, 0.0),
        (180.0, 180.0),
        (180.0, 0.0),
    ]  # Table II, points 11-65: (alpha_u, alpha_pa)
    grouped = group_rsrp_matrices(
        [
            rsrp_matrix(r + k, ue_orientation_deg=u, bs_orientation_deg=b)
            for k, (u, b) in enumerate(pairs)
        ]
    )
    assert grouped.shape == (16, 16)
    assert np.allclose(grouped.aoa_deg[:8], EQ7_DICTIONARY_DEG, atol=0.06)
    assert np.allclose(grouped.aoa_deg[8:], EQ7_DICTIONARY_DEG - 180.0, atol=0.06)
    blocks = grouped.rsrp_dbm.reshape(2, 8, 2, 8)[:, 0, :, 0]  # [UE block, BS block]
    assert blocks[0, 0] == -90.0 and blocks[1, 1] == -89.0 and blocks[1, 0] == -88.0
    assert np.isnan(blocks[0, 1])  # (UE 0, BS 180) was not measured
    assert np.count_nonzero(grouped.measured) == 3 * 64
    assert grouped.power_mw[:8, 8:].sum() == 0.0


def test_grouping_three_orientations_gives_a_24_by_24_matrix_over_360_deg() -> None:
    alphas = [0.0, 120.0, 240.0]
    mats = [
        rsrp_matrix(np.full((8, 8), -70.0), ue_orientation_deg=u, bs_orientation_deg=b)
        for u in alphas
        for b in alphas
    ]
    grouped = group_rsrp_matrices(mats[::-1])  # the order pairs are given in does not matter
    assert grouped.shape == (24, 24) and np.all(grouped.measured)
    unwrapped = np.unwrap(np.deg2rad(grouped.aoa_deg))
    assert np.all(np.diff(unwrapped) > 0)  # ascending global angle, block after block
    assert np.rad2deg(unwrapped[-1] - unwrapped[0]) == pytest.approx(148.3 + 240 - 50.4, abs=0.1)
    with pytest.raises(ValueError, match="same orientation pair"):
        group_rsrp_matrices([mats[0], mats[0]])


# ============================================================================ Algorithm 1


def blob_matrix(
    centres: list[tuple[int, int]], peaks_dbm: list[float], sigma: float = 0.8
) -> RsrpMatrix:
    """A 24 x 24 grouped matrix (3 x 3 orientation pairs) with Gaussian path supports."""
    rows, cols = np.mgrid[0:24, 0:24]
    power = np.full((24, 24), 1e-11)  # -110 dBm floor
    for (r0, c0), p_dbm in zip(centres, peaks_dbm, strict=True):
        power += 10 ** (p_dbm / 10) * np.exp(
            -((rows - r0) ** 2 + (cols - c0) ** 2) / (2 * sigma**2)
        )
    alphas = [0.0, 120.0, 240.0]
    mats = []
    for p, u in enumerate(alphas):
        for q, b in enumerate(alphas):
            block = 10 * np.log10(power[8 * p : 8 * p + 8, 8 * q : 8 * q + 8])
            pair = np.empty((8, 8))
            pair[np.ix_(EQ8_BEAM_ORDER, EQ8_BEAM_ORDER)] = block.T  # invert eq. (8)
            mats.append(rsrp_matrix(pair, ue_orientation_deg=u, bs_orientation_deg=b))
    return group_rsrp_matrices(mats)


def test_angle_extract_recovers_three_separable_paths() -> None:
    centres = [(3, 17), (12, 5), (20, 21)]
    peaks = [-40.5, -44.5, -47.8]  # LOS, NLOS 1, NLOS 2 of the paper's Fig. 7
    found = angle_extract(blob_matrix(centres, peaks), angle_method="dictionary")
    assert abs(len(found) - 3) <= 1
    assert [(p.row, p.col) for p in found[:3]] == centres
    for path, (r0, c0), p_dbm in zip(found, centres, peaks, strict=False):
        # global angles: eq. (7) entry of the cell plus its block's orientation
        aoa = (EQ7_DICTIONARY_DEG[r0 % 8] + 120.0 * (r0 // 8) + 180.0) % 360.0 - 180.0
        aod = (EQ7_DICTIONARY_DEG[c0 % 8] + 120.0 * (c0 // 8) + 180.0) % 360.0 - 180.0
        assert path.aoa_deg == pytest.approx(aoa, abs=0.06)
        assert path.aod_deg == pytest.approx(aod, abs=0.06)
        assert path.rsrp_dbm == pytest.approx(p_dbm, abs=0.01)
        assert path.half_size >= 1


def test_support_box_grows_by_eq9_eq10_and_is_removed_by_eq11() -> None:
    power = np.zeros((10, 10))
    power[2:7, 3:8] = 1.0  # a flat 5 x 5 support centred on (4, 5)
    power[4, 5] = 2.0
    (box,) = successive_cancellation(power, epsilon_re_mw=0.0)
    # S = 1: eta = 10, eta~ = 26 (+160 %) -> S = 2: eta = 26, eta~ = 26 (+0 %) -> stop
    assert (box.row, box.col, box.half_size) == (4, 5, 2)
    assert box.energy_mw == 26.0 and box.peak_mw == 2.0
    assert box.mask(power.shape).sum() == 25.0


def test_remaining_energy_threshold_decides_the_path_count() -> None:
    power = np.zeros((8, 8))
    power[1, 1], power[6, 6] = 1.0, 0.01
    assert len(successive_cancellation(power, epsilon_re_mw=0.02)) == 1  # 0.01 left <= 0.02
    assert len(successive_cancellation(power, epsilon_re_mw=0.005)) == 2
    assert len(successive_cancellation(power, epsilon_re_mw=0.0, min_peak_mw=0.1)) == 1


# ============================================================================ bad input


def test_bad_inputs_raise_clear_errors(sweep, numerology) -> None:
    y = np.zeros(1000, dtype=complex)
    with pytest.raises(ValueError, match="1-D"):
        measure_sweep_rsrp(np.zeros((2, 10), dtype=complex), sweep, N_ID_CELL)
    with pytest.raises(TypeError, match="SsbSweep"):
        measure_sweep_rsrp(y, numerology, N_ID_CELL)
    with pytest.raises(ValueError, match="n_id_cell"):
        measure_sweep_rsrp(y, sweep, 1008)
    with pytest.raises(ValueError, match="max_offset_samples"):
        estimate_frame_timing(y, numerology, "paper", 0, max_offset_samples=5000)
    with pytest.raises(ValueError, match=r"shape \(n_bs_beams, n_ue_beams\)"):
        rsrp_matrix(np.zeros((8, 7)), ue_orientation_deg=0.0, bs_orientation_deg=0.0)
    with pytest.raises(ValueError, match="finite powers >= 0"):
        successive_cancellation(-np.ones((3, 3)), epsilon_re_mw=0.0)
    with pytest.raises(ValueError, match="epsilon_se"):
        successive_cancellation(np.ones((3, 3)), epsilon_se=0.0, epsilon_re_mw=0.0)
    with pytest.raises(TypeError, match="RsrpMatrix"):
        angle_extract(np.ones((8, 8)))


def test_side_lobes_of_a_separable_path_are_not_reported() -> None:
    # one path through a 4-element DFT codebook: separable gains with nulls two beams off and
    # 11.3 dB side lobes three beams off the peak (|sin(2x)/(4 sin(x/2))|^2, x = 45 deg steps)
    k = np.arange(8)
    x = np.deg2rad(45.0 * (k - 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        af = np.where(k == 3, 1.0, (np.sin(2 * x) / (4 * np.sin(x / 2))) ** 2)
    assert 10 * np.log10(af[0]) == pytest.approx(-11.35, abs=0.01)
    los = 1e-7 * np.outer(af, af)  # peak at (3, 3), -70 dBm
    nlos = np.zeros((8, 8))
    nlos[6, 1] = 1e-9  # a second path at -90 dBm, weaker than the -81 dBm side lobes
    power = los + nlos + 1e-13
    paper = successive_cancellation(power, epsilon_re_mw=0.0, max_paths=6)
    assert len(paper) == 6  # Algorithm 1 alone reports side lobes as paths
    aware = successive_cancellation(power, epsilon_re_mw=0.0, max_paths=6, sidelobe_margin_db=3.0)
    assert [(b.row, b.col) for b in aware[:2]] == [(3, 3), (6, 1)]
    assert aware[1].peak_mw == pytest.approx(1e-9 + los[6, 1] + 1e-13, rel=1e-9)
    # everything left is the noise floor, far below the side lobes
    assert all(b.peak_mw < 1e-12 for b in aware[2:])
    with pytest.raises(ValueError, match="row_block"):
        successive_cancellation(power, epsilon_re_mw=0.0, sidelobe_margin_db=3.0, row_block=[0])


def test_the_noise_per_re_follows_its_cells_through_the_grouping() -> None:
    # noise = RSRP - 30 dB in every pair: after the dictionary reordering of eq. (8) and the
    # grouping of IV-A each cell's noise must still be its own pair's
    rng = np.random.default_rng(3)
    mats = []
    for ue_deg, bs_deg in ((0.0, 0.0), (120.0, 0.0), (0.0, 240.0)):
        r = rng.uniform(-110.0, -70.0, (8, 8))
        mats.append(
            rsrp_matrix(
                r, ue_orientation_deg=ue_deg, bs_orientation_deg=bs_deg, noise_dbm_per_re=r - 30
            )
        )
    grouped = group_rsrp_matrices(mats)
    ok = grouped.measured
    assert grouped.noise_dbm_per_re is not None
    np.testing.assert_allclose(grouped.noise_dbm_per_re[ok], grouped.rsrp_dbm[ok] - 30.0)
    assert np.all(np.isnan(grouped.noise_dbm_per_re[~ok]))
    bare = rsrp_matrix(np.zeros((8, 8)), ue_orientation_deg=0.0, bs_orientation_deg=120.0)
    assert group_rsrp_matrices([*mats, bare]).noise_dbm_per_re is None  # not all measured
    with pytest.raises(ValueError, match="noise_dbm_per_re"):
        rsrp_matrix(
            np.zeros((8, 8)),
            ue_orientation_deg=0.0,
            bs_orientation_deg=0.0,
            noise_dbm_per_re=np.zeros((8, 4)),
        )
