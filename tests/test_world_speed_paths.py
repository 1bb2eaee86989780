"""The simulated receiver's speed paths change no sample (sims.world, issue 15).

A long record's noise is drawn on the world's noise thread while the channel is worked out, and
a looped waveform's circular response is added to the record block by block instead of being
laid out first. Both must give the same bits as the plain way: the noise drawn where it is
asked for, and the period laid out end to end and added slice by slice.
"""

from __future__ import annotations

import numpy as np
import pytest

import sims.world as world_module
from acquisition.nr import UplinkRadarWaveform
from acquisition.scenario import load_scenario
from instruments.antennas import HornAntenna, cart_antenna_positions
from sims.world import World, _add_period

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
