"""The simulated VST's record: complex64 from the antenna port on, quantised as the ADC does.

``SimulatedVst.capture_volts`` asks the world for a complex64 record and scales it to LSBs in
one pass (sims.ni_sim.device). Its samples must be whole LSBs of the 14-bit ADC, within full
scale, and the same counts as quantising the complex128 record of the same capture, except
where float32 rounding (a relative 6e-8) decides a value lying that close to a rounding
boundary, and then by one LSB.
"""

from __future__ import annotations

import numpy as np

from acquisition.scenario import Scenario
from instruments.antennas import HornAntenna
from sims.ni_sim.device import VOLTS_PER_SQRT_MW, SimulatedVst
from sims.world import World

RATE_HZ = 245.76e6
N = 200_000


def _vst(reference_level_dbm: float) -> tuple[SimulatedVst, World]:
    world = World(Scenario(name="free"), carrier_hz=28e9, seed=3)
    world.add_node("tx", (0.0, 0.0), 0.0, antenna=HornAntenna())
    world.add_node("rx", (2.0, 0.0), 180.0, antenna=HornAntenna())
    vst = SimulatedVst("RecordVST", world=world, tx_node="tx", rx_node="rx", rf_band_hz=None)
    return vst, world


def test_the_record_is_whole_lsbs_and_the_complex128_counts() -> None:
    reference_level_dbm = -40.0  # full scale 40 dB over the receiver noise (kT fs F, 8 dB)
    vst, world = _vst(reference_level_dbm)
    record = vst.capture_volts(1e-3, N, RATE_HZ, 3.5e9, reference_level_dbm)
    assert record.dtype == np.complex64
    full_scale = vst.full_scale_volts(reference_level_dbm)
    lsb = full_scale / 2.0 ** (vst.adc_bits - 1)
    counts = record.view(np.float32).astype(np.float64) / lsb
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-3)  # whole LSBs
    assert np.abs(record).max() <= full_scale * (1 + 1e-6)
    assert 10 < np.std(counts) < 200  # the noise (some 50 LSB rms), not an empty record
    wide = world.receive("rx", 1e-3, N, RATE_HZ, 3.5e9)  # the same capture in complex128
    expected = np.round(wide.view(np.float64) * VOLTS_PER_SQRT_MW / lsb)
    moved = np.round(counts) - expected
    assert np.abs(moved).max() <= 1  # float32 rounding moves a count by one LSB at most
    assert np.count_nonzero(moved) <= 1e-4 * moved.size  # and only next to a boundary


def test_an_envelope_over_full_scale_is_clipped_to_it() -> None:
    reference_level_dbm = -100.0  # far below the noise: the envelope is clipped everywhere
    vst, _ = _vst(reference_level_dbm)
    record = vst.capture_volts(1e-3, 10_000, RATE_HZ, 3.5e9, reference_level_dbm)
    full_scale = vst.full_scale_volts(reference_level_dbm)
    lsb = full_scale / 2.0 ** (vst.adc_bits - 1)
    magnitude = np.abs(record.astype(np.complex128))
    assert magnitude.max() <= full_scale + lsb  # clipped, then rounded to whole LSBs
    assert np.median(magnitude) > full_scale - 2 * lsb  # held at full scale
