"""Bistatic processing of a run directory: SSB captures -> RSRP matrices -> angles -> BP-SLAM.

The chain of ``papers/angle-based-slam-5g-mmwave.txt`` (sec. II-IV), for ``bistatic_ssb`` runs,
as the stages of :data:`PIPELINE` (:mod:`processing.pipeline`), each a function that runs alone:

1. plan (:func:`plan_run`, on the caller): one :class:`PointJob` per UE point, holding a
   :class:`CaptureJob` per orientation pair, from the intact captures' metadata;
2. per UE point (:func:`process_point`, in parallel, a Dask task each):

   a. per capture (:func:`process_capture`): find the frame timing from the PSS of its 64
      SSBs (TS 38.211 7.4.2.2, 7.4.3.1), measure each SSB's RSRP by the adjacent-RE product
      of eq. (5) and arrange the 64 values into the 8 x 8 RSRP matrix of eq. (8) of the
      capture's orientation pair, with the orientation compensation of eqs. (1)-(2)
      (:mod:`processing.rsrp`);
   b. (:func:`extract_point_paths`) group the orientation pairs' matrices into the paper's
      R = [R_{p,q}] (IV-A) and run Angle-Extract (Algorithm 1, eqs. (9)-(12),
      :mod:`processing.angle_extract`) -> (AoD, AoA, RSRP) of every path, z_t of eq. (6);

3. over the run (:func:`finish_run`, one task): BP-SLAM per UE track (:func:`slam_tracks`;
   IV-B, IV-C, :mod:`processing.slam`) with the paths' angles as measurements, from the
   track's known first point (sec. II-C) and the PA at the BS position; later tracks start
   from the map the earlier ones left (crowdsourcing, V-A4); then the scores and the run
   directory's ``processed/`` files (ARCHITECTURE.md "Run directory"): ``angles.csv``,
   ``trajectory.csv``, ``features.csv``, ``metrics.json`` and ``figures/*.png`` in the
   manner of the paper's Figs. 7, 10, 11 and 13.

RX calibration. The recorder stores samples in ADC full-scale units (``read_capture``). No
capture field carries the full-scale input power; the captures do carry the UE's RX gain
(``mmsense:rx_gain_db``). A USRP's ADC fills at an input of ``RX_FULL_SCALE_AT_0DB_DBM -
rx_gain_db`` dBm (the UBX-160 chain as the simulated X310 models it, every dB of gain lowers
that input by one dB), which is the ``dbm_per_full_scale`` handed to
:func:`processing.rsrp.measure_sweep_rsrp`. A capture field ``mmsense:rx_full_scale_dbm``,
if present, wins (a lab calibration). Angles do not depend on this level; RSRP values do.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.optimize import linear_sum_assignment

from acquisition.config import BistaticCampaign
from acquisition.integrity import damaged_captures
from acquisition.run_dir import RunDirectory
from acquisition.schedule import SsbSweep, sweep_from_config
from instruments.codebook import DftCodebook, codebook_for
from processing.angle_extract import (
    ANGLES_CSV_COLUMNS,
    ExtractedPath,
    angle_extract,
    paths_to_rows,
)
from processing.captures import intact_captures, read_samples
from processing.metrics import ospa, position_errors_m
from processing.outputs import write_csv
from processing.pipeline import Pipeline, PlannedRun, load_run, process, run_floor_plan
from processing.plan_figure import draw_floor_plan
from processing.rsrp import (
    SSB_CORRUPTED,
    SSB_MISSING,
    RsrpMatrix,
    group_rsrp_matrices,
    measure_sweep_rsrp,
    rsrp_matrix,
)
from processing.slam import (
    FeatureEstimate,
    SlamParams,
    TrackResult,
    UeTrack,
    crowdsourced_map,
    distinct_features,
    run_crowdsourced,
)

__all__ = [
    "FEATURES_CSV_COLUMNS",
    "PIPELINE",
    "RX_FULL_SCALE_AT_0DB_DBM",
    "TRAJECTORY_CSV_COLUMNS",
    "BistaticPlan",
    "BistaticProcessingError",
    "CaptureJob",
    "CaptureResult",
    "PointJob",
    "PointPaths",
    "PointResult",
    "capture_jobs",
    "extract_point_paths",
    "finish_run",
    "load_bistatic",
    "map_captures",
    "orientation_std_deg",
    "plan_run",
    "point_jobs",
    "process_bistatic_run",
    "process_capture",
    "process_point",
    "slam_tracks",
]

log = logging.getLogger("mmsense.processing.bistatic")

RX_FULL_SCALE_AT_0DB_DBM = -5.0
"""Antenna-port input (dBm) that fills the USRP's ADC at 0 dB RX gain (module docstring)."""
ADC_CLIP_AMPLITUDE = 1.0
"""|I| or |Q| of a saturated sc16 sample in full-scale units (32767 / 32767)."""

