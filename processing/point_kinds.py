"""What each smoothed map point is: a static scatterer, a specular point, a diffuse patch, or
a multi-bounce ghost.

The monostatic paper's state models (IV-A) are two single-bounce hypotheses: a *static*
scatterer (CWNV: an object, a corner, the specular point of a wall the cart moves straight
towards) and a *specular reflection point* sliding along a plane wall (CWNA). VI-B states the
second one's geometry, which the tracker already uses to initialise its velocity
(:func:`processing.imm.specular_point_velocity`): seen by a (near-)monostatic sensor, the
specular point on a plane wall is the foot of the perpendicular from the sensor, so the
bearing u from the sensor to the point is the wall normal and the point moves along the wall,
v = (I - u u^T) v_UE: **its velocity is perpendicular to its bearing**.

A third kind of return also slides with the cart: the diffuse scattering of a wall seen at an
oblique bearing. The horns scan fixed directions relative to the cart, so the strongest
diffuse patch in a beam moves with the beam's footprint along the wall (the "hopping" patches
of :mod:`processing.imm`, "Track management"). Its track is CWNA-like, but it moves with the
cart, along the wall, at a bearing that is not the wall normal. It is real wall evidence (it
lies on the wall) but neither a point target nor a specular point, and the paper's GOSPA truth
(VI-B: single-bounce specular points and objects) has no point for it.

Rule (:func:`classify_points`), per track, from the smoothed estimates alone:

* a record whose smoothed mode probability favours CWNV is ``"static"``;
* the records that favour CWNA are tested together against the specular geometry: with psi_k
  the angle between the CWNA velocity of the record and the bearing from the cart to the
  point (0-90 deg), the deviations d_k = (90 deg - psi_k) / sigma_phi, sigma_phi the
  measurement model's bearing std (R of eq. (23), 10 deg in VI-B), are standard normal under
  the specular hypothesis; the track's sliding records are ``"specular"`` when
  sum_k d_k^2 <= chi2_n^-1(P_G) (n records, P_G the association gate probability, 0.99) and
  ``"diffuse"`` otherwise. Testing the track rather than each record pools the evidence of its
  n sightings, as the gate does for one.
* a sliding record that does not move has no direction to test: its CWNA speed is below
  sin(sigma_phi) |v_UE|, the speed that a bearing error of one sigma_phi gives the specular
  hypothesis's predicted velocity (I - u u^T) v_UE, with |v_UE| the cart's larger speed over
  the two intervals next to the record's location. Such a record (a specular point while the
  cart stops or drives straight at its wall, which the tracker's cart-motion input of
  :mod:`processing.imm` brings to rest) takes the kind the track's moving records get, and a
  track none of whose records moves is ``"static"``: it stayed put. With the input on, over
  the 24 raytrace suite scenes, this rule takes the median ratio below from 0.758 to 0.765
  (6 locations per scene) and from 0.764 to 0.756 (the same scenes with 11 locations, where
  more tracks live through a turn; missed points 583 -> 500): without it one still record
  fails a whole wall track.

Then, per location, the wall's other returns (:func:`wall_returns`). A plane wall has one
specular point per cart location, the foot of the perpendicular; everything else the cart
receives from that plane (the diffuse patches of neighbouring beams, an edge) lies on the same
line, the line through the specular point perpendicular to its bearing. Static or sliding
points that passed the track test can still be such returns: a patch that the cart passes
slowly, a patch whose track is too short for the test to fail. So at each location, taking
the specular points in the order of their fit (smallest |90 deg - psi| first), a point target
q is a return of specular point s's wall, and ``"diffuse"``, when

* the offset d = (q - s) . n from the wall line (n the unit bearing of s) is inside the gate:
  d^2 <= chi2_1^-1(P_G) sigma_d^2, with sigma_d^2 = n^T (P_q + P_s) n + (a sigma_n)^2 from the
  two smoothed position covariances and the line's own tilt error (a the distance from s
  along the wall, sigma_n = sqrt(t^T P_s t) / |s - cart| the bearing std of s), and
* the test is decisive: sigma_d <= sqrt(2) sigma_r, the offset std of two single detections
  with the measurement model's range std sigma_r (R of eq. (23), 0.2 m in VI-B). Farther out,
  or far along the wall, the line is not known well enough to tell an object in front of the
  wall from the wall, and q keeps its kind.

An object standing within that accuracy of a wall's plane is lost as a point target (it stays
on the map, on its wall). Over the 24 raytrace suite scenes (``bench/sensitivity_monostatic.py
--channel raytrace``): median GOSPA ratio 0.765 -> 0.723, smoothed missed / false 261 / 273 ->
266 / 199; the same scenes with 11 locations: 0.756 -> 0.711, 500 / 414 -> 507 / 348. Without
the decisiveness bound (an absolute gate of sqrt(chi2_1^-1(P_G)) sqrt(2) sigma_r at every
range) the median goes lower, 0.693, but it removes 52 more true points, far ones, whose
membership of the line it cannot know. The bound is where the rule acts at all: with sigma_r
at 50 % no point is decisive (0.765, the rule off), at 150 % the median is 0.705 (missed /
false 275 / 184).

Last, multi-bounce ghosts (:func:`occluded_points`). A sliding track (specular or diffuse)
sweeps the piece of its wall between two consecutive locations: the segment between its two
smoothed positions is wall the map has traced. A point target whose line of sight from the
cart crosses such a piece of another track, more than the margin before the point, is behind
a surface the map saw: no single-bounce path reaches it, so it is a multi-bounce ghost
(``"ghost"``), neither a point target nor wall evidence. The margin is the decisive offset of
the wall rule, sqrt(chi2_1^-1(P_G)) sqrt(2) sigma_r (0.73 m): a point that close behind a
traced piece may be on that wall. Over the 24 raytrace suite scenes: median ratio 0.721 ->
0.701, scenes at or under 0.8 71 % -> 75 %, smoothed missed / false 267 / 200 -> 275 / 174;
with 11 locations 0.711 -> 0.671, 88 % -> 92 %, 507 / 348 -> 515 / 285; the margin at 50 % /
150 %: 0.701 / 0.704. With the truth's own walls instead of the traced pieces (an oracle) the
median would be 0.662: the traced pieces find about a quarter of the ghosts behind walls.

The parameters are the tracker's own (its bearing and range std and its gate probability);
nothing is chosen for a scene. The map keeps every point (a sector scan sees walls only through
diffuse returns, and they must stay on the map): the kind is a column of ``scatterers.csv``,
the wall figures (``fraction_within_0_3_m``, coverage) use every point, and the paper's GOSPA
scores the points the map calls point targets (static and specular). Over the 24 raytrace
monostatic suite scenes (``bench/fidelity.py --kind monostatic --channel raytrace``, detections
cached by ``bench/sensitivity_monostatic.py --cache``), scoring only the static and specular
points (measured when the kinds came, before the cart-motion input; the bench prints today's):
median GOSPA ratio smoothed / ISTA 0.800 -> 0.773, scenes at or under 0.8 0.50 -> 0.67, 17
scenes better and none worse; false smoothed points 405 -> 269, missed 244 -> 274. With
sigma_phi at 50 % / 150 %: median 0.789 / 0.787. Over every point (diffuse included) the
figures are those of before, as they must be.
"""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from scipy.stats import chi2

