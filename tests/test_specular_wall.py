"""Specular points placed on their wall (processing.specular_wall)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from builders import detection_at

from acquisition.scenario import load_scenario
from processing.detection import LocationScan
from processing.imm import ImmTracker
from processing.imm_smoother import smooth_tracks
from processing.point_kinds import classify_points
from processing.specular_wall import on_wall_lines, wall_line
from sims.channel import trace_paths
from sims.world import cart_antenna_positions

D_ANT_M = 0.6
ANGLE_STD_DEG, RANGE_STD_M = 10.0, 0.2  # VI-B's measurement std


def test_wall_line_is_the_line_the_points_lie_on() -> None:
    xs = np.linspace(0.0, 5.0, 6)
    pts = np.column_stack([xs, 2.0 + 0.5 * xs])  # y = 2 + x / 2
    covs = np.repeat(0.01 * np.eye(2)[None], len(xs), axis=0)
    n, d0 = wall_line(pts, covs)
    np.testing.assert_allclose(pts @ n, d0, atol=1e-12)
    assert wall_line(pts[:1], covs[:1]) is None  # one point has no direction
    # points that all sit within their own std of one place have none either
    assert wall_line(np.array([[1.0, 1.0], [1.01, 1.0], [1.0, 1.01]]), covs[:3]) is None


def _north_wall_run(seed: int) -> tuple[list, dict, dict]:
    """The Tampere corridor's north wall specular point (ray-traced) seen from a cart along
    y = 1 m, x = 36..50 m, with VI-B's noise, plus the diffuse patch 30 deg to the left that
    the gate sometimes takes; returns the smoothed points, their kinds and the truth."""
    scenario = load_scenario("tampere_corridor")
    walls = [w.name for w in scenario.walls]
    rng = np.random.default_rng(seed)
    scans, truth = [], {}
    for loc, x in enumerate(np.arange(36.0, 51.0, 1.0)):
        ue = (float(x), 1.0)
        tx, rx = cart_antenna_positions(ue, 0.0, D_ANT_M)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        (i,) = [
            i
            for i in range(len(paths))
            if paths.kind[i] == "reflection" and walls[paths.wall_index[i][0]] == "north-4"
        ]
        truth[loc] = paths.interactions[i][0]
        dets = []
        for point in (truth[loc], np.array([x + 1.0 / math.tan(math.radians(30.0)), 2.0])):
            rel = np.asarray(point) - np.asarray(ue)
            rho = math.hypot(*rel) + rng.normal(0.0, RANGE_STD_M)
            angle = math.degrees(math.atan2(rel[1], rel[0])) + rng.normal(0.0, ANGLE_STD_DEG)
            dets.append(detection_at(ue, 0.0, rho, angle, rss_db=0.0, amplitude=0j))
        scans.append(LocationScan(loc, float(loc), ue, 0.0, tuple(tx), tuple(rx), tuple(dets)))
    tracker = ImmTracker()
    for scan in scans:
        tracker.step(scan)
    smoothed = smooth_tracks(tracker.histories)
    xy = {s.location: s.ue_xy_m for s in scans}
    kinds = classify_points(
        smoothed,
        xy,
        sensor_time_s={s.location: s.time_s for s in scans},
        angle_std_deg=ANGLE_STD_DEG,
        range_std_m=RANGE_STD_M,
        gate_probability=0.99,
    )
    return smoothed, kinds, truth | {"xy": xy}


def test_specular_points_on_their_wall_line_are_nearer_the_truth() -> None:
    """Placed at the foot of the perpendicular from the cart onto their track's wall line,
    the north wall's specular points are nearer the ray tracer's specular points than the
    smoother left them (over 10 noise draws, RMS over the points within 1 m of the truth),
    and every moved point lies on its line straight across from the cart. Measured: RMS
    0.184 m -> 0.073 m over 125 points."""
    before, after = [], []
    for seed in range(10):
        smoothed, kinds, truth = _north_wall_run(seed)
        placed = on_wall_lines(smoothed, kinds, truth["xy"])
        for old, new, kind in zip(smoothed, placed, kinds, strict=True):
            t = truth[old.location]
            if kind != "specular" or np.linalg.norm(old.position_m - t) > 1.0:
                assert kind == "specular" or new is old  # only specular points move
                continue
            before.append(float(np.linalg.norm(old.position_m - t)))
            after.append(float(np.linalg.norm(new.position_m - t)))
            if new is not old:  # straight across: the wall is y = 2, the foot at the cart's x
                assert new.position_m[0] == pytest.approx(truth["xy"][old.location][0], abs=0.2)
    assert len(before) >= 80
    rms = {k: math.sqrt(np.mean(np.square(v))) for k, v in (("before", before), ("after", after))}
    assert rms["after"] < 0.8 * rms["before"], rms
