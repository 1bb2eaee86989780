"""The kind of each smoothed map point (processing.point_kinds): static, specular or diffuse."""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Callable

import numpy as np
import pytest
from builders import detection_at

from acquisition.scenario import load_scenario
from processing.detection import LocationScan
from processing.imm import ImmTracker
from processing.imm_smoother import smooth_tracks
from processing.point_kinds import cart_speeds_m_s, classify_points, velocity_bearing_deg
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


def _classified(scans: list[LocationScan], label: dict) -> list[tuple[str, int, str]]:
    """Track and smooth ``scans`` and classify the smoothed points: (return, location, kind)
    of each point whose track took a detection there (named by ``label``)."""
    tracker = ImmTracker()
    for scan in scans:
        tracker.step(scan)
    smoothed = smooth_tracks(tracker.histories)
    kinds = classify_points(
        smoothed,
        {s.location: s.ue_xy_m for s in scans},
        sensor_time_s={s.location: s.time_s for s in scans},
        angle_std_deg=ANGLE_STD_DEG,
        range_std_m=RANGE_STD_M,
        gate_probability=0.99,
    )
    source = {
        (h.track_id, r.location): label[r.detection]
        for h in tracker.histories
        for r in h.records
        if r.detection is not None
    }
    out = []
    for est, kind in zip(smoothed, kinds, strict=True):
        name = source.get((est.track_id, est.location))
        if name is not None:
            out.append((name, est.location, kind))
    return out


def _with_fixed_return(
    scans: list[LocationScan], label: dict, name: str, xy_m: tuple[float, float], seed: int
) -> list[LocationScan]:
    """``scans`` with one more detection per location: a return fixed at ``xy_m``, with VI-B's
    measurement noise, labelled ``name``."""
    rng = np.random.default_rng([seed, len(name)])
    out = []
    for scan in scans:
        rel = np.asarray(xy_m) - np.asarray(scan.ue_xy_m)
        rho = math.hypot(*rel) + rng.normal(0.0, RANGE_STD_M)
        angle = math.degrees(math.atan2(rel[1], rel[0])) + rng.normal(0.0, ANGLE_STD_DEG)
        det = detection_at(scan.ue_xy_m, 0.0, rho, angle, rss_db=0.0, amplitude=0j)
        label[det] = name
        out.append(dataclasses.replace(scan, detections=(*scan.detections, det)))
    return out


def _kinds_by_return(seed: int, xs_m: tuple[float, ...] = STRAIGHT_X_M) -> dict[str, list[str]]:
    """The kinds classify_points gives the smoothed points of each return (a point is named
    by the detection its track took at that location)."""
    by_return: dict[str, list[str]] = {"specular": [], "static": [], "diffuse": []}
    for name, _, kind in _classified(*_corridor_scans(seed, xs_m)):
        by_return[name].append(kind)
    return by_return


def _assert_kinds_over_draws(run: Callable[[int], dict[str, list[str]]]) -> None:
    """Over 10 noise draws of ``run``, at least 80 % of each return's (>= 80) smoothed points
    get the kind the return is named after."""
    pooled: dict[str, list[str]] = defaultdict(list)
    for seed in range(10):
        for name, got in run(seed).items():
            pooled[name] += got
    for name, got in pooled.items():
        assert len(got) >= 80, f"{name}: only {len(got)} smoothed points"
        share = got.count(name) / len(got)
        assert share >= 0.8, f"{name} points: {share:.2f} of them {name}"


def test_specular_static_and_sliding_diffuse_points_are_told_apart() -> None:
    """Over 10 noise draws, at least 80 % of each return's smoothed points get its kind (the
    misses are association swaps between the specular point and the patch 1.7 m from it)."""
    _assert_kinds_over_draws(_kinds_by_return)


def test_a_cart_that_stops_leaves_the_kinds_as_they_are() -> None:
    """While the cart stands still the sliding points stand still too (the tracker's
    cart-motion input brings their velocity to zero) and have no direction to test: they keep
    their track's kind instead of a random one. Measured over these 10 draws: 94 % / 100 % /
    97 % of the specular / static / diffuse points get their kind; without the rule only 25 %
    of the specular points do (one still record fails the whole track's test)."""
    _assert_kinds_over_draws(lambda seed: _kinds_by_return(seed, STOPPING_X_M))


def test_velocity_bearing_angle_is_ninety_for_a_specular_point() -> None:
    # cart at the origin, wall y = 2 m: the specular point straight across moves along x
    assert velocity_bearing_deg((0.0, 2.0), (1.0, 0.0), (0.0, 0.0)) == pytest.approx(90.0)
    # a patch seen 45 deg ahead moving along the wall with the cart
    assert velocity_bearing_deg((2.0, 2.0), (1.0, 0.0), (0.0, 0.0)) == pytest.approx(45.0)
    assert velocity_bearing_deg((2.0, 2.0), (0.0, 0.0), (0.0, 0.0)) == 90.0


