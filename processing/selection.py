"""Measurement selection for monostatic mapping (mmwave-mobile-sensing-and-mapping, sec. IV-B).

Before tracking, the detections of each sensing location l are screened for single
interactions (a first-order specular reflection or one diffuse/point scattering), the ones the
scatterer state model of sec. IV-A describes; multi-bounce paths appear at ghost positions with
a different apparent mobility and are removed. The paper uses the RSS of each detection k and
two path-loss hypotheses in dB, eq. (18):

    H0 (single interaction):  RSS_lk = beta  - 20 log10(d_lk)           + n0,  n0 ~ N(0, s0^2)
    H1 (higher order):        RSS_lk = beta' - 10 alpha' log10(d_lk)    + n1,  n1 ~ N(0, s1^2)

with d_lk the measured distance from the cart (the range rho of eq. (4)), the path-loss exponent
fixed to 2 under H0 (20 dB per decade: a specular reflection is free-space propagation from the
image of the TX, over the unfolded length 2 d; a point scatterer follows the radar equation,
eq. (2), at 40 dB per decade, but the paper uses the one H0 line for every single interaction),
beta, beta', alpha' unknown and the deviations
s0 = sigma_H0 = 2 dB, s1 = sigma_H1 = 10 dB design parameters (sec. VI-B). With the prior
p_prior(H0) = 0.5 the RSS values are a two-component Gaussian mixture whose means are lines in
log10 d, and the parameters are estimated by expectation-maximisation (EM, Dempster, Laird &
Rubin 1977, the paper's [55]):

* E-step: posterior of H0 for each measurement,
  p_post = p_prior N(RSS; mu0, s0^2) / (p_prior N(RSS; mu0, s0^2) + (1 - p_prior) N(RSS; mu1,
  s1^2)), mu0 = beta - 20 log10 d, mu1 = beta' - 10 alpha' log10 d (evaluated in the log domain);
* M-step: with the variances and the prior fixed, maximising the expected complete-data
  log-likelihood is a weighted least-squares fit of each line:
  beta = sum_k r_k (RSS_k + 20 log10 d_k) / sum_k r_k  (r_k = p_post), and (beta', alpha') the
  weighted LS fit of RSS_k = beta' - 10 alpha' log10 d_k with weights 1 - r_k.

The estimation is recursive over locations (sec. IV-B: "using the pathloss parameter estimates
from previous time steps as initial estimates for the following time step"): at location l, EM
starts from the estimate of location l - 1. The data EM runs on at location l are, by default,
all measurements seen so far (locations 0..l), which is the ML estimate given everything
observed; ``history_locations=1`` runs it on location l's measurements alone (the literal
per-location reading, with at most 10 detections per location), any k a sliding window of the
last k locations. A component whose M-step is not identifiable on the current data (effective
count sum(w) below 1 for a mean, below 3 or without spread in log10 d for the H1 slope) keeps
its previous value; this is what makes the warm start matter for short windows.

Selection rule, eq. (19): a measurement is kept as a first-order reflection or scattering if

    p_post(H0) >= p_th     or     d_lk <= d_th,

with p_th = 0.01 and d_th = 2.3 m (sec. VI-B). The distance clause keeps every short-range
detection whatever its RSS, because at d <= d_th (2-3 m) only single-order interactions occur
(sec. IV-B, Fig. 3); it also means the threshold p_th only decides beyond d_th.

d_th in the estimation (``near_is_h0``, default True). The same observation says what a
measurement within d_th is, so by default EM gives those measurements the prior p(H0) = 1
(they enter the H0 fit and not the H1 fit) and the paper's p_prior = 0.5 to the rest, the
measurements eq. (19) actually has to decide. This is a reading of the paper, not a step it
states; ``near_is_h0=False`` is the literal EM with p_prior = 0.5 for every measurement. The
difference matters with the fixed deviations s0 = 2 dB, s1 = 10 dB: literally, a short-range
H0 measurement 3 s0 off its line is better explained by the wide H1 component, and these
points at the low end of log10 d act as leverage points that tilt the H1 line (on synthetic
data drawn from eq. (18), 40 locations x 10 detections, H1 only beyond d_th: alpha' biased by
+0.4 and, in 1 of 100 draws, EM settling on the swapped solution with H0 on the weak points;
with ``near_is_h0`` the bias is gone, |alpha' error| < 0.6 and classification >= 96 % in all
100 draws).

Initial values at the first location, unless given: beta is the mean of RSS + 20 log10 d over
the measurements with d <= d_th (single interactions by the same observation), or the 75th
percentile over all of them if there are none (H0 is the upper envelope: single interactions
are the strongest at a given distance); (beta', alpha') the unweighted LS fit of the
measurements beyond d_th, or alpha' = 2 with beta' their median RSS + 20 log10 d when they do
not determine a slope.

A detection whose RSS is not finite (a zero reference-chart cell gives -inf) carries no path-loss
information: it is left out of EM, its posterior is NaN, and eq. (19) keeps it only by its
distance.

Model details checked against the paper (sec. IV-B, eq. (18)-(19), Fig. 3):

* RSS is a power in dB (20 log10 of the chart amplitude, :mod:`processing.detection`), of the
  echo received with both horns on the target: the antennas' gain is a constant in beta, so
  RSS values of different scan directions are comparable. The range that enters is the
  measured distance d^UE of the detection (its range from the cart, eq. (4)); the H0 line has
  its reference at d = 1 m (beta is the H0 RSS at 1 m) and exponent 2, 20 dB per decade.
* One-sided H0 (``one_sided``, default True). A multi-bounce path seen at measured distance d
  has travelled at least the 2 d of a single bounce and lost at least one more reflection, so
  it arrives *weaker* than the single-bounce line at that distance; H1 lies below H0, never
  above (Fig. 3: the single reflections are the upper envelope). With two Gaussians of
  different width (2 dB and 10 dB) the literal E-step makes the wide H1 win in *both* tails, so
  a return much stronger than the H0 line (a metal locker at short range, the specular return
  of a wall 1 m away) gets p_post(H0) ~ 0 and eq. (19) drops the strongest single-bounce
  returns of the scene. Here the posterior of a measurement above its H0 mean is the posterior
  at the H0 mean (monotone in RSS: a stronger return is never less likely single-bounce); the
  M-step is unchanged (the weighted LS of both lines).
* H1 exponent alpha' >= 2 (``min_alpha_prime``): a higher-order path's power falls at least
  as fast with its length as free space does, and its length grows with the measured distance;
  a shallower (or rising, as EM fits on a few points with the wide H1 component) H1 line has
  no physical meaning and would put H1 above H0 at long range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import expit

from instruments.checks import finite, instance, integer, positive
from processing.detection import LocationScan

__all__ = [
    "EmResult",
    "MeasurementSelector",
    "PathLossParameters",
    "SelectionStep",
    "em_path_loss",
    "h0_posterior",
    "initial_parameters",
    "select_measurements",
]

#: Path-loss exponent of the single-interaction hypothesis H0 in eq. (18) (20 dB per decade).
H0_EXPONENT = 2.0

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_MIN_MEAN_WEIGHT = 1.0  # effective count below which a line's offset is not re-estimated
_MIN_SLOPE_WEIGHT = 3.0  # effective count below which alpha' is not re-estimated
_MIN_LOG_SPREAD = 1e-3  # weighted std of log10 d (decades) below which alpha' is not determined


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def _probability(value: object, name: str, *, open_interval: bool) -> float:
    p = finite(name, value, "a probability")
    ok = 0.0 < p < 1.0 if open_interval else 0.0 <= p <= 1.0
    if not ok:
        interval = "(0, 1)" if open_interval else "[0, 1]"
        raise ValueError(f"{name} must be a probability in {interval}, got {p}")
    return p


def _prior(p_prior: float | ArrayLike, n: int) -> np.ndarray:
    """A scalar prior in (0, 1), or one prior per measurement in [0, 1] (0/1: class known)."""
    if np.ndim(p_prior) == 0:
        return np.full(n, _probability(p_prior, "p_prior", open_interval=True))
    p = np.asarray(p_prior)
    if p.dtype == np.bool_ or not np.issubdtype(p.dtype, np.number):
        raise TypeError(f"p_prior must be probabilities, got dtype {p.dtype}")
    p = p.astype(float)
    if p.shape != (n,):
        raise ValueError(
            f"p_prior must be a scalar or one value per measurement ({n},), got {p.shape}"
        )
    if not np.all((p >= 0.0) & (p <= 1.0)):
        raise ValueError("p_prior values must be probabilities in [0, 1]")
    return p


def _ranges(range_m: ArrayLike) -> np.ndarray:
    d = np.asarray(range_m)
    if d.dtype == np.bool_ or not np.issubdtype(d.dtype, np.number):
        raise TypeError(f"range_m must be real distances in metres, got dtype {d.dtype}")
    d = d.astype(float)
    if d.ndim != 1:
        raise ValueError(f"range_m must be a 1-D array of distances, got shape {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d <= 0.0):
        raise ValueError(
            "range_m must be finite distances > 0 m (eq. (18) takes log10 of them), "
            f"got minimum {d.min() if d.size else 'n/a'}"
        )
    return d


def _rss(rss_db: ArrayLike, n: int) -> np.ndarray:
    r = np.asarray(rss_db)
    if r.dtype == np.bool_ or not np.issubdtype(r.dtype, np.number):
        raise TypeError(f"rss_db must be real RSS values in dB, got dtype {r.dtype}")
    r = r.astype(float)
    if r.shape != (n,):
        raise ValueError(f"rss_db must have one value per distance, shape ({n},), got {r.shape}")
    if np.any(np.isnan(r)):
        raise ValueError("rss_db contains NaN (use -inf for a detection without signal)")
    return r


# ---------------------------------------------------------------------------------------
# the two hypotheses of eq. (18)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PathLossParameters:
    """[beta, beta', alpha'] of eq. (18): H0 offset, H1 offset (dB) and H1 path-loss exponent."""

    beta_db: float
    beta_prime_db: float
    alpha_prime: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "beta_db", finite("beta_db", self.beta_db, "dB"))
        object.__setattr__(self, "beta_prime_db", finite("beta_prime_db", self.beta_prime_db, "dB"))
        object.__setattr__(
            self, "alpha_prime", finite("alpha_prime", self.alpha_prime, "dimensionless")
        )

    def mean_rss_h0_db(self, range_m: ArrayLike) -> np.ndarray:
        """beta - 20 log10 d, the H0 line of eq. (18)."""
        return self.beta_db - 10.0 * H0_EXPONENT * np.log10(np.asarray(range_m, dtype=float))

    def mean_rss_h1_db(self, range_m: ArrayLike) -> np.ndarray:
        """beta' - 10 alpha' log10 d, the H1 line of eq. (18)."""
        return self.beta_prime_db - 10.0 * self.alpha_prime * np.log10(
            np.asarray(range_m, dtype=float)
        )


def _log_gauss(x: np.ndarray, mean: np.ndarray, sigma: float) -> np.ndarray:
    z = (x - mean) / sigma
    return -0.5 * z * z - math.log(sigma) - _LOG_SQRT_2PI


def _posterior(
    log_d: np.ndarray,
    rss: np.ndarray,
    params: PathLossParameters,
    p_prior: np.ndarray,
    sigma_h0_db: float,
    sigma_h1_db: float,
    one_sided: bool = True,
) -> tuple[np.ndarray, float]:
    """p_post(H0) of every (finite) measurement and the mixture log-likelihood.

    ``one_sided``: a measurement above its H0 mean is evaluated at the H0 mean (module doc).
    """
    with np.errstate(divide="ignore"):  # a prior of 0 or 1 gives log 0 = -inf: class known
        log_p0, log_p1 = np.log(p_prior), np.log1p(-p_prior)
    mu0 = params.beta_db - 10.0 * H0_EXPONENT * log_d
    if one_sided:
        rss = np.minimum(rss, mu0)
    a0 = log_p0 + _log_gauss(rss, mu0, sigma_h0_db)
    a1 = log_p1 + _log_gauss(
        rss, params.beta_prime_db - 10.0 * params.alpha_prime * log_d, sigma_h1_db
    )
    with np.errstate(invalid="ignore"):
        diff = a0 - a1
    return expit(diff), float(np.sum(np.logaddexp(a0, a1)))


def _mixture_inputs(
    name: str,
    params: object,
    range_m: ArrayLike,
    rss_db: ArrayLike,
    p_prior: float | ArrayLike,
    sigma_h0_db: float,
    sigma_h1_db: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The checked inputs of the eq. (18) mixture: ranges, RSS, priors, sigma_H0, sigma_H1."""
    instance(name, params, PathLossParameters, "PathLossParameters")
    d = _ranges(range_m)
    rss = _rss(rss_db, d.size)
    prior = _prior(p_prior, d.size)
    s0 = positive("sigma_h0_db", sigma_h0_db, "dB")
    s1 = positive("sigma_h1_db", sigma_h1_db, "dB")
    return d, rss, prior, s0, s1


