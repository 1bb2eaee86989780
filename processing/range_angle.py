"""Monostatic range-angle charts: the LS chart and the sparse (ISTA / FISTA) chart.

Implements section III and Appendices A-B of ``mmwave-mobile-sensing-and-mapping.txt``
(Baquero Barneto et al., IEEE TVT 2022): for one sensing location the cart scans I
directions phi_i (both horns pointed at phi_i relative to the cart heading) and, for each,
sends M OFDM symbols X_m on N subcarriers. Stacking the demodulated symbols of all
directions column-wise, eq. (12) models

    Y_m = X_m ⊙ C B G + V_m,        Y_m, X_m in C^{N x I},

with the chart B in C^{C_R x C_phi} (reflection coefficient of each range-angle cell), the
frequency-domain range steering matrix C in C^{N x C_R} (eq. (9), (11c)) and the antenna
matrix G in C^{C_phi x I} (eq. (11b), (13c)): G[q, i] = g(phi~_q - phi_i), the two-way TX-RX
pattern (eq. (7)) of a target at chart angle phi~_q seen with the horns pointed at phi_i.

Conventions of this module
--------------------------
* Arrays as a capture gives them: ``Y`` has shape (D, M, N) (direction, OFDM symbol, active
  subcarrier) and ``X`` shape (M, N) (the same symbols sent in every direction) or (D, M, N).
  :func:`coherent_integration` returns Z with the paper's shape (N, I), I = D.
* C uses each subcarrier's baseband offset f_n (``UplinkRadarWaveform.subcarrier_offsets_hz``,
  centred on DC): C[n, p] = exp(-j 2 pi f_n tau_p). Eq. (9) writes n Δf from n = 0; the two
  differ by the per-row phase exp(-j 2 pi f_0 tau_p), which, like the carrier phase
  exp(-j 2 pi f_c tau) of eq. (2), is absorbed in the complex b_{p,q}.
* The chart rows are a uniform grid of *delays* tau~_p (eq. (8) places cells at
  (tau~_p, phi~_q)), so C does not depend on the angle and the Kronecker structure
  Phi_m = diag(x_m)(G^T ⊗ C) of eq. (29) holds exactly. :class:`RangeAngleGrid` labels a
  row with its nominal range c tau~_p / 2 (the range for co-located horns); the physical
  range of cell (p, q) from the cart centre is rho(tau~_p, phi~_q) of eq. (4), see
  :func:`range_from_delay`, and its floor-plan position is eq. (15), :func:`cells_to_xy`.
* Angles are in degrees, counterclockwise, relative to the cart heading (the convention of
  :mod:`instruments.antennas`); the angle grid spans the scan sector, as the paper's charts
  do (Fig. 6: -50..50 deg for a -50..50 deg scan).

The LS chart (eq. (34), the unnumbered final equation (39) of Appendix B)
-------------------------------------------------------------------------
B_LS = (C^H C)^{-1} C^H · (1/M) sum_m X_m^* ⊙ Y_m · G^H (G G^H)^{-1}. At the paper's size the
inverses do not exist: 391 delay cells to 30 m are spaced 0.077 m, a fifth of the 0.39 m
resolution c / (2 N Δf), so C^H C is numerically singular, and G G^H (221 x 221) has rank at
most I = 101. :func:`ls_chart` therefore offers, for each factor,

* ``"matched"`` (default), the matched-filter form the paper derives it from (App. B: "the
  columns of C coincide with those of an N x N DFT matrix ... a normalized IDFT"):
  range compression (sum_n w_n)^{-1} C^H diag(w), the windowed IDFT evaluated exactly at the
  cell delays by a chirp-z transform (Bluestein; identical to the matrix product, computed in
  O((N + C_R) log) per direction). With a rectangular window it *equals* (C^H C)^{-1} C^H
  whenever the delays lie on the DFT grid tau_p = p / (N Δf) (then C^H C = N I). Pattern
  correlation: column q of G^H divided by ||g_q|| max_q' ||g_q'|| (g_q the q-th row of G,
  ||g_q||^2 the diagonal of G G^H). Dividing by ||g_q|| makes it a normalised correlation,
  which by Cauchy-Schwarz peaks exactly at a target's own cell, also near the sector edges;
  the constant max ||g_q'|| calibrates it, so a point target on a cell in the interior of
  the sector (where ||g_q|| is flat) reads back its own b_{p,q}. Towards the edges, seen by
  fewer scan directions, amplitudes read low by ||g_q|| / max ||g_q'|| (about 3 dB at the
  edge cell itself). (Normalising by ||g_q||^2, the diagonal of G G^H, would read back b_{p,q}
  everywhere but pulls peaks within a beamwidth of the edge onto the edge cell.)
* ``"inverse"``: eq. (34) literally, with Moore-Penrose pseudo-inverses (weighted by the
  window when one is given: (C^H W C)^+ C^H W, and G^+ = G^H (G G^H)^{-1} when G has full
  row rank). For QPSK (|x| = 1), C of full column rank and G of full row rank this is
  *exactly* the LS solution Phi^+ y of eq. (33) (Appendix B's step (35) -> (36) is then an
  identity, sum_m diag(|x_m|^2) = M I); for non-constant-modulus symbols it is the law-of-
  large-numbers approximation of (36).

The sparse chart (eq. (14), Algorithm 1)
----------------------------------------
With unit-modulus symbols, (1/M) ||y - Phi b||^2 = ||Z - C B G||_F^2 + kappa with Z the
coherent integration and kappa independent of B, so Algorithm 1's iteration (16) is the
proximal-gradient (ISTA) iteration for

    F(B) = ||Z - C B G||_F^2 + lambda ||B||_1                                    (*)

i.e. eq. (14) divided by M with regularisation M lambda. Every solver here minimises (*),
and :func:`objective` evaluates (*); :func:`objective_eq14` evaluates eq. (14) with an
explicit Phi for small problems (tests). The gradient of the quadratic term is
2 (C^H C B G G^H - C^H Z G^H); it is applied through the C_R x C_R and C_phi x C_phi Gram
matrices, never through Phi (which would be 88 704 M x 86 411 at the paper's size). The
objective history comes for free from the same product: ||Z - CBG||^2 =
||Z||^2 - 2 Re<C^H Z G^H, B> + Re<C^H C B G G^H, B>.

lambda. The paper gives lambda = 0.08 but not the scaling of its data. Here ``lam`` is by
default *relative*: lambda = lam · lambda_max with lambda_max = max |2 C^H Z G^H| the smallest
lambda whose solution of (*) is B = 0 (the optimality condition 0 in ∂F(0)), which makes the
chart independent of the units of Y and of the transmit power. ``lam_scale="absolute"`` takes
``lam`` as lambda itself, in the units of (*). Consequence of the relative reading: a cell
survives only if its back-projection |2 C^H Z G^H| exceeds lambda, so with lam = 0.08 the
sparse chart keeps returns within about 20 log10(1 / 0.08) = 22 dB of the strongest (the
paper's -60 dB dynamic-range test of detection then never binds); a smaller ``lam`` widens
that range at the price of a denser chart and more iterations.

Step size. eta = beta / (lambda_max(C^H C) lambda_max(G G^H)) as in Algorithm 1; the
Lipschitz constant of the gradient of (*) is L = 2 lambda_max(C^H C) lambda_max(G G^H), so
eta = 2 beta / L. ISTA converges for beta in (0, 1) (step below 2/L) and decreases F
monotonically for beta <= 1/2; FISTA (Beck & Teboulle 2009) needs a step <= 1/L, i.e.
beta <= 1/2. The default beta = 1/2 is valid for both, so they are compared at equal steps.

Precision. Everything is float64 except the full-grid continuation of :func:`fista_chart`
(when a chart's support outgrows the working set), which iterates in complex64 and then
polishes in float64 until the float64 stopping rule holds (see ``mixed_precision`` there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.fft as sp_fft
from numpy.typing import ArrayLike

from acquisition.fft_length import fast_fft_length
from instruments.antennas import Antenna, HornAntenna, combined_pattern, wrap_angle_deg
from instruments.checks import finite, finite_array, integer

__all__ = [
    "CART_BASELINE_DEG",
    "SPEED_OF_LIGHT_M_S",
    "RangeAngleGrid",
    "RangeAngleModel",
    "SparseChart",
    "cells_to_xy",
    "coherent_integration",
    "delay_from_range",
    "estimate_noise_variance",
    "explicit_dictionary",
    "fista_chart",
    "ista_chart",
    "lambda_max",
    "ls_chart",
    "ls_noise_std",
    "objective",
    "objective_eq14",
    "pattern_matrix",
    "range_from_delay",
    "range_steering_matrix",
    "range_window",
    "soft_threshold",
    "stack_observations",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0  # exact (SI)

#: Direction of the TX-RX baseline (from RX to TX) relative to the cart heading, in degrees.
#: ``sims.world.cart_antenna_positions`` puts the TX horn on the left (counterclockwise side)
#: and the RX horn on the right, so the baseline points at +90 deg.
CART_BASELINE_DEG = 90.0

RangeCompression = Literal["matched", "inverse"]
PatternCorrelation = Literal["matched", "inverse"]
Window = str | ArrayLike | None

#: Relative change of two uniformly spaced float sequences allowed to still call them uniform.
_UNIFORM_RTOL = 1e-9


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def _complex_array(
    value: ArrayLike, name: str, ndim: Sequence[int], *, check_finite: bool = True
) -> np.ndarray:
    arr = np.asarray(value)
    if not np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_:
        raise TypeError(f"{name} must be a numeric (complex) array, got dtype {arr.dtype}")
    if arr.ndim not in ndim:
        dims = " or ".join(f"{d}-D" for d in ndim)
        raise ValueError(f"{name} must be {dims}, got shape {arr.shape}")
    arr = arr.astype(complex, copy=False)
    if check_finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _check_d_ant(d_ant_m: object) -> float:
    d = finite("d_ant_m", d_ant_m, "metres")
    if d < 0.0:
        raise ValueError(f"d_ant_m is the TX-RX separation and must be >= 0 m, got {d}")
    return d


def _uniform_step(values: np.ndarray) -> float | None:
    """The step of a uniformly spaced sequence, or None if it is not uniform."""
    if values.size < 2:
        return None
    steps = np.diff(values)
    step = float(np.mean(steps))
    if step == 0.0 or np.max(np.abs(steps - step)) > _UNIFORM_RTOL * max(abs(step), 1e-300):
        return None
    return step


# ---------------------------------------------------------------------------------------
# geometry: eq. (4) and eq. (15)
# ---------------------------------------------------------------------------------------


def range_from_delay(
    tau_s: ArrayLike,
    angle_deg: ArrayLike,
    d_ant_m: float,
    *,
    baseline_deg: float = CART_BASELINE_DEG,
) -> np.ndarray:
    """Range from the cart centre of a target with round-trip delay tau at angle phi, eq. (4).

    The TX and RX horns sit d_ant apart with the cart centre midway; a target at round-trip
    path length L = c tau lies on the ellipse with the horns as foci and major axis L, and
    its distance from the centre at angle psi from the baseline is

        rho = sqrt(L^2 - d_ant^2) / (2 sqrt(1 - (d_ant / L)^2 cos^2 psi)).

    The paper writes cos(phi^UE), with phi measured from the baseline. Here ``angle_deg`` is
    relative to the cart heading and psi = angle - ``baseline_deg``; the default baseline of
    mmsense's cart (horns side by side across the heading, TX on the left) is +90 deg, so
    cos psi = sin(angle). ``baseline_deg=0`` gives the paper's expression literally. For
    d_ant = 0 it is rho = c tau / 2. Delays shorter than the direct TX-RX path (L < d_ant)
    have no range and give NaN. Broadcasts ``tau_s`` against ``angle_deg``.
    """
    tau = finite_array("tau_s", tau_s, "seconds")
    phi = finite_array("angle_deg", angle_deg, "degrees")
    d = _check_d_ant(d_ant_m)
    baseline = finite("baseline_deg", baseline_deg, "degrees")
    path_m = SPEED_OF_LIGHT_M_S * tau
    cos_psi = np.cos(np.deg2rad(phi - baseline))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(path_m > 0.0, d / path_m, np.inf)
        rho = np.sqrt(path_m**2 - d**2) / (2.0 * np.sqrt(1.0 - (ratio * cos_psi) ** 2))
    if d == 0.0:
        rho = np.where(path_m >= 0.0, 0.5 * path_m, np.nan)
    return np.where(path_m >= d, rho, np.nan)


def delay_from_range(
    range_m: ArrayLike,
    angle_deg: ArrayLike,
    d_ant_m: float,
    *,
    baseline_deg: float = CART_BASELINE_DEG,
) -> np.ndarray:
    """Round-trip delay tau = (d_TX + d_RX) / c of a target at range rho and angle phi (sec. II-B).

    The exact inverse of :func:`range_from_delay`: the target sits at rho (cos phi, sin phi)
    in the cart frame (heading along +x), the TX horn at +d_ant/2 and the RX horn at -d_ant/2
    along ``baseline_deg``; the delay is the sum of the two leg lengths over c.
    """
    rho = finite_array("range_m", range_m, "metres")
    if np.any(rho < 0.0):
        raise ValueError(f"range_m must be >= 0 m, got minimum {rho.min()}")
    phi = np.deg2rad(finite_array("angle_deg", angle_deg, "degrees"))
    d = _check_d_ant(d_ant_m)
    beta = math.radians(finite("baseline_deg", baseline_deg, "degrees"))
    tx = 0.5 * d * np.array([math.cos(beta), math.sin(beta)])
    px, py = rho * np.cos(phi), rho * np.sin(phi)
    d_tx = np.hypot(px - tx[0], py - tx[1])
    d_rx = np.hypot(px + tx[0], py + tx[1])
    return (d_tx + d_rx) / SPEED_OF_LIGHT_M_S


def cells_to_xy(
    ranges_m: ArrayLike,
    angles_deg: ArrayLike,
    ue_xy_m: Sequence[float] = (0.0, 0.0),
    ue_heading_deg: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Floor-plan coordinates of range-angle points, eq. (15).

    x = x_UE + rho cos(phi~ + phi_OR), y = y_UE + rho sin(phi~ + phi_OR), with rho the range
    from the cart centre (eq. (4), :func:`range_from_delay`), phi~ the angle relative to the
    heading and phi_OR = ``ue_heading_deg`` the cart orientation. Broadcasts.
    """
    rho = finite_array("ranges_m", ranges_m, "metres")
    phi = finite_array("angles_deg", angles_deg, "degrees")
    ue = finite_array("ue_xy_m", ue_xy_m, "metres")
    if ue.shape != (2,):
        raise ValueError(f"ue_xy_m must be one (x, y) point in metres, got shape {ue.shape}")
    heading = finite("ue_heading_deg", ue_heading_deg, "degrees")
    global_rad = np.deg2rad(phi + heading)
    return ue[0] + rho * np.cos(global_rad), ue[1] + rho * np.sin(global_rad)


