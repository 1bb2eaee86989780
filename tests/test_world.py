"""The simulated world: what a receiver sees is what the transmitters were given, through the
channel, with beams applied at the samples they took effect."""

from __future__ import annotations

import math

import numpy as np
import pytest

from acquisition.scenario import Scenario
from instruments.codebook import DftCodebook
from sims.channel import BOLTZMANN_J_K, SPEED_OF_LIGHT_M_S, wavelength_m
from sims.world import SimulationError, World, cart_antenna_positions

FS = 122.88e6
FC = 28e9


def free_space() -> Scenario:
    return Scenario(name="free", walls=[], scatterers=[])


def noise_like(n: int, seed: int = 1, power_mw: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n) + 1j * rng.standard_normal(n)
    return x * math.sqrt(power_mw / 2)


def two_nodes(distance_m: float = 7.3, **kw) -> World:
    w = World(free_space(), carrier_hz=FC, seed=3)
    w.add_node("tx", (0.0, 0.0), 0.0, **kw.get("tx", {}))
    w.add_node("rx", (distance_m, 0.0), 180.0, **kw.get("rx", {}))
    return w


def test_los_delay_and_friis_power() -> None:
    d = 7.3
    w = two_nodes(d)
    x = noise_like(40_000)
    w.transmit("tx", 0.0, x, FS, FC)
    y = w.receive("rx", 0.0, 40_000, FS, FC, noise=False)
    # Friis: |y|^2 / |x|^2 = (lambda / 4 pi d)^2 (isotropic antennas)
    friis_db = 20 * math.log10(wavelength_m(FC) / (4 * math.pi * d))
    core = slice(200, 39_000)
    measured_db = 10 * math.log10(np.mean(np.abs(y[core]) ** 2) / np.mean(np.abs(x[core]) ** 2))
    assert measured_db == pytest.approx(friis_db, abs=0.05)
    # delay: cross-correlation peak at d/c in samples (fractional delay rounds to the nearest)
    lag = np.argmax(np.abs(np.correlate(y[:5000], x[:4000], mode="valid")))
    assert lag == round(d / SPEED_OF_LIGHT_M_S * FS)


def test_rx_beam_switch_changes_power_exactly_at_its_sample() -> None:
    cb = DftCodebook()
    w = two_nodes(5.0, rx={"codebook": cb})
    # RX broadside faces the TX (heading 180 points at -x); beam 0 is broadside, beam 4 far off
    x = noise_like(20_000, seed=2)
    w.transmit("tx", 0.0, x, FS, FC)
    k = 9_137
    w.set_beam("rx", 0.0, 0)
    w.set_beam("rx", k / FS, 4)
    y = w.receive("rx", 0.0, 20_000, FS, FC, noise=False)
    # the same reception with one beam held throughout, for reference
    w0 = two_nodes(5.0, rx={"codebook": cb})
    w0.transmit("tx", 0.0, x, FS, FC)
    y0 = w0.receive("rx", 0.0, 20_000, FS, FC, noise=False)
    ratio = np.abs(y / y0)
    g0 = abs(cb.beam(0).field(np.array([0.0]))[0])
    g4 = abs(cb.beam(4).field(np.array([0.0]))[0])
    assert g4 < 0.5 * g0  # the test is only meaningful if the beams differ
    np.testing.assert_allclose(ratio[:k], 1.0, rtol=1e-9)
    np.testing.assert_allclose(ratio[k:], g4 / g0, rtol=1e-9)


def test_tx_beam_switch_arrives_one_propagation_delay_later() -> None:
    cb = DftCodebook()
    d = 12.0
    n = 30_000
    x = noise_like(n, seed=5)
    k = 15_000

    def reception(switch: bool) -> np.ndarray:
        w = two_nodes(d, tx={"codebook": cb})
        w.transmit("tx", 0.0, x, FS, FC)
        if switch:
            w.set_beam("tx", k / FS, 4)
        return w.receive("rx", 0.0, n, FS, FC, noise=False)

    ratio = np.abs(reception(True) / reception(False))
    g4_over_g0 = abs(cb.beam(4).field(np.array([0.0]))[0] / cb.beam(0).field(np.array([0.0]))[0])
    assert g4_over_g0 < 0.5
    # the beam-4 samples leave at k and arrive d/c later (4.9 samples at 122.88 MS/s); the
    # band-limited delay spreads the edge over the +-24-sample interpolation kernel
    arrival = k + d / SPEED_OF_LIGHT_M_S * FS
    np.testing.assert_allclose(ratio[: math.floor(arrival) - 25], 1.0, rtol=1e-9)
    np.testing.assert_allclose(ratio[math.ceil(arrival) + 25 :], g4_over_g0, rtol=1e-9)