def h0_posterior(
    range_m: ArrayLike,
    rss_db: ArrayLike,
    params: PathLossParameters,
    *,
    p_prior: float | ArrayLike = 0.5,
    sigma_h0_db: float = 2.0,
    sigma_h1_db: float = 10.0,
    one_sided: bool = True,
) -> np.ndarray:
    """p_post(zeta = H0) of each measurement under eq. (18) (the E-step of EM).

    p_prior N(RSS; beta - 20 log10 d, s0^2) / [p_prior N(..H0..) + (1 - p_prior) N(RSS;
    beta' - 10 alpha' log10 d, s1^2)]. NaN where the RSS is not finite. ``p_prior`` is a
    scalar in (0, 1) or one prior per measurement in [0, 1].
    """
    d, rss, prior, s0, s1 = _mixture_inputs(
        "params", params, range_m, rss_db, p_prior, sigma_h0_db, sigma_h1_db
    )
    out = np.full(d.size, np.nan)
    ok = np.isfinite(rss)
    if ok.any():
        out[ok], _ = _posterior(np.log10(d[ok]), rss[ok], params, prior[ok], s0, s1, one_sided)
    return out


def select_measurements(
    p_h0: ArrayLike,
    range_m: ArrayLike,
    *,
    p_th: float = 0.01,
    d_th_m: float = 2.3,
) -> np.ndarray:
    """Eq. (19): keep where p_post(H0) >= p_th or d <= d_th (NaN posteriors fail the first test)."""
    p = np.asarray(p_h0, dtype=float)
    d = np.asarray(range_m, dtype=float)
    if p.shape != d.shape or p.ndim != 1:
        raise ValueError(
            f"p_h0 and range_m must be 1-D arrays of equal length, got {p.shape} and {d.shape}"
        )
    if np.any((p < 0.0) | (p > 1.0)):
        raise ValueError("p_h0 must hold probabilities in [0, 1] (or NaN for 'unknown')")
    threshold = _probability(p_th, "p_th", open_interval=False)
    d_th = finite("d_th_m", d_th_m, "metres")
    if d_th < 0.0:
        raise ValueError(f"d_th_m must be >= 0 m, got {d_th}")
    with np.errstate(invalid="ignore"):
        return (p >= threshold) | (d <= d_th)


