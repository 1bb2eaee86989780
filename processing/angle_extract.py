"""Angle-Extract: AoD/AoA of the propagation paths from the grouped RSRP matrix by successive
cancellation (``angle-based-slam-5g-mmwave.txt`` IV-A, Algorithm 1, eqs. (9)-(12)).

Each path leaves a *support* in the RSRP matrix R (rows: UE beams, i.e. angles of arrival;
columns: BS beams, angles of departure; :mod:`processing.rsrp`): its energy spreads over
neighbouring beams, and the strongest element of the support gives the path's angles. The
paper's Algorithm 1, with R̃ the residual matrix (R̃ = R at the start):

1. while sum_ij R̃(i, j) > ε_re:
2.   l <- l + 1; (r_l, c_l) = the index of the strongest element of R̃;
3.   look up the orientation-compensated dictionary angles of row r_l (AoA, φ̂) and column
     c_l (AoD, θ̂) (eq. (7) plus the array orientations);
4.   S_l <- 1, and grow the support box while the ring around it still adds energy,

         η̃_l = sum_{i=r_l-S_l-1}^{r_l+S_l+1} sum_{j=c_l-S_l-1}^{c_l+S_l+1} R̃(i, j),     (9)
         η_l  = sum_{i=r_l-S_l}^{r_l+S_l}     sum_{j=c_l-S_l}^{c_l+S_l}     R̃(i, j),     (10)

     S_l <- S_l + 1 while (η̃_l - η_l) / η_l > ε_se;
5.   remove the path: R̃ <- R̃ - M_l ⊙ R̃ (11), M_l the 0/1 mask of the box of half length
     S_l around (r_l, c_l) (12).

Details the paper leaves open, decided here:

* R holds RSRP in linear power (mW per RE): the energies η are sums of powers. Unmeasured
  cells (orientation pairs not measured, SSBs missing) hold zero power.
* Boxes are clipped at the matrix edges (indices outside R contribute nothing) and stop
  growing once they cover the whole matrix. Eqs. (9)-(10) are evaluated on the residual R̃,
  which for the first path is R itself (the paper writes R).
* ε_se and ε_re are not given numerically in the paper. ε_se defaults to 0.1 (stop growing
  when the next ring adds less than 10 % of the box's energy). ε_re is absolute (mW) in the
  paper; by default it is taken relative to the matrix, ε_re = 0.05 sum_ij R(i, j), so the
  extraction stops once 95 % of the energy is explained, whatever the link budget. A cap on
  the number of paths and an optional floor on the strongest remaining element (in dBm,
  e.g. a few dB above the noise per RE) guard against extracting noise; the SLAM stage
  tolerates the occasional false alarm or miss (IV-A).

Stop at the noise (an addition to Algorithm 1; ``stop="noise"``, the default when the matrix
carries the noise per RE that the RSRP stage measures on the zero REs of the PSS symbol,
:class:`processing.rsrp.SweepRsrp`). The relative ε_re above stops once 95 % of the energy is
explained, so a wall 13 dB or more under the LOS (less than 5 % of the energy) is never
extracted, however far above the noise it is (on the raytrace suite, walls 16-18 dB under
the LOS were lost this way). With the noise stop there is no energy rule: extraction goes on
while the strongest residual element exceeds the noise per RE of its cell
(:data:`NOISE_STOP_SNR_DB` = 0 dB: above it a cell's RSRP is more signal than noise),
within ``max_paths``; side lobes and duplicates are still cancelled by the fitted footprints
below. A matrix without noise (or ``stop="energy"``) uses ε_re, the paper's rule. Measured
over the eight cached raytrace suite runs (101, 103, 104, 105, 107, 109, 112, 113): median UE
error 0.83 -> 0.56 m, map OSPA 3.27 -> 2.92 m.

With the noise stop a support box also stays inside its peak's orientation block of the
grouped matrix (eqs. (9)-(12) grow it over R, where the last beam of one orientation and the
first of the next are neighbours). The fitted footprints below already cancel a path's
copies in the other orientations; a box grown across the block edge instead zeroes the next
orientation's cells, which are other paths: on the raytrace suite, side-lobe boxes of the LOS
wiped walls 12 dB under it. ``bench/extraction.py`` over the same eight runs: first-order
(point, wall) paths found within 5 deg 39 -> 54 %, extracted paths that match no specular
path 43 -> 33 %; the pipeline's SLAM (1e5 particles), median UE error 0.56 -> 0.49 m, map
OSPA 2.92 -> 2.91 m, 90th percentiles 0.75 -> 1.20 m (room 103: its track comes out
compressed, a scale drift of the angle-only SLAM) and 3.50 -> 3.56 m. With ε_re the boxes
grow as in Algorithm 1, whose energy rule counts on them.

Side lobes (an addition to Algorithm 1). With the default codebook (4 active elements, beams
45 deg of phase apart) a path's gain two beams off its peak is a null and three beams off a
side lobe about 11 dB down. The support box of eqs. (9)-(10) stops growing at that null, so
the side lobes survive eq. (11) and come out as extra "paths" (a cross through the peak's row
and column, beam 4's twin lobe) about as strong as the real NLOS paths (4-8 dB below the LOS,
Fig. 7), so no ε_re or peak floor can separate them. Within one orientation pair's block a
single path's RSRP is separable, R_l(i, j) = P_l G_i(AoA) G_j(AoD), hence
R_l(i, j) = R(i, c_l) R(r_l, j) / R(r_l, c_l) predicts its footprint from its own row and
column. A residual peak no more than ``sidelobe_margin_db`` above the summed footprints of
the paths already reported in its block is cancelled (its box removed by eq. (11)) but not
reported. On the hall dry run this took the extracted paths from 77 to 46 over 10 points
(4 physical paths each) and the BP-SLAM map from 6 VAs (OSPA 3.3 m) to 3 (0.45 m).

Sub-beam angles (beyond the paper; ``angle_method="fit"``, the default). Algorithm 1 reports
the dictionary angle of the strongest cell (``angle_method="dictionary"``, the paper as
written), so every angle sits on the eq. (7) grid, up to half a cell (about 9 deg) from the
path. The beams' patterns are known (eq. (7) and the array model of
:mod:`instruments.codebook`): a single path at global AoA φ and AoD θ gives, in every
measured cell, R(i, j) = P A_i(φ) B_j(θ), with A_i the power gain of row i's UE beam at the
array angle φ - α_i (α_i the row's orientation) and B_j that of column j's BS beam at
θ - α_j. Each path's (φ, θ, P) is the least-squares fit of that model to the cells of its
support box (eqs. (9)-(10)), taken from R minus the model footprints of the paths found
before it (clipped at zero), over the whole grouped matrix:

    (φ̂, θ̂) = argmax (Σ R A B)² / Σ A² B²,   P̂ = Σ R A B / Σ A² B²,

searched within one dictionary cell of each main lobe of the peak's beams (two for the beam
whose progressive phase is 180 deg, which has twin lobes) on a 0.1 deg grid and refined to
0.01 deg. With Gaussian cell errors this is the maximum-likelihood estimate; its covariance
is s² (JᵀJ)⁻¹ (plus the grid's resolution, step² / 12), J the Jacobian of the model in
(P, φ, θ) and s² the residual variance of the fit (RSS / (n - 3), n measured cells), so a
path that the separable one-path model explains badly (two paths in one beam, interference,
noise) gets a wide angle variance, which the SLAM measurement model uses
(:mod:`processing.slam`). After detection every path is refitted twice on R minus all the
other paths' footprints (space-alternating refinement), so a weaker neighbour found later no
longer pulls it. The refit reads, besides the support box, every cell whose UE and BS beams
both hold the path in their main lobe (in front of the array, between the array factor's
first nulls: the beamwidth, no chosen level) and where its footprint is at least the others',
in any orientation block. A box is one orientation's view; a path at the edge of that
orientation's field of view, near endfire, is where the azimuth-cut model fits worst (its
floor and ceiling bounces share its azimuths but not its cone angle), and another
orientation may see it near broadside. A path with its floor and ceiling bounces
(tests/test_angle_fit.py): median angle error 1.06 -> 0.70 deg over 30 directions. On the
eight raytrace suite runs (mean of 3 SLAM seeds at 1e5 particles, with the block-confined
boxes below) the SLAM figures hardly move: median UE error 0.51 -> 0.49 m, 90th percentile
1.03 -> 0.97 m; map OSPA 2.71 -> 2.72 m, 90th percentile 3.61 -> 3.68 m. The fitted footprints also
replace the block-separable side-lobe rule below: they cover the whole grouped matrix, so
the same path seen again through a neighbouring orientation's overlapping beams is
cancelled too. A support of fewer than four cells, or a fit that ends on the edge of its
search window, falls back to the dictionary angle with the variance of a uniform error over
one cell (cell² / 12).

Cancellation by the fitted footprints (an addition to Algorithm 1, with
``angle_method="fit"``). Eq. (11) zeroes a reported path's whole support box. The LOS's box
spans most of its orientation block (half size 3 of 8 beams), so a wall 10 dB under it two or
three beams away in the same block went with it, and what the box left of the LOS's skirt came
out as ghost paths. With fitted angles the model of every path found so far, P A_i(φ) B_j(θ),
is known over the whole matrix: a reported path is cancelled by subtracting the summed
footprints from R (clipped at zero), and only its peak cell is zeroed (so the loop always moves
on). A peak the footprints explain (the side-lobe rule above) still zeroes its box. On
noiseless two-path matrices (tests/test_angle_fit.py, a path 10 dB weaker 20-45 deg away in
both angles) box zeroing missed the weaker path (no report within 1.5 deg) in 6 of 20 draws and
reported 14 ghosts; subtraction finds both in every draw and nothing else. On the eight
raytrace suite runs: first-order paths found within 5 deg 55 -> 67 %; BP-SLAM at 1e5 particles,
mean of 3 seeds, median UE error 0.49 -> 0.35 m, 90th percentile 0.97 -> 0.51 m; map OSPA 2.72
-> 2.95 m, 90th percentile 3.68 -> 3.55 m (more weak paths reach the SLAM, and some become
extra features).

Each detected path reports its global AoD and AoA (degrees, wrapped to (-180, 180]), their
standard deviations, its RSRP (the strongest element, as the paper's Fig. 7 quotes per path)
and the energy of its support.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from instruments.codebook import DftCodebook
from processing.rsrp import RsrpMatrix

__all__ = [
    "ANGLES_CSV_COLUMNS",
    "ANGLE_METHODS",
    "DEFAULT_EPSILON_RE_FRACTION",
    "DEFAULT_EPSILON_SE",
    "DEFAULT_MAX_PATHS",
    "DEFAULT_SIDELOBE_MARGIN_DB",
    "NOISE_STOP_SNR_DB",
    "STOP_RULES",
    "ExtractedPath",
    "PathFit",
    "SupportBox",
    "angle_extract",
    "fit_path_angles",
    "paths_to_rows",
    "successive_cancellation",
]

#: Columns of ``processed/angles.csv`` for bistatic runs (ARCHITECTURE.md, "Run directory").
ANGLES_CSV_COLUMNS: tuple[str, ...] = (
    "ue",
    "step",
    "aod_deg",
    "aoa_deg",
    "rsrp_dbm",
    "aod_std_deg",
    "aoa_std_deg",
)
ANGLE_METHODS: tuple[str, ...] = ("fit", "dictionary")
"""Angle of a path: the fit of the beam patterns ("fit") or Algorithm 1's dictionary angle."""
_COARSE_STEP_DEG = 0.1
_FINE_STEP_DEG = 0.01
_REFIT_PASSES = 2
_OVER_PREDICTION_RATIO = 10.0 ** (3.0 / 10.0)  # the side-lobe margin, 3 dB