from instruments.checks import finite, positive
from processing.imm_smoother import SmoothedEstimate

__all__ = [
    "POINT_KINDS",
    "PointKind",
    "cart_speeds_m_s",
    "classify_points",
    "is_point_target",
    "occluded_points",
    "velocity_bearing_deg",
    "wall_returns",
]

PointKind = Literal["static", "specular", "diffuse", "ghost"]
#: Values of the ``kind`` column of ``scatterers.csv`` for smoothed points.
POINT_KINDS: tuple[PointKind, ...] = ("static", "specular", "diffuse", "ghost")


def is_point_target(kind: str) -> bool:
    """Whether a point of this kind is a point target of the paper's GOSPA (VI-B)."""
    return kind in ("static", "specular")


def _sliding_velocity(est: SmoothedEstimate) -> np.ndarray | None:
    """The velocity of the most probable model if that model has one (CWNA), else None."""
    i = int(np.argmax(est.model_probabilities))
    mean = est.state.means[i]
    return np.asarray(mean[2:4], dtype=float) if mean.size >= 4 else None


def velocity_bearing_deg(
    position_m: Sequence[float], velocity_m_s: Sequence[float], sensor_xy_m: Sequence[float]
) -> float:
    """Angle (0-90 deg) between the line of a point's velocity and its bearing from the
    sensor: 90 deg for a specular point on a plane wall (VI-B); 90 for zero speed."""
    v = np.asarray(velocity_m_s, dtype=float)
    b = np.asarray(position_m, dtype=float) - np.asarray(sensor_xy_m, dtype=float)
    speed, distance = float(np.linalg.norm(v)), float(np.linalg.norm(b))
    if speed == 0.0 or distance == 0.0:
        return 90.0
    return math.degrees(math.acos(min(1.0, abs(float(v @ b)) / (speed * distance))))


