"""The simulated receiver's speed paths change no sample (sims.world, issue 15).

A long record's noise is drawn on the world's noise thread while the channel is worked out, and
a looped waveform's circular response is added to the record block by block instead of being
laid out first. Both must give the same bits as the plain way: the noise drawn where it is
asked for, and the period laid out end to end and added slice by slice. Between two horns the
taps are formed from the paths in their main lobes alone (the others sit on both side-lobe
floors): the same taps as the patterns evaluated on every path, to rounding.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import sims.world as world_module
from acquisition.nr import UplinkRadarWaveform
from acquisition.scenario import load_scenario
from instruments.antennas import HornAntenna, cart_antenna_positions
from sims.channel import path_amplitudes, trace_paths
from sims.world import NOISE_CHUNK_SAMPLES, Node, World, _add_period, _NoiseDraw, _TapKernel

CARRIER_HZ = 28e9


@pytest.mark.parametrize(
    ("period", "hop", "n", "phase"),
    [(1000, 100, 1000, 0), (1000, 128, 1000, 37), (1000, 128, 2500, 999), (999, 7, 300, 995)],
)
def test_adding_a_period_by_rows_is_adding_it_laid_out(
    period: int, hop: int, n: int, phase: int
) -> None:
    rng = np.random.default_rng(period + hop + n + phase)
    rows = (rng.standard_normal((-(-period // hop), hop)) * (1 + 1j)).astype(np.complex64)
    start = rng.standard_normal(n) + 1j * rng.standard_normal(n)
    c = rows.reshape(-1)[:period]
    expected = start.copy()
    pos, q = 0, phase
    while pos < n:
        take = min(period - q, n - pos)
        expected[pos : pos + take] += c[q : q + take]
        pos, q = pos + take, 0
    got = start.copy()
    _add_period(got, rows, period, phase)
    assert got.tobytes() == expected.tobytes()


def corridor_world() -> tuple[World, float, int]:
    """A looped radar waveform (circular path), a frame written out once (convolution path)
    and a looped one 3 MHz off the receiver's centre (frequency offset), in the corridor."""
    wf = UplinkRadarWaveform(n_symbols=4, seed=3)
    world = World(load_scenario("tampere_corridor"), seed=5)
    tx, rx = cart_antenna_positions((31.0, 1.0), 20.0, 0.6)
    world.add_node("tx", tx, 20.0, antenna=HornAntenna())
    world.add_node("tx2", tx + 0.05, 20.0, antenna=HornAntenna())
    world.add_node("rx", rx, 20.0, antenna=HornAntenna())
    x = wf.time_samples() * 1e-2
    fs = wf.sample_rate_hz
    world.transmit("tx", 0.0, x, fs, CARRIER_HZ, periodic=True)
    world.transmit("tx2", 0.0, np.tile(x[::-1], 3), fs, CARRIER_HZ)
    world.transmit("tx2", 0.0, x[::-1], fs, CARRIER_HZ + 3e6, periodic=True)
    return world, fs, len(x)


def test_noise_drawn_on_the_noise_thread_gives_the_same_bits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    world, fs, period = corridor_world()
    n = 2 * period + 11  # over two loops, from mid-loop
    assert n >= world_module.NOISE_THREAD_MIN_SAMPLES  # the record takes the noise thread
    starts = [0.5 * period / fs, 1.7 * period / fs]
    threaded = [world.receive("rx", t, n, fs, CARRIER_HZ) for t in starts]
    world.close()
    monkeypatch.setattr(world_module, "NOISE_THREAD_MIN_SAMPLES", 1 << 62)
    plain_world, _, _ = corridor_world()
    plain = [plain_world.receive("rx", t, n, fs, CARRIER_HZ) for t in starts]
    for a, b in zip(threaded, plain, strict=True):
        assert a.tobytes() == b.tobytes()
    # and the transmissions are really in them: the bare noise is other bits
    plain_world.transmissions.clear()
    bare = plain_world.receive("rx", starts[1], n, fs, CARRIER_HZ)
    assert bare.tobytes() != threaded[1].tobytes()