DEFAULT_EPSILON_SE = 0.1
"""Rate threshold of the energy a support box ring may still add, ε_se (not in the paper)."""
DEFAULT_EPSILON_RE_FRACTION = 0.05
"""Remaining-energy threshold ε_re as a fraction of the matrix's total energy (not in the paper)."""
STOP_RULES: tuple[str, ...] = ("noise", "energy")
"""Where Angle-Extract stops: at the measured noise ("noise"), or at ε_re ("energy", the paper)."""
NOISE_STOP_SNR_DB = 0.0
"""With the noise stop, a residual peak is a path while its RSRP exceeds the noise per RE."""
DEFAULT_MAX_PATHS = 10
"""Most paths extracted from one matrix."""
DEFAULT_SIDELOBE_MARGIN_DB = 3.0
"""A residual peak at most this far above the side lobes predicted by the paths already found
in its orientation block is cancelled as a side lobe, not reported (module docstring)."""


@dataclass(frozen=True)
class SupportBox:
    """One extracted support: strongest element (row, col), half length S, its energies."""

    row: int
    col: int
    half_size: int
    peak_mw: float
    energy_mw: float
    bounds: Bounds | None = None  # the block the box is clipped to; None: the whole matrix

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """The 0/1 support mask M_l of eq. (12) on a matrix of ``shape`` (clipped box)."""
        m = np.zeros(shape)
        m[self.slices(shape)] = 1.0
        return m

    def slices(self, shape: tuple[int, int]) -> tuple[slice, slice]:
        """The box's rows and columns, clipped to the matrix (and to ``bounds``)."""
        return _box(shape, self.row, self.col, self.half_size, self.bounds)


