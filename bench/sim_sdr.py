"""Simulated receiver throughput: how fast the world turns transmissions into I/Q.

    .venv/bin/python bench/sim_sdr.py

Two cases at one location, through the same path as a dry run (``World.receive``):

* monostatic: the 28-symbol uplink OFDM radar waveform looped at 491.52 MS/s from the TX horn,
  one record at the RX horn 0.6 m away, in the Tampere corridor (LOS, reflections, lockers,
  diffuse wall patches), one loop after the TX started (as every capture of a scan but the
  first: the loop keeps running while the horns turn);
* the same monostatic record in complex64, as the simulated VST asks for it
  (``World.receive(dtype="complex64")``: its 14-bit ADC keeps far fewer than float32's bits);
* SSB sweep: one 10 ms frame of 64 SSBs at 122.88 MS/s in the empty hall, BS and UE beams
  switched per SSB exactly as the schedule commands them.

Prints MS/s and, as baselines measured in the same process, the rate of just drawing the
receiver noise for the same number of samples (the floor any simulator must pay): as complex128
from two float64 draws, and as the 2n float32 draws the world makes. The simulator and its
floors are timed in turn, round after round (best of 9 each), so they see the same load; once
by wall clock and once by the process's CPU time (on a crowded machine the CPU-time ratio is
the one preemption does not distort).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np

from acquisition.nr import Numerology, UplinkRadarWaveform
from acquisition.scenario import load_scenario
from acquisition.schedule import ssb_sweep
from acquisition.ssb_waveform import ssb_burst_waveform
from instruments.antennas import HornAntenna, cart_antenna_positions
from instruments.codebook import DftCodebook
from sims.world import World


def interleaved_best(
    cases: dict[str, Callable[[], object]],
    repeats: int = 9,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, float]:
    """Best time of each case over ``repeats`` rounds, the cases taken in turn in every round:
    on a shared machine the simulator and its floors then see the same load. ``clock``:
    ``time.perf_counter`` (wall) or ``time.process_time`` (this process's CPU time, which a
    crowded machine's preemption does not inflate: a 4 ms draw fits in one time slice, a
    40 ms simulation does not)."""
    best = dict.fromkeys(cases, math.inf)
    for _ in range(repeats):
        for name, fn in cases.items():
            t = clock()
            fn()
            best[name] = min(best[name], clock() - t)
    return best


def noise_floors(n: int) -> dict[str, Callable[[], object]]:
    """The noise floor two ways: complex128 from two float64 draws (the floor this benchmark
    printed before the world drew float32), and the 2n float32 Gaussians the world draws
    (``World.receive``), without the scaling."""
    rng = np.random.default_rng(0)
    return {
        "f64": lambda: rng.standard_normal(n) + 1j * rng.standard_normal(n),
        "f32": lambda: rng.standard_normal(2 * n, dtype=np.float32),
    }


def monostatic(dtype: str = "complex128") -> tuple[int, Callable[[], object]]:
    w = UplinkRadarWaveform()
    world = World(load_scenario("tampere_corridor"), seed=1)
    tx, rx = cart_antenna_positions((31.0, 1.0), 0.0, 0.6)
    horn = HornAntenna()
    world.add_node("tx", tx, 0.0, antenna=horn)
    world.add_node("rx", rx, 0.0, antenna=horn)
    x = w.time_samples() * 1e-2
    world.transmit("tx", 0.0, x, w.sample_rate_hz, 28e9, periodic=True)
    n = w.n_samples
    t_s = n / w.sample_rate_hz  # one loop after the TX started: the steady state of a scan
    world.receive("rx", t_s, 1000, w.sample_rate_hz, 28e9)  # trace and cache the paths
    return n, lambda: world.receive("rx", t_s, n, w.sample_rate_hz, 28e9, dtype=dtype)


def ssb() -> tuple[int, Callable[[], object]]:
    num = Numerology(120, 1024)
    world = World(load_scenario("empty_hall"), seed=1)
    world.add_node("bs", (5.667, 6.290), 270.0, codebook=DftCodebook())
    world.add_node("ue", (3.267, 3.090), 90.0, codebook=DftCodebook())
    sweep = ssb_sweep(num, "paper")
    for side, node in (("bs", "bs"), ("ue", "ue")):
        for t, beam in sweep.events(0.0, side):
            world.set_beam(node, t, beam)
    frame = ssb_burst_waveform(num, "paper", 1) * 1e-2
    world.transmit("bs", 0.0, frame, num.sample_rate_hz, 28e9)
    n = num.samples_per_frame
    world.receive("ue", 0.0, 1000, num.sample_rate_hz, 28e9)
    return n, lambda: world.receive("ue", 0.0, n, num.sample_rate_hz, 28e9)


def main() -> None:
    for name, case in (
        ("monostatic OFDM radar, 491.52 MS/s", monostatic),
        ("monostatic OFDM radar, 491.52 MS/s, complex64", lambda: monostatic("complex64")),
        ("SSB sweep frame, 122.88 MS/s", ssb),
    ):
        n, receive = case()
        for clock_name, clock in (("wall", time.perf_counter), ("CPU", time.process_time)):
            best = interleaved_best({"sim": receive, **noise_floors(n)}, clock=clock)
            seconds, f64, f32 = best["sim"], best["f64"], best["f32"]
            load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
            print(
                f"{name} ({clock_name} time): {n:,} samples in {seconds * 1e3:.1f} ms = "
                f"{n / seconds / 1e6:.1f} MS/s simulated; noise alone {n / f64 / 1e6:.1f} MS/s "
                f"complex128 (ratio {seconds / f64:.1f}x), {n / f32 / 1e6:.1f} MS/s as float32 "
                f"draws (ratio {seconds / f32:.1f}x); load average {load}"
            )


if __name__ == "__main__":
    main()
