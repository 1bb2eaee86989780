"""Small summaries of what a campaign recorded, computed from the run directory on disk.

These run in the publisher's worker *processes* (niced, see
:mod:`acquisition.monitor.publisher`), never in the campaign's process, and only read files the
runner has already written, fsynced and recorded: they cannot slow or change a capture.

* :func:`capture_summary`: received power and a decimated spectrum (Welch's averaged
  periodogram, ``scipy.signal.welch``) of one recording;
* :func:`location_chart`: a monostatic location's LS and sparse range-angle charts, drawn as
  ``processed/figures`` draws them, and its detections (the map points so far), by
  processing's own :func:`processing.monostatic.process_location`;
* :func:`sweep_rsrp`: a bistatic sweep's RSRP matrix (eq. (8)) and the angles Angle-Extract
  takes from it (Algorithm 1), by processing's :func:`processing.bistatic.process_capture`.
"""

from __future__ import annotations

import base64
import io
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

LOAD_OHM = 50.0
SPECTRUM_BINS = 256  # points of the decimated spectrum the page draws
SUMMARY_MAX_SAMPLES = 1 << 20  # power and spectrum over at most this many leading samples


def _png_b64(fig: Any) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=80)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def capture_summary(captures_dir: str, capture_id: str) -> dict[str, Any]:
    """``capture_summary`` event of one complete recording.

    Power is the mean |x|^2 of the samples in full-scale units (dBFS) and, where the metadata
    says what full scale is in volts (``mmsense:full_scale_v``, monostatic), in dBm into 50 ohm
    (P = V^2 / 2R). The spectrum is Welch's estimate with ``SPECTRUM_BINS`` bins, centred on the
    recording's ``core:frequency``.
    """
    from scipy.signal import welch

    from acquisition.recorder import read_capture

    samples, meta = read_capture(captures_dir, capture_id)
    x = samples[:SUMMARY_MAX_SAMPLES].astype(np.complex64, copy=False)
    cap = meta["captures"][0]
    rate_hz = float(meta["global"]["core:sample_rate"])
    centre_hz = float(cap.get("core:frequency", 0.0))
    power_fs = float(np.mean(np.abs(x) ** 2)) if x.size else 0.0
    nperseg = min(SPECTRUM_BINS, max(x.size, 1))
    freqs, pxx = welch(
        x, fs=rate_hz, nperseg=nperseg, return_onesided=False, scaling="spectrum", detrend=False
    )
    order = np.argsort(freqs)
    offset_db = 0.0
    unit = "dBFS"
    full_scale_v = cap.get("mmsense:full_scale_v")
    if isinstance(full_scale_v, int | float) and full_scale_v > 0:
        offset_db = 10 * math.log10(full_scale_v**2 / (2 * LOAD_OHM) * 1e3)
        unit = "dBm"
    floor = np.finfo(np.float64).tiny
    return {
        "type": "capture_summary",
        "capture_id": capture_id,
        "power_db": round(10 * math.log10(max(power_fs, floor)) + offset_db, 3),
        "unit": unit,
        "samples": int(samples.size),
        "centre_hz": centre_hz,
        "freq_offset_hz": [round(float(f), 1) for f in freqs[order]],
        "psd_db": [round(float(v), 2) for v in 10 * np.log10(np.maximum(pxx[order], floor))],
        "psd_offset_db": round(offset_db, 3),
    }


def location_chart(run_dir: str, location: int) -> dict[str, Any] | None:
    """``chart`` event of one monostatic location whose captures are all on disk.

    The charts and detections are processing's (:func:`processing.monostatic.process_location`
    on the job :func:`processing.monostatic.location_jobs` makes for that location), so the
    live picture is the one ``process`` will draw.
    """
    from processing.figures import chart_figure
    from processing.monostatic import load_monostatic, location_jobs, process_location

    run, campaign = load_monostatic(run_dir)
    jobs = [j for j in location_jobs(run, campaign) if j.location == location]
    if not jobs:
        return None
    result = process_location(jobs[0])
    with tempfile.TemporaryDirectory(prefix="mmsense-monitor-") as tmp:
        png = chart_figure(
            result.ls_chart,
            result.sparse_chart,
            result.grid.ranges_m,
            result.grid.angles_deg,
            result.scan.detections,
            Path(tmp) / "chart.png",
            title=f"{campaign.name}: location {location}",
        ).read_bytes()
    return {
        "type": "chart",
        "location": location,
        "directions": len(jobs[0].capture_ids),
        "detections": len(result.scan.detections),
        "noise_std": result.noise_std,
        "map_points": [[round(d.x, 3), round(d.y, 3)] for d in result.scan.detections],
        "png_b64": base64.b64encode(png).decode("ascii"),
    }


def sweep_rsrp(run_dir: str, capture_id: str) -> dict[str, Any] | None:
    """``rsrp`` event of one bistatic sweep capture: its RSRP matrix and extracted angles."""
    from matplotlib.figure import Figure

    from processing.bistatic import (
        _matrix_axes,
        capture_jobs,
        extract_point_paths,
        load_bistatic,
        process_capture,
    )

    run, campaign = load_bistatic(run_dir)
    jobs = [j for j in capture_jobs(run, campaign) if j.capture_id == capture_id]
    if not jobs:
        return None
    result = process_capture(jobs[0])
    paths = extract_point_paths(result.track, result.point_index, [result])
    fig = Figure(figsize=(5.5, 4.4))
    ax = fig.add_subplot(1, 1, 1)
    _matrix_axes(ax, fig, result.matrix, f"{capture_id}: RSRP matrix, eq. (8)")
    for p in paths.paths:
        ax.plot(p.col, p.row, "o", mfc="none", mec="red", ms=9)
    return {
        "type": "rsrp",
        "capture_id": capture_id,
        "track": result.track,
        "point_index": result.point_index,
        "ssb_missing": result.n_missing,
        "ssb_corrupted": result.n_corrupted,
        "angles": [
            {"aod_deg": round(p.aod_deg, 2), "aoa_deg": round(p.aoa_deg, 2), "rsrp_dbm": p.rsrp_dbm}
            for p in paths.paths
        ],
        "png_b64": _png_b64(fig),
    }


def floor_plan_of(run_dir: str | Path) -> Any | None:
    """The run's floor plan (dry runs: ``truth/scenario.yaml``; else the config's scenario)."""
    from acquisition.run_dir import RunDirectory
    from processing.floorplan import load_floor_plan

    run = RunDirectory(run_dir)
    candidates = [run.truth / "scenario.yaml"]
    try:
        import yaml

        scenario = yaml.safe_load(run.config_path.read_text()).get("scenario")
        if scenario:
            candidates.append(Path(scenario))
    except (OSError, AttributeError, ValueError):
        pass
    for candidate in candidates:
        if candidate.is_file():
            return load_floor_plan(candidate)
    return None