def test_cart_speed_of_a_location_is_the_larger_of_its_two_intervals() -> None:
    xy, t = {0: (0.0, 0.0), 1: (1.0, 0.0), 2: (1.0, 0.0)}, {0: 0.0, 1: 2.0, 2: 3.0}
    assert cart_speeds_m_s(xy, t) == {0: 0.5, 1: 0.5, 2: 0.0}
    with pytest.raises(ValueError, match="must increase"):
        cart_speeds_m_s({0: (0.0, 0.0), 1: (1.0, 0.0)}, {0: 1.0, 1: 1.0})
    with pytest.raises(ValueError, match="same locations"):
        cart_speeds_m_s({0: (0.0, 0.0)}, {1: 0.0})


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="gate_probability"):
        classify_points(
            [], {}, sensor_time_s={}, angle_std_deg=10.0, range_std_m=0.2, gate_probability=1.0
        )
    with pytest.raises(ValueError, match="angle_std_deg"):
        classify_points(
            [], {}, sensor_time_s={}, angle_std_deg=0.0, range_std_m=0.2, gate_probability=0.99
        )


#: A return fixed on the north wall's plane (y = 2 m): an edge or a fixture flush with it.
WALL_EDGE_XY_M = (46.0, 2.0)


def _edge_run(seed: int) -> dict[str, list[tuple[float, str]]]:
    """The corridor run with the north wall's specular point, locker-E and a static return on
    the wall's plane at WALL_EDGE_XY_M (the diffuse patch left out); each return's (cart-to-edge
    distance along the wall, kind) of its smoothed points."""
    scans, label = _corridor_scans(seed)
    scans = [
        dataclasses.replace(s, detections=tuple(d for d in s.detections if label[d] != "diffuse"))
        for s in scans
    ]
    scans = _with_fixed_return(scans, label, "edge", WALL_EDGE_XY_M, seed)
    x_of = {s.location: s.ue_xy_m[0] for s in scans}
    out: dict[str, list[tuple[float, str]]] = {"specular": [], "static": [], "edge": []}
    for name, location, kind in _classified(scans, label):
        out[name].append((abs(x_of[location] - WALL_EDGE_XY_M[0]), kind))
    return out


def test_a_return_on_a_specular_points_wall_is_that_walls_not_a_point_target() -> None:
    """A static return on the north wall's plane, seen while the cart passes it, lies on the
    line through the wall's specular point perpendicular to its bearing: 1 m along the wall
    from the specular point (the cart 1 m from the wall; the line known to the range
    accuracy there) it is the wall's return, not a point target; the specular point itself
    and locker-E (0.45 m in front of the south wall, whose specular point is not tracked
    here) keep their kinds. From 3 m along the wall the line's tilt error is too large to
    tell and the edge stays static. (Straight across, at 0 m, the edge is the specular
    point.) Measured over these 10 draws: 18 / 18 diffuse at 1 m, 7 / 20 at 2 m, none from
    3 m on; 179 / 206 specular and 198 / 205 static points keep their kinds."""
    near: list[str] = []  # 1 m along the wall
    far: list[str] = []  # 3 m and more
    others: dict[str, list[str]] = {"specular": [], "static": []}
    for seed in range(10):
        out = _edge_run(seed)
        for along_m, kind in out["edge"]:
            (near if 0.5 < along_m <= 1.5 else far if along_m >= 3.0 else []).append(kind)
        for name in others:
            others[name] += [kind for _, kind in out[name]]
    assert near and near.count("diffuse") / len(near) >= 0.8, near
    assert far and far.count("static") / len(far) >= 0.8, far
    for name, got in others.items():
        assert got.count(name) / len(got) >= 0.8, f"{name}: {got.count(name)} of {len(got)}"


#: A return that stays put 1 m behind the north wall (y = 2 m): what a double bounce shows.
GHOST_XY_M = (46.0, 3.0)


def _ghost_run(seed: int) -> dict[str, list[str]]:
    """The corridor run (specular point, locker-E, the 30 deg diffuse patch) plus a static
    return at GHOST_XY_M; the kinds of each return's smoothed points."""
    scans, label = _corridor_scans(seed)
    scans = _with_fixed_return(scans, label, "ghost", GHOST_XY_M, seed)
    out: dict[str, list[str]] = {"specular": [], "static": [], "diffuse": [], "ghost": []}
    for name, _, kind in _classified(scans, label):
        out[name].append(kind)
    return out


def test_a_return_behind_a_wall_the_map_traced_is_a_ghost() -> None:
    """A static return 1 m behind the north wall is seen through the wall pieces the wall's
    sliding tracks traced between locations: no single bounce reaches it, so it is a
    multi-bounce ghost and not a point target; locker-E, in the open, stays static.
    Measured over these 10 draws: 89 % of the ghost's points are ghosts (the rest mostly
    static); 98 % / 94 % / 98 % of the specular, static and diffuse returns' points keep their
    kinds."""
    _assert_kinds_over_draws(_ghost_run)
