"""Static maps of a monostatic campaign: the ISTA-based map and the grid-based map of [66].

Both static reference methods of mmwave-mobile-sensing-and-mapping, sec. VI-B (Fig. 7(a), (b)):

* ISTA-based static map: "the sparse range-angle charts from different sensing locations,
  together with the transformation in (15), are collected". Every detection of every location
  (:class:`processing.detection.Detection`, already placed on the floor plan by eq. (15):
  x = x_UE + rho cos(phi~ + phi_OR), y = y_UE + rho sin(phi~ + phi_OR)) becomes one map point,
  tagged with its location index: :func:`ista_map_points`, :func:`ista_static_map`.

* Grid-based static map, the method of the paper's reference [66] (Baquero Barneto et al.,
  ICL-GNSS 2020), applied "with the ISTA-based range-angle charts as the input". The paper
  describes it as: square cells of 0.2 x 0.2 m^2 ("consistent with the range resolution of
  about 0.4 m") to create an initial *average* map; a Gaussian kernel matrix with U = V = 5 and
  sigma = 1 (eqs. (7)-(9) of [66]) to smooth the map and reduce the effects of noise; then a
  threshold "to emphasize the most relevant targets". [66] itself is not in ``papers/``; the
  construction below follows that description, and its remaining choices are stated:

  1. Each location's chart magnitudes |B_l[p, q]| are placed at their cells' floor-plan
     positions (eq. (4) for the range of a cell, eq. (15) for x, y: :func:`location_chart`,
     through :func:`processing.range_angle.cells_to_xy`) and binned into map cells. Several
     chart cells of one location that fall into one map cell (the polar chart is denser than
     0.2 m near the cart: 0.077 m in range, rho x 0.45 deg in angle) give that map cell their
     *maximum*, so a return counts once per location whatever the local sampling density.
  2. Average over locations: A[i, j] = (1/L) sum_l max_{(p,q) in cell (i,j)} |B_l[p, q]|
     (``average="all"``, default), or the mean over the locations whose chart covers the cell
     (``average="coverage"``; coverage = at least one chart sample of that location in it).
  3. Smoothing: A_s = K * A (2-D correlation, zero outside the map), with
     K[v, u] = exp(-(u^2 + v^2) / (2 sigma^2)) / sum exp(...), u = -(U-1)/2 .. (U-1)/2 cells
     along x and v likewise along y (:func:`gaussian_kernel`). The kernel sums to 1, so
     smoothing redistributes each cell's value without changing the map's total.
  4. Threshold: the cells with A_s >= t are the map's points (their centres). Default
     t = 0.5 max A_s (``threshold_rel``), or an absolute ``threshold_abs`` in the chart's units.
     Why 0.5: with the 5 x 5, sigma = 1 kernel a return confined to one cell keeps K[0, 0] =
     0.162 of its value, while returns that recur on a line of adjacent cells (a wall seen from
     consecutive locations) keep the 1-D centre weight 0.403 on the line and a filled patch
     keeps 1. Relative to a line of equal strength, an isolated return therefore reaches
     0.162 / 0.403 = 0.40, below one half, and is removed unless it is 1.24 times stronger; the
     two rows beside a line reach 0.61 and stay, so a wall is kept about three cells (0.6 m)
     thick with its ridge on the wall. The threshold is relative because the chart's units (and
     the transmit power) are arbitrary; pick ``threshold_abs`` when the scale is calibrated.

Rows of ``processed/scatterers.csv`` (ARCHITECTURE.md: method,location,x,y,var_x,var_y,cov_xy,track)
come from :func:`map_rows`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage

from instruments.checks import finite, instance, integer
from processing.detection import LocationScan
from processing.range_angle import CART_BASELINE_DEG, RangeAngleGrid, cells_to_xy

__all__ = [
    "DEFAULT_CELL_M",
    "DEFAULT_KERNEL_CELLS",
    "DEFAULT_KERNEL_SIGMA_CELLS",
    "DEFAULT_THRESHOLD_REL",
    "MAP_METHODS",
    "SCATTERERS_CSV_COLUMNS",
    "GridMap",
    "IstaMapPoints",
    "LocationChart",
    "detections_chart",
    "gaussian_kernel",
    "grid_static_map",
    "ista_map_points",
    "ista_static_map",
    "location_chart",
    "map_rows",
]

#: Columns of ``processed/scatterers.csv`` (ARCHITECTURE.md, "Run directory").
SCATTERERS_CSV_COLUMNS: tuple[str, ...] = (
    "method",
    "location",
    "x",
    "y",
    "var_x",
    "var_y",
    "cov_xy",
    "track",
    "kind",  # smoothed points: static, specular, diffuse or ghost (processing.point_kinds)
)

#: Values of the ``method`` column (ARCHITECTURE.md).
MAP_METHODS: tuple[str, ...] = ("ista", "grid", "imm_filtered", "imm_smoothed")

#: Map cell size of the grid-based map (sec. VI-B: 0.2 x 0.2 m^2).
DEFAULT_CELL_M = 0.2
#: Gaussian kernel size U = V (cells) and its sigma (cells) (sec. VI-B).
DEFAULT_KERNEL_CELLS = 5
DEFAULT_KERNEL_SIGMA_CELLS = 1.0
#: Default threshold, as a fraction of the smoothed map's maximum (module docstring, step 4).
DEFAULT_THRESHOLD_REL = 0.5


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def _numeric(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise TypeError(f"{name} must be a numeric array, got dtype {arr.dtype}")
    return arr


# ---------------------------------------------------------------------------------------
# ISTA-based static map
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IstaMapPoints:
    """All detections of a trajectory as map points (ISTA-based static map, sec. VI-B).

    ``xy_m`` (K, 2) floor-plan positions (eq. (15)); per point: ``location`` index, ``range_m``
    (rho of eq. (4)), ``global_angle_deg`` (bearing from the cart centre) and ``rss_db``.
    """

    xy_m: np.ndarray
    location: np.ndarray
    range_m: np.ndarray
    global_angle_deg: np.ndarray
    rss_db: np.ndarray

    def __len__(self) -> int:
        return int(self.xy_m.shape[0])


def ista_map_points(scans: Iterable[LocationScan]) -> IstaMapPoints:
    """Every detection of every scan, in scan order, with its location index."""
    xy: list[tuple[float, float]] = []
    loc: list[int] = []
    rng: list[float] = []
    ang: list[float] = []
    rss: list[float] = []
    for scan in scans:
        instance("scans", scan, LocationScan, "LocationScan objects")
        for det in scan.detections:
            xy.append((det.x, det.y))
            loc.append(int(scan.location))
            rng.append(det.range_m)
            ang.append(det.global_angle_deg)
            rss.append(det.rss_db)
    return IstaMapPoints(
        xy_m=np.asarray(xy, dtype=float).reshape(-1, 2),
        location=np.asarray(loc, dtype=int),
        range_m=np.asarray(rng, dtype=float),
        global_angle_deg=np.asarray(ang, dtype=float),
        rss_db=np.asarray(rss, dtype=float),
    )


def ista_static_map(scans: Iterable[LocationScan]) -> np.ndarray:
    """The ISTA-based static map: (K, 2) floor-plan points of all detections (eq. (15)).

    :func:`ista_map_points` gives the same points with their location index, range, bearing
    and RSS.
    """
    return ista_map_points(scans).xy_m


# ---------------------------------------------------------------------------------------
# per-location charts on the floor plan
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LocationChart:
    """One location's chart as floor-plan samples: magnitudes and their cells' x, y.

    ``values``, ``x_m``, ``y_m`` have one (any) common shape, e.g. (C_R, C_phi) for a full
    chart or (K,) for a detection list. Samples with non-finite x or y (chart cells below the
    direct TX-RX delay have no range, eq. (4)) are ignored by the grid map. ``values`` is
    stored as magnitudes (``np.abs`` of what was given, so complex charts are accepted).
    """

    values: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray

    def __post_init__(self) -> None:
        v = np.abs(_numeric(self.values, "values")).astype(float)
        x = _numeric(self.x_m, "x_m").astype(float)
        y = _numeric(self.y_m, "y_m").astype(float)
        if not (v.shape == x.shape == y.shape):
            raise ValueError(
                f"values, x_m and y_m must have the same shape, got {v.shape}, {x.shape}, {y.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError("values must be finite chart magnitudes")
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "x_m", x)
        object.__setattr__(self, "y_m", y)


def location_chart(
    chart: ArrayLike,
    grid: RangeAngleGrid,
    *,
    d_ant_m: float,
    ue_xy_m: Sequence[float],
    ue_heading_deg: float,
    baseline_deg: float = CART_BASELINE_DEG,
) -> LocationChart:
    """A (sparse) range-angle chart on the floor plan: |B| at the cells' x, y.

    Cell (p, q) sits at range rho(tau~_p, phi~_q) of eq. (4) (TX-RX separation ``d_ant_m``,
    baseline ``baseline_deg`` from the heading) and angle phi~_q, and on the floor plan at
    eq. (15) for the cart pose (``ue_xy_m``, ``ue_heading_deg``).
    """
    instance("grid", grid, RangeAngleGrid, "a RangeAngleGrid")
    values = _numeric(chart, "chart")
    if values.shape != grid.shape:
        raise ValueError(
            f"chart must have the grid's shape (C_R, C_phi) = {grid.shape}, got {values.shape}"
        )
    rho = grid.cell_ranges_m(d_ant_m, baseline_deg=baseline_deg)
    x, y = cells_to_xy(
        np.nan_to_num(rho, nan=0.0), grid.angles_deg[None, :], ue_xy_m, ue_heading_deg
    )
    no_range = ~np.isfinite(rho)
    x[no_range] = np.nan
    y[no_range] = np.nan
    return LocationChart(values, x, y)


ChartValue = Literal["chart", "rss", "unit"]


def detections_chart(scan: LocationScan, *, value: ChartValue = "chart") -> LocationChart:
    """A location's detections as a sparse chart on the floor plan (at their eq. (15) x, y).

    ``value``: ``"chart"`` the magnitude of the detection chart at the cell (|B_ISTA|, the
    grid map's input quantity), ``"rss"`` the RSS as an amplitude 10^(RSS/20), ``"unit"`` 1.
    Only detected cells are samples, so ``average="coverage"`` is not meaningful for such
    charts (a location covers exactly the cells it detected in).
    """
    instance("scan", scan, LocationScan, "a LocationScan")
    if value not in ("chart", "rss", "unit"):
        raise ValueError(f"value must be 'chart', 'rss' or 'unit', got {value!r}")
    dets = scan.detections
    if value == "chart":
        v = np.array([abs(d.amplitude) for d in dets], dtype=float)
    elif value == "rss":
        v = 10.0 ** (np.array([d.rss_db for d in dets], dtype=float) / 20.0)
    else:
        v = np.ones(len(dets))
    x = np.array([d.x for d in dets], dtype=float)
    y = np.array([d.y for d in dets], dtype=float)
    return LocationChart(v, x, y)


# ---------------------------------------------------------------------------------------
# grid-based static map [66]
# ---------------------------------------------------------------------------------------


def gaussian_kernel(
    u_cells: int = DEFAULT_KERNEL_CELLS,
    v_cells: int = DEFAULT_KERNEL_CELLS,
    sigma_cells: float = DEFAULT_KERNEL_SIGMA_CELLS,
) -> np.ndarray:
    """The normalised Gaussian kernel matrix of [66], shape (V, U) (rows along y).

    K[v, u] = exp(-(u^2 + v^2) / (2 sigma^2)) / sum_{u, v} exp(...), with u, v the cell
    offsets -(U-1)/2 .. (U-1)/2 and -(V-1)/2 .. (V-1)/2; sums to 1. Paper values U = V = 5,
    sigma = 1 cell (sec. VI-B).
    """
    u_n = integer("u_cells", u_cells)
    v_n = integer("v_cells", v_cells)
    for name, n in (("u_cells", u_n), ("v_cells", v_n)):
        if n < 1 or n % 2 == 0:
            raise ValueError(
                f"{name} must be a positive odd number of cells (a centred kernel), got {n}"
            )
    sigma = finite("sigma_cells", sigma_cells, "cells")
    if sigma <= 0.0:
        raise ValueError(f"sigma_cells must be > 0 cells, got {sigma}")
    u = np.arange(u_n) - (u_n - 1) / 2
    v = np.arange(v_n) - (v_n - 1) / 2
    k = np.exp(-(v[:, None] ** 2 + u[None, :] ** 2) / (2.0 * sigma**2))
    return k / np.sum(k)


@dataclass(frozen=True, eq=False)
class GridMap:
    """A grid-based static map: the smoothed average map and its threshold.

    ``extent_m`` = (x_min, x_max, y_min, y_max) are the outer cell edges; ``values[j, i]`` is
    cell (i along x, j along y) with centre (x_min + (i + 1/2) cell_m, y_min + (j + 1/2)
    cell_m), i.e. an image with its origin at the lower left (``imshow(values, origin="lower",
    extent=extent_m)``). ``average`` is the map before smoothing, ``coverage`` the number of
    locations whose chart reached each cell, ``threshold`` the absolute threshold applied.
    """

    extent_m: tuple[float, float, float, float]
    cell_m: float
    values: np.ndarray
    average: np.ndarray
    coverage: np.ndarray
    threshold: float
    n_locations: int

    @property
    def shape(self) -> tuple[int, int]:
        """(n_y, n_x)."""
        return (int(self.values.shape[0]), int(self.values.shape[1]))

    @cached_property
    def x_centres_m(self) -> np.ndarray:
        return self.extent_m[0] + (np.arange(self.shape[1]) + 0.5) * self.cell_m

    @cached_property
    def y_centres_m(self) -> np.ndarray:
        return self.extent_m[2] + (np.arange(self.shape[0]) + 0.5) * self.cell_m

    @property
    def mask(self) -> np.ndarray:
        """Cells at or above the threshold (and non-zero), (n_y, n_x)."""
        return (self.values >= self.threshold) & (self.values > 0.0)

    def points(self) -> np.ndarray:
        """Centres of the cells above the threshold, (K, 2): the grid map as map points."""
        j, i = np.nonzero(self.mask)
        return np.column_stack([self.x_centres_m[i], self.y_centres_m[j]])

    def point_values(self) -> np.ndarray:
        """Smoothed values of :meth:`points`' cells, in the same order, (K,)."""
        return self.values[self.mask]

    def cell_of(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) indices of the cells holding points x, y (-1 outside the map)."""
        return _cell_indices(
            np.asarray(x_m, dtype=float),
            np.asarray(y_m, dtype=float),
            self.extent_m,
            self.cell_m,
            self.shape,
        )


def _cell_indices(
    x: np.ndarray,
    y: np.ndarray,
    extent: tuple[float, float, float, float],
    cell: float,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore"):
        i = np.floor((x - extent[0]) / cell)
        j = np.floor((y - extent[2]) / cell)
        inside = np.isfinite(i) & np.isfinite(j)
        inside &= (i >= 0) & (i < shape[1]) & (j >= 0) & (j < shape[0])
    i = np.where(inside, i, -1).astype(int)
    j = np.where(inside, j, -1).astype(int)
    return i, j


ChartSource = Iterable[LocationChart] | Callable[[int], LocationChart]


def _chart_source(
    charts: ChartSource, n_locations: int | None, passes: int
) -> Callable[[], Iterable[object]]:
    """The charts, re-iterable ``passes`` times (a callable is called for l = 0 .. n - 1).

    An iterable is held in memory only when it has to be read twice (no ``extent_m``).
    """
    if callable(charts):
        if n_locations is None:
            raise ValueError("n_locations is required when charts is a callable l -> chart")
        n = integer("n_locations", n_locations)
        if n < 0:
            raise ValueError(f"n_locations must be >= 0, got {n}")
        return lambda: (charts(loc) for loc in range(n))
    if n_locations is not None:
        raise ValueError("n_locations is only used with a callable charts source")
    if isinstance(charts, LocationChart) or not isinstance(charts, Iterable):
        raise TypeError(
            "charts must be an iterable of LocationChart (one per location) or a callable "
            f"l -> LocationChart, got {type(charts).__name__}"
        )
    if passes == 1:
        return lambda: charts
    stored = list(charts)
    return lambda: stored


def _checked(chart: object) -> LocationChart:
    return instance(
        "each location's chart", chart, LocationChart, "a LocationChart (see location_chart)"
    )


def _auto_extent(
    charts: Iterable, cell: float, pad_cells: int
) -> tuple[float, float, float, float]:
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for chart in charts:
        c = _checked(chart)
        ok = np.isfinite(c.x_m) & np.isfinite(c.y_m)
        if ok.any():
            lo = np.minimum(lo, [c.x_m[ok].min(), c.y_m[ok].min()])
            hi = np.maximum(hi, [c.x_m[ok].max(), c.y_m[ok].max()])
    if not np.all(np.isfinite(lo)):
        raise ValueError("no chart sample has finite x, y: give extent_m or charts with samples")
    lo = np.floor(lo / cell) * cell - pad_cells * cell
    hi = (np.floor(hi / cell) + 1) * cell + pad_cells * cell
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def grid_static_map(
    charts: ChartSource,
    *,
    cell_m: float = DEFAULT_CELL_M,
    extent_m: Sequence[float] | None = None,
    kernel_cells: int = DEFAULT_KERNEL_CELLS,
    sigma_cells: float = DEFAULT_KERNEL_SIGMA_CELLS,
    threshold_rel: float = DEFAULT_THRESHOLD_REL,
    threshold_abs: float | None = None,
    average: Literal["all", "coverage"] = "all",
    n_locations: int | None = None,
) -> GridMap:
    """The grid-based static map of [66] from per-location charts (module docstring, 1-4).

    ``charts``: one :class:`LocationChart` per location (from :func:`location_chart` or
    :func:`detections_chart`), as an iterable, or a callable ``l -> LocationChart`` with
    ``n_locations`` (called once per location, twice if ``extent_m`` is not given).
    ``extent_m`` = (x_min, x_max, y_min, y_max) in metres; by default the bounding box of all
    finite samples, snapped outwards to multiples of ``cell_m`` and padded by half the kernel.
    The number of cells is rounded up, so x_max, y_max may grow by up to a cell. Samples
    outside the extent are dropped. ``kernel_cells`` is U = V, ``sigma_cells`` the kernel's
    sigma. The threshold is ``threshold_abs`` if given, else ``threshold_rel`` x max.
    """
    cell = finite("cell_m", cell_m, "metres")
    if cell <= 0.0:
        raise ValueError(f"cell_m must be > 0 m, got {cell}")
    kernel = gaussian_kernel(kernel_cells, kernel_cells, sigma_cells)
    rel = finite("threshold_rel", threshold_rel, "fraction of the map maximum")
    if not 0.0 < rel <= 1.0:
        raise ValueError(f"threshold_rel must be in (0, 1] (a fraction of the maximum), got {rel}")
    if threshold_abs is not None:
        t_abs = finite("threshold_abs", threshold_abs, "units of the chart magnitudes")
        if t_abs < 0.0:
            raise ValueError(f"threshold_abs must be >= 0, got {t_abs}")
    if average not in ("all", "coverage"):
        raise ValueError(f"average must be 'all' or 'coverage', got {average!r}")
    source = _chart_source(charts, n_locations, 2 if extent_m is None else 1)

    extent, (n_y, n_x) = _grid_extent(source, extent_m, cell, kernel.shape[0] // 2)
    total, coverage, n_loc = _accumulate(source(), extent, cell, (n_y, n_x))
    if average == "all":
        mean = total / n_loc
    else:
        mean = np.divide(total, coverage, out=np.zeros(total.size), where=coverage > 0)
    mean = mean.reshape(n_y, n_x)
    smoothed = ndimage.correlate(mean, kernel, mode="constant", cval=0.0)
    smoothed = np.maximum(smoothed, 0.0)  # round-off below zero where the map is empty
    threshold = t_abs if threshold_abs is not None else rel * float(smoothed.max())
    return GridMap(
        extent_m=extent,
        cell_m=cell,
        values=smoothed,
        average=mean,
        coverage=coverage.reshape(n_y, n_x),
        threshold=float(threshold),
        n_locations=n_loc,
    )


def _grid_extent(
    source: Callable[[], Iterable], extent_m: Sequence[float] | None, cell: float, pad_cells: int
) -> tuple[tuple[float, float, float, float], tuple[int, int]]:
    """The map's extent (given, or the charts' bounding box padded by ``pad_cells``), grown to
    whole cells, and its shape (n_y, n_x)."""
    if extent_m is None:
        extent = _auto_extent(source(), cell, pad_cells)
    else:
        e = np.asarray(_numeric(extent_m, "extent_m"), dtype=float)
        if e.shape != (4,) or not np.all(np.isfinite(e)) or not (e[0] < e[1] and e[2] < e[3]):
            raise ValueError(
                f"extent_m must be (x_min, x_max, y_min, y_max) in metres with min < max, "
                f"got {extent_m!r}"
            )
        extent = (float(e[0]), float(e[1]), float(e[2]), float(e[3]))
    n_x = max(1, math.ceil((extent[1] - extent[0]) / cell - 1e-9))
    n_y = max(1, math.ceil((extent[3] - extent[2]) / cell - 1e-9))
    return (extent[0], extent[0] + n_x * cell, extent[2], extent[2] + n_y * cell), (n_y, n_x)


def _accumulate(
    charts: Iterable,
    extent: tuple[float, float, float, float],
    cell: float,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, int]:
    """Steps 1-2 of the module docstring: per location the maximum sample in each cell, summed
    over the locations; with the number of locations that covered each cell."""
    n_y, n_x = shape
    n_cells = n_x * n_y
    total = np.zeros(n_cells)
    coverage = np.zeros(n_cells, dtype=int)
    n_loc = 0
    for chart in charts:
        c = _checked(chart)
        n_loc += 1
        i, j = _cell_indices(c.x_m.ravel(), c.y_m.ravel(), extent, cell, shape)
        inside = i >= 0
        flat = j[inside] * n_x + i[inside]
        cell_max = np.zeros(n_cells)
        np.maximum.at(cell_max, flat, c.values.ravel()[inside])
        covered = np.zeros(n_cells, dtype=bool)
        covered[flat] = True
        total += cell_max
        coverage += covered
    if n_loc == 0:
        raise ValueError("grid_static_map needs at least one location's chart")
    return total, coverage, n_loc


# ---------------------------------------------------------------------------------------
# scatterers.csv rows
# ---------------------------------------------------------------------------------------


def _ids_per_point(value: ArrayLike | None, k: int, name: str, expected: str) -> list[int | str]:
    """One integer id per point of a scatterers.csv column, or empty fields for None."""
    if value is None:
        return [""] * k
    ids = np.asarray(value)
    if ids.shape != (k,) or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"{name} must be {expected}, got shape {ids.shape} dtype {ids.dtype}")
    return [int(v) for v in ids]


def map_rows(
    method: str,
    location: int | ArrayLike | None,
    points: ArrayLike,
    cov: ArrayLike | None = None,
    track: ArrayLike | None = None,
) -> list[dict[str, str | int | float]]:
    """Rows of ``processed/scatterers.csv``: method,location,x,y,var_x,var_y,cov_xy,track,kind.

    ``method`` one of :data:`MAP_METHODS` (``"ista"``, ``"grid"`` for the static maps);
    ``location`` one int for all points, one per point, or None (the grid map belongs to no
    single location); ``points`` (K, 2) metres; ``cov`` (K, 2, 2) position covariances in m^2
    or None; ``track`` one int id per point or None. Fields that are not defined (location,
    variances, track) are empty strings, which CSV readers take as missing.
    """
    if method not in MAP_METHODS:
        raise ValueError(f"method must be one of {MAP_METHODS}, got {method!r}")
    p = np.asarray(_numeric(points, "points"), dtype=float)
    if p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must be a (K, 2) array of x, y in metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must have finite coordinates")
    k = p.shape[0]

    if location is not None and np.ndim(location) == 0:
        locs: list[int | str] = [integer("location", location)] * k
    else:
        locs = _ids_per_point(
            location, k, "location", f"an int, None, or {k} integer location indices"
        )

    if cov is None:
        var_x: list[float | str] = [""] * k
        var_y: list[float | str] = [""] * k
        cov_xy: list[float | str] = [""] * k
    else:
        c = np.asarray(_numeric(cov, "cov"), dtype=float)
        if c.shape != (k, 2, 2):
            raise ValueError(f"cov must be ({k}, 2, 2) covariances in m^2, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("cov must be finite")
        if np.any(c[:, 0, 0] < 0.0) or np.any(c[:, 1, 1] < 0.0):
            raise ValueError("cov must have non-negative variances on its diagonal")
        if not np.allclose(c[:, 0, 1], c[:, 1, 0], rtol=1e-9, atol=1e-12):
            raise ValueError("cov must be symmetric (cov[:, 0, 1] == cov[:, 1, 0])")
        var_x = [float(v) for v in c[:, 0, 0]]
        var_y = [float(v) for v in c[:, 1, 1]]
        cov_xy = [float(v) for v in c[:, 0, 1]]

    tracks = _ids_per_point(track, k, "track", f"None or {k} integer track ids")

    return [
        {
            "method": method,
            "location": locs[n],
            "x": float(p[n, 0]),
            "y": float(p[n, 1]),
            "var_x": var_x[n],
            "var_y": var_y[n],
            "cov_xy": cov_xy[n],
            "track": tracks[n],
            "kind": "",  # a static map's points have no kind (processing.point_kinds)
        }
        for n in range(k)
    ]
