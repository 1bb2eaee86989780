"""Figures of a processed run, in the style of the mapping paper's Figs. 6-9.

* :func:`chart_figure`: the LS and sparse (ISTA) range-angle charts of one location with its
  detections (Fig. 6);
* :func:`maps_figure`: the maps of every method over the floor plan (Figs. 7 and 9);
* :func:`gospa_figure`: GOSPA per location for each method (Fig. 8).

Figures are drawn with matplotlib's object API (no pyplot: no GUI backend, no global state).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from processing.plan_figure import draw_floor_plan


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def chart_figure(
    ls_chart: np.ndarray,
    sparse_chart: np.ndarray,
    ranges_m: np.ndarray,
    angles_deg: np.ndarray,
    detections: Sequence[Any],
    path: str | Path,
    *,
    title: str = "",
    floor_db: float = -60.0,
) -> Path:
    """LS and sparse charts (dB relative to each chart's peak) with the detections.

    Cells are drawn centred on their angles; a full-circle chart (its cells close the circle)
    spans exactly 360 deg with its seam at the edges, ticks every 90 deg.
    """
    fig = Figure(figsize=(11, 4.2))
    step = float(angles_deg[1] - angles_deg[0]) if len(angles_deg) > 1 else 1.0
    circular = float(angles_deg[-1] - angles_deg[0]) + step >= 360.0 - 1e-9
    extent = (
        angles_deg[0] - step / 2,
        angles_deg[-1] + step / 2,
        ranges_m[0],
        ranges_m[-1],
    )
    for k, (chart, name) in enumerate(
        ((ls_chart, "LS chart, eq. (34)"), (sparse_chart, "sparse chart (ISTA/FISTA), eq. (14)"))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        mag = np.abs(chart)
        peak = mag.max() if mag.max() > 0 else 1.0
        db = 20 * np.log10(np.maximum(mag / peak, 10 ** (floor_db / 20)))
        im = ax.imshow(
            db, origin="lower", aspect="auto", extent=extent, vmin=floor_db, vmax=0, cmap="viridis"
        )
        for d in detections:
            ax.plot(d.angle_deg, d.range_m, "o", mfc="none", mec="red", ms=8)
        if circular:
            lo = 90.0 * np.ceil(extent[0] / 90.0)
            ax.set_xticks(np.arange(lo, extent[1] + 1e-9, 90.0))
        ax.set_xlabel("angle relative to heading (deg)" + (", circular" if circular else ""))
        ax.set_ylabel("range (m)")
        ax.set_title(name, fontsize=9)
        fig.colorbar(im, ax=ax, label="dB")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def maps_figure(
    floorplan: Any,
    maps: Mapping[str, np.ndarray],
    trajectory_m: np.ndarray,
    path: str | Path,
    *,
    truth_m: np.ndarray | None = None,
    title: str = "",
    wall_points_m: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """One panel per mapping method: its points over the floor plan and the trajectory;
    ``wall_points_m`` adds, in grey, a method's points that are wall evidence and not point
    targets (the smoothed map's diffuse patches, :mod:`processing.point_kinds`)."""
    n = max(len(maps), 1)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig = Figure(figsize=(12, 2.6 * rows + 0.6))
    traj = np.asarray(trajectory_m, dtype=float).reshape(-1, 2)
    for k, (method, pts) in enumerate(maps.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        if floorplan is not None:
            draw_floor_plan(ax, floorplan)
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if truth_m is not None and len(truth_m):
            t = np.asarray(truth_m).reshape(-1, 2)
            ax.plot(t[:, 0], t[:, 1], "x", color="k", ms=6, label="truth")
        wall = np.asarray((wall_points_m or {}).get(method, np.zeros((0, 2))), float).reshape(-1, 2)
        if len(wall):
            ax.plot(wall[:, 0], wall[:, 1], ".", ms=3, color="0.6", label=f"diffuse ({len(wall)})")
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=3, color="tab:red", label=f"{method} ({len(pts)})")
        ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:green", lw=1.5, label="trajectory")
        ax.set_title(method, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=6, loc="upper right")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def gospa_figure(
    per_location: Mapping[str, Sequence[float]],
    locations: Sequence[int],
    path: str | Path,
    *,
    c_m: float,
    p: float,
) -> Path:
    """GOSPA (alpha = 2) per sensing location, one line per method."""
    fig = Figure(figsize=(8, 3.6))
    ax = fig.add_subplot()
    for method, values in per_location.items():
        v = np.asarray(values, dtype=float)
        ax.plot(locations, v, ".-", label=f"{method} (mean {np.nanmean(v):.2f} m)")
    ax.set_xlabel("location")
    ax.set_ylabel(f"GOSPA (m), c = {c_m:g} m, p = {p:g}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)