def cart_speeds_m_s(
    sensor_xy_m: Mapping[int, Sequence[float]], sensor_time_s: Mapping[int, float]
) -> dict[int, float]:
    """Each location's larger cart speed over the intervals into and out of it (0 for a
    single location)."""
    missing = sorted(set(sensor_xy_m) ^ set(sensor_time_s))
    if missing:
        raise ValueError(f"sensor_xy_m and sensor_time_s must name the same locations: {missing}")
    order = sorted(sensor_xy_m, key=lambda loc: float(sensor_time_s[loc]))
    speeds = dict.fromkeys(order, 0.0)
    for a, b in itertools.pairwise(order):
        dt = float(sensor_time_s[b]) - float(sensor_time_s[a])
        if not dt > 0.0:
            raise ValueError(
                f"locations {a} and {b} have times {sensor_time_s[a]} and {sensor_time_s[b]} s;"
                " the cart's times must increase from location to location"
            )
        step = np.asarray(sensor_xy_m[b], dtype=float) - np.asarray(sensor_xy_m[a], dtype=float)
        speed = float(np.linalg.norm(step)) / dt
        speeds[a], speeds[b] = max(speeds[a], speed), max(speeds[b], speed)
    return speeds


def classify_points(
    smoothed: Sequence[SmoothedEstimate],
    sensor_xy_m: Mapping[int, Sequence[float]],
    *,
    sensor_time_s: Mapping[int, float],
    angle_std_deg: float,
    range_std_m: float,
    gate_probability: float,
) -> list[PointKind]:
    """The kind of every smoothed point (module docstring), in the order of ``smoothed``.

    ``sensor_xy_m`` and ``sensor_time_s`` map each location to the cart position the bearings
    are measured from and its time; ``angle_std_deg`` and ``range_std_m`` are the tracker's
    measurement std (R), ``gate_probability`` its gate's.
    """
    sigma_r = positive("range_std_m", range_std_m, "metres")
    sigma = positive("angle_std_deg", angle_std_deg, "degrees")
    p_gate = finite("gate_probability", gate_probability, "(probability)")
    if not 0.0 < p_gate < 1.0:
        raise ValueError(f"gate_probability must be in (0, 1), e.g. 0.99, got {p_gate}")
    cart_speed = cart_speeds_m_s(sensor_xy_m, sensor_time_s)
    resolvable = math.sin(math.radians(sigma))  # of the cart speed: slower has no direction
    kinds: list[PointKind] = ["static"] * len(smoothed)
    sliding: dict[int, list[tuple[int, float]]] = defaultdict(list)
    still: dict[int, list[int]] = defaultdict(list)
    for k, est in enumerate(smoothed):
        if not isinstance(est, SmoothedEstimate):
            raise TypeError(f"smoothed must hold SmoothedEstimate, got {type(est).__name__}")
        v = _sliding_velocity(est)
        if v is None:
            continue
        if est.location not in sensor_xy_m:
            raise ValueError(f"no sensor position for location {est.location}")
        if float(np.linalg.norm(v)) < resolvable * cart_speed[est.location]:
            still[est.track_id].append(k)
            continue
        psi = velocity_bearing_deg(est.position_m, v, sensor_xy_m[est.location])
        sliding[est.track_id].append((k, (90.0 - psi) / sigma))
    for track_id in sliding.keys() | still.keys():
        records = sliding.get(track_id, [])
        kind: PointKind = "static"
        if records:
            statistic = sum(d * d for _, d in records)
            kind = "specular" if statistic <= chi2.ppf(p_gate, len(records)) else "diffuse"
        for k in [k for k, _ in records] + still.get(track_id, []):
            kinds[k] = kind
    kinds = wall_returns(smoothed, kinds, sensor_xy_m, range_std_m=sigma_r, gate_probability=p_gate)
    return occluded_points(
        smoothed, kinds, sensor_xy_m, range_std_m=sigma_r, gate_probability=p_gate
    )


def _fit_deg(est: SmoothedEstimate, sensor_xy_m: Sequence[float]) -> float:
    """|90 deg - psi| of a sliding estimate (0 for a perfect specular point)."""
    v = _sliding_velocity(est)
    return 90.0 if v is None else abs(90.0 - velocity_bearing_deg(est.position_m, v, sensor_xy_m))