def test_noise_chunks_are_the_same_bits_whichever_thread_draws_them() -> None:
    world, fs, _ = corridor_world()
    n = 3 * NOISE_CHUNK_SAMPLES + 123  # four chunks, the last one short

    def drawn(how: str, dtype: type = np.complex64) -> np.ndarray:
        draw = _NoiseDraw(world, "rx", 12345, n, fs, dtype)
        if how == "first":
            draw.from_first()
        elif how == "last":
            draw.from_last()
        else:  # both ends at once, as the noise thread and the receiving thread share it
            with ThreadPoolExecutor(1) as pool:
                other = pool.submit(draw.from_first)
                draw.from_last()
                other.result()
        return draw.record

    first = drawn("first")
    assert drawn("last").tobytes() == first.tobytes()
    assert drawn("both").tobytes() == first.tobytes()
    assert np.array_equal(drawn("first", np.complex128), first.astype(np.complex128))
    # each chunk is its own draw, not a copy of its neighbour, and every sample was drawn
    m = NOISE_CHUNK_SAMPLES
    assert not np.array_equal(first[:1000], first[m : m + 1000])
    assert np.all(first != 0)
    power = np.mean(np.abs(first) ** 2)
    assert power == pytest.approx(world.noise_power_mw("rx", fs), rel=0.02)


def corridor_kernel(three_d: bool) -> _TapKernel:
    """The tap kernel of the corridor's image-method paths (LOS, reflections, lockers, diffuse
    wall patches) at 491.52 MS/s; ``three_d`` gives every path a random elevation either way
    (as the ray tracer's floor and ceiling bounces have) and spreads the azimuths over the
    whole circle, across the +/-180 deg wrap."""
    tx, rx = cart_antenna_positions((18.0, 1.0), 0.0, 0.6)
    paths = trace_paths(load_scenario("tampere_corridor"), tx, rx, carrier_hz=CARRIER_HZ)
    if three_d:
        rng = np.random.default_rng(11)
        n = len(paths)
        paths = dataclasses.replace(
            paths,
            aod_deg=rng.uniform(-180.0, 180.0, n),
            aoa_deg=rng.uniform(-180.0, 180.0, n),
            zod_deg=rng.uniform(-70.0, 70.0, n),
            zoa_deg=rng.uniform(-70.0, 70.0, n),
        )
    return _TapKernel.build(paths, 491.52e6, CARRIER_HZ)


