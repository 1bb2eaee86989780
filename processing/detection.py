"""Target detection on a range-angle chart (mmwave-mobile-sensing-and-mapping, III-B, VI-A).

The paper's rule: local maxima of the (sparse, ISTA) chart, with a minimum target separation
in range and angle (2.3 m and 20 deg), at most 10 targets per location, and a dynamic-range
threshold (-60 dB relative to the strongest cell). Implemented as non-maximum suppression,
strongest first: a cell is a candidate if it is a local maximum of |B| over its 3 x 3
neighbourhood; the strongest candidate is accepted, every candidate within 2.3 m in range
*and* 20 deg in angle of it is suppressed, and so on, until 10 are accepted or none is left.

Absolute floor. A dynamic-range threshold alone is relative: in an empty scene the strongest
noise cell is 0 dB "relative to the strongest", and with the relative lambda of
:mod:`processing.range_angle` the sparse chart of pure noise is not all zero either. The floor
used here is a signal-to-noise test on the calibrated LS chart at the candidate cell:
|B_LS[p, q]| / sigma_LS[p, q] >= ``min_snr_db``, with sigma_LS the exact per-cell noise
standard deviation of the LS chart (:func:`processing.range_angle.ls_noise_std`) computed
from the noise variance estimated from the capture itself (the spread of the M symbols about
their mean, :func:`processing.range_angle.estimate_noise_variance`) — no tuning to a scene,
and it does not depend on the chart's units. For complex Gaussian noise of variance s^2 a
cell exceeds t s with probability exp(-t^2); the default 13 dB (t = 4.47) gives 2e-9 per
cell, so fewer than 2e-4 false alarms over the paper's 86 411 cells even if they were all
independent (they are strongly correlated, so fewer still).

Blind zone. The TX horn illuminates the RX horn directly (0.6 m apart, through their side
lobes): that coupling arrives at delay d_ant / c, i.e. at range rho = 0, and with the
Hamming window its range main lobe reaches 2 c / (2 N Δf) = 0.79 m beyond the direct-path
nominal range d_ant / 2. Detections closer than ``min_range_m`` (default 1.5 m) are
discarded; the strongest-cell reference of the dynamic-range test is taken over the same
region, so the coupling does not set it.

Which chart. The rule is meant for the sparse chart (the paper applies it "to the ISTA
output"), where the model has explained each return's range and angle side lobes. On the LS
chart the Hamming range side lobes (-43 dB) of a strong return, including the direct
coupling, are real signal above the noise floor and are detected as targets once they are
more than 2.3 m from their main lobe.

Reported quantities per detection: range rho of eq. (4) from the cart centre, angle relative
to the heading and global, x, y by eq. (15), and RSS = 20 log10 |B_ref| + ``rss_offset_db``.
With B_ref the LS chart (which reads back the reflection coefficient b of a target on a grid
cell inside the sector, and up to ~3 dB less at the sector edges) and ``rss_offset_db`` =
20 log10 |g(0)| (:attr:`RangeAngleModel.boresight_gain`), the RSS is the power of that echo
received with both horns on the target, in dB of the units of |Y|^2 (dBm for I/Q in sqrt(mW)
and unit-power transmit symbols): the RSS of the measurement selection of eq. (18).

Sensitivity from the noise, not from the strongest return. The paper's lambda = 0.08 has no
stated scale; read relative to the strongest back-projection it removes every return more
than 22 dB below the strongest one, so in a full-circle scan (side walls 1 m away) a far end
wall or an object 30 dB down never reaches the detector. :func:`noise_lambda` sets lambda of
eq. (14) from the measured noise instead: the back-projection Q = C^H Z G^H of a noise-only
capture is complex Gaussian with per-cell variance s_Q^2[q] = sum_(n,i) s_(n,i) |G[q, i]|^2
(s_(n,i) = sigma^2 sum_m |x|^2 / M^2, sigma^2 from :func:`estimate_noise_variance`), and B = 0
is the exact minimiser of eq. (14) iff max |2 Q| <= lambda. The largest of K independent
|Q|^2 / s_Q^2 ~ Exp(1) is about ln K, so lambda = 2 max_q s_Q[q] sqrt(ln K), K = C_R C_phi
(the universal threshold of Donoho & Johnstone 1994 used for basis-pursuit denoising by Chen,
Donoho & Saunders 1998, in its complex form) leaves a noise-only chart empty and keeps every
return whose back-projection SNR exceeds ln K (10.6 dB at the paper's 86 411 cells): below the
13 dB SNR floor of the detection, so every target the floor accepts survives the sparse step
(the tests check a target 45 dB below the strongest one). The cells are correlated (the grid
oversamples the resolution), so K overstates the independent count and lambda errs high.

Circular angle axis. A full-circle scan (:func:`is_full_circle`: the scan directions, one step
apart, close the circle) has no angle edges: its chart's first and last columns are
neighbours. Local maxima are then taken with the angle axis wrapped, and separations are
always measured on the circle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import maximum_filter

from instruments.antennas import wrap_angle_deg
from instruments.checks import finite, instance
from processing.range_angle import CART_BASELINE_DEG, RangeAngleGrid, RangeAngleModel, cells_to_xy

__all__ = [
    "DEFAULT_MIN_RANGE_M",
    "DEFAULT_MIN_SNR_DB",
    "DETECTIONS_CSV_COLUMNS",
    "Detection",
    "detect_targets",
    "detections_to_rows",
    "full_circle_sector_deg",
    "is_full_circle",
    "noise_lambda",
    "suppress_non_maxima",
]

#: Columns of ``processed/detections.csv`` for monostatic runs (ARCHITECTURE.md, "Run directory").
DETECTIONS_CSV_COLUMNS: tuple[str, ...] = ("location", "range_m", "angle_deg", "x", "y", "rss_db")

#: Default SNR floor on the LS chart (see the module docstring: 2e-9 false alarms per cell).
DEFAULT_MIN_SNR_DB = 13.0

#: Default blind zone around the TX-RX direct coupling (module docstring).
DEFAULT_MIN_RANGE_M = 1.5


@dataclass(frozen=True)
class Detection:
    """One detected target at one sensing location."""

    range_m: float  # rho of eq. (4), from the cart centre
    angle_deg: float  # relative to the cart heading (chart angle)
    global_angle_deg: float  # angle + cart heading, wrapped to (-180, 180]
    x: float  # eq. (15), metres
    y: float
    rss_db: float
    snr_db: float  # on the reference (LS) chart; NaN when no noise level was given
    range_index: int
    angle_index: int
    amplitude: complex  # value of the detection chart at the cell


@dataclass(frozen=True)
class LocationScan:
    """What one sensing location gives the mapping stages: where the cart was, and what it saw.

    ``ue_xy_m``/``ue_heading_deg`` are the cart centre and heading (the UE pose of eq. (15));
    ``tx_xy_m``/``rx_xy_m`` the two horn positions (the separate TX/RX positions of the
    measurement model eqs. (22)-(23)); ``time_s`` the time of the location along the
    trajectory (the tracking filters' time step).
    """

    location: int
    time_s: float
    ue_xy_m: tuple[float, float]
    ue_heading_deg: float
    tx_xy_m: tuple[float, float]
    rx_xy_m: tuple[float, float]
    detections: tuple[Detection, ...]


def _chart(value: ArrayLike, name: str, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(value)
    if not np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_:
        raise TypeError(f"{name} must be a numeric array, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(
            f"{name} must have the grid's shape (C_R, C_phi) = {shape}, got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def is_full_circle(directions_deg: Sequence[float]) -> bool:
    """Whether scan directions on a uniform step close the circle (e.g. -180..170 step 10).

    True when the span plus one step reaches 360 deg: the last direction's beam then
    neighbours the first one's, and the chart's angle axis is circular.
    """
    d = np.sort(np.asarray(directions_deg, dtype=float))
    if d.size < 2:
        return False
    step = float(np.min(np.diff(d)))
    return step > 0.0 and float(d[-1] - d[0]) + step >= 360.0 - 1e-9


def full_circle_sector_deg(start_deg: float, n_angle: int) -> tuple[float, float]:
    """The chart sector of a full circle with ``n_angle`` cells: start .. start + 360 - step.

    The cells are uniform around the circle (the last one a step short of the first), so no
    bearing falls between the last column and the first.
    """
    start = finite("start_deg", start_deg, "degrees")
    if isinstance(n_angle, bool) or not isinstance(n_angle, int | np.integer) or n_angle < 2:
        raise ValueError(f"n_angle must be an int >= 2, got {n_angle!r}")
    return (start, start + 360.0 - 360.0 / int(n_angle))


def _grid_is_circular(grid: RangeAngleGrid) -> bool:
    lo, hi = grid.sector_deg
    return hi - lo + grid.angle_step_deg >= 360.0 - 1e-9


def noise_lambda(model: RangeAngleModel, noise_variance: float, x: ArrayLike) -> float:
    """lambda of eq. (14) (absolute, the solvers' ``lam_scale="absolute"``) from the noise.

    2 max_q s_Q[q] sqrt(ln(C_R C_phi)), s_Q[q] the noise standard deviation of the
    back-projection C^H Z G^H at angle cell q (module docstring). ``noise_variance`` is
    sigma^2 per resource element (:func:`processing.range_angle.estimate_noise_variance`),
    ``x`` the transmitted symbols (M, N) or (D, M, N).
    """
    instance("model", model, RangeAngleModel, "a RangeAngleModel")
    sigma2 = finite("noise_variance", noise_variance, "(units of |y|)^2")
    if sigma2 < 0.0:
        raise ValueError(f"noise_variance must be >= 0, got {sigma2}")
    xa = np.asarray(x)
    if xa.ndim == 2:
        xa = xa[None]
    n, i = model.n_subcarriers, model.n_directions
    if xa.ndim != 3 or xa.shape[2] != n or xa.shape[0] not in (1, i):
        raise ValueError(f"x must be (M, {n}) or ({i}, M, {n}) symbols, got {np.shape(x)}")
    m = xa.shape[1]
    s = sigma2 * np.sum(np.abs(xa) ** 2, axis=1) / m**2  # (1 or I, N)
    per_direction = np.broadcast_to(np.sum(s, axis=1), (i,))  # sum_n s_(n,i)
    var_q = np.abs(model.pattern) ** 2 @ per_direction  # (C_phi,)
    cells = model.grid.n_range * model.grid.n_angle
    return float(2.0 * math.sqrt(float(np.max(var_q))) * math.sqrt(math.log(cells)))


def detect_targets(
    chart: ArrayLike,
    grid: RangeAngleGrid,
    *,
    d_ant_m: float,
    ue_xy_m: Sequence[float] = (0.0, 0.0),
    ue_heading_deg: float = 0.0,
    reference_chart: ArrayLike | None = None,
    noise_std: ArrayLike | None = None,
    min_snr_db: float = DEFAULT_MIN_SNR_DB,
    rss_offset_db: float = 0.0,
    min_separation_m: float = 2.3,
    min_separation_deg: float = 20.0,
    max_targets: int = 10,
    dynamic_range_db: float = -60.0,
    min_range_m: float = DEFAULT_MIN_RANGE_M,
    baseline_deg: float = CART_BASELINE_DEG,
) -> list[Detection]:
    """Detections on ``chart`` (typically the ISTA chart), strongest first.

    ``reference_chart`` (typically the LS chart; default ``chart``) gives the RSS and, with
    ``noise_std`` (its per-cell noise standard deviation, scalar or (C_R, C_phi)), the
    absolute SNR floor ``min_snr_db``. Without ``noise_std`` there is no absolute floor and an
    empty scene can still yield detections. ``dynamic_range_db`` is negative (-60 dB: keep
    cells within 60 dB of the strongest cell beyond ``min_range_m``).

    Steps: the candidate cells (blind zone, dynamic range, SNR floor, local maxima on the
    possibly circular grid), non-maximum suppression with the separation rule, and the
    detections' eq. (4)/(15) quantities.
    """
    instance("grid", grid, RangeAngleGrid, "a RangeAngleGrid")
    values = _chart(chart, "chart", grid.shape)
    reference = (
        values
        if reference_chart is None
        else _chart(reference_chart, "reference_chart", grid.shape)
    )
    sep_m, sep_deg = _separations(min_separation_m, min_separation_deg)
    _check_max_targets(max_targets)
    dr_db = _dynamic_range_db(dynamic_range_db)
    floor_m = finite("min_range_m", min_range_m, "metres")
    offset_db = finite("rss_offset_db", rss_offset_db, "dB")
    snr_floor_db = finite("min_snr_db", min_snr_db, "dB")
    heading = finite("ue_heading_deg", ue_heading_deg, "degrees")

    magnitude = np.abs(values)
    cell_range = grid.cell_ranges_m(d_ant_m, baseline_deg=baseline_deg)
    if max_targets == 0:
        return []
    found = _candidate_cells(
        magnitude, cell_range, reference, noise_std, grid, floor_m, dr_db, snr_floor_db
    )
    if found is None:
        return []
    cand, snr_db = found
    p_all, q_all = np.unravel_index(cand, grid.shape)
    cand_range = cell_range[p_all, q_all]
    cand_angle = grid.angles_deg[q_all]
    accepted = suppress_non_maxima(
        magnitude[p_all, q_all], cand_range, cand_angle, sep_m, sep_deg, max_targets
    )
    return [
        _detection(
            int(p_all[k]),
            int(q_all[k]),
            float(cand_range[k]),
            float(cand_angle[k]),
            values,
            reference,
            snr_db,
            ue_xy_m,
            heading,
            offset_db,
        )
        for k in accepted
    ]


def _candidate_cells(
    magnitude: np.ndarray,
    cell_range: np.ndarray,
    reference: np.ndarray,
    noise_std: ArrayLike | None,
    grid: RangeAngleGrid,
    floor_m: float,
    dr_db: float,
    snr_floor_db: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Flat indices of the candidate cells and the SNR chart, or None if there is none.

    Candidates: beyond the blind zone ``floor_m``, within ``dr_db`` of the strongest such
    cell, above the SNR floor (with a noise level) and local maxima of the grid.
    """
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(cell_range) & (cell_range >= floor_m) & (magnitude > 0.0)
    if not valid.any():
        return None
    strongest = float(magnitude[valid].max())
    valid &= magnitude >= strongest * 10.0 ** (dr_db / 20.0)
    snr_db = _snr_db(reference, noise_std, grid.shape)
    if noise_std is not None:
        valid &= snr_db >= snr_floor_db
    cand = _local_maxima(magnitude, valid, _grid_is_circular(grid))
    if cand.size == 0:
        return None
    return cand, snr_db


def _dynamic_range_db(dynamic_range_db: float) -> float:
    dr_db = finite("dynamic_range_db", dynamic_range_db, "dB")
    if dr_db > 0.0:
        raise ValueError(
            f"dynamic_range_db is relative to the strongest cell and must be <= 0 dB "
            f"(e.g. -60), got {dr_db}"
        )
    return dr_db


def _separations(min_separation_m: float, min_separation_deg: float) -> tuple[float, float]:
    sep_m = finite("min_separation_m", min_separation_m, "metres")
    sep_deg = finite("min_separation_deg", min_separation_deg, "degrees")
    if sep_m < 0.0 or sep_deg < 0.0:
        raise ValueError(f"minimum separations must be >= 0, got {sep_m} m and {sep_deg} deg")
    return sep_m, sep_deg


def _check_max_targets(max_targets: int) -> None:
    if isinstance(max_targets, bool) or not isinstance(max_targets, int | np.integer):
        raise TypeError(f"max_targets must be an int, got {max_targets!r}")
    if max_targets < 0:
        raise ValueError(f"max_targets must be >= 0, got {max_targets}")


def _snr_db(
    reference: np.ndarray, noise_std: ArrayLike | None, shape: tuple[int, int]
) -> np.ndarray:
    """20 log10(|B_ref| / sigma) per cell (NaN everywhere without a noise level)."""
    snr_db = np.full(shape, np.nan)
    if noise_std is None:
        return snr_db
    sigma = np.broadcast_to(np.asarray(noise_std, dtype=float), shape)
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0.0):
        raise ValueError("noise_std must be positive and finite (a scalar or one per cell)")
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(reference) / sigma)