# ---------------------------------------------------------------------------------------
# EM
# ---------------------------------------------------------------------------------------


def initial_parameters(
    range_m: ArrayLike, rss_db: ArrayLike, *, d_th_m: float = 2.3
) -> PathLossParameters:
    """Data-driven starting point of EM at the first location (see the module docstring)."""
    d = _ranges(range_m)
    rss = _rss(rss_db, d.size)
    ok = np.isfinite(rss)
    d, rss = d[ok], rss[ok]
    if d.size == 0:
        raise ValueError("initial_parameters needs at least one measurement with a finite RSS")
    log_d = np.log10(d)
    flat = rss + 10.0 * H0_EXPONENT * log_d  # RSS referred to 1 m along a 20 dB/decade line
    near = d <= d_th_m
    beta = float(np.mean(flat[near])) if near.any() else float(np.percentile(flat, 75.0))
    far = ~near if (~near).any() else np.ones_like(near)
    alpha, beta_p = H0_EXPONENT, float(np.median(flat[far]))
    if np.count_nonzero(far) >= 3 and np.std(log_d[far]) > _MIN_LOG_SPREAD:
        slope, intercept = np.polyfit(log_d[far], rss[far], 1)
        alpha, beta_p = float(-slope / 10.0), float(intercept)
    return PathLossParameters(beta, beta_p, alpha)


