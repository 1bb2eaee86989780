"""Monostatic processing of a run directory: captures -> charts -> detections -> maps -> scores.

Stages (sections III, IV and VI of the mapping paper):

1. per location, a pure function (:func:`process_location`, mapped over a process pool): read
   the location's SigMF captures and the transmitted reference, OFDM-demodulate each direction's
   record, coherently integrate against X_m, form the LS chart (eq. 34) and the sparse chart
   (eq. 14, by the accelerated solver), and detect targets;
2. over the trajectory (:func:`process_run`): the ISTA-based and grid-based static maps,
   measurement selection, IMM-EKF tracking and IMM smoothing, GOSPA against the simulator's
   ground truth when the run has one, and the figures;
3. the run directory's ``processed/`` files (ARCHITECTURE.md): ``detections.csv``,
   ``scatterers.csv``, ``metrics.json``, ``figures/*.png``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from collections import defaultdict
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from acquisition.config import MonostaticCampaign, parse_config
from acquisition.integrity import damaged_captures, intact_meta_paths
from acquisition.nr import Numerology, ofdm_demodulate
from acquisition.recorder import read_capture, read_reference
from acquisition.run_dir import RunDirectory
from instruments.antennas import HornAntenna, cart_antenna_positions
from instruments.validation import read_yaml
from processing.detection import (
    Detection,
    LocationScan,
    detect_targets,
    detections_to_rows,
    full_circle_sector_deg,
    is_full_circle,
    noise_lambda,
)
from processing.figures import chart_figure, gospa_figure, maps_figure
from processing.floorplan import FloorPlan, load_floor_plan
from processing.imm import ImmParams, ImmTracker, TrackEstimate
from processing.imm_smoother import SmoothedEstimate, scatterer_rows, smooth_tracks
from processing.metrics import gospa
from processing.range_angle import (
    RangeAngleGrid,
    RangeAngleModel,
    coherent_integration,
    estimate_noise_variance,
    fista_chart,
    ista_chart,
    ls_chart,
    ls_noise_std,
)
from processing.selection import MeasurementSelector
from processing.static_map import grid_static_map, ista_map_points, location_chart, map_rows

log = logging.getLogger("mmsense.processing")

LOAD_OHM = 50.0
LOCATION_PERIOD_S = 1.0  # nominal time between sensing locations (the tracking time step)


class ProcessingError(ValueError):
    """A run directory cannot be processed (missing captures, reference or config)."""


@dataclass(frozen=True)
class LocationJob:
    """Everything :func:`process_location` needs, picklable for a process pool."""

    run_dir: str
    location: int
    position_m: tuple[float, float]
    heading_deg: float
    capture_ids: tuple[str, ...]  # one per scan direction, in direction order
    directions_deg: tuple[float, ...]
    antenna_separation_m: float
    horn_gain_dbi: float
    horn_beamwidth_deg: float
    scs_khz: int
    fft_size: int
    n_symbols: int
    n_active: int
    max_range_m: float
    range_cells: int
    angle_cells: int
    ista_lambda: float
    ista_lambda_policy: str
    ista_beta: float
    sparse_solver: str
    ista_max_iter: int
    ista_tol: float
    window: str
    min_separation_m: float
    min_separation_deg: float
    max_targets: int
    dynamic_range_db: float
    min_range_m: float


@dataclass
class LocationResult:
    """One location's charts (magnitudes) and detections."""

    scan: LocationScan
    ls_chart: np.ndarray  # |B_LS|, float32 (C_R, C_phi)
    sparse_chart: np.ndarray  # |B_ISTA|, float32
    iterations: int
    noise_std: float
    seconds: float
    grid: RangeAngleGrid = field(repr=False, default_factory=RangeAngleGrid)


def _volts_to_sqrt_mw(x: np.ndarray) -> np.ndarray:
    """Analyzer I/Q in volts into 50 ohm (P = |x|^2 / 2R) as amplitudes with |x|^2 in mW."""
    return x * math.sqrt(1e3 / (2 * LOAD_OHM))


