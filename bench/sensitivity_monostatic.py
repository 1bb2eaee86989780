"""Sensitivity of the monostatic mapping figures to the parameters issue 11's chain chose.

    .venv/bin/python bench/sensitivity_monostatic.py [--runs /tmp/mmsense-fidelity]
        [--channel image|raytrace] [--scenes corridor-001,corridor-004] [--cache]

Re-uses the dry runs ``bench/fidelity.py`` kept (``RUNS/CHANNEL/runs/SCENE``; run fidelity
first). For every run it computes the charts and detections once with the run's processing
section (``processing.monostatic.process_location``), then re-runs measurement selection,
IMM-EKF tracking and IMM smoothing (``processing.monostatic.map_by_tracking``, the code path
of ``process_run``) with each chosen parameter at 50 %, 100 % and 150 % of its value, the
others at theirs, and prints the suite figures of issue 11 for each: median and fraction
<= 0.8 of GOSPA(IMM smoothed) / GOSPA(ISTA), the smallest per-scene fraction of smoothed
points within 0.3 m of the floor plan, the scenes whose smoothed map covers at least as much
visible wall as the ISTA map, and the missed/false counts of both maps summed over the
scenes. Scoring is ``bench/fidelity.py``'s (truth from ``truth/targets.jsonl``).

Parameters (each the value the chain uses and why, ``processing/imm.py``,
``processing/imm_smoother.py``):

* ``confirmation_hits`` 3: the first detection a track's motion model predicted;
* ``max_missed_steps`` 0: the paper's, a track is dropped at its first miss (50 %/150 % of 0
  are 0, so the table shows 0, 1 and 2 coasted misses);
* ``reliability_factor`` 1: a smoothed point is kept when its position std is at most that
  of one detection;
* ``gate_miss`` 0.01: the probability that a detection of the tracked scatterer falls
  outside the association gate (gate_probability = 1 - gate_miss, mmsense's 0.99);
* ``kind_std_factor`` 1: scales the bearing std with which ``processing.point_kinds`` tests a
  sliding track against the specular geometry (the tracker's own 10 deg; the tracking itself
  keeps it), which decides the points GOSPA scores;
* ``wall_std_factor`` 1: scales the range std with which ``processing.point_kinds`` decides
  that a point lies on a specular point's wall and how far behind a traced wall piece a ghost
  lies (the tracker's own 0.2 m; the tracking keeps it).

Switches (on in the chain, printed on and off): ``follow_cart_motion``, the cart-motion input
of the CWNA velocity (``processing/imm.py``); off is the paper's constant-velocity model.

Integer parameters are rounded (and kept >= their minimum), so 50 % of 3 hits is 2 and 150 %
is 4 (5 for 4.5 rounded half up). ``--cache`` keeps each run's detections in
``RUN/processed/detections.pkl`` for the next call. Prints, never asserts.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "bench"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

#: (name, value the chain uses, minimum) of each parameter the table varies.
PARAMETERS: tuple[tuple[str, float, float], ...] = (
    ("confirmation_hits", 3, 1),
    ("max_missed_steps", 0, 0),
    ("reliability_factor", 1.0, 0.0),
    ("gate_miss", 0.01, 0.0),
    ("kind_std_factor", 1.0, 0.0),
    ("wall_std_factor", 1.0, 0.0),
)
FACTORS = (0.5, 1.0, 1.5)
#: on/off choices of the chain (on in it), printed both ways.
SWITCHES: tuple[str, ...] = ("follow_cart_motion",)


def detections(run: Path, cache: bool) -> tuple[list[Any], Any]:
    """The run's per-location scans (charts + detections) and its processing section."""
    from processing import monostatic as mono

    run_dir, campaign = mono.load_monostatic(run)
    stored = run / "processed" / "detections.pkl"
    if cache and stored.is_file():
        return pickle.loads(stored.read_bytes()), campaign.processing
    scans = [mono.process_location(j).scan for j in mono.location_jobs(run_dir, campaign)]
    if cache:
        stored.parent.mkdir(exist_ok=True)
        stored.write_bytes(pickle.dumps(scans))
    return scans, campaign.processing


def _by_location(estimates: Any) -> dict[int, np.ndarray]:
    by: dict[int, list[np.ndarray]] = {}
    for e in estimates:
        by.setdefault(int(e.location), []).append(np.asarray(e.position_m, float))
    return {k: np.array(v).reshape(-1, 2) for k, v in by.items()}


