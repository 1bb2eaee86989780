"""The simulated receiver's fast paths give what its reference path gives (sims.world).

A looped waveform received through one beam pair is computed as a circular convolution over
one period (FFT, complex64); everything else goes through the per-beam-run convolution
(complex128). Both must agree to float32 rounding, with reflections, diffuse patches and a
frequency offset, and the noise must be the same for the same (seed, node, start sample,
length) and independent otherwise.
"""

from __future__ import annotations

import numpy as np

import sims.world as world_module
from acquisition.nr import Numerology, UplinkRadarWaveform
from acquisition.scenario import load_scenario
from acquisition.schedule import ssb_sweep
from acquisition.ssb_waveform import ssb_burst_waveform
from instruments.antennas import HornAntenna, cart_antenna_positions
from instruments.codebook import DftCodebook
from sims.world import World

CARRIER_HZ = 28e9


def corridor_world(periodic: bool) -> tuple[World, UplinkRadarWaveform]:
    wf = UplinkRadarWaveform(n_symbols=4, seed=3)
    world = World(load_scenario("tampere_corridor"), seed=5)
    tx, rx = cart_antenna_positions((31.0, 1.0), 20.0, 0.6)
    world.add_node("tx", tx, 20.0, antenna=HornAntenna())
    world.add_node("rx", rx, 20.0, antenna=HornAntenna())
    x = wf.time_samples() * 1e-2
    fs = wf.sample_rate_hz
    if periodic:
        world.transmit("tx", 0.0, x, fs, CARRIER_HZ, periodic=True)
        world.transmit("tx", 0.0, x[::-1], fs, CARRIER_HZ + 3e6, periodic=True)
    else:  # the same signal written out over the whole timeline: no loop to exploit
        loops = np.tile(x, 8)
        world.transmit("tx", 0.0, loops, fs, CARRIER_HZ)
        world.transmit("tx", 0.0, np.tile(x[::-1], 8), fs, CARRIER_HZ + 3e6)
    return world, wf


def test_looped_waveform_fast_path_equals_the_convolution_path(monkeypatch) -> None:
    fast, wf = corridor_world(periodic=True)
    slow, _ = corridor_world(periodic=False)
    calls = []
    convolve = World._convolve_runs
    monkeypatch.setattr(
        World, "_convolve_runs", lambda self, *a: calls.append(self) or convolve(self, *a)
    )
    assert len(fast.paths("tx", "rx")) > 10  # LOS coupling, reflections, diffuse patches
    fs, n = wf.sample_rate_hz, wf.n_samples
    for start in (n, 2 * n + 12_345, 5 * n - 7):  # windows across loop boundaries
        t_s = start / fs
        a = fast.receive("rx", t_s, n + 1000, fs, CARRIER_HZ, noise=False)
        b = slow.receive("rx", t_s, n + 1000, fs, CARRIER_HZ, noise=False)
        assert np.max(np.abs(b)) > 0
        # the loop's transforms run in complex64 (about 1e-7 of the strongest sample, far
        # below the receiver noise and the sc16 grid); a wrong delay, phase or beam is O(1)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.max(np.abs(b)))
    assert calls and all(w is slow for w in calls)  # the looped one never took the slow path


def test_noise_is_deterministic_per_capture_and_independent_across_captures() -> None:
    world, wf = corridor_world(periodic=True)
    fs, n = wf.sample_rate_hz, 50_000
    a = world.receive("rx", 1e-3, n, fs, CARRIER_HZ)
    again = world.receive("rx", 1e-3, n, fs, CARRIER_HZ)
    assert a.dtype == np.complex128
    assert a.tobytes() == again.tobytes()
    noise = a - world.receive("rx", 1e-3, n, fs, CARRIER_HZ, noise=False)
    other = world.receive("rx", 2e-3, n, fs, CARRIER_HZ) - world.receive(
        "rx", 2e-3, n, fs, CARRIER_HZ, noise=False
    )
    power = world.noise_power_mw("rx", fs)
    assert abs(np.mean(np.abs(noise) ** 2) / power - 1.0) < 0.02  # kT fs F, 5 sigma at 5e4
    assert abs(np.mean(noise.real**2) / np.mean(noise.imag**2) - 1.0) < 0.04
    corr = abs(np.vdot(noise, other)) / np.sqrt(
        np.vdot(noise, noise).real * np.vdot(other, other).real
    )
    assert corr < 5 / np.sqrt(n)


def hall_sweep_world(frame: np.ndarray, pieces: bool) -> World:
    """The empty hall, BS and UE arrays switching beams per SSB as the paper's sweep commands;
    the frame sent whole (bursts and silence) or as one transmission per burst."""
    world = World(load_scenario("empty_hall"), seed=2)
    world.add_node("bs", (5.667, 6.290), 270.0, codebook=DftCodebook())
    world.add_node("ue", (3.267, 3.090), 90.0, codebook=DftCodebook())
    sweep = ssb_sweep(NUMEROLOGY, "paper")
    for side in ("bs", "ue"):
        for t, beam in sweep.events(0.0, side):
            world.set_beam(side, t, beam)
    fs = NUMEROLOGY.sample_rate_hz
    if not pieces:
        world.transmit("bs", 0.0, frame, fs, CARRIER_HZ)
        return world
    sounding = np.flatnonzero(frame)
    breaks = np.flatnonzero(np.diff(sounding) > 64)  # silences between the bursts
    for part in np.split(sounding, breaks + 1):  # as one loop each, stopped after it: the
        # samples then come from the looped-waveform window, not from the frame's support
        burst = frame[part[0] : part[-1] + 1]
        until_s = (part[-1] + 1) / fs
        world.transmit("bs", part[0] / fs, burst, fs, CARRIER_HZ, periodic=True, until_s=until_s)
    return world


NUMEROLOGY = Numerology(120, 1024)


def test_beam_switched_frame_equals_its_bursts_convolved_directly(monkeypatch) -> None:
    """The beam-run path skips silence and convolves long pieces by FFT: a frame of SSBs and
    silence gives what its bursts, sent one by one and convolved directly, give."""
    frame = ssb_burst_waveform(NUMEROLOGY, "paper", 1) * 1e-2
    fs, n = NUMEROLOGY.sample_rate_hz, 160_000  # the first SSBs of the frame
    fast = hall_sweep_world(frame, pieces=False).receive("ue", 0.0, n, fs, CARRIER_HZ, noise=False)
    monkeypatch.setattr(world_module, "_DIRECT_CONVOLUTION_MACS", np.inf)
    reference = hall_sweep_world(frame, pieces=True).receive(
        "ue", 0.0, n, fs, CARRIER_HZ, noise=False
    )
    assert np.count_nonzero(np.abs(reference) > 1e-3 * np.max(np.abs(reference))) > n // 10
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12 * np.max(np.abs(reference)))
