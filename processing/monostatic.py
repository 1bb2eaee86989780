"""Monostatic processing of a run directory: captures -> charts -> detections -> maps -> scores.

The pipeline (:data:`PIPELINE`, :mod:`processing.pipeline`; sections III, IV and VI of the
mapping paper), each stage a function that runs alone:

=====================  =============================================  ========================
stage                  function: inputs -> outputs                    runs
=====================  =============================================  ========================
plan                   :func:`plan_run`: run dir -> MonostaticPlan     once, on the caller
                       (a :class:`LocationJob` per location)
charts + detections    :func:`process_location`: LocationJob ->        per location, parallel
                       LocationResult (OFDM demodulation, coherent     (a Dask task each)
                       integration, LS chart eq. 34, sparse chart
                       eq. 14, detection)
static maps            :func:`static_maps`: results -> StaticMaps      in ``finish``, one task
                       (ISTA and grid-based maps)                      per run
tracking               :func:`map_by_tracking`: scans -> selection     in ``finish``
                       (eqs. 18-19), IMM-EKF, IMM smoothing (IV-B..D),
                       the kind of each smoothed point
                       (:mod:`processing.point_kinds`)
scores                 :func:`gospa_scores`, :func:`wall_distance`     in ``finish``
outputs                :func:`write_tables`, :func:`write_figures`     in ``finish``
=====================  =============================================  ========================

``finish`` (:func:`finish_run`) writes the run directory's ``processed/`` files
(ARCHITECTURE.md): ``detections.csv``, ``scatterers.csv``, ``metrics.json``, ``figures/*.png``.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from acquisition.config import MonostaticCampaign
from acquisition.integrity import damaged_captures
from acquisition.nr import Numerology, ofdm_demodulate
from acquisition.recorder import read_reference
from acquisition.run_dir import RunDirectory
from instruments.antennas import HornAntenna, cart_antenna_positions
from processing.captures import intact_captures, read_samples
from processing.detection import (
    LocationScan,
    detect_targets,
    detections_to_rows,
    full_circle_sector_deg,
    is_full_circle,
    noise_lambda,
)
from processing.figures import chart_figure, gospa_figure, maps_figure
from processing.floorplan import FloorPlan
from processing.imm import ImmParams, ImmTracker, TrackEstimate
from processing.imm_smoother import (
    SmoothedEstimate,
    scatterer_rows,
    separate_per_location,
    smooth_tracks,
)
from processing.metrics import gospa
from processing.outputs import write_csv
from processing.pipeline import Pipeline, PlannedRun, load_run, process, run_floor_plan
from processing.point_kinds import POINT_KINDS, PointKind, classify_points, is_point_target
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
from processing.specular_wall import on_wall_lines
from processing.static_map import (
    SCATTERERS_CSV_COLUMNS,
    GridMap,
    IstaMapPoints,
    grid_static_map,
    ista_map_points,
    location_chart,
    map_rows,
)

log = logging.getLogger("mmsense.processing")

LOAD_OHM = 50.0
LOCATION_PERIOD_S = 1.0  # nominal time between sensing locations (the tracking time step)

DETECTION_COLUMNS = ("location", "range_m", "angle_deg", "x", "y", "rss_db")


class ProcessingError(ValueError):
    """A run directory cannot be processed (missing captures, reference or config)."""


# ----------------------------------------------------------------------------- per location


@dataclass(frozen=True)
class LocationJob:
    """One location's captures and the campaign: what :func:`process_location` needs
    (picklable: the config is the run's pydantic model)."""

    run_dir: str
    location: int
    position_m: tuple[float, float]
    heading_deg: float
    capture_ids: tuple[str, ...]  # one per scan direction, in direction order
    directions_deg: tuple[float, ...]
    campaign: MonostaticCampaign = field(repr=False)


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


#: Analyzer I/Q in volts into 50 ohm (P = |x|^2 / 2R) as amplitudes with |x|^2 in mW.
SQRT_MW_PER_VOLT = math.sqrt(1e3 / (2 * LOAD_OHM))


def _sector(job: LocationJob) -> tuple[float, float]:
    """The chart's angle span: the scan sector, or the whole circle for a full-circle scan
    (cells uniform around it, so the angle axis is circular: processing.detection)."""
    lo, hi = min(job.directions_deg), max(job.directions_deg)
    if is_full_circle(job.directions_deg):
        return full_circle_sector_deg(lo, job.campaign.processing.angle_cells)
    return (lo, hi)


def read_location(job: LocationJob) -> tuple[np.ndarray, np.ndarray]:
    """(y, X): every direction's demodulated record y (directions, M, N) in sqrt(mW) and the
    transmitted symbols X_m (M, N) of the run's reference.

    Samples are demodulated in complex64, as they are read (sc16 on disk: a relative step of
    3e-5 of full scale, far above complex64's 6e-8 rounding), and the grid is scaled to
    sqrt(mW) into a complex128 y for the charts."""
    run, w = Path(job.run_dir), job.campaign.waveform
    _, symbols, _ = read_reference(run / "tx", "uplink_ofdm")
    numerology = Numerology(w.scs_khz, w.fft_size)
    y = np.empty((len(job.capture_ids), w.n_symbols, w.n_active), dtype=complex)
    for d, cid in enumerate(job.capture_ids):
        samples, meta = read_samples(run / "captures", cid)
        full_scale_v = float(meta["captures"][0].get("mmsense:full_scale_v", 1.0))
        grid = ofdm_demodulate(samples, numerology, w.n_symbols, w.n_active)  # linear: scale after
        np.multiply(grid, full_scale_v * SQRT_MW_PER_VOLT, out=y[d])
    return y, symbols


def location_model(job: LocationJob) -> RangeAngleModel:
    """The range-angle model of the location's scan (eq. 11) on the configured grid.

    Every location of a run scans the same directions on the same grid, so the model (about
    0.4 s of CPU at the paper's size) is built once per process for the same inputs and
    shared, read-only, by the locations that process runs."""
    c, p, w = job.campaign, job.campaign.processing, job.campaign.waveform
    return _range_angle_model(
        (p.max_range_m, p.range_cells, p.angle_cells, _sector(job)),
        (w.n_active, w.scs_khz),
        tuple(float(d) for d in job.directions_deg),
        (c.horn_gain_dbi, c.horn_beamwidth_deg),
    )


@functools.lru_cache(maxsize=2)  # a run has one scan; two leave room for a second run
def _range_angle_model(
    grid: tuple[float, int, int, tuple[float, float]],
    subcarriers: tuple[int, float],
    directions_deg: tuple[float, ...],
    horn: tuple[float, float],
) -> RangeAngleModel:
    """:func:`location_model` of hashable inputs: (max range m, range cells, angle cells,
    sector deg), (active subcarriers, spacing kHz), scan directions, (horn gain dBi,
    beamwidth deg)."""
    n_active, scs_khz = subcarriers
    offsets_hz = (np.arange(n_active) - n_active // 2) * scs_khz * 1e3
    antenna = HornAntenna(*horn)
    model = RangeAngleModel.build(
        RangeAngleGrid(*grid), offsets_hz, np.asarray(directions_deg), antenna, antenna
    )
    arrays = ("subcarrier_offsets_hz", "scan_deg", "steering", "pattern")
    for name in (*arrays, "gram_range", "gram_pattern"):
        getattr(model, name).flags.writeable = False  # shared between locations: read-only
    return model


class Charts(NamedTuple):
    """The LS chart (eq. 34), the sparse chart (eq. 14) and the LS chart's noise level."""

    ls: np.ndarray
    sparse: Any  # processing.range_angle's solver result (chart, iterations, ...)
    noise_std: np.ndarray


def charts(y: np.ndarray, symbols: np.ndarray, model: RangeAngleModel, p: Any) -> Charts:
    """Coherent integration against X_m, the LS chart and the sparse chart of one location
    (``p``: the config's ``processing`` section)."""
    z = coherent_integration(y, symbols)
    ls = ls_chart(z, model, window=p.window)
    noise_variance = estimate_noise_variance(y, symbols)
    noise_std = ls_noise_std(model, noise_variance, symbols, window=p.window)
    solver = fista_chart if p.sparse_solver == "fista" else ista_chart
    if p.ista_lambda_policy == "noise":
        lam, lam_scale = noise_lambda(model, noise_variance, symbols), "absolute"
    else:
        lam, lam_scale = p.ista_lambda, "relative"
    sparse = solver(
        z,
        model,
        lam=lam,
        lam_scale=lam_scale,
        beta=min(p.ista_beta, 0.5) if p.sparse_solver == "fista" else p.ista_beta,
        tol=p.ista_tol,
        max_iter=p.ista_max_iter,
    )
    return Charts(ls, sparse, noise_std)


def location_scan(job: LocationJob, model: RangeAngleModel, c: Charts) -> LocationScan:
    """The location's detections (processing.detection) and where the UE and its horns were."""
    campaign, p = job.campaign, job.campaign.processing
    detections = detect_targets(
        c.sparse.chart,
        model.grid,
        d_ant_m=campaign.antenna_separation_m,
        ue_xy_m=job.position_m,
        ue_heading_deg=job.heading_deg,
        reference_chart=c.ls,
        noise_std=c.noise_std,
        rss_offset_db=20 * math.log10(model.boresight_gain),
        min_separation_m=p.min_separation_m,
        min_separation_deg=p.min_separation_deg,
        max_targets=p.max_targets,
        dynamic_range_db=p.dynamic_range_db,
        min_range_m=p.min_range_m,
    )
    tx_xy, rx_xy = cart_antenna_positions(
        job.position_m, job.heading_deg, campaign.antenna_separation_m
    )
    return LocationScan(
        location=job.location,
        time_s=job.location * LOCATION_PERIOD_S,
        ue_xy_m=tuple(job.position_m),
        ue_heading_deg=job.heading_deg,
        tx_xy_m=(float(tx_xy[0]), float(tx_xy[1])),
        rx_xy_m=(float(rx_xy[0]), float(rx_xy[1])),
        detections=tuple(detections),
    )


def process_location(job: LocationJob) -> LocationResult:
    """Charts and detections of one location (a pure function of the captures on disk)."""
    started = time.perf_counter()
    y, symbols = read_location(job)
    model = location_model(job)
    c = charts(y, symbols, model, job.campaign.processing)
    return LocationResult(
        scan=location_scan(job, model, c),
        ls_chart=np.abs(c.ls).astype(np.float32),
        sparse_chart=np.abs(c.sparse.chart).astype(np.float32),
        iterations=c.sparse.iterations,
        noise_std=float(np.median(c.noise_std)),
        seconds=time.perf_counter() - started,
        grid=model.grid,
    )


# ----------------------------------------------------------------------------- plan


def location_jobs(run_dir: RunDirectory, campaign: MonostaticCampaign) -> list[LocationJob]:
    """One job per location from the run's intact captures (their metadata says where)."""
    by_location: dict[int, list[tuple[int, str, Mapping[str, Any]]]] = defaultdict(list)
    for capture in intact_captures(run_dir):  # sha512 and SigMF schema verified
        cap = capture.segment
        by_location[int(cap["mmsense:location"])].append(
            (int(cap["mmsense:direction_index"]), capture.capture_id, cap)
        )
    if not by_location:
        raise ProcessingError(f"{run_dir.captures}: no complete captures to process")
    jobs = []
    for loc in sorted(by_location):
        entries = sorted(by_location[loc], key=lambda e: e[:2])
        first = entries[0][2]
        jobs.append(
            LocationJob(
                run_dir=str(run_dir.path),
                location=loc,
                position_m=tuple(float(v) for v in first["mmsense:position_m"]),
                heading_deg=float(first["mmsense:orientation_deg"]),
                capture_ids=tuple(cid for _, cid, _ in entries),
                directions_deg=tuple(float(c["mmsense:direction_deg"]) for _, _, c in entries),
                campaign=campaign,
            )
        )
    return jobs


def load_monostatic(run_path: str | Path) -> tuple[RunDirectory, MonostaticCampaign]:
    """The run directory and its resolved config; a non-monostatic run is an error."""
    return load_run(run_path, MonostaticCampaign, "monostatic", ProcessingError)


@dataclass(frozen=True)
class MonostaticPlan(PlannedRun[MonostaticCampaign, LocationJob]):
    """A monostatic run's processing, planned (:mod:`processing.pipeline`'s ``RunPlan``)."""


def plan_run(run_path: str | Path, *, figures: bool = True) -> MonostaticPlan:
    """The jobs of a monostatic run (reads the captures' metadata, not their samples)."""
    run_dir, campaign = load_monostatic(run_path)
    jobs = location_jobs(run_dir, campaign)
    return MonostaticPlan(
        str(run_dir.path),
        campaign,
        tuple(jobs),
        tuple(damaged_captures(run_dir)),
        figures,
        time.time(),
    )


# ----------------------------------------------------------------------------- over the run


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


class StaticMaps(NamedTuple):
    """The ISTA-based static map (detections in world coordinates) and the grid-based one."""

    ista: IstaMapPoints
    grid: GridMap


def static_maps(results: Sequence[LocationResult], campaign: MonostaticCampaign) -> StaticMaps:
    """Both static maps of section VI from the locations' detections and sparse charts."""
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
        cell_m=campaign.processing.grid_cell_m,
    )
    return StaticMaps(ista_map_points([r.scan for r in results]), grid)


def _select(scans: Sequence[LocationScan], p: Any) -> list[LocationScan]:
    """Keep the measurements eq. (19) selects (single-bounce likely, or close)."""
    selector = MeasurementSelector(
        p_prior=p.p_prior_h0,
        p_th=p.p_th,
        d_th_m=p.d_th_m,
        sigma_h0_db=p.sigma_h0_db,
        sigma_h1_db=p.sigma_h1_db,
    )
    return selector.select_all(scans)


class TrackingResult(NamedTuple):
    """What the tracking stages made of a trajectory's detections (:func:`map_by_tracking`)."""

    selected: list[LocationScan]
    tracker: ImmTracker
    filtered: list[TrackEstimate]
    smoothed: list[SmoothedEstimate]
    kinds: list[PointKind]  # of each smoothed point (processing.point_kinds)

    @property
    def point_targets(self) -> list[SmoothedEstimate]:
        """The smoothed points the map calls point targets (static and specular): what the
        paper's GOSPA scores; the diffuse wall patches stay on the map beside them."""
        return [e for e, k in zip(self.smoothed, self.kinds, strict=True) if is_point_target(k)]


def map_by_tracking(
    scans: Sequence[LocationScan],
    p: Any,
    *,
    reliability_factor: float = 1.0,
    kind_std_factors: tuple[float, float] = (1.0, 1.0),
) -> TrackingResult:
    """Measurement selection (eqs. 18-19), IMM-EKF tracking and IMM smoothing (IV-B..D),
    the kind of every smoothed point (:func:`processing.point_kinds.classify_points`), and the
    specular points placed on their walls (:func:`processing.specular_wall.on_wall_lines`).

    ``p`` is the config's ``processing`` section; ``reliability_factor`` scales the smoother's
    relative reliability test (1 by its definition; ``bench/sensitivity_monostatic.py``
    varies it), ``kind_std_factors`` the bearing and range std with which the points' kinds
    are decided, relative to the tracker's (1, 1 by definition; the same bench varies them).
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
            follow_cart_motion=p.follow_cart_motion,
        )
    )
    filtered = [est for scan in selected for est in tracker.step(scan)]
    smoothed = smooth_tracks(
        tracker.histories,
        max_position_std_m=p.smoother_max_std_m,
        reliability_factor=reliability_factor,
    )
    sensor_xy_m = {s.location: s.ue_xy_m for s in scans}
    smoothed = separate_per_location(
        smoothed,
        sensor_xy_m,
        min_separation_m=p.min_separation_m,
        min_separation_deg=p.min_separation_deg,
    )
    kinds = classify_points(
        smoothed,
        sensor_xy_m,
        sensor_time_s={s.location: s.time_s for s in scans},
        angle_std_deg=p.angle_std_deg * kind_std_factors[0],
        range_std_m=p.range_std_m * kind_std_factors[1],
        gate_probability=p.gate_probability,
    )
    smoothed = on_wall_lines(smoothed, kinds, sensor_xy_m)
    return TrackingResult(selected, tracker, filtered, smoothed, kinds)


def write_tables(
    out: Path, scans: Sequence[LocationScan], maps: StaticMaps, tracking: TrackingResult
) -> None:
    """``detections.csv`` (every location's detections) and ``scatterers.csv`` (the maps)."""
    write_csv(
        out / "detections.csv",
        [row for s in scans for row in detections_to_rows(s.location, s.detections)],
        DETECTION_COLUMNS,
    )
    ista = maps.ista
    rows = []
    for loc in sorted({int(v) for v in ista.location}):
        rows += map_rows("ista", loc, ista.xy_m[ista.location == loc])
    rows += map_rows("grid", None, maps.grid.points())
    rows += scatterer_rows(tracking.filtered, "imm_filtered")
    rows += scatterer_rows(tracking.smoothed, "imm_smoothed", kinds=tracking.kinds)
    write_csv(out / "scatterers.csv", rows, SCATTERERS_CSV_COLUMNS)


def method_points(
    scans: Sequence[LocationScan], maps: StaticMaps, tracking: TrackingResult
) -> dict[str, dict[int, np.ndarray]]:
    """Per mapping method, the points it put at each location (what GOSPA scores):
    ``imm_smoothed`` the smoothed map's point targets (static and specular, the paper's
    VI-B truth definition), ``imm_smoothed_all`` every smoothed point, diffuse patches too."""
    ista = maps.ista
    return {
        "ista": {loc: ista.xy_m[ista.location == loc] for loc in range(len(scans))},
        "imm_filtered": _by_location(tracking.filtered),
        "imm_smoothed": _by_location(tracking.point_targets),
        "imm_smoothed_all": _by_location(tracking.smoothed),
    }


def gospa_scores(
    truth: Mapping[int, np.ndarray],
    scans: Sequence[LocationScan],
    points: Mapping[str, Mapping[int, np.ndarray]],
    p: Any,
) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """GOSPA of every method's points against the truth, per location (metrics.json entries
    ``gospa_<method>``, ``gospa``, ``gospa_smoothed_over_ista``) and the per-location values."""
    metrics: dict[str, Any] = {}
    per_method: dict[str, list[float]] = {}
    for method, by_loc in points.items():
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
        per_method[method] = values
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
        metrics["gospa_smoothed_over_ista"] = metrics["gospa_imm_smoothed"]["mean_m"] / ista_mean
    return metrics, per_method


def wall_distance(plan: FloorPlan | None, smoothed: Sequence[SmoothedEstimate]) -> dict[str, Any]:
    """How far the smoothed points are from the floor plan's walls (metrics.json entry)."""
    if plan is None or not smoothed:
        return {}
    d = plan.distance_to_walls_m(np.array([e.position_m for e in smoothed]))
    return {
        "imm_smoothed_wall_distance_m": {
            "median": float(np.median(d)),
            "fraction_within_0_3_m": float(np.mean(d <= 0.3)),
        }
    }


def write_figures(
    fig_dir: Path,
    campaign: MonostaticCampaign,
    results: Sequence[LocationResult],
    maps: StaticMaps,
    tracking: TrackingResult,
    plan: FloorPlan | None,
    truth: Mapping[int, np.ndarray] | None,
    gospa_per_method: Mapping[str, list[float]],
) -> None:
    """The middle location's charts, the maps over the floor plan and GOSPA per location."""
    p = campaign.processing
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
    trajectory = np.array([r.scan.ue_xy_m for r in results])
    truth_all = np.concatenate(list(truth.values())) if truth else None
    maps_figure(
        plan,
        {
            "ISTA static map": maps.ista.xy_m,
            "grid-based static map": maps.grid.points(),
            "IMM filtered": np.array([e.position_m for e in tracking.filtered]),
            "IMM smoothed": np.array([e.position_m for e in tracking.point_targets]),
        },
        trajectory,
        fig_dir / "maps.png",
        truth_m=truth_all,
        wall_points_m={"IMM smoothed": _diffuse_points(tracking)},
        title=campaign.name,
    )
    if truth is not None:
        gospa_figure(
            gospa_per_method,
            [r.scan.location for r in results],
            fig_dir / "gospa.png",
            c_m=p.gospa_c_m,
            p=p.gospa_p,
        )


def finish_run(
    plan: MonostaticPlan, results: Sequence[LocationResult], workers: int
) -> dict[str, Any]:
    """The sequential stages over the trajectory; writes ``processed/``, returns the metrics."""
    clock, run_dir = plan.open_finish("charts_and_detections_s")
    campaign, p, out = plan.campaign, plan.campaign.processing, run_dir.processed
    scans = [r.scan for r in results]
    maps = clock.run("static_maps_s", static_maps, results, campaign)
    tracking = clock.run("tracking_s", map_by_tracking, scans, p)
    write_tables(out, scans, maps, tracking)
    metrics: dict[str, Any] = {
        "kind": "monostatic",
        "locations": [s.location for s in scans],
        "detections": int(sum(len(s.detections) for s in scans)),
        "selected_detections": int(sum(len(s.detections) for s in tracking.selected)),
        "tracks": len(tracking.tracker.histories),
        "confirmed_tracks": sum(1 for h in tracking.tracker.histories if h.confirmed),
        "smoothed_points": len(tracking.smoothed),
        "smoothed_point_kinds": {k: tracking.kinds.count(k) for k in POINT_KINDS},
        "grid_map_points": len(maps.grid.points()),
        "sparse_iterations": [r.iterations for r in results],
        "seconds": {**clock.seconds, "per_location_s": [round(r.seconds, 3) for r in results]},
        "workers": workers,
    }
    truth = _truth_targets(run_dir)
    per_location: dict[str, list[float]] = {}
    if truth is not None:
        scores, per_location = gospa_scores(truth, scans, method_points(scans, maps, tracking), p)
        metrics.update(scores)
    floor_plan = run_floor_plan(run_dir, campaign.scenario)
    metrics.update(wall_distance(floor_plan, tracking.smoothed))
    plan.write_metrics(metrics)
    if plan.figures:
        write_figures(
            out / "figures", campaign, results, maps, tracking, floor_plan, truth, per_location
        )
    return metrics


def _diffuse_points(tracking: TrackingResult) -> np.ndarray:
    kinds = zip(tracking.smoothed, tracking.kinds, strict=True)
    pts = [e.position_m for e, k in kinds if k == "diffuse"]
    return np.array(pts, dtype=float).reshape(-1, 2)


def _by_location(estimates: Sequence[Any]) -> dict[int, np.ndarray]:
    by: dict[int, list[np.ndarray]] = defaultdict(list)
    for e in estimates:
        by[int(e.location)].append(np.asarray(e.position_m, dtype=float))
    return {loc: np.array(v).reshape(-1, 2) for loc, v in by.items()}


def summary(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The figures ``process`` prints: counts and every method's mean GOSPA."""
    out = {k: metrics[k] for k in ("detections", "tracks", "smoothed_points") if k in metrics}
    for key, value in metrics.items():
        if key.startswith("gospa_") and isinstance(value, dict) and "mean_m" in value:
            out[f"mean GOSPA {key.removeprefix('gospa_')} (m)"] = round(value["mean_m"], 3)
    return out


PIPELINE = Pipeline(
    kind="monostatic",
    error=ProcessingError,
    plan=plan_run,
    part=process_location,
    finish=finish_run,
    summary=summary,
)


def process_run(
    run_path: str | Path, *, workers: int | None = None, figures: bool = True, client: Any = None
) -> dict[str, Any]:
    """Process a monostatic run directory into ``processed/`` and return its metrics.

    In this process for ``workers=1``; on ``client`` (a ``dask.distributed.Client``) if given;
    otherwise on a local Dask cluster of ``workers`` processes (``processing.pipeline.process``).
    """
    plan = functools.partial(plan_run, run_path, figures=figures)
    return process(PIPELINE, plan, workers=workers, client=client)