def _wall_gate(range_std_m: float, gate_probability: float) -> tuple[float, float]:
    """(gate, decisive std) of the wall rules: sqrt(chi2_1^-1(P_G)), and sqrt(2) sigma_r, the
    offset std of two single detections' ranges (module docstring)."""
    sigma_r = positive("range_std_m", range_std_m, "metres")
    return math.sqrt(chi2.ppf(gate_probability, 1)), math.sqrt(2.0) * sigma_r


def wall_returns(
    smoothed: Sequence[SmoothedEstimate],
    kinds: Sequence[PointKind],
    sensor_xy_m: Mapping[int, Sequence[float]],
    *,
    range_std_m: float,
    gate_probability: float,
) -> list[PointKind]:
    """``kinds`` with the point targets that lie on a specular point's wall at their location
    made ``"diffuse"`` (module docstring: the wall's other returns)."""
    gate, decisive_std_m = _wall_gate(range_std_m, gate_probability)
    out = list(kinds)
    by_location: dict[int, list[int]] = defaultdict(list)
    for k, est in enumerate(smoothed):
        by_location[est.location].append(k)
    for location, ks in by_location.items():
        cart = np.asarray(sensor_xy_m[location], dtype=float)
        specular = sorted(
            (k for k in ks if out[k] == "specular"),
            key=lambda k: _fit_deg(smoothed[k], sensor_xy_m[location]),
        )
        for s in specular:
            if out[s] != "specular":  # already found to be another wall's return
                continue
            ps, cov_s = np.asarray(smoothed[s].position_m, float), smoothed[s].position_cov_m2
            bearing = ps - cart
            range_m = float(np.linalg.norm(bearing))
            if range_m == 0.0:
                continue
            n = bearing / range_m
            t = np.array([-n[1], n[0]])
            sigma_n = math.sqrt(float(t @ cov_s @ t)) / range_m
            for k in ks:
                if k == s or not is_point_target(out[k]):
                    continue
                rel = np.asarray(smoothed[k].position_m, float) - ps
                offset, along = float(rel @ n), float(rel @ t)
                var = float(n @ (smoothed[k].position_cov_m2 + cov_s) @ n) + (along * sigma_n) ** 2
                std = math.sqrt(var)
                if std <= decisive_std_m and abs(offset) <= gate * std:
                    out[k] = "diffuse"
    return out


def _crossing(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray) -> float | None:
    """Where segment p0-p1 crosses segment a-b, as the fraction t along p0-p1 (None if not)."""
    d1, d2 = p1 - p0, b - a
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return None
    w = a - p0
    t = (w[0] * d2[1] - w[1] * d2[0]) / den
    u = (w[0] * d1[1] - w[1] * d1[0]) / den
    return float(t) if 0.0 < t < 1.0 and 0.0 <= u <= 1.0 else None


def occluded_points(
    smoothed: Sequence[SmoothedEstimate],
    kinds: Sequence[PointKind],
    sensor_xy_m: Mapping[int, Sequence[float]],
    *,
    range_std_m: float,
    gate_probability: float,
) -> list[PointKind]:
    """``kinds`` with the point targets behind a piece of wall the map traced made
    ``"ghost"`` (module docstring: multi-bounce ghosts)."""
    gate, decisive_std_m = _wall_gate(range_std_m, gate_probability)
    margin_m = gate * decisive_std_m  # the wall rule's largest decisive offset
    next_location = dict(itertools.pairwise(sorted(sensor_xy_m)))
    by_track: dict[int, dict[int, int]] = defaultdict(dict)
    for k, est in enumerate(smoothed):
        by_track[est.track_id][est.location] = k
    pieces: list[tuple[int, np.ndarray, np.ndarray]] = []  # (track, a, b): traced wall
    for track_id, at in by_track.items():
        for location, k in at.items():
            j = at.get(next_location.get(location, -1))
            if j is None or {kinds[k], kinds[j]} - {"specular", "diffuse"}:
                continue
            a, b = np.asarray(smoothed[k].position_m), np.asarray(smoothed[j].position_m)
            if float(np.linalg.norm(b - a)) > 0.0:
                pieces.append((track_id, a, b))
    out = list(kinds)
    for k, est in enumerate(smoothed):
        if not is_point_target(kinds[k]):
            continue
        q, cart = np.asarray(est.position_m, float), np.asarray(sensor_xy_m[est.location], float)
        length = float(np.linalg.norm(q - cart))
        for track_id, a, b in pieces:
            if track_id == est.track_id:
                continue
            t = _crossing(cart, q, a, b)
            if t is not None and (1.0 - t) * length > margin_m:
                out[k] = "ghost"
                break
    return out