Bounds = tuple[int, int, int, int]
"""Rows [r0, r1) and columns [c0, c1) a support box is clipped to."""


def _box(
    shape: tuple[int, int], row: int, col: int, half: int, bounds: Bounds | None = None
) -> tuple[slice, slice]:
    r0, r1, c0, c1 = (0, shape[0], 0, shape[1]) if bounds is None else bounds
    return (
        slice(max(row - half, r0), min(row + half + 1, r1)),
        slice(max(col - half, c0), min(col + half + 1, c1)),
    )


def _covers_all(
    shape: tuple[int, int], row: int, col: int, half: int, bounds: Bounds | None = None
) -> bool:
    r0, r1, c0, c1 = (0, shape[0], 0, shape[1]) if bounds is None else bounds
    return row - half <= r0 and col - half <= c0 and row + half >= r1 - 1 and col + half >= c1 - 1


def _block_bounds(
    ue_orientation_deg: np.ndarray, bs_orientation_deg: np.ndarray
) -> Callable[[int, int], Bounds]:
    """For a grouped matrix, a function (row, col) -> the bounds of that cell's orientation
    block: the run of rows with the row's UE orientation and of columns with the column's BS
    orientation."""

    def runs(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(v)
        start = np.concatenate([[0], np.flatnonzero(v[1:] != v[:-1]) + 1])
        stop = np.concatenate([start[1:], [len(v)]])
        lo, hi = np.empty(len(v), int), np.empty(len(v), int)
        for a, b in zip(start, stop, strict=True):
            lo[a:b], hi[a:b] = a, b
        return lo, hi

    (rlo, rhi), (clo, chi) = runs(ue_orientation_deg), runs(bs_orientation_deg)
    return lambda row, col: (int(rlo[row]), int(rhi[row]), int(clo[col]), int(chi[col]))


def _check_positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return v


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if int(value) < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def successive_cancellation(
    power_mw: ArrayLike,
    *,
    epsilon_se: float = DEFAULT_EPSILON_SE,
    epsilon_re_mw: float,
    max_paths: int = DEFAULT_MAX_PATHS,
    min_peak_mw: float | None = None,
    sidelobe_margin_db: float | None = None,
    row_block: ArrayLike | None = None,
    col_block: ArrayLike | None = None,
) -> list[SupportBox]:
    """Algorithm 1 on a matrix of linear powers: the supports in order of detection.

    ``power_mw`` is a 2-D array of non-negative, finite powers (zero where unmeasured).
    Stops when the residual energy is at most ``epsilon_re_mw``, after ``max_paths`` paths,
    or when the strongest residual element is below ``min_peak_mw`` (if given) or zero.
    """
    power = np.asarray(power_mw)
    if power.ndim != 2 or power.size == 0:
        raise ValueError(f"power_mw must be a non-empty 2-D matrix, got shape {power.shape}")
    if power.dtype == np.bool_ or not np.issubdtype(power.dtype, np.number):
        raise TypeError(f"power_mw must be real powers in mW, got dtype {power.dtype}")
    if np.iscomplexobj(power):
        raise TypeError("power_mw must be real powers in mW, got complex values")
    power = power.astype(float)
    if not np.all(np.isfinite(power)) or np.any(power < 0):
        raise ValueError(
            "power_mw must hold finite powers >= 0 (linear mW, zero where unmeasured); "
            "convert dBm with RsrpMatrix.power_mw"
        )
    eps_se = _check_positive("epsilon_se", epsilon_se)
    eps_re = _check_positive("epsilon_re_mw", epsilon_re_mw, allow_zero=True)
    n_max = _check_count("max_paths", max_paths)
    floor = None if min_peak_mw is None else _check_positive("min_peak_mw", min_peak_mw)

    sidelobe = None
    if sidelobe_margin_db is not None:
        margin = _check_positive("sidelobe_margin_db", sidelobe_margin_db, allow_zero=True)
        sidelobe = _SidelobeModel(power, row_block, col_block, 10.0 ** (margin / 10.0))
    return _cancel(power, eps_se, eps_re, n_max, floor, sidelobe)


def _cancel(
    power: np.ndarray,
    eps_se: float,
    eps_re: float,
    n_max: int,
    floor: float | np.ndarray | None,
    sidelobe: _SidelobeModel | _ModelFootprints | None,
    block_of: Callable[[int, int], Bounds] | None = None,
) -> list[SupportBox]:
    """The loop of Algorithm 1 on checked inputs; ``sidelobe`` predicts the known paths;
    ``block_of`` (row, col) -> bounds, if given, keeps each box inside its peak's block."""
    shape: tuple[int, int] = power.shape  # type: ignore[assignment]
    residual = power.copy()
    supports: list[SupportBox] = []
    # with fitted footprints a reported path is cancelled by subtracting what the model of the
    # paths found so far explains, not by zeroing its box (module docstring, "Cancellation");
    # the cells of explained peaks' boxes and the reported peaks stay cancelled
    subtract = isinstance(sidelobe, _ModelFootprints)
    cancelled = np.zeros(shape, dtype=bool)
    while residual.sum() > eps_re and len(supports) < n_max:
        row, col = (int(i) for i in np.unravel_index(np.argmax(residual), shape))
        peak = float(residual[row, col])
        if peak <= 0.0 or (floor is not None and peak < np.broadcast_to(floor, shape)[row, col]):
            break
        bounds = None if block_of is None else block_of(row, col)
        half = 1
        eta = float(residual[_box(shape, row, col, half, bounds)].sum())  # eq. (10)
        while not _covers_all(shape, row, col, half, bounds):
            eta_grown = float(residual[_box(shape, row, col, half + 1, bounds)].sum())  # eq. (9)
            if (eta_grown - eta) / eta <= eps_se:
                break
            half, eta = half + 1, eta_grown
        box_cells = _box(shape, row, col, half, bounds)
        if sidelobe is not None and sidelobe.explains(row, col):
            residual[box_cells] = 0.0  # a side lobe of a path already found: cancelled, not
            cancelled[box_cells] = True  # reported
            continue
        box = SupportBox(row, col, half, peak, eta, bounds)
        supports.append(box)
        if sidelobe is None:
            residual[box_cells] = 0.0  # eqs. (11)-(12): R̃ - M ⊙ R̃
            continue
        sidelobe.add(box)
        if subtract:
            cancelled[row, col] = True
            residual = np.where(cancelled, 0.0, sidelobe.unexplained())  # type: ignore[union-attr]
        else:
            residual[box_cells] = 0.0  # eqs. (11)-(12)
    return supports


class _SidelobeModel:
    """Predicted power of the paths found so far in every cell of their own orientation blocks.

    A single plane-wave path seen through beam codebooks gives, within one orientation pair's
    block, the separable RSRP R_l(i, j) = P_l G_i(AoA_l) G_j(AoD_l) (received power times the
    UE beam gain times the BS beam gain, eqs. (4)-(5) and (8)), so that
    R_l(i, j) = R_l(i, c_l) R_l(r_l, j) / R_l(r_l, c_l): the path's column and row through
    its peak (r_l, c_l) predict its whole footprint, side lobes (about 11 dB down for a
    4-element DFT codebook, three beams off the peak) and beam 4's twin lobe included, with
    no codebook model. A candidate peak that is at most ``ratio`` times the summed footprints
    of the paths already found is one of their side lobes, not a new path.
    """

    def __init__(
        self,
        power: np.ndarray,
        row_block: ArrayLike | None,
        col_block: ArrayLike | None,
        ratio: float,
    ) -> None:
        self._power = power
        self._rows = _block_labels(row_block, power.shape[0], "row_block")
        self._cols = _block_labels(col_block, power.shape[1], "col_block")
        self._ratio = ratio
        self._predicted = np.zeros_like(power)

    def add(self, box: SupportBox) -> None:
        row, col = box.row, box.col
        in_rows = self._rows == self._rows[row]
        in_cols = self._cols == self._cols[col]
        footprint = np.outer(self._power[:, col] * in_rows, self._power[row, :] * in_cols)
        self._predicted += footprint / self._power[row, col]

    def explains(self, row: int, col: int) -> bool:
        return bool(self._power[row, col] <= self._ratio * self._predicted[row, col])


def _block_labels(labels: ArrayLike | None, n: int, name: str) -> np.ndarray:
    if labels is None:
        return np.zeros(n, dtype=int)
    out = np.asarray(labels)
    if out.shape != (n,):
        raise ValueError(f"{name} must hold one block label per matrix {name[:3]}, shape ({n},)")
    return out


@dataclass(frozen=True)
class PathFit:
    """A path's beam-pattern fit: global angles (deg), their standard deviations, power (mW)."""

    aod_deg: float
    aoa_deg: float
    aod_std_deg: float
    aoa_std_deg: float
    power_mw: float
    fitted: bool  # False: the dictionary fallback (module docstring)


class _BeamGains:
    """Power gain of every row's UE beam and every column's BS beam at global angles."""

    def __init__(self, matrix: RsrpMatrix, ue_codebook: DftCodebook, bs_codebook: DftCodebook):
        self.matrix = matrix
        self.ue_cb, self.bs_cb = ue_codebook, bs_codebook
        self.power = matrix.power_mw
        self.measured = matrix.measured
        self.cell_deg = {
            "ue": ue_codebook.dictionary_cell_deg(),
            "bs": bs_codebook.dictionary_cell_deg(),
        }

        self._lobes = {"ue": _lobe_centres_deg(ue_codebook), "bs": _lobe_centres_deg(bs_codebook)}

    def row_lobes_deg(self, row: int) -> np.ndarray:
        """Global AoAs of the main lobe(s) of row ``row``'s UE beam (beam 4 has a twin)."""
        m = self.matrix
        return self._lobes["ue"][int(m.ue_beam[row])] + float(m.ue_orientation_deg[row])

    def col_lobes_deg(self, col: int) -> np.ndarray:
        """Global AoDs of the main lobe(s) of column ``col``'s BS beam."""
        m = self.matrix
        return self._lobes["bs"][int(m.bs_beam[col])] + float(m.bs_orientation_deg[col])

    def rows(self, rows: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
        """A_i(φ) for the rows ``rows`` at global AoAs ``phi_deg``: (len(rows), len(phi))."""
        m = self.matrix
        return _beam_gains(self.ue_cb, m.ue_beam, m.ue_orientation_deg, rows, phi_deg)

    def cols(self, cols: np.ndarray, theta_deg: np.ndarray) -> np.ndarray:
        """B_j(θ) for the columns ``cols`` at global AoDs ``theta_deg``: (len(cols), len(θ))."""
        m = self.matrix
        return _beam_gains(self.bs_cb, m.bs_beam, m.bs_orientation_deg, cols, theta_deg)

    def main_lobe_cells(self, fit: PathFit) -> np.ndarray:
        """(rows, cols) bool: the cells whose UE beam and BS beam both hold the path's angles
        in their main lobe (in front of the array, between the array factor's first nulls,
        |cos a - cos a_b| < 1 / (N d) for N active elements at spacing d wavelengths), in
        any orientation block."""
        m = self.matrix
        rows = _in_main_lobe(self.ue_cb, m.ue_beam, m.ue_orientation_deg, fit.aoa_deg)
        cols = _in_main_lobe(self.bs_cb, m.bs_beam, m.bs_orientation_deg, fit.aod_deg)
        return np.outer(rows, cols)


def _in_main_lobe(
    codebook: DftCodebook, beam: np.ndarray, orientation_deg: np.ndarray, global_deg: float
) -> np.ndarray:
    """Per row (or column): the global angle is in front of that orientation's array and
    within its beam's array-factor main lobe."""
    array_deg = np.mod(global_deg - np.asarray(orientation_deg, dtype=float), 360.0)
    front = (array_deg > 0.0) & (array_deg < 180.0)
    u_beam = np.cos(np.deg2rad(codebook.directions_deg()))[np.asarray(beam, dtype=int)]
    half_width_u = codebook.main_lobe_half_width_u()
    return front & (np.abs(np.cos(np.deg2rad(array_deg)) - u_beam) < half_width_u)


def _beam_gains(
    codebook: DftCodebook,
    beam: np.ndarray,
    orientation_deg: np.ndarray,
    index: np.ndarray,
    global_deg: np.ndarray,
) -> np.ndarray:
    """|pattern|^2 of the beams ``beam[index]``, each turned by its ``orientation_deg``, at the
    global angles ``global_deg``: (len(index), len(global_deg))."""
    out = np.empty((index.size, global_deg.size))
    for k, i in enumerate(index):
        local = global_deg - orientation_deg[i]
        out[k] = np.abs(codebook.pattern(int(beam[i]), local)) ** 2
    return out


def _lobe_centres_deg(codebook: DftCodebook) -> list[np.ndarray]:
    """Per beam, the array angles of its pattern's lobes within 3 dB of its peak.

    One for every beam but the one whose progressive phase is 180 deg (beam 4 of the default
    codebook), which has two equal lobes (:mod:`instruments.codebook`): a path seen at that
    beam's peak may be at either, and the fit searches both.
    """
    grid = np.arange(-180.0, 180.0, _COARSE_STEP_DEG)
    out = []
    for b in range(codebook.n_beams):
        g = np.abs(codebook.pattern(b, grid)) ** 2
        left, right = np.roll(g, 1), np.roll(g, -1)
        peaks = np.flatnonzero((g >= left) & (g > right) & (g >= 0.5 * g.max()))
        out.append(grid[peaks])
    return out


def _window(centre_deg: float, half_deg: float, step_deg: float) -> np.ndarray:
    n = math.ceil(half_deg / step_deg)
    return centre_deg + step_deg * np.arange(-n, n + 1)


def _best(
    data: np.ndarray, weight: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[int, int, float]:
    """Grid indices maximising (Σ R A B)² / Σ A² B² over the cells (weight 1 where measured)."""
    num = a.T @ (data * weight) @ b
    den = (a * a).T @ weight @ (b * b)
    score = np.where(den > 0, num * num / np.where(den > 0, den, 1.0), -np.inf)
    i, j = np.unravel_index(int(np.argmax(score)), score.shape)
    return int(i), int(j), float(num[i, j] / den[i, j]) if den[i, j] > 0 else 0.0


def fit_path_angles(
    residual_mw: np.ndarray,
    measured: np.ndarray,
    support: SupportBox,
    gains: _BeamGains,
    region: np.ndarray | None = None,
) -> PathFit:
    """Fit one path's AoA, AoD and power to its support box (module docstring, "Sub-beam"),
    or to the cells of ``region`` (a bool matrix) and the box."""
    m = gains.matrix
    shape = residual_mw.shape
    rs, cs = support.slices(shape)
    cells = np.zeros(shape, dtype=bool)
    cells[rs, cs] = True
    if region is not None:
        cells |= region
    rows = np.flatnonzero(cells.any(axis=1))
    cols = np.flatnonzero(cells.any(axis=0))
    data = residual_mw[np.ix_(rows, cols)]
    weight = (cells & measured)[np.ix_(rows, cols)].astype(float)
    n = int(weight.sum())
    phi0, theta0 = float(m.aoa_deg[support.row]), float(m.aod_deg[support.col])
    cell_ue, cell_bs = gains.cell_deg["ue"], gains.cell_deg["bs"]
    fallback = PathFit(
        theta0, phi0, cell_bs / math.sqrt(12.0), cell_ue / math.sqrt(12.0), support.peak_mw, False
    )
    if n < 4:
        return fallback
    fits = []
    for phi_c in gains.row_lobes_deg(support.row):
        for theta_c in gains.col_lobes_deg(support.col):
            phi = _window(float(phi_c), cell_ue, _COARSE_STEP_DEG)
            theta = _window(float(theta_c), cell_bs, _COARSE_STEP_DEG)
            i, j, _ = _best(data, weight, gains.rows(rows, phi), gains.cols(cols, theta))
            if i in (0, phi.size - 1) or j in (0, theta.size - 1):
                continue  # the optimum is not inside the window: not this lobe's path
            fit = _refine(float(phi[i]), float(theta[j]), rows, cols, data, weight, gains)
            if fit is not None:
                fits.append(fit)
    if not fits:
        return fallback
    # lobes that explain the support about as well as the best one (twin lobes: equally)
    best_rss = min(f[0] for f in fits)
    finalists = [f for f in fits if f[0] <= 2.0 * best_rss + 1e-12 * float(np.sum(data * data))]
    choice = _front_or_back(finalists, rows, cols, data, weight, support, gains)
    _, phi_hat, theta_hat, power, var_phi, var_theta = choice
    return PathFit(
        float(np.mod(theta_hat + 180.0, 360.0) - 180.0),
        float(np.mod(phi_hat + 180.0, 360.0) - 180.0),
        math.sqrt(max(var_theta, 0.0)),
        math.sqrt(max(var_phi, 0.0)),
        power,
        True,
    )


_Fit = tuple[float, float, float, float, float, float]  # rss, φ, θ, P, var φ, var θ


def _refine(
    phi0: float,
    theta0: float,
    rows: np.ndarray,
    cols: np.ndarray,
    data: np.ndarray,
    weight: np.ndarray,
    gains: _BeamGains,
) -> _Fit | None:
    """Fine-grid least squares around a coarse optimum, with its covariance s² (JᵀJ)⁻¹."""
    n = int(weight.sum())
    phi = _window(phi0, 2 * _COARSE_STEP_DEG, _FINE_STEP_DEG)
    theta = _window(theta0, 2 * _COARSE_STEP_DEG, _FINE_STEP_DEG)
    a_fine, b_fine = gains.rows(rows, phi), gains.cols(cols, theta)
    i, j, power = _best(data, weight, a_fine, b_fine)
    i = min(max(i, 1), phi.size - 2)
    j = min(max(j, 1), theta.size - 2)
    a, b = a_fine[:, i], b_fine[:, j]
    da = (a_fine[:, i + 1] - a_fine[:, i - 1]) / (2 * _FINE_STEP_DEG)  # per degree
    db = (b_fine[:, j + 1] - b_fine[:, j - 1]) / (2 * _FINE_STEP_DEG)
    resid = (data - power * np.outer(a, b)) * weight
    jac = np.stack([np.outer(a, b), power * np.outer(da, b), power * np.outer(a, db)], axis=-1)[
        weight > 0
    ]
    rss = float(np.sum(resid * resid))
    s2 = rss / (n - 3) if n > 3 else 0.0
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return None
    grid_var = _FINE_STEP_DEG**2 / 12.0  # the search grid's own resolution
    var_phi, var_theta = float(cov[1, 1]) + grid_var, float(cov[2, 2]) + grid_var
    if not (math.isfinite(var_phi) and math.isfinite(var_theta)) or power <= 0:
        return None
    return rss, float(phi[i]), float(theta[j]), power, var_phi, var_theta


def _front_or_back(
    fits: list[_Fit],
    rows: np.ndarray,
    cols: np.ndarray,
    data: np.ndarray,
    weight: np.ndarray,
    support: SupportBox,
    gains: _BeamGains,
) -> _Fit:
    """Resolve the twin-lobe and front/back ambiguities of the linear arrays: of the fits
    (one per lobe that explains the support) and their mirror images, the one whose footprint
    over the whole matrix over-predicts the measured RSRP least.

    A ULA's array factor depends on cos(array angle) only, so a path behind the array
    (array angle -a) gives the support the same shape as one in front (a), about 20 dB
    weaker (the element's back lobe); the beam whose progressive phase is 180 deg has two
    equal lobes. Within its support the hypotheses cannot be told apart; the other
    orientations' blocks can: a wrong one puts the path in front of some other measured
    orientation, where the model then predicts more power than was received. Each hypothesis
    (each angle as fitted or mirrored about its array's axis) gets its least-squares power on
    the support, and the one with the smallest sum of squared over-predictions,
    max(P A_i B_j - g R_ij, 0), over all measured cells wins; ties keep the first (front)
    one. g is the side-lobe margin (3 dB): a model within it of the measurement is no
    evidence against the hypothesis (interference, noise), so with a single orientation pair,
    where front and back predict the same block, the front is kept.
    """
    m = gains.matrix
    alpha_ue = float(m.ue_orientation_deg[support.row])
    alpha_bs = float(m.bs_orientation_deg[support.col])
    all_rows = np.arange(m.shape[0])
    all_cols = np.arange(m.shape[1])
    best: tuple[float, _Fit] | None = None
    for fit in fits:
        rss, phi_f, theta_f, _, var_phi, var_theta = fit
        for phi in (phi_f, 2.0 * alpha_ue - phi_f):
            a_all = gains.rows(all_rows, np.array([phi]))[:, 0]
            for theta in (theta_f, 2.0 * alpha_bs - theta_f):
                b_all = gains.cols(all_cols, np.array([theta]))[:, 0]
                model = np.outer(a_all[rows], b_all[cols])
                den = float(np.sum(model * model * weight))
                if den <= 0:
                    continue
                power = float(np.sum(data * model * weight)) / den
                predicted = power * np.outer(a_all, b_all)
                over = np.clip(predicted - _OVER_PREDICTION_RATIO * gains.power, 0.0, None)
                penalty = float(np.sum((over * gains.measured) ** 2))
                if best is None or penalty < best[0]:
                    best = (penalty, (rss, phi, theta, power, var_phi, var_theta))
    return fits[0] if best is None else best[1]


def _footprint(gains: _BeamGains, fit: PathFit, measured: np.ndarray) -> np.ndarray:
    """P A_i(φ) B_j(θ) of a fitted path over the whole matrix (zero where unmeasured)."""
    rows = np.arange(measured.shape[0])
    cols = np.arange(measured.shape[1])
    a = gains.rows(rows, np.array([fit.aoa_deg]))[:, 0]
    b = gains.cols(cols, np.array([fit.aod_deg]))[:, 0]
    return fit.power_mw * np.outer(a, b) * measured


@dataclass(frozen=True)
class ExtractedPath:
    """One path found by Angle-Extract: global AoD/AoA and RSRP, with where it was found."""

    aod_deg: float
    aoa_deg: float
    rsrp_dbm: float  # strongest element of the support
    support_rsrp_dbm: float  # energy of the whole support box
    aod_std_deg: float  # standard deviation of the AoD (fit, or the dictionary's cell)
    aoa_std_deg: float
    row: int
    col: int
    half_size: int
    ue_beam: int
    bs_beam: int
    ue_orientation_deg: float
    bs_orientation_deg: float


def _to_dbm(power_mw: float) -> float:
    return 10.0 * math.log10(power_mw) if power_mw > 0 else -math.inf


class _ModelFootprints:
    """Side lobes and duplicates predicted by the fitted beam patterns of the paths found so far.

    The fitted model P A_i(φ) B_j(θ) of each path found (module docstring, "Sub-beam") covers
    the whole grouped matrix: side lobes in its own orientation block, and the same path seen
    through a neighbouring orientation whose beams overlap. A candidate peak at most ``ratio``
    times the summed footprints is cancelled, not reported, as in :class:`_SidelobeModel`.
    A path whose fit fell back to the dictionary angle predicts its footprint in its own block
    by the separable rule of :class:`_SidelobeModel`.
    """

    def __init__(
        self, power: np.ndarray, measured: np.ndarray, gains: _BeamGains, ratio: float
    ) -> None:
        self._power = power
        self._measured = measured
        self._gains = gains
        self._ratio = ratio
        self.boxes: list[SupportBox] = []
        self.fits: list[PathFit] = []
        self._prints: list[np.ndarray] = []
        self._explained = np.zeros_like(power)  # the sum of _prints, kept as paths are added

    def _print_of(self, box: SupportBox, fit: PathFit) -> np.ndarray:
        if fit.fitted:
            return _footprint(self._gains, fit, self._measured)
        sep = _SidelobeModel(
            self._power,
            self._gains.matrix.ue_orientation_deg,
            self._gains.matrix.bs_orientation_deg,
            1.0,
        )
        sep.add(box)
        return sep._predicted

    def add(self, box: SupportBox) -> None:
        fit = fit_path_angles(self.unexplained(), self._measured, box, self._gains)
        self.boxes.append(box)
        self.fits.append(fit)
        self._prints.append(self._print_of(box, fit))
        self._explained = self._explained + self._prints[-1]

    def unexplained(self) -> np.ndarray:
        """R minus the summed footprints of the paths found so far, clipped at zero."""
        return np.clip(self._power - self._explained, 0.0, None)

    def explains(self, row: int, col: int) -> bool:
        return bool(self._power[row, col] <= self._ratio * self._explained[row, col])

    def refine(self, passes: int) -> list[PathFit]:
        """Refit each path on R minus all the others' latest footprints, ``passes`` times.

        Space-alternating refinement of the joint least-squares fit: a weaker neighbour's
        skirt, not yet known when a path was first fitted, no longer pulls its angles. A
        fitted path is refitted on every cell where both beams hold it in their main lobe
        and its footprint is at least the others' (any orientation block), not only its
        support box: a path seen at the edge of one orientation's field of view is then
        also fitted where another orientation sees it nearer broadside.
        """
        for _ in range(passes):
            total = sum(self._prints, np.zeros_like(self._power))
            for k, box in enumerate(self.boxes):
                others = total - self._prints[k]
                residual = np.clip(self._power - others, 0.0, None)
                fit = None
                if self.fits[k].fitted:
                    region = self._gains.main_lobe_cells(self.fits[k])
                    region &= (self._prints[k] >= others) & self._measured
                    fit = fit_path_angles(residual, self._measured, box, self._gains, region)
                if fit is None or not fit.fitted:
                    fit = fit_path_angles(residual, self._measured, box, self._gains)
                new = self._print_of(box, fit)
                total += new - self._prints[k]
                self.fits[k], self._prints[k] = fit, new
            self._explained = total
        return self.fits


def angle_extract(
    matrix: RsrpMatrix,
    *,
    epsilon_se: float = DEFAULT_EPSILON_SE,
    epsilon_re_mw: float | None = None,
    epsilon_re_fraction: float = DEFAULT_EPSILON_RE_FRACTION,
    max_paths: int = DEFAULT_MAX_PATHS,
    min_peak_rsrp_dbm: float | None = None,
    sidelobe_margin_db: float | None = DEFAULT_SIDELOBE_MARGIN_DB,
    angle_method: str = "fit",
    ue_codebook: DftCodebook | None = None,
    bs_codebook: DftCodebook | None = None,
    stop: str = "noise",
) -> list[ExtractedPath]:
    """Angle-Extract (Algorithm 1) on an RSRP matrix: z_t of eq. (6) with each path's RSRP.

    ``matrix`` is one orientation pair's :func:`processing.rsrp.rsrp_matrix` or the grouped
    :func:`processing.rsrp.group_rsrp_matrices`. ``epsilon_re_mw`` is the paper's absolute
    remaining-energy threshold; without it ``epsilon_re_fraction`` of the matrix's total
    energy is used. ``min_peak_rsrp_dbm`` optionally stops at a residual peak below it.
    ``angle_method`` "fit" (default) fits the codebooks' beam patterns to each support
    (module docstring; ``ue_codebook``/``bs_codebook`` default to :class:`DftCodebook`, and
    must be the ones the matrix was measured with); "dictionary" reports the
    orientation-compensated dictionary angles of the strongest cell (Algorithm 1 as written),
    with the standard deviation of a uniform error over one dictionary cell. ``stop``
    "noise" (default) stops at the measured noise when the matrix carries it (module
    docstring, "Stop"), else, as "energy", at ε_re.
    """
    if not isinstance(matrix, RsrpMatrix):
        raise TypeError(f"matrix must be a processing.rsrp.RsrpMatrix, got {type(matrix).__name__}")
    if angle_method not in ANGLE_METHODS:
        raise ValueError(f"angle_method must be one of {ANGLE_METHODS}, got {angle_method!r}")
    ue_cb = DftCodebook() if ue_codebook is None else ue_codebook
    bs_cb = DftCodebook() if bs_codebook is None else bs_codebook
    for name, cb in (("ue_codebook", ue_cb), ("bs_codebook", bs_cb)):
        if not isinstance(cb, DftCodebook):
            raise TypeError(f"{name} must be an instruments.codebook.DftCodebook, got {cb!r}")
    if stop not in STOP_RULES:
        raise ValueError(f"stop must be one of {STOP_RULES}, got {stop!r}")
    power = matrix.power_mw
    floor = _peak_floor_mw(min_peak_rsrp_dbm)
    noise_stop = stop == "noise" and matrix.noise_dbm_per_re is not None
    if noise_stop:
        threshold = 0.0  # no energy rule: every path above the noise is extracted
        floor = _noise_floor_mw(matrix.noise_dbm_per_re, floor)
    else:
        threshold = _remaining_energy_mw(power, epsilon_re_mw, epsilon_re_fraction)
    gains = _BeamGains(matrix, ue_cb, bs_cb)
    if angle_method == "fit":
        eps_se = _check_positive("epsilon_se", epsilon_se)
        n_max = _check_count("max_paths", max_paths)
        ratio = 0.0  # no margin: nothing is explained, every peak is reported
        if sidelobe_margin_db is not None:
            margin = _check_positive("sidelobe_margin_db", sidelobe_margin_db, allow_zero=True)
            ratio = 10.0 ** (margin / 10.0)
        model = _ModelFootprints(power, matrix.measured, gains, ratio)
        # with the noise stop, boxes stay in their orientation block: the fitted footprints,
        # not box growth, cancel the path's copies in other blocks (module docstring, "Stop")
        block_of = None
        if noise_stop:
            block_of = _block_bounds(matrix.ue_orientation_deg, matrix.bs_orientation_deg)
        supports = _cancel(power, eps_se, threshold, n_max, floor, model, block_of)
        fits = model.refine(_REFIT_PASSES)
    else:
        supports = successive_cancellation(
            power,
            epsilon_se=epsilon_se,
            epsilon_re_mw=threshold,
            max_paths=max_paths,
            min_peak_mw=floor,
            sidelobe_margin_db=sidelobe_margin_db,
            row_block=matrix.ue_orientation_deg,
            col_block=matrix.bs_orientation_deg,
        )
        fits = [_dictionary_fit(matrix, gains, s) for s in supports]
    out = [_extracted_path(matrix, s, fits[k]) for k, s in enumerate(supports)]
    return _one_per_resolution_cell(out, gains.cell_deg["bs"], gains.cell_deg["ue"])


def _remaining_energy_mw(
    power: np.ndarray, epsilon_re_mw: float | None, epsilon_re_fraction: float
) -> float:
    """The remaining-energy threshold: ``epsilon_re_mw``, or that fraction of the total energy."""
    if epsilon_re_mw is None:
        fraction = _check_positive("epsilon_re_fraction", epsilon_re_fraction)
        if fraction >= 1.0:
            raise ValueError(f"epsilon_re_fraction must be in (0, 1), got {epsilon_re_fraction}")
        return fraction * float(power.sum())
    return _check_positive("epsilon_re_mw", epsilon_re_mw, allow_zero=True)


def _peak_floor_mw(min_peak_rsrp_dbm: float | None) -> float | None:
    """``min_peak_rsrp_dbm`` in mW (None: no floor), checked to be a finite number."""
    if min_peak_rsrp_dbm is None:
        return None
    if isinstance(min_peak_rsrp_dbm, bool) or not isinstance(
        min_peak_rsrp_dbm, int | float | np.integer | np.floating
    ):
        raise TypeError(f"min_peak_rsrp_dbm must be a number in dBm, got {min_peak_rsrp_dbm!r}")
    if not math.isfinite(float(min_peak_rsrp_dbm)):
        raise ValueError(f"min_peak_rsrp_dbm must be finite, got {min_peak_rsrp_dbm!r}")
    return 10.0 ** (float(min_peak_rsrp_dbm) / 10.0)


def _noise_floor_mw(noise_dbm_per_re: np.ndarray, floor_mw: float | None) -> np.ndarray:
    """Per cell, the smallest peak still extracted: the noise per RE times the detection SNR
    (:data:`NOISE_STOP_SNR_DB`), and at least ``floor_mw``; where no noise was measured
    (unmeasured cells, zero power) nothing is added."""
    with np.errstate(invalid="ignore"):
        noise_mw = np.where(
            np.isfinite(noise_dbm_per_re), 10.0 ** ((noise_dbm_per_re + NOISE_STOP_SNR_DB) / 10), 0
        )
    return noise_mw if floor_mw is None else np.maximum(noise_mw, floor_mw)


def _dictionary_fit(matrix: RsrpMatrix, gains: _BeamGains, s: SupportBox) -> PathFit:
    """The dictionary angles of a support's strongest cell, with a uniform error over one cell."""
    cell_bs, cell_ue = gains.cell_deg["bs"], gains.cell_deg["ue"]
    return PathFit(
        float(matrix.aod_deg[s.col]),
        float(matrix.aoa_deg[s.row]),
        cell_bs / math.sqrt(12.0),
        cell_ue / math.sqrt(12.0),
        s.peak_mw,
        False,
    )


def _extracted_path(matrix: RsrpMatrix, s: SupportBox, fit: PathFit) -> ExtractedPath:
    """The reported path of support ``s`` with angles ``fit``, its beams and orientations."""
    return ExtractedPath(
        aod_deg=fit.aod_deg,
        aoa_deg=fit.aoa_deg,
        rsrp_dbm=_to_dbm(s.peak_mw),
        support_rsrp_dbm=_to_dbm(s.energy_mw),
        aod_std_deg=fit.aod_std_deg,
        aoa_std_deg=fit.aoa_std_deg,
        row=s.row,
        col=s.col,
        half_size=s.half_size,
        ue_beam=int(matrix.ue_beam[s.row]),
        bs_beam=int(matrix.bs_beam[s.col]),
        ue_orientation_deg=float(matrix.ue_orientation_deg[s.row]),
        bs_orientation_deg=float(matrix.bs_orientation_deg[s.col]),
    )


def _one_per_resolution_cell(
    paths: list[ExtractedPath], cell_bs_deg: float, cell_ue_deg: float
) -> list[ExtractedPath]:
    """Paths in extraction order, without those within one dictionary cell of an earlier
    (stronger) one in both AoD and AoA.

    The codebooks resolve angles no finer than their dictionary cells (eq. (7)): two reports
    that close in both angles are one path, e.g. the same path seen again through the
    overlapping edge beams of a neighbouring orientation with a footprint the model leaves
    over, or the skirt of a strong path fitted a few degrees off it. Reported twice, it would
    reach the SLAM as two measurements of one feature and start a false VA beside the true
    one (or beside the PA).
    """
    kept: list[ExtractedPath] = []
    for p in paths:
        if not any(
            abs(_wrap_deg(p.aod_deg - q.aod_deg)) < cell_bs_deg
            and abs(_wrap_deg(p.aoa_deg - q.aoa_deg)) < cell_ue_deg
            for q in kept
        ):
            kept.append(p)
    return kept


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def paths_to_rows(paths: Iterable[ExtractedPath], *, ue: str, step: int) -> list[dict[str, Any]]:
    """Rows of ``processed/angles.csv`` (:data:`ANGLES_CSV_COLUMNS`) for one UE and step."""
    if not isinstance(ue, str) or not ue:
        raise ValueError(f"ue must be a non-empty UE name, got {ue!r}")
    if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
        raise ValueError(f"step must be an integer >= 0, got {step!r}")
    rows = []
    for p in paths:
        if not isinstance(p, ExtractedPath):
            raise TypeError(f"paths must hold ExtractedPath, got {type(p).__name__}")
        rows.append(
            {
                "ue": ue,
                "step": int(step),
                "aod_deg": p.aod_deg,
                "aoa_deg": p.aoa_deg,
                "rsrp_dbm": p.rsrp_dbm,
                "aod_std_deg": p.aod_std_deg,
                "aoa_std_deg": p.aoa_std_deg,
            }
        )
    return rows