# ---------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RangeAngleGrid:
    """The C_R x C_phi cells of a chart: uniform delays x uniform angles over the scan sector.

    Row p holds delay tau~_p = p Δtau, Δtau = 2 max_range_m / (c (n_range - 1)), so its
    nominal range c tau~_p / 2 runs 0 .. ``max_range_m`` (:attr:`ranges_m`); the physical
    range of cell (p, q) is :meth:`cell_ranges_m` (eq. (4)). Column q holds the angle
    phi~_q, uniform over ``sector_deg`` (relative to the cart heading, inclusive).
    Paper defaults (sec. VI-A): 30 m, C_R = 391, C_phi = 221, -50..50 deg.
    """

    max_range_m: float = 30.0
    n_range: int = 391
    n_angle: int = 221
    sector_deg: tuple[float, float] = (-50.0, 50.0)

    def __post_init__(self) -> None:
        r = finite("max_range_m", self.max_range_m, "metres")
        if r <= 0.0:
            raise ValueError(f"max_range_m must be > 0 m, got {r}")
        integer("n_range", self.n_range, 2)
        integer("n_angle", self.n_angle, 2)
        sector = finite_array("sector_deg", self.sector_deg, "degrees")
        if sector.shape != (2,) or not sector[0] < sector[1]:
            raise ValueError(
                f"sector_deg must be (low, high) degrees with low < high, got {self.sector_deg}"
            )
        if sector[1] - sector[0] >= 360.0:
            raise ValueError(f"sector_deg must span less than 360 deg, got {self.sector_deg}")
        object.__setattr__(self, "max_range_m", r)
        object.__setattr__(self, "sector_deg", (float(sector[0]), float(sector[1])))

    @cached_property
    def delay_step_s(self) -> float:
        """Δtau between rows."""
        return 2.0 * self.max_range_m / (SPEED_OF_LIGHT_M_S * (self.n_range - 1))

    @cached_property
    def delays_s(self) -> np.ndarray:
        """tau~_p, shape (C_R,)."""
        return np.arange(self.n_range) * self.delay_step_s

    @cached_property
    def ranges_m(self) -> np.ndarray:
        """Nominal range c tau~_p / 2 of each row (the range for co-located horns), (C_R,)."""
        return np.linspace(0.0, self.max_range_m, self.n_range)

    @property
    def range_step_m(self) -> float:
        """Nominal range step c Δtau / 2 (0.077 m at the paper's 391 cells to 30 m)."""
        return self.max_range_m / (self.n_range - 1)

    @cached_property
    def angles_deg(self) -> np.ndarray:
        """phi~_q relative to the cart heading, (C_phi,)."""
        return np.linspace(self.sector_deg[0], self.sector_deg[1], self.n_angle)

    @property
    def angle_step_deg(self) -> float:
        return (self.sector_deg[1] - self.sector_deg[0]) / (self.n_angle - 1)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_range, self.n_angle)

    def delay_index(self, tau_s: ArrayLike) -> np.ndarray:
        """Nearest row of a delay (clipped to the grid)."""
        tau = finite_array("tau_s", tau_s, "seconds")
        return np.clip(np.rint(tau / self.delay_step_s), 0, self.n_range - 1).astype(int)

    def angle_index(self, angle_deg: ArrayLike) -> np.ndarray:
        """Nearest column of an angle relative to the heading (clipped to the sector)."""
        phi = finite_array("angle_deg", angle_deg, "degrees")
        q = np.rint((phi - self.sector_deg[0]) / self.angle_step_deg)
        return np.clip(q, 0, self.n_angle - 1).astype(int)

    def cell_ranges_m(
        self, d_ant_m: float, *, baseline_deg: float = CART_BASELINE_DEG
    ) -> np.ndarray:
        """rho(tau~_p, phi~_q) of eq. (4) for every cell, (C_R, C_phi); NaN below d_ant / c."""
        return range_from_delay(
            self.delays_s[:, None], self.angles_deg[None, :], d_ant_m, baseline_deg=baseline_deg
        )


