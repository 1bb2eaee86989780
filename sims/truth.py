"""Ground truth the processing is scored against, from the paths the simulator's channel produced.

Truth is physics, not processing (ARCHITECTURE.md, "The simulation principle"): it is
computed from the :class:`~sims.channel.Paths` the simulated world actually used (either
backend, the 2-D image method or the ray tracer) and from physical parameters of the
measurement (scan sector, the chart's range, the horns' gain and 3 dB beamwidth, transmit power,
the waveform's processing gain and the receiver's noise). No parameter of the detector, the
measurement selection or the tracker enters (no separation thinning, no λ, no target count, no
dynamic range), so changing a processing parameter never changes the truth.

Monostatic (the mapping paper's definition, sec. VI-B: "the interaction coordinates of
single-bounce radio paths"), per cart location, :func:`monostatic_truth`:

* candidates are the single-bounce paths (``order == 1``): specular reflections off walls,
  floor, ceiling and object faces, point scatterers, and diffuse scattering;
* a candidate is *seen* when its interaction point lies in the scan sector (its bearing from
  the cart centre, relative to the cart heading; wrap-aware), within the chart's maximum range
  (half the path length), inside the horns' elevation beam (departure and arrival elevations
  within half the 3 dB beamwidth; the 2-D backend's paths all lie at 0 deg), and above the
  receiver's noise after the waveform's processing gain: with both horns pointed at it in
  azimuth (boresight gain) and the horn pattern applied at its elevations, its SNR after
  coherent integration over N subcarriers x M symbols is >= 0 dB (:class:`MonostaticLink`);
* **targets** (what GOSPA scores, the paper's "single-bounce specular points and objects"):
  the interaction point of every seen specular path off a wall, the floor or the ceiling, and
  one point per seen *object* (a point scatterer, or a 3-D object of the scenario): the
  interaction point of its strongest seen single-bounce path (specular face or diffuse), with
  the object's power summed over all its seen paths (a detector's resolution cell integrates
  them). An object is one target, as a locker is one target for the paper;
* **diffuse** (not GOSPA truth, kept for the wall-coverage metric of issue 11): seen diffuse
  returns off walls, binned along each wall into cells of one range
  resolution c / (2B) (the smallest wall length a chart resolves); a cell is kept when the
  power summed over its paths is above the noise as above. Each cell is one record (``wall``,
  ``cell``: the interval [cell, cell + 1) x ``cell_m`` along the wall from its ``a`` end);
  specular wall targets carry their ``cell`` too. The visible wall of a run is the union of
  the cells of both over its locations.

Bistatic (the SLAM paper's map, sec. II-A), :func:`bistatic_features`: the PA and one virtual
anchor per sequence of vertical surfaces (walls, object faces) that a specular path between the
BS and some UE position actually took, of every order the channel produced. A VA's position is
read off the path itself, VA = UE + L_h (cos φ_A, sin φ_A) with L_h = L cos θ_A the horizontal
unfolded length (exact for specular paths, any backend, any surface), averaged over the UE
positions that saw it; the images of collinear pieces of one wall coincide and are one VA
(``merged`` lists the pieces). Floor and ceiling bounces do not move a path's horizontal
image, so they are left out of the sequence: a floor-bounced LOS path belongs to the PA, a
wall-then-floor path to the wall's VA. A feature is kept when its path is above the noise at
some UE position: SNR = P_tx + |a|² + both arrays' peak gains - N + 10 log10(N_sc M) >= 0 dB,
with N_sc x M the SSB's resource elements (:class:`BistaticLink`). ``features`` holds the PA
and the first-order VAs (what the paper's SLAM maps and OSPA scores); ``higher_order_features``
the rest.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from acquisition.scenario import Scenario
from sims.channel import SPEED_OF_LIGHT_M_S, Paths, wrap_deg

__all__ = [
    "BistaticLink",
    "MonostaticLink",
    "bistatic_features",
    "in_sector",
    "monostatic_truth",
    "range_resolution_m",
    "wall_coordinate_m",
]


def in_sector(bearing_deg: float, lo_deg: float, hi_deg: float) -> bool:
    """Whether a bearing lies in the sector from ``lo_deg`` counterclockwise to ``hi_deg``.

    Wrap-aware: the bearing is taken modulo 360 deg into [lo, lo + 360) before the test, so
    (-180, 180) is the whole circle (+180 and -180 both inside) and (-50, 50) excludes -60.
    """
    return lo_deg + (bearing_deg - lo_deg) % 360.0 <= hi_deg


def range_resolution_m(bandwidth_hz: float) -> float:
    """c / (2B): the range resolution of a waveform of bandwidth B (0.375 m at 400 MHz)."""
    if not bandwidth_hz > 0:
        raise ValueError(f"bandwidth_hz must be > 0, got {bandwidth_hz!r}")
    return SPEED_OF_LIGHT_M_S / (2.0 * bandwidth_hz)


@dataclass(frozen=True)
class MonostaticLink:
    """The physical quantities of a monostatic location that decide what is seen.

    ``link_db`` is P_tx,mean + 10 log10(N M) - N_thermal (dB re 1): a path of gain |a|² (antennas
    excluded) seen with horn gains G_tx, G_rx has SNR = |a|² + G_tx + G_rx + link_db after the
    waveform's processing gain. ``horn_gain_dbi`` maps an off-boresight angle (deg) to the horn's
    gain; the horns are pointed at the point in azimuth, so the angle is the path's elevation.
    """

    sector_deg: tuple[float, float]
    max_range_m: float
    beamwidth_deg: float
    horn_gain_dbi: Callable[[np.ndarray], np.ndarray]
    link_db: float
    range_resolution_m: float


@dataclass(frozen=True)
class BistaticLink:
    """What decides whether a BS-UE path is seen: SNR = |a|² + gains_dbi + link_db >= 0 dB.

    ``gains_dbi`` is the sum of both arrays' peak beam gains, ``link_db`` P_tx + 10 log10(N M) -
    N_thermal with N x M the SSB's resource elements.
    """

    gains_dbi: float
    link_db: float


#: Virtual anchors closer than this are one anchor: the images of collinear pieces of one wall
#: (split by a glass section or a door) coincide exactly, up to the tracer's float precision.
SAME_ANCHOR_M = 0.01


def _surface_kind(surface: str) -> tuple[str, str]:
    """("wall", "3") / ("floor", "") / ("object", name) / ("scatterer", name)."""
    kind, _, rest = surface.partition(":")
    return kind, rest


def monostatic_truth(
    scenario: Scenario,
    paths: Paths,
    tx_xy_m: Sequence[float],
    rx_xy_m: Sequence[float],
    heading_deg: float,
    link: MonostaticLink,
) -> dict[str, list[dict[str, Any]]]:
    """Targets (GOSPA truth) and diffuse wall cells seen at one cart location (module doc).

    ``paths`` are the TX-RX paths the simulated world used at this pose in ``scenario``. Returns
    ``{"targets": [...], "diffuse": [...]}``; every record has ``x``, ``y`` (m), ``range_m``,
    ``bearing_deg`` (relative to the heading), ``snr_db`` and what it is (``kind``,
    ``surface``, ``wall``/``scatterer``/``object``).
    """
    tx, rx = np.asarray(tx_xy_m, float), np.asarray(rx_xy_m, float)
    centre = 0.5 * (tx + rx)
    single = np.flatnonzero(np.asarray(paths.order) == 1)
    if len(single) == 0:
        return {"targets": [], "diffuse": []}
    specular: list[dict[str, Any]] = []
    objects: dict[str, list[dict[str, Any]]] = defaultdict(list)
    cells: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for rec in _seen_single_bounces(scenario, paths, single, centre, heading_deg, link):
        skind, _ = _surface_kind(rec["surface"])
        if skind in ("object", "scatterer"):
            objects[rec["surface"]].append(rec)
        elif rec["kind"] == "reflection":
            if rec["snr_db"] >= 0.0:
                specular.append(rec)
        elif rec["kind"] == "diffuse" and skind == "wall":
            cells[(rec["surface"], rec["cell"])].append(rec)
    targets = specular + _object_targets(objects)
    targets.sort(key=lambda r: -r["snr_db"])
    return {"targets": targets, "diffuse": _diffuse_cells(cells, link.range_resolution_m)}


def _seen_single_bounces(
    scenario: Scenario,
    paths: Paths,
    single: np.ndarray,
    centre: np.ndarray,
    heading_deg: float,
    link: MonostaticLink,
) -> list[dict[str, Any]]:
    """One record per single-bounce path inside the elevation beam, the scan sector and the
    chart's range, with its SNR after the processing gain (not yet tested against 0 dB)."""
    lo, hi = link.sector_deg
    half_bw = 0.5 * link.beamwidth_deg
    zod = np.asarray(paths.zod_deg, float)[single]
    zoa = np.asarray(paths.zoa_deg, float)[single]
    g_el = np.asarray(link.horn_gain_dbi(zod)) + np.asarray(link.horn_gain_dbi(zoa))
    snr_all = paths.power_db[single] + g_el + link.link_db
    out = []
    for j, p in enumerate(single):
        if abs(zod[j]) > half_bw or abs(zoa[j]) > half_bw:
            continue
        point = np.asarray(paths.interactions[p][0], float)
        d = point - centre
        bearing = float(wrap_deg(math.degrees(math.atan2(d[1], d[0])) - heading_deg))
        rng = float(paths.length_m[p]) / 2.0
        if not in_sector(bearing, lo, hi) or rng > link.max_range_m:
            continue
        surface = str(paths.surfaces[p][0]) if paths.surfaces[p] else ""
        skind, sname = _surface_kind(surface)
        z = float(paths.interaction_z_m[p][0])
        rec: dict[str, Any] = {
            "kind": str(paths.kind[p]),
            "surface": surface,
            "x": float(point[0]),
            "y": float(point[1]),
            "z_m": None if math.isnan(z) else z,
            "range_m": rng,
            "bearing_deg": bearing,
            "power_db": float(paths.power_db[p]),
            "snr_db": float(snr_all[j]),
        }
        if skind == "wall":
            w = int(sname)
            rec["wall"] = w
            rec["wall_name"] = scenario.walls[w].name
            t = wall_coordinate_m(scenario, w, point)
            rec["cell"] = math.floor(t / link.range_resolution_m)
        out.append(rec)
    return out


