"""The NI VST driver (instruments.ni_vst) against the simulated VST in a small world.

The world: free space with one point scatterer 6 m in front of two horns 0.6 m apart (TX
left, RX right, both looking along +y), 28 GHz, LOs from simulated N5183B MXGs at 24.5 GHz
(3.5 GHz IF, low-side). The horns are 15 dBi / 30 deg test horns: at 30 deg off boresight
they are still on their main lobe (12 dB down), so pointing away tests the pattern itself
rather than the side-lobe floor (the paper's 17 deg horns are at their floor there).

Record alignment: the generator loops the radar waveform and exports a marker at its sample
0 to PXI_Trig0; the analyzer's digital-edge start trigger on that line makes each record
start at a loop boundary. The tests move the world clock to an arbitrary point of the loop
before acquiring and check, from the I/Q alone, where in the loop the record began.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from acquisition.nr import UplinkRadarWaveform, ofdm_demodulate
from acquisition.scenario import Scenario
from instruments.antennas import HornAntenna
from instruments.base import (
    CommandRejected,
    DriverNotAvailable,
    InstrumentDisconnected,
    InstrumentError,
    InstrumentTimeout,
    SafetyLimitError,
    StreamError,
)
from instruments.ni_vst import RUNTIME_MISSING_MESSAGE, NiVst, iq_power_dbm
from sims import ni_sim
from sims.channel import BOLTZMANN_J_K, SPEED_OF_LIGHT_M_S
from sims.siggen_sim import SimulatedMXG
from sims.world import World

RESOURCE = "PXI1Slot2"
CARRIER_HZ = 28e9
IF_HZ = 3.5e9
LO_HZ = CARRIER_HZ - IF_HZ
TX_XY = np.array([-0.3, 0.0])
RX_XY = np.array([0.3, 0.0])
SCATTERER_XY = np.array([0.0, 6.0])
HORN = HornAntenna(gain_dbi=15.0, beamwidth_3db_deg=30.0)
TONE_RATE_HZ = 61.44e6
TONE_HZ = 15.36e6  # 1024 cycles in 4096 samples: loops without a phase jump
RFSA_NF_DB = 15.0


def _mxg_at(frequency_hz: float) -> SimulatedMXG:
    mxg = SimulatedMXG(options=("532",))
    mxg.handle(f"FREQ {frequency_hz:.0f}")
    mxg.handle("OUTP ON")
    return mxg


@pytest.fixture
def lab():
    """World, LOs and the registered simulated VST; unregistered afterwards."""
    scenario = Scenario.model_validate(
        {
            "name": "one-scatterer",
            "scatterers": [{"name": "plate", "position": SCATTERER_XY.tolist(), "rcs_dbsm": 10.0}],
        }
    )
    world = World(scenario, carrier_hz=CARRIER_HZ, seed=3)
    world.add_node("tx", TX_XY, 90.0, antenna=HORN)
    world.add_node("rx", RX_XY, 90.0, antenna=HORN)
    lo_tx, lo_rx = _mxg_at(LO_HZ), _mxg_at(LO_HZ)
    sim = ni_sim.register_vst(
        RESOURCE,
        world=world,
        tx_node="tx",
        rx_node="rx",
        tx_lo=ni_sim.lo_from_mxg(lo_tx),
        rx_lo=ni_sim.lo_from_mxg(lo_rx),
        rfsa_noise_figure_db=RFSA_NF_DB,
    )
    yield world, sim, lo_tx, lo_rx
    ni_sim.unregister_vst(RESOURCE)


def _open(max_power_dbm: float = 10.0, resource: str = RESOURCE, **kw) -> NiVst:
    return NiVst(
        resource,
        max_power_dbm=max_power_dbm,
        nirfsa_module=ni_sim.nirfsa,
        nirfsg_module=ni_sim.nirfsg,
        timeout_s=2.0,
        **kw,
    )


def _tone(n: int = 4096) -> np.ndarray:
    return np.exp(2j * np.pi * TONE_HZ / TONE_RATE_HZ * np.arange(n))


def _capture_tone(vst: NiVst, n: int = 16384, reference_level_dbm: float = -30.0) -> np.ndarray:
    vst.configure_generation(IF_HZ, 0.0, TONE_RATE_HZ, _tone())
    vst.configure_acquisition(IF_HZ, reference_level_dbm, TONE_RATE_HZ, n)
    vst.start_generation()
    out = np.empty(n, np.complex64)
    vst.acquire(out)
    return out


def _peak_frequency_hz(x: np.ndarray, fs: float) -> float:
    spectrum = np.abs(np.fft.fft(x.astype(np.complex128))) ** 2
    return float(np.fft.fftfreq(len(x), 1 / fs)[np.argmax(spectrum)])


# --------------------------------------------------------------------------- settings


def test_settings_land_on_the_simulated_sessions(lab):
    _, sim, _, _ = lab
    waveform = UplinkRadarWaveform(n_symbols=2)
    x = waveform.time_samples()
    with _open() as vst:
        assert vst.identify() == "NI PXIe-5840 (SN SIM05840)"
        gen = vst.configure_generation(IF_HZ, 5.0, waveform.sample_rate_hz, x)
        acq = vst.configure_acquisition(IF_HZ, -40.0, waveform.sample_rate_hz, 8192)
        rfsg, rfsa = sim.session("rfsg"), sim.session("rfsa")
        assert rfsg.generation_mode is ni_sim.nirfsg.GenerationMode.ARB_WAVEFORM
        assert rfsg.power_level_type is ni_sim.nirfsg.PowerLevelType.PEAK
        assert (rfsg.frequency, rfsg.power_level) == (IF_HZ, 5.0)
        assert rfsg.iq_rate == 491.52e6
        assert rfsg.arb_waveform_repeat_count_is_finite is False
        assert rfsg.arb_selected_waveform == "mmsense" and rfsg.check_if_waveform_exists("MMSENSE")
        assert rfsg.output_enabled is False and not sim.rf_output_on  # nothing until start
        assert rfsa.acquisition_type is ni_sim.nirfsa.AcquisitionType.IQ
        assert (rfsa.iq_carrier_frequency, rfsa.reference_level) == (IF_HZ, -40.0)
        assert (rfsa.iq_rate, rfsa.number_of_samples, rfsa.number_of_records) == (491.52e6, 8192, 1)
        assert rfsa.number_of_samples_is_finite and rfsa.number_of_records_is_finite
        assert acq.n_samples == 8192 and gen.n_samples == x.size

        vst.start_generation()
        assert rfsg.output_enabled is True and sim.radiating
        # what reaches the TX antenna: the upper sideband at LO + IF = 28 GHz, PEP 5 dBm
        tx = sim.transmissions[-1]
        assert tx.rf_center_hz == CARRIER_HZ and tx.periodic
        power_mw = np.abs(tx.samples) ** 2
        assert 10 * np.log10(power_mw.max()) == pytest.approx(5.0, abs=0.01)
        papr_db = 10 * np.log10(np.max(np.abs(x) ** 2) / np.mean(np.abs(x) ** 2))
        assert gen.papr_db == pytest.approx(papr_db, abs=1e-6)
        assert 10 * np.log10(power_mw.mean()) == pytest.approx(5.0 - papr_db, abs=0.01)


def test_power_above_the_limit_raises_before_anything_is_sent(lab):
    _, sim, _, _ = lab
    with _open(max_power_dbm=3.0) as vst:
        rfsg = sim.session("rfsg")
        with pytest.raises(SafetyLimitError, match=r"3\.5 dBm .* exceeds max_power_dbm 3 dBm"):
            vst.configure_generation(IF_HZ, 3.5, TONE_RATE_HZ, _tone())
        # the session never saw the request: NI defaults, no waveform, no RF
        assert rfsg.generation_mode is ni_sim.nirfsg.GenerationMode.CW
        assert rfsg.power_level == -174.0
        assert not rfsg.check_if_waveform_exists("mmsense")
        assert sim.transmissions == [] and not sim.rf_output_on


def test_a_level_raised_behind_the_drivers_back_is_refused_at_start(lab):
    _, sim, _, _ = lab
    with _open(max_power_dbm=3.0) as vst:
        vst.configure_generation(IF_HZ, 0.0, TONE_RATE_HZ, _tone())
        sim.session("rfsg").power_level = 10.0  # e.g. another program on the same session
        with pytest.raises(SafetyLimitError, match="reports 10 dBm"):
            vst.start_generation()
        assert not sim.rf_output_on and sim.transmissions == []


# --------------------------------------------------------------------------- physics


def _range_profile(vst: NiVst, waveform: UplinkRadarWaveform) -> np.ndarray:
    """Range profile of one capture: the LS / matched-filter range compression of the paper's
    eq. (34) / (39) for a single beam pair: divide each RE by X_m, integrate coherently over
    the M symbols, IDFT over the subcarriers (Hamming window in range, sec. VI-A); |.|²."""
    fs, n = waveform.sample_rate_hz, waveform.n_samples
    vst.configure_generation(IF_HZ, 10.0, fs, waveform.time_samples())
    vst.configure_acquisition(IF_HZ, -40.0, fs, n)
    vst.start_generation()
    out = np.empty(n, np.complex64)
    vst.acquire(out)  # the first period: echoes of the loop's start still arriving
    vst.acquire(out)  # the next period: steady state of the looped waveform
    vst.stop_generation()
    return _range_profile_of(out, waveform)


def _range_profile_of(out: np.ndarray, waveform: UplinkRadarWaveform) -> np.ndarray:
    """Range profile of a record assumed to start at the first CP sample of symbol 0."""
    grid = ofdm_demodulate(
        out.astype(np.complex128), waveform.numerology, waveform.n_symbols, waveform.n_active
    )
    h = (grid / waveform.symbols_freq).mean(axis=0) * np.hamming(waveform.n_active)
    return np.abs(np.fft.ifft(h)) ** 2


def test_a_radar_capture_shows_the_scatterer_in_its_range_bin(lab):
    waveform = UplinkRadarWaveform()  # M = 28, N = 3168, 120 kHz, FFT 4096
    with _open() as vst:
        profile = _range_profile(vst, waveform)
    path_m = np.linalg.norm(SCATTERER_XY - TX_XY) + np.linalg.norm(SCATTERER_XY - RX_XY)
    expected_bin = round(path_m / SPEED_OF_LIGHT_M_S * waveform.bandwidth_hz)
    assert expected_bin == 15  # 12.01 m bistatic path, 0.79 m per bin
    assert abs(int(np.argmax(profile)) - expected_bin) <= 1
    # the direct TX->RX leakage (0.6 m, bin 1) is far weaker through the horns' side lobes
    assert profile[expected_bin] > 100 * profile[1]


def test_pointing_away_by_30_deg_drops_the_echo_by_the_two_way_horn_pattern(lab):
    world, _, _, _ = lab
    waveform = UplinkRadarWaveform()
    with _open() as vst:
        on_target = _range_profile(vst, waveform)
        for node in ("tx", "rx"):
            world.set_pose(node, heading_deg=90.0 + 30.0)
        away = _range_profile(vst, waveform)
    k = int(np.argmax(on_target))
    drop_db = 10 * np.log10(away[k] / on_target[k])
    expected_db = 2 * float(HORN.gain_dbi(30.0) - HORN.gain_dbi(0.0))
    assert expected_db == pytest.approx(-24.0)
    assert drop_db == pytest.approx(expected_db, abs=0.5)


def test_a_cw_arrives_with_the_friis_power_in_analyzer_volts():
    # facing horns 2 m apart in free space: P_rx = P_tx + G_t + G_r + 20 log10(lambda / 4 pi d)
    world = World(Scenario(name="free"), carrier_hz=CARRIER_HZ, seed=1)
    horn = HornAntenna()  # the paper's 20 dBi horn
    world.add_node("tx", (0.0, 0.0), 0.0, antenna=horn)
    world.add_node("rx", (2.0, 0.0), 180.0, antenna=horn)
    lo = ni_sim.lo_from_mxg(_mxg_at(LO_HZ))
    ni_sim.register_vst("FriisVST", world=world, tx_node="tx", rx_node="rx", tx_lo=lo, rx_lo=lo)
    try:
        with _open(resource="FriisVST") as vst:
            x = _capture_tone(vst, reference_level_dbm=-20.0)
    finally:
        ni_sim.unregister_vst("FriisVST")
    wavelength_m = SPEED_OF_LIGHT_M_S / CARRIER_HZ
    expected_dbm = 0.0 + 20.0 + 20.0 + 20 * math.log10(wavelength_m / (4 * math.pi * 2.0))
    assert iq_power_dbm(x) == pytest.approx(expected_dbm, abs=0.05)  # |x|²/(2·50 Ω)
    assert _peak_frequency_hz(x, TONE_RATE_HZ) == pytest.approx(TONE_HZ, abs=1.0)


@pytest.mark.parametrize("reference_level_dbm", [-20.0, -40.0])
def test_a_cw_above_the_reference_level_is_clipped_at_full_scale(reference_level_dbm):
    # the Friis CW of the test above arrives at about -27 dBm: under a -20 dBm reference level
    # it is recorded as it is, over a -40 dBm one its envelope is held at the ADC full scale,
    # so it reads as the reference level's power, still at the tone's frequency
    world = World(Scenario(name="free"), carrier_hz=CARRIER_HZ, seed=1)
    horn = HornAntenna()
    world.add_node("tx", (0.0, 0.0), 0.0, antenna=horn)
    world.add_node("rx", (2.0, 0.0), 180.0, antenna=horn)
    lo = ni_sim.lo_from_mxg(_mxg_at(LO_HZ))
    sim = ni_sim.register_vst(
        "ClipVST", world=world, tx_node="tx", rx_node="rx", tx_lo=lo, rx_lo=lo
    )
    try:
        with _open(resource="ClipVST") as vst:
            x = _capture_tone(vst, reference_level_dbm=reference_level_dbm)
    finally:
        ni_sim.unregister_vst("ClipVST")
    wavelength_m = SPEED_OF_LIGHT_M_S / CARRIER_HZ
    friis_dbm = 0.0 + 20.0 + 20.0 + 20 * math.log10(wavelength_m / (4 * math.pi * 2.0))
    full_scale_v = sim.full_scale_volts(reference_level_dbm)
    lsb_v = full_scale_v / 2.0 ** (sim.adc_bits - 1)
    assert np.abs(x).max() <= full_scale_v + lsb_v  # the envelope never exceeds full scale
    if friis_dbm < reference_level_dbm:
        assert iq_power_dbm(x) == pytest.approx(friis_dbm, abs=0.05)
    else:
        assert iq_power_dbm(x) == pytest.approx(reference_level_dbm, abs=0.05)
    assert _peak_frequency_hz(x, TONE_RATE_HZ) == pytest.approx(TONE_HZ, abs=1.0)


def test_a_mistuned_rx_lo_shows_as_a_frequency_offset(lab):
    _, _, _, lo_rx = lab
    bin_hz = TONE_RATE_HZ / 16384
    with _open() as vst:
        tuned = _peak_frequency_hz(_capture_tone(vst), TONE_RATE_HZ)
        lo_rx.handle(f"FREQ {LO_HZ + 1e6:.0f}")  # RX LO 1 MHz high: RF appears 1 MHz lower
        mistuned = _peak_frequency_hz(_capture_tone(vst), TONE_RATE_HZ)
    assert tuned == pytest.approx(TONE_HZ, abs=bin_hz)
    assert mistuned - tuned == pytest.approx(-1e6, abs=bin_hz)


def _assert_noise_only(x: np.ndarray, noise_dbm: float) -> None:
    assert iq_power_dbm(x) == pytest.approx(noise_dbm, abs=0.1)
    spectrum = np.abs(np.fft.fft(x.astype(np.complex128))) ** 2
    assert spectrum.max() < 20 * spectrum.mean()  # white: no line above ~13 dB over the mean


def test_an_rx_lo_with_rf_off_gives_only_the_analyzers_noise(lab):
    _, _, _, lo_rx = lab
    lo_rx.handle("OUTP OFF")
    with _open() as vst:
        x = _capture_tone(vst)
    kt_fs_f = BOLTZMANN_J_K * 290.0 * TONE_RATE_HZ * 10 ** (RFSA_NF_DB / 10) * 1e3
    _assert_noise_only(x, 10 * math.log10(kt_fs_f))


def test_a_tx_lo_with_rf_off_radiates_nothing(lab):
    world, sim, lo_tx, _ = lab
    lo_tx.handle("OUTP OFF")
    with _open() as vst:
        x = _capture_tone(vst)
        assert sim.rf_output_on and not sim.radiating  # VST output live, mixer has no LO
        assert world.transmissions == []
    _assert_noise_only(x, 10 * math.log10(world.noise_power_mw("rx", TONE_RATE_HZ)))


def test_an_lo_switched_off_during_generation_stops_the_transmission(lab):
    world, sim, lo_tx, _ = lab
    with _open() as vst:
        _capture_tone(vst)
        assert sim.radiating
        lo_tx.handle("OUTP OFF")
        out = np.empty(16384, np.complex64)
        vst.acquire(out)  # the next record starts after the LO went off
        assert not sim.radiating
        assert all(t.end_s <= world.now_s() - len(out) / TONE_RATE_HZ for t in sim.transmissions)
    # what was already in flight arrives within the first few samples (42 ns echo + filter)
    _assert_noise_only(out[64:], 10 * math.log10(world.noise_power_mw("rx", TONE_RATE_HZ)))


# --------------------------------------------------------------------------- record alignment

RADAR = UplinkRadarWaveform()  # M = 28 symbols, 123008 samples at 491.52 MS/s
#: where in the loop the world clock is put before acquiring: 0.37 of a period, in samples
OFFSET_SAMPLES = 45_513
ECHO_PATH_M = float(np.linalg.norm(SCATTERER_XY - TX_XY) + np.linalg.norm(SCATTERER_XY - RX_XY))
ECHO_DELAY_SAMPLES = ECHO_PATH_M / SPEED_OF_LIGHT_M_S * RADAR.sample_rate_hz  # 19.70
SCATTERER_BIN = round(ECHO_PATH_M / SPEED_OF_LIGHT_M_S * RADAR.bandwidth_hz)  # 15


def _start_radar(vst: NiVst, world: World) -> float:
    """Loop the radar waveform and set up one-period records; the world time of loop 0."""
    fs = RADAR.sample_rate_hz
    vst.configure_generation(IF_HZ, 10.0, fs, RADAR.time_samples())
    vst.configure_acquisition(IF_HZ, -40.0, fs, RADAR.n_samples)
    vst.start_generation()
    return world.now_s()


def _acquire_at_loop_sample(vst: NiVst, world: World, t_loop0_s: float, sample: int, **kw):
    """Put the world clock at ``sample`` of a later loop, then acquire one record."""
    fs, n = RADAR.sample_rate_hz, RADAR.n_samples
    loops_done = math.ceil((world.now_s() - t_loop0_s) * fs / n)
    world.advance_to(t_loop0_s + (loops_done * n + sample) / fs)
    out = np.empty(n, np.complex64)
    return out, vst.acquire(out, **kw)


def _loop_sample_at_record_start(record: np.ndarray) -> int:
    """The waveform sample the record's first sample carries, less the echo delay: the lag l
    maximising |sum_i conj(r[i]) x[(i + l) mod N]|, by FFT (the echo of the scatterer
    dominates: the direct leakage is 20 dB weaker). Returned in (-N/2, N/2]."""
    x = RADAR.time_samples()
    correlation = np.fft.ifft(np.fft.fft(x) * np.conj(np.fft.fft(record.astype(np.complex128))))
    lag = int(np.argmax(np.abs(correlation)))
    return lag - RADAR.n_samples if lag > RADAR.n_samples // 2 else lag


def test_generation_exports_a_loop_start_marker_and_records_arm_on_it(lab):
    _, sim, _, _ = lab
    with _open() as vst:
        gen = vst.configure_generation(IF_HZ, 0.0, TONE_RATE_HZ, _tone())
        rfsg = sim.session("rfsg")
        assert rfsg.waveforms["mmsense"].markers[0].get_waveform_marker_event_locations() == [0.0]
        assert rfsg.markers[0].exported_marker_event_output_terminal == "PXI_Trig0"
        assert gen.marker_terminal == "PXI_Trig0" and gen.period_s == 4096 / TONE_RATE_HZ
        vst.configure_acquisition(IF_HZ, -30.0, TONE_RATE_HZ, 4096)
        free = vst.acquire(np.empty(4096, np.complex64))  # generator stopped: nothing to align
        rfsa = sim.session("rfsa")
        assert free.start_trigger == "" and rfsa.start_trigger_type.name == "NONE"
        vst.start_generation()
        aligned = vst.acquire(np.empty(4096, np.complex64))
        assert aligned.start_trigger == "PXI_Trig0"
        assert rfsa.start_trigger_type is ni_sim.nirfsa.StartTriggerType.DIGITAL_EDGE
        assert rfsa.digital_edge_start_trigger_source == "PXI_Trig0"
        assert rfsa.digital_edge_start_trigger_edge.name == "RISING"


def test_a_record_armed_mid_loop_starts_at_the_next_loop_and_shows_the_scatterer(lab):
    world, _, _, _ = lab
    fs, n = RADAR.sample_rate_hz, RADAR.n_samples
    with _open() as vst:
        t_loop0_s = _start_radar(vst, world)
        first, info = _acquire_at_loop_sample(vst, world, t_loop0_s, OFFSET_SAMPLES)
        # armed at 0.37 of loop 0, the record waited for loop 1 and ended with it
        assert info.start_trigger == "PXI_Trig0"
        assert world.now_s() == pytest.approx(t_loop0_s + 2 * n / fs, abs=1e-12)
        second, _ = _acquire_at_loop_sample(vst, world, t_loop0_s, 99_001)  # another offset
        assert world.now_s() == pytest.approx(t_loop0_s + 4 * n / fs, abs=1e-12)
    # the record starts at waveform sample 0: what arrives first is the echo of sample -d
    assert ECHO_DELAY_SAMPLES == pytest.approx(19.70, abs=0.01)
    assert _loop_sample_at_record_start(first) == round(-ECHO_DELAY_SAMPLES)
    # OFDM demodulation with the known X_m works: the scatterer is in its range bin
    profile = _range_profile_of(first, RADAR)
    assert SCATTERER_BIN == 15 and abs(int(np.argmax(profile)) - SCATTERER_BIN) <= 1
    assert profile[SCATTERER_BIN] > 100 * profile[1]
    assert profile[SCATTERER_BIN] > 1e4 * np.median(profile)  # a clean, compressed echo
    # records armed at different points of the loop are the same record: they differ only
    # by the two records' independent thermal noise, P(a - b) = 2 kT fs F
    noise_dbm = 10 * math.log10(2 * world.noise_power_mw("rx", fs))
    assert iq_power_dbm(first - second) == pytest.approx(noise_dbm, abs=0.1)
    assert iq_power_dbm(first) > noise_dbm + 10  # and the echo is well above that noise


@pytest.mark.parametrize(
    "free_running",
    [{"trigger_terminal": None}, {"triggered": False}],
    ids=["no-trigger-terminal", "triggered-false"],
)
def test_without_the_trigger_the_record_is_the_loop_cyclically_shifted(lab, free_running):
    world, _, _, _ = lab
    fs, n = RADAR.sample_rate_hz, RADAR.n_samples
    open_kw = {k: v for k, v in free_running.items() if k == "trigger_terminal"}
    acquire_kw = {k: v for k, v in free_running.items() if k == "triggered"}
    with _open(**open_kw) as vst:
        t_loop0_s = _start_radar(vst, world)
        assert vst.generation.marker_terminal == ("" if open_kw else "PXI_Trig0")
        record, info = _acquire_at_loop_sample(vst, world, t_loop0_s, OFFSET_SAMPLES, **acquire_kw)
        assert info.start_trigger == ""
        # the record started at initiate: 0.37 of a period into loop 0
        assert world.now_s() == pytest.approx(t_loop0_s + (OFFSET_SAMPLES + n) / fs, abs=1e-12)
    # the same arming instant as the triggered test, but the record carries the loop from
    # sample OFFSET_SAMPLES on: the cross-correlation peaks at the offset, not at 0
    shift = _loop_sample_at_record_start(record)
    assert shift == round(OFFSET_SAMPLES - ECHO_DELAY_SAMPLES)
    # demodulated as if aligned, the shifted record has no echo left: the scatterer's bin is
    # at the noise-like floor (aligned, it stands > 1e4 above the median bin)
    profile = _range_profile_of(record, RADAR)
    assert profile[SCATTERER_BIN] < 100 * np.median(profile)


def test_a_marker_moved_off_sample_0_moves_the_record_start_with_it(lab):
    # the simulated marker is a marker: placed at sample L, records start at loop sample L
    world, sim, _, _ = lab
    with _open() as vst:
        vst.configure_generation(IF_HZ, 10.0, RADAR.sample_rate_hz, RADAR.time_samples())
        rfsg = sim.session("rfsg")
        rfsg.waveforms["mmsense"].markers[0].set_waveform_marker_event_locations([1000.0])
        vst.configure_acquisition(IF_HZ, -40.0, RADAR.sample_rate_hz, RADAR.n_samples)
        vst.start_generation()
        t_loop0_s = world.now_s()
        record, _ = _acquire_at_loop_sample(vst, world, t_loop0_s, OFFSET_SAMPLES)
        fs = RADAR.sample_rate_hz
        t_end_s = t_loop0_s + (2 * RADAR.n_samples + 1000) / fs  # loop 1, sample 1000 on
        assert world.now_s() == pytest.approx(t_end_s, abs=1e-12)
    assert _loop_sample_at_record_start(record) == round(1000 - ECHO_DELAY_SAMPLES)


def test_a_trigger_nothing_drives_times_out(lab):
    world, sim, _, _ = lab
    out = np.empty(4096, np.complex64)
    with _open() as vst:
        vst.configure_generation(IF_HZ, 0.0, TONE_RATE_HZ, _tone())
        vst.configure_acquisition(IF_HZ, -30.0, TONE_RATE_HZ, 4096)
        vst.start_generation()
        vst.acquire(out)  # driven: fine
        vst.stop_generation()  # the loop, and with it the marker edges, stop
        t_s = world.now_s()
        with pytest.raises(InstrumentTimeout, match=r"PXI_Trig0.*generator is stopped") as info:
            vst.acquire(out, triggered=True)
        assert "Nothing drives the Start Trigger source 'PXI_Trig0'" in info.value.reply
        assert world.now_s() == t_s  # the virtual clock did not run off to the missing edge
        # mis-routed: the marker goes to PXI_Trig3 while the analyzer listens on PXI_Trig0
        vst.configure_generation(IF_HZ, 0.0, TONE_RATE_HZ, _tone())
        sim.session("rfsg").markers[0].exported_marker_event_output_terminal = "PXI_Trig3"
        vst.start_generation()
        with pytest.raises(InstrumentTimeout, match="start-trigger edge on 'PXI_Trig0'") as info:
            vst.acquire(out)
        assert "Nothing drives the Start Trigger source 'PXI_Trig0'" in info.value.reply
        assert sim.radiating  # the generator itself is fine: only the trigger is missing


def test_marker_configuration_errors_are_driver_errors():
    world = World(Scenario(name="free"), carrier_hz=CARRIER_HZ)
    world.add_node("tx", (0.0, 0.0), 0.0)
    world.add_node("rx", (1.0, 0.0), 180.0)
    ni_sim.register_vst("MarkerVST", world=world, tx_node="tx", rx_node="rx")
    rfsg_mod = ni_sim.nirfsg
    try:
        with rfsg_mod.Session("MarkerVST") as rfsg:
            rfsg.generation_mode = rfsg_mod.GenerationMode.ARB_WAVEFORM
            rfsg.write_arb_waveform("wave", np.ones(64, np.complex64), False)
            with pytest.raises(rfsg_mod.errors.DriverError, match="waveform::name/markerN"):
                rfsg.set_waveform_marker_event_locations([0.0])  # which waveform?
            with pytest.raises(rfsg_mod.errors.DriverError, match="No waveform 'other'"):
                rfsg.waveforms["other"].markers[0].set_waveform_marker_event_locations([0.0])
            with pytest.raises(rfsg_mod.errors.DriverError, match="whole sample index"):
                rfsg.waveforms["wave"].markers[0].set_waveform_marker_event_locations([2.5])
            with pytest.raises(rfsg_mod.errors.DriverError, match="Invalid channel name"):
                rfsg.waveforms["wave"].exported_marker_event_output_terminal = "PXI_Trig0"
            rfsg.waveforms["wave"].markers[1].set_waveform_marker_event_locations([64.0])
            rfsg.markers[1].exported_marker_event_output_terminal = "PXI_Trig1"
            with pytest.raises(rfsg_mod.errors.DriverError, match="beyond the end of waveform"):
                rfsg.initiate()
    finally:
        ni_sim.unregister_vst("MarkerVST")


# --------------------------------------------------------------------------- faults


@pytest.mark.parametrize(
    ("fault", "error", "message"),
    [
        ("timeout", InstrumentTimeout, "no complete record"),
        ("overflow", StreamError, "overflow"),
        ("dropped", StreamError, "only 8192 of 16384 samples"),
        ("disconnect", InstrumentDisconnected, "not present"),
    ],
)
def test_faults_raise_typed_errors_and_the_next_capture_works(lab, fault, error, message):
    _, sim, _, _ = lab
    with _open() as vst:
        _capture_tone(vst)
        out = np.empty(16384, np.complex64)
        sim.inject(fault)
        with pytest.raises(error, match=message) as info:
            vst.acquire(out)
        assert info.value.instrument == RESOURCE and info.value.reply
        info = vst.acquire(out)  # one fault injected: the retry succeeds
        assert info.n_samples == 16384 and info.dt_s == 1 / TONE_RATE_HZ


def test_a_record_longer_than_the_timeout_still_arrives(lab):
    # the fetch timeout covers the record's own duration on top of timeout_s
    vst = NiVst(
        RESOURCE,
        max_power_dbm=0.0,
        timeout_s=1e-4,
        nirfsa_module=ni_sim.nirfsa,
        nirfsg_module=ni_sim.nirfsg,
    )
    with vst:
        vst.configure_acquisition(IF_HZ, -30.0, TONE_RATE_HZ, 16384)  # 267 us > 100 us
        info = vst.acquire(np.empty(16384, np.complex64))
    assert info.n_samples == 16384


def test_an_unknown_resource_is_rejected_with_its_name(lab):
    with pytest.raises(CommandRejected, match="PXI9Slot9"):
        _open(resource="PXI9Slot9")


# --------------------------------------------------------------------------- RF safety


def _assert_rf_off(world: World, sim: ni_sim.SimulatedVst) -> None:
    assert not sim.rf_output_on and not sim.radiating
    assert all(t.end_s <= world.now_s() for t in world.transmissions)
    assert sim.session("rfsg") is None and sim.session("rfsa") is None  # sessions closed


def test_rf_is_off_after_close(lab):
    world, sim, _, _ = lab
    vst = _open()
    _capture_tone(vst)
    assert sim.radiating
    vst.close()
    _assert_rf_off(world, sim)
    vst.close()  # twice is fine
    with pytest.raises(InstrumentDisconnected):
        vst.start_generation()


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_rf_is_off_when_the_with_block_raises(lab, exc_type):
    world, sim, _, _ = lab
    with pytest.raises(exc_type):
        with _open() as vst:
            _capture_tone(vst)
            assert sim.radiating
            raise exc_type("stop")
    _assert_rf_off(world, sim)


def test_stop_generation_turns_rf_off_and_start_turns_it_back_on(lab):
    world, sim, _, _ = lab
    with _open() as vst:
        _capture_tone(vst)
        vst.stop_generation()
        assert not sim.rf_output_on and not vst.generating
        assert sim.session("rfsg").output_enabled is False
        vst.start_generation()
        assert sim.radiating and world.transmissions[-1].end_s == math.inf


def test_rf_is_off_at_interpreter_exit(tmp_path):
    # a script that leaves the VST generating; its atexit hook must turn RF off
    script = textwrap.dedent(
        """
        import atexit
        import numpy as np
        from sims import ni_sim
        from acquisition.scenario import Scenario
        from sims.world import World
        world = World(Scenario(name="free"), carrier_hz=28e9)
        world.add_node("tx", (0.0, 0.0), 0.0)
        world.add_node("rx", (1.0, 0.0), 180.0)
        sim = ni_sim.register_vst("ExitVST", world=world, tx_node="tx", rx_node="rx",
                                  tx_lo=lambda: (24.5e9, True), rx_lo=lambda: (24.5e9, True))
        # registered before the driver's hook, so it runs after it (atexit is LIFO)
        atexit.register(lambda: print("rf_output_on", sim.rf_output_on, sim.radiating))
        from instruments.ni_vst import NiVst
        vst = NiVst("ExitVST", max_power_dbm=0.0,
                    nirfsa_module=ni_sim.nirfsa, nirfsg_module=ni_sim.nirfsg)
        vst.configure_generation(3.5e9, 0.0, 1e6, np.ones(64, complex))
        vst.start_generation()
        print("generating", sim.rf_output_on, sim.radiating)
        """
    )
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == ["generating True True", "rf_output_on False False"]


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda v: v.configure_generation(IF_HZ, math.nan, 1e6, _tone()), ValueError, "power_dbm"),
        (lambda v: v.configure_generation(IF_HZ, 0.0, -1e6, _tone()), ValueError, "iq_rate_hz"),
        (lambda v: v.configure_generation(IF_HZ, 0.0, 1e6, np.zeros(8)), ValueError, "all zeros"),
        (lambda v: v.configure_generation(IF_HZ, 0.0, 1e6, np.ones((2, 4))), ValueError, "1-D"),
        (lambda v: v.configure_generation(IF_HZ, 0.0, 1e6, [1, 2]), TypeError, "numpy array"),
        (lambda v: v.configure_generation("3.5e9", 0.0, 1e6, _tone()), TypeError, "if_hz"),
        (lambda v: v.configure_acquisition(IF_HZ, -30.0, 1e6, 0), ValueError, "n_samples"),
        (lambda v: v.configure_acquisition(IF_HZ, -30.0, 1e6, 2.5), TypeError, "n_samples"),
        (lambda v: v.acquire(np.empty(8, np.complex64)), InstrumentError, "configure_acq"),
        (lambda v: v.start_generation(), InstrumentError, "configure_generation"),
    ],
)
def test_bad_input_gets_a_clear_error(lab, call, error, message):
    with _open() as vst:
        with pytest.raises(error, match=message):
            call(vst)


@pytest.mark.parametrize(
    ("buffer", "error", "message"),
    [
        (np.empty(1024, np.complex128), TypeError, "complex64"),
        (np.empty(1000, np.complex64), ValueError, "1024 samples"),
        (np.empty((2, 1024), np.complex64)[:, 0], ValueError, "1-D with 1024|C-contiguous"),
        ([0j] * 1024, TypeError, "numpy array"),
    ],
)
def test_acquire_checks_the_buffer(lab, buffer, error, message):
    with _open() as vst:
        vst.configure_acquisition(IF_HZ, -30.0, 1e6, 1024)
        with pytest.raises(error, match=message):
            vst.acquire(buffer)


def test_the_constructor_checks_its_arguments():
    modules = {"nirfsa_module": ni_sim.nirfsa, "nirfsg_module": ni_sim.nirfsg}
    with pytest.raises(TypeError, match="max_power_dbm"):
        NiVst(RESOURCE, max_power_dbm="10", **modules)
    with pytest.raises(ValueError, match="timeout_s"):
        NiVst(RESOURCE, max_power_dbm=0.0, timeout_s=0.0, **modules)
    with pytest.raises(TypeError, match=r"trigger_terminal .* 'PXI_Trig0'"):
        NiVst(RESOURCE, max_power_dbm=0.0, trigger_terminal=0, **modules)
    for bad in ("", "PXI Trig0"):
        with pytest.raises(ValueError, match="trigger_terminal"):
            NiVst(RESOURCE, max_power_dbm=0.0, trigger_terminal=bad, **modules)


def test_acquire_checks_the_trigger_request(lab):
    with _open(trigger_terminal=None) as vst:
        vst.configure_acquisition(IF_HZ, -30.0, 1e6, 1024)
        out = np.empty(1024, np.complex64)
        with pytest.raises(ValueError, match="triggered=True needs a trigger_terminal"):
            vst.acquire(out, triggered=True)
        with pytest.raises(TypeError, match="triggered must be True, False or None"):
            vst.acquire(out, triggered="yes")


def test_without_the_ni_runtime_the_driver_is_not_available():
    pytest.importorskip("nirfsa")
    pytest.importorskip("nirfsg")
    with pytest.raises(DriverNotAvailable) as info:
        NiVst("PXI1Slot2", max_power_dbm=0.0)  # the real packages: no runtime on this machine
    assert info.value.message == RUNTIME_MISSING_MESSAGE
    assert "NI-RFSG runtime could not be loaded" in info.value.reply
