"""Ground truth the processing is scored against, computed from the simulator's own geometry.

For the monostatic mapping system the truth at one location is what the paper scores GOSPA
against (sec. VI-B): the single-bounce specular interaction points on the walls and the point
scatterers, seen from the cart within the scan sector and the maximum range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sims.channel import trace_paths, wrap_deg
from sims.scenario import Scenario


def in_sector(bearing_deg: float, lo_deg: float, hi_deg: float) -> bool:
    """Whether a bearing lies in the sector from ``lo_deg`` counterclockwise to ``hi_deg``.

    Wrap-aware: the bearing is taken modulo 360 deg into [lo, lo + 360) before the test, so
    (-180, 180) is the whole circle (+180 and -180 both inside) and (-50, 50) excludes -60.
    """
    return lo_deg + (bearing_deg - lo_deg) % 360.0 <= hi_deg


def monostatic_targets(
    scenario: Scenario,
    tx_xy_m: Sequence[float],
    rx_xy_m: Sequence[float],
    heading_deg: float,
    *,
    sector_deg: tuple[float, float],
    max_range_m: float,
    carrier_hz: float,
    min_separation_m: float = 2.3,
    min_separation_deg: float = 20.0,
    max_targets: int = 10,
    dynamic_range_db: float = -60.0,
    min_power_db: float | None = None,
) -> list[dict[str, Any]]:
    """The single-bounce interaction points an ideal detector would report at one location.

    Candidates are every single-bounce path (specular wall reflection, point scatterer,
    diffuse wall patch, as the paper's ray tracer reports them, sec. VI-B) whose interaction
    point lies in the scan sector (bearing from the cart centre relative to the heading) and
    within ``max_range_m`` (half the path length). They are ranked by received power with
    both horns pointed at them and thinned with the detector's own rule (sec. VI-A): strongest
    first, none within ``min_separation_m`` *and* ``min_separation_deg`` of a kept one, at most
    ``max_targets``, within ``dynamic_range_db`` of the strongest. What remains is the truth
    GOSPA scores the maps against. ``min_power_db`` drops candidates whose path gain
    (``Paths.power_db``, antennas excluded) is too weak to be detected at all (below the
    receiver's noise after processing gain; the caller derives it from the link budget).
    """
    tx, rx = np.asarray(tx_xy_m, float), np.asarray(rx_xy_m, float)
    centre = 0.5 * (tx + rx)
    paths = trace_paths(
        scenario, tx, rx, carrier_hz=carrier_hz, max_reflection_order=1, include_diffuse=True
    )
    lo, hi = sector_deg
    candidates = []
    for p in range(len(paths)):
        kind = str(paths.kind[p])
        if kind not in ("reflection", "scatterer", "diffuse"):
            continue
        point = paths.interactions[p][0]
        d = point - centre
        bearing = float(wrap_deg(math.degrees(math.atan2(d[1], d[0])) - heading_deg))
        rng = float(paths.length_m[p]) / 2
        if not in_sector(bearing, lo, hi) or rng > max_range_m:
            continue
        if min_power_db is not None and float(paths.power_db[p]) < min_power_db:
            continue
        candidates.append(
            {
                "kind": kind,
                "x": float(point[0]),
                "y": float(point[1]),
                "range_m": rng,
                "bearing_deg": bearing,
                "wall": int(paths.wall_index[p][0]) if paths.wall_index[p] else None,
                "scatterer": str(paths.scatterer[p]) or None,
                "power_db": float(paths.power_db[p]),
            }
        )
    candidates.sort(key=lambda t: -t["power_db"])
    kept: list[dict[str, Any]] = []
    for t in candidates:
        if len(kept) >= max_targets:
            break
        if kept and t["power_db"] < kept[0]["power_db"] + dynamic_range_db:
            break
        if any(
            abs(t["range_m"] - k["range_m"]) < min_separation_m
            and abs(t["bearing_deg"] - k["bearing_deg"]) < min_separation_deg
            for k in kept
        ):
            continue
        kept.append(t)
    return kept