def _object_targets(objects: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One target per seen object: its strongest path's point, the power of all its paths."""
    targets = []
    for surface, recs in objects.items():
        total_db = _sum_db([r["snr_db"] for r in recs])
        if total_db < 0.0:
            continue
        best = max(recs, key=lambda r: r["snr_db"])
        skind, sname = _surface_kind(surface)
        t = {**best, "kind": skind, "snr_db": total_db, "n_paths": len(recs)}
        t["scatterer" if skind == "scatterer" else "object"] = sname
        targets.append(t)
    return targets


def _diffuse_cells(
    cells: dict[tuple[str, int], list[dict[str, Any]]], cell_m: float
) -> list[dict[str, Any]]:
    """One record per wall cell whose diffuse paths sum above the noise, at their
    power-weighted centroid."""
    diffuse = []
    for (_surface, cell), recs in sorted(cells.items()):
        total_db = _sum_db([r["snr_db"] for r in recs])
        if total_db < 0.0:
            continue
        w = np.array([10.0 ** (r["snr_db"] / 10.0) for r in recs])
        xy = np.array([[r["x"], r["y"]] for r in recs])
        cx, cy = (w[:, None] * xy).sum(axis=0) / w.sum()
        best = max(recs, key=lambda r: r["snr_db"])
        diffuse.append(
            {
                **{k: best[k] for k in ("surface", "wall", "wall_name")},
                "kind": "diffuse",
                "cell": cell,
                "cell_m": cell_m,
                "x": float(cx),
                "y": float(cy),
                "range_m": best["range_m"],
                "bearing_deg": best["bearing_deg"],
                "snr_db": total_db,
                "n_paths": len(recs),
            }
        )
    return diffuse


def _sum_db(values_db: Sequence[float]) -> float:
    return float(10.0 * np.log10(np.sum(10.0 ** (np.asarray(values_db, float) / 10.0))))


def wall_coordinate_m(scenario: Scenario, wall: int, xy: Sequence[float]) -> float:
    """Distance of the foot of ``xy`` along wall ``wall`` from its ``a`` end (m)."""
    a = np.asarray(scenario.walls[wall].a, float)
    b = np.asarray(scenario.walls[wall].b, float)
    u = (b - a) / np.linalg.norm(b - a)
    return float(np.dot(np.asarray(xy, float) - a, u))


# ------------------------------------------------------------------------------- bistatic


def bistatic_features(
    scenario: Scenario,
    pa_xy_m: Sequence[float],
    observations: Sequence[tuple[Sequence[float], Paths]],
    link: BistaticLink,
) -> dict[str, Any]:
    """The PA and the VAs of the specular paths the channel produced (module docstring).

    ``observations`` are (UE position, BS->UE paths at that position). Returns the content of
    ``truth/features.json``.
    """
    pa = np.asarray(pa_xy_m, float).reshape(2)
    found = _specular_images(observations, link)
    features = [{"id": "pa", "kind": "pa", "order": 0, "x": float(pa[0]), "y": float(pa[1])}]
    if () in found:
        features[0]["snr_db"] = round(found[()]["snr_db"], 2)
        features[0]["n_points"] = len(found[()]["xy"])
    higher = []
    for seq, f in sorted(found.items(), key=lambda kv: (len(kv[0]), kv[0])):
        if not seq or f["snr_db"] < 0.0:
            continue
        xy = np.mean(np.array(f["xy"]), axis=0)
        names = [_surface_name(scenario, s) for s in seq]
        rec = {
            "id": "va-" + "+".join(names),
            "kind": "va",
            "order": len(seq),
            "x": float(xy[0]),
            "y": float(xy[1]),
            "walls": names,
            "surfaces": list(seq),
            "n_points": len(f["xy"]),
            "snr_db": round(f["snr_db"], 2),
        }
        if len(seq) == 1:
            rec["wall"] = names[0]
        same = next(
            (
                g
                for g in (features if len(seq) == 1 else higher)
                if g["kind"] == "va"
                and g["order"] == len(seq)
                and math.hypot(g["x"] - rec["x"], g["y"] - rec["y"]) <= SAME_ANCHOR_M
            ),
            None,
        )
        if same is not None:
            # collinear pieces of one wall (a glass section, a door) mirror into one anchor
            same.setdefault("merged", [same["walls"]]).append(names)
            same["n_points"] += rec["n_points"]
            same["snr_db"] = max(same["snr_db"], rec["snr_db"])
        elif len(seq) == 1:
            features.append(rec)
        else:
            higher.append(rec)
    orders = [len(s) for s in found if s]
    return {
        "pa_position_m": pa.tolist(),
        "reflection_order": max(orders, default=0),
        "features": features,
        "higher_order_features": higher,
        "definition": "PA and the VAs of the specular paths the channel produced between the BS "
        "and the UE positions, above the noise (sims.truth); features: PA + first order",
    }


def _specular_images(
    observations: Sequence[tuple[Sequence[float], Paths]], link: BistaticLink
) -> dict[tuple[str, ...], dict[str, Any]]:
    """The LoS and specular paths grouped by the walls/objects they bounce on, in order.

    Each group holds the image points (the UE position moved back along the AoA by the
    path's horizontal length), the best SNR and the surface sequences seen.
    """
    found: dict[tuple[str, ...], dict[str, Any]] = {}
    for ue_xy, paths in observations:
        ue = np.asarray(ue_xy, float).reshape(2)
        snr = paths.power_db + link.gains_dbi + link.link_db
        for p in range(len(paths)):
            kind = str(paths.kind[p])
            if kind not in ("los", "reflection"):
                continue
            seq = tuple(
                s for s in paths.surfaces[p] if _surface_kind(str(s))[0] in ("wall", "object")
            )
            length_h = float(paths.length_m[p]) * math.cos(math.radians(float(paths.zoa_deg[p])))
            aoa = math.radians(float(paths.aoa_deg[p]))
            image = ue + length_h * np.array([math.cos(aoa), math.sin(aoa)])
            f = found.setdefault(seq, {"xy": [], "snr_db": -math.inf, "surfaces": set()})
            f["xy"].append(image)
            f["snr_db"] = max(f["snr_db"], float(snr[p]))
            f["surfaces"].add(tuple(str(s) for s in paths.surfaces[p]))
    return found


def _surface_name(scenario: Scenario, surface: str) -> str:
    """A wall's name (``wall<i>`` when it has none) or an object's name."""
    kind, name = _surface_kind(surface)
    if kind == "wall":
        w = int(name)
        return scenario.walls[w].name or f"wall{w}"
    return name or surface
