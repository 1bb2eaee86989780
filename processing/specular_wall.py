"""Specular points placed on their wall: the foot of the perpendicular from the cart.

The geometry of VI-B that the tracker uses for its velocities (:mod:`processing.imm`) also
fixes where a specular point is: seen by a (near-)monostatic sensor, the specular point of a
plane wall is the foot of the perpendicular from the sensor onto the wall. A track that
:mod:`processing.point_kinds` calls ``"specular"`` is one wall seen at several locations, so
its smoothed positions lie on one line, and at each location its point is where the
perpendicular from the cart meets that line.

Rule (:func:`on_wall_lines`), per specular track of at least two points:

* the wall line is the principal axis of the track's smoothed positions (the direction t of
  their largest spread, through their centroid), at the offset d0 = sum_k w_k (p_k . n) /
  sum_k w_k along its normal n, with w_k = 1 / (n^T P_k n) from each point's smoothed
  covariance: the line every position agrees with best;
* the line is used only when the track's points determine its direction: their RMS spread
  along t is larger than the RMS of their position std along t (a track whose points all sit
  within their own uncertainty, e.g. while the cart stands still, has no direction) -- else
  the track keeps the smoother's positions;
* each point then moves to the foot of the perpendicular from its location's cart position,
  c + (d0 - c . n) n; its covariance stays the smoother's.

The smoother's along-wall error is what this removes: tracks whose gate takes a neighbouring
patch or fixture now and then average it into their positions (median error of the near-range
smoothed points 0.19 m against 0.04 m for the detections of the same truth points, over the 24
raytrace suite scenes), while the cart position, which fixes the foot along the wall, is known.
No parameter. Over the 24 raytrace monostatic suite scenes (``bench/fidelity.py --kind
monostatic --channel raytrace``): median GOSPA ratio smoothed / ISTA 0.701 -> 0.692 (p90
0.866 -> 0.864), median share of smoothed points on the plan 0.89 -> 0.91, scenes with >= 90 %
of them on it 50 % -> 54 %; with 11 cart locations (``--cart-locations 11``) 0.671 -> 0.661;
on the image backend's 24 scenes 0.748 -> 0.737. In the test's corridor run the specular
points' RMS error goes 0.18 -> 0.07 m. Taking the wall normal from the mean bearing instead of
the principal axis gave 0.703 / 0.675 / 0.744, no better than none.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Mapping, Sequence

import numpy as np

from processing.imm_smoother import SmoothedEstimate
from processing.point_kinds import PointKind

__all__ = ["on_wall_lines", "wall_line"]


def wall_line(
    positions_m: np.ndarray, covariances_m2: np.ndarray
) -> tuple[np.ndarray, float] | None:
    """(unit normal n, offset d0) of the line x . n = d0 the points lie on (module docstring),
    or None when the points do not determine its direction."""
    p = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    cov = np.asarray(covariances_m2, dtype=float).reshape(-1, 2, 2)
    if len(p) < 2 or len(cov) != len(p):
        return None
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    t = vt[0]
    n = np.array([-t[1], t[0]])
    spread_rms = float(np.sqrt(np.mean((centred @ t) ** 2)))
    std_rms = float(np.sqrt(np.mean(np.einsum("i,kij,j->k", t, cov, t))))
    if not spread_rms > std_rms:
        return None
    w = 1.0 / np.einsum("i,kij,j->k", n, cov, n)
    return n, float(np.sum(w * (p @ n)) / np.sum(w))


def on_wall_lines(
    smoothed: Sequence[SmoothedEstimate],
    kinds: Sequence[PointKind],
    sensor_xy_m: Mapping[int, Sequence[float]],
) -> list[SmoothedEstimate]:
    """``smoothed`` with every specular track's points moved to the foot of the
    perpendicular from the cart onto the track's wall line (module docstring)."""
    if len(kinds) != len(smoothed):
        raise ValueError(f"{len(kinds)} kinds for {len(smoothed)} smoothed points")
    by_track: dict[int, list[int]] = defaultdict(list)
    for k, (est, kind) in enumerate(zip(smoothed, kinds, strict=True)):
        if kind == "specular":
            by_track[est.track_id].append(k)
    out = list(smoothed)
    for ks in by_track.values():
        line = wall_line(
            np.array([smoothed[k].position_m for k in ks]),
            np.array([smoothed[k].position_cov_m2 for k in ks]),
        )
        if line is None:
            continue
        n, d0 = line
        for k in ks:
            cart = np.asarray(sensor_xy_m[smoothed[k].location], dtype=float)
            foot = cart + (d0 - float(cart @ n)) * n
            out[k] = dataclasses.replace(smoothed[k], position_m=foot)
    return out