DEFAULT_PATH_DYNAMIC_RANGE_DB: float | None = None
"""Optional floor for Angle-Extract, in dB under the strongest RSRP of R. ``None``: extraction
stops at the measured noise per RE carried by R (or, without it, the paper's ε_re = 5 % of the
energy), with the side-lobe rule: a path's own codebook side lobes, about 11 dB under it, are
predicted from its row and column and not reported; see ``processing.angle_extract``).
A 10-15 dB floor cut real wall reflections on the hall dry run, so no floor is the default."""

TRAJECTORY_CSV_COLUMNS: tuple[str, ...] = ("ue", "step", "x", "y", "var_x", "var_y")
FEATURES_CSV_COLUMNS: tuple[str, ...] = ("id", "kind", "x", "y", "existence")


class BistaticProcessingError(ValueError):
    """A run directory cannot be processed as a bistatic run (wrong kind, no captures...)."""


# ----------------------------------------------------------------------------- per capture


@dataclass(frozen=True)
class CaptureJob:
    """Everything :func:`process_capture` needs, picklable for a process pool."""

    captures_dir: str
    capture_id: str
    track: str
    point_index: int
    ue_orientation_deg: float
    bs_orientation_deg: float
    n_id_cell: int
    frames: int
    dbm_per_full_scale: float
    sweep: SsbSweep
    bs_codebook: DftCodebook
    ue_codebook: DftCodebook


@dataclass(frozen=True, eq=False)
class CaptureResult:
    """One capture's RSRP matrix (eq. (8)) and its SSB bookkeeping."""

    capture_id: str
    track: str
    point_index: int
    matrix: RsrpMatrix
    n_ssb: int
    n_missing: int
    n_corrupted: int
    cfo_hz: float
    frame_start_sample: int | None
    seconds: float