# ---------------------------------------------------------------------------------------
# the model matrices: C (eq. (9), (11c)) and G (eq. (11b), (13c))
# ---------------------------------------------------------------------------------------


def range_steering_matrix(delays_s: ArrayLike, subcarrier_offsets_hz: ArrayLike) -> np.ndarray:
    """C, shape (N, C_R): C[n, p] = exp(-j 2 pi f_n tau_p), eq. (9) with f_n the offsets."""
    tau = finite_array("delays_s", delays_s, "seconds")
    f = finite_array("subcarrier_offsets_hz", subcarrier_offsets_hz, "Hz")
    if tau.ndim != 1 or f.ndim != 1 or tau.size == 0 or f.size == 0:
        raise ValueError("delays_s and subcarrier_offsets_hz must be non-empty 1-D arrays")
    return np.exp(-2j * np.pi * f[:, None] * tau[None, :])


def pattern_matrix(
    angles_deg: ArrayLike,
    scan_deg: ArrayLike,
    tx_antenna: Antenna | None = None,
    rx_antenna: Antenna | None = None,
) -> np.ndarray:
    """G, shape (C_phi, I): G[q, i] = g(phi~_q - phi_i), the two-way pattern of eq. (7).

    Both horns point at phi_i and are evaluated at the same local angle (far field, eq. (8)
    and :func:`instruments.antennas.combined_pattern`); the default antennas are the paper's
    20 dBi / 17 deg horns (``HornAntenna(20, 17)``).
    """
    phi = finite_array("angles_deg", angles_deg, "degrees")
    scan = finite_array("scan_deg", scan_deg, "degrees")
    if phi.ndim != 1 or scan.ndim != 1 or phi.size == 0 or scan.size == 0:
        raise ValueError("angles_deg and scan_deg must be non-empty 1-D arrays of degrees")
    tx = HornAntenna(20.0, 17.0) if tx_antenna is None else tx_antenna
    rx = HornAntenna(20.0, 17.0) if rx_antenna is None else rx_antenna
    local = wrap_angle_deg(phi[:, None] - scan[None, :])
    return np.asarray(combined_pattern(tx, rx, local), dtype=complex)


#: Above this fraction of occupied chart rows the range Gram product is done by FFT (Toeplitz)
#: rather than on the occupied columns of C^H C: the FFT costs about half a dense product at the
#: paper's 391 rows (measured with bench/range_angle.py), whatever the number of rows occupied.
_TOEPLITZ_ROW_FRACTION = 0.5


def _is_delay_progression(c: np.ndarray) -> bool:
    """Whether C[n, p] = a_n r_n^p with |r_n| = 1 (a uniform delay grid: r_n = exp(-j 2 pi f_n
    dtau)), which makes C^H C Hermitian Toeplitz: sum_n |a_n|^2 r_n^(p' - p)."""
    if c.shape[1] < 2 or np.any(c[:, 0] == 0):
        return False
    ratio = c[:, 1] / c[:, 0]
    scale = np.max(np.abs(c))
    return bool(
        np.allclose(np.abs(ratio), 1.0, rtol=0.0, atol=1e-12)
        and np.max(np.abs(c[:, 1:] - c[:, :-1] * ratio[:, None])) <= 1e-10 * scale
    )


def _toeplitz_from_column(col: np.ndarray) -> np.ndarray:
    """The Hermitian Toeplitz matrix T[p, p'] = col[p - p'] (p >= p'), conj(col[p' - p])."""
    idx = np.arange(col.size)
    diff = idx[:, None] - idx[None, :]
    return np.where(diff >= 0, col[np.abs(diff)], np.conj(col[np.abs(diff)]))


def _toeplitz_spectrum(gram: np.ndarray) -> np.ndarray:
    """FFT of the circulant embedding of a Hermitian Toeplitz matrix.

    T[p, p'] = r[p - p'] with r[k] = T[k, 0] and r[-k] = conj(r[k]); embedded in a circulant
    of length L >= 2 C_R - 1 (an FFT-friendly length), T x is the first C_R entries of the
    circular convolution of the embedding with x zero-padded to L.
    """
    n = gram.shape[0]
    col = gram[:, 0]
    length = fast_fft_length(2 * n - 1)
    circ = np.zeros(length, dtype=complex)
    circ[:n] = col
    circ[length - n + 1 :] = np.conj(col[1:][::-1])
    return sp_fft.fft(circ)


def _toeplitz_apply(spectrum: np.ndarray, x: np.ndarray) -> np.ndarray:
    """T x for every column of x (n, k), T the Toeplitz matrix whose embedding has ``spectrum``."""
    n = x.shape[0]
    f = sp_fft.fft(x, n=spectrum.size, axis=0)
    f *= spectrum[:, None]
    return sp_fft.ifft(f, axis=0, overwrite_x=True)[:n]