def _sector(job: LocationJob) -> tuple[float, float]:
    """The chart's angle span: the scan sector, or the whole circle for a full-circle scan
    (cells uniform around it, so the angle axis is circular: processing.detection)."""
    lo, hi = min(job.directions_deg), max(job.directions_deg)
    if is_full_circle(job.directions_deg):
        return full_circle_sector_deg(lo, job.angle_cells)
    return (lo, hi)


def process_location(job: LocationJob) -> LocationResult:
    """Charts and detections of one location (a pure function of the captures on disk)."""
    started = time.perf_counter()
    run = Path(job.run_dir)
    _, symbols, _ = read_reference(run / "tx", "uplink_ofdm")
    numerology = Numerology(job.scs_khz, job.fft_size)
    y = np.empty((len(job.capture_ids), job.n_symbols, job.n_active), dtype=complex)
    for d, cid in enumerate(job.capture_ids):
        samples, meta = read_capture(run / "captures", cid)
        full_scale_v = float(meta["captures"][0].get("mmsense:full_scale_v", 1.0))
        x = _volts_to_sqrt_mw(samples.astype(complex) * full_scale_v)
        y[d] = ofdm_demodulate(x, numerology, job.n_symbols, job.n_active)
    offsets = (np.arange(job.n_active) - job.n_active // 2) * job.scs_khz * 1e3
    grid = RangeAngleGrid(job.max_range_m, job.range_cells, job.angle_cells, _sector(job))
    horn = HornAntenna(job.horn_gain_dbi, job.horn_beamwidth_deg)
    model = RangeAngleModel.build(grid, offsets, np.asarray(job.directions_deg), horn, horn)
    z = coherent_integration(y, symbols)
    ls = ls_chart(z, model, window=job.window)
    noise_variance = estimate_noise_variance(y, symbols)
    noise_std = ls_noise_std(model, noise_variance, symbols, window=job.window)
    solver = fista_chart if job.sparse_solver == "fista" else ista_chart
    if job.ista_lambda_policy == "noise":
        lam, lam_scale = noise_lambda(model, noise_variance, symbols), "absolute"
    else:
        lam, lam_scale = job.ista_lambda, "relative"
    sparse = solver(
        z,
        model,
        lam=lam,
        lam_scale=lam_scale,
        beta=job.ista_beta,
        tol=job.ista_tol,
        max_iter=job.ista_max_iter,
    )
    detections = detect_targets(
        sparse.chart,
        grid,
        d_ant_m=job.antenna_separation_m,
        ue_xy_m=job.position_m,
        ue_heading_deg=job.heading_deg,
        reference_chart=ls,
        noise_std=noise_std,
        rss_offset_db=20 * math.log10(model.boresight_gain),
        min_separation_m=job.min_separation_m,
        min_separation_deg=job.min_separation_deg,
        max_targets=job.max_targets,
        dynamic_range_db=job.dynamic_range_db,
        min_range_m=job.min_range_m,
    )
    tx_xy, rx_xy = cart_antenna_positions(job.position_m, job.heading_deg, job.antenna_separation_m)
    scan = LocationScan(
        location=job.location,
        time_s=job.location * LOCATION_PERIOD_S,
        ue_xy_m=tuple(job.position_m),
        ue_heading_deg=job.heading_deg,
        tx_xy_m=(float(tx_xy[0]), float(tx_xy[1])),
        rx_xy_m=(float(rx_xy[0]), float(rx_xy[1])),
        detections=tuple(detections),
    )
    return LocationResult(
        scan=scan,
        ls_chart=np.abs(ls).astype(np.float32),
        sparse_chart=np.abs(sparse.chart).astype(np.float32),
        iterations=sparse.iterations,
        noise_std=float(np.median(noise_std)),
        seconds=time.perf_counter() - started,
        grid=grid,
    )


def location_jobs(run_dir: RunDirectory, campaign: MonostaticCampaign) -> list[LocationJob]:
    """One job per location from the run's captures (their metadata says where they were)."""
    by_location: dict[int, list[tuple[int, str, dict[str, Any]]]] = defaultdict(list)
    for meta_path in intact_meta_paths(run_dir):  # sha512 verified (acquisition.integrity)
        meta = json.loads(meta_path.read_text())
        cap = meta["captures"][0]
        cid = meta_path.name.removesuffix(".sigmf-meta")
        by_location[int(cap["mmsense:location"])].append(
            (int(cap["mmsense:direction_index"]), cid, cap)
        )
    if not by_location:
        raise ProcessingError(f"{run_dir.captures}: no complete captures to process")
    p, w = campaign.processing, campaign.waveform
    jobs = []
    for loc in sorted(by_location):
        entries = sorted(by_location[loc])
        first = entries[0][2]
        jobs.append(
            LocationJob(
                run_dir=str(run_dir.path),
                location=loc,
                position_m=tuple(float(v) for v in first["mmsense:position_m"]),
                heading_deg=float(first["mmsense:orientation_deg"]),
                capture_ids=tuple(cid for _, cid, _ in entries),
                directions_deg=tuple(float(c["mmsense:direction_deg"]) for _, _, c in entries),
                antenna_separation_m=campaign.antenna_separation_m,
                horn_gain_dbi=campaign.horn_gain_dbi,
                horn_beamwidth_deg=campaign.horn_beamwidth_deg,
                scs_khz=w.scs_khz,
                fft_size=w.fft_size,
                n_symbols=w.n_symbols,
                n_active=w.n_active,
                max_range_m=p.max_range_m,
                range_cells=p.range_cells,
                angle_cells=p.angle_cells,
                ista_lambda=p.ista_lambda,
                ista_lambda_policy=p.ista_lambda_policy,
                ista_beta=min(p.ista_beta, 0.5) if p.sparse_solver == "fista" else p.ista_beta,
                sparse_solver=p.sparse_solver,
                ista_max_iter=p.ista_max_iter,
                ista_tol=p.ista_tol,
                window=p.window,
                min_separation_m=p.min_separation_m,
                min_separation_deg=p.min_separation_deg,
                max_targets=p.max_targets,
                dynamic_range_db=p.dynamic_range_db,
                min_range_m=p.min_range_m,
            )
        )
    return jobs


def map_locations(jobs: Sequence[LocationJob], workers: int | None) -> list[LocationResult]:
    """Run :func:`process_location` for every job, in parallel over ``workers`` processes."""
    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(jobs) == 1:
        return [process_location(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        return list(pool.map(process_location, jobs))


def write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k, "") for k in columns})