def _local_maxima(magnitude: np.ndarray, valid: np.ndarray, circular: bool) -> np.ndarray:
    """Flat indices of the valid cells that are maxima of their 3 x 3 neighbourhood (the
    angle axis wrapped on a full circle)."""
    modes = ["nearest", "wrap" if circular else "nearest"]
    local_max = magnitude == maximum_filter(magnitude, size=3, mode=modes)
    return np.flatnonzero(valid & local_max)


def suppress_non_maxima(
    strength: np.ndarray,
    range_m: np.ndarray,
    angle_deg: np.ndarray,
    sep_m: float,
    sep_deg: float,
    max_targets: int,
) -> list[int]:
    """Strongest first: accept, suppress every candidate within sep_m in range *and* sep_deg
    in angle (on the circle), until ``max_targets`` are accepted or none is left."""
    strength = strength.copy()
    accepted: list[int] = []
    while len(accepted) < max_targets:
        k = int(np.argmax(strength))
        if strength[k] <= 0.0:
            break
        accepted.append(k)
        near = (np.abs(range_m - range_m[k]) < sep_m) & (
            np.abs(wrap_angle_deg(angle_deg - angle_deg[k])) < sep_deg
        )
        near[k] = True
        strength[near] = -1.0
    return accepted


def _detection(
    p: int,
    q: int,
    range_m: float,
    angle_deg: float,
    values: np.ndarray,
    reference: np.ndarray,
    snr_db: np.ndarray,
    ue_xy_m: Sequence[float],
    heading_deg: float,
    offset_db: float,
) -> Detection:
    """One accepted cell as a :class:`Detection` (eq. (15) position, RSS of the reference)."""
    x, y = cells_to_xy(range_m, angle_deg, ue_xy_m, heading_deg)
    ref_amp = abs(reference[p, q])
    rss = 20.0 * math.log10(ref_amp) + offset_db if ref_amp > 0.0 else -math.inf
    return Detection(
        range_m=range_m,
        angle_deg=angle_deg,
        global_angle_deg=float(wrap_angle_deg(angle_deg + heading_deg)),
        x=float(x),
        y=float(y),
        rss_db=float(rss),
        snr_db=float(snr_db[p, q]),
        range_index=p,
        angle_index=q,
        amplitude=complex(values[p, q]),
    )


def detections_to_rows(
    location: int,
    detections: Sequence[Detection],
    *,
    angle: Literal["global", "relative"] = "global",
) -> list[dict[str, float | int]]:
    """Rows of ``processed/detections.csv``: location,range_m,angle_deg,x,y,rss_db.

    ``angle_deg`` is by default the *global* bearing from the cart centre (the angle
    measurement phi^UE of the tracking model, eq. (22): atan2(y_SC - y_UE, x_SC - x_UE));
    ``angle="relative"`` writes the chart angle relative to the cart heading instead.
    """
    if isinstance(location, bool) or not isinstance(location, int | np.integer):
        raise TypeError(f"location must be an int (the location index), got {location!r}")
    if angle not in ("global", "relative"):
        raise ValueError(f"angle must be 'global' or 'relative', got {angle!r}")
    rows = []
    for det in detections:
        instance("detections", det, Detection, "Detection objects")
        rows.append(
            {
                "location": int(location),
                "range_m": det.range_m,
                "angle_deg": det.global_angle_deg if angle == "global" else det.angle_deg,
                "x": det.x,
                "y": det.y,
                "rss_db": det.rss_db,
            }
        )
    return rows
