"""Fidelity of the processing over the scene suite: the development benchmark of issues 11/12.

    .venv/bin/python bench/fidelity.py --kind monostatic [--channel image|raytrace]
        [--scenes 0,3,5] [--jobs 2] [--runs DIR] [--fresh | --score-only] [--json FILE]
        [--scheduler ADDRESS]

For every scene of the suite (:mod:`sims.scene_suite`, 24 per kind; ``--scenes`` takes indices
into that list, as ``python -m sims.scene_suite list`` numbers them) it writes the scene's
scenario and config, makes a dry run through the real session machinery
(``acquisition.session.start``: simulated instruments behind the real drivers, the run
directory, ``truth/``), processes it (``processing.monostatic.process_run`` or
``processing.bistatic.process_bistatic_run``, one worker per job, or as tasks on the Dask
scheduler given by ``--scheduler``: the path of ``run_campaign.py process``), and scores the result
against the truth the dry run wrote (``sims.truth``: physics of the channel, independent of
every processing parameter). It prints one row per scene, then the median and the 90th
percentile of each column, the time taken, and writes a JSON summary (``--json``, default
``RUNS/fidelity-KIND-CHANNEL.json``) to diff runs against each other.

Dry runs are kept under ``--runs`` (default ``/tmp/mmsense-fidelity``), one directory per
channel and scene. A later call re-uses a kept dry run whose scene and simulation are unchanged
and only re-processes it, with the processing section of today's config (the defaults of
``acquisition.config`` as they are now): that is the quick loop for developing the processing.
``--fresh`` makes every dry run again; ``--score-only`` scores the kept runs' processed outputs
as they are (no dry run, no processing), e.g. after an interrupted suite. The summary file is
rewritten after every scene.

Monostatic figures (issue 11; GOSPA of the paper's VI-B: alpha = 2, c = 1 m, p = 2, per
location, averaged over the locations; truth = ``truth/targets.jsonl``'s ``targets``, the
single-bounce specular points and objects):

* ``ista``, ``filt``, ``smooth``: mean GOSPA (m) of the ISTA detections, the IMM filtered
  and the IMM smoothed points (``processed/scatterers.csv``), ``ratio`` = smooth / ista;
  ``smooth`` scores the smoothed map's point targets (its static and specular points), the
  points the paper's truth describes; ``ratio_all`` the same ratio over every smoothed point,
  the diffuse wall patches and multi-bounce ghosts too (``processing.point_kinds``);
* ``miss``/``false`` per method: GOSPA's missed and false counts summed over the locations;
* ``on_plan``: fraction of smoothed points (all kinds) within 0.3 m of a wall, a point
  scatterer or a 3-D object outline of the floor plan;
* ``cov_ista``, ``cov_smooth``: fraction of the visible wall (the union over locations of the
  range-resolution wall cells the truth lists as seen, diffuse or specular) that lies within
  0.3 m of some point of the method's map (all locations' points together), and
  ``wall_m``, the visible wall length;
* what the smoothed map's false points are: ``false_on_plan``, the share of them within 0.3 m
  of the floor plan (real diffuse wall returns, which the specular truth does not list), and
  an oracle that removes every false smoothed point: ``ratio_no_false``, the GOSPA ratio it
  would give, and ``cov_no_false``, the wall coverage left (rejecting clutter alone cannot
  go below that ratio, and it costs that coverage).

Bistatic figures (issue 12): ``ue_err``, the mean UE position error over every track step (m;
``processed/trajectory.csv`` against the plan's true points), ``ospa``, the map OSPA
(c = 5 m, p = 2) of ``processed/features.csv`` against the PA and the first-order VAs of
``truth/features.json`` (the paper's map), split as ``ospa**2 = ospa_loc**2 + ospa_card**2``
into the features matched closer than c (``n_matched`` of them, their errors) and the rest
(c for every feature missed, extra, or placed c or more away), ``ospa_all`` against all
orders the channel produced, and the counts of true and estimated features. For a scene with
several UEs, ``ospa_1ue`` is the median over its UEs of the map OSPA each UE's track gives
alone (its own ``processed/angles.csv`` paths through the same SLAM), and the summary prints
the share of those scenes whose crowdsourced map is no worse (issue 12).

Time. Each scene reports its wall and CPU seconds, the suite its total (CPU seconds do not
depend on what else the machine runs). Measured on 2 cores shared with other jobs (load
15-25): a monostatic scene (6 locations x 36 directions) costs about 25-30 CPU s to process
and some more to simulate, 5-10 min of wall time at that load; a bistatic scene (8-19 points x
9 orientation pairs) 60-135 CPU s on the raytrace backend, 9-30 min at load ~20. The dry
runs also wait for simulated rotators (time-compressed 20x), so ``--jobs`` above the core
count gains while they run. Keep the dry runs (the default) and re-process: that skips the
simulation.

Developing the processing: run the suite once, then after each change re-run the same command
(it re-processes the kept dry runs with the processing section of the shipped configs and the
defaults of ``acquisition.config`` as they are now) and diff the JSON summaries. Scores use
only ``truth/`` and ``processed/``; the truth never depends on a processing parameter.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: The papers' metric parameters (mapping paper VI-B; SLAM paper / project OSPA).
GOSPA_C_M, GOSPA_P = 1.0, 2.0
OSPA_C_M, OSPA_P = 5.0, 2.0
#: Issue 11's wall tolerance.
WALL_TOL_M = 0.3
#: ``imm_smoothed`` is the smoothed map's point targets (static and specular points), the
#: points the paper's GOSPA scores; ``imm_smoothed_all`` adds its diffuse wall patches and
#: multi-bounce ghosts (``processing.point_kinds``): every point, which the wall figures use.
METHODS = ("ista", "imm_filtered", "imm_smoothed", "imm_smoothed_all")
SHORT = {
    "ista": "ista",
    "imm_filtered": "filt",
    "imm_smoothed": "smooth",
    "imm_smoothed_all": "all",
}


# ------------------------------------------------------------------------------ one scene


def run_scene(
    kind: str,
    index: int,
    channel: str,
    runs: str,
    fresh: bool,
    score_only: bool = False,
    scheduler: str | None = None,
    cart_locations: int | None = None,
) -> dict[str, Any]:
    """Dry run (or re-use), process and score scene ``index`` of the suite; never raises.

    The dry run's and the processing's console output goes to ``RUNS/CHANNEL/logs/SCENE.log``.
    """
    import contextlib
    import resource

    t0 = time.perf_counter()
    cpu0 = _cpu_s(resource)
    from sims.scene_suite import BISTATIC_SEEDS, CART_LOCATIONS, MONOSTATIC_SEEDS, scene

    seeds = MONOSTATIC_SEEDS if kind == "monostatic" else BISTATIC_SEEDS
    sc = scene(kind, seeds[index], cart_locations or CART_LOCATIONS)
    out: dict[str, Any] = {"index": index, "seed": sc.seed, "scene": sc.name}
    log = Path(runs) / channel / "logs" / f"{sc.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w", encoding="utf-8") as f, contextlib.redirect_stdout(f):
        try:
            if score_only:
                run_path = Path(runs) / channel / "runs" / sc.name
                out["state"] = "scored"
            else:
                run_path, simulated = _dry_run(sc, channel, Path(runs), fresh)
                out["state"] = "simulated" if simulated else "re-processed"
            t1 = time.perf_counter()
            if kind == "monostatic":
                from processing.monostatic import process_run

                if not score_only:
                    _process(process_run, run_path, scheduler)
                out.update(score_monostatic(run_path))
            else:
                from processing.bistatic import process_bistatic_run

                if not score_only:
                    _process(process_bistatic_run, run_path, scheduler)
                out.update(score_bistatic(run_path))
            out["process_s"] = round(time.perf_counter() - t1, 1)
            out["run_dir"] = str(run_path)
        except Exception as exc:  # a failing scene is reported, the suite carries on
            out["error"] = f"{type(exc).__name__}: {exc}"
            out["traceback"] = traceback.format_exc()
            print(out["traceback"])
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["cpu_s"] = round(_cpu_s(resource) - cpu0, 1)
    return out


def _process(process_run: Any, run_path: Path, scheduler: str | None) -> None:
    """The path of ``run_campaign.py process`` (processing.pipeline): in this job's process,
    or as tasks on the Dask scheduler at ``scheduler`` (processing.cluster)."""
    if scheduler is None:
        process_run(run_path, workers=1, figures=False)
        return
    from processing.cluster import open_client

    with open_client(scheduler) as client:
        process_run(run_path, figures=False, client=client)


def _cpu_s(resource: Any) -> float:
    """CPU seconds (user + system) of this process and its finished children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved config without what does not change the simulation."""
    return {k: v for k, v in config.items() if k not in ("processing", "scenario")}


def _dry_run(sc: Any, channel: str, runs: Path, fresh: bool) -> tuple[Path, bool]:
    """The scene's dry run directory: re-used when its scene and simulation are unchanged
    (its processing section then replaced by today's), made otherwise."""
    import shutil

    import yaml

    from acquisition import session
    from acquisition.config import load_config

    scene_dir = runs / channel / "scenes" / sc.name
    run_path = runs / channel / "runs" / sc.name
    config_path = sc.write(scene_dir, channel)
    campaign = load_config(config_path)
    wanted = campaign.model_dump(mode="json")
    scenario_now = (scene_dir / f"{sc.name}.scenario.yaml").read_text()
    done = run_path / "truth" / "scenario.yaml"
    if not fresh and done.is_file() and (run_path / "config.yaml").is_file():
        have = yaml.safe_load((run_path / "config.yaml").read_text())
        finished = any(
            json.loads(line).get("event") == "finished"
            for line in (run_path / "manifest.jsonl").read_text().splitlines()
            if line.strip()
        )
        if (
            finished
            and _comparable(have) == _comparable(wanted)
            and done.read_text() == scenario_now
        ):
            have["processing"] = wanted["processing"]
            (run_path / "config.yaml").write_text(yaml.safe_dump(have, sort_keys=False))
            return run_path, False
    if run_path.exists():
        shutil.rmtree(run_path)
    run_path.parent.mkdir(parents=True, exist_ok=True)
    run_dir, outcome = session.start(config_path, run_path, dry=True, live=False)
    if outcome.interrupted or outcome.skipped:
        raise RuntimeError(f"dry run incomplete: {outcome}")
    return run_dir.path, True


# ------------------------------------------------------------------------------ scoring


def _targets(run: Path) -> list[dict[str, Any]]:
    path = run / "truth" / "targets.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _map_points(run: Path) -> dict[str, dict[int, np.ndarray]]:
    import csv

    from processing.point_kinds import is_point_target

    by: dict[str, dict[int, list[tuple[float, float]]]] = {m: {} for m in METHODS}
    with open(run / "processed" / "scatterers.csv", newline="") as f:
        for row in csv.DictReader(f):
            m, loc = row["method"], row["location"]
            if m not in by or loc == "":
                continue
            xy = (float(row["x"]), float(row["y"]))
            if m == "imm_smoothed":
                by["imm_smoothed_all"].setdefault(int(loc), []).append(xy)
                if row.get("kind") and not is_point_target(row["kind"]):
                    continue  # (files from before the kinds hold point targets only)
            by[m].setdefault(int(loc), []).append(xy)
    return {m: {k: np.array(v).reshape(-1, 2) for k, v in d.items()} for m, d in by.items()}


def plan_segments(scenario: Any) -> tuple[np.ndarray, np.ndarray]:
    """Wall segments and 3-D object outlines (S, 2, 2), and point scatterers (K, 2)."""
    segs = [np.array([w.a, w.b], float) for w in scenario.walls]
    for o in getattr(scenario, "objects", []) or []:
        c = np.array(o.center, float)
        if o.shape == "box":
            lx, ly = o.size_m
            yaw = math.radians(o.yaw_deg)
            u = np.array([math.cos(yaw), math.sin(yaw)])
            v = np.array([-u[1], u[0]])
            corners = [
                c + sx * lx / 2 * u + sy * ly / 2 * v
                for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
            ]
        else:
            ang = np.linspace(0, 2 * math.pi, 33)
            corners = [c + o.radius_m * np.array([math.cos(a), math.sin(a)]) for a in ang[:-1]]
        segs += [
            np.array([corners[i], corners[(i + 1) % len(corners)]]) for i in range(len(corners))
        ]
    pts = scenario.scatterer_positions()
    return np.array(segs, float).reshape(-1, 2, 2), pts


def distance_to_segments_m(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from each point (K, 2) to the nearest segment (S, 2, 2)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(segs) == 0 or len(pts) == 0:
        return np.full(len(pts), math.inf)
    a, b = segs[:, 0], segs[:, 1]
    ab = b - a
    den = np.maximum(np.einsum("wi,wi->w", ab, ab), 1e-18)
    t = np.clip(np.einsum("kwi,wi->kw", pts[:, None, :] - a[None], ab) / den, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(pts[:, None, :] - nearest, axis=2), axis=1)


def score_monostatic(run: Path) -> dict[str, Any]:
    """GOSPA per method, missed/false, and issue 11's wall metrics, from the run's files."""
    from acquisition.scenario import load_scenario
    from processing.metrics import gospa

    truth = _targets(run)
    maps = _map_points(run)
    out: dict[str, Any] = {"locations": len(truth)}
    for m in METHODS:
        vals, miss, false = [], 0, 0
        for rec in truth:
            t = np.array([[p["x"], p["y"]] for p in rec["targets"]], float).reshape(-1, 2)
            e = maps[m].get(int(rec["location"]), np.zeros((0, 2)))
            g = gospa(t, e, c_m=GOSPA_C_M, p=GOSPA_P)
            vals.append(g.distance_m)
            miss += g.n_missed
            false += g.n_false
        out[SHORT[m]] = float(np.mean(vals))
        out[f"miss_{SHORT[m]}"] = miss
        out[f"false_{SHORT[m]}"] = false
    out["truth_points"] = int(sum(len(r["targets"]) for r in truth))
    out["ratio"] = out["smooth"] / out["ista"] if out["ista"] > 0 else math.nan
    out["ratio_all"] = out["all"] / out["ista"] if out["ista"] > 0 else math.nan

    scenario = load_scenario(run / "truth" / "scenario.yaml")
    segs, scat = plan_segments(scenario)
    smooth = _all(maps["imm_smoothed_all"])  # the wall figures: every point of the map
    if len(smooth):
        out["on_plan"] = float(np.mean(_plan_distance_m(smooth, segs, scat) <= WALL_TOL_M))
    else:
        out["on_plan"] = math.nan
    cells = _visible_cells(scenario, truth)
    out["wall_m"] = float(sum(np.linalg.norm(c[1] - c[0]) for c in cells))
    for m, key in (("ista", "cov_ista"), ("imm_smoothed_all", "cov_smooth")):
        out[key] = _coverage(cells, _all(maps[m]))
    out.update(_without_false_smoothed(truth, maps["imm_smoothed"], segs, scat, cells, out["ista"]))
    return out


def _plan_distance_m(points: np.ndarray, segs: np.ndarray, scat: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest wall, object outline or point scatterer."""
    d = distance_to_segments_m(points, segs)
    if len(scat) and len(points):
        d = np.minimum(d, np.min(np.linalg.norm(points[:, None] - scat[None], axis=2), axis=1))
    return d


def _without_false_smoothed(
    truth: Sequence[dict[str, Any]],
    smoothed: dict[int, np.ndarray],
    segs: np.ndarray,
    scat: np.ndarray,
    cells: list[np.ndarray],
    ista_gospa_m: float,
) -> dict[str, float]:
    """What the smoothed map's false points are and what they cost: the share of them on the
    plan (within WALL_TOL_M: real diffuse returns that the specular truth does not list), and
    the GOSPA ratio to ISTA's (mean ``ista_gospa_m``) and the wall coverage of the smoothed
    map with every false point removed (an oracle, not a method: the bound that rejecting
    clutter alone can reach)."""
    from processing.metrics import gospa, gospa_false_estimates

    kept, false, gospa_kept = [], [], []
    for rec in truth:
        t = np.array([[p["x"], p["y"]] for p in rec["targets"]], float).reshape(-1, 2)
        e = smoothed.get(int(rec["location"]), np.zeros((0, 2)))
        is_false = gospa_false_estimates(t, e, c_m=GOSPA_C_M, p=GOSPA_P)
        kept.append(e[~is_false])
        false.append(e[is_false])
        gospa_kept.append(gospa(t, e[~is_false], c_m=GOSPA_C_M, p=GOSPA_P).distance_m)
    false_xy = np.concatenate([*false, np.zeros((0, 2))])
    on_plan = _plan_distance_m(false_xy, segs, scat) <= WALL_TOL_M
    return {
        "false_on_plan": float(np.mean(on_plan)) if len(false_xy) else math.nan,
        "ratio_no_false": (
            float(np.mean(gospa_kept)) / ista_gospa_m
            if gospa_kept and ista_gospa_m > 0
            else math.nan
        ),
        "cov_no_false": _coverage(cells, np.concatenate([*kept, np.zeros((0, 2))])),
    }


def _all(by_location: dict[int, np.ndarray]) -> np.ndarray:
    return np.concatenate([*by_location.values(), np.zeros((0, 2))])


def _visible_cells(scenario: Any, truth: Sequence[dict[str, Any]]) -> list[np.ndarray]:
    """The seen wall cells (union over locations) as segments [a, b] on their walls."""
    keys: dict[tuple[int, int], float] = {}
    for rec in truth:
        for r in list(rec.get("diffuse", [])) + [t for t in rec["targets"] if "cell" in t]:
            if r.get("wall") is not None:
                keys[(int(r["wall"]), int(r["cell"]))] = float(r.get("cell_m", 0.0)) or keys.get(
                    (int(r["wall"]), int(r["cell"])), 0.0
                )
    res = max([v for v in keys.values() if v > 0], default=0.375)
    cells = []
    for w, c in sorted(keys):
        a = np.array(scenario.walls[w].a, float)
        b = np.array(scenario.walls[w].b, float)
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        t0, t1 = max(0.0, c * res), min(length, (c + 1) * res)
        if t1 > t0:
            cells.append(np.array([a + t0 * u, a + t1 * u]))
    return cells


def _coverage(cells: list[np.ndarray], points: np.ndarray) -> float:
    """Fraction of the cells' length within WALL_TOL_M of some point (0.05 m samples)."""
    if not cells:
        return math.nan
    total = covered = 0.0
    for seg in cells:
        length = float(np.linalg.norm(seg[1] - seg[0]))
        n = max(1, math.ceil(length / 0.05))
        s = seg[0] + ((np.arange(n) + 0.5) / n)[:, None] * (seg[1] - seg[0])
        total += length
        if len(points):
            d = np.min(np.linalg.norm(s[:, None] - points[None], axis=2), axis=1)
            covered += length * float(np.mean(d <= WALL_TOL_M))
    return covered / total


def score_bistatic(run: Path) -> dict[str, Any]:
    """Mean UE position error and map OSPA against ``truth/features.json``."""
    import csv

    import yaml

    from processing.metrics import ospa, ospa_parts

    config = yaml.safe_load((run / "config.yaml").read_text())
    true_tracks = {t["name"]: np.array(t["points_m"], float) for t in config["plan"]["ue_tracks"]}
    errors = []
    with open(run / "processed" / "trajectory.csv", newline="") as f:
        for row in csv.DictReader(f):
            p = true_tracks[row["ue"]][int(row["step"])]
            errors.append(math.hypot(float(row["x"]) - p[0], float(row["y"]) - p[1]))
    with open(run / "processed" / "features.csv", newline="") as f:
        est = np.array([(float(r["x"]), float(r["y"])) for r in csv.DictReader(f)]).reshape(-1, 2)
    truth = json.loads((run / "truth" / "features.json").read_text())
    first = np.array([(f["x"], f["y"]) for f in truth["features"]], float).reshape(-1, 2)
    every = np.array(
        [(f["x"], f["y"]) for f in truth["features"] + truth.get("higher_order_features", [])],
        float,
    ).reshape(-1, 2)
    parts = ospa_parts(first, est, c_m=OSPA_C_M, p=OSPA_P)
    return {
        "ospa_1ue": _single_ue_ospa(run, first) if len(true_tracks) > 1 else math.nan,
        "ue_err": float(np.mean(errors)) if errors else math.nan,
        "ue_err_max": float(np.max(errors)) if errors else math.nan,
        "ospa": parts.distance_m,
        "ospa_loc": parts.localisation_m,
        "ospa_card": parts.cardinality_m,
        "n_matched": parts.n_matched,
        "ospa_all": ospa(every, est, c_m=OSPA_C_M, p=OSPA_P),
        "n_true": len(first),
        "n_true_all": len(every),
        "n_est": len(est),
        "steps": len(errors),
    }


class _AnglesOfPoint:
    """One point's paths as ``processed/angles.csv`` holds them, for the SLAM stage."""

    def __init__(self, rows: list[dict[str, str]]):
        keys = (("aod_deg", "aoa_deg"), ("aod_std_deg", "aoa_std_deg"))
        self._z, self._std = (
            np.array([[float(r[a]), float(r[b])] for r in rows], float).reshape(-1, 2)
            for a, b in keys
        )

    def measurements_deg(self) -> np.ndarray:
        return self._z

    def angle_std_deg(self) -> np.ndarray:
        return self._std


def _single_ue_ospa(run: Path, truth_xy: np.ndarray) -> float:
    """Median over the run's UEs of the map OSPA that UE's track alone gives (the same
    Angle-Extract paths, ``processed/angles.csv``, and SLAM as the pipeline), to compare
    with the crowdsourced map of all UEs (issue 12: multi-UE no worse than single-UE)."""
    import csv

    from acquisition.config import load_config
    from processing.bistatic import slam_tracks
    from processing.metrics import ospa

    campaign = load_config(run / "config.yaml")
    rows: dict[tuple[str, int], list[dict[str, str]]] = {}
    with open(run / "processed" / "angles.csv", newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault((r["ue"], int(r["step"])), []).append(r)
    values = []
    for tr in campaign.plan.ue_tracks:
        alone = campaign.model_copy(
            update={"plan": campaign.plan.model_copy(update={"ue_tracks": [tr]})}
        )
        points = {
            (tr.name, k): _AnglesOfPoint(rows.get((tr.name, k), []))
            for k in range(len(tr.points_m))
        }
        est = np.array([f.xy for f in slam_tracks(alone, points).final], float).reshape(-1, 2)  # type: ignore[arg-type]
        values.append(ospa(truth_xy, est, c_m=OSPA_C_M, p=OSPA_P))
    return float(np.median(values))


# ------------------------------------------------------------------------------ the suite

COLUMNS = {
    "monostatic": [
        ("ista", "{:.3f}"),
        ("filt", "{:.3f}"),
        ("smooth", "{:.3f}"),
        ("ratio", "{:.2f}"),
        ("ratio_all", "{:.2f}"),
        ("miss_ista", "{:d}"),
        ("false_ista", "{:d}"),
        ("miss_smooth", "{:d}"),
        ("false_smooth", "{:d}"),
        ("truth_points", "{:d}"),
        ("on_plan", "{:.2f}"),
        ("cov_ista", "{:.2f}"),
        ("cov_smooth", "{:.2f}"),
        ("wall_m", "{:.0f}"),
        ("false_on_plan", "{:.2f}"),
        ("ratio_no_false", "{:.2f}"),
        ("cov_no_false", "{:.2f}"),
    ],
    "bistatic": [
        ("ue_err", "{:.3f}"),
        ("ue_err_max", "{:.2f}"),
        ("ospa", "{:.3f}"),
        ("ospa_loc", "{:.3f}"),
        ("ospa_card", "{:.3f}"),
        ("n_matched", "{:d}"),
        ("ospa_all", "{:.3f}"),
        ("n_true", "{:d}"),
        ("n_true_all", "{:d}"),
        ("n_est", "{:d}"),
        ("ospa_1ue", "{:.3f}"),
    ],
}


def _cell(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if fmt == "{:d}":
        return str(round(value))
    return fmt.format(value)


def summarize(kind: str, results: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Median and 90th percentile of every column over the scenes that ran."""
    ok = [r for r in results if "error" not in r]
    stats: dict[str, dict[str, float]] = {"median": {}, "p90": {}}
    for key, _ in COLUMNS[kind]:
        v = np.array([r[key] for r in ok if r.get(key) is not None], float)
        v = v[np.isfinite(v)]
        stats["median"][key] = float(np.median(v)) if len(v) else math.nan
        stats["p90"][key] = float(np.percentile(v, 90)) if len(v) else math.nan
    if kind == "bistatic":
        multi = [r for r in ok if math.isfinite(r.get("ospa_1ue", math.nan))]
        stats["share"] = {
            "multi_ue_ospa_le_single_ue": float(
                np.mean([r["ospa"] <= r["ospa_1ue"] for r in multi] or [math.nan])
            ),
        }
    if kind == "monostatic":
        ratios = np.array([r["ratio"] for r in ok if math.isfinite(r.get("ratio", math.nan))])
        stats["share"] = {
            "ratio_le_0.8": float(np.mean(ratios <= 0.8)) if len(ratios) else math.nan,
            "on_plan_ge_0.9": float(
                np.mean(
                    [r["on_plan"] >= 0.9 for r in ok if math.isfinite(r["on_plan"])] or [math.nan]
                )
            ),
            "cov_smooth_ge_cov_ista": float(
                np.mean([r["cov_smooth"] >= r["cov_ista"] for r in ok] or [math.nan])
            ),
        }
    return stats


def print_table(kind: str, results: list[dict[str, Any]], stats: dict[str, Any]) -> None:
    cols = COLUMNS[kind]
    head = f"{'#':>3} {'scene':14s}" + "".join(f" {k:>12s}" for k, _ in cols)
    print(head)
    for r in sorted(results, key=lambda r: r["index"]):
        if "error" in r:
            print(f"{r['index']:>3} {r['scene']:14s} ERROR {r['error']}")
            continue
        print(
            f"{r['index']:>3} {r['scene']:14s}"
            + "".join(f" {_cell(r.get(k), f):>12s}" for k, f in cols)
        )
    for label in ("median", "p90"):
        row = stats[label]
        print(
            f"{'':>3} {label:14s}"
            + "".join(f" {_cell(row.get(k), f if f != '{:d}' else '{:.1f}'):>12s}" for k, f in cols)
        )
    if "share" in stats:
        print("share of scenes: " + ", ".join(f"{k} {v:.2f}" for k, v in stats["share"].items()))


def parse_scenes(text: str | None, n: int) -> list[int]:
    if not text:
        return list(range(n))
    out = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-", 1)
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    bad = [i for i in out if not 0 <= i < n]
    if bad:
        raise ValueError(f"--scenes: {bad} outside 0..{n - 1}")
    return out


def write_summary(
    path: Path, args: argparse.Namespace, results: list[dict[str, Any]], elapsed_s: float
) -> dict[str, Any]:
    """Write the JSON summary of the scenes done so far; return their statistics."""
    stats = summarize(args.kind, results)
    summary = {
        "kind": args.kind,
        "channel": args.channel,
        "scenes": [
            {k: v for k, v in r.items() if k != "traceback"}
            for r in sorted(results, key=lambda r: r["index"])
        ],
        "stats": stats,
        "seconds": round(elapsed_s, 1),
        "cpu_s": round(sum(r.get("cpu_s", 0.0) for r in results), 1),
        "jobs": args.jobs,
        "metrics": {
            "gospa_c_m": GOSPA_C_M,
            "gospa_p": GOSPA_P,
            "gospa_alpha": 2,
            "ospa_c_m": OSPA_C_M,
            "ospa_p": OSPA_P,
            "wall_tol_m": WALL_TOL_M,
        },
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1, default=float))
    return stats


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--kind", choices=("monostatic", "bistatic"), required=True)
    parser.add_argument("--channel", choices=("image", "raytrace"), default="image")
    parser.add_argument("--scenes", help="indices into the suite, e.g. 0,3,5 or 0-7 (default all)")
    parser.add_argument("--jobs", type=int, default=2, help="scenes run in parallel processes")
    parser.add_argument("--runs", type=Path, default=Path("/tmp/mmsense-fidelity"))
    parser.add_argument("--fresh", action="store_true", help="make every dry run again")
    parser.add_argument(
        "--scheduler", metavar="ADDRESS", help="process on this Dask scheduler (tcp://host:8786)"
    )
    parser.add_argument(
        "--score-only",
        action="store_true",
        help="score the kept runs' processed outputs as they are (no dry run, no processing)",
    )
    parser.add_argument(
        "--json", type=Path, help="summary file (default RUNS/fidelity-KIND-CHANNEL.json)"
    )
    parser.add_argument(
        "--cart-locations",
        type=int,
        metavar="N",
        help="monostatic: N cart locations per scene instead of the suite's 6 (11 fits every "
        "suite corridor; use another --runs, the runs of 6 would be replaced)",
    )
    return parser


def _run_scenes(
    args: argparse.Namespace, scenes: list[int], path: Path, t0: float
) -> list[dict[str, Any]]:
    """Run ``scenes`` in ``args.jobs`` processes, printing each and rewriting the summary."""
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [
            pool.submit(
                run_scene,
                args.kind,
                i,
                args.channel,
                str(args.runs),
                args.fresh,
                args.score_only,
                args.scheduler,
                args.cart_locations,
            )
            for i in scenes
        ]
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            state = r.get("error") or r["state"]
            print(
                f"  scene {r['index']:>2} {r['scene']}: {state}, {r['seconds']:.0f} s "
                f"({r['cpu_s']:.0f} CPU s)",
                flush=True,
            )
            # written after every scene, so an interrupted suite keeps what it measured
            write_summary(path, args, results, time.perf_counter() - t0)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    # everything the workers run is imported here, before they fork, so that every scene of a
    # suite runs the same code even while the tree is being edited
    import acquisition.session  # noqa: F401
    import processing.bistatic
    import processing.monostatic  # noqa: F401
    from sims.scene_suite import BISTATIC_SEEDS, MONOSTATIC_SEEDS

    n = len(MONOSTATIC_SEEDS if args.kind == "monostatic" else BISTATIC_SEEDS)
    try:
        scenes = parse_scenes(args.scenes, n)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"--jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    if args.cart_locations is not None and (args.kind != "monostatic" or args.cart_locations < 3):
        print("--cart-locations is for --kind monostatic and must be >= 3", file=sys.stderr)
        return 2
    path = args.json or args.runs / f"fidelity-{args.kind}-{args.channel}.json"
    t0 = time.perf_counter()
    print(
        f"{args.kind} suite, {len(scenes)} scene(s), channel {args.channel}, {args.jobs} job(s), "
        f"runs in {args.runs}",
        flush=True,
    )
    results = _run_scenes(args, scenes, path, t0)
    elapsed = time.perf_counter() - t0
    stats = write_summary(path, args, results, elapsed)
    print()
    print_table(args.kind, results, stats)
    cpu = sum(r.get("cpu_s", 0.0) for r in results)
    print(
        f"\n{len(scenes)} scene(s) in {elapsed / 60:.1f} min on {os.cpu_count()} core(s), "
        f"{args.jobs} job(s); {cpu / 60:.1f} CPU min in all"
    )
    print(f"summary: {path}")
    failed = [r for r in results if "error" in r]
    for r in failed:
        print(
            f"\nscene {r['index']} {r['scene']} failed:\n{r.get('traceback', r['error'])}",
            file=sys.stderr,
        )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