DETECTION_COLUMNS = ("location", "range_m", "angle_deg", "x", "y", "rss_db")
SCATTERER_COLUMNS = ("method", "location", "x", "y", "var_x", "var_y", "cov_xy", "track")


def load_monostatic(run_path: str | Path) -> tuple[RunDirectory, MonostaticCampaign]:
    run_dir = RunDirectory.open(run_path)
    campaign = parse_config(read_yaml(run_dir.config_path), str(run_dir.config_path))
    if not isinstance(campaign, MonostaticCampaign):
        raise ProcessingError(f"{run_dir.path} is a {campaign.kind} run, not monostatic")
    return run_dir, campaign


def detections_of(results: Sequence[LocationResult]) -> list[tuple[int, Detection]]:
    return [(r.scan.location, d) for r in results for d in r.scan.detections]


# ----------------------------------------------------------------------------- the run


def _truth_targets(run_dir: RunDirectory) -> dict[int, np.ndarray] | None:
    """Per location, the true visible targets the dry run recorded (``truth/targets.jsonl``)."""
    path = run_dir.truth / "targets.jsonl"
    if not path.is_file():
        return None
    out: dict[int, np.ndarray] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            pts = [(t["x"], t["y"]) for t in rec["targets"]]
            out[int(rec["location"])] = np.array(pts, dtype=float).reshape(-1, 2)
    return out


def _floor_plan(run_dir: RunDirectory, campaign: MonostaticCampaign) -> FloorPlan | None:
    for candidate in (run_dir.truth / "scenario.yaml", Path(campaign.scenario)):
        if candidate.is_file():
            return load_floor_plan(candidate)
    return None