def _m_step(
    log_d: np.ndarray,
    rss: np.ndarray,
    r: np.ndarray,
    old: PathLossParameters,
    min_alpha_prime: float | None = H0_EXPONENT,
) -> PathLossParameters:
    """Weighted LS of the two lines of eq. (18); unidentifiable components keep ``old``.

    ``min_alpha_prime`` bounds the H1 exponent from below (module docstring).
    """
    w0, w1 = r, 1.0 - r
    beta = old.beta_db
    s0 = float(np.sum(w0))
    if s0 >= _MIN_MEAN_WEIGHT:
        beta = float(np.sum(w0 * (rss + 10.0 * H0_EXPONENT * log_d)) / s0)
    beta_p, alpha = old.beta_prime_db, old.alpha_prime
    s1 = float(np.sum(w1))
    if s1 >= _MIN_MEAN_WEIGHT:
        mean_x = float(np.sum(w1 * log_d) / s1)
        mean_y = float(np.sum(w1 * rss) / s1)
        var_x = float(np.sum(w1 * (log_d - mean_x) ** 2) / s1)
        if s1 >= _MIN_SLOPE_WEIGHT and var_x > _MIN_LOG_SPREAD**2:
            cov_xy = float(np.sum(w1 * (log_d - mean_x) * (rss - mean_y)) / s1)
            slope = cov_xy / var_x
            alpha = -slope / 10.0
            if min_alpha_prime is not None and alpha < min_alpha_prime:
                alpha = min_alpha_prime  # the constrained weighted LS: slope at its bound
            beta_p = mean_y + 10.0 * alpha * mean_x
        else:  # offset only, with the previous exponent
            beta_p = mean_y + 10.0 * alpha * mean_x
    return PathLossParameters(beta, beta_p, alpha)


