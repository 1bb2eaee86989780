"""The USRP driver against the simulated ``uhd`` on a small simulated world.

Two nodes in free space (no walls, so the channel is the Friis line of sight exactly): a base
station ``bs`` with an isotropic antenna and a UE ``ue`` with the SLAM paper's 8-element DFT
phased array, its beam driven through the USRP's GPIO. Every assertion is a physical or
protocol quantity: propagation delay d/c, Friis power, codebook gain, the sample at which a
latched beam word takes effect, the samples a fault removes.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest

from acquisition.scenario import Scenario
from instruments.base import DriverNotAvailable, InstrumentDisconnected, SafetyLimitError
from instruments.codebook import DftCodebook
from instruments.usrp import (
    BurstError,
    CaptureError,
    CommandRejected,
    LateCommandError,
    ReferenceNotLocked,
    Usrp,
    synchronize_pps,
)
from sims import uhd_sim
from sims.channel import SPEED_OF_LIGHT_M_S, wavelength_m
from sims.world import World

FS = 122.88e6  # SLAM system sample rate (angle-SLAM paper, sec. III-C)
IF_HZ = 2.8e9  # USRP IF (sec. III-A)
LO_MODULE_HZ = 25.2e9  # mmWave LO module: 2.8 GHz IF -> 28 GHz
FC = IF_HZ + LO_MODULE_HZ
BS_ARGS, UE_ARGS = "addr=192.168.40.2", "addr=192.168.40.3"
TX_MAX_DBM = 20.0  # simulated: full-scale output at maximum TX gain
RX_FULL_SCALE_DBM = -5.0  # simulated: ADC full-scale input at 0 dB RX gain
GAIN_MAX_DB = 31.5
SPP = 1996  # samples per packet of the simulated X310 (sc16 over 10 GbE)
PINS = uhd_sim.GpioPinMap(beam_pins=(0, 1, 2), latch_pin=3, tx_rx_pin=None)
LATCH = 1 << 3
MASK = 0b1111


@pytest.fixture(autouse=True)
def _fresh_registry():
    uhd_sim.clear_registry()
    yield
    uhd_sim.clear_registry()


def make_world(distance_m: float) -> World:
    world = World(Scenario(name="free-space", walls=[], scatterers=[]), carrier_hz=FC, seed=7)
    world.add_node("bs", (0.0, 0.0), 0.0)
    # UE broadside (heading 180 deg) faces the BS: the BS is at local angle 0
    world.add_node("ue", (distance_m, 0.0), 180.0, codebook=DftCodebook())
    return world


def register(world: World, **ue_kw) -> tuple[uhd_sim.SimulatedUsrpDevice, ...]:
    common = {
        "rf_offset_hz": LO_MODULE_HZ,
        "tx_max_output_dbm": TX_MAX_DBM,
        "rx_full_scale_dbm": RX_FULL_SCALE_DBM,
    }
    bs = uhd_sim.register_device(BS_ARGS, world=world, node="bs", **common)
    ue = uhd_sim.register_device(UE_ARGS, world=world, node="ue", pin_map=PINS, **common, **ue_kw)
    return bs, ue


def open_radio(args: str, **kw) -> Usrp:
    u = Usrp(args, uhd_module=uhd_sim, timeout_s=0.05, **kw)
    u.set_rx_rate(FS)
    u.set_tx_rate(FS)
    u.tune_rx(IF_HZ)
    u.tune_tx(IF_HZ)
    return u


@dataclass
class Pair:
    world: World
    bs: Usrp
    ue: Usrp
    dev_bs: uhd_sim.SimulatedUsrpDevice
    dev_ue: uhd_sim.SimulatedUsrpDevice


def open_pair(distance_m: float = 3.0) -> Pair:
    """BS and UE radios opened, at the SLAM rate and IF, on one PPS timebase (time 0)."""
    world = make_world(distance_m)
    dev_bs, dev_ue = register(world)
    bs, ue = open_radio(BS_ARGS), open_radio(UE_ARGS)
    synchronize_pps([bs, ue], 0.0)
    return Pair(world, bs, ue, dev_bs, dev_ue)


def band_limited_noise(n: int, rms: float, occupied: float = 0.7, seed: int = 1) -> np.ndarray:
    """White noise over |f| < occupied * fs / 2, scaled to the given RMS full-scale amplitude."""
    rng = np.random.default_rng(seed)
    spectrum = rng.standard_normal(n) + 1j * rng.standard_normal(n)
    spectrum[np.abs(np.fft.fftfreq(n)) >= occupied / 2] = 0
    x = np.fft.ifft(spectrum)
    return (x * rms / np.sqrt(np.mean(np.abs(x) ** 2))).astype(np.complex64)


def tone(n: int, f_hz: float, amplitude: float) -> np.ndarray:
    return (amplitude * np.exp(2j * np.pi * f_hz * np.arange(n) / FS)).astype(np.complex64)


def db(x: float) -> float:
    return 10 * math.log10(x)


def friis_db(distance_m: float) -> float:
    return 20 * math.log10(wavelength_m(FC) / (4 * math.pi * distance_m))


# --------------------------------------------------------------------------- settings


def test_settings_land_in_the_device_and_read_back() -> None:
    world = make_world(3.0)
    dev_bs, _ = register(world)
    with Usrp(BS_ARGS, uhd_module=uhd_sim) as u:
        assert u.set_rx_rate(FS) == FS
        assert u.set_tx_rate(FS / 2) == FS / 2
        assert u.tune_rx(IF_HZ) == IF_HZ
        assert u.tune_tx(IF_HZ + 1e6) == IF_HZ + 1e6
        assert u.set_rx_gain(20.0) == 20.0
        assert u.set_tx_gain(10.5) == 10.5
        state = dev_bs.state()
        assert state["clock_source"] == "external" and state["time_source"] == "external"
        assert state["rx_rate_hz"] == FS and state["tx_rate_hz"] == FS / 2
        assert state["rx_rf_hz"] == 28e9  # IF + LO module: what the world is told
        assert state["tx_rf_hz"] == 28e9 + 1e6
        assert (state["rx_gain_db"], state["tx_gain_db"]) == (20.0, 10.5)
        assert u.rx_freq_hz == IF_HZ and u.tx_gain_db == 10.5
        # a tune with an LO offset still lands the channel on the target (DSP corrects)
        assert u.tune_rx(IF_HZ, lo_offset_hz=10e6) == IF_HZ
        u.set_time_now(5.25)
        assert u.time_now_s() == 5.25  # virtual world clock: no time passes between calls
        assert u.identify() == f"X310 serial {dev_bs.serial} (UBX-160)"
    # closing leaves the TX at minimum gain
    assert dev_bs.state()["tx_gain_db"] == 0.0


def test_coerced_rate_clipped_tune_and_gain_limits_are_errors() -> None:
    register(make_world(3.0))
    u = Usrp(BS_ARGS, uhd_module=uhd_sim, max_tx_gain_db=20.0)
    # 245.76 MHz master clock: 100 MS/s is not master/integer; the DDC would give 122.88 MS/s
    with pytest.raises(CommandRejected, match=r"coerced to 122880000\.000"):
        u.set_rx_rate(100e6)
    with pytest.raises(CommandRejected, match=r"range 1e\+07\.\.6e\+09"):
        u.tune_rx(7e9)  # UBX-160 tops out at 6 GHz: the radio clips, the driver refuses
    with pytest.raises(ValueError, match=r"outside 0\.\.31\.5 dB"):
        u.set_rx_gain(40.0)
    before = u.tx_gain_db
    with pytest.raises(SafetyLimitError):
        u.set_tx_gain(25.0)  # allowed by the hardware, above the configured hard limit
    assert u.tx_gain_db == before
    with pytest.raises(TypeError):
        u.tune_rx("2.8 GHz")  # type: ignore[arg-type]
    u.close()
    with pytest.raises(InstrumentDisconnected):
        u.time_now_s()


def test_unknown_device_args_name_the_registered_devices() -> None:
    register(make_world(3.0))
    with pytest.raises(InstrumentDisconnected, match=r"192\.168\.40\.2") as info:
        Usrp("addr=10.9.9.9", uhd_module=uhd_sim)
    assert info.value.command == "MultiUSRP('addr=10.9.9.9')"


def test_missing_uhd_raises_driver_not_available_with_install_hint(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "uhd", None)  # makes "import uhd" fail
    with pytest.raises(DriverNotAvailable) as info:
        Usrp(BS_ARGS)
    text = str(info.value)
    assert "apt install python3-uhd" in text and ".ci/setup" in text and "dry run" in text
    assert info.value.command == "import uhd"


# --------------------------------------------------------------------------- clocking


def test_unlocked_reference_raises_after_the_bounded_wait() -> None:
    _, dev_ue = register(make_world(3.0))
    dev_ue.inject("ref_unlocked", count=10_000)
    t0 = time.monotonic()
    with pytest.raises(ReferenceNotLocked, match=r"not locked after 0\.2 s"):
        Usrp(UE_ARGS, uhd_module=uhd_sim, ref_lock_timeout_s=0.2)
    assert 0.2 <= time.monotonic() - t0 < 1.0


def test_reference_that_locks_after_a_few_polls_is_accepted() -> None:
    _, dev_ue = register(make_world(3.0))
    dev_ue.inject("ref_unlocked", count=2)
    Usrp(UE_ARGS, uhd_module=uhd_sim, ref_lock_timeout_s=1.0).close()
    assert dev_ue.pending_faults() == {}


def test_external_reference_absent_is_unlocked_but_internal_locks() -> None:
    world = make_world(3.0)
    uhd_sim.register_device(BS_ARGS, world=world, node="bs", external_reference=False)
    with pytest.raises(ReferenceNotLocked):
        Usrp(BS_ARGS, uhd_module=uhd_sim, ref_lock_timeout_s=0.0)
    Usrp(BS_ARGS, uhd_module=uhd_sim, clock_source="internal").close()


def test_pps_puts_both_radios_on_one_timebase() -> None:
    p = open_pair()
    world, bs, ue, dev_bs, dev_ue = p.world, p.bs, p.ue, p.dev_bs, p.dev_ue
    # the armed time 0 was latched at a whole second of the world's PPS on both radios
    assert bs.time_now_s() == ue.time_now_s() == 0.0
    assert dev_bs.world_time_s(0.0) == dev_ue.world_time_s(0.0) == math.floor(world.now_s())


# --------------------------------------------------------------------------- TX -> RX


def test_timed_burst_arrives_after_d_over_c_with_friis_power() -> None:
    d = 3.0
    p = open_pair(d)
    bs, ue = p.bs, p.ue
    bs.set_tx_gain(GAIN_MAX_DB)
    ue.set_rx_gain(GAIN_MAX_DB)
    n, pre = 20_000, 1_000
    x = band_limited_noise(n, rms=0.25)
    t_tx = 0.01  # device time, on both radios' common timebase
    bs.send_burst(x, start_time_s=t_tx)
    cap = ue.capture(n + 2 * pre, start_time_s=t_tx - pre / FS)
    assert cap.stats.ok and cap.stats.received == n + 2 * pre
    assert cap.start_time_s == pytest.approx(t_tx - pre / FS, abs=1e-12)
    assert bs.burst_events().acked
    y = cap.samples.astype(complex)

    # delay: coarse cross-correlation lag, then the phase slope of Y/X across the band
    tau_samples = d / SPEED_OF_LIGHT_M_S * FS  # 1.23 samples at 122.88 MS/s
    lags = np.abs(np.correlate(y, x.astype(complex), mode="valid"))
    assert abs(int(np.argmax(lags)) - pre - tau_samples) < 1.0
    pad = 64
    seg = y[pre - pad : pre + n + pad]
    ref = np.zeros(seg.size, dtype=complex)
    ref[pad : pad + n] = x
    f = np.fft.fftshift(np.fft.fftfreq(seg.size))  # cycles per sample, ascending
    band = np.abs(f) < 0.3
    h = (np.fft.fftshift(np.fft.fft(seg)) / np.fft.fftshift(np.fft.fft(ref)))[band]
    slope = np.polyfit(2 * np.pi * f[band], np.unwrap(np.angle(h)), 1)[0]
    assert -slope == pytest.approx(tau_samples, abs=0.02)  # 0.16 ns

    # power: received (noise removed) vs the Friis prediction from the TX level at the port
    p_tx_dbm = TX_MAX_DBM + db(np.mean(np.abs(x.astype(complex)) ** 2))
    p_fs_rx_dbm = RX_FULL_SCALE_DBM - GAIN_MAX_DB
    noise = np.mean(np.abs(y[: pre - 50]) ** 2)
    signal = np.mean(np.abs(y[pre + 100 : pre + n - 100]) ** 2) - noise
    beam0_dbi = float(DftCodebook().beam(0).gain_dbi(0.0))  # UE holds beam 0 at broadside
    expected_dbm = p_tx_dbm + friis_db(d) + beam0_dbi
    assert signal / noise > 100  # high SNR: > 20 dB
    assert p_fs_rx_dbm + db(signal) == pytest.approx(expected_dbm, abs=0.2)


def test_mistuned_receiver_sees_a_frequency_offset_or_nothing() -> None:
    p = open_pair()
    bs, ue = p.bs, p.ue
    bs.set_tx_gain(GAIN_MAX_DB)
    ue.set_rx_gain(20.0)
    f0 = 5e6
    n = 8192
    results = []
    for t, rx_if in ((0.01, IF_HZ + 2e6), (0.02, IF_HZ + 100e6)):
        ue.tune_rx(rx_if)
        bs.send_burst(tone(n + 4000, f0, 0.5), start_time_s=t)
        y = ue.capture(n, start_time_s=t + 1000 / FS).samples.astype(complex)
        spectrum = np.abs(np.fft.fft(y)) ** 2
        results.append((np.fft.fftfreq(n, 1 / FS)[np.argmax(spectrum)], spectrum.max() / n**2))
        bs.burst_events()
    (f_seen, p_seen), (_, p_far) = results
    # RF 28 GHz + 5 MHz seen by an RX centred 2 MHz higher: at +3 MHz
    assert f_seen == pytest.approx(f0 - 2e6, abs=FS / n)
    # 100 MHz away is outside the +/- 61.44 MHz band: only noise, > 40 dB below the tone
    assert p_far < p_seen * 1e-4


# --------------------------------------------------------------------------- timed GPIO


def beam_words(t_switch_s: float, beam: int) -> list[tuple[float, int]]:
    """Beam bits set 64 samples early, latch raised at the switch, lowered 32 samples later."""
    return [
        (t_switch_s - 64 / FS, beam),
        (t_switch_s, beam | LATCH),
        (t_switch_s + 32 / FS, beam),
    ]


def test_timed_gpio_beam_words_take_effect_exactly_at_their_sample() -> None:
    d = 3.0
    p = open_pair(d)
    bs, ue, dev_ue = p.bs, p.ue, p.dev_ue
    bs.set_tx_gain(GAIN_MAX_DB)
    ue.set_rx_gain(20.0)
    cb = DftCodebook()
    n = 12_000
    t0 = 0.01  # capture start (device time); the beam switches at samples t0 + k / fs
    switches = [(2_500, 3), (6_001, 1), (9_377, 5)]  # (sample index, beam), beam 0 before
    ue.configure_gpio_outputs(MASK)
    words = [w for k, b in switches for w in beam_words(t0 + k / FS, b)]
    assert ue.schedule_gpio_words(words, MASK) == 9
    amplitude = 0.5
    bs.send_burst(tone(n + 4_000, FS / 32, amplitude), start_time_s=t0 - 2_000 / FS)
    y = ue.capture(n, start_time_s=t0).samples.astype(complex)
    bs.burst_events()
    assert dev_ue.late_gpio_commands == 0

    power_dbm = 10 * np.log10(np.abs(y) ** 2) + RX_FULL_SCALE_DBM - 20.0
    p_tx_dbm = TX_MAX_DBM + 20 * math.log10(amplitude)
    level = {b: p_tx_dbm + friis_db(d) + float(cb.beam(b).gain_dbi(0.0)) for b in (0, 1, 3, 5)}
    edges = [0] + [k for k, _ in switches] + [n]
    beams = [0] + [b for _, b in switches]
    for (lo, hi), b in zip(itertools.pairwise(edges), beams, strict=True):
        # each segment at the Friis level with that beam's codebook gain toward the BS
        assert np.mean(power_dbm[lo + 8 : hi - 8]) == pytest.approx(level[b], abs=0.3)
    for (k, new), old in zip(switches, beams[:-1], strict=True):
        mid = (level[old] + level[new]) / 2
        before, after = power_dbm[k - 1], power_dbm[k]
        assert (before > mid) == (level[old] > mid), f"sample {k - 1} should hold beam {old}"
        assert (after > mid) == (level[new] > mid), f"sample {k} should hold beam {new}"
        # the bits changed 64 samples earlier without the latch: no change then
        early = power_dbm[k - 64 : k]
        assert np.all((early > mid) == (level[old] > mid))


def test_untimed_gpio_latches_a_beam_only_on_driven_output_pins() -> None:
    p = open_pair()
    ue, world = p.ue, p.world
    ue.write_gpio(0b0011 | LATCH, MASK)  # pins still inputs (DDR = 0): nothing is driven
    assert world.beam_at("ue", world.now_s() + 1.0) == 0
    ue.configure_gpio_outputs(MASK)
    ue.write_gpio(0b0011, MASK)  # beam bits without the latch strobe: the array keeps beam 0
    assert world.beam_at("ue", world.now_s() + 1.0) == 0
    ue.write_gpio(0b0011 | LATCH, MASK)  # rising latch: beam 3 from now on
    assert world.beam_at("ue", world.now_s() + 1.0) == 3
    assert ue.gpio_attr("READBACK") == 0b1011


def test_gpio_schedule_rejects_late_unordered_or_stray_words() -> None:
    ue = open_pair().ue
    with pytest.raises(CommandRejected, match="configure_gpio_outputs"):
        ue.schedule_gpio_words([(0.5, 1)], MASK)
    ue.configure_gpio_outputs(MASK)
    now = ue.time_now_s()
    with pytest.raises(LateCommandError):
        ue.schedule_gpio_words([(now, 1)], MASK)
    with pytest.raises(ValueError, match="not after"):
        ue.schedule_gpio_words([(now + 1, 1), (now + 1, 2)], MASK)
    with pytest.raises(ValueError, match="outside the mask"):
        ue.schedule_gpio_words([(now + 1, 0x10)], MASK)
    # the command time is cleared after a schedule: an untimed write lands now
    ue.schedule_gpio_words([(now + 0.5, 0b0101)], MASK)
    assert ue.gpio_attr("OUT") == 0b0101
    assert uhd_sim.find_device(UE_ARGS).command_time is None


# --------------------------------------------------------------------------- faults


def cw_capture_setup(n: int) -> tuple[Pair, float]:
    """The BS sends a strong CW tone (fs/32) covering a UE capture of n samples at t0."""
    p = open_pair()
    p.bs.set_tx_gain(GAIN_MAX_DB)
    p.ue.set_rx_gain(20.0)
    t0 = 0.01
    p.bs.send_burst(tone(3 * n, FS / 32, 0.5), start_time_s=t0 - 1_000 / FS)
    return p, t0


@pytest.mark.parametrize(
    ("fault", "counter", "lost"),
    [
        ("overflow", "overflows", 2 * SPP),
        ("dropped", "sequence_errors", SPP),
        ("late", "late_commands", None),
        ("timeout", "timeouts", None),
        ("broken_chain", "broken_chains", None),
        ("alignment", "alignment_errors", None),
    ],
)
def test_each_rx_fault_is_counted_and_raises(fault: str, counter: str, lost: int | None) -> None:
    n = 10 * SPP
    p, t0 = cw_capture_setup(n)
    ue = p.ue
    p.dev_ue.inject(fault)
    with pytest.raises(CaptureError) as info:
        ue.capture(n, start_time_s=t0)
    stats = info.value.stats
    assert getattr(stats, counter) == 1 and stats.error_count == 1
    if lost is None:
        assert stats.received == 0 and stats.gaps == [(0, n)]
    else:
        assert stats.missing == lost
        ((gap_at, gap_len),) = stats.gaps
        assert gap_len == lost and gap_at % SPP == 0 and 0 < gap_at < n - lost
        # samples after the gap sit at their time-stamped index: y / tone is one constant
        y = info.value.capture.samples.astype(complex)
        ratio = y / tone(n, FS / 32, 1.0)
        before = ratio[gap_at - 500 : gap_at]
        after = ratio[gap_at + lost : gap_at + lost + 500]
        assert np.all(y[gap_at : gap_at + lost] == 0)
        assert abs(np.mean(after) - np.mean(before)) < 0.05 * abs(np.mean(before))
    # the stream was recovered: the next capture is complete
    clean = ue.capture(n, start_time_s=ue.time_now_s() + 1e-3, raise_on_error=False)
    assert clean.stats.ok, clean.stats.summary()


def test_capture_commanded_in_the_past_is_reported_late() -> None:
    p, t0 = cw_capture_setup(SPP)
    ue = p.ue
    ue.capture(SPP, start_time_s=t0)  # the clock is now past t0
    cap = ue.capture(SPP, start_time_s=t0, raise_on_error=False)
    assert cap.stats.late_commands == 1 and cap.stats.received == 0 and not cap.stats.ok


def test_capture_fills_a_preallocated_buffer_in_place() -> None:
    p, t0 = cw_capture_setup(4 * SPP)
    ue = p.ue
    buf = np.full(4 * SPP, np.nan, dtype=np.complex64)
    cap = ue.capture(buf.size, start_time_s=t0, out=buf)
    assert cap.samples is buf and np.all(np.isfinite(buf))
    with pytest.raises(ValueError, match="dtype complex64"):
        ue.capture(8, start_time_s=t0 + 0.01, out=np.zeros(8, dtype=complex))


@pytest.mark.parametrize(
    ("fault", "counter"), [("underflow", "underflows"), ("tx_late", "time_errors")]
)
def test_each_tx_fault_is_reported(fault: str, counter: str) -> None:
    p = open_pair()
    bs = p.bs
    p.dev_bs.inject(fault)
    bs.send_burst(tone(4 * SPP, 1e6, 0.5), start_time_s=0.01)
    with pytest.raises(BurstError) as info:
        bs.burst_events()
    assert getattr(info.value.stats, counter) == 1
    assert info.value.stats.acked == (fault == "underflow")  # a late burst is dropped
    assert bs.transmit_burst(tone(SPP, 1e6, 0.5), start_time_s=bs.time_now_s() + 0.01).ok


def test_tx_samples_beyond_full_scale_or_in_the_past_are_refused() -> None:
    bs = open_pair().bs
    with pytest.raises(ValueError, match="full scale"):
        bs.send_burst(np.full(16, 1.5 + 0j), start_time_s=0.5)
    with pytest.raises(LateCommandError):
        bs.send_burst(np.zeros(16, dtype=complex), start_time_s=bs.time_now_s())
