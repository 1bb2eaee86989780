"""±50 % sensitivity of the bistatic figures to the processing parameters issue 12 chose.

    .venv/bin/python bench/sensitivity_slam.py [--runs DIR] [--particles N] [--only NAME ...]

Reads the kept bistatic dry runs that ``bench/fidelity.py`` leaves (``DIR/<scene>/``, default
``/tmp/mmsense-fidelity/image/runs``): each run's captures become RSRP matrices once
(:func:`processing.bistatic.map_captures`, grouped per point); then, for the defaults and for
every parameter below at 0.5 and 1.5 times its value, Angle-Extract and BP-SLAM run over all
scenes and the script prints the median and the 90th percentile of the mean UE position error
and of the map OSPA (c = 5 m, p = 2, against the PA and the first-order VAs of
``truth/features.json``, as ``bench/fidelity.py`` scores). Prints; never asserts.

The parameters are those that are neither the paper's (V-A1) nor fixed by the hardware:

* ``heading_change_probability`` (0.5): share of UE particles leaving a point in a new
  direction (``processing.slam``, "Motion"); 0 is the paper's eq. (19) alone;
* ``orientation_std`` (rotator ``tolerance_deg`` / sqrt(3) = 0.29 deg): the orientation
  error added to each fitted angle's variance (``processing.bistatic``);
* ``fit_std_scale`` (1): a factor on the beam-pattern fit's standard deviations, i.e. how far
  the fit's own s² (JᵀJ)⁻¹ can be trusted (``processing.angle_extract``);
* ``sidelobe_margin_db`` (3 dB), ``epsilon_se`` (0.1) and ``epsilon_re_fraction`` (0.05) of
  Angle-Extract (not given numerically by the paper).

Also printed: the paper's dictionary angles (Algorithm 1 as written, 6 deg) against the fit,
and each of the BP-SLAM's model switches turned off (:data:`SWITCHES`: the paper's uniform
clutter instead of the double bounces the map predicts; the paper's existence update of the
PA instead of the BS that is always there).
The SLAM runs with ``--particles`` (default 10 000, for speed; the pipeline uses 1e5).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.lab import codebook_for
from processing.angle_extract import (
    DEFAULT_EPSILON_RE_FRACTION,
    DEFAULT_EPSILON_SE,
    DEFAULT_SIDELOBE_MARGIN_DB,
    angle_extract,
)
from processing.bistatic import (
    capture_jobs,
    load_bistatic,
    map_captures,
    orientation_std_deg,
)
from processing.metrics import ospa, position_errors_m
from processing.rsrp import group_rsrp_matrices
from processing.slam import SlamParams, UeTrack, run_crowdsourced

DEFAULTS: dict[str, float] = {
    "heading_change_probability": 0.5,
    "orientation_std": 1.0,  # a factor on the rotator-derived floor
    "fit_std_scale": 1.0,
    "sidelobe_margin_db": DEFAULT_SIDELOBE_MARGIN_DB,
    "epsilon_se": DEFAULT_EPSILON_SE,
    "epsilon_re_fraction": DEFAULT_EPSILON_RE_FRACTION,
}

#: SlamParams switches beyond the paper, each printed once turned off (the paper's model).
SWITCHES: tuple[str, ...] = ("second_order_clutter", "pa_always_exists")


def load_scene(run: Path) -> dict[str, Any]:
    """Per-point grouped RSRP matrices, tracks, codebooks and truth of one kept dry run."""
    run_dir, campaign = load_bistatic(run)
    results = map_captures(capture_jobs(run_dir, campaign), 1)
    by_point: dict[tuple[str, int], list[Any]] = defaultdict(list)
    for r in results:
        by_point[(r.track, r.point_index)].append(r.matrix)
    tracks = []
    for tr in campaign.plan.ue_tracks:
        steps = sorted(k[1] for k in by_point if k[0] == tr.name)
        if steps:
            mats = [group_rsrp_matrices(by_point[(tr.name, s)]) for s in steps]
            truth_xy = np.array([tr.points_m[s] for s in steps], float)
            tracks.append((truth_xy, mats))
    truth = json.loads((run_dir.truth / "features.json").read_text())
    return {
        "campaign": campaign,
        "tracks": tracks,
        "truth_xy": np.array([(f["x"], f["y"]) for f in truth["features"]], float).reshape(-1, 2),
        "ue_cb": codebook_for(campaign.instruments.ue_array),
        "bs_cb": codebook_for(campaign.instruments.bs_array),
        "floor_deg": orientation_std_deg(campaign),
    }


def score(
    scene: dict[str, Any],
    values: dict[str, float],
    method: str,
    particles: int,
    switches_off: tuple[str, ...] = (),
):
    """Mean UE error and map OSPA of one scene with the given parameter values."""
    c = scene["campaign"]
    inputs = []
    for truth_xy, mats in scene["tracks"]:
        z, std = [], []
        for m in mats:
            paths = angle_extract(
                m,
                angle_method=method,
                ue_codebook=scene["ue_cb"],
                bs_codebook=scene["bs_cb"],
                sidelobe_margin_db=values["sidelobe_margin_db"],
                epsilon_se=values["epsilon_se"],
                epsilon_re_fraction=values["epsilon_re_fraction"],
            )
            z.append(np.array([[p.aod_deg, p.aoa_deg] for p in paths]).reshape(-1, 2))
            fit = np.array([[p.aod_std_deg, p.aoa_std_deg] for p in paths]).reshape(-1, 2)
            floor = values["orientation_std"] * scene["floor_deg"]
            std.append(np.sqrt((values["fit_std_scale"] * fit) ** 2 + floor**2))
        stds = std if method == "fit" else None
        inputs.append(UeTrack(tuple(truth_xy[0]), z, angle_std_deg=stds))
    prm = SlamParams.from_processing(c.processing, n_particles=particles)
    p_turn = values["heading_change_probability"] if method == "fit" else 0.0
    prm = replace(prm, heading_change_probability=min(p_turn, 1.0))
    prm = replace(prm, **dict.fromkeys(switches_off, False))
    results = run_crowdsourced(prm, c.plan.bs_position_m, inputs)
    err = np.concatenate(
        [
            position_errors_m(t, r.ue_xy_m)
            for (t, _), r in zip(scene["tracks"], results, strict=True)
        ]
    )
    est = results[-1].estimates[-1].feature_xy_m()
    return float(np.mean(err)), ospa(scene["truth_xy"], est, c_m=5.0, p=2.0)


def summary(
    scenes: list[dict[str, Any]],
    values: dict[str, float],
    method: str,
    n: int,
    switches_off: tuple[str, ...] = (),
) -> str:
    figures = np.array([score(s, values, method, n, switches_off) for s in scenes])
    med, p90 = np.median(figures, axis=0), np.percentile(figures, 90, axis=0)
    return f"{med[0]:8.3f} {p90[0]:8.3f} {med[1]:8.3f} {p90[1]:8.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("/tmp/mmsense-fidelity/image/runs"))
    parser.add_argument("--particles", type=int, default=10_000)
    parser.add_argument("--only", nargs="*", default=None, help="parameters to vary")
    args = parser.parse_args()
    runs = sorted(p for p in args.runs.iterdir() if (p / "truth" / "features.json").is_file())
    bistatic = []
    for run in runs:
        try:
            bistatic.append(load_scene(run))
        except Exception as exc:
            print(f"skip {run.name}: {exc}")
    if not bistatic:
        raise SystemExit(f"{args.runs}: no bistatic dry runs (run bench/fidelity.py first)")
    print(f"{len(bistatic)} scene(s) from {args.runs}, {args.particles} particles")
    print(f"{'setting':40s} {'ue med':>8s} {'ue p90':>8s} {'ospa med':>8s} {'ospa p90':>8s}")
    t0 = time.perf_counter()
    n = args.particles
    print(
        f"{'dictionary angles (paper, 6 deg)':40s} {summary(bistatic, DEFAULTS, 'dictionary', n)}"
    )
    print(f"{'fit, defaults':40s} {summary(bistatic, DEFAULTS, 'fit', n)}")
    for name in SWITCHES if args.only is None else ():
        label = f"{name} off (paper)"
        print(f"{label:40s} {summary(bistatic, DEFAULTS, 'fit', n, (name,))}", flush=True)
    for name in args.only or list(DEFAULTS):
        for factor in (0.5, 1.5):
            values = dict(DEFAULTS)
            values[name] = DEFAULTS[name] * factor
            label = f"{name} x{factor:g} ({values[name]:.3g})"
            print(f"{label:40s} {summary(bistatic, values, 'fit', n)}", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
