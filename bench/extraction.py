"""What Angle-Extract found against the paths the world traced (prints; never asserts).

    .venv/bin/python bench/extraction.py RUN_DIR [RUN_DIR ...] [--match-deg D]

Each RUN_DIR is a processed bistatic dry run on the ray-traced world (``processed/angles.csv``
and ``truth/``, as ``bench/fidelity.py --kind bistatic --channel raytrace`` keeps them under
``/tmp/mmsense-fidelity/raytrace/runs``). For every UE point the specular paths between the
BS and the UE are traced again (:class:`sims.raytrace.RayTracer` on ``truth/scenario.yaml``,
up to second order, no diffuse part), floor and ceiling bounces folded into the wall path of
the same azimuths (a 2-D angle pair cannot tell them apart). Printed, per run and over all:

1. **What each extracted path is**: the nearest traced path (in the (AoD, AoA) plane) within
   ``--match-deg`` (5 deg): LOS, first or second order; else within 10 deg ("near"); else the
   mirror image of a traced path about an array's axis (the front/back ambiguity of a linear
   array, :func:`processing.angle_extract._front_or_back`); else "other" (diffuse parts,
   higher orders, model residue). Also by RSRP relative to the point's strongest path and by
   the reported angle std.
2. **Detection** of the first-order paths the world produced: the share of (point, wall or
   object) found within ``--match-deg`` of the path or of one of its floor/ceiling bounces, by
   their summed power relative to the LOS, and per run for each wall or object (a feature of
   the map): at how many of the points its path reaches it was found.
3. **Calibration** of the reported angle std: |error| / sqrt(std² + orientation std²) for
   LOS and first-order paths (median 0.67 and 90th percentile 1.64 for a calibrated Gaussian).

Ground truth here is the traced geometry only: no processing parameter enters it.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.config import load_config
from acquisition.scenario import load_scenario
from processing.bistatic import orientation_std_deg

CLASSES = ("los", "o1", "o2", "near", "mirror", "other")
REL_BINS_DB = ((-3.0, 0.1), (-10.0, -3.0), (-15.0, -10.0), (-20.0, -15.0), (-30.0, -20.0))
STD_BINS_DEG = ((0.0, 1.0), (1.0, 3.0), (3.0, 90.0))


def wrap_deg(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _traced(
    tracer: Any, bs_xy: list[float], ue_xy: list[float]
) -> list[tuple[str, str, float, float, float]]:
    """(class, surface, AoD, AoA, power dB) of the traced LOS and specular paths."""
    paths = tracer.trace(np.asarray(bs_xy, float), np.asarray(ue_xy, float))
    out = []
    power_db = 20.0 * np.log10(np.abs(paths.gain) + 1e-300)
    for k in range(len(paths.delay_s)):
        if paths.kind[k] not in ("los", "reflection"):
            continue
        walls = tuple(s for s in paths.surfaces[k] if s not in ("floor", "ceiling"))
        cls = "los" if not walls else f"o{len(walls)}"
        out.append((cls, ",".join(walls), paths.aod_deg[k], paths.aoa_deg[k], power_db[k]))
    return out


def _empty_found() -> dict:
    """Per extracted path: class, RSRP relative to the point's strongest, reported std; per
    traced first-order path: found or not, power relative to the LOS; normalised errors."""
    lists = {k: [] for k in ("class", "rel_db", "std_deg", "det", "det_rel_db", "det_surface")}
    return {**lists, "z": {"los": [], "o1": []}}


def analyse_run(run: Path, match_deg: float) -> dict:
    """Classes, detections and normalised errors of one processed run."""
    from sims.raytrace import RayTracer  # Sionna RT: imported only when a run is analysed

    campaign = load_config(run / "config.yaml")
    bs_axes = sorted({float(o.bs_deg) for o in campaign.plan.orientations})
    ue_axes = sorted({float(o.ue_deg) for o in campaign.plan.orientations})
    floor_deg = orientation_std_deg(campaign)
    tracer = RayTracer(
        load_scenario(run / "truth" / "scenario.yaml"),
        carrier_hz=campaign.carrier_hz,
        max_depth=2,
        diffuse=False,
    )
    with open(run / "processed" / "angles.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by_point = collections.defaultdict(list)
    for r in rows:
        by_point[(r["ue"], int(r["step"]))].append(r)
    found = _empty_found()
    for line in (run / "truth" / "poses.jsonl").read_text().splitlines():
        pose = json.loads(line)
        traced = _traced(tracer, pose["bs_position_m"], pose["position_m"])
        extracted = by_point.get((pose["track"], int(pose["point_index"])), [])
        z = np.array([[float(r["aod_deg"]), float(r["aoa_deg"])] for r in extracted]).reshape(-1, 2)
        top = max((float(r["rsrp_dbm"]) for r in extracted), default=0.0)
        t = np.array([[p[2], p[3]] for p in traced]).reshape(-1, 2)
        for r, (aod, aoa) in zip(extracted, z, strict=True):
            d = np.hypot(wrap_deg(aod - t[:, 0]), wrap_deg(aoa - t[:, 1])) if len(t) else [99.0]
            j = int(np.argmin(d))
            if d[j] <= match_deg:
                cls = traced[j][0]
                if cls in found["z"]:
                    err = np.abs(wrap_deg(np.array([aod, aoa]) - t[j]))
                    std = np.array([float(r["aod_std_deg"]), float(r["aoa_std_deg"])])
                    found["z"][cls].extend(err / np.sqrt(std**2 + floor_deg**2))
            elif d[j] <= 10.0:
                cls = "near"
            else:
                mirrors = [
                    (a2, b2)
                    for a2 in [aod, *(2 * x - aod for x in bs_axes)]
                    for b2 in [aoa, *(2 * x - aoa for x in ue_axes)]
                ]
                dm = (
                    min(
                        float(np.min(np.hypot(wrap_deg(a2 - t[:, 0]), wrap_deg(b2 - t[:, 1]))))
                        for a2, b2 in mirrors
                    )
                    if len(t)
                    else 99.0
                )
                cls = "mirror" if dm <= match_deg else "other"
            found["class"].append(cls)
            found["rel_db"].append(float(r["rsrp_dbm"]) - top)
            found["std_deg"].append(max(float(r["aod_std_deg"]), float(r["aoa_std_deg"])))
        los_db = max((p[4] for p in traced if p[0] == "los"), default=math.nan)
        walls = collections.defaultdict(list)  # the wall path and its floor/ceiling bounces
        for cls, surface, aod, aoa, p_db in traced:
            if cls == "o1":
                walls[surface].append((aod, aoa, p_db))
        for surface, variants in walls.items():
            v = np.array(variants)
            d = [
                np.min(np.hypot(wrap_deg(z[:, 0] - a), wrap_deg(z[:, 1] - b))) if len(z) else 99.0
                for a, b, _ in v
            ]
            found["det"].append(bool(min(d) <= match_deg))
            found["det_rel_db"].append(float(10 * np.log10(np.sum(10 ** (v[:, 2] / 10)))) - los_db)
            found["det_surface"].append(surface)
    return found


def _share(cls: np.ndarray, mask: np.ndarray) -> str:
    return " ".join(f"{c}={int(np.sum(cls[mask] == c))}" for c in CLASSES)


def report(name: str, f: dict) -> None:
    cls = np.array(f["class"])
    print(f"{name}: {len(cls)} extracted paths: {_share(cls, np.ones(len(cls), bool))}")
    det = np.array(f["det"], bool)
    if det.size:
        print(f"  first-order paths found: {det.sum()}/{det.size} ({100 * det.mean():.0f} %)")
    surfaces, rel = np.array(f["det_surface"]), np.array(f["det_rel_db"])
    for surface in sorted(set(surfaces.tolist())):  # each wall or object: at how many points
        m = surfaces == surface
        print(
            f"    {surface}: found at {det[m].sum()} of the {m.sum()} points it reaches, "
            f"median {np.median(rel[m]):+.1f} dB of the LOS"
        )


def report_totals(f: dict, match_deg: float) -> None:
    cls, rel, std = np.array(f["class"]), np.array(f["rel_db"]), np.array(f["std_deg"])
    print(f"\nall runs: {len(cls)} extracted paths (match within {match_deg:g} deg)")
    for lo, hi in REL_BINS_DB:
        m = (rel >= lo) & (rel < hi)
        print(
            f"  RSRP {lo:+5.0f}..{hi:+4.0f} dB of the strongest: n={m.sum():3d}  {_share(cls, m)}"
        )
    m = rel < REL_BINS_DB[-1][0]
    print(
        f"  RSRP below {REL_BINS_DB[-1][0]:+.0f} dB:             n={m.sum():3d}  {_share(cls, m)}"
    )
    for lo, hi in STD_BINS_DEG:
        m = (std >= lo) & (std < hi)
        print(f"  reported std {lo:g}..{hi:g} deg: n={m.sum():3d}  {_share(cls, m)}")
    det, drel = np.array(f["det"], bool), np.array(f["det_rel_db"])
    print(f"  first-order paths found: {det.sum()}/{det.size} ({100 * det.mean():.0f} %)")
    for lo, hi in ((-10.0, 0.1), (-15.0, -10.0), (-20.0, -15.0), (-99.0, -20.0)):
        m = (drel >= lo) & (drel < hi)
        if m.any():
            print(f"    {lo:+4.0f}..{hi:+4.0f} dB of the LOS: {det[m].sum()}/{m.sum()}")
    for cls_name, z in f["z"].items():
        z = np.array(z)
        if z.size:
            print(
                f"  |error|/std, {cls_name}: median {np.median(z):.2f}, 90th percentile "
                f"{np.percentile(z, 90):.2f} (calibrated: 0.67, 1.64)"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--match-deg", type=float, default=5.0)
    args = parser.parse_args()
    total = _empty_found()
    for run in args.runs:
        missing = [
            p for p in ("processed/angles.csv", "truth/poses.jsonl") if not (run / p).is_file()
        ]
        if missing:
            print(f"{run}: not a processed bistatic run ({', '.join(missing)} missing)")
            return 2
        f = analyse_run(run, args.match_deg)
        report(run.name, f)
        for key in ("class", "rel_db", "std_deg", "det", "det_rel_db"):
            total[key].extend(f[key])
        for key in total["z"]:
            total["z"][key].extend(f["z"][key])
    report_totals(total, args.match_deg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