@dataclass(frozen=True)
class EmResult:
    """EM's estimate, the posteriors p_post(H0) of its measurements, and its convergence."""

    params: PathLossParameters
    posterior_h0: np.ndarray
    iterations: int
    converged: bool
    log_likelihood: float


def em_path_loss(
    range_m: ArrayLike,
    rss_db: ArrayLike,
    init: PathLossParameters,
    *,
    p_prior: float | ArrayLike = 0.5,
    sigma_h0_db: float = 2.0,
    sigma_h1_db: float = 10.0,
    max_iter: int = 200,
    tol_db: float = 1e-6,
    one_sided: bool = True,
    min_alpha_prime: float | None = H0_EXPONENT,
) -> EmResult:
    """EM for [beta, beta', alpha'] of eq. (18) from ``init`` (module docstring).

    Stops when no parameter moves by more than ``tol_db`` (alpha' by ``tol_db / 10``, its
    effect on the H1 line per decade) or after ``max_iter`` iterations. Measurements with a
    non-finite RSS are ignored (posterior NaN). The returned posteriors are those of the
    final parameters.
    """
    d, rss_all, prior_all, s0, s1 = _mixture_inputs(
        "init", init, range_m, rss_db, p_prior, sigma_h0_db, sigma_h1_db
    )
    integer("max_iter", max_iter, 0)
    tol = finite("tol_db", tol_db, "dB")
    ok = np.isfinite(rss_all)
    log_d, rss, prior = np.log10(d[ok]), rss_all[ok], prior_all[ok]

    params = init
    posterior = np.full(d.size, np.nan)
    if rss.size == 0:
        return EmResult(params, posterior, 0, True, 0.0)
    r, loglik = _posterior(log_d, rss, params, prior, s0, s1, one_sided)
    converged = False
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        new = _m_step(log_d, rss, r, params, min_alpha_prime)
        change = max(
            abs(new.beta_db - params.beta_db),
            abs(new.beta_prime_db - params.beta_prime_db),
            10.0 * abs(new.alpha_prime - params.alpha_prime),
        )
        params = new
        r, loglik = _posterior(log_d, rss, params, prior, s0, s1, one_sided)
        if change <= tol:
            converged = True
            break
    posterior[ok] = r
    return EmResult(params, posterior, iterations, converged, loglik)