@pytest.mark.parametrize("three_d", [False, True])
@pytest.mark.parametrize(("tx_deg", "rx_deg"), [(0.0, 0.0), (47.0, 40.0), (179.0, -178.5)])
def test_horn_taps_are_the_taps_of_both_patterns_on_every_path(
    three_d: bool, tx_deg: float, rx_deg: float
) -> None:
    kernel = corridor_kernel(three_d)
    tx = HornAntenna()  # the paper's PE9851A-20: 20 dBi, 17 deg, floor -30 dB
    rx = HornAntenna(15.0, 30.0, -25.0, elevation_beamwidth_3db_deg=45.0)
    paths = kernel.paths
    reference = kernel.taps(
        path_amplitudes(
            paths,
            tx_field=tx.field,
            rx_field=rx.field,
            tx_heading_deg=tx_deg,
            rx_heading_deg=rx_deg,
        )
    )
    got = kernel.horn_taps((tx, tx_deg), (rx, rx_deg))
    np.testing.assert_allclose(got, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
    # the main lobes matter: the taps with every path on both floors are other taps
    floors = kernel.taps(paths.gain * 10 ** ((tx.floor_sector()[2] + rx.floor_sector()[2]) / 20))
    assert np.abs(floors - reference).max() > 1e-3 * np.abs(reference).max()


@pytest.mark.parametrize("periodic", [True, False])
def test_horn_receive_equals_the_pattern_on_every_path(
    monkeypatch: pytest.MonkeyPatch, periodic: bool
) -> None:
    """World.receive between horns, through the main-lobe taps and through the patterns
    evaluated on every path (Node.floor_horn False), looped and written out."""
    wf = UplinkRadarWaveform(n_symbols=2, seed=3)
    fs, n = wf.sample_rate_hz, wf.n_samples

    def record() -> np.ndarray:
        world = World(load_scenario("tampere_corridor"), seed=5)
        tx, rx = cart_antenna_positions((31.0, 1.0), 20.0, 0.6)
        world.add_node("tx", tx, 35.0, antenna=HornAntenna())
        world.add_node("rx", rx, 28.0, antenna=HornAntenna(18.0, 22.0))
        x = wf.time_samples() * 1e-2
        world.transmit(
            "tx", 0.0, x if periodic else np.tile(x, 3), fs, CARRIER_HZ, periodic=periodic
        )
        return world.receive("rx", n / fs, n, fs, CARRIER_HZ, noise=False)

    fast = record()
    monkeypatch.setattr(Node, "floor_horn", lambda self: False)
    every_path = record()
    assert np.max(np.abs(every_path)) > 0
    # equal to rounding: the taps to 1e-15, the looped record to its complex64 transforms
    atol = (1e-6 if periodic else 1e-12) * np.max(np.abs(every_path))
    np.testing.assert_allclose(fast, every_path, rtol=0, atol=atol)


def test_a_complex64_record_is_the_complex128_record_to_float32_rounding() -> None:
    world, fs, period = corridor_world()
    n = period + 5000
    for noise in (True, False):
        wide = world.receive("rx", 0.3 * period / fs, n, fs, CARRIER_HZ, noise=noise)
        narrow = world.receive(
            "rx", 0.3 * period / fs, n, fs, CARRIER_HZ, noise=noise, dtype="complex64"
        )
        assert wide.dtype == np.complex128 and narrow.dtype == np.complex64
        # the same noise draws and transmissions: float32 rounding apart (a relative 6e-8
        # of each value, a few of the record's largest after the sums)
        np.testing.assert_allclose(narrow, wide, rtol=0, atol=1e-6 * np.abs(wide).max())
    with pytest.raises(world_module.SimulationError, match="complex128 or complex64"):
        world.receive("rx", 0.0, 100, fs, CARRIER_HZ, dtype="float64")


def test_the_tracer_builds_the_next_locations_kernel_and_the_record_is_the_same(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A ray-traced world builds the tap kernel of prefetched paths on its tracing thread (for
    the receivers' last sample rate and carrier), and the capture there takes it: the same
    record, bit for bit, as a world that builds it in the capture. The image method stands in
    for Sionna RT (World._raytrace), so this runs without it."""
    scenario = load_scenario("tampere_corridor")
    monkeypatch.setattr(
        World,
        "_raytrace",
        lambda self, tx, rx: trace_paths(scenario, tx, rx, carrier_hz=CARRIER_HZ, seed=self.seed),
    )
    wf = UplinkRadarWaveform(n_symbols=2, seed=3)
    fs, n = wf.sample_rate_hz, wf.n_samples
    here, there = (cart_antenna_positions((x, 1.0), 0.0, 0.6) for x in (20.0, 20.5))

    def world_at(pose: tuple[np.ndarray, np.ndarray]) -> World:
        world = World(scenario, seed=5, channel="raytrace")
        world.add_node("tx", pose[0], 10.0, antenna=HornAntenna())
        world.add_node("rx", pose[1], 10.0, antenna=HornAntenna())
        world.transmit("tx", 0.0, wf.time_samples() * 1e-2, fs, CARRIER_HZ, periodic=True)
        return world

    moving = world_at(here)
    moving.receive("rx", n / fs, n, fs, CARRIER_HZ)  # builds this location's kernel
    moving.prefetch_paths(*there)
    moving._traces[world_module._paths_key(*there)].result()  # traced, kernel built ahead
    ahead = next(iter(moving._kernels_ahead.values()))
    assert ahead.horns_ready and ahead.span[0] == fs and ahead.rf_hz == CARRIER_HZ
    moving.set_pose("tx", there[0])
    moving.set_pose("rx", there[1])
    moved = moving.receive("rx", 2 * n / fs, n, fs, CARRIER_HZ)
    assert moving._tap_kernel is ahead and not moving._kernels_ahead  # taken, not rebuilt
    fresh = world_at(there).receive("rx", 2 * n / fs, n, fs, CARRIER_HZ)
    assert moved.tobytes() == fresh.tobytes()
    moving.close()
