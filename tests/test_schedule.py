"""Beam schedules and campaign plans: the SSB sweep order and timing of the SLAM paper (II-B,
III-B, III-C), GPIO words that decode back to the right beam, the sweep verified in simulated
I/Q through the free-space world, and plans that count, name and check a campaign."""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from acquisition.config import GpioPinMap, load_config, parse_config
from acquisition.nr import Numerology, ofdm_demodulate, ssb_grid
from acquisition.plan import (
    MoveCart,
    Orient,
    PointHorns,
    SweepCapture,
    build_plan,
)
from acquisition.scenario import Scenario
from acquisition.schedule import (
    TABLE_I_ORIENTATIONS,
    TABLE_II_ORIENTATIONS,
    paper_orientations,
    ssb_sweep,
)
from acquisition.ssb_waveform import ssb_burst_waveform
from instruments.codebook import DftCodebook
from sims.world import World

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
NUM = Numerology(120, 1024)
FS = 122.88e6
FC = 28e9
C_M_S = 299_792_458.0

# TS 38.211 5.3.1 at FFT 1024, 120 kHz (mu = 3): N_u = 1024, normal CP 144*64*2^-3 Tc = 72
# samples, long CP (l = 0, 56 of each subframe) 16*64 Tc = 64 samples more; 1 ms = 122880.
N_U, CP, CP_EXTRA, SUBFRAME = 1024, 72, 64, 122_880


def symbol_start(frame_symbol: int) -> int:
    """First CP sample of a frame symbol, straight from the TS 38.211 numbers above."""
    subframe, l = divmod(frame_symbol, 112)
    return subframe * SUBFRAME + l * (N_U + CP) + math.ceil(l / 56) * CP_EXTRA