def _select(scans: Sequence[LocationScan], p: Any) -> list[LocationScan]:
    """Keep the measurements eq. (19) selects (single-bounce likely, or close)."""
    selector = MeasurementSelector(
        p_prior=p.p_prior_h0,
        p_th=p.p_th,
        d_th_m=p.d_th_m,
        sigma_h0_db=p.sigma_h0_db,
        sigma_h1_db=p.sigma_h1_db,
    )
    out = []
    for scan in scans:
        keep = selector.update(scan) if scan.detections else []
        out.append(
            replace(
                scan, detections=tuple(d for d, k in zip(scan.detections, keep, strict=True) if k)
            )
        )
    return out


class TrackingResult(NamedTuple):
    """What the tracking stages made of a trajectory's detections (:func:`map_by_tracking`)."""

    selected: list[LocationScan]
    tracker: ImmTracker
    filtered: list[TrackEstimate]
    smoothed: list[SmoothedEstimate]


def map_by_tracking(
    scans: Sequence[LocationScan], p: Any, *, reliability_factor: float = 1.0
) -> TrackingResult:
    """Measurement selection (eqs. 18-19), IMM-EKF tracking and IMM smoothing (IV-B..D).

    ``p`` is the config's ``processing`` section; ``reliability_factor`` scales the smoother's
    relative reliability test (1 by its definition; ``bench/sensitivity_monostatic.py``
    varies it).
    """
    selected = _select(scans, p) if p.measurement_selection else list(scans)
    tracker = ImmTracker(
        ImmParams(
            cwnv_psd_m2_s=p.cwnv_psd_m2_s,
            cwna_psd_m2_s3=p.cwna_psd_m2_s3,
            angle_std_deg=p.angle_std_deg,
            range_std_m=p.range_std_m,
            model_priors=tuple(p.model_priors),
            gate_probability=p.gate_probability,
            max_missed_steps=p.max_missed_steps,
            confirmation_hits=p.confirmation_hits,
        )
    )
    filtered = [est for scan in selected for est in tracker.step(scan)]
    smoothed = smooth_tracks(
        tracker.histories,
        max_position_std_m=p.smoother_max_std_m,
        reliability_factor=reliability_factor,
    )
    return TrackingResult(selected, tracker, filtered, smoothed)