def score(run: Path, scans: list[Any], tracking: Any) -> dict[str, float]:
    """Issue 11's figures of one run, as bench/fidelity.py computes them: GOSPA of the
    smoothed map's point targets, the wall figures of all its points (``tracking``: a
    ``processing.monostatic.TrackingResult``)."""
    import fidelity as fid

    from acquisition.scenario import load_scenario
    from processing.metrics import gospa

    truth = fid._targets(run)
    maps = {
        "ista": {s.location: np.array([[d.x, d.y] for d in s.detections]) for s in scans},
        "smooth": _by_location(tracking.point_targets),
    }
    out: dict[str, float] = {}
    for m, by in maps.items():
        vals, miss, false = [], 0, 0
        for rec in truth:
            t = np.array([[q["x"], q["y"]] for q in rec["targets"]], float).reshape(-1, 2)
            e = np.asarray(by.get(int(rec["location"]), np.zeros((0, 2)))).reshape(-1, 2)
            g = gospa(t, e, c_m=fid.GOSPA_C_M, p=fid.GOSPA_P)
            vals.append(g.distance_m)
            miss, false = miss + g.n_missed, false + g.n_false
        out[m], out[f"miss_{m}"], out[f"false_{m}"] = float(np.mean(vals)), miss, false
    out["ratio"] = out["smooth"] / out["ista"] if out["ista"] > 0 else math.nan
    scenario = load_scenario(run / "truth" / "scenario.yaml")
    segs, scat = fid.plan_segments(scenario)
    pts = fid._all(_by_location(tracking.smoothed))
    if len(pts):
        d = fid.distance_to_segments_m(pts, segs)
        if len(scat):
            d = np.minimum(d, np.min(np.linalg.norm(pts[:, None] - scat[None], axis=2), axis=1))
        out["on_plan"] = float(np.mean(d <= fid.WALL_TOL_M))
    else:
        out["on_plan"] = math.nan
    cells = fid._visible_cells(scenario, truth)
    ista_pts = fid._all({k: v.reshape(-1, 2) for k, v in maps["ista"].items()})
    out["cov_ista"], out["cov_smooth"] = fid._coverage(cells, ista_pts), fid._coverage(cells, pts)
    return out


def _value(name: str, base: float, minimum: float, factor: float) -> float:
    if isinstance(base, int) and base == 0:  # +-50 % of nothing: one and two steps instead
        return {0.5: 0, 1.0: 1, 1.5: 2}[factor]
    v = base * factor
    if isinstance(base, int):
        return max(math.floor(v + 0.5), int(minimum))
    return max(v, minimum)


def run_setting(runs: list[tuple[Path, list[Any], Any]], name: str, value: float) -> list[dict]:
    from processing.monostatic import map_by_tracking

    rows = []
    for run, scans, p in runs:
        factor, kind_factors = 1.0, (1.0, 1.0)
        if name == "reliability_factor":
            factor = float(value)
        elif name == "gate_miss":
            p = p.model_copy(update={"gate_probability": 1.0 - float(value)})
        elif name in SWITCHES:
            p = p.model_copy(update={name: bool(value)})
        elif name == "kind_std_factor":
            kind_factors = (float(value), 1.0)
        elif name == "wall_std_factor":
            kind_factors = (1.0, float(value))
        else:
            p = p.model_copy(update={name: int(value)})
        result = map_by_tracking(scans, p, reliability_factor=factor, kind_std_factors=kind_factors)
        rows.append(score(run, scans, result))
    return rows


def summary(rows: list[dict]) -> str:
    r = np.array([x["ratio"] for x in rows])
    ok = sum(x["cov_smooth"] >= x["cov_ista"] for x in rows)
    tot = {k: int(sum(x[k] for x in rows)) for k in rows[0] if k.startswith(("miss", "false"))}
    on_plan = np.nanmin([x["on_plan"] for x in rows])
    return (
        f"{np.nanmedian(r):6.3f} {np.mean(r <= 0.8):5.0%} {on_plan:7.2f}"
        f" {ok:>3}/{len(rows):<3} {tot['miss_ista']:>5}/{tot['false_ista']:<5}"
        f" {tot['miss_smooth']:>5}/{tot['false_smooth']:<5}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=Path, default=Path("/tmp/mmsense-fidelity"))
    parser.add_argument("--channel", choices=("image", "raytrace"), default="image")
    parser.add_argument("--scenes", help="scene names, comma separated (default: every kept run)")
    parser.add_argument("--cache", action="store_true", help="keep detections for the next call")
    args = parser.parse_args(argv)
    base = args.runs / args.channel / "runs"
    if args.scenes:
        dirs = [base / s for s in args.scenes.split(",")]
    else:
        dirs = sorted(d for d in base.glob("*") if (d / "truth" / "targets.jsonl").is_file())
    missing = [str(d) for d in dirs if not (d / "truth" / "targets.jsonl").is_file()]
    if missing or not dirs:
        print(f"no kept dry run at {', '.join(missing) or base} (run bench/fidelity.py first)")
        return 2
    t0 = time.perf_counter()
    runs = []
    for d in dirs:
        scans, p = detections(d, args.cache)
        runs.append((d, scans, p))
    print(f"{len(runs)} run(s) from {base}; detections in {time.perf_counter() - t0:.0f} s")
    print(
        f"{'parameter':<20} {'value':>7} {'median':>6} {'<=0.8':>5} {'on_plan':>7} {'cov':>7}"
        f" {'ista m/f':>11} {'smooth m/f':>11}"
    )
    for name, value, minimum in PARAMETERS:
        for factor in FACTORS:
            v = _value(name, value, minimum, factor)
            rows = run_setting(runs, name, v)
            print(f"{name:<20} {v:>7g} {summary(rows)}")
    for name in SWITCHES:
        for on in (True, False):
            print(f"{name:<20} {'on' if on else 'off':>7} {summary(run_setting(runs, name, on))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
