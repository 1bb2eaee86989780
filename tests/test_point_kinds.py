"""The kind of each smoothed map point (processing.point_kinds): static, specular or diffuse."""

from __future__ import annotations

import math

import numpy as np
import pytest
from builders import detection_at

from acquisition.scenario import load_scenario
from processing.detection import LocationScan
from processing.imm import ImmTracker
from processing.imm_smoother import smooth_tracks
from processing.point_kinds import classify_points, velocity_bearing_deg
from sims.channel import trace_paths
from sims.world import cart_antenna_positions

D_ANT_M = 0.6
ANGLE_STD_DEG, RANGE_STD_M = 10.0, 0.2  # VI-B's measurement std, the tracker's R
#: The footprint of a beam pointing 30 deg left of the cart on the north wall (y = 2 m):
#: where the strongest diffuse return of that beam comes from, 1.7 m ahead of the cart.
FOOTPRINT_BEARING_DEG = 30.0


#: The cart's x along y = 1 m: 36..56 m in 1 m steps, 1 s apart.
STRAIGHT_X_M = tuple(float(x) for x in range(36, 57))
#: The same with a stop: the cart stands at x = 41 m for one extra location.
STOPPING_X_M = (*STRAIGHT_X_M[:6], 41.0, *STRAIGHT_X_M[6:])


def _corridor_scans(
    seed: int, xs_m: tuple[float, ...] = STRAIGHT_X_M
) -> tuple[list[LocationScan], dict]:
    """A cart along y = 1 m (at ``xs_m``, 1 s apart) in the Tampere corridor.

    Detections of three returns with N(0, 0.2 m) range and N(0, 10 deg) bearing noise:
    the single-bounce specular point on the north wall and the point scatterer locker-E, both
    from the simulator's ray tracer, and the north wall's diffuse patch in the beam 30 deg to
    the left, which slides along the wall with the cart at that oblique bearing.
    """
    scenario = load_scenario("tampere_corridor")
    wall_names = [w.name for w in scenario.walls]
    rng = np.random.default_rng(seed)
    scans, label = [], {}
    for loc, x in enumerate(xs_m):
        ue = (float(x), 1.0)
        tx, rx = cart_antenna_positions(ue, 0.0, D_ANT_M)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        points = {}
        for i in range(len(paths)):
            if paths.kind[i] == "reflection" and wall_names[paths.wall_index[i][0]] == "north-4":
                points["specular"] = paths.interactions[i][0]
            elif paths.kind[i] == "scatterer" and paths.scatterer[i] == "locker-E":
                points["static"] = paths.interactions[i][0]
        slope = math.tan(math.radians(FOOTPRINT_BEARING_DEG))
        points["diffuse"] = np.array([x + (2.0 - ue[1]) / slope, 2.0])
        dets = []
        for name, point in points.items():
            rel = np.asarray(point) - np.asarray(ue)
            rho = math.hypot(*rel) + rng.normal(0.0, RANGE_STD_M)
            angle = math.degrees(math.atan2(rel[1], rel[0])) + rng.normal(0.0, ANGLE_STD_DEG)
            det = detection_at(ue, 0.0, rho, angle, rss_db=0.0, amplitude=0j)
            dets.append(det)
            label[det] = name
        scans.append(LocationScan(loc, float(loc), ue, 0.0, tuple(tx), tuple(rx), tuple(dets)))
    return scans, label


def _kinds_by_return(seed: int, xs_m: tuple[float, ...] = STRAIGHT_X_M) -> dict[str, list[str]]:
    """The kinds classify_points gives the smoothed points of each return (a point is named
    by the detection its track took at that location)."""
    scans, label = _corridor_scans(seed, xs_m)
    tracker = ImmTracker()
    for scan in scans:
        tracker.step(scan)
    smoothed = smooth_tracks(tracker.histories)
    kinds = classify_points(
        smoothed,
        {s.location: s.ue_xy_m for s in scans},
        sensor_time_s={s.location: s.time_s for s in scans},
        angle_std_deg=ANGLE_STD_DEG,
        gate_probability=0.99,
    )
    source = {
        (h.track_id, r.location): label[r.detection]
        for h in tracker.histories
        for r in h.records
        if r.detection is not None
    }
    by_return: dict[str, list[str]] = {"specular": [], "static": [], "diffuse": []}
    for est, kind in zip(smoothed, kinds, strict=True):
        name = source.get((est.track_id, est.location))
        if name is not None:
            by_return[name].append(kind)
    return by_return


def test_specular_static_and_sliding_diffuse_points_are_told_apart() -> None:
    """Over 10 noise draws, at least 80 % of each return's smoothed points get its kind (the
    misses are association swaps between the specular point and the patch 1.7 m from it)."""
    pooled: dict[str, list[str]] = {"specular": [], "static": [], "diffuse": []}
    for seed in range(10):
        for name, got in _kinds_by_return(seed).items():
            pooled[name] += got
    for name, got in pooled.items():
        assert len(got) >= 80, f"{name}: only {len(got)} smoothed points"
        share = got.count(name) / len(got)
        assert share >= 0.8, f"{name} points: {share:.2f} of them {name}"


def test_a_cart_that_stops_leaves_the_kinds_as_they_are() -> None:
    """While the cart stands still the sliding points stand still too (the tracker's
    cart-motion input brings their velocity to zero) and have no direction to test: they keep
    their track's kind instead of a random one. Measured over these 10 draws: 94 % / 100 % /
    97 % of the specular / static / diffuse points get their kind; without the rule only 25 %
    of the specular points do (one still record fails the whole track's test)."""
    pooled: dict[str, list[str]] = {"specular": [], "static": [], "diffuse": []}
    for seed in range(10):
        for name, got in _kinds_by_return(seed, STOPPING_X_M).items():
            pooled[name] += got
    for name, got in pooled.items():
        share = got.count(name) / len(got)
        assert share >= 0.8, f"{name} points: {share:.2f} of them {name}"


def test_velocity_bearing_angle_is_ninety_for_a_specular_point() -> None:
    # cart at the origin, wall y = 2 m: the specular point straight across moves along x
    assert velocity_bearing_deg((0.0, 2.0), (1.0, 0.0), (0.0, 0.0)) == pytest.approx(90.0)
    # a patch seen 45 deg ahead moving along the wall with the cart
    assert velocity_bearing_deg((2.0, 2.0), (1.0, 0.0), (0.0, 0.0)) == pytest.approx(45.0)
    assert velocity_bearing_deg((2.0, 2.0), (0.0, 0.0), (0.0, 0.0)) == 90.0


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="gate_probability"):
        classify_points([], {}, sensor_time_s={}, angle_std_deg=10.0, gate_probability=1.0)
    with pytest.raises(ValueError, match="angle_std_deg"):
        classify_points([], {}, sensor_time_s={}, angle_std_deg=0.0, gate_probability=0.99)