def paper_ssb_symbol(k: int) -> int:
    """SLAM paper III-C: two SSBs per slot from symbols 2 and 8, slots of subframes 0-3."""
    return 14 * (k // 2) + (2, 8)[k % 2]


def case_d_ssb_symbol(k: int) -> int:
    """TS 38.213 4.1 case D: {4, 8, 16, 20} + 28 n, n = 0-3, 5-8, 10-13, 15-18."""
    n = [0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 13, 15, 16, 17, 18][k // 4]
    return (4, 8, 16, 20)[k % 4] + 28 * n


SSB_SYMBOL = {"paper": paper_ssb_symbol, "case_d": case_d_ssb_symbol}


def ssb_bounds(pattern: str) -> tuple[np.ndarray, np.ndarray]:
    first = [SSB_SYMBOL[pattern](k) for k in range(64)]
    return np.array([symbol_start(s) for s in first]), np.array(
        [symbol_start(s + 4) for s in first]
    )


def sweep_for(pattern: str, **kw):
    return ssb_sweep(NUM, pattern, on_short_gap="clip" if pattern == "case_d" else "error", **kw)


def decode(word: int, pins: GpioPinMap) -> tuple[int, int, int]:
    """(beam, tx bit, latch bit) read back from a GPIO word, pin by pin."""
    beam = sum(((word >> pin) & 1) << i for i, pin in enumerate(pins.beam_bits))
    return beam, (word >> pins.tx_rx) & 1, (word >> pins.latch) & 1


# ----------------------------------------------------------------------------- sweep order


@pytest.mark.parametrize("pattern", ["paper", "case_d"])
def test_beam_pairs_follow_the_paper_order_and_are_all_distinct(pattern: str) -> None:
    sweep = sweep_for(pattern)
    k = np.arange(64)
    np.testing.assert_array_equal(sweep.ssb_index, k)
    # II-B2: UE beam 0 held while the PA sends its 8 beams, then UE beams 1..7
    np.testing.assert_array_equal(sweep.bs_beam, k % 8)
    np.testing.assert_array_equal(sweep.ue_beam, k // 8)
    assert len(set(zip(sweep.bs_beam.tolist(), sweep.ue_beam.tolist(), strict=True))) == 64
    start, end = ssb_bounds(pattern)
    np.testing.assert_array_equal(sweep.start_sample, start)
    np.testing.assert_array_equal(sweep.end_sample, end)
    np.testing.assert_allclose(sweep.start_offset_s, start / FS, rtol=0, atol=1e-15)


def test_paper_pattern_switches_exactly_one_guard_before_each_ssb_and_after_the_previous() -> None:
    sweep = sweep_for("paper")
    start, end = ssb_bounds("paper")
    prev_end = np.roll(end, 1)
    prev_end[0] -= 10 * SUBFRAME  # SSB 63 of the previous frame
    g = sweep.guard_samples
    assert np.all(sweep.switch_sample == start - g)
    assert np.all(sweep.switch_sample >= prev_end)  # never during the previous SSB
    # the < 300 ns switching transient [III-B] is over before the SSB's first sample
    assert g / FS >= 300e-9 and (g - 1) / FS < 300e-9  # 37 samples: the smallest such guard
    np.testing.assert_array_equal(sweep.transient_in_cp_samples, 0)


def test_case_d_back_to_back_ssbs_refuse_a_guard_or_switch_inside_the_cyclic_prefix() -> None:
    start, end = ssb_bounds("case_d")
    # blocks at symbols 4 and 8 (and 16 and 20) touch: zero samples between them
    adjacent = np.flatnonzero(start[1:] == end[:-1]) + 1
    assert adjacent.size == 32 and set(adjacent % 4) == {1, 3}
    with pytest.raises(ValueError, match=r"before SSB 1 .*0 samples after SSB 0 ends"):
        ssb_sweep(NUM, "case_d", guard_samples=40)
    zero_guard = ssb_sweep(NUM, "case_d", guard_samples=0)
    np.testing.assert_array_equal(zero_guard.switch_sample, start)

    sweep = ssb_sweep(NUM, "case_d", guard_samples=40, on_short_gap="clip")
    prev_end = np.roll(end, 1)
    prev_end[0] -= 10 * SUBFRAME
    assert np.all(sweep.switch_sample >= prev_end)
    assert np.all((sweep.switch_sample >= start - 40) & (sweep.switch_sample <= start))
    spaced = np.setdiff1d(np.arange(64), adjacent)
    np.testing.assert_array_equal(sweep.switch_sample[spaced], start[spaced] - 40)
    np.testing.assert_array_equal(sweep.switch_sample[adjacent], start[adjacent])
    # there the 37-sample transient must end inside the 72-sample CP of the PSS symbol
    assert np.all(sweep.switch_sample[adjacent] + 37 <= start[adjacent] + CP)


@pytest.mark.parametrize("pattern", ["paper", "case_d"])
def test_gpio_writes_latch_the_right_beam_and_direction_inside_the_guard(pattern: str) -> None:
    bs_pins = GpioPinMap(beam_bits=[5, 2, 7], tx_rx=0, latch=9)
    ue_pins = GpioPinMap(beam_bits=[1, 0, 6], tx_rx=11, latch=3)
    sweep = sweep_for(pattern, bs_pins=bs_pins, ue_pins=ue_pins)
    start, end = ssb_bounds(pattern)
    t0 = 0.25
    for side, pins, tx_bit in (("bs", bs_pins, 1), ("ue", ue_pins, 0)):
        writes = sweep.gpio_events(t0, side)
        times = np.array([t for t, _ in writes])
        assert np.all(np.diff(times) > 0)
        decoded = [decode(w, pins) for _, w in writes]
        used = sum(1 << p for p in [*pins.beam_bits, pins.tx_rx, pins.latch])
        assert all(w & ~used == 0 for _, w in writes)
        assert all(tx == tx_bit for _, tx, _ in decoded)  # TX high at the BS, low at the UE
        latch = [lt for _, _, lt in decoded]
        assert latch == [0, 1] * ((len(writes) - 1) // 2) + [0]  # a rising edge per change
        edges = np.flatnonzero(np.diff(latch) == 1) + 1
        # data word (strobe low) set up >= 100 ns before its edge, with the same beam
        assert all(decoded[e - 1][0] == decoded[e][0] for e in edges)
        assert np.all(times[edges] - times[edges - 1] >= 100e-9 - 1e-12)
        edge_samples = np.rint((times[edges] - t0) * FS).astype(int)
        ssb = np.searchsorted(start, edge_samples)  # the SSB each edge is for
        beams = np.array([decoded[e][0] for e in edges])
        expected = ssb % 8 if side == "bs" else ssb // 8
        np.testing.assert_array_equal(beams, expected)
        assert ssb.size == (64 if side == "bs" else 8)
        lo = np.maximum(start[ssb] - sweep.guard_samples, np.r_[-1 << 40, end][ssb])
        assert np.all((edge_samples >= lo) & (edge_samples <= start[ssb]))
        if pattern == "paper":
            assert np.all(edge_samples < start[ssb])
        np.testing.assert_allclose(
            times[edges], [t for t, _ in sweep.events(t0, side)], rtol=0, atol=1e-12
        )


def test_events_merge_repeated_beams_and_repeat_every_frame() -> None:
    sweep = sweep_for("paper")
    start, _ = ssb_bounds("paper")
    g = sweep.guard_samples
    ue = sweep.events(1.0, "ue", n_frames=2)
    bs = sweep.events(1.0, "bs", n_frames=2)
    assert [b for _, b in ue] == list(range(8)) * 2
    assert [b for _, b in bs] == list(range(8)) * 16
    ue_t = np.array([t for t, _ in ue])
    expected = 1.0 + (np.r_[start[::8], start[::8] + 10 * SUBFRAME] - g) / FS
    np.testing.assert_allclose(ue_t, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ue_t[8:] - ue_t[:8], 10e-3, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- simulated I/Q


def test_ssb_burst_waveform_places_each_block_at_its_ssb_index() -> None:
    x = ssb_burst_waveform(NUM, "paper", n_id_cell=7)
    start, end = ssb_bounds("paper")
    assert x.size == 10 * SUBFRAME
    inside = np.zeros(x.size, dtype=bool)
    for s, e in zip(start, end, strict=True):
        inside[s:e] = True
    assert np.all(x[~inside] == 0)
    for k in (0, 13, 63):  # the PBCH DM-RS differs with the SSB index (TS 38.211 7.4.1.4.1)
        grid = ofdm_demodulate(x[start[k] :], NUM, 4, 240, first_symbol=paper_ssb_symbol(k))
        expected = ssb_grid(7, k)
        known = expected != 0
        np.testing.assert_allclose(grid[known], expected[known], atol=1e-9)


def test_sweep_in_simulated_iq_follows_both_beam_patterns_for_every_ssb() -> None:
    """Free space, one LOS path: SSB k arrives with |g_bs(k mod 8, AoD)|^2 |g_ue(k div 8, AoA)|^2
    times the Friis gain, if and only if the schedule switched the right beams at the right
    samples on both nodes."""
    cb_bs, cb_ue = DftCodebook(), DftCodebook()
    d_m = 2 * C_M_S / FS  # a delay of exactly 2 samples: the sinc delay filter is a pure shift
    aod_array_deg, aoa_array_deg = 104.0, 66.0  # array angles (eq. 7 convention, 90 = broadside)
    world = World(Scenario(name="free", walls=[], scatterers=[]), carrier_hz=FC, seed=1)
    # heading = broadside azimuth; LOS leaves the BS at azimuth 0 and reaches the UE from 180
    world.add_node("bs", (0.0, 0.0), -(aod_array_deg - 90.0), codebook=cb_bs)
    world.add_node("ue", (d_m, 0.0), 180.0 - (aoa_array_deg - 90.0), codebook=cb_ue)
    sweep = sweep_for("paper")
    t0 = 2e-3
    for side in ("bs", "ue"):
        for t, beam in sweep.events(t0, side):
            world.set_beam(side, t, beam)
    x = ssb_burst_waveform(NUM, "paper", n_id_cell=1)
    world.transmit("bs", t0, x, FS, FC)
    start, end = ssb_bounds("paper")
    n = int(end[-1]) + 64
    y = world.receive("ue", t0, n, FS, FC, noise=False)
    e_tx = np.array([np.sum(np.abs(x[s:e]) ** 2) for s, e in zip(start, end, strict=True)])
    e_rx = np.array(
        [np.sum(np.abs(y[s + 2 : e + 2]) ** 2) for s, e in zip(start, end, strict=True)]
    )
    k = np.arange(64)
    g_bs = np.array([abs(cb_bs.pattern(b, aod_array_deg)) ** 2 for b in range(8)])
    g_ue = np.array([abs(cb_ue.pattern(b, aoa_array_deg)) ** 2 for b in range(8)])
    friis = (C_M_S / FC / (4 * math.pi * d_m)) ** 2
    predicted_db = 10 * np.log10(friis * g_bs[k % 8] * g_ue[k // 8])
    measured_db = 10 * np.log10(e_rx / e_tx)
    assert np.ptp(predicted_db) > 20.0  # the beams really differ across the sweep
    np.testing.assert_allclose(measured_db, predicted_db, rtol=0, atol=0.05)
    best = int(np.argmax(e_rx))
    nearest_bs = int(np.argmin(np.abs(cb_bs.directions_deg() - aod_array_deg)))
    nearest_ue = int(np.argmin(np.abs(cb_ue.directions_deg() - aoa_array_deg)))
    assert (best % 8, best // 8) == (nearest_bs, nearest_ue) == (1, 6)


# ----------------------------------------------------------------------------- orientations


def test_paper_tables_give_four_pairs_per_hall_point_and_three_per_corridor_point() -> None:
    def at(table, point: int) -> list[tuple[float, float]]:
        return [
            (o.ue_deg, o.bs_deg)
            for o in table
            if o.points is None or o.points[0] <= point <= o.points[1]
        ]

    assert at(TABLE_I_ORIENTATIONS, 1) == [(0, 0), (90, 90), (180, 153.4), (-45, 135)]
    assert at(TABLE_I_ORIENTATIONS, 50) == [(0, 0), (90, 90), (180, 180), (45, 225)]
    assert all(len(at(TABLE_I_ORIENTATIONS, p)) == 4 for p in range(1, 51))
    assert at(TABLE_II_ORIENTATIONS, 10) == [(-26.6, 0), (225, 153.4), (-26.6, 243.4)]
    assert at(TABLE_II_ORIENTATIONS, 11) == [(0, 0), (180, 180), (180, 0)]
    assert all(len(at(TABLE_II_ORIENTATIONS, p)) == 3 for p in range(1, 66))
    hall = load_config(CONFIGS / "hall_slam_dry_run.yaml")
    assert [(o.ue_deg, o.bs_deg, o.points) for o in hall.plan.orientations] == [
        (o.ue_deg, o.bs_deg, o.points) for o in paper_orientations("I")
    ]


# ----------------------------------------------------------------------------- plans


def test_monostatic_plan_counts_names_and_sizes_its_captures() -> None:
    plan = build_plan(load_config(CONFIGS / "corridor_dry_run.yaml"))
    assert plan.count("move_cart") == 11 and plan.count(MoveCart) == 11
    assert plan.count(PointHorns) == 11 * 21
    captures = plan.captures()
    assert len(captures) == 11 * 21
    # M = 28 symbols at FFT 4096, 120 kHz: 28 (4096 + 288) + 256 samples (one long CP)
    assert {c.n_samples for c in captures} == {28 * (4096 + 288) + 256}
    assert captures[0].n_samples / captures[0].sample_rate_hz == pytest.approx(0.25e-3, rel=2e-3)
    c = next(c for c in captures if (c.location_index, c.direction_index) == (7, 12))
    assert c.capture_id == "loc007_dir012" and c.direction_deg == -50 + 12 * 5
    assert c.position_m == (33.0, 1.0)
    # each capture is preceded by the horns pointed at its direction (mount offset 180)
    i = plan.steps.index(c)
    assert plan[i - 1] == PointHorns(10.0, 190.0, 190.0, 7, 12)
    assert isinstance(plan[0], MoveCart) and plan[0].needs_person
    assert plan.check() == []
    text = plan.describe()
    assert "231" in text and "loc010_dir020" in text and len(text.splitlines()) <= 12


def test_bistatic_plan_counts_table_i_sweeps_with_stable_unique_ids() -> None:
    path = CONFIGS / "hall_slam_dry_run.yaml"
    plan, again = build_plan(load_config(path)), build_plan(load_config(path))
    ids = [c.capture_id for c in plan.captures()]
    assert len(ids) == 10 * 4 == plan.count(SweepCapture) == plan.count("orient")
    assert len(set(ids)) == len(ids)
    assert ids == [c.capture_id for c in again.captures()]
    assert all(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", i) for i in ids)
    c = next(c for c in plan.captures() if (c.point_index, c.orientation_index) == (3, 2))
    assert c.capture_id == "a_p003_o2" and (c.ue_deg, c.bs_deg) == (180.0, 153.4)
    assert c.n_samples == 1_228_800  # one 10 ms frame at 122.88 MS/s
    orient = plan[plan.steps.index(c) - 1]
    assert isinstance(orient, Orient)
    assert (orient.bs_azimuth_deg, orient.ue_azimuth_deg) == (153.4 + 90.0, 180.0)
    assert plan.check() == []
    multi = build_plan(load_config(CONFIGS / "hall_multi_ue_dry_run.yaml"))
    multi_ids = [c.capture_id for c in multi.captures()]
    assert len(multi_ids) == len(set(multi_ids)) == 3 * 10 * 4


def raw(name: str) -> dict:
    return yaml.safe_load((CONFIGS / name).read_text())


def test_check_names_each_rotator_target_outside_the_limits() -> None:
    data = copy.deepcopy(raw("corridor_dry_run.yaml"))
    data["instruments"]["rotator_tx"]["limits_deg"] = [150.0, 210.0]  # +-30 deg about forward
    plan = build_plan(parse_config(data))
    problems = plan.check()
    assert len(problems) == 11 * 8  # -50..-35 and 35..50 at every location
    for p in problems:
        step = plan[p.step_index]
        assert isinstance(step, PointHorns) and abs(step.direction_deg) > 30
        assert (
            "rotator_tx" in str(p) and "[150, 210]" in str(p) and f"step {p.step_index}" in str(p)
        )

    data = copy.deepcopy(raw("hall_slam_dry_run.yaml"))
    data["instruments"]["bs_rotator"]["limits_deg"] = [0.0, 200.0]
    problems = build_plan(parse_config(data)).check()
    # BS targets alpha + 90: 90 and 180 fit, 243.4 (O3) and 225 (O4) do not, at all 10 points
    assert len(problems) == 20 and all("bs_rotator" in str(p) for p in problems)


def test_check_reports_a_guard_shorter_than_the_switching_time_or_unschedulable() -> None:
    data = copy.deepcopy(raw("hall_slam_dry_run.yaml"))
    data["waveform"]["guard_samples"] = 32
    problems = [str(p) for p in build_plan(parse_config(data)).check()]
    assert len(problems) == 1 and "guard_samples=32" in problems[0] and "37" in problems[0]
    data["waveform"].update(burst_pattern="case_d", guard_samples=40, on_short_gap="error")
    problems = [str(p) for p in build_plan(parse_config(data)).check()]
    assert len(problems) == 1 and "case_d" in problems[0]
    # by default back-to-back case D blocks switch at the previous block's end (in the CP)
    data["waveform"]["on_short_gap"] = "clip"
    assert build_plan(parse_config(data)).check() == []


def test_bad_input_is_refused_with_a_message_naming_it() -> None:
    with pytest.raises(ValueError, match="64"):
        ssb_sweep(NUM, "paper", n_bs_beams=4)
    with pytest.raises(ValueError, match="side"):
        sweep_for("paper").events(0.0, "gnb")
    with pytest.raises(ValueError, match="pattern"):
        ssb_sweep(NUM, "case_b")
    with pytest.raises(TypeError, match="campaign"):
        build_plan({"kind": "monostatic"})
    data = copy.deepcopy(raw("hall_slam_dry_run.yaml"))
    data["plan"]["ue_tracks"][0]["name"] = "track a/1"
    with pytest.raises(ValueError, match="track a/1"):
        build_plan(parse_config(data))