def process_run(
    run_path: str | Path, *, workers: int | None = None, figures: bool = True
) -> dict[str, Any]:
    """Process a monostatic run directory into ``processed/`` and return its metrics."""
    run_dir, campaign = load_monostatic(run_path)
    p = campaign.processing
    out = run_dir.processed
    out.mkdir(exist_ok=True)
    timings: dict[str, float] = {}

    t = time.perf_counter()
    jobs = location_jobs(run_dir, campaign)
    results = map_locations(jobs, workers)
    timings["charts_and_detections_s"] = time.perf_counter() - t
    scans = [r.scan for r in results]

    write_csv(
        out / "detections.csv",
        [row for s in scans for row in detections_to_rows(s.location, s.detections)],
        DETECTION_COLUMNS,
    )

    t = time.perf_counter()
    ista = ista_map_points(scans)
    grid = grid_static_map(
        [
            location_chart(
                r.sparse_chart,
                r.grid,
                d_ant_m=campaign.antenna_separation_m,
                ue_xy_m=r.scan.ue_xy_m,
                ue_heading_deg=r.scan.ue_heading_deg,
            )
            for r in results
        ],
        cell_m=p.grid_cell_m,
    )
    timings["static_maps_s"] = time.perf_counter() - t

    t = time.perf_counter()
    selected, tracker, filtered, smoothed = map_by_tracking(scans, p)
    timings["tracking_s"] = time.perf_counter() - t

    rows = []
    for loc in sorted({int(v) for v in ista.location}):
        rows += map_rows("ista", loc, ista.xy_m[ista.location == loc])
    rows += map_rows("grid", None, grid.points())
    rows += scatterer_rows(filtered, "imm_filtered")
    rows += scatterer_rows(smoothed, "imm_smoothed")
    write_csv(out / "scatterers.csv", rows, SCATTERER_COLUMNS)

    per_method_points = {
        "ista": {loc: ista.xy_m[ista.location == loc] for loc in range(len(scans))},
        "imm_filtered": _by_location(filtered),
        "imm_smoothed": _by_location(smoothed),
    }
    metrics: dict[str, Any] = {
        "kind": "monostatic",
        "locations": [s.location for s in scans],
        "detections": int(sum(len(s.detections) for s in scans)),
        "selected_detections": int(sum(len(s.detections) for s in selected)),
        "tracks": len(tracker.histories),
        "confirmed_tracks": sum(1 for h in tracker.histories if h.confirmed),
        "smoothed_points": len(smoothed),
        "grid_map_points": len(grid.points()),
        "sparse_iterations": [r.iterations for r in results],
        "seconds": {**timings, "per_location_s": [round(r.seconds, 3) for r in results]},
        "workers": workers or os.cpu_count(),
    }
    truth = _truth_targets(run_dir)
    if truth is not None:
        gospa_per_method: dict[str, list[float]] = {}
        for method, by_loc in per_method_points.items():
            values, parts = [], []
            for s in scans:
                g = gospa(
                    truth.get(s.location, np.zeros((0, 2))),
                    by_loc.get(s.location, np.zeros((0, 2))),
                    c_m=p.gospa_c_m,
                    p=p.gospa_p,
                )
                values.append(g.distance_m)
                parts.append(g.to_dict())
            gospa_per_method[method] = values
            metrics[f"gospa_{method}"] = {
                "mean_m": float(np.mean(values)),
                "per_location_m": [round(v, 4) for v in values],
                "mean_localisation_m": float(np.mean([q["localisation_m"] for q in parts])),
                "missed": int(sum(q["n_missed"] for q in parts)),
                "false": int(sum(q["n_false"] for q in parts)),
            }
        metrics["gospa"] = {
            "alpha": 2,
            "c_m": p.gospa_c_m,
            "p": p.gospa_p,
            "truth": "single-bounce points and scatterers in sector and range",
        }
        ista_mean = metrics["gospa_ista"]["mean_m"]
        if ista_mean > 0:
            metrics["gospa_smoothed_over_ista"] = (
                metrics["gospa_imm_smoothed"]["mean_m"] / ista_mean
            )
    plan = _floor_plan(run_dir, campaign)
    if plan is not None and smoothed:
        d = plan.distance_to_walls_m(np.array([e.position_m for e in smoothed]))
        metrics["imm_smoothed_wall_distance_m"] = {
            "median": float(np.median(d)),
            "fraction_within_0_3_m": float(np.mean(d <= 0.3)),
        }
    metrics["damaged_captures"] = damaged_captures(run_dir)  # left out: not intact
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))

    if figures:
        fig_dir = out / "figures"
        mid = results[len(results) // 2]
        chart_figure(
            mid.ls_chart,
            mid.sparse_chart,
            mid.grid.ranges_m,
            mid.grid.angles_deg,
            mid.scan.detections,
            fig_dir / f"charts_location_{mid.scan.location:03d}.png",
            title=f"{campaign.name}: location {mid.scan.location}",
        )
        trajectory = np.array([s.ue_xy_m for s in scans])
        truth_all = np.concatenate(list(truth.values())) if truth else None
        maps_figure(
            plan,
            {
                "ISTA static map": ista.xy_m,
                "grid-based static map": grid.points(),
                "IMM filtered": np.array([e.position_m for e in filtered]),
                "IMM smoothed": np.array([e.position_m for e in smoothed]),
            },
            trajectory,
            fig_dir / "maps.png",
            truth_m=truth_all,
            title=campaign.name,
        )
        if truth is not None:
            gospa_figure(
                gospa_per_method,
                metrics["locations"],
                fig_dir / "gospa.png",
                c_m=p.gospa_c_m,
                p=p.gospa_p,
            )
    return metrics


def _by_location(estimates: Sequence[Any]) -> dict[int, np.ndarray]:
    by: dict[int, list[np.ndarray]] = defaultdict(list)
    for e in estimates:
        by[int(e.location)].append(np.asarray(e.position_m, dtype=float))
    return {loc: np.array(v).reshape(-1, 2) for loc, v in by.items()}
