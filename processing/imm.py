"""IMM-EKF tracking of scatterers over the sensing locations (monostatic paper, IV-C and VI-B).

Implements section IV-C of ``mmwave-mobile-sensing-and-mapping.txt`` (Baquero Barneto et al.,
IEEE TVT 2022) with the parameters of its section VI-B: every scatterer seen by the moving
cart is tracked by an interacting-multiple-model (IMM) filter of two extended Kalman filters,

* M1, CWNV (continuous white noise velocity, Bar-Shalom et al. 2001, sec. 6.2.2): state
  s = [x, y] (eq. (20)), F = I, Q = Q_c dt I with Q_c = 1e-6 m^2/s. A diffuse scattering
  point or a concave corner: the apparent interaction point stays put.
* M2, CWNA (continuous white noise acceleration, ibid. sec. 6.2.2): s = [x, y, vx, vy]
  (eq. (20)), F = [[I, dt I], [0, I]], Q = Q_c [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] with
  Q_c = 0.05 m^2/s^3. A specular reflection point, which slides along its wall as the cart
  moves.

Measurement model, eqs. (21)-(23). A detection gives m = [phi, d]: the *global* bearing of
the scatterer from the cart centre, phi = atan2(y_SC - y_UE, x_SC - x_UE), and the half
round-trip path d = (||p_TX - p_SC|| + ||p_RX - p_SC||) / 2 = c tau / 2 with the separate TX
and RX horn positions. ``Detection.range_m`` is the range rho *from the cart centre* of
eq. (4) (the delay converted with the measured angle), not d; the exact d is recovered from
the detection's own eq. (15) point (``Detection.x``, ``Detection.y``), which lies on the
ellipse c tau = d_TX + d_RX by construction of eq. (4). The Jacobian is eq. (23) with one
correction: the range row of eq. (23) as printed omits the factor 1/2 of eq. (22); the
derivative of eq. (22) is half of it, and that is what :func:`measurement_jacobian` returns
(the tests check it against finite differences). Angle residuals are wrapped to (-pi, pi].
Measurement noise R = diag(sigma_phi^2, sigma_d^2) with 10 deg and 0.2 m (VI-B).

EKF. Linear prediction, EKF update in Joseph form, P+ = (I - K H) P (I - K H)^T + K R K^T,
symmetrised, which stays symmetric positive semi-definite even with the 1e4 m^2 initial
variances (VI-B) that make the standard form lose precision.

IMM (Blom & Bar-Shalom 1988; the cycle the paper takes from its [57]). With mode
probabilities mu_i and transitions p_ij = P{M_l = j | M_(l-1) = i}: predicted mode
probabilities c_j = sum_i p_ij mu_i, mixing weights mu_(i|j) = p_ij mu_i / c_j, mixed initial
conditions x0_j = sum_i mu_(i|j) x_i, P0_j = sum_i mu_(i|j) (P_i + (x_i - x0_j)(x_i - x0_j)^T),
model-matched EKFs, likelihoods L_j = N(nu_j; 0, S_j) of the innovations, mu_j ∝ L_j c_j, and
the combined estimate as the moment-matched mixture.

Models of different dimension. The mixing sums above need every x_i in model j's state
space. The choice here (cf. Granström, Willett, Bar-Shalom, "Systematic approach to IMM
mixing for unequal dimension states", IEEE TAES 51(4), 2015, who treat mixing between
unequal-dimension models as a transformation that must supply a *distribution* for the
missing components rather than zero padding):

* into CWNV (2 states) from CWNA (4): marginalise, keep [x, y] and its 2 x 2 covariance
  block (exact for the position marginal);
* into CWNA (4) from CWNV (2): augment with a zero-mean velocity of covariance
  ``initial_velocity_var_m2_s2`` I (the 0.5 m^2/s^2 of VI-B), uncorrelated with the
  position. CWNV's hypothesis is a stationary point, so its velocity is zero in the mean;
  the finite variance says how fast a point that starts sliding is expected to move.
  Zero padding with *zero* covariance would instead tell the CWNA filter that the velocity
  is known to be exactly zero and bias it (the problem Granström et al. and Yuan et al.,
  IEEE TAES 48(4), 2012, "unbiased mixing", address).

The position moments of the mixture are preserved either way (the position marginal of an
augmented component is the component itself); the tests check it.

Multi-scatterer tracking, IV-C 3). Each detection's coarse position p~ (eq. (24); here the
full eq. (15) with the cart position added, which eq. (24) leaves out) is compared with each
track's IMM-combined predicted position p^ by the Mahalanobis distance of eq. (25),
D = sqrt((p~ - p^)^T C^-1 (p~ - p^)). The paper does not say what C contains; here it is the
covariance of the difference, C = C_pred + C_det with C_det = H^-1 R H^-T the detection's
linearised position covariance (eq. (23) inverted), so that a converged track does not gate
out its own noisy detections. The global association is the linear assignment problem on D
(:func:`scipy.optimize.linear_sum_assignment`); an assigned pair is kept only if p~ lies
inside the p-percent confidence ellipse, D^2 <= chi2_2^-1(p) = -2 ln(1 - p) (default
p = 0.99). Pairs outside the gate cost a large constant in the assignment, so they never
displace a pair inside it.

Track management. IV-C says what happens to an associated track (it is updated) and to a new
scatterer (it starts from its measured position); the rest is implied and written down here,
each rule with its reason:

* Birth. Every detection that no live track takes starts a *tentative* track at p~ with
  covariance diag(1e4, 1e4 m^2) and 0.5 m^2/s^2 on the CWNA velocities (VI-B), model priors
  CWNV 0.85, CWNA 0.15. A scatterer must be tracked from its first sighting, so no detection
  is discarded for being new.
* Velocity initialisation at the second step (VI-B), below.
* Confirmation (``confirmation_hits``, default 3). A track is *confirmed* once detections have
  been associated to it at 3 locations. Why 3: one detection fixes a position; the second
  fixes the CWNA velocity (here by the VI-B initialisation, then by the update); only the third
  is a measurement the track's motion hypothesis *predicted* rather than was fitted to, so it is
  the first evidence that the detections belong to one scatterer with one of the two state
  models, rather than to returns that happened to fall in each other's gate (the diffuse
  patches along a wall, whose strongest cell hops from patch to patch as the cart moves). Only
  confirmed tracks are reported: the filtered map holds a track's estimates from the location
  where it is confirmed on (a causal filter cannot know earlier), the smoother's from its birth.
* Deletion at the first miss (``max_missed_steps``, default 0, the paper's IV-C: "We continue
  the tracking process only for associated scatterers that fulfill this condition and all
  others are dropped"). A positive value lets a track coast on its prediction through that
  many consecutive misses (for the at-most-10 detections rule of VI-A, which can leave a
  scatterer unreported at a location). Measured over the scene suite (image backend, 5 scenes,
  ``bench/sensitivity_monostatic.py``): coasting through 1 or 2 misses gives *worse* maps
  (median GOSPA ratio 0.92 / 0.96 against 0.85, fewer smoothed points on the floor plan),
  because a coasting CWNA prediction with its grown covariance is the gate that takes the
  next wrong return (a diffuse patch next to a specular point, the other wall after a turn).
* The coasted records after a track's last detection are not estimates of anything seen
  (they exist only because deletion waits) and are dropped from both maps
  (:meth:`TrackHistory.reported_records`); coasted records between two detections stay: the
  smoother interpolates them from both sides.
* Extraction of reliable smoothed points: :mod:`processing.imm_smoother` (the covariance
  test of IV-D).

Velocity initialisation (VI-B): "we initialize the target velocities at the second time step
by projecting the known UE movement with a measured target angle to the movement of an
assumed single-order specular reflection point at a wall". For a (near-)monostatic cart the
specular point on a plane wall is the foot of the perpendicular from the cart, so the
measured bearing u = (cos phi, sin phi) is the wall normal and the point moves with the
tangential part of the cart's motion: v = (I - u u^T) v_UE (:func:`specular_point_velocity`).
At a track's second location, before its prediction, v_UE is the cart displacement since the
track's first location over the elapsed time and phi the angle measured at that first
location; the CWNA velocity of the track's first state (which no measurement has touched: its
velocity is still the uncorrelated prior) is set to v, in the live state and in the stored
history, so the smoother sees the same initial condition the forward pass used.

Cart-motion input (``follow_cart_motion``, default on; mmsense's, beyond the paper). The same
geometry holds at every step, not only the second: a specular point's velocity is
(I - u u^T) v_UE, so when the cart's velocity changes (a turn into a branch, a stop, a return
along the corridor) the point's velocity changes by (I - u u^T) dv_UE with u the wall normal,
i.e. the bearing from the cart to the track's estimate at the start of the interval
(:func:`cart_velocity_input`). The tracker adds that change to the CWNA velocity before each
prediction (the cart poses are known: the plan's locations) and records it, and the smoother
subtracts the same known input in its RTS step. With a cart that keeps its velocity the input
is zero and the model is the paper's CWNA; without it, a constant-velocity prediction carries
a side wall's point on past a stop or a turn, out of the gate, and the track breaks or takes
the wrong return (tests/test_imm.py: 9 whole tracks of 10 through a stop and return, against
1). CWNV models are not touched (a static point does not move with the cart). A point the
input brings to rest has no direction for :mod:`processing.point_kinds` to test, which that
module's "still record" rule handles. Over the 24 raytrace monostatic suite scenes
(``bench/sensitivity_monostatic.py --channel raytrace``, re-tracking the detections
``bench/fidelity.py`` cached), input off -> on, when it came: median GOSPA ratio smoothed /
ISTA 0.773 -> 0.765, scenes at or under 0.8 67 % -> 71 %, smoothed missed / false 274 / 269
-> 261 / 273; the same scenes with 11 locations instead of 6: 0.760 -> 0.756. With the later
wall and ghost rules of :mod:`processing.point_kinds` and :mod:`processing.specular_wall`, the
bench prints 0.735 -> 0.692 (6 locations, missed / false 282 / 193 -> 274 / 173) and 0.660 ->
0.661 (11 locations, 518 / 304 -> 514 / 284: fewer false points, the same median).

Angles inside the filter are radians; the public fields say their unit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment

from instruments.checks import finite, positive
from processing.detection import Detection, LocationScan

__all__ = [
    "CWNA_MODEL_INDEX",
    "CWNV_MODEL_INDEX",
    "DEFAULT_ANGLE_STD_DEG",
    "DEFAULT_RANGE_STD_M",
    "CwnaModel",
    "CwnvModel",
    "GaussianUpdate",
    "ImmEstimator",
    "ImmParams",
    "ImmState",
    "ImmTracker",
    "MotionModel",
    "SensorGeometry",
    "TrackEstimate",
    "TrackHistory",
    "TrackRecord",
    "associate",
    "association_distances",
    "detection_measurement",
    "detection_position_covariance",
    "ekf_update",
    "gate_threshold",
    "kalman_predict",
    "kalman_update",
    "measurement_function",
    "measurement_jacobian",
    "specular_point_velocity",
    "wrap_angle_rad",
]

#: Index of each model in the tracker's model list (and in its probability vectors).
CWNV_MODEL_INDEX = 0
CWNA_MODEL_INDEX = 1

#: Measurement standard deviations of VI-B.
DEFAULT_ANGLE_STD_DEG = 10.0
DEFAULT_RANGE_STD_M = 0.2

#: Assignment cost of a pair outside the gate: larger than any sum of gated distances.
_OUT_OF_GATE_COST = 1e9
#: Points closer than this to the cart centre or a horn have no defined bearing/Jacobian.
_MIN_DISTANCE_M = 1e-9


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def _vector(value: ArrayLike, name: str, size: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or (size is not None and arr.shape[0] != size):
        want = f"({size},)" if size is not None else "1-D"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _square(value: ArrayLike, name: str, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size, size):
        raise ValueError(f"{name} must have shape ({size}, {size}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float, copy=True)
    out.setflags(write=False)
    return out


def _symmetric(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p + np.swapaxes(p, -1, -2))


def wrap_angle_rad(angle_rad: ArrayLike) -> np.ndarray:
    """Angle wrapped to (-pi, pi] (innovations of the bearing measurement)."""
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    return np.where(wrapped == -math.pi, math.pi, wrapped)


# ---------------------------------------------------------------------------------------
# motion models, eq. (20)-(21)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CwnvModel:
    """Continuous white noise velocity: a stationary point perturbed by a Wiener process.

    State [x, y] (eq. (20), M1). The position's derivative is white noise of power spectral
    density ``psd_m2_s``, so the discretised model (Bar-Shalom et al. 2001, 6.2.2) is
    F = I, Q = Q_c dt I.
    """

    psd_m2_s: float = 1e-6
    name: str = "CWNV"
    dim: ClassVar[int] = 2  # state dimension

    def __post_init__(self) -> None:
        positive("CwnvModel.psd_m2_s", self.psd_m2_s, "m^2/s")

    def transition(self, dt_s: float) -> np.ndarray:
        _check_dt(dt_s)
        return np.eye(2)

    def process_noise(self, dt_s: float) -> np.ndarray:
        return self.psd_m2_s * _check_dt(dt_s) * np.eye(2)


@dataclass(frozen=True)
class CwnaModel:
    """Continuous white noise acceleration: nearly constant velocity.

    State [x, y, vx, vy] (eq. (20), M2). White acceleration of power spectral density
    ``psd_m2_s3`` per axis gives (Bar-Shalom et al. 2001, 6.2.2) F = [[I, dt I], [0, I]] and
    Q = Q_c [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].
    """

    psd_m2_s3: float = 0.05
    name: str = "CWNA"
    dim: ClassVar[int] = 4  # state dimension

    def __post_init__(self) -> None:
        positive("CwnaModel.psd_m2_s3", self.psd_m2_s3, "m^2/s^3")

    def transition(self, dt_s: float) -> np.ndarray:
        dt = _check_dt(dt_s)
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        return f

    def process_noise(self, dt_s: float) -> np.ndarray:
        dt = _check_dt(dt_s)
        i2 = np.eye(2)
        q = np.block(
            [[dt**3 / 3.0 * i2, dt**2 / 2.0 * i2], [dt**2 / 2.0 * i2, dt * i2]],
        )
        return self.psd_m2_s3 * q


MotionModel = CwnvModel | CwnaModel


def _check_dt(dt_s: object) -> float:
    dt = finite("dt_s", dt_s, "seconds")
    if dt < 0.0:
        raise ValueError(f"dt_s must be >= 0 s (time runs forward), got {dt}")
    return dt


# ---------------------------------------------------------------------------------------
# measurement model, eqs. (22)-(23)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorGeometry:
    """Where the cart centre and its two horns were when a measurement was taken (Fig. 2)."""

    ue_xy_m: np.ndarray
    tx_xy_m: np.ndarray
    rx_xy_m: np.ndarray

    def __post_init__(self) -> None:
        for name in ("ue_xy_m", "tx_xy_m", "rx_xy_m"):
            object.__setattr__(self, name, _frozen(_vector(getattr(self, name), name, 2)))

    @classmethod
    def from_scan(cls, scan: LocationScan) -> SensorGeometry:
        if not isinstance(scan, LocationScan):
            raise TypeError(f"scan must be a LocationScan, got {type(scan).__name__}")
        return cls(np.asarray(scan.ue_xy_m), np.asarray(scan.tx_xy_m), np.asarray(scan.rx_xy_m))


def _positions(position_m: ArrayLike) -> np.ndarray:
    p = np.asarray(position_m, dtype=float)
    if p.shape[-1:] != (2,):
        raise ValueError(f"position_m must be (..., 2) points in metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("position_m must be finite")
    return p


def measurement_function(position_m: ArrayLike, geometry: SensorGeometry) -> np.ndarray:
    """h(p) of eq. (22): [global bearing from the cart centre (rad), half round-trip path (m)].

    phi = atan2(y - y_UE, x - x_UE), d = (||p_TX - p|| + ||p_RX - p||) / 2. Broadcasts over
    leading axes of ``position_m`` (..., 2) and returns (..., 2).
    """
    p = _positions(position_m)
    rel = p - geometry.ue_xy_m
    angle = np.arctan2(rel[..., 1], rel[..., 0])
    d_tx = np.linalg.norm(p - geometry.tx_xy_m, axis=-1)
    d_rx = np.linalg.norm(p - geometry.rx_xy_m, axis=-1)
    return np.stack([angle, 0.5 * (d_tx + d_rx)], axis=-1)


def measurement_jacobian(position_m: ArrayLike, geometry: SensorGeometry) -> np.ndarray:
    """dh/dp of eq. (22) at one position, (2, 2): eq. (23) with the range row halved.

    Row 0: [-(y - y_UE), x - x_UE] / ||p - p_UE||^2. Row 1: ((p - p_TX)/d_TX + (p - p_RX)/d_RX)/2
    (eq. (23) prints it without the 1/2 that the derivative of eq. (22)'s d carries).
    """
    p = _vector(position_m, "position_m", 2)
    rel = p - geometry.ue_xy_m
    r2 = float(rel @ rel)
    e_tx = p - geometry.tx_xy_m
    e_rx = p - geometry.rx_xy_m
    d_tx, d_rx = float(np.linalg.norm(e_tx)), float(np.linalg.norm(e_rx))
    if min(math.sqrt(r2), d_tx, d_rx) < _MIN_DISTANCE_M:
        raise ValueError(
            f"position {p.tolist()} m coincides with the cart centre or a horn; the bearing "
            "and its Jacobian are undefined there"
        )
    return np.array(
        [
            [-rel[1] / r2, rel[0] / r2],
            0.5 * (e_tx / d_tx + e_rx / d_rx),
        ]
    )


def detection_measurement(detection: Detection, geometry: SensorGeometry) -> np.ndarray:
    """m = [phi (rad), d (m)] of a detection (eq. (21)-(22)), see the module docstring.

    phi is ``detection.global_angle_deg``; d is eq. (22)'s h evaluated at the detection's own
    eq. (15) point, which equals c tau / 2 of the delay the range came from.
    """
    if not isinstance(detection, Detection):
        raise TypeError(f"detection must be a Detection, got {type(detection).__name__}")
    angle = math.radians(finite("global_angle_deg", detection.global_angle_deg, "degrees"))
    point = np.array([detection.x, detection.y], dtype=float)
    half_path = float(measurement_function(point, geometry)[1])
    return np.array([angle, half_path])


def detection_position_covariance(
    position_m: ArrayLike, geometry: SensorGeometry, measurement_cov: np.ndarray
) -> np.ndarray:
    """Linearised covariance of a detection's position, H^-1 R H^-T (H of eq. (23), at p~)."""
    h = measurement_jacobian(position_m, geometry)
    h_inv = np.linalg.inv(h)
    return _symmetric(h_inv @ measurement_cov @ h_inv.T)


def specular_point_velocity(ue_velocity_m_s: ArrayLike, angle_rad: float) -> np.ndarray:
    """Velocity of a single-bounce specular point on a plane wall seen at bearing phi (VI-B).

    For a monostatic sensor the specular point is the foot of the perpendicular to the wall,
    so phi is the wall normal u and the point moves with the tangential part of the sensor's
    motion: v = (I - u u^T) v_UE.
    """
    v = _vector(ue_velocity_m_s, "ue_velocity_m_s", 2)
    phi = finite("angle_rad", angle_rad, "radians")
    u = np.array([math.cos(phi), math.sin(phi)])
    return v - (v @ u) * u


def velocity_input_offset(velocity_input_m_s: ArrayLike, dt_s: float) -> np.ndarray:
    """What a velocity change dv applied at the start of an interval adds to a CWNA state at
    its end: F [0, dv] = [dt dv, dv] (zero dt: the change itself, [0, dv])."""
    dv = _vector(velocity_input_m_s, "velocity_input_m_s", 2)
    return np.concatenate([_check_dt(dt_s) * dv, dv])


def cart_velocity_input(
    previous_ue_velocity_m_s: ArrayLike, ue_velocity_m_s: ArrayLike, angle_rad: float
) -> np.ndarray:
    """The change of a specular point's velocity when the cart's velocity changes (VI-B's
    geometry applied at every step): (I - u u^T)(v_UE - v_UE,previous), u at ``angle_rad``."""
    dv = _vector(ue_velocity_m_s, "ue_velocity_m_s", 2) - _vector(
        previous_ue_velocity_m_s, "previous_ue_velocity_m_s", 2
    )
    return specular_point_velocity(dv, angle_rad)


# ---------------------------------------------------------------------------------------
# Kalman filter primitives
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GaussianUpdate:
    """Posterior of a Kalman/EKF measurement update and what the IMM needs from it."""

    mean: np.ndarray
    cov: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    log_likelihood: float


def kalman_predict(
    mean: ArrayLike, cov: ArrayLike, transition: ArrayLike, process_noise: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """x- = F x, P- = F P F^T + Q (the linear prediction of eq. (21))."""
    x = _vector(mean, "mean")
    n = x.shape[0]
    p = _square(cov, "cov", n)
    f = _square(transition, "transition", n)
    q = _square(process_noise, "process_noise", n)
    return f @ x, _symmetric(f @ p @ f.T + q)


def kalman_update(
    mean: ArrayLike,
    cov: ArrayLike,
    innovation: ArrayLike,
    measurement_matrix: ArrayLike,
    measurement_cov: ArrayLike,
) -> GaussianUpdate:
    """Kalman update given the innovation nu = z - h(x-), in Joseph form.

    S = H P H^T + R, K = P H^T S^-1, x+ = x + K nu, P+ = (I - K H) P (I - K H)^T + K R K^T;
    log-likelihood log N(nu; 0, S).
    """
    x = _vector(mean, "mean")
    n = x.shape[0]
    p = _square(cov, "cov", n)
    nu = _vector(innovation, "innovation")
    m = nu.shape[0]
    h = np.asarray(measurement_matrix, dtype=float)
    if h.shape != (m, n):
        raise ValueError(f"measurement_matrix must have shape ({m}, {n}), got {h.shape}")
    r = _square(measurement_cov, "measurement_cov", m)
    s = _symmetric(h @ p @ h.T + r)
    try:
        chol = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        raise ValueError("innovation covariance H P H^T + R is not positive definite") from None
    gain = np.linalg.solve(s, h @ p).T  # K = P H^T S^-1 (S, P symmetric)
    i_kh = np.eye(n) - gain @ h
    post_cov = _symmetric(i_kh @ p @ i_kh.T + gain @ r @ gain.T)
    white = np.linalg.solve(chol, nu)
    log_like = -0.5 * float(white @ white) - float(np.sum(np.log(np.diag(chol))))
    log_like -= 0.5 * m * math.log(2.0 * math.pi)
    return GaussianUpdate(x + gain @ nu, post_cov, nu, s, log_like)


def ekf_update(
    mean: ArrayLike,
    cov: ArrayLike,
    measurement: ArrayLike,
    geometry: SensorGeometry,
    measurement_cov: ArrayLike,
) -> GaussianUpdate:
    """EKF update with the range-bearing model of eqs. (22)-(23) for a state [x, y, ...].

    The residual r = m - h(p^) (angle wrapped) and H = [dh/dp, 0] are evaluated at the prior
    position (the first two state components; the velocities of CWNA do not enter h).
    """
    x = _vector(mean, "mean")
    if x.shape[0] < 2:
        raise ValueError(f"the state must start with the position [x, y], got {x.shape[0]} entries")
    z = _vector(measurement, "measurement", 2)
    predicted = measurement_function(x[:2], geometry)
    residual = z - predicted
    residual[0] = float(wrap_angle_rad(residual[0]))
    h = np.zeros((2, x.shape[0]))
    h[:, :2] = measurement_jacobian(x[:2], geometry)
    return kalman_update(x, cov, residual, h, measurement_cov)


# ---------------------------------------------------------------------------------------
# the IMM
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImmState:
    """Model-conditioned means and covariances and the mode probabilities of one track."""

    means: tuple[np.ndarray, ...]
    covariances: tuple[np.ndarray, ...]
    probabilities: np.ndarray

    def __post_init__(self) -> None:
        if not (len(self.means) == len(self.covariances) == len(self.probabilities)):
            raise ValueError(
                f"ImmState needs one mean, covariance and probability per model, got "
                f"{len(self.means)}, {len(self.covariances)}, {len(self.probabilities)}"
            )
        object.__setattr__(self, "means", tuple(_frozen(m) for m in self.means))
        object.__setattr__(self, "covariances", tuple(_frozen(c) for c in self.covariances))
        probs = np.asarray(self.probabilities, dtype=float)
        if probs.ndim != 1 or np.any(~np.isfinite(probs)) or np.any(probs < 0.0):
            raise ValueError(f"mode probabilities must be finite and >= 0, got {probs}")
        if abs(probs.sum() - 1.0) > 1e-9:
            raise ValueError(f"mode probabilities must sum to 1, got {probs} (sum {probs.sum()})")
        object.__setattr__(self, "probabilities", _frozen(probs))


class ImmEstimator:
    """The IMM cycle over a bank of linear motion models with the range-bearing EKF update.

    Every model's state starts with the position [x, y]; a larger model extends a smaller one
    (here CWNV [x, y] and CWNA [x, y, vx, vy]). ``augment_var`` is the variance given to the
    components a source model lacks when its estimate is mixed into a larger model (zero
    mean, see the module docstring); components a target model lacks are marginalised out.
    ``transition_matrix[i, j]`` = P{M_l = j | M_(l-1) = i}, rows summing to one.
    """

    def __init__(
        self,
        models: Sequence[MotionModel],
        transition_matrix: ArrayLike,
        *,
        augment_var: float = 0.5,
    ) -> None:
        self.models: tuple[MotionModel, ...] = tuple(models)
        if not self.models:
            raise ValueError("an IMM needs at least one motion model")
        for model in self.models:
            if not isinstance(model, CwnvModel | CwnaModel):
                raise TypeError(
                    f"models must be CwnvModel or CwnaModel instances, got {type(model).__name__}"
                )
        n = len(self.models)
        pi = np.asarray(transition_matrix, dtype=float)
        if pi.shape != (n, n):
            raise ValueError(f"transition_matrix must be ({n}, {n}) for {n} models, got {pi.shape}")
        if not np.all(np.isfinite(pi)) or np.any(pi < 0.0) or np.any(pi > 1.0):
            raise ValueError(f"transition_matrix entries must be probabilities in [0, 1], got {pi}")
        if not np.allclose(pi.sum(axis=1), 1.0, rtol=0.0, atol=1e-9):
            raise ValueError(
                f"transition_matrix rows must sum to 1 (p_ij = P(M_l = j | M_(l-1) = i)), got "
                f"row sums {pi.sum(axis=1)}"
            )
        self.transition_matrix = _frozen(pi)
        self.augment_var = positive("augment_var", augment_var, "state units squared")

    @property
    def n_models(self) -> int:
        return len(self.models)

    def convert(self, mean: np.ndarray, cov: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
        """A model's Gaussian expressed in a state space of ``dim`` components (see class doc)."""
        n = mean.shape[0]
        if dim == n:
            return mean, cov
        if dim < n:
            return mean[:dim], cov[:dim, :dim]
        out_mean = np.zeros(dim)
        out_mean[:n] = mean
        out_cov = self.augment_var * np.eye(dim)
        out_cov[:n, :n] = cov
        out_cov[:n, n:] = 0.0
        out_cov[n:, :n] = 0.0
        return out_mean, out_cov

    def _check_state(self, state: ImmState) -> None:
        if not isinstance(state, ImmState):
            raise TypeError(f"state must be an ImmState, got {type(state).__name__}")
        if len(state.means) != self.n_models:
            raise ValueError(f"state has {len(state.means)} models, the IMM {self.n_models}")
        for model, mean, cov in zip(self.models, state.means, state.covariances, strict=True):
            if mean.shape != (model.dim,) or cov.shape != (model.dim, model.dim):
                raise ValueError(
                    f"{model.name} state must be ({model.dim},) with a ({model.dim}, {model.dim})"
                    f" covariance, got {mean.shape} and {cov.shape}"
                )

    def mixing_weights(self, probabilities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mu_(i|j) as an (n, n) array [i, j], predicted probabilities c_j)."""
        joint = self.transition_matrix * probabilities[:, None]  # p_ij mu_i
        predicted = joint.sum(axis=0)
        if np.any(predicted <= 0.0):
            raise ValueError(
                f"a model has zero predicted probability (c = {predicted}); the transition "
                "matrix and mode probabilities leave it unreachable"
            )
        return joint / predicted[None, :], predicted

    def mix(self, state: ImmState) -> ImmState:
        """The IMM interaction step: mixed initial conditions x0_j, P0_j and probabilities c_j."""
        self._check_state(state)
        weights, predicted = self.mixing_weights(state.probabilities)
        means, covs = [], []
        for j, target in enumerate(self.models):
            converted = [
                self.convert(m, c, target.dim)
                for m, c in zip(state.means, state.covariances, strict=True)
            ]
            xs = np.stack([m for m, _ in converted])  # (n, d)
            ps = np.stack([c for _, c in converted])  # (n, d, d)
            w = weights[:, j]
            x0 = w @ xs
            dev = xs - x0
            p0 = np.einsum("i,ijk->jk", w, ps) + np.einsum("i,ij,ik->jk", w, dev, dev)
            means.append(x0)
            covs.append(_symmetric(p0))
        return ImmState(tuple(means), tuple(covs), predicted)

    def predict(
        self, state: ImmState, dt_s: float, velocity_input_m_s: ArrayLike | None = None
    ) -> ImmState:
        """Mixing, then each model's linear prediction over ``dt_s``; probabilities c_j.

        ``velocity_input_m_s`` (optional) is a known change of velocity at the start of the
        interval, added to the velocity of every model that has one before it propagates
        (the cart-motion input of the module docstring); models without a velocity ignore it.
        """
        mixed = self.mix(state)
        means, covs = [], []
        for model, mean, cov in zip(self.models, mixed.means, mixed.covariances, strict=True):
            if velocity_input_m_s is not None and model.dim == 4:
                mean = mean + velocity_input_offset(velocity_input_m_s, 0.0)
            x, p = kalman_predict(mean, cov, model.transition(dt_s), model.process_noise(dt_s))
            means.append(x)
            covs.append(p)
        return ImmState(tuple(means), tuple(covs), mixed.probabilities)

    def update(
        self,
        predicted: ImmState,
        measurement: ArrayLike,
        geometry: SensorGeometry,
        measurement_cov: ArrayLike,
    ) -> tuple[ImmState, np.ndarray]:
        """Model-matched EKF updates and the mode probability update mu_j ∝ L_j c_j.

        Returns the posterior and the per-model log-likelihoods log L_j.
        """
        self._check_state(predicted)
        results = [
            ekf_update(m, c, measurement, geometry, measurement_cov)
            for m, c in zip(predicted.means, predicted.covariances, strict=True)
        ]
        log_like = np.array([r.log_likelihood for r in results])
        with np.errstate(divide="ignore"):
            log_post = np.log(predicted.probabilities) + log_like
        log_post -= np.max(log_post)
        post = np.exp(log_post)
        post /= post.sum()
        posterior = ImmState(tuple(r.mean for r in results), tuple(r.cov for r in results), post)
        return posterior, log_like

    def position(self, state: ImmState) -> tuple[np.ndarray, np.ndarray]:
        """The combined (moment-matched) position estimate and its 2 x 2 covariance."""
        xs = np.stack([m[:2] for m in state.means])
        ps = np.stack([c[:2, :2] for c in state.covariances])
        w = state.probabilities
        x = w @ xs
        dev = xs - x
        p = np.einsum("i,ijk->jk", w, ps) + np.einsum("i,ij,ik->jk", w, dev, dev)
        return x, _symmetric(p)


# ---------------------------------------------------------------------------------------
# association, eq. (25)
# ---------------------------------------------------------------------------------------


def gate_threshold(gate_probability: float) -> float:
    """D_max with D_max^2 = chi2_2^-1(p) = -2 ln(1 - p): the p-percent ellipse in 2-D."""
    p = finite("gate_probability", gate_probability, "(probability)")
    if not 0.0 < p < 1.0:
        raise ValueError(f"gate_probability must be in (0, 1), e.g. 0.99, got {p}")
    return math.sqrt(-2.0 * math.log1p(-p))


def association_distances(
    detection_xy_m: ArrayLike,
    detection_cov_m2: ArrayLike,
    track_xy_m: ArrayLike,
    track_cov_m2: ArrayLike,
) -> np.ndarray:
    """Mahalanobis distances D[k, q] of eq. (25) between K detections and Q predictions.

    C = C_det,k + C_pred,q, the covariance of the difference p~_k - p^_q.
    """
    det = np.asarray(detection_xy_m, dtype=float).reshape(-1, 2)
    trk = np.asarray(track_xy_m, dtype=float).reshape(-1, 2)
    det_cov = np.asarray(detection_cov_m2, dtype=float).reshape(-1, 2, 2)
    trk_cov = np.asarray(track_cov_m2, dtype=float).reshape(-1, 2, 2)
    if det_cov.shape[0] != det.shape[0] or trk_cov.shape[0] != trk.shape[0]:
        raise ValueError(
            f"need one 2 x 2 covariance per point: {det.shape[0]} detections with "
            f"{det_cov.shape[0]} covariances, {trk.shape[0]} tracks with {trk_cov.shape[0]}"
        )
    if det.shape[0] == 0 or trk.shape[0] == 0:
        return np.zeros((det.shape[0], trk.shape[0]))
    diff = det[:, None, :] - trk[None, :, :]
    s = det_cov[:, None] + trk_cov[None, :]
    sol = np.linalg.solve(s, diff[..., None])[..., 0]
    d2 = np.einsum("kqi,kqi->kq", diff, sol)
    return np.sqrt(np.maximum(d2, 0.0))


def associate(
    detection_xy_m: ArrayLike,
    detection_cov_m2: ArrayLike,
    track_xy_m: ArrayLike,
    track_cov_m2: ArrayLike,
    *,
    gate_probability: float = 0.99,
) -> list[tuple[int, int]]:
    """Global nearest-neighbour association of IV-C 3): (detection k, track q) pairs.

    The linear assignment problem on D of eq. (25), then the p-percent gate on each pair.
    """
    gate = gate_threshold(gate_probability)
    d = association_distances(detection_xy_m, detection_cov_m2, track_xy_m, track_cov_m2)
    if d.size == 0:
        return []
    inside = d <= gate
    rows, cols = linear_sum_assignment(np.where(inside, d, _OUT_OF_GATE_COST))
    return [(int(k), int(q)) for k, q in zip(rows, cols, strict=True) if inside[k, q]]


# ---------------------------------------------------------------------------------------
# the tracker
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImmParams:
    """Tracking parameters; defaults from VI-B except where marked (mmsense's choice)."""

    cwnv_psd_m2_s: float = 1e-6
    cwna_psd_m2_s3: float = 0.05
    angle_std_deg: float = DEFAULT_ANGLE_STD_DEG
    range_std_m: float = DEFAULT_RANGE_STD_M
    initial_position_var_m2: float = 1e4
    initial_velocity_var_m2_s2: float = 0.5
    #: mu_0 of (CWNV, CWNA)
    model_priors: tuple[float, float] = (0.85, 0.15)
    #: p_ij, rows (CWNV, CWNA); the paper gives no value (mmsense's choice)
    transition_matrix: tuple[tuple[float, float], tuple[float, float]] = (
        (0.95, 0.05),
        (0.05, 0.95),
    )
    #: p of the p-percent confidence ellipse (the paper gives no value; mmsense's choice)
    gate_probability: float = 0.99
    #: consecutive locations a track may go unassociated; deleted at the next miss (the
    #: paper's 0; module docstring, "Track management")
    max_missed_steps: int = 0
    #: locations with an associated detection after which a track is confirmed (reported)
    confirmation_hits: int = 3
    #: the VI-B velocity initialisation at a track's second location
    initialise_velocity: bool = True
    #: the cart-motion input: a change of the cart's velocity changes every CWNA velocity as
    #: it changes a specular point's (module docstring; mmsense's, beyond the paper)
    follow_cart_motion: bool = True

    def __post_init__(self) -> None:
        positive("cwnv_psd_m2_s", self.cwnv_psd_m2_s, "m^2/s")
        positive("cwna_psd_m2_s3", self.cwna_psd_m2_s3, "m^2/s^3")
        positive("angle_std_deg", self.angle_std_deg, "degrees")
        positive("range_std_m", self.range_std_m, "metres")
        positive("initial_position_var_m2", self.initial_position_var_m2, "m^2")
        positive("initial_velocity_var_m2_s2", self.initial_velocity_var_m2_s2, "m^2/s^2")
        priors = np.asarray(self.model_priors, dtype=float)
        if priors.shape != (2,) or np.any(priors <= 0.0) or abs(priors.sum() - 1.0) > 1e-9:
            raise ValueError(
                f"model_priors must be two positive probabilities (CWNV, CWNA) summing to 1, "
                f"got {self.model_priors}"
            )
        gate_threshold(self.gate_probability)
        if isinstance(self.max_missed_steps, bool) or not isinstance(
            self.max_missed_steps, int | np.integer
        ):
            raise TypeError(f"max_missed_steps must be an int, got {self.max_missed_steps!r}")
        if self.max_missed_steps < 0:
            raise ValueError(f"max_missed_steps must be >= 0, got {self.max_missed_steps}")
        if isinstance(self.confirmation_hits, bool) or not isinstance(
            self.confirmation_hits, int | np.integer
        ):
            raise TypeError(f"confirmation_hits must be an int, got {self.confirmation_hits!r}")
        if self.confirmation_hits < 1:
            raise ValueError(f"confirmation_hits must be >= 1, got {self.confirmation_hits}")
        if not isinstance(self.initialise_velocity, bool):
            raise TypeError(f"initialise_velocity must be a bool, got {self.initialise_velocity!r}")
        if not isinstance(self.follow_cart_motion, bool):
            raise TypeError(f"follow_cart_motion must be a bool, got {self.follow_cart_motion!r}")
        self.estimator()  # validates the transition matrix

    @property
    def measurement_cov(self) -> np.ndarray:
        """R = diag(sigma_phi^2 (rad^2), sigma_d^2 (m^2))."""
        return np.diag([math.radians(self.angle_std_deg) ** 2, self.range_std_m**2])

    def estimator(self) -> ImmEstimator:
        """The IMM over (CWNV, CWNA) these parameters describe."""
        return ImmEstimator(
            (CwnvModel(self.cwnv_psd_m2_s), CwnaModel(self.cwna_psd_m2_s3)),
            self.transition_matrix,
            augment_var=self.initial_velocity_var_m2_s2,
        )

    def initial_state(self, position_m: np.ndarray) -> ImmState:
        """A new track's prior at p~: variances 1e4 m^2 (x, y) and 0.5 m^2/s^2 (velocities)."""
        pos_var = self.initial_position_var_m2
        vel_var = self.initial_velocity_var_m2_s2
        return ImmState(
            (position_m.copy(), np.concatenate([position_m, np.zeros(2)])),
            (pos_var * np.eye(2), np.diag([pos_var, pos_var, vel_var, vel_var])),
            np.asarray(self.model_priors, dtype=float),
        )


@dataclass(frozen=True)
class TrackRecord:
    """A track's filtered state at one location: what the smoother needs, and the estimate."""

    location: int
    time_s: float
    state: ImmState
    position_m: np.ndarray
    position_cov_m2: np.ndarray
    detection: Detection | None  # None when the track coasted on its prediction
    geometry: SensorGeometry | None = None  # where the cart and horns were
    #: the cart-motion input of the prediction into this record (None: none was applied)
    velocity_input_m_s: np.ndarray | None = None


@dataclass
class TrackHistory:
    """All filtered states of one track, in time order, with the IMM that produced them.

    ``measurement_cov`` is the R the track was updated with; ``confirmation_hits`` the number of
    associated locations that confirms it (module docstring, "Track management").
    """

    track_id: int
    estimator: ImmEstimator
    records: list[TrackRecord] = field(default_factory=list)
    terminated: bool = False
    measurement_cov: np.ndarray | None = None
    confirmation_hits: int = 1

    def __len__(self) -> int:
        return len(self.records)

    @property
    def hits(self) -> int:
        """Locations at which a detection was associated to the track (its birth included)."""
        return sum(1 for r in self.records if r.detection is not None)

    @property
    def confirmed(self) -> bool:
        return self.hits >= self.confirmation_hits

    @property
    def confirmed_location(self) -> int | None:
        """The location at which the track became confirmed (None while it is tentative)."""
        n = 0
        for r in self.records:
            if r.detection is not None:
                n += 1
                if n >= self.confirmation_hits:
                    return r.location
        return None

    def reported_records(self) -> list[TrackRecord]:
        """The records up to the last associated detection (the coasted tail dropped)."""
        last = max((k for k, r in enumerate(self.records) if r.detection is not None), default=-1)
        return self.records[: last + 1]


@dataclass(frozen=True)
class TrackEstimate:
    """A track's IMM-combined (filtered) estimate at one location."""

    track_id: int
    location: int
    time_s: float
    position_m: np.ndarray
    position_cov_m2: np.ndarray
    model_probabilities: np.ndarray  # (CWNV, CWNA)
    detection: Detection | None


def _estimate(track_id: int, record: TrackRecord) -> TrackEstimate:
    return TrackEstimate(
        track_id,
        record.location,
        record.time_s,
        record.position_m,
        record.position_cov_m2,
        record.state.probabilities,
        record.detection,
    )


@dataclass
class _Track:
    history: TrackHistory
    state: ImmState
    first_ue_xy_m: np.ndarray
    first_angle_rad: float
    missed: int = 0
    #: the cart's velocity over the track's last interval (None before its second location)
    ue_velocity_m_s: np.ndarray | None = None


class ImmTracker:
    """Multi-scatterer IMM-EKF tracking over a sequence of sensing locations (IV-C).

    ``step(scan)`` takes one location's detections (after measurement selection) and returns
    the filtered estimates of the confirmed tracks that a detection updated at this location
    (module docstring, "Track management"; a coasting track reports nothing until it is seen
    again). ``histories`` keeps every track ever started, tentative ones included, for the
    smoother (:func:`processing.imm_smoother.smooth_tracks`, which keeps the confirmed ones).
    """

    def __init__(self, params: ImmParams | None = None) -> None:
        if params is None:
            params = ImmParams()
        if not isinstance(params, ImmParams):
            raise TypeError(f"params must be ImmParams, got {type(params).__name__}")
        self.params = params
        self.estimator = params.estimator()
        self._measurement_cov = params.measurement_cov
        self._live: list[_Track] = []
        self._histories: list[TrackHistory] = []
        self._last_time_s: float | None = None

    @property
    def histories(self) -> list[TrackHistory]:
        """Every track started so far (live and terminated), by track id."""
        return list(self._histories)

    @property
    def live_track_ids(self) -> list[int]:
        return [t.history.track_id for t in self._live]

    def _record(
        self,
        track: _Track,
        scan: LocationScan,
        detection: Detection | None,
        geometry: SensorGeometry,
        velocity_input_m_s: np.ndarray | None = None,
    ) -> None:
        pos, cov = self.estimator.position(track.state)
        track.history.records.append(
            TrackRecord(
                scan.location,
                float(scan.time_s),
                track.state,
                _frozen(pos),
                _frozen(cov),
                detection,
                geometry,
                None if velocity_input_m_s is None else _frozen(velocity_input_m_s),
            )
        )

    def _velocity_input(self, track: _Track, scan: LocationScan, dt_s: float) -> np.ndarray | None:
        """The cart-motion input of ``track``'s prediction to ``scan`` (module docstring), and
        the cart velocity it remembers for the next one; None when there is nothing to apply."""
        if dt_s <= 0.0:
            return None
        last = track.history.records[-1]
        assert last.geometry is not None  # every record the tracker writes has one
        ue_velocity = (np.asarray(scan.ue_xy_m, dtype=float) - last.geometry.ue_xy_m) / dt_s
        previous, track.ue_velocity_m_s = track.ue_velocity_m_s, ue_velocity
        if previous is None or not self.params.follow_cart_motion:
            return None
        d = last.position_m - last.geometry.ue_xy_m
        if not np.any(d):
            return None
        return cart_velocity_input(previous, ue_velocity, math.atan2(d[1], d[0]))

    def _initialise_velocity(self, track: _Track, scan: LocationScan, dt_s: float) -> None:
        """VI-B: the CWNA velocity from the cart motion projected on the assumed wall."""
        if dt_s <= 0.0:
            return
        ue_velocity = (np.asarray(scan.ue_xy_m, dtype=float) - track.first_ue_xy_m) / dt_s
        velocity = specular_point_velocity(ue_velocity, track.first_angle_rad)
        means = list(track.state.means)
        for i, model in enumerate(self.estimator.models):
            if model.dim == 4:
                means[i] = np.concatenate([means[i][:2], velocity])
        track.state = replace(track.state, means=tuple(means))
        first = track.history.records[0]
        track.history.records[0] = replace(first, state=track.state)

    def step(self, scan: LocationScan) -> list[TrackEstimate]:
        """Predict, associate, update, terminate and initiate for one sensing location."""
        geometry = SensorGeometry.from_scan(scan)
        time_s = finite("scan.time_s", scan.time_s, "seconds")
        if self._last_time_s is not None and time_s <= self._last_time_s:
            raise ValueError(
                f"scan.time_s must increase from location to location: got {time_s} s after "
                f"{self._last_time_s} s"
            )
        for det in scan.detections:
            if not isinstance(det, Detection):
                raise TypeError(f"scan.detections must hold Detection objects, got {type(det)}")
        r = self._measurement_cov
        points = np.array([[d.x, d.y] for d in scan.detections], dtype=float).reshape(-1, 2)
        measurements = [detection_measurement(d, geometry) for d in scan.detections]
        det_covs = np.array(
            [detection_position_covariance(p, geometry, r) for p in points]
        ).reshape(-1, 2, 2)

        predictions: list[ImmState] = []
        inputs: list[np.ndarray | None] = []
        for track in self._live:
            dt = time_s - track.history.records[-1].time_s
            if self.params.initialise_velocity and len(track.history.records) == 1:
                self._initialise_velocity(track, scan, dt)
            inputs.append(self._velocity_input(track, scan, dt))
            predictions.append(self.estimator.predict(track.state, dt, inputs[-1]))
        pred_pos = [self.estimator.position(p) for p in predictions]
        pairs = associate(
            points,
            det_covs,
            np.array([p for p, _ in pred_pos]).reshape(-1, 2),
            np.array([c for _, c in pred_pos]).reshape(-1, 2, 2),
            gate_probability=self.params.gate_probability,
        )
        det_of_track = {q: k for k, q in pairs}

        survivors: list[_Track] = []
        for q, (track, predicted) in enumerate(zip(self._live, predictions, strict=True)):
            k = det_of_track.get(q)
            if k is None:
                track.missed += 1
                if track.missed > self.params.max_missed_steps:
                    track.history.terminated = True
                    continue
                track.state = predicted
                self._record(track, scan, None, geometry, inputs[q])
            else:
                track.missed = 0
                track.state, _ = self.estimator.update(predicted, measurements[k], geometry, r)
                self._record(track, scan, scan.detections[k], geometry, inputs[q])
            survivors.append(track)

        used = {k for k, _ in pairs}
        for k, det in enumerate(scan.detections):
            if k in used:
                continue
            history = TrackHistory(
                len(self._histories),
                self.estimator,
                measurement_cov=r,
                confirmation_hits=self.params.confirmation_hits,
            )
            prior = self.params.initial_state(points[k])
            state, _ = self.estimator.update(prior, measurements[k], geometry, r)
            track = _Track(
                history,
                state,
                first_ue_xy_m=np.asarray(scan.ue_xy_m, dtype=float).copy(),
                first_angle_rad=float(measurements[k][0]),
            )
            self._record(track, scan, det, geometry)
            self._histories.append(history)
            survivors.append(track)

        self._live = survivors
        self._last_time_s = time_s
        return [
            _estimate(t.history.track_id, t.history.records[-1])
            for t in self._live
            if t.history.confirmed and t.history.records[-1].detection is not None
        ]