@dataclass(frozen=True, eq=False)
class _NormalFactors:
    """C^H C, G G^H, G, G^H and the Toeplitz spectrum of C^H C in one precision: the factors of
    the normal operator H(B) = C^H C B G G^H (:meth:`RangeAngleModel.normal_operator`). The
    products keep the dtype of the factors and of the chart (complex128 or complex64)."""

    gram_range: np.ndarray  # C^H C (C_R, C_R)
    gram_pattern: np.ndarray  # G G^H (C_phi, C_phi)
    pattern: np.ndarray  # G (C_phi, I)
    pattern_adjoint: np.ndarray  # G^H (I, C_phi), contiguous
    range_spectrum: np.ndarray | None  # FFT of the circulant embedding of C^H C, or None

    def apply(self, chart: np.ndarray) -> np.ndarray:
        """H(B) on the rows and columns where B has a non-zero."""
        occupied = chart != 0
        rows = np.flatnonzero(np.any(occupied, axis=1))
        cols = np.flatnonzero(np.any(occupied, axis=0))
        return self.apply_on(chart, rows, cols)

    def apply_on(self, chart: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """H(B) of a chart that is zero off rows x cols (sorted, unique)."""
        out_shape = (self.gram_range.shape[0], self.gram_pattern.shape[1])
        dtype = np.result_type(chart.dtype, self.pattern.dtype)
        if rows.size == 0:
            return np.zeros(out_shape, dtype=dtype)
        n_directions = self.pattern.shape[1]
        toeplitz = (
            self.range_spectrum is not None and rows.size > _TOEPLITZ_ROW_FRACTION * out_shape[0]
        )
        if toeplitz and 2 * n_directions < out_shape[1]:
            # G G^H through its rank-I factors: (C^H C) (B[P, Q] G[Q, :]) G^H, the range
            # product (by FFT) on I columns instead of C_phi: 2 C_R I C_phi products instead of
            # C_R C_phi^2 (36 directions on 221 cells: a third; the paper's 101: 0.91)
            inner = np.zeros((out_shape[0], n_directions), dtype=dtype)
            if cols.size == chart.shape[1]:  # whole rows: a row gather, not an element gather
                inner[rows] = chart[rows] @ self.pattern
            else:
                inner[rows] = chart[np.ix_(rows, cols)] @ self.pattern[cols]
            return _toeplitz_apply(self.range_spectrum, inner) @ self.pattern_adjoint
        if cols.size == chart.shape[1]:
            right = chart[rows] @ self.gram_pattern
        else:
            right = chart[np.ix_(rows, cols)] @ self.gram_pattern[cols]  # B[P, Q] (G G^H)[Q, :]
        if toeplitz:
            full = np.zeros((out_shape[0], out_shape[1]), dtype=dtype)
            full[rows] = right
            return _toeplitz_apply(self.range_spectrum, full)
        return self.gram_range[:, rows] @ right


@dataclass(frozen=True, eq=False)
class RangeAngleModel:
    """C, G and their Gram matrices for one grid, subcarrier set and scan (reuse per location).

    Build with :meth:`build`. ``boresight_gain`` is |g(0)|, the two-way amplitude gain with
    both horns on the target (100 for two 20 dBi horns), used to turn chart amplitudes into
    received signal strength.
    """

    grid: RangeAngleGrid
    subcarrier_offsets_hz: np.ndarray
    scan_deg: np.ndarray
    steering: np.ndarray  # C (N, C_R)
    pattern: np.ndarray  # G (C_phi, I)
    boresight_gain: float
    gram_range: np.ndarray = field(init=False, repr=False)  # C^H C (C_R, C_R)
    gram_pattern: np.ndarray = field(init=False, repr=False)  # G G^H (C_phi, C_phi)
    lmax_range: float = field(init=False)
    lmax_pattern: float = field(init=False)
    # FFT of the circulant embedding of the Toeplitz C^H C, or None when it is not Toeplitz
    _range_spectrum: np.ndarray | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.grid, RangeAngleGrid):
            raise TypeError(f"grid must be a RangeAngleGrid, got {type(self.grid).__name__}")
        c = _complex_array(self.steering, "steering", (2,))
        g = _complex_array(self.pattern, "pattern", (2,))
        offsets = finite_array("subcarrier_offsets_hz", self.subcarrier_offsets_hz, "Hz")
        scan = finite_array("scan_deg", self.scan_deg, "degrees")
        for name, value in (
            ("steering", c),
            ("pattern", g),
            ("subcarrier_offsets_hz", offsets),
            ("scan_deg", scan),
        ):
            object.__setattr__(self, name, value)
        n, c_r = c.shape
        if c_r != self.grid.n_range or self.subcarrier_offsets_hz.shape != (n,):
            raise ValueError(
                f"steering must be (N, C_R) = ({self.subcarrier_offsets_hz.size}, "
                f"{self.grid.n_range}), got {c.shape}"
            )
        if g.shape != (self.grid.n_angle, self.scan_deg.size):
            raise ValueError(
                f"pattern must be (C_phi, I) = ({self.grid.n_angle}, {self.scan_deg.size}), "
                f"got {g.shape}"
            )
        toeplitz = _is_delay_progression(c)
        gram_range = _toeplitz_from_column(c.conj().T @ c[:, 0]) if toeplitz else c.conj().T @ c
        gram_pattern = g @ g.conj().T
        object.__setattr__(self, "gram_range", gram_range)
        object.__setattr__(self, "gram_pattern", gram_pattern)
        object.__setattr__(self, "lmax_range", float(np.linalg.eigvalsh(gram_range)[-1]))
        object.__setattr__(self, "lmax_pattern", float(np.linalg.eigvalsh(gram_pattern)[-1]))
        spectrum = _toeplitz_spectrum(gram_range) if toeplitz else None
        object.__setattr__(self, "_range_spectrum", spectrum)

    @classmethod
    def build(
        cls,
        grid: RangeAngleGrid,
        subcarrier_offsets_hz: ArrayLike,
        scan_deg: ArrayLike,
        tx_antenna: Antenna | None = None,
        rx_antenna: Antenna | None = None,
    ) -> RangeAngleModel:
        """C from the grid delays and the subcarrier offsets, G from the horns and the scan."""
        if not isinstance(grid, RangeAngleGrid):
            raise TypeError(f"grid must be a RangeAngleGrid, got {type(grid).__name__}")
        f = finite_array("subcarrier_offsets_hz", subcarrier_offsets_hz, "Hz")
        scan = finite_array("scan_deg", scan_deg, "degrees")
        tx = HornAntenna(20.0, 17.0) if tx_antenna is None else tx_antenna
        rx = HornAntenna(20.0, 17.0) if rx_antenna is None else rx_antenna
        return cls(
            grid=grid,
            subcarrier_offsets_hz=f,
            scan_deg=scan,
            steering=range_steering_matrix(grid.delays_s, f),
            pattern=pattern_matrix(grid.angles_deg, scan, tx, rx),
            boresight_gain=float(abs(combined_pattern(tx, rx, np.zeros(1))[0])),
        )

    @property
    def n_subcarriers(self) -> int:
        return int(self.subcarrier_offsets_hz.size)

    @property
    def n_directions(self) -> int:
        return int(self.scan_deg.size)

    def step_size(self, beta: float) -> float:
        """eta = beta / (lambda_max(C^H C) lambda_max(G G^H)) of Algorithm 1."""
        return beta / (self.lmax_range * self.lmax_pattern)

    def normal_operator(self, chart: np.ndarray) -> np.ndarray:
        """C^H C B G G^H: the Kronecker-structured normal operator, computed from its structure.

        Only the rows P and columns Q where B has a non-zero take part: H(B) = (C^H C)[:, P]
        (B[P, Q] (G G^H)[Q, :]), O(|P| |Q| C_phi + C_R |P| C_phi) instead of the dense
        O(C_R^2 C_phi + C_R C_phi^2) (a sparse chart has a few rows and columns). When most
        rows are occupied (the LS chart, the first iterations) the range product is done as the
        Toeplitz product it is (C^H C [p, p'] depends on p - p' only on a uniform delay grid,
        whatever the subcarriers): an FFT of length >= 2 C_R - 1 per column. Exact up to
        rounding (float64); equal to ``gram_range @ chart @ gram_pattern``.
        """
        return self._factors.apply(chart)

    def normal_operator_on(
        self, chart: np.ndarray, rows: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        """:meth:`normal_operator` of a chart that is zero off rows x cols (sorted, unique)."""
        return self._factors.apply_on(chart, rows, cols)

    @cached_property
    def _factors(self) -> _NormalFactors:
        """The factors of :meth:`normal_operator` in float64 (G^H made contiguous)."""
        return _NormalFactors(
            self.gram_range,
            self.gram_pattern,
            self.pattern,
            np.ascontiguousarray(self.pattern.conj().T),
            self._range_spectrum,
        )

    @cached_property
    def _factors_single(self) -> _NormalFactors:
        """The same factors rounded to complex64, for the single-precision iterations of
        :func:`fista_chart` (``mixed_precision``); computed once per model, like the float64
        ones, and never used by :meth:`normal_operator`."""
        f = self._factors
        spectrum = f.range_spectrum

        def single(a: np.ndarray) -> np.ndarray:
            return a.astype(np.complex64)

        return _NormalFactors(
            single(f.gram_range),
            single(f.gram_pattern),
            single(f.pattern),
            single(f.pattern_adjoint),
            None if spectrum is None else single(spectrum),
        )

    @cached_property
    def _range_czt(self) -> _ChirpZ | None:
        """The chirp-z plan of :func:`_range_adjoint` (its chirps computed once), or None when
        the subcarriers or the delays are not uniformly spaced."""
        f = self.subcarrier_offsets_hz
        tau = self.grid.delays_s
        df, dtau = _uniform_step(f), _uniform_step(tau)
        if df is None or dtau is None:
            return None
        return _ChirpZ.plan(f, tau, df, dtau)

    def back_projection(self, z: np.ndarray) -> np.ndarray:
        """C^H Z G^H, shape (C_R, C_phi); C^H Z by a chirp-z transform (:func:`_range_adjoint`)."""
        return _range_adjoint(z, self) @ self.pattern.conj().T

    def synthesize(self, chart: np.ndarray) -> np.ndarray:
        """C B G, shape (N, I): the noise-free coherent integration a chart predicts."""
        return self.steering @ chart @ self.pattern

    def check_integration(self, z: ArrayLike, *, check_finite: bool = True) -> np.ndarray:
        """``z`` as a complex (N, I) array, or a ValueError/TypeError naming what is wrong
        (``check_finite=False``: the caller checks a sum over it instead)."""
        arr = _complex_array(z, "z", (2,), check_finite=check_finite)
        if arr.shape != (self.n_subcarriers, self.n_directions):
            raise ValueError(
                f"z must be the coherent integration of shape (N, I) = "
                f"({self.n_subcarriers}, {self.n_directions}), got {arr.shape}"
            )
        return arr

    def check_chart(self, chart: ArrayLike, name: str = "chart") -> np.ndarray:
        """``chart`` as a complex (C_R, C_phi) array, or an error naming what is wrong."""
        arr = _complex_array(chart, name, (2,))
        if arr.shape != self.grid.shape:
            raise ValueError(
                f"{name} must have shape (C_R, C_phi) = {self.grid.shape}, got {arr.shape}"
            )
        return arr


# ---------------------------------------------------------------------------------------
# coherent integration and noise
# ---------------------------------------------------------------------------------------


def _capture_arrays(y: ArrayLike, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """y (D, M, N) and x (1 or D, M, N) as complex arrays; y is checked for finiteness by the
    caller on its (small) result: a non-finite sample makes the sums over it non-finite."""
    ya = _complex_array(y, "y", (3,), check_finite=False)
    xa = _complex_array(x, "x", (2, 3))
    d, m, n = ya.shape
    if xa.ndim == 2:
        xa = xa[None]
    if xa.shape[1:] != (m, n) or xa.shape[0] not in (1, d):
        raise ValueError(
            f"x must be (M, N) = ({m}, {n}) or (D, M, N) = ({d}, {m}, {n}) to match y of "
            f"shape (D, M, N) = {ya.shape}, got {np.shape(x)}"
        )
    return ya, xa


def _check_finite_result(value: np.ndarray) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError("y must be finite (a sample of the capture is NaN or infinite)")


def coherent_integration(y: ArrayLike, x: ArrayLike) -> np.ndarray:
    """Z = (1/M) sum_m X_m^* ⊙ Y_m (eq. (16), (34)), returned with the paper's shape (N, I).

    ``y``: demodulated symbols (D, M, N); ``x``: transmitted symbols (M, N) or (D, M, N).
    One direction at a time (an M x N product that stays in cache, no D x M x N temporary).
    """
    ya, xa = _capture_arrays(y, x)
    d, m, n = ya.shape
    xc = np.conj(xa)
    z = np.empty((d, n), dtype=complex)
    for i in range(d):
        np.einsum("mn,mn->n", xc[i % xc.shape[0]], ya[i], out=z[i])
    z /= m
    _check_finite_result(z)
    return z.T


def estimate_noise_variance(y: ArrayLike, x: ArrayLike) -> float:
    """Variance sigma^2 = E|v_{n,m}|^2 of the additive noise of eq. (1) per resource element.

    The channel is static over the M symbols (the model of eq. (1), (8)), so per resource
    (direction i, subcarrier n) the LS channel h = sum_m x^* y / sum_m |x|^2 explains
    everything but the noise, and the residual y - x h has M - 1 degrees of freedom:
    sigma^2 = sum |y - x h|^2 / (I N (M - 1)), unbiased for white noise whatever the
    targets. Needs M >= 2. Doppler or phase noise inflate it (a conservative floor).
    """
    ya, xa = _capture_arrays(y, x)
    d, m, n = ya.shape
    if m < 2:
        raise ValueError(f"estimating the noise needs M >= 2 OFDM symbols per direction, got {m}")
    power = np.sum(np.abs(xa) ** 2, axis=1)
    if np.any(power == 0.0):
        raise ValueError("x has a subcarrier that is zero in every symbol; cannot estimate noise")
    xc = np.conj(xa)
    total = 0.0
    for i in range(d):  # one direction at a time: no D x M x N temporaries
        k = i % xa.shape[0]
        # |y - x h|^2 = |y|^2 - |x^H y|^2 / |x|^2 per resource (the LS fit is a projection):
        # no residual array; the cancellation costs ~1e-16 of |y|^2, far below the noise
        # at any SNR a receiver has
        projected = np.einsum("mn,mn->n", xc[k], ya[i])
        energy = float(np.vdot(ya[i], ya[i]).real)
        total += energy - float(np.sum((projected.real**2 + projected.imag**2) / power[k]))
    _check_finite_result(np.array(total))
    return max(total, 0.0) / (d * n * (m - 1))


# ---------------------------------------------------------------------------------------
# the LS chart, eq. (34) / (39)
# ---------------------------------------------------------------------------------------


def range_window(window: Window, n: int) -> np.ndarray:
    """Taper over the N subcarriers: "hamming" (the paper's, sec. VI-A), "rectangular"/None,
    or an explicit array of N positive weights."""
    if window is None or (isinstance(window, str) and window == "rectangular"):
        return np.ones(n)
    if isinstance(window, str):
        if window == "hamming":
            return np.hamming(n) if n > 1 else np.ones(1)
        raise ValueError(
            f"window must be 'hamming', 'rectangular', None or an array, got {window!r}"
        )
    w = finite_array("window", window, "(dimensionless weights)")
    if w.shape != (n,) or np.any(w <= 0.0):
        raise ValueError(
            f"window must be {n} positive weights, one per subcarrier, got shape {w.shape}"
        )
    return w


@dataclass(frozen=True, eq=False)
class _ChirpZ:
    """C^H u for uniform subcarriers f_n = f_0 + n df and delays tau_p = tau_0 + p dtau.

    (C^H u)_p = sum_n u_n exp(j 2 pi f_n tau_p) = exp(j 2 pi f_0 tau_p) sum_n u_n
    exp(j 2 pi n df tau_0) exp(j 2 pi theta n p) with theta = df dtau, and by Bluestein's
    n p = (n^2 + p^2 - (p - n)^2) / 2 the last sum is post_p sum_n (u_n pre_n) k_{p - n}:
    a linear convolution with the chirp k_m = exp(-j pi theta m^2), m = 1 - N .. C_R - 1,
    done by FFT at a 5-smooth length >= N + C_R - 1 (no wrap-around reaches the C_R outputs).
    O((N + C_R) log) per column instead of N C_R; float64 throughout (it sets lambda and the
    constant term of every gradient), within 1e-14 of the matrix product.
    """

    n_in: int
    pre: np.ndarray  # (N,)
    kernel_spectrum: np.ndarray  # (L,)
    post: np.ndarray  # (C_R,)

    @classmethod
    def plan(cls, f_hz: np.ndarray, tau_s: np.ndarray, df_hz: float, dtau_s: float) -> _ChirpZ:
        n, k = f_hz.size, tau_s.size
        theta = df_hz * dtau_s
        i_n = np.arange(n, dtype=float)
        i_k = np.arange(k, dtype=float)
        pre = np.exp(2j * np.pi * df_hz * tau_s[0] * i_n + 1j * np.pi * theta * i_n**2)
        m = np.arange(1 - n, k, dtype=float)
        kernel = np.zeros(fast_fft_length(n + k - 1), dtype=complex)
        kernel[: m.size] = np.exp(-1j * np.pi * theta * m**2)
        post = np.exp(1j * np.pi * theta * i_k**2 + 2j * np.pi * f_hz[0] * tau_s)
        return cls(n, pre, sp_fft.fft(kernel), post)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """C^H u, (C_R, k) from (N, k); each column transformed as one contiguous row."""
        n = self.n_in
        rows = np.zeros((u.shape[1], self.kernel_spectrum.size), dtype=complex)
        np.multiply(u.T, self.pre, out=rows[:, :n])
        spectrum = sp_fft.fft(rows, axis=-1, overwrite_x=True)
        spectrum *= self.kernel_spectrum
        conv = sp_fft.ifft(spectrum, axis=-1, overwrite_x=True)
        out = conv[:, n - 1 : n - 1 + self.post.size]
        out *= self.post
        return out.T


def _range_adjoint(u: np.ndarray, model: RangeAngleModel) -> np.ndarray:
    """C^H u, (C_R, k) from (N, k): exactly the matrix product, by a chirp-z transform
    (:class:`_ChirpZ`) when the subcarriers and the delays are uniformly spaced (they are for
    NR and RangeAngleGrid)."""
    plan = model._range_czt
    if plan is None:
        return model.steering.conj().T @ u
    return plan(u)


def _matched_range_compression(z: np.ndarray, model: RangeAngleModel, w: np.ndarray) -> np.ndarray:
    """(sum w)^{-1} C^H diag(w) Z, the windowed IDFT at the cell delays (:func:`_range_adjoint`)."""
    return _range_adjoint(z * w[:, None], model) / np.sum(w)


def _range_operator(
    model: RangeAngleModel, w: np.ndarray, mode: RangeCompression, rcond: float
) -> np.ndarray:
    """The C_R x N range-compression matrix of ``mode`` (for noise and the inverse form)."""
    c = model.steering
    if mode == "matched":
        return c.conj().T * (w / np.sum(w))[None, :]
    sqrt_w = np.sqrt(w)
    return np.linalg.pinv(sqrt_w[:, None] * c, rcond=rcond) * sqrt_w[None, :]


def _pattern_operator(model: RangeAngleModel, mode: PatternCorrelation, rcond: float) -> np.ndarray:
    """The I x C_phi pattern-correlation matrix of ``mode``."""
    g = model.pattern
    if mode == "matched":
        energy = np.real(np.einsum("qi,qi->q", g, g.conj()))
        if np.any(energy <= 0.0):
            raise ValueError("an angle cell has zero pattern energy over the scan; widen the scan")
        return g.conj().T / np.sqrt(energy * energy.max())[None, :]
    return np.linalg.pinv(g, rcond=rcond)


def _check_modes(range_compression: str, pattern_correlation: str) -> None:
    for name, value in (
        ("range_compression", range_compression),
        ("pattern_correlation", pattern_correlation),
    ):
        if value not in ("matched", "inverse"):
            raise ValueError(f"{name} must be 'matched' or 'inverse', got {value!r}")


def ls_chart(
    z: ArrayLike,
    model: RangeAngleModel,
    *,
    window: Window = "hamming",
    range_compression: RangeCompression = "matched",
    pattern_correlation: PatternCorrelation = "matched",
    rcond: float = 1e-10,
) -> np.ndarray:
    """The LS range-angle chart of eq. (34) / (39) from the coherent integration Z (N, I).

    B = R Z P with R the range compression and P the pattern correlation of the chosen modes
    (see the module docstring: ``"matched"`` is the windowed IDFT at the cell delays and the
    normalised pattern correlation; ``"inverse"`` is (C^H W C)^+ C^H W and G^+ with pseudo-inverse
    cut-off ``rcond``). Returns complex (C_R, C_phi); in the matched form a point target on a
    grid cell inside the sector reads back its reflection coefficient b_{p,q}.
    """
    _check_modes(range_compression, pattern_correlation)
    za = model.check_integration(z)
    w = range_window(window, model.n_subcarriers)
    if range_compression == "matched":
        rz = _matched_range_compression(za, model, w)
    else:
        rz = _range_operator(model, w, "inverse", rcond) @ za
    return rz @ _pattern_operator(model, pattern_correlation, rcond)


def ls_noise_std(
    model: RangeAngleModel,
    noise_variance: float,
    x: ArrayLike,
    *,
    window: Window = "hamming",
    range_compression: RangeCompression = "matched",
    pattern_correlation: PatternCorrelation = "matched",
    rcond: float = 1e-10,
) -> np.ndarray:
    """Standard deviation of the noise in each cell of :func:`ls_chart`, (C_R, C_phi).

    The noise of Z = (1/M) sum_m X_m^* ⊙ (X_m ⊙ H + V_m) at (n, i) is white with variance
    s_{n,i} = sigma^2 sum_m |x_{i,m,n}|^2 / M^2 (sigma^2 per RE, :func:`estimate_noise_variance`),
    independent across n and i; B = R Z P is linear, so var B[p, q] = sum_{n,i} |R_pn|^2
    s_{n,i} |P_iq|^2 = (|R|^2 S |P|^2)[p, q], exactly. ``x`` is (M, N) or (D, M, N).
    """
    _check_modes(range_compression, pattern_correlation)
    sigma2 = finite("noise_variance", noise_variance, "(power units of y)^2")
    if sigma2 < 0.0:
        raise ValueError(f"noise_variance must be >= 0, got {sigma2}")
    xa = _complex_array(x, "x", (2, 3))
    if xa.ndim == 2:
        xa = xa[None]
    n, i = model.n_subcarriers, model.n_directions
    if xa.shape[2] != n or xa.shape[0] not in (1, i):
        raise ValueError(f"x must be (M, {n}) or ({i}, M, {n}), got {np.shape(x)}")
    m = xa.shape[1]
    s = sigma2 * np.sum(np.abs(xa) ** 2, axis=1) / m**2  # (1 or I, N)
    s = np.broadcast_to(s, (i, n)).T  # (N, I)
    w = range_window(window, n)
    p2 = np.abs(_pattern_operator(model, pattern_correlation, rcond)) ** 2  # (I, C_phi)
    if range_compression == "matched":
        r2_row = (w / np.sum(w)) ** 2  # every row of |R|^2 is the same
        var = np.broadcast_to((r2_row @ s) @ p2, model.grid.shape)
    else:
        r2 = np.abs(_range_operator(model, w, "inverse", rcond)) ** 2
        var = r2 @ s @ p2
    return np.sqrt(var)


# ---------------------------------------------------------------------------------------
# the sparse chart: objective (14), Algorithm 1 (ISTA) and FISTA
# ---------------------------------------------------------------------------------------


def soft_threshold(chart: np.ndarray, alpha: float) -> np.ndarray:
    """T_alpha of eq. (17) for complex values: (|B| - alpha)_+ sgn(B), sgn(z) = z / |z|."""
    magnitude = np.abs(chart)
    shrink = np.maximum(magnitude - alpha, 0.0)
    np.divide(shrink, magnitude, out=shrink, where=shrink > 0.0)
    return chart * shrink


def lambda_max(z: ArrayLike, model: RangeAngleModel) -> float:
    """max |2 C^H Z G^H|: the smallest lambda for which B = 0 minimises (*) (0 in ∂F(0))."""
    return float(2.0 * np.max(np.abs(model.back_projection(model.check_integration(z)))))


def objective(chart: ArrayLike, z: ArrayLike, model: RangeAngleModel, lam: float) -> float:
    """F(B) = ||Z - C B G||_F^2 + lambda ||B||_1, the objective (*) that ISTA/FISTA minimise.

    Equal to eq. (14) / M with regularisation M lambda, minus a constant, for unit-modulus
    symbols (module docstring; :func:`objective_eq14`). ``lam`` is the absolute lambda.
    Evaluated directly (no Gram-form cancellation).
    """
    b = model.check_chart(chart)
    za = model.check_integration(z)
    lam_abs = finite("lam", lam, "units of the objective")
    residual = za - model.synthesize(b)
    return float(np.sum(np.abs(residual) ** 2) + lam_abs * np.sum(np.abs(b)))


def explicit_dictionary(x: ArrayLike, model: RangeAngleModel) -> np.ndarray:
    """Phi of eq. (31): the stack over m of Phi_m = diag(x_m)(G^T ⊗ C) (eq. (29)).

    Shape (N I M, C_R C_phi), with vec() column-major as in the paper (b = vec(B) stacks the
    columns of B; x_m = vec(X_m) with X_m the N x I matrix of eq. (13b)). For small problems
    only: at the paper's size it would hold 7.7e9 entries.
    """
    xa = _complex_array(x, "x", (2, 3))
    n, i = model.n_subcarriers, model.n_directions
    if xa.ndim == 2:
        xa = np.broadcast_to(xa[None], (i, *xa.shape))
    if xa.shape[0] != i or xa.shape[2] != n:
        raise ValueError(f"x must be (M, {n}) or ({i}, M, {n}), got {np.shape(x)}")
    if n * i * xa.shape[1] * model.grid.n_range * model.grid.n_angle > 50_000_000:
        raise ValueError("explicit_dictionary is for small problems (at most 5e7 entries)")
    kron = np.kron(model.pattern.T, model.steering)  # (N I, C_R C_phi)
    # vec(X_m) of the N x I matrix: column i is direction i -> index i * N + n
    x_vec = np.transpose(xa, (1, 0, 2)).reshape(xa.shape[1], i * n)  # (M, I N)
    return (x_vec[:, :, None] * kron[None]).reshape(-1, kron.shape[1])


def stack_observations(y: ArrayLike) -> np.ndarray:
    """y of eq. (30): [vec(Y_0); ...; vec(Y_{M-1})] from y of shape (D, M, N)."""
    ya = _complex_array(y, "y", (3,))
    return np.transpose(ya, (1, 0, 2)).reshape(-1)


def objective_eq14(b_vec: ArrayLike, y_vec: ArrayLike, phi: np.ndarray, lam: float) -> float:
    """||y - Phi b||_2^2 + lambda ||b||_1, eq. (14), with an explicit dictionary."""
    b = _complex_array(b_vec, "b_vec", (1,))
    y = _complex_array(y_vec, "y_vec", (1,))
    lam_abs = finite("lam", lam, "units of the objective")
    return float(np.sum(np.abs(y - phi @ b) ** 2) + lam_abs * np.sum(np.abs(b)))


@dataclass(frozen=True)
class SparseChart:
    """A solver's result: the chart, what it took and the objective (*) along the way.

    ``objective_history[k]`` is F at the k-th iterate (index 0: the initial chart);
    ``lam`` is the absolute lambda used and ``step`` the step size eta. ``float32_iterations``
    of the ``iterations`` ran in single precision (:func:`fista_chart`'s ``mixed_precision``;
    their entries of the history are F evaluated with single-precision products, every other
    entry, the last one always, is F in float64).
    """

    chart: np.ndarray
    iterations: int
    converged: bool
    objective_history: np.ndarray
    lam: float
    step: float
    float32_iterations: int = 0

    @property
    def final_objective(self) -> float:
        return float(self.objective_history[-1])


class _Problem:
    """Quantities shared by the solvers: Q = C^H Z G^H, ||Z||^2, lambda, eta, the init."""

    def __init__(
        self,
        z: ArrayLike,
        model: RangeAngleModel,
        lam: float,
        lam_scale: str,
        beta: float,
        beta_max: float,
        tol: float,
        max_iter: int,
        init: ArrayLike | None,
    ) -> None:
        if not isinstance(model, RangeAngleModel):
            raise TypeError(f"model must be a RangeAngleModel, got {type(model).__name__}")
        self.model = model
        self.z = model.check_integration(z, check_finite=False)
        self.z_energy = float(np.vdot(self.z, self.z).real)  # non-finite iff a sample is
        if not math.isfinite(self.z_energy):
            raise ValueError("z must be finite")
        beta = finite("beta", beta, None)
        if not 0.0 < beta < 1.0:
            raise ValueError(f"beta must be in (0, 1) (Algorithm 1), got {beta}")
        if beta > beta_max:
            raise ValueError(
                f"beta must be <= {beta_max:g} for FISTA (it needs eta <= 1/L), got {beta}"
            )
        self.tol = finite("tol", tol)
        if self.tol < 0.0:
            raise ValueError(f"tol must be >= 0, got {tol}")
        self.max_iter = integer("max_iter", max_iter, 1)
        lam_value = finite("lam", lam, "(relative) or objective units (absolute)")
        if lam_value < 0.0:
            raise ValueError(f"lam must be >= 0, got {lam_value}")
        self.q = model.back_projection(self.z)
        if lam_scale == "relative":
            self.lam = lam_value * 2.0 * float(np.max(np.abs(self.q)))
        elif lam_scale == "absolute":
            self.lam = lam_value
        else:
            raise ValueError(f"lam_scale must be 'relative' or 'absolute', got {lam_scale!r}")
        self.beta = beta
        self.eta = model.step_size(beta)
        self.init = ls_chart(self.z, model) if init is None else model.check_chart(init, "init")

    def value(self, b: np.ndarray, hb: np.ndarray) -> float:
        """F(B) from the normal-operator product H(B) = C^H C B G G^H (Gram form)."""
        quad = self.z_energy - 2.0 * np.real(np.vdot(self.q, b)) + np.real(np.vdot(b, hb))
        return float(quad + self.lam * np.sum(np.abs(b)))

    def prox_grad(self, b: np.ndarray, hb: np.ndarray) -> np.ndarray:
        """T_{lambda eta}(B - 2 eta (C^H C B G G^H - C^H Z G^H)), eq. (16)."""
        return soft_threshold(b - 2.0 * self.eta * (hb - self.q), self.lam * self.eta)


def _relative_change(new: np.ndarray, old: np.ndarray) -> float:
    delta = new - old
    scale = math.sqrt(np.vdot(old, old).real)
    diff = math.sqrt(np.vdot(delta, delta).real)
    return diff / scale if scale > 0.0 else (0.0 if diff == 0.0 else math.inf)


def ista_chart(
    z: ArrayLike,
    model: RangeAngleModel,
    *,
    lam: float = 0.08,
    lam_scale: Literal["relative", "absolute"] = "relative",
    beta: float = 0.5,
    tol: float = 1e-3,
    max_iter: int = 500,
    init: ArrayLike | None = None,
    target_objective: float | None = None,
) -> SparseChart:
    """Algorithm 1 (ISTA) for the sparse chart: B <- T_{lambda eta}(B - 2 eta C^H[CBG - Z]G^H).

    Initialised with the LS chart (:func:`ls_chart` with its defaults) unless ``init`` is
    given; eta = beta / (lambda_max(C^H C) lambda_max(G G^H)); soft threshold eq. (17). Stops
    when ||B^(k+1) - B^(k)||_F / ||B^(k)||_F < ``tol``, when F drops to ``target_objective``
    (if given), or after ``max_iter`` iterations. One normal-operator product per iteration
    (about 30 ms at the paper's 391 x 221 cells; the oversampled dictionary - cells a fifth of
    the range resolution, 221 angles for 101 directions - makes ISTA slow: about 400
    iterations to tol = 1e-3 there, see ``bench/range_angle.py``; :func:`fista_chart` reaches
    the same objective several times faster).
    """
    prob = _Problem(z, model, lam, lam_scale, beta, 1.0, tol, max_iter, init)
    b = prob.init.copy()
    hb = model.normal_operator(b)
    history = [prob.value(b, hb)]
    converged = False
    iterations = 0
    while iterations < prob.max_iter:
        iterations += 1
        b_new = prob.prox_grad(b, hb)
        change = _relative_change(b_new, b)
        b = b_new
        hb = model.normal_operator(b)
        history.append(prob.value(b, hb))
        if change < prob.tol or (target_objective is not None and history[-1] <= target_objective):
            converged = True
            break
    return SparseChart(b, iterations, converged, np.asarray(history), prob.lam, prob.eta)


def fista_chart(
    z: ArrayLike,
    model: RangeAngleModel,
    *,
    lam: float = 0.08,
    lam_scale: Literal["relative", "absolute"] = "relative",
    beta: float = 0.5,
    tol: float = 1e-3,
    max_iter: int = 500,
    init: ArrayLike | None = None,
    restart: bool = True,
    target_objective: float | None = None,
    working_set: bool = True,
    mixed_precision: bool = True,
) -> SparseChart:
    """FISTA (Beck & Teboulle 2009) for the same objective (*), same step and threshold.

    x_{k+1} = T_{lambda eta}(y_k - 2 eta (C^H C y_k G G^H - C^H Z G^H)),
    t_{k+1} = (1 + sqrt(1 + 4 t_k^2)) / 2, y_{k+1} = x_{k+1} + ((t_k - 1)/t_{k+1})(x_{k+1} - x_k).
    With ``restart`` the momentum is reset (t = 1) whenever F increases (function-value
    adaptive restart, O'Donoghue & Candès 2015), which restores monotone behaviour and linear
    convergence on locally strongly convex problems. The normal operator is linear, so
    H(y_{k+1}) = (1 + mu) H(x_{k+1}) - mu H(x_k): one product per iteration gives both the
    gradient at y and F at x. Needs beta <= 1/2 (step <= 1/L). Stopping rules as ISTA's.

    ``working_set`` (default) runs the same iteration on a working set W of cells, the rest
    held at zero, and grows W with the cells that violate the optimality condition of (*)
    off it (|grad_j| <= lambda where b_j = 0). A sparse chart lives on a few hundred of the
    86 411 cells, so the iteration uses the explicit |W| x |W| normal matrix
    H_W[k, l] = (C^H C)[p_k, p_l] (G G^H)[q_l, q_k] and each full-grid gradient (one per growth
    of W) is a structured product of a sparse chart (:meth:`RangeAngleModel.normal_operator`).
    Every iterate is a chart of the full grid (zero off W), so ``objective_history`` is F
    itself and ``target_objective`` means the same. It stops when the iteration on W meets
    the relative-change rule and no cell off W violates the optimality condition, or on the
    target, or after ``max_iter`` iterations in all. It starts from B = 0 unless ``init`` is
    given (F(0) = ||Z||^2 is far below F(B_LS) when the grid oversamples the resolution, as
    the paper's does: 0.30 against 1.9e4 in ``bench/range_angle.py``); an ``init`` with more
    than 512 non-zero cells, or a W that grows past that, continues on the full grid.
    ``working_set=False`` iterates on the full grid from the LS chart (the reference path).

    ``mixed_precision`` (default) runs that full-grid continuation in single precision and
    then polishes it in float64. In complex64: copies of G, G^H and the Toeplitz spectrum of
    C^H C (cached on the model; :meth:`RangeAngleModel.normal_operator` itself stays float64)
    and of Q = C^H Z G^H, the iterates, their normal-operator products, the proximal step and
    the dot products of F (so the history entries of these iterations are off by about 6e-7
    of F on the paper campaign, where F still drops 2e-4 an iteration at the stop). In
    float64: Q, lambda, eta and ||Z||^2 themselves (computed once from the float64 capture),
    the working-set iterations and the polish. The objective allows it: the stopping rule's
    relative change (1e-3 in the pipeline) is four orders above complex64's 6e-8 rounding,
    and the data are far coarser than that rounding: the sc16 captures are quantised to 3e-5
    of full scale. The single-precision loop stops on the same rule (at a relative change of at
    least 1.2e-4, ``_FLOAT32_TOL_FLOOR``, which rounding alone cannot meet), on the target,
    or early when the objective stalls (an ISTA step from a restart point raises F, which
    exact arithmetic forbids). The polish takes its last step again in float64 from the same
    point (momentum reset, as at a restart) and iterates in float64 until the float64
    stopping rule holds (same ``tol``, same objective (*)), so the result obeys exactly the
    stopping rule of the float64 path, and the last history entry is F in float64;
    ``float32_iterations`` says how many of ``iterations`` ran in single precision. On six
    locations of the paper campaign (``configs/corridor_paper.yaml``, 7 300-9 500 non-zero
    cells) it stopped at the same iteration as the float64 path, F within 1e-7 of it, the
    same detections, in 0.7x the chart time.
    ``mixed_precision=False`` keeps the continuation in float64 throughout (the reference);
    ``working_set=False`` is float64 throughout whatever ``mixed_precision`` says.
    """
    if not isinstance(model, RangeAngleModel):
        raise TypeError(f"model must be a RangeAngleModel, got {type(model).__name__}")
    if init is None and working_set:
        init = np.zeros(model.grid.shape, dtype=complex)
    prob = _Problem(z, model, lam, lam_scale, beta, 0.5, tol, max_iter, init)
    x = prob.init.copy()
    hx = model.normal_operator(x)
    history = [prob.value(x, hx)]
    if working_set:
        return _fista_working_set(prob, x, hx, history, restart, target_objective, mixed_precision)
    state = _fista_loop(
        model.normal_operator, prob.q, x, hx, prob, history, prob.max_iter, restart,
        target_objective, prob.tol, prob.eta,
    )  # fmt: skip
    return SparseChart(
        state.x, state.iterations, state.stopped, np.asarray(history), prob.lam, prob.eta
    )


#: The working set starts with this many cells and at least doubles whenever it grows
#: (a solver setting: it changes how fast the minimum is reached, not which minimum).
_WORKING_SET_START = 64
#: Past this many cells the explicit |W|^2 normal matrix stops paying off: building it costs
#: |W|^2 gathers and products (4 M at 2048), each product on it |W|^2, against about 1.5 M
#: complex products of one structured full-grid product on the paper's grid. On the paper
#: campaign's charts (10 000-27 000 non-zero cells at the noise lambda) stages of 1024 and
#: 2048 cells cost more to build than they saved: 11 locations took 10.4 s of CPU with 2048,
#: 9.3 s with 1024, 7.9 s with 512, 8.3 s with 256 (same minimum within the stopping rule).
_WORKING_SET_MAX = 512
#: The first solves on a working set stop at this relative change (or ``tol`` if larger); it
#: tightens tenfold each time W holds every violator, down to ``tol``.
_WORKING_SET_FIRST_TOL = 1e-2
#: The single-precision iterations of the full-grid continuation stop at this relative change
#: (or ``tol`` if larger): 1000 complex64 roundings (eps 1.19e-7), far above the relative
#: rounding of one iteration (about sqrt(C_phi) eps ~ 2e-6 for the 221-term sums of the
#: pattern products), so float32 rounding alone cannot meet it; a smaller ``tol`` is left to
#: the float64 polish.
_FLOAT32_TOL_FLOOR = 1e3 * float(np.finfo(np.float32).eps)


@dataclass
class _LoopState:
    x: np.ndarray
    hx: np.ndarray
    iterations: int
    stopped: bool  # by the relative-change rule or the target
    hit_target: bool
    stalled: bool = False  # by the stall guard (a step from a restart raised F)
    start: np.ndarray | None = None  # the point y the last step was taken from


def _fista_loop(
    apply_h,
    q: np.ndarray,
    x: np.ndarray,
    hx: np.ndarray,
    prob: _Problem,
    history: list[float],
    budget: int,
    restart: bool,
    target_objective: float | None,
    tol: float,
    eta: float,
    stall_guard: bool = False,
) -> _LoopState:
    """FISTA iterations x -> T(y - 2 eta (H y - q)) from x (momentum reset), appending F.

    Stops when the proximal-gradient step ||x_{k+1} - y_k|| / ||y_k|| drops below ``tol``:
    Algorithm 1's test of the step T(B - 2 eta grad) - B, taken at the point the gradient is
    evaluated (y_k, which is x_k for ISTA). Testing x_{k+1} - x_k instead would measure the
    momentum, which keeps it above 1e-3 for hundreds of iterations on the paper's grid.

    ``stall_guard`` (for iterations in single precision) also stops, with ``stalled``, when a
    step taken from a (re)start point, y = x, raises F: that step is an ISTA step of size
    <= 1/L, which cannot raise F in exact arithmetic (Beck & Teboulle 2009, Lemma 2.3), so
    the objective has stalled at the rounding of the arithmetic, not at the minimum.
    """
    y, hy = x, hx
    t = 1.0
    mu = 0.0
    iterations = 0
    while iterations < budget:
        iterations += 1
        x_new, l1 = _prox_step(y, hy, q, eta, prob.lam * eta)
        hx_new = apply_h(x_new)
        quad = prob.z_energy - 2.0 * np.real(np.vdot(q, x_new)) + np.real(np.vdot(x_new, hx_new))
        value = float(quad + prob.lam * l1)
        change = _relative_change(x_new, y)
        start = y
        if stall_guard and mu == 0.0 and value > history[-1]:
            history.append(value)
            return _LoopState(x_new, hx_new, iterations, False, False, True, start)
        if restart and value > history[-1]:
            t_new, mu = 1.0, 0.0
        else:
            t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            mu = (t - 1.0) / t_new
        if mu == 0.0:  # a (re)start: y is x itself
            y, hy = x_new, hx_new
        else:  # y = x_new + mu (x_new - x), H y = (1 + mu) H x_new - mu H x, in place
            y = x_new - x
            y *= mu
            y += x_new
            hy = hx_new * (1.0 + mu)
            hy -= mu * hx
        x, hx, t = x_new, hx_new, t_new
        history.append(value)
        hit = target_objective is not None and value <= target_objective
        if change < tol or hit:
            return _LoopState(x, hx, iterations, True, hit, False, start)
    return _LoopState(x, hx, iterations, False, False, False, start)


def _prox_step(
    y: np.ndarray, hy: np.ndarray, q: np.ndarray, eta: float, alpha: float
) -> tuple[np.ndarray, float]:
    """(T_alpha(y - 2 eta (H y - q)), its l1 norm): :func:`soft_threshold` of the gradient
    step with one complex and two real temporaries; the l1 norm is the sum of the shrunk
    magnitudes, which the objective needs anyway."""
    x = hy - q
    x *= -2.0 * eta
    x += y
    magnitude = np.abs(x)
    shrink = magnitude - alpha
    np.maximum(shrink, 0.0, out=shrink)
    ratio = np.divide(shrink, magnitude, out=np.zeros_like(shrink), where=shrink > 0.0)
    x *= ratio
    return x, float(np.sum(shrink, dtype=float))


def _fista_working_set(
    prob: _Problem,
    b: np.ndarray,
    hb: np.ndarray,
    history: list[float],
    restart: bool,
    target_objective: float | None,
    mixed_precision: bool,
) -> SparseChart:
    """FISTA on a growing working set of cells (see :func:`fista_chart`)."""
    model = prob.model
    float32_iterations = 0
    n_angle = model.grid.n_angle
    q_flat = prob.q.ravel()
    members = np.flatnonzero(b.ravel())
    tol_w = max(prob.tol, _WORKING_SET_FIRST_TOL)
    iterations = 0
    solved = False  # the last iteration on W met its stopping rule at tol_w
    converged = False
    while True:
        if target_objective is not None and history[-1] <= target_objective:
            converged = True
            break
        grad = np.abs(hb - prob.q).ravel()  # half the gradient's magnitude: |2 x| = 2 |x|
        grad[members] = 0.0
        violators = np.flatnonzero(grad > 0.5 * prob.lam)  # off W, 0 not in the subdifferential
        if violators.size == 0 and members.size == 0:
            converged = True  # the all-zero chart is optimal: lambda empties it
            break
        if violators.size == 0 and solved:
            if tol_w <= prob.tol:
                converged = True
                break
            tol_w = max(prob.tol, 0.1 * tol_w)
        if iterations >= prob.max_iter:
            break
        if violators.size:
            grow = max(_WORKING_SET_START, members.size)
            if violators.size > grow:  # the grow worst: a partition, not a sort (O(n))
                cut = violators.size - grow
                violators = violators[np.argpartition(grad[violators], cut)[cut:]]
            members = np.union1d(members, violators)
        if members.size > _WORKING_SET_MAX:
            state, float32_iterations = _full_grid_continuation(
                prob, b, hb, history, prob.max_iter - iterations, restart, target_objective,
                mixed_precision,
            )  # fmt: skip
            iterations += state.iterations
            b, converged = state.x, state.stopped
            break
        rows, cols = np.divmod(members, n_angle)
        h_w = model.gram_range[np.ix_(rows, rows)] * model.gram_pattern[np.ix_(cols, cols)].T
        # step from the Lipschitz constant of the gradient on W: 2 lambda_max(H_W), bounded by
        # the largest absolute row sum (Gershgorin; within 7-25 % of it on the paper's grid)
        # and by Algorithm 1's bound, so never longer than 1/L on W
        eta_w = max(prob.eta, prob.beta / float(np.max(np.sum(np.abs(h_w), axis=1))))
        x = b.ravel()[members]
        state = _fista_loop(
            h_w.__matmul__, q_flat[members], x, h_w @ x, prob, history,
            prob.max_iter - iterations, restart, target_objective, tol_w, eta_w,
        )  # fmt: skip
        iterations += state.iterations
        solved = state.stopped
        b = np.zeros(model.grid.shape, dtype=complex)
        b.ravel()[members] = state.x
        members = members[state.x != 0]  # cells back at zero return only if they violate
        rows, cols = np.divmod(members, n_angle)
        hb = model.normal_operator_on(b, np.unique(rows), np.unique(cols))
    return SparseChart(
        b, iterations, converged, np.asarray(history), prob.lam, prob.eta, float32_iterations
    )


def _full_grid_continuation(
    prob: _Problem,
    x: np.ndarray,
    hx: np.ndarray,
    history: list[float],
    budget: int,
    restart: bool,
    target_objective: float | None,
    mixed_precision: bool,
) -> tuple[_LoopState, int]:
    """FISTA on the full grid from x (H x given), within ``budget`` iterations; with
    ``mixed_precision`` first in complex64, then polished in float64 (see :func:`fista_chart`).
    Returns the final state (its iterations counting both) and the single-precision count."""
    model = prob.model
    single = 0
    if mixed_precision and budget > 0:
        factors = model._factors_single
        state = _fista_loop(
            factors.apply, prob.q.astype(np.complex64), x.astype(np.complex64),
            hx.astype(np.complex64), prob, history, budget, restart, target_objective,
            max(prob.tol, _FLOAT32_TOL_FLOOR), prob.eta, stall_guard=True,
        )  # fmt: skip
        # the polish: the last single-precision step is taken again in float64 from the same
        # point (exact: every complex64 is a complex128), and the float64 iteration goes on
        # from there until its own stopping rule holds
        single = state.iterations - 1
        budget -= single
        history.pop()
        if single > 0:  # else the step was taken from x itself: keep x in float64
            x = state.start.astype(complex)
            hx = model.normal_operator(x)
    state = _fista_loop(
        model.normal_operator, prob.q, x, hx, prob, history, budget, restart,
        target_objective, prob.tol, prob.eta,
    )  # fmt: skip
    state.iterations += single
    return state, single