# ---------------------------------------------------------------------------------------
# the recursive selector
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SelectionStep:
    """What :meth:`MeasurementSelector.update` did at one location."""

    location: int
    start: PathLossParameters | None  # EM's starting point (None: no estimate yet, no data)
    params: PathLossParameters | None  # the estimate after this location
    iterations: int
    converged: bool
    n_measurements: int  # detections of this location
    n_em_measurements: int  # measurements EM ran on (the history window)
    n_kept: int


class MeasurementSelector:
    """Recursive EM measurement selection over sensing locations, eqs. (18)-(19).

    ``update(scan)`` estimates [beta, beta', alpha'] by EM started from the previous
    location's estimate (or from ``initial`` / :func:`initial_parameters` at the first location
    with data), computes p_post(H0) of the scan's detections and returns eq. (19)'s keep flags,
    one per detection in order. ``history_locations`` is the number of most recent locations
    (this one included) whose measurements EM uses; None (default) uses all locations so far.
    ``near_is_h0`` gives measurements within ``d_th_m`` the prior p(H0) = 1 in EM (module
    docstring); the others get ``p_prior``.
    """

    def __init__(
        self,
        p_prior: float = 0.5,
        p_th: float = 0.01,
        d_th_m: float = 2.3,
        sigma_h0_db: float = 2.0,
        sigma_h1_db: float = 10.0,
        *,
        initial: PathLossParameters | None = None,
        history_locations: int | None = None,
        near_is_h0: bool = True,
        max_iter: int = 200,
        tol_db: float = 1e-6,
        one_sided: bool = True,
        min_alpha_prime: float | None = H0_EXPONENT,
    ) -> None:
        self.p_prior = _probability(p_prior, "p_prior", open_interval=True)
        self.p_th = _probability(p_th, "p_th", open_interval=False)
        self.d_th_m = finite("d_th_m", d_th_m, "metres")
        if self.d_th_m < 0.0:
            raise ValueError(f"d_th_m must be >= 0 m, got {self.d_th_m}")
        self.sigma_h0_db = positive("sigma_h0_db", sigma_h0_db, "dB")
        self.sigma_h1_db = positive("sigma_h1_db", sigma_h1_db, "dB")
        if initial is not None:
            instance("initial", initial, PathLossParameters, "PathLossParameters or None")
        if history_locations is not None:
            integer("history_locations", history_locations, 1)
        integer("max_iter", max_iter, 0)
        if not isinstance(near_is_h0, bool):
            raise TypeError(f"near_is_h0 must be a bool, got {near_is_h0!r}")
        if not isinstance(one_sided, bool):
            raise TypeError(f"one_sided must be a bool, got {one_sided!r}")
        self.one_sided = one_sided
        self.min_alpha_prime = (
            None if min_alpha_prime is None else finite("min_alpha_prime", min_alpha_prime, "")
        )
        self.history_locations = None if history_locations is None else int(history_locations)
        self.near_is_h0 = near_is_h0
        self.max_iter = int(max_iter)
        self.tol_db = finite("tol_db", tol_db, "dB")
        self._params: PathLossParameters | None = initial
        self._ranges: list[np.ndarray] = []
        self._rss: list[np.ndarray] = []
        self.history: list[SelectionStep] = []
        self.posterior_h0: np.ndarray = np.zeros(0)

    # estimated parameters ------------------------------------------------------------------
    @property
    def params(self) -> PathLossParameters | None:
        """The current estimate of [beta, beta', alpha'] (None before any data)."""
        return self._params

    @property
    def beta_db(self) -> float:
        return self._require_params().beta_db

    @property
    def beta_prime_db(self) -> float:
        return self._require_params().beta_prime_db

    @property
    def alpha_prime(self) -> float:
        return self._require_params().alpha_prime

    def prior_h0(self, range_m: np.ndarray) -> np.ndarray:
        """p_prior(H0) of each measurement: ``p_prior``, or 1 within d_th if ``near_is_h0``."""
        prior = np.full(np.shape(range_m), self.p_prior)
        if self.near_is_h0:
            prior[np.asarray(range_m) <= self.d_th_m] = 1.0
        return prior

    def _mixture(self) -> dict[str, float | bool]:
        """The eq. (18) mixture settings EM and the posterior both take."""
        return {
            "sigma_h0_db": self.sigma_h0_db,
            "sigma_h1_db": self.sigma_h1_db,
            "one_sided": self.one_sided,
        }

    def _require_params(self) -> PathLossParameters:
        if self._params is None:
            raise ValueError("no path-loss estimate yet: update() has not seen a measurement")
        return self._params

    # the recursion ---------------------------------------------------------------------
    def update(self, scan: LocationScan) -> list[bool]:
        """EM at this location, p_post(H0) of its detections, and eq. (19)'s keep flags."""
        instance("scan", scan, LocationScan, "a LocationScan")
        d = _ranges(np.array([det.range_m for det in scan.detections], dtype=float))
        rss = _rss(np.array([det.rss_db for det in scan.detections], dtype=float), d.size)
        self._ranges.append(d)
        self._rss.append(rss)
        if self.history_locations is not None:
            del self._ranges[: -self.history_locations]
            del self._rss[: -self.history_locations]
        em_d = np.concatenate(self._ranges)
        em_rss = np.concatenate(self._rss)

        start = self._params
        iterations, converged = 0, True
        if np.isfinite(em_rss).any():
            if start is None:
                start = initial_parameters(em_d, em_rss, d_th_m=self.d_th_m)
            result = em_path_loss(
                em_d,
                em_rss,
                start,
                p_prior=self.prior_h0(em_d),
                max_iter=self.max_iter,
                tol_db=self.tol_db,
                min_alpha_prime=self.min_alpha_prime,
                **self._mixture(),
            )
            self._params = result.params
            iterations, converged = result.iterations, result.converged
        if self._params is None or d.size == 0:
            posterior = np.full(d.size, np.nan)
        else:
            posterior = h0_posterior(
                d, rss, self._params, p_prior=self.prior_h0(d), **self._mixture()
            )
        keep = select_measurements(posterior, d, p_th=self.p_th, d_th_m=self.d_th_m)
        self.posterior_h0 = posterior
        self.history.append(
            SelectionStep(
                location=int(scan.location),
                start=start,
                params=self._params,
                iterations=iterations,
                converged=converged,
                n_measurements=int(d.size),
                n_em_measurements=int(em_d.size),
                n_kept=int(np.count_nonzero(keep)),
            )
        )
        return [bool(k) for k in keep]

    def select(self, scan: LocationScan) -> LocationScan:
        """:meth:`update`, returning the scan with only the kept detections.

        A location without detections is returned as it is and does not enter the EM history
        (it holds no range or RSS to fit).
        """
        if not scan.detections:
            return scan
        keep = self.update(scan)
        kept = tuple(det for det, k in zip(scan.detections, keep, strict=True) if k)
        return replace(scan, detections=kept)

    def select_all(self, scans: Sequence[LocationScan]) -> list[LocationScan]:
        """:meth:`select` over a trajectory, in order."""
        return [self.select(scan) for scan in scans]