def process_capture(job: CaptureJob) -> CaptureResult:
    """RSRP matrix of one capture (a pure function of the recording on disk).

    Every frame of the capture is measured on its own (PSS timing, eq. (5) per SSB); a beam
    pair's RSRP is the mean linear power over the frames where its SSB was usable, NaN
    where it never was. The 64 values become the orientation-compensated matrix of eq. (8).
    """
    started = time.perf_counter()
    samples, _ = read_samples(job.captures_dir, job.capture_id)
    spf = job.sweep.numerology.samples_per_frame
    n_frames = max(1, min(job.frames, samples.size // spf))
    power_sum = np.zeros((job.sweep.n_bs_beams, job.sweep.n_ue_beams))
    power_count = np.zeros_like(power_sum)
    noise_sum = np.zeros_like(power_sum)  # noise per RE, for Angle-Extract's noise stop
    n_missing = n_corrupted = 0
    cfo_hz: float = math.nan
    frame_start: int | None = None
    for f in range(n_frames):  # one frame = one 64-SSB sweep; frames are few
        sweep_rsrp = measure_sweep_rsrp(
            samples[f * spf : (f + 1) * spf],
            job.sweep,
            job.n_id_cell,
            dbm_per_full_scale=job.dbm_per_full_scale,
            clip_amplitude=ADC_CLIP_AMPLITUDE,
        )
        n_missing += int(np.count_nonzero(sweep_rsrp.status == SSB_MISSING))
        n_corrupted += int(np.count_nonzero(sweep_rsrp.status == SSB_CORRUPTED))
        pair_dbm = sweep_rsrp.pair_rsrp_dbm()
        ok = np.isfinite(pair_dbm)
        power_sum[ok] += 10.0 ** (pair_dbm[ok] / 10.0)
        power_count[ok] += 1
        noise_sum[ok] += 10.0 ** (sweep_rsrp.pair_noise_dbm()[ok] / 10.0)
        if f == 0:
            cfo_hz, frame_start = sweep_rsrp.cfo_hz, sweep_rsrp.frame_start_sample
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_dbm = np.where(
            power_count > 0, 10.0 * np.log10(power_sum / np.maximum(power_count, 1)), np.nan
        )
        noise_dbm = np.where(power_count > 0, 10.0 * np.log10(noise_sum / power_count), np.nan)
    matrix = rsrp_matrix(
        mean_dbm,
        ue_orientation_deg=job.ue_orientation_deg,
        bs_orientation_deg=job.bs_orientation_deg,
        bs_codebook=job.bs_codebook,
        ue_codebook=job.ue_codebook,
        noise_dbm_per_re=noise_dbm,
    )
    return CaptureResult(
        capture_id=job.capture_id,
        track=job.track,
        point_index=job.point_index,
        matrix=matrix,
        n_ssb=n_frames * job.sweep.n_ssb,
        n_missing=n_missing,
        n_corrupted=n_corrupted,
        cfo_hz=float(cfo_hz),
        frame_start_sample=frame_start,
        seconds=time.perf_counter() - started,
    )


def _dbm_per_full_scale(capture: Mapping[str, Any], campaign: BistaticCampaign) -> float:
    """Power in dBm of a unit-magnitude sample of this capture (module docstring)."""
    explicit = capture.get("mmsense:rx_full_scale_dbm")
    if isinstance(explicit, int | float) and math.isfinite(explicit):
        return float(explicit)
    gain = capture.get("mmsense:rx_gain_db")
    if not isinstance(gain, int | float) or not math.isfinite(gain):
        gain = campaign.instruments.ue_usrp.rx_gain_db
    return RX_FULL_SCALE_AT_0DB_DBM - float(gain)


def capture_jobs(run_dir: RunDirectory, campaign: BistaticCampaign) -> list[CaptureJob]:
    """One job per intact capture, ordered by track, point, pair (its metadata says which)."""
    sweep = sweep_from_config(campaign)
    bs_cb = codebook_for(campaign.instruments.bs_array)
    ue_cb = codebook_for(campaign.instruments.ue_array)
    track_order = {t.name: i for i, t in enumerate(campaign.plan.ue_tracks)}
    keyed = []
    for capture in intact_captures(run_dir):  # sha512 and SigMF schema verified
        cap, cid = capture.segment, capture.capture_id
        try:
            track = str(cap["mmsense:track"])
            point = int(cap["mmsense:point_index"])
            ue_deg = measured_orientation_deg(cap, "ue")
            bs_deg = measured_orientation_deg(cap, "bs")
        except KeyError as exc:
            raise BistaticProcessingError(
                f"{capture.meta_path}: capture metadata lacks {exc.args[0]!r}; expected a "
                "bistatic SSB-sweep capture (track, point_index, ue/bs_orientation_deg)"
            ) from None
        n_id_cell = capture.global_fields.get("mmsense:n_id_cell", campaign.waveform.n_id_cell)
        job = CaptureJob(
            captures_dir=str(run_dir.captures),
            capture_id=cid,
            track=track,
            point_index=point,
            ue_orientation_deg=ue_deg,
            bs_orientation_deg=bs_deg,
            n_id_cell=int(n_id_cell),
            frames=int(cap.get("mmsense:frames", campaign.waveform.frames_per_capture)),
            dbm_per_full_scale=_dbm_per_full_scale(cap, campaign),
            sweep=sweep,
            bs_codebook=bs_cb,
            ue_codebook=ue_cb,
        )
        order = (track_order.get(track, len(track_order)), track, point)
        keyed.append((order, int(cap.get("mmsense:orientation_index", 0)), cid, job))
    if not keyed:
        raise BistaticProcessingError(f"{run_dir.captures}: no complete captures to process")
    keyed.sort(key=lambda k: k[:3])
    return [k[3] for k in keyed]


#: Per node: the capture field of its rotator's read-back azimuth (the BS transmits, the UE
#: receives) and of the rotator's mount offset (rotator azimuth = orientation + offset).
_ROTATOR_FIELDS = {
    "ue": ("mmsense:rotator_rx_deg", "mmsense:ue_mount_offset_deg"),
    "bs": ("mmsense:rotator_tx_deg", "mmsense:bs_mount_offset_deg"),
}


def measured_orientation_deg(capture: Mapping[str, Any], node: str) -> float:
    """The orientation (the paper's alpha) of ``node``'s array ("ue" or "bs") during a capture:
    its rotator's read-back azimuth minus the mount offset, or the commanded orientation
    (``mmsense:<node>_orientation_deg``) for a node without a rotator.

    The read-back is where the mount is; the command is where it was asked to go. A GS-232B
    positions in whole degrees, so an orientation of 133.5 deg is reached as 134 deg, and the
    commanded value put a constant 0.5 deg bias on every angle measured through it (the LOS
    AoD of the raytrace suite rooms, read against the commanded orientation, was off by
    0.3-0.5 deg in rooms whose BS orientations end in .5). Of the two values that differ by a
    whole turn, the one nearer the command is returned (a read-back of 313.5 for -46.5).
    Raises KeyError naming the commanded field if the capture lacks it.
    """
    commanded = float(capture[f"mmsense:{node}_orientation_deg"])
    readback_key, offset_key = _ROTATOR_FIELDS[node]
    readback, offset = capture.get(readback_key), capture.get(offset_key)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in (readback, offset)):
        return commanded
    measured = float(readback) - float(offset)  # type: ignore[arg-type]
    return commanded + (measured - commanded + 180.0) % 360.0 - 180.0


def map_captures(jobs: Sequence[CaptureJob], workers: int | None = 1) -> list[CaptureResult]:
    """:func:`process_capture` of every job, in job order: in this process for ``workers=1``
    (the default), otherwise as tasks on a local Dask cluster of ``workers`` processes."""
    if workers == 1 or len(jobs) <= 1:
        return [process_capture(j) for j in jobs]
    from processing.cluster import local_client

    with local_client(workers) as client:
        return list(client.gather(client.map(process_capture, list(jobs))))


# ----------------------------------------------------------------------------- per point


@dataclass(frozen=True, eq=False)
class PointPaths:
    """One UE point: its grouped RSRP matrix R and the paths Angle-Extract found in it."""

    track: str
    step: int
    matrix: RsrpMatrix
    paths: list[ExtractedPath]

    def measurements_deg(self) -> np.ndarray:
        """z_t of eq. (6): (L, 2) of [AoD, AoA] in global degrees."""
        return np.array([[p.aod_deg, p.aoa_deg] for p in self.paths], dtype=float).reshape(-1, 2)

    def angle_std_deg(self) -> np.ndarray:
        """(L, 2) standard deviations of [AoD, AoA] that Angle-Extract reports, in degrees."""
        return np.array([[p.aod_std_deg, p.aoa_std_deg] for p in self.paths], dtype=float).reshape(
            -1, 2
        )


def extract_point_paths(
    track: str,
    step: int,
    results: Sequence[CaptureResult],
    *,
    dynamic_range_db: float | None = DEFAULT_PATH_DYNAMIC_RANGE_DB,
    angle_method: str = "fit",
    ue_codebook: DftCodebook | None = None,
    bs_codebook: DftCodebook | None = None,
) -> PointPaths:
    """Group one point's orientation-pair matrices into R and run Angle-Extract on it.

    Extraction stops at a residual peak more than ``dynamic_range_db`` below the matrix's
    strongest element (Angle-Extract's peak floor; ``None``: no floor). A point whose
    captures hold no usable SSB gives no paths (SLAM then only predicts). ``angle_method``
    and the codebooks: as for :func:`processing.angle_extract.angle_extract`.
    """
    if dynamic_range_db is not None and not (
        isinstance(dynamic_range_db, int | float) and math.isfinite(dynamic_range_db)
    ):
        raise ValueError(
            f"dynamic_range_db must be None or a finite dB value, got {dynamic_range_db!r}"
        )
    matrix = group_rsrp_matrices([r.matrix for r in results])
    power = matrix.power_mw
    paths: list[ExtractedPath] = []
    if np.any(power > 0):
        floor = None
        if dynamic_range_db is not None:
            floor = 10.0 * math.log10(float(power.max())) - abs(float(dynamic_range_db))
        paths = angle_extract(
            matrix,
            min_peak_rsrp_dbm=floor,
            angle_method=angle_method,
            ue_codebook=ue_codebook,
            bs_codebook=bs_codebook,
        )
    return PointPaths(track=track, step=step, matrix=matrix, paths=paths)


@dataclass(frozen=True)
class PointJob:
    """One UE point: the jobs of its orientation pairs' captures and how to extract its paths
    (what :func:`process_point` needs, picklable)."""

    track: str
    step: int
    captures: tuple[CaptureJob, ...]  # in orientation-pair order
    angle_method: str = "fit"
    dynamic_range_db: float | None = DEFAULT_PATH_DYNAMIC_RANGE_DB


@dataclass(frozen=True, eq=False)
class PointResult:
    """One UE point's RSRP matrices (one per capture) and the paths extracted from them."""

    captures: tuple[CaptureResult, ...]
    paths: PointPaths
    seconds: float


def process_point(job: PointJob) -> PointResult:
    """RSRP matrices of a point's captures and Angle-Extract on their grouped R (stage 2)."""
    started = time.perf_counter()
    results = tuple(process_capture(c) for c in job.captures)
    paths = extract_point_paths(
        job.track,
        job.step,
        results,
        dynamic_range_db=job.dynamic_range_db,
        angle_method=job.angle_method,
        ue_codebook=job.captures[0].ue_codebook,
        bs_codebook=job.captures[0].bs_codebook,
    )
    return PointResult(results, paths, time.perf_counter() - started)


def point_jobs(
    captures: Sequence[CaptureJob],
    *,
    angle_method: str = "fit",
    dynamic_range_db: float | None = DEFAULT_PATH_DYNAMIC_RANGE_DB,
) -> list[PointJob]:
    """Group capture jobs (ordered by track, point, pair: :func:`capture_jobs`) by UE point."""
    by_point: dict[tuple[str, int], list[CaptureJob]] = defaultdict(list)
    for c in captures:
        by_point[(c.track, c.point_index)].append(c)
    return [
        PointJob(track, step, tuple(cs), angle_method, dynamic_range_db)
        for (track, step), cs in by_point.items()
    ]


# ----------------------------------------------------------------------------- the run


def load_bistatic(run_path: str | Path) -> tuple[RunDirectory, BistaticCampaign]:
    """The run directory and its resolved config; a non-bistatic run is an error."""
    return load_run(run_path, BistaticCampaign, "bistatic_ssb", BistaticProcessingError)


@dataclass(frozen=True)
class BistaticPlan(PlannedRun[BistaticCampaign, PointJob]):
    """A bistatic run's processing, planned (:mod:`processing.pipeline`'s ``RunPlan``)."""

    n_particles: int | None  # overrides the config's processing.n_particles


def plan_run(
    run_path: str | Path,
    *,
    figures: bool = True,
    n_particles: int | None = None,
    path_dynamic_range_db: float | None = DEFAULT_PATH_DYNAMIC_RANGE_DB,
) -> BistaticPlan:
    """The point jobs of a bistatic run (reads the captures' metadata, not their samples).

    ``n_particles`` overrides the config's ``processing.n_particles`` (the SLAM cost grows
    linearly with it); ``path_dynamic_range_db`` is Angle-Extract's optional peak floor
    (:func:`extract_point_paths`). Raises :class:`BistaticProcessingError` for a run that is not
    bistatic or has no complete capture.
    """
    if n_particles is not None and (
        isinstance(n_particles, bool) or not isinstance(n_particles, int) or n_particles < 10
    ):
        raise BistaticProcessingError(
            f"n_particles must be None (use the config's) or an integer >= 10, got {n_particles!r}"
        )
    run_dir, campaign = load_bistatic(run_path)
    jobs = point_jobs(
        capture_jobs(run_dir, campaign),
        angle_method=campaign.processing.angle_method,
        dynamic_range_db=path_dynamic_range_db,
    )
    damaged = tuple(damaged_captures(run_dir))
    return BistaticPlan(
        str(run_dir.path), campaign, tuple(jobs), damaged, figures, time.time(), n_particles
    )


def _truth_features(run_dir: RunDirectory) -> list[dict[str, Any]] | None:
    path = run_dir.truth / "features.json"
    if not path.is_file():
        return None
    return list(json.loads(path.read_text())["features"])


def _feature_scores(
    truth: list[dict[str, Any]], estimated_xy_m: np.ndarray, *, c_m: float, p: float
) -> dict[str, Any]:
    """OSPA of the map, and per true feature the error of its optimally assigned estimate.

    The per-feature error is that of the OSPA assignment (on min(d, c)^p), reported only when
    below the cut-off c (a feature farther than c from every estimate counts as not mapped).
    """
    true_xy = np.array([[f["x"], f["y"]] for f in truth], dtype=float).reshape(-1, 2)
    est = np.asarray(estimated_xy_m, dtype=float).reshape(-1, 2)
    per_feature: dict[str, float | None] = {str(f["id"]): None for f in truth}
    if len(true_xy) and len(est):
        d = np.linalg.norm(true_xy[:, None, :] - est[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.minimum(d, c_m) ** p)
        for i, j in zip(rows, cols, strict=True):
            if d[i, j] < c_m:
                per_feature[str(truth[i]["id"])] = float(d[i, j])
    va_errors = [
        v for f in truth if f["kind"] == "va" and (v := per_feature[str(f["id"])]) is not None
    ]
    return {
        "ospa_m": ospa(true_xy, est, c_m=c_m, p=p),
        "c_m": c_m,
        "p": p,
        "n_true": len(true_xy),
        "n_estimated": len(est),
        "error_per_feature_m": per_feature,
        "va_mae_m": float(np.mean(va_errors)) if va_errors else None,
        "n_va_mapped": len(va_errors),
    }


@dataclass(frozen=True)
class SlamRun:
    """What :func:`slam_tracks` made of the points: the tracks it ran, in order, their steps,
    the parameters, a result per track and the final map (:func:`final_map`)."""

    tracks: list[Any]
    steps_of: dict[str, list[int]]
    params: SlamParams
    results: list[TrackResult]
    final: list[FeatureEstimate]


def slam_tracks(
    campaign: BistaticCampaign,
    points: Mapping[tuple[str, int], PointPaths],
    *,
    n_particles: int | None = None,
) -> SlamRun:
    """BP-SLAM over every track with points, crowdsourced in the plan's track order (stage 3)."""
    p = campaign.processing
    overrides: dict[str, Any] = {"seed": p.seed}
    if n_particles is not None:
        overrides["n_particles"] = n_particles
    params = SlamParams.from_processing(p, **overrides)
    tracks = [tr for tr in campaign.plan.ue_tracks if any(k[0] == tr.name for k in points)]
    inputs, steps_of = [], {}
    floor_deg = orientation_std_deg(campaign)
    for tr in tracks:
        steps = sorted(k[1] for k in points if k[0] == tr.name)
        steps_of[tr.name] = steps
        stds = None
        if p.angle_method == "fit":
            stds = [
                np.sqrt(points[(tr.name, s)].angle_std_deg() ** 2 + floor_deg**2) for s in steps
            ]
        inputs.append(
            UeTrack(
                ue_initial_xy_m=tuple(tr.points_m[0]),
                measurements=[points[(tr.name, s)].measurements_deg() for s in steps],
                angle_std_deg=stds,
            )
        )
    results = run_crowdsourced(params, campaign.plan.bs_position_m, inputs)
    return SlamRun(tracks, steps_of, params, results, final_map(campaign, results))


def final_map(campaign: BistaticCampaign, results: Sequence[TrackResult]) -> list[FeatureEstimate]:
    """The run's map: every feature some UE had confirmed at the end of its track
    (:func:`processing.slam.crowdsourced_map`), one per resolution cell of the codebooks along
    the estimated tracks (:func:`processing.slam.distinct_features`)."""
    ue_xy = np.concatenate([np.asarray(r.ue_xy_m, dtype=float).reshape(-1, 2) for r in results])
    return distinct_features(
        crowdsourced_map(results),
        ue_xy,
        aod_cell_deg=codebook_for(campaign.instruments.bs_array).dictionary_cell_deg(),
        aoa_cell_deg=codebook_for(campaign.instruments.ue_array).dictionary_cell_deg(),
    )


def ssb_metrics(results: Sequence[CaptureResult]) -> dict[str, Any]:
    """SSB bookkeeping over the captures (metrics.json ``ssb``)."""
    return {
        "total": int(sum(r.n_ssb for r in results)),
        "missing": int(sum(r.n_missing for r in results)),
        "corrupted": int(sum(r.n_corrupted for r in results)),
        "per_capture_missing": {r.capture_id: r.n_missing for r in results if r.n_missing},
        "per_capture_corrupted": {r.capture_id: r.n_corrupted for r in results if r.n_corrupted},
    }


def position_scores(slam: SlamRun) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Per track, the UE position error at every step against the plan's true points."""
    errors_of: dict[str, np.ndarray] = {}
    position: dict[str, Any] = {}
    for tr, res in zip(slam.tracks, slam.results, strict=True):
        truth_xy = np.array([tr.points_m[s] for s in slam.steps_of[tr.name]], dtype=float)
        err = position_errors_m(truth_xy, res.ue_xy_m)
        errors_of[tr.name] = err
        position[tr.name] = {
            "steps": slam.steps_of[tr.name],
            "error_per_step_m": [round(float(e), 4) for e in err],
            "mean_m": float(np.mean(err)),
            "rmse_m": float(np.sqrt(np.mean(err**2))),
        }
    return position, errors_of


def finish_run(
    plan: BistaticPlan, point_results: Sequence[PointResult], workers: int
) -> dict[str, Any]:
    """SLAM, scores and ``processed/`` over the run's points; returns the metrics (stage 3)."""
    clock, run_dir = plan.open_finish("rsrp_and_angles_s")
    campaign, p, out = plan.campaign, plan.campaign.processing, run_dir.processed
    results = [c for pr in point_results for c in pr.captures]
    points = {(pr.paths.track, pr.paths.step): pr.paths for pr in point_results}
    write_csv(
        out / "angles.csv",
        [
            row
            for key in sorted(points, key=lambda k: (_track_rank(campaign, k[0]), k[1]))
            for row in paths_to_rows(points[key].paths, ue=key[0], step=key[1])
        ],
        ANGLES_CSV_COLUMNS,
    )
    slam = clock.run("slam_s", slam_tracks, campaign, points, n_particles=plan.n_particles)
    _write_slam_csvs(out, slam)
    metrics: dict[str, Any] = {
        "kind": "bistatic_ssb",
        "captures": len(results),
        "points": len(points),
        "ssb": ssb_metrics(results),
        "paths_per_point": {
            f"{k[0]}:{k[1]}": len(v.paths) for k, v in sorted(points.items(), key=lambda i: i[0])
        },
        "slam": {"n_particles": slam.params.n_particles, "seed": slam.params.seed},
    }
    metrics["position_error"], errors_of = position_scores(slam)
    if errors_of:
        metrics["mean_position_error_m"] = float(np.mean(np.concatenate(list(errors_of.values()))))
    final = slam.final
    final_xy = np.array([f.xy for f in final], dtype=float).reshape(-1, 2)
    metrics["map"] = {
        "n_pa": sum(f.kind == "pa" for f in final),
        "n_va": sum(f.kind == "va" for f in final),
    }
    truth = _truth_features(run_dir)
    if truth is not None:
        metrics["features"] = _feature_scores(truth, final_xy, c_m=p.ospa_c_m, p=p.ospa_p)
        metrics["feature_ospa_m"] = metrics["features"]["ospa_m"]
    metrics["seconds"] = {**clock.seconds, "per_capture_s": [round(r.seconds, 3) for r in results]}
    metrics["workers"] = workers
    if plan.figures:
        t = time.perf_counter()
        _figures(out / "figures", run_dir, campaign, results, points, slam, truth)
        _figures_errors(out / "figures", errors_of, slam.steps_of)
        metrics["seconds"]["figures_s"] = time.perf_counter() - t
    plan.write_metrics(metrics)
    return metrics


def summary(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The figures ``process`` prints: UE position error and map OSPA."""
    return {k: metrics[k] for k in ("mean_position_error_m", "feature_ospa_m") if k in metrics}


PIPELINE = Pipeline(
    kind="bistatic_ssb",
    error=BistaticProcessingError,
    plan=plan_run,
    part=process_point,
    finish=finish_run,
    summary=summary,
)


def process_bistatic_run(
    run_path: str | Path,
    *,
    workers: int | None = None,
    figures: bool = True,
    n_particles: int | None = None,
    path_dynamic_range_db: float | None = DEFAULT_PATH_DYNAMIC_RANGE_DB,
    client: Any = None,
) -> dict[str, Any]:
    """Process a bistatic SSB-sweep run directory into ``processed/``; return its metrics.

    Options as :func:`plan_run`; where it runs as :func:`processing.monostatic.process_run`.
    """
    plan = functools.partial(
        plan_run,
        run_path,
        figures=figures,
        n_particles=n_particles,
        path_dynamic_range_db=path_dynamic_range_db,
    )
    return process(PIPELINE, plan, workers=workers, client=client)


def orientation_std_deg(campaign: BistaticCampaign) -> np.ndarray:
    """[AoD, AoA] std of the arrays' orientations: uniform within each rotator's
    ``tolerance_deg`` (std tol / sqrt(3)); a node without a rotator adds nothing.

    The beam-pattern fit measures angles relative to the array; this is the error with which
    the orientation compensation of eqs. (1)-(2) turns them into global angles. The
    compensation uses the read-back orientation (:func:`measured_orientation_deg`), whose
    error is the read-back's resolution, which no config states; the tolerance bounds it (a
    GS-232B reads back whole degrees, within 0.5 deg of where it is, the default tolerance).
    """
    inst = campaign.instruments
    tol = [0.0 if r is None else float(r.tolerance_deg) for r in (inst.bs_rotator, inst.ue_rotator)]
    return np.asarray(tol) / math.sqrt(3.0)


def _track_rank(campaign: BistaticCampaign, name: str) -> int:
    names = [t.name for t in campaign.plan.ue_tracks]
    return names.index(name) if name in names else len(names)


def _write_slam_csvs(out: Path, slam: SlamRun) -> None:
    rows = []
    for tr, res in zip(slam.tracks, slam.results, strict=True):
        for s, xy, cov in zip(slam.steps_of[tr.name], res.ue_xy_m, res.ue_cov_m2, strict=True):
            rows.append(
                {
                    "ue": tr.name,
                    "step": s,
                    "x": float(xy[0]),
                    "y": float(xy[1]),
                    "var_x": float(cov[0, 0]),
                    "var_y": float(cov[1, 1]),
                }
            )
    write_csv(out / "trajectory.csv", rows, TRAJECTORY_CSV_COLUMNS)
    write_csv(
        out / "features.csv",
        [
            {"id": f.id, "kind": f.kind, "x": f.xy[0], "y": f.xy[1], "existence": f.existence}
            for f in slam.final
        ],
        FEATURES_CSV_COLUMNS,
    )


# ----------------------------------------------------------------------------- figures


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _matrix_axes(ax: Any, fig: Figure, matrix: RsrpMatrix, title: str) -> None:
    """An RSRP matrix in dBm, rows AoA and columns AoD (global degrees), as the paper's Fig. 7."""
    db = matrix.rsrp_dbm
    finite = db[np.isfinite(db)]
    vmax = float(finite.max()) if finite.size else 0.0
    im = ax.imshow(
        np.where(np.isfinite(db), db, np.nan),
        origin="lower",
        cmap="viridis",
        vmin=vmax - 40.0,
        vmax=vmax,
        aspect="auto",
    )
    rows, cols = matrix.shape
    step_r, step_c = max(1, rows // 12), max(1, cols // 12)
    ax.set_yticks(range(0, rows, step_r))
    ax.set_yticklabels([f"{a:.0f}" for a in matrix.aoa_deg[::step_r]], fontsize=6)
    ax.set_xticks(range(0, cols, step_c))
    ax.set_xticklabels([f"{a:.0f}" for a in matrix.aod_deg[::step_c]], fontsize=6, rotation=90)
    ax.set_xlabel("AoD, global (deg)")
    ax.set_ylabel("AoA, global (deg)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="RSRP (dBm per RE)")


def _figures(
    fig_dir: Path,
    run_dir: RunDirectory,
    campaign: BistaticCampaign,
    results: Sequence[CaptureResult],
    points: Mapping[tuple[str, int], PointPaths],
    slam: SlamRun,
    truth: list[dict[str, Any]] | None,
) -> None:
    tracks, slam_results = slam.tracks, slam.results
    # one capture's matrix and one point's grouped matrix with its paths (Fig. 7)
    first = results[0]
    ue_alpha = float(first.matrix.ue_orientation_deg[0])
    bs_alpha = float(first.matrix.bs_orientation_deg[0])
    mid_key = sorted(points)[len(points) // 2]
    mid = points[mid_key]
    fig = Figure(figsize=(12, 5))
    _matrix_axes(
        fig.add_subplot(1, 2, 1),
        fig,
        first.matrix,
        f"capture {first.capture_id}: R_pq, eq. (8) (UE {ue_alpha:g}, BS {bs_alpha:g} deg)",
    )
    ax = fig.add_subplot(1, 2, 2)
    _matrix_axes(ax, fig, mid.matrix, f"track {mid.track} point {mid.step}: grouped R")
    for k, path in enumerate(mid.paths):
        h = path.half_size
        ax.add_patch(
            _rectangle(path.col - h - 0.5, path.row - h - 0.5, 2 * h + 1, "red" if k else "white")
        )
        ax.annotate(str(k + 1), (path.col, path.row), color="red", fontsize=7, ha="center")
    _save(fig, fig_dir / "rsrp_matrices.png")

    # the estimated tracks and map over the floor plan (Figs. 10, 11, 13)
    fig = Figure(figsize=(9, 7))
    ax = fig.add_subplot()
    plan = run_floor_plan(run_dir, campaign.scenario)
    if plan is not None:
        draw_floor_plan(ax, plan)
    if truth:
        for kind, marker in (("pa", "^"), ("va", "s")):
            pts = np.array([[f["x"], f["y"]] for f in truth if f["kind"] == kind]).reshape(-1, 2)
            ax.plot(pts[:, 0], pts[:, 1], marker, mfc="none", mec="k", ms=10, label=f"true {kind}")
    else:
        ax.plot(*campaign.plan.bs_position_m, "^", mfc="none", mec="k", ms=10, label="BS (PA)")
    for tr, res in zip(tracks, slam_results, strict=True):
        true_xy = np.asarray(tr.points_m, dtype=float)
        ax.plot(true_xy[:, 0], true_xy[:, 1], "k--", lw=1, label=f"true track {tr.name}")
        ax.plot(res.ue_xy_m[:, 0], res.ue_xy_m[:, 1], ".-", lw=1.5, label=f"estimated {tr.name}")
    for kind, colour in (("pa", "tab:red"), ("va", "tab:blue")):
        pts = np.array([f.xy for f in slam.final if f.kind == kind]).reshape(-1, 2)
        ax.plot(pts[:, 0], pts[:, 1], "x", color=colour, ms=9, mew=2, label=f"estimated {kind}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{campaign.name}: BP-SLAM track and map", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=7, loc="best")
    _save(fig, fig_dir / "slam_map.png")


def _rectangle(x: float, y: float, size: float, colour: str) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), size, size, fill=False, ec=colour, lw=1.2)


def _figures_errors(
    fig_dir: Path, errors_of: Mapping[str, np.ndarray], steps_of: Mapping[str, Sequence[int]]
) -> None:
    """UE position error over the steps of every track (the paper's Fig. 12 style)."""
    fig = Figure(figsize=(8, 3.6))
    ax = fig.add_subplot()
    for name, err in errors_of.items():
        ax.plot(steps_of[name], err, ".-", label=f"UE {name} (mean {np.mean(err):.2f} m)")
    ax.set_xlabel("step")
    ax.set_ylabel("position error (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, fig_dir / "position_error.png")