def test_frequency_offset_and_out_of_band() -> None:
    w = two_nodes(3.0)
    n = 1 << 14
    x = np.ones(n, dtype=complex)  # CW at the TX's RF centre
    w.transmit("tx", 0.0, x, FS, FC)
    df = 1.5e6
    y = w.receive("rx", 0.0, n, FS, FC - df, noise=False)
    spectrum = np.abs(np.fft.fft(y[100:].copy() * np.hanning(n - 100)))
    peak_hz = np.fft.fftfreq(n - 100, 1 / FS)[np.argmax(spectrum)]
    assert peak_hz == pytest.approx(df, abs=FS / (n - 100))
    silent = w.receive("rx", 0.0, n, FS, FC + FS, noise=False)
    assert not np.any(silent)


def test_noise_is_ktbf_and_deterministic() -> None:
    w = two_nodes()
    n = 200_000
    a = w.receive("rx", 1.0, n, FS, FC)
    expected_mw = BOLTZMANN_J_K * 290 * FS * 10 ** (8.0 / 10) * 1e3
    assert np.mean(np.abs(a) ** 2) == pytest.approx(expected_mw, rel=0.02)
    b = w.receive("rx", 1.0, n, FS, FC)
    assert np.array_equal(a, b)
    c = w.receive("rx", 2.0, n, FS, FC)
    assert not np.array_equal(a, c)


def test_periodic_transmission_loops_until_stopped() -> None:
    w = two_nodes(1.0)
    period = noise_like(1000, seed=9)
    w.transmit("tx", 0.0, period, FS, FC, periodic=True)
    y = w.receive("rx", 0.0, 5000, FS, FC, noise=False)
    np.testing.assert_allclose(y[1100:2100], y[2100:3100], rtol=1e-9, atol=1e-15)
    w.stop_transmissions("tx", 3000 / FS)
    y2 = w.receive("rx", 0.0, 5000, FS, FC, noise=False)
    assert np.allclose(y2[:2900], y[:2900])
    assert np.max(np.abs(y2[3100:])) < 1e-9 * np.max(np.abs(y))  # FFT round-off only


def test_mismatched_sample_rates_are_an_error() -> None:
    w = two_nodes()
    w.transmit("tx", 0.0, noise_like(100), FS, FC)
    with pytest.raises(SimulationError, match="resampling"):
        w.receive("rx", 0.0, 100, FS / 2, FC)


def test_beam_outside_codebook_and_unknown_node() -> None:
    w = two_nodes(rx={"codebook": DftCodebook()})
    with pytest.raises(SimulationError, match="beam 9"):
        w.set_beam("rx", 0.0, 9)
    with pytest.raises(SimulationError, match="no phased array"):
        w.set_beam("tx", 0.0, 1)
    with pytest.raises(KeyError, match="nodes"):
        w.receive("ue", 0.0, 10, FS, FC)


def test_cart_positions_are_separated_across_heading() -> None:
    tx, rx = cart_antenna_positions((10.0, 1.0), 0.0, 0.6)
    assert np.allclose(tx, (10.0, 1.3)) and np.allclose(rx, (10.0, 0.7))
    tx, rx = cart_antenna_positions((0.0, 0.0), 90.0, 0.6)
    assert np.allclose(tx, (-0.3, 0.0)) and np.allclose(rx, (0.3, 0.0))


def test_virtual_clock_only_moves_forward() -> None:
    w = two_nodes()
    assert w.now_s() == 0.0
    w.advance_to(2.5)
    w.advance_to(1.0)
    assert w.now_s() == 2.5
