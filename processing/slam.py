"""Angle-only BP-SLAM: UE track and PA/VA map from (AoD, AoA) pairs (SLAM paper IV-B, IV-C).

``papers/angle-based-slam-5g-mmwave.txt`` extends the particle belief-propagation SLAM of
Leitinger, Meyer, Hlawatsch, Witrisal, Tufvesson and Win ("A belief propagation algorithm for
multipath-based SLAM", IEEE TWC 2019, the paper's [17]) from delays to angles. This module
implements it for one PA (the BS, whose initial position is known) and a moving UE whose
initial position is known (sec. II-C).

Geometry (eqs. 1-3, global angles, i.e. after the orientation compensation θ̃ = θ + α_pa,
φ̃ = φ + α_u). A measurement is z = (AoD at the PA, AoA at the UE).

* The PA (LOS path): AoD = ∠(p_u − p_pa), AoA = ∠(p_pa − p_u).
* A VA p_va (mirror image of the PA in a wall; the wall is the perpendicular bisector of
  PA–VA): AoA = ∠(p_va − p_u), the direction from the UE toward the VA, which passes through
  the reflection point (RSP); the RSP is where the UE–VA line crosses the bisector, and the
  AoD is ∠(p_rsp − p_pa), eq. (1). Equivalently the AoD points from the PA to the UE's mirror
  image in the wall, which is how it is computed here. A specular path exists only while the
  UE is on the PA's side of the wall; elsewhere the VA's detection probability is 0 (eq. 32
  lets P_d depend on the UE and feature positions).
* Inverse, used to start new features: the RSP is the intersection of the ray from the PA
  at the AoD and the ray from the UE at the AoA (eqs. 1-2), and p_va = p_rsp + ‖p_rsp −
  p_pa‖ [cos φ̃, sin φ̃] (eq. 3).

Angle noise. Each angle error is von Mises with concentration κ = 1/σ², the circular
counterpart of a Gaussian of standard deviation σ; AoD and AoA errors are independent. σ is
either the same for all measurements (``angle_std_deg``, 6° by default: the smallest grid
error of the paper's codebook, sec. III-B and V-B2, for the dictionary angles of Algorithm 1)
or given per measurement and angle (the variance of the beam-pattern fit of
:mod:`processing.angle_extract`), with ``angle_std_floor_deg`` added in quadrature. False
alarms are uniform over both angles: f_false = 1/(2π)² rad⁻² (but see "Higher-order paths").
Measured on the 24 raytrace suite scenes, the fit's σ is too small: |error| / σ has a median of
1.5 for first-order paths (0.67 for a calibrated Gaussian; ``bench/extraction.py``), the
median |error| is 2.3-3 times σ where σ is under 0.7 deg (likely interference that the
one-path fit absorbs as an angle shift, which leaves no residual), and the UE posterior is
overconfident with them
(|error| / sqrt(tr Σ) median 1.6, 90th percentile 6.0; 0.83 and 1.5 if calibrated). Scaling
every σ by 2 or 3 did not improve the maps (more features were born); this is open. Adding
each angle's move between its fit at detection and its refit (a neighbour's pull, which the
one-path fit absorbs as an angle shift without a residual) to its variance calibrated them
better (first-order median 1.48 -> 1.17; a path beside one 10 dB weaker and 8-15 deg away:
3.2 -> 1.2) but, like the scaling, let more features be born: the slow test's image-backend
six-run median map OSPA went 0.67 -> 2.22 m, the raytrace suite's at 1e5 2.35 -> 2.42 m
(1e4, three seeds: 2.69 -> 2.55 m); not kept.

Higher-order paths (beyond the paper; ``second_order_clutter``, default on). A double bounce
is not a feature of the map: its image is a VA's mirror in another wall, fixed only while both
walls are, and its AoD is not the AoD a first-order VA at that image would have. It is treated
as clutter with the right statistics: the clutter intensity at a measurement is the paper's
μ_false f_false plus, for every ordered pair (i, j) of confirmed VAs (existence above the
detection threshold), r_i r_j P_d times the density of that pair's double bounce PA → wall i →
wall j → UE (:func:`second_order_path_angles_deg`, the image method on the walls the VAs
define), von Mises in both angles with the measurement's own concentration, averaged over 256
UE/feature particle pairs of the predicted beliefs (zero where the bounce does not exist). A
measurement on a predicted double bounce is then explained by it, neither starting a new VA
(eq. 34's ν_m is divided by the intensity) nor pulling a first-order one (eq. 33's β_i(m)).
Bounces off walls the map does not hold (object faces, a wall not yet confirmed) stay in the
uniform clutter, and so do third orders. Over the 24 raytrace bistatic suite scenes at 10⁴
particles, two SLAM seeds (0, 7), with the PA rule below: median map OSPA 2.68 / 2.67 ->
2.60 / 2.59 m, the right feature count in 29 / 33 -> 29 / 46 % of the scenes, median UE error
0.35 / 0.30 -> 0.37 / 0.36 m. Each rule alone (seed 0) gives 2.76 m (the PA rule) and 2.88 m
(this one), against 2.68 m with neither. The median is seed-stable (2.60 / 2.59 / 2.60 m for
seeds 0 / 7 / 3 with both rules) but sits between cardinality plateaus and moves by 0.1-0.2 m
when a few of the 2402 extracted paths change, so a single rule's effect is not resolved and
the two together are a small gain. At 10⁵ particles (``bench/fidelity.py --kind
bistatic --channel raytrace``): median OSPA 2.83 -> 2.55 m, the right features in 3 -> 7 of
the 24 maps, median UE error 0.35 -> 0.37 m.

The PA (beyond the paper; ``pa_always_exists``, default on). The PA is the BS, whose position
is known (sec. II-C): it exists whatever the measurements say, and only its LOS path may be
blocked. Its existence is therefore held at 1 (eq. 28's survival and eq. 16's update apply to
the VAs only), and P_d stays the paper's: a step that misses the LOS costs every UE particle
the same 1 − P_d. Under eq. 16 a run of steps without the LOS prunes the PA (1 of the 24
raytrace scenes, room 120, where the UE estimate then drifts 2.8 m and a VA is born at the
PA), and the map loses the one anchor whose position is known.

Motion. Eq. (19) (or (21) with an IMU) moves every UE particle. The UE of a measurement
campaign is moved point to point on a grid (the paper's 0.8 m zone, V-A), and at a point it
may leave in any direction: a 90 deg turn changes the velocity by √2 × 0.8 m/s in one step,
about four standard deviations of the paper's driving noise (σ_a = 0.27 m/s²), so with sharp
angles eq. (19) alone cannot follow the turn, the UE estimate drifts away, the PA's
likelihood collapses and the map is lost. Without an IMU, a share
``heading_change_probability`` of the particles therefore takes a new velocity from the same
ring prior as the first step (speed ``step_m`` / ΔT, any heading) before eq. (19) is
applied: the transition density is the mixture of "keep going" and "leave in a new
direction", and the measurements decide. The default 0 is the paper's model, which the
paper's 6 deg dictionary angles need (they cannot tell the two apart, and the hall test
below loses 0.2 m of mean error with 0.5); the campaign config's default 0.5, for the
sub-beam angles, says nothing about which is more likely.

Statistical model (sec. IV-B, appendices A-B). Legacy features i = 1..K with existence r_i
and particle clouds, new features (one potential new VA per measurement), false alarms
(Poisson, mean μ_false). Features survive with P_s (eq. 28) and are detected with P_d.
Undetected features are a Poisson process of mean u (Leitinger's "undetected PVA"
intensity), predicted as u P_s + μ_new (μ_new: newly born features per step) and updated to
u (1 − P_d); u starts at ``undetected_mean_initial``. Where an undetected feature lies, f_new
of eq. (32), is not specified by the paper. The default (``new_feature_prior="angles"``)
takes its path angles (AoD, AoA) uniform over the pairs whose rays meet in front of both
arrays, which for any UE and PA is a quarter of the (2π)² angle torus (density 1/π² rad⁻²),
restricted to a disc of radius ``roi_radius_m`` about the PA. It is the angle-domain
counterpart of the inverse-depth priors of bearing-only SLAM: a prior uniform in area
(``"area"``, uniform over the disc) weighs a measured ray by the area it sweeps, which grows
with the square of the distance, and biases every new VA outward when the range along the ray
is still unobserved (6 deg noise, one measurement).

One step (Leitinger, sec. IV-V; the paper's eqs. 27-35):

1. Prediction: UE by eq. (19) or, with an accelerometer reading, eq. (21)
   (:mod:`processing.imu`); features keep their position (plus a small regularisation
   jitter against particle impoverishment) and r_i ← P_s r_i (eq. 28).
2. Measurement evaluation: β_i(m) = r_i E[P_d f(z_m | u, p_i)] / (μ_false f_false) and
   β_i(0) = 1 − r_i E[P_d] (eq. 33 averaged over the beliefs); for new features
   ξ_m = 1 + ν_m with ν_m = u P_d ∫ f_new(p | u) f(z_m | u, p) dp / (μ_false f_false)
   (eq. 34).
3. Probabilistic data association by iterative message passing under the exclusion
   constraint Ψ of eqs. (25)-(26) (:func:`associate_bp`), or exactly (:func:`associate_exact`).
4. Messages back to the UE from every legacy feature; with ``message_iterations`` > 1 the
   UE belief that each feature sees (the prediction times the messages of all *other*
   features, as the sum-product rule prescribes) replaces the prediction in 2-4 and the pass
   is repeated. The default 2 passes sharpen the UE belief that the features are updated
   with, which reduces the outward drift of far VAs seen with the prediction alone.
5. Updates: legacy feature beliefs and existence (eq. 16), new-feature existence
   r_m = P(b_m = 0) ν_m / (1 + ν_m), the UE belief from all legacy features, MMSE estimates
   of the UE (eq. 15) and of the features (eq. 18), and pruning of features whose existence
   is below the unreliability threshold. Features with existence above the detection
   threshold form the map.

Particle implementation (Leitinger V): the UE and each feature have N particles; the n-th
UE particle is paired with the n-th particle of every feature, so every expectation is a
(weighted) mean over n and all particle operations are (features × particles ×
measurements) numpy array operations. A new feature's particles are importance samples: the
angles are perturbed around the measurement and mapped through eq. (3) from the paired UE
particle, and the weights f_new × likelihood / proposal make ν_m an unbiased Monte Carlo
estimate of eq. (34) (details in :meth:`AngleSlam._new_feature_samples`).

Simplification: a VA's AoD depends on the PA position too; the VA likelihood uses the PA's
current MMSE estimate (the PA is known at the start and moves little), which keeps features
conditionally independent as in the factor graph of [17].

Crowdsourcing (sec. V-A4, the paper's [34]): a later UE starts from the map (particles,
existence, undetected intensity) an earlier one built: :meth:`AngleSlam.feature_map`,
``prior_map=``, :func:`run_crowdsourced`.

One feature per resolution cell (:func:`distinct_features`; not in the paper). Angle-Extract
reports at most one path per dictionary cell in both angles at a point
(:mod:`processing.angle_extract`), so two map features whose paths lie within one cell of each
other in both AoD and AoA at every point of the estimated tracks were never measured apart:
one is a copy of the other (a new feature born from a measurement of a feature whose belief
had not yet converged), and the map keeps the more probable. The cell is the codebooks'
dictionary step, not a chosen number. Over the 24 raytrace bistatic suite scenes (from the
features and tracks ``bench/fidelity.py --kind bistatic --channel raytrace`` wrote) it removes
one or two features in 6 scenes, every one an extra, and the median map OSPA goes 2.92 ->
2.83 m (room 111: 2.54 -> 0.54 m, room 114: 2.05 -> 0.23 m); the same with half or 1.5 times
the cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import i0e

from instruments.antennas import wrap_angle_deg
from processing.imu import predict_states

__all__ = [
    "FALSE_ALARM_DENSITY_PER_RAD2",
    "AngleSlam",
    "Association",
    "FeatureEstimate",
    "FeatureMap",
    "SlamEstimate",
    "SlamParams",
    "TrackResult",
    "UeTrack",
    "associate_bp",
    "associate_exact",
    "crowdsourced_map",
    "distinct_features",
    "pa_path_angles_deg",
    "reflection_point_xy_m",
    "run_crowdsourced",
    "run_track",
    "second_order_path_angles_deg",
    "va_from_angles",
    "va_from_angles_jacobian_m2",
    "va_path_angles_deg",
]

#: f_false of eq. (30): false alarms uniform over AoD and AoA, in rad⁻².
FALSE_ALARM_DENSITY_PER_RAD2 = 1.0 / (2.0 * math.pi) ** 2

_TINY = 1e-300

#: UE/feature particle pairs over which the double bounces' clutter density is averaged.
_SECOND_ORDER_SAMPLES = 256

#: Density of the default new-feature prior over (AoD, AoA): uniform over the pairs whose rays
#: meet in front of both arrays, a quarter of the (2π)² angle torus (module docstring).
_VALID_ANGLE_DENSITY_PER_RAD2 = 1.0 / math.pi**2


# ----------------------------------------------------------------------------- parameters


def _check_number(name: str, v: object, unit: str, *, zero_ok: bool) -> None:
    """A finite real ``v`` > 0 (>= 0 with ``zero_ok``), or a ValueError naming ``name``."""
    if not (isinstance(v, int | float) and math.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
        what = "non-negative" if zero_ok else "positive"
        raise ValueError(f"{name} must be a {what} number of {unit}, got {v!r}")


@dataclass(frozen=True)
class SlamParams:
    """BP-SLAM parameters; defaults are scenario 1 of the paper (sec. V-A1, PARAMETERS.md).

    ``driving_noise_var_m2s4`` is σ_a² of the random acceleration (eqs. 19, 21);
    ``imu_driving_noise_var_m2s4`` replaces it on steps that have an accelerometer reading
    (``None``: keep σ_a²; scenario 2 of the paper uses 1e-5 with IMU). ``step_period_s`` is
    ΔT of eqs. (20), (22); with the paper's ``step_m`` = 0.8 m per step the UE speed prior is
    a ring of radius step_m / ΔT (random heading) with spread ``initial_speed_std_mps``.
    ``pa_prior_std_m`` spreads the PA particles about its known position;
    ``feature_jitter_std_m`` is the per-step regularisation of feature particles.
    ``undetected_mean_initial``, ``roi_radius_m`` and ``new_feature_prior`` define the
    undetected-feature model and f_new (module docstring); ``message_iterations`` the number
    of UE–feature message passes per step; ``association`` "bp" (the paper's iterative
    message passing) or "exact" (enumeration, M ≤ 16); ``bp_max_iterations`` and
    ``bp_tolerance`` stop the association messages. ``second_order_clutter``: the clutter
    intensity includes the double bounces the confirmed map predicts (module docstring,
    "Higher-order paths"; False: the paper's uniform clutter). ``pa_always_exists``: the PA's
    existence stays 1 (module docstring, "The PA"; False: the paper's existence update).
    """

    n_particles: int = 100_000
    driving_noise_var_m2s4: float = 0.0711
    imu_driving_noise_var_m2s4: float | None = None
    p_detect: float = 0.95
    p_survive: float = 0.999
    mu_false: float = 0.1
    mu_new: float = 1e-6
    detection_threshold: float = 0.5
    unreliability_threshold: float = 1e-4
    angle_std_deg: float = 6.0
    angle_std_floor_deg: float = 0.0
    heading_change_probability: float = 0.0
    step_period_s: float = 1.0
    step_m: float = 0.8
    initial_speed_std_mps: float = 0.2
    undetected_mean_initial: float = 1.0
    roi_radius_m: float = 30.0
    pa_prior_std_m: float = 0.05
    feature_jitter_std_m: float = 0.01
    new_feature_prior: Literal["angles", "area"] = "angles"
    association: Literal["bp", "exact"] = "bp"
    message_iterations: int = 2
    second_order_clutter: bool = True
    pa_always_exists: bool = True
    bp_max_iterations: int = 1000
    bp_tolerance: float = 1e-10
    seed: int | None = 0

    def __post_init__(self) -> None:
        if not isinstance(self.n_particles, int | np.integer) or self.n_particles < 10:
            raise ValueError(f"n_particles must be an integer >= 10, got {self.n_particles!r}")
        positive = (
            ("driving_noise_var_m2s4", "m^2/s^4"),
            ("mu_false", "false alarms per step"),
            ("mu_new", "new features per step"),
            ("angle_std_deg", "degrees"),
            ("step_period_s", "seconds"),
            ("roi_radius_m", "metres"),
            ("bp_tolerance", "(messages)"),
        )
        non_negative = (
            ("step_m", "metres"),
            ("initial_speed_std_mps", "m/s"),
            ("undetected_mean_initial", "features"),
            ("pa_prior_std_m", "metres"),
            ("feature_jitter_std_m", "metres"),
            ("angle_std_floor_deg", "degrees"),
        )
        for name, unit in positive:
            _check_number(name, getattr(self, name), unit, zero_ok=False)
        for name, unit in non_negative:
            _check_number(name, getattr(self, name), unit, zero_ok=True)
        v = self.imu_driving_noise_var_m2s4
        if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"imu_driving_noise_var_m2s4 must be None or positive, got {v!r}")
        v = self.heading_change_probability
        if not (isinstance(v, int | float) and 0 <= v <= 1):
            raise ValueError(f"heading_change_probability must be in [0, 1], got {v!r}")
        for name in ("p_detect", "p_survive"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v <= 1):
                raise ValueError(f"{name} must be a probability in (0, 1], got {v!r}")
        for name in ("detection_threshold", "unreliability_threshold"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v < 1):
                raise ValueError(f"{name} must be a probability in (0, 1), got {v!r}")
        if self.unreliability_threshold >= self.detection_threshold:
            raise ValueError(
                "unreliability_threshold must be below detection_threshold, got "
                f"{self.unreliability_threshold!r} >= {self.detection_threshold!r}"
            )
        if self.new_feature_prior not in ("angles", "area"):
            raise ValueError(
                f"new_feature_prior must be 'angles' or 'area', got {self.new_feature_prior!r}"
            )
        if self.association not in ("bp", "exact"):
            raise ValueError(f"association must be 'bp' or 'exact', got {self.association!r}")
        if not isinstance(self.message_iterations, int) or self.message_iterations < 1:
            raise ValueError(
                f"message_iterations must be a positive int, got {self.message_iterations!r}"
            )
        for name in ("second_order_clutter", "pa_always_exists"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.bp_max_iterations, int) or self.bp_max_iterations < 1:
            raise ValueError(
                f"bp_max_iterations must be a positive int, got {self.bp_max_iterations!r}"
            )
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"seed must be None or a non-negative int, got {self.seed!r}")

    @property
    def kappa(self) -> float:
        """von Mises concentration of one angle error, 1/σ² (σ in radians)."""
        return 1.0 / math.radians(self.angle_std_deg) ** 2

    @classmethod
    def from_processing(cls, processing: Any, **overrides: Any) -> SlamParams:
        """Build from a config section with the names of ``BistaticProcessing``.

        Reads ``n_particles``, ``driving_noise_var`` (m²/s⁴), ``p_detect``, ``p_survive``,
        ``mu_false``, ``mu_new``, ``detection_threshold``, ``unreliability_threshold``,
        ``angle_std_deg`` and ``seed`` where present; ``overrides`` win.
        """
        names = {f.name for f in fields(cls)}
        values: dict[str, Any] = {}
        for name in names:
            if hasattr(processing, name):
                values[name] = getattr(processing, name)
        if hasattr(processing, "driving_noise_var"):
            values["driving_noise_var_m2s4"] = float(processing.driving_noise_var)
        values.update(overrides)
        return cls(**values)


# ----------------------------------------------------------------------------- geometry


def _xy(value: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(
            f"{name} must be an x, y position (shape (..., 2)) in metres, got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite coordinates")
    return a


def _point(value: ArrayLike, name: str) -> np.ndarray:
    a = _xy(value, name)
    if a.shape != (2,):
        raise ValueError(f"{name} must be one x, y pair, got shape {a.shape}")
    return a


def _mirror(points: np.ndarray, va: np.ndarray, pa: np.ndarray) -> np.ndarray:
    """Mirror image of ``points`` in the perpendicular bisector of PA–VA (the wall)."""
    n = va - pa
    mid = 0.5 * (va + pa)
    k = np.sum((points - mid) * n, axis=-1, keepdims=True) / np.sum(n * n, axis=-1, keepdims=True)
    return points - 2.0 * k * n


def _angle_deg(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[..., 1], v[..., 0]))


def pa_path_angles_deg(ue_xy_m: ArrayLike, pa_xy_m: ArrayLike) -> np.ndarray:
    """(AoD, AoA) in global degrees of the LOS path PA → UE; shape (..., 2)."""
    u, p = _xy(ue_xy_m, "ue_xy_m"), _xy(pa_xy_m, "pa_xy_m")
    return np.stack([_angle_deg(u - p), _angle_deg(p - u)], axis=-1)


def reflection_point_xy_m(ue_xy_m: ArrayLike, va_xy_m: ArrayLike, pa_xy_m: ArrayLike) -> np.ndarray:
    """The RSP: intersection of the UE–VA line with the perpendicular bisector of PA–VA."""
    u, v, p = _xy(ue_xy_m, "ue_xy_m"), _xy(va_xy_m, "va_xy_m"), _xy(pa_xy_m, "pa_xy_m")
    n = v - p
    mid = 0.5 * (v + p)
    denom = np.sum((v - u) * n, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.sum((mid - u) * n, axis=-1, keepdims=True) / denom
    return u + lam * (v - u)


def va_path_angles_deg(ue_xy_m: ArrayLike, va_xy_m: ArrayLike, pa_xy_m: ArrayLike) -> np.ndarray:
    """(AoD, AoA) in global degrees of the specular path PA → RSP → UE of a VA, eqs. (1)-(2).

    AoA points from the UE toward the VA; the AoD points from the PA toward the RSP, i.e.
    toward the UE's mirror image in the wall. Shape (..., 2).
    """
    u, v, p = _xy(ue_xy_m, "ue_xy_m"), _xy(va_xy_m, "va_xy_m"), _xy(pa_xy_m, "pa_xy_m")
    return np.stack([_angle_deg(_mirror(u, v, p) - p), _angle_deg(v - u)], axis=-1)


def second_order_path_angles_deg(
    ue_xy_m: ArrayLike, va_first_xy_m: ArrayLike, va_second_xy_m: ArrayLike, pa_xy_m: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """(AoD, AoA) in global degrees of the double bounce PA → wall 1 → wall 2 → UE, and where
    it exists; shapes (..., 2) and (...).

    Wall k is the perpendicular bisector of PA–VA_k (``va_first_xy_m``: the wall the path
    leaves the PA toward; ``va_second_xy_m``: the wall it reaches the UE from). By the image
    method the path arrives from VA_12, the mirror image of VA_1 in wall 2: AoA = ∠(VA_12 − UE).
    Its second bounce R2 is where UE–VA_12 crosses wall 2, its first R1 where R2–VA_1 crosses
    wall 1, and AoD = ∠(R1 − PA). It exists where the UE is on the PA's side of both walls and
    each leg crosses its wall (the walls are infinite lines here: the 2-D model does not know
    their extent).
    """
    u = _xy(ue_xy_m, "ue_xy_m")
    v1 = _xy(va_first_xy_m, "va_first_xy_m")
    v2 = _xy(va_second_xy_m, "va_second_xy_m")
    p = _xy(pa_xy_m, "pa_xy_m")
    n1, n2 = v1 - p, v2 - p
    mid1, mid2 = 0.5 * (v1 + p), 0.5 * (v2 + p)

    def side(x: np.ndarray, mid: np.ndarray, n: np.ndarray) -> np.ndarray:
        return np.sum((x - mid) * n, axis=-1)  # < 0 on the PA's side

    def crossing(a: np.ndarray, b: np.ndarray, mid: np.ndarray, n: np.ndarray) -> np.ndarray:
        denom = np.sum((b - a) * n, axis=-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.sum((mid - a) * n, axis=-1, keepdims=True) / denom
        return a + lam * (b - a)

    v12 = _mirror(v1, v2, p)
    r2 = crossing(u, v12, mid2, n2)
    r1 = crossing(r2, v1, mid1, n1)
    with np.errstate(invalid="ignore"):
        exists = (
            (side(u, mid1, n1) < 0)
            & (side(u, mid2, n2) < 0)
            & (side(v12, mid2, n2) > 0)
            & (side(r2, mid1, n1) < 0)
            & np.all(np.isfinite(r1), axis=-1)
        )
    return np.stack([_angle_deg(r1 - p), _angle_deg(v12 - u)], axis=-1), exists


def _va_from_directions(
    ct: np.ndarray,
    st: np.ndarray,
    cp: np.ndarray,
    sp: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    pa_xy: np.ndarray,
    *,
    jacobian: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """VA x, y, validity and optionally |det ∂p_va/∂(θ, φ)| (m²/rad²) of eqs. (1)-(3).

    Inputs are the AoD direction e_θ = (ct, st), the AoA direction e_φ = (cp, sp) and
    d = p_u − p_pa = (dx, dy). The rays p_pa + s e_θ and p_u + t e_φ meet at the RSP with
    s = (d × e_φ)/(e_θ × e_φ) and t = (d × e_θ)/(e_θ × e_φ); then ‖p_rsp − p_pa‖ = s and
    eq. (3) gives p_va = p_rsp + s e_φ = p_pa + s (e_θ + e_φ). Valid where s > 0 and t > 0
    (the RSP lies in front of both arrays).
    """
    c = ct * sp - st * cp  # e_θ × e_φ = sin(φ − θ)
    safe = np.abs(c) > 1e-12
    inv_c = 1.0 / np.where(safe, c, 1.0)
    s = (dx * sp - dy * cp) * inv_c
    t = (dx * st - dy * ct) * inv_c
    valid = safe & (s > 0) & (t > 0)
    sx, sy = ct + cp, st + sp
    vx, vy = pa_xy[0] + s * sx, pa_xy[1] + s * sy
    if not jacobian:
        return vx, vy, valid, None
    ds_dt = s * (ct * cp + st * sp) * inv_c  # ∂s/∂θ = s cot(φ − θ)
    ds_dp = (dx * cp + dy * sp) * inv_c - ds_dt
    jtx, jty = ds_dt * sx - s * st, ds_dt * sy + s * ct
    jpx, jpy = ds_dp * sx - s * sp, ds_dp * sy + s * cp
    return vx, vy, valid, np.abs(jtx * jpy - jty * jpx)


def _angle_args(
    aod_deg: ArrayLike, aoa_deg: ArrayLike, ue_xy_m: ArrayLike, pa_xy_m: ArrayLike
) -> tuple[np.ndarray, ...]:
    u, p = _xy(ue_xy_m, "ue_xy_m"), _xy(pa_xy_m, "pa_xy_m")
    if p.shape != (2,):
        raise ValueError(f"pa_xy_m must be one x, y position, got shape {p.shape}")
    theta = np.radians(np.asarray(aod_deg, dtype=float))
    phi = np.radians(np.asarray(aoa_deg, dtype=float))
    d = u - p
    return np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi), d[..., 0], d[..., 1], p


def va_from_angles(
    aod_deg: ArrayLike, aoa_deg: ArrayLike, ue_xy_m: ArrayLike, pa_xy_m: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """VA position (..., 2) from a measured (AoD, AoA) pair and known UE/PA, eqs. (1)-(3).

    Returns the positions and a boolean array saying where the two rays meet in front of
    both arrays (elsewhere the position is meaningless).
    """
    vx, vy, valid, _ = _va_from_directions(*_angle_args(aod_deg, aoa_deg, ue_xy_m, pa_xy_m))
    return np.stack([vx, vy], axis=-1), valid


def va_from_angles_jacobian_m2(
    aod_deg: ArrayLike, aoa_deg: ArrayLike, ue_xy_m: ArrayLike, pa_xy_m: ArrayLike
) -> np.ndarray:
    """|det ∂p_va/∂(θ, φ)| of the map of :func:`va_from_angles`, in m² per rad²."""
    args = _angle_args(aod_deg, aoa_deg, ue_xy_m, pa_xy_m)
    *_, jac = _va_from_directions(*args, jacobian=True)
    assert jac is not None
    return jac


# ----------------------------------------------------------------------------- association


@dataclass(frozen=True)
class Association:
    """Marginals of the data association and the messages to the legacy features.

    ``p_legacy[i, m]``: probability that legacy feature i generated measurement m (column 0:
    none). ``p_not_legacy[m]``: probability that measurement m came from no legacy feature
    (a new feature or a false alarm). ``kappa[i, m - 1]``: the message from the association
    to feature i, the weight of a_i = m relative to a_i = 0, such that p_legacy[i, m] ∝
    legacy_weights[i, m] kappa[i, m - 1] (and ∝ legacy_weights[i, 0] for m = 0).
    """

    p_legacy: np.ndarray
    p_not_legacy: np.ndarray
    kappa: np.ndarray
    iterations: int


def _check_association_inputs(
    legacy_weights: ArrayLike, not_legacy_weights: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    beta = np.asarray(legacy_weights, dtype=float)
    xi = np.asarray(not_legacy_weights, dtype=float)
    if beta.ndim != 2 or beta.shape[1] < 1:
        raise ValueError(f"legacy_weights must be (K, M + 1), got shape {beta.shape}")
    if xi.ndim != 1 or xi.shape[0] != beta.shape[1] - 1:
        raise ValueError(
            f"not_legacy_weights must have M = {beta.shape[1] - 1} entries, got shape {xi.shape}"
        )
    if not (np.all(np.isfinite(beta)) and np.all(beta >= 0)):
        raise ValueError("legacy_weights must be finite and non-negative")
    if beta.shape[0] and not np.all(beta[:, 0] > 0):
        raise ValueError("legacy_weights[:, 0] (feature missed or absent) must be positive")
    if not (np.all(np.isfinite(xi)) and np.all(xi > 0)):
        raise ValueError("not_legacy_weights must be finite and positive")
    return beta, xi


def associate_bp(
    legacy_weights: ArrayLike,
    not_legacy_weights: ArrayLike,
    *,
    max_iterations: int = 1000,
    tolerance: float = 1e-10,
) -> Association:
    """Data association by iterative message passing (Leitinger [17] / Williams-Lau).

    ``legacy_weights`` β (K, M + 1): β_i(0) for "feature i generates no measurement" and
    β_i(m) for "feature i generates measurement m" (eq. 33, averaged over the predicted
    beliefs). ``not_legacy_weights`` ξ (M,): weight of "measurement m is not from a legacy
    feature", 1 + ν_m (false alarm or new feature, eq. 34). The exclusion constraint
    Ψ(a, b) of eqs. (25)-(26) is enforced by the messages between the feature-oriented a_i
    and the measurement-oriented b_m:

        μ_{i→m} = β_i(m) / (β_i(0) + Σ_{m'≠m} β_i(m') ν_{m'→i}),
        ν_{m→i} = 1 / (ξ_m + Σ_{i'≠i} μ_{i'→m}),

    iterated from ν = 1 until the largest change of ν is below ``tolerance``. The beliefs
    are p(a_i = m) ∝ β_i(m) ν_{m→i}, p(b_m = 0) = ξ_m / (ξ_m + Σ_i μ_{i→m}).

    These are exact marginals when the association graph is a tree (one legacy feature or
    one measurement); otherwise the graph has loops and they are the (convergent, Williams
    and Lau 2014) loopy-BP approximation. :func:`associate_exact` gives exact marginals.
    """
    beta, xi = _check_association_inputs(legacy_weights, not_legacy_weights)
    k, m = beta.shape[0], beta.shape[1] - 1
    if k == 0 or m == 0:
        p_legacy = np.zeros_like(beta)
        if k:
            p_legacy[:, 0] = 1.0
        return Association(p_legacy, np.ones(m), np.zeros((k, m)), 0)
    b0, bm = beta[:, :1], beta[:, 1:]
    nu = np.ones((k, m))
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported below
        prod = bm * nu
        mu = bm / (b0 + prod.sum(axis=1, keepdims=True) - prod)
        nu_next = 1.0 / (xi[None, :] + mu.sum(axis=0, keepdims=True) - mu)
        change = float(np.max(np.abs(nu_next - nu)))
        nu = nu_next
        if change < tolerance:
            break
    prod = bm * nu
    mu = bm / (b0 + prod.sum(axis=1, keepdims=True) - prod)
    p_legacy = np.concatenate([b0, prod], axis=1)
    p_legacy /= p_legacy.sum(axis=1, keepdims=True)
    p_not_legacy = xi / (xi + mu.sum(axis=0))
    return Association(p_legacy, p_not_legacy, nu, iterations)


_EXACT_MAX_MEASUREMENTS = 16


def associate_exact(legacy_weights: ArrayLike, not_legacy_weights: ArrayLike) -> Association:
    """Exact association marginals of the same model as :func:`associate_bp`.

    p(a) ∝ Ψ(a) Π_i β_i(a_i) Π_{m not used by a} ξ_m, summed exactly by dynamic programming
    over the subsets of used measurements (2^M states, so M ≤ 16). ``kappa`` is the exact
    extrinsic message p(a_i = m) β_i(0) / (p(a_i = 0) β_i(m)).
    """
    beta, xi = _check_association_inputs(legacy_weights, not_legacy_weights)
    k, m = beta.shape[0], beta.shape[1] - 1
    if m > _EXACT_MAX_MEASUREMENTS:
        raise ValueError(
            f"exact association handles at most {_EXACT_MAX_MEASUREMENTS} measurements, got {m}"
        )
    masks = np.arange(1 << m)
    bits = ((masks[:, None] >> np.arange(m)) & 1).astype(bool)  # (2^M, M)
    unused = np.prod(np.where(bits, 1.0, xi[None, :]), axis=1)  # Π_{m ∉ S} ξ_m

    def subset_weights(rows: np.ndarray) -> np.ndarray:
        f = np.zeros(1 << m)
        f[0] = 1.0
        for b in rows:  # loop over features (a handful), vectorised over subsets
            g = f * b[0]
            for j in range(m):
                has = bits[:, j]
                g[has] += f[masks[has] ^ (1 << j)] * b[j + 1]
            f = g
        return f

    full = subset_weights(beta)
    z = float(np.sum(full * unused))
    p_not_legacy = np.array([np.sum(full[~bits[:, j]] * unused[~bits[:, j]]) / z for j in range(m)])
    p_legacy = np.zeros_like(beta)
    for i in range(k):
        rest = subset_weights(np.delete(beta, i, axis=0))
        p_legacy[i, 0] = beta[i, 0] * np.sum(rest * unused)
        for j in range(m):
            free = ~bits[:, j]
            p_legacy[i, j + 1] = beta[i, j + 1] * np.sum(rest[free] * unused[free]) / xi[j]
    p_legacy /= p_legacy.sum(axis=1, keepdims=True) if k else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(
            beta[:, 1:] > 0,
            p_legacy[:, 1:] * beta[:, :1] / (p_legacy[:, :1] * beta[:, 1:]),
            0.0,
        )
    return Association(p_legacy, p_not_legacy, kappa, 1)


# ----------------------------------------------------------------------------- results


class FeatureEstimate(NamedTuple):
    """One map feature: id, kind ('pa' or 'va'), MMSE position (eq. 18), existence (eq. 16)."""

    id: int
    kind: str
    xy: tuple[float, float]
    existence: float


@dataclass(frozen=True)
class SlamEstimate:
    """The result of one SLAM step: UE MMSE position/covariance (eq. 15) and the map."""

    step: int
    ue_xy: np.ndarray
    ue_cov: np.ndarray
    ue_velocity_mps: np.ndarray
    features: list[FeatureEstimate]

    def feature_xy_m(self) -> np.ndarray:
        """Positions (n, 2) of the mapped features, for :func:`processing.metrics.ospa`."""
        return np.array([f.xy for f in self.features], dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class FeatureMap:
    """A snapshot of the feature beliefs, to hand on to another UE (crowdsourcing)."""

    particles_xy_m: np.ndarray  # (K, N, 2)
    existence: np.ndarray  # (K,)
    is_pa: np.ndarray  # (K,) bool
    ids: np.ndarray  # (K,) int
    undetected_mean: float
    next_id: int


# ----------------------------------------------------------------------------- the filter


def _systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of each row of ``weights`` (R, N); returns indices (R, N).

    Row r draws the N points (u_r + j)/N, j = 0..N-1, against its normalised CDF; particle i
    is copied once per point in [cdf_{i-1}, cdf_i). Counting the points instead of searching
    for them keeps this O(R N).
    """
    r, n = weights.shape
    total = weights.sum(axis=1, keepdims=True)
    w = np.where(total > 0, weights, 1.0)
    cdf = np.cumsum(w, axis=1)
    cdf /= cdf[:, -1:]
    below = np.clip(np.ceil(cdf * n - rng.random((r, 1))), 0, n).astype(np.int64)
    below[:, -1] = n
    counts = np.diff(below, axis=1, prepend=0)
    flat = np.repeat(np.arange(r * n), counts.ravel())
    return flat.reshape(r, n) - (np.arange(r) * n)[:, None]


def _gather(xy: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """xy[k][:, idx[k]] for every feature k of xy (K, 2, N); a loop over features only."""
    out = np.empty_like(xy)
    for k in range(xy.shape[0]):
        np.take(xy[k], idx[k], axis=1, out=out[k])
    return out


def _normalised_exp(log_w: np.ndarray) -> np.ndarray:
    """exp(log_w) normalised to sum 1 along the last axis, computed stably."""
    w = np.exp(log_w - np.max(log_w, axis=-1, keepdims=True))
    return w / w.sum(axis=-1, keepdims=True)


def _measurements_rad(measurements: ArrayLike) -> np.ndarray:
    z = np.asarray(measurements, dtype=float)
    if z.size == 0:
        return np.zeros((0, 2))
    if z.ndim != 2 or z.shape[1] != 2:
        raise ValueError(
            f"measurements must be an (L, 2) array of [aod_deg, aoa_deg], got shape {z.shape}"
        )
    if not np.all(np.isfinite(z)):
        raise ValueError("measurements contain non-finite angles")
    return np.radians(z)


class _Passes(NamedTuple):
    """What one step's message passing leaves for the updates (:meth:`AngleSlam.step`)."""

    log_w: np.ndarray  # (N,) log messages of all legacy features to the UE particles
    to_feature: np.ndarray  # (K, N) UE belief as each legacy feature sees it
    to_new: np.ndarray  # (N,) UE belief given all legacy features
    wf: np.ndarray  # (K, N) legacy feature messages
    nu_new: np.ndarray  # (M,) ν_m of eq. (34)
    assoc: Association
    new_xy: np.ndarray  # (M, 2, N) samples of the potential new features
    new_w: np.ndarray  # (M, N) their importance weights


class AngleSlam:
    """Particle BP-SLAM on angle-only measurements, one UE, one PA (module docstring).

    ``pa_xy_m``: the PA's known position; ``ue_initial_xy_m``: the UE's known position at
    the first step. ``prior_map`` (from :meth:`feature_map` of an earlier UE) replaces the
    PA-only initial map. ``ue_initial_velocity_mps`` fixes the initial velocity instead of
    the ring prior of :class:`SlamParams`. ``seed`` overrides ``params.seed``.

    Internally the feature particles are stored as (K, 2, N) with the PA features first.
    """

    def __init__(
        self,
        params: SlamParams,
        pa_xy_m: ArrayLike,
        ue_initial_xy_m: ArrayLike,
        *,
        prior_map: FeatureMap | None = None,
        ue_initial_velocity_mps: ArrayLike | None = None,
        seed: int | None = None,
    ) -> None:
        if not isinstance(params, SlamParams):
            raise TypeError(f"params must be a SlamParams, got {type(params).__name__}")
        self.params = params
        self._pa_known = _point(pa_xy_m, "pa_xy_m")
        ue0 = _point(ue_initial_xy_m, "ue_initial_xy_m")
        self._rng = rng = np.random.default_rng(params.seed if seed is None else seed)
        n = params.n_particles
        self._agent = np.empty((n, 4))
        self._agent[:, :2] = ue0
        if ue_initial_velocity_mps is not None:
            v0 = _point(ue_initial_velocity_mps, "ue_initial_velocity_mps")
            self._agent[:, 2:] = v0
        else:
            self._agent[:, 2:] = self._ring_velocities(n)
        if prior_map is None:
            self._xy = self._pa_known[None, :, None] + params.pa_prior_std_m * rng.standard_normal(
                (1, 2, n)
            )
            self._existence = np.ones(1)
            self._n_pa = 1
            self._ids = np.zeros(1, dtype=np.int64)
            self._next_id = 1
            self._undetected = float(params.undetected_mean_initial)
        else:
            self._load_map(prior_map)
        self._pa_hat = self._pa_estimate()
        self._step = 0

    def _ring_velocities(self, n: int) -> np.ndarray:
        """n velocities (n, 2) of the ring prior: speed step_m / ΔT ± its spread, any heading."""
        prm, rng = self.params, self._rng
        speed = prm.step_m / prm.step_period_s + prm.initial_speed_std_mps * rng.standard_normal(n)
        heading = rng.uniform(-math.pi, math.pi, n)
        return np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=1)

    # -- map hand-over ------------------------------------------------------------------

    def _load_map(self, prior: FeatureMap) -> None:
        if not isinstance(prior, FeatureMap):
            raise TypeError(f"prior_map must be a FeatureMap, got {type(prior).__name__}")
        p = np.asarray(prior.particles_xy_m, dtype=float)
        r = np.asarray(prior.existence, dtype=float)
        is_pa = np.asarray(prior.is_pa, dtype=bool)
        ids = np.asarray(prior.ids, dtype=np.int64)
        k = len(r)
        if p.ndim != 3 or p.shape[0] != k or p.shape[2] != 2 or p.shape[1] < 1:
            raise ValueError(f"prior_map particles must be (K, N, 2) for K={k}, got {p.shape}")
        if is_pa.shape != (k,) or ids.shape != (k,):
            raise ValueError("prior_map is_pa and ids must have one entry per feature")
        if not (np.all(np.isfinite(p)) and np.all((r >= 0) & (r <= 1))):
            raise ValueError("prior_map holds non-finite particles or existence outside [0, 1]")
        n = self.params.n_particles
        if p.shape[1] != n:  # re-draw to this filter's particle count
            idx = self._rng.integers(0, p.shape[1], size=(k, n))
            p = np.take_along_axis(p, idx[:, :, None], axis=1)
        order = np.argsort(~is_pa, kind="stable")  # PA features first
        self._xy = np.ascontiguousarray(p[order].transpose(0, 2, 1))
        self._existence = r[order].copy()
        self._n_pa = int(np.count_nonzero(is_pa))
        self._ids = ids[order].copy()
        self._next_id = max(int(prior.next_id), int(ids.max(initial=-1)) + 1)
        self._undetected = float(prior.undetected_mean)

    def feature_map(self) -> FeatureMap:
        """The current feature beliefs (particles, existence), for a later UE."""
        is_pa = np.zeros(len(self._existence), dtype=bool)
        is_pa[: self._n_pa] = True
        return FeatureMap(
            particles_xy_m=self._xy.transpose(0, 2, 1).copy(),
            existence=self._existence.copy(),
            is_pa=is_pa,
            ids=self._ids.copy(),
            undetected_mean=self._undetected,
            next_id=self._next_id,
        )

    # -- estimates ----------------------------------------------------------------------

    def _pa_estimate(self) -> np.ndarray:
        if self._n_pa:
            i = int(np.argmax(self._existence[: self._n_pa]))
            return self._xy[i].mean(axis=1)
        return self._pa_known

    def features(self, *, include_unconfirmed: bool = False) -> list[FeatureEstimate]:
        """MMSE features (eq. 18) with existence (eq. 16) above the detection threshold
        (all kept features with ``include_unconfirmed``)."""
        means = self._xy.mean(axis=2)
        out = []
        for k in range(len(self._existence)):
            r = float(self._existence[k])
            if include_unconfirmed or r > self.params.detection_threshold:
                kind = "pa" if k < self._n_pa else "va"
                xy = (float(means[k, 0]), float(means[k, 1]))
                out.append(FeatureEstimate(int(self._ids[k]), kind, xy, r))
        return out

    @property
    def step_index(self) -> int:
        """Number of steps processed so far."""
        return self._step

    # -- one step -----------------------------------------------------------------------

    def _predict(self, imu_accel: np.ndarray | None) -> None:
        """Prediction: UE by eq. (19) or (21); features by eq. (28) plus a small jitter."""
        prm, rng = self.params, self._rng
        var = prm.driving_noise_var_m2s4
        if imu_accel is not None and prm.imu_driving_noise_var_m2s4 is not None:
            var = prm.imu_driving_noise_var_m2s4
        previous = self._agent
        self._agent = predict_states(
            previous,
            prm.step_period_s,
            accel_mps2=imu_accel,
            driving_noise_var_m2s4=var,
            rng=rng,
        )
        if prm.heading_change_probability > 0 and imu_accel is None:
            # the UE may leave a track point in any direction (module docstring, "Motion"):
            # that share of the particles takes a new velocity from the ring prior
            turn = np.flatnonzero(rng.random(len(previous)) < prm.heading_change_probability)
            v = self._ring_velocities(turn.size)
            self._agent[turn] = predict_states(
                np.concatenate([previous[turn, :2], v], axis=1),
                prm.step_period_s,
                driving_noise_var_m2s4=var,
                rng=rng,
            )
        self._existence = self._existence * prm.p_survive
        if prm.pa_always_exists:
            self._existence[: self._n_pa] = 1.0
        if prm.feature_jitter_std_m > 0 and len(self._existence):
            # uniform regularisation kernel of standard deviation feature_jitter_std_m
            jitter = rng.random(self._xy.shape)
            jitter -= 0.5
            jitter *= math.sqrt(12.0) * prm.feature_jitter_std_m
            self._xy += jitter
        self._undetected = self._undetected * prm.p_survive + prm.mu_new

    def _legacy_likelihoods(
        self, z: np.ndarray, kappa: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """P_d(u_n, p_{i,n}) f(z_m | u_n, p_{i,n}) (K, M, N) in rad⁻², and P_d (K, N).

        ``kappa`` (M, 2): von Mises concentrations of each measurement's AoD and AoA.

        The path directions are computed in float32 (unit vectors to ~1e-7, far below the
        angle noise); the likelihoods themselves in float64.
        """
        prm = self.params
        f32 = np.float32
        ux, uy = self._agent[:, 0].astype(f32), self._agent[:, 1].astype(f32)
        xy = self._xy.astype(f32)
        k_feat, n, npa = xy.shape[0], xy.shape[2], self._n_pa
        e = np.empty((k_feat, 4, n), dtype=f32)  # unit vectors: AoD x, y; AoA x, y
        pd = np.full((k_feat, n), prm.p_detect)
        tiny = f32(1e-30)
        if npa:
            dx, dy = xy[:npa, 0] - ux, xy[:npa, 1] - uy  # UE → PA
            inv = f32(1.0) / np.sqrt(dx * dx + dy * dy + tiny)
            np.multiply(dx, inv, out=e[:npa, 2])  # AoA: UE → PA
            np.multiply(dy, inv, out=e[:npa, 3])
            np.negative(e[:npa, 2], out=e[:npa, 0])  # AoD: PA → UE
            np.negative(e[:npa, 3], out=e[:npa, 1])
        if npa < k_feat:
            vx, vy = xy[npa:, 0], xy[npa:, 1]
            px, py = f32(self._pa_hat[0]), f32(self._pa_hat[1])
            nx, ny = vx - px, vy - py  # wall normal (PA → VA)
            side = (ux - f32(0.5) * (vx + px)) * nx + (uy - f32(0.5) * (vy + py)) * ny
            k2 = side * (f32(2.0) / (nx * nx + ny * ny + tiny))
            mx, my = ux - px - k2 * nx, uy - py - k2 * ny  # PA → UE mirrored in the wall
            inv = f32(1.0) / np.sqrt(mx * mx + my * my + tiny)
            np.multiply(mx, inv, out=e[npa:, 0])
            np.multiply(my, inv, out=e[npa:, 1])
            ax, ay = vx - ux, vy - uy  # UE → VA
            inv = f32(1.0) / np.sqrt(ax * ax + ay * ay + tiny)
            np.multiply(ax, inv, out=e[npa:, 2])
            np.multiply(ay, inv, out=e[npa:, 3])
            pd[npa:] = np.where(side < 0, prm.p_detect, 0.0)  # UE on the PA's side of the wall
        k_d, k_a = kappa[:, 0], kappa[:, 1]
        zmat = np.stack(
            [
                k_d * np.cos(z[:, 0]),
                k_d * np.sin(z[:, 0]),
                k_a * np.cos(z[:, 1]),
                k_a * np.sin(z[:, 1]),
            ]
        )
        lik = np.matmul(zmat.T, e.astype(np.float64))  # κ_d cos(ΔAoD) + κ_a cos(ΔAoA)
        lik -= (k_d + k_a)[None, :, None]
        np.exp(lik, out=lik)
        norm = 1.0 / ((2.0 * math.pi) ** 2 * i0e(k_d) * i0e(k_a))
        lik *= norm[None, :, None]
        lik *= pd[:, None, :]
        return lik, pd

    def _new_feature_samples(
        self, z: np.ndarray, std_rad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Samples (M, 2, N) of the potential new VAs, one per UE particle, and weights (M, N)
        f_new(p | u) f(z_m | u, p) / q(p | z_m, u), whose mean over the UE belief is the
        integral of eq. (34).

        Proposal q: each angle is offset from the measurement by δ = atan(g), g logistic with
        the standard deviation σ of the angle noise (drawn as b ln(v / (1 − v)), v uniform;
        heavier-tailed than the von Mises target, as an importance proposal should be), and
        the perturbed direction (e_z + g n_z)/√(1 + g²) is mapped by eq. (3). The weight
        divides the von Mises likelihood by q(δ) = v (1 − v)(1 + g²)/b. q covers |δ| < 90°,
        where the von Mises mass is all but 1 for any σ of practical interest. f_new is not
        renormalised after the ROI cut, which lowers ν by the (small) mass outside. The offsets
        of particle n are shared by the M candidate features (each candidate is still an
        exact importance sample of its own belief); the ray geometry runs in float32.
        """
        prm, rng = self.params, self._rng
        n = prm.n_particles
        kappa = 1.0 / std_rad**2  # (M, 2)
        b = std_rad * (math.sqrt(3.0) / math.pi)  # logistic scales (M, 2)
        v = rng.random((2, n))
        np.clip(v, 1e-12, 1.0 - 1e-12, out=v)
        logit = np.log(v / (1.0 - v))
        log_v = np.log(v * (1.0 - v))
        g = b[:, :, None] * logit[None, :, :]  # (M, 2, N)
        g2 = g * g
        cos_off = 1.0 / np.sqrt(1.0 + g2)
        log_ratio = np.sum(kappa[:, :, None] * (cos_off - 1.0) - log_v[None] - np.log1p(g2), axis=1)
        log_ratio += np.sum(np.log(b) - np.log(2.0 * math.pi * i0e(kappa)), axis=1)[:, None]
        f32 = np.float32
        g, cos_off = g.astype(f32), cos_off.astype(f32)
        cz, sz = np.cos(z).astype(f32), np.sin(z).astype(f32)
        ct = (cz[:, 0, None] - g[:, 0] * sz[:, 0, None]) * cos_off[:, 0]
        st = (sz[:, 0, None] + g[:, 0] * cz[:, 0, None]) * cos_off[:, 0]
        cp = (cz[:, 1, None] - g[:, 1] * sz[:, 1, None]) * cos_off[:, 1]
        sp = (sz[:, 1, None] + g[:, 1] * cz[:, 1, None]) * cos_off[:, 1]
        pa = self._pa_hat.astype(f32)
        dx = self._agent[:, 0].astype(f32) - pa[0]
        dy = self._agent[:, 1].astype(f32) - pa[1]
        area = prm.new_feature_prior == "area"
        vx, vy, valid, jac = _va_from_directions(ct, st, cp, sp, dx, dy, pa, jacobian=area)
        keep = valid & ((vx - pa[0]) ** 2 + (vy - pa[1]) ** 2 < f32(prm.roi_radius_m**2))
        if area:
            assert jac is not None
            prior = jac.astype(np.float64) / (math.pi * prm.roi_radius_m**2)
        else:
            prior = np.full((1, n), _VALID_ANGLE_DENSITY_PER_RAD2)
        w = np.where(keep, prior * np.exp(log_ratio), 0.0)
        return np.stack([vx, vy], axis=1).astype(np.float64), w

    def _angle_std_rad(self, m: int, angle_std_deg: ArrayLike | None) -> np.ndarray:
        """(M, 2) standard deviations in radians, the floor added in quadrature."""
        prm = self.params
        if angle_std_deg is None:
            std = np.full((m, 2), prm.angle_std_deg)
        else:
            std = np.asarray(angle_std_deg, dtype=float).reshape(-1, 2) if m else np.zeros((0, 2))
            if std.shape != (m, 2) or not np.all(np.isfinite(std)) or np.any(std < 0):
                raise ValueError(
                    f"angle_std_deg must be ({m}, 2) finite standard deviations >= 0 in "
                    f"degrees, one [aod, aoa] pair per measurement, got shape {std.shape}"
                )
        std = np.sqrt(std**2 + prm.angle_std_floor_deg**2)
        if np.any(std <= 0):
            raise ValueError("angle standard deviations must be > 0 (set angle_std_floor_deg)")
        return np.radians(std)

    def _clutter_intensity(self, z: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        """Clutter intensity at each measurement (M,), in rad⁻² per step: the paper's
        μ_false f_false plus, with ``second_order_clutter``, the double bounces of every ordered
        pair of confirmed VAs (module docstring, "Higher-order paths")."""
        prm = self.params
        m = z.shape[0]
        uniform = np.full(m, prm.mu_false * FALSE_ALARM_DENSITY_PER_RAD2)
        conf = np.flatnonzero(self._existence[self._n_pa :] > prm.detection_threshold)
        conf += self._n_pa
        if not prm.second_order_clutter or m == 0 or conf.size < 2:
            return uniform
        n = prm.n_particles
        sub = np.unique(np.linspace(0, n - 1, min(n, _SECOND_ORDER_SAMPLES)).astype(np.int64))
        ue = self._agent[sub, :2]  # (S, 2): the predicted UE belief, thinned
        pairs = [(i, j) for i in conf for j in conf if i != j]
        first = np.stack([self._xy[i][:, sub].T for i, _ in pairs])  # (P, S, 2)
        second = np.stack([self._xy[j][:, sub].T for _, j in pairs])
        angles, exists = second_order_path_angles_deg(ue[None], first, second, self._pa_hat)
        ang = np.radians(angles)  # (P, S, 2)
        k_d, k_a = kappa[:, 0], kappa[:, 1]
        lik = k_d[None, None, :] * (np.cos(z[None, None, :, 0] - ang[..., 0, None]) - 1.0)
        lik += k_a[None, None, :] * (np.cos(z[None, None, :, 1] - ang[..., 1, None]) - 1.0)
        np.exp(lik, out=lik)  # (P, S, M)
        lik /= ((2.0 * math.pi) ** 2 * i0e(k_d) * i0e(k_a))[None, None, :]
        r = self._existence
        weight = np.array([r[i] * r[j] for i, j in pairs]) * prm.p_detect
        expected = np.mean(np.where(exists[..., None], lik, 0.0), axis=1)  # (P, M)
        return uniform + weight @ expected

    def _message_passing(self, z: np.ndarray, std_rad: np.ndarray, kappa: np.ndarray) -> _Passes:
        """Steps 2-4 of the module docstring: measurement evaluation (eqs. 33-34), the
        association (Appendix A) and the legacy features' messages to the UE, repeated
        ``message_iterations`` times."""
        prm = self.params
        m, n = z.shape[0], prm.n_particles
        r = self._existence
        k_feat = len(r)
        clutter = self._clutter_intensity(z, kappa)  # (M,)

        if k_feat:
            pd_lik, pd = self._legacy_likelihoods(z, kappa)
        else:
            pd_lik, pd = np.zeros((0, m, n)), np.zeros((0, n))
        if m:
            new_xy, new_w = self._new_feature_samples(z, std_rad)
        else:
            new_xy, new_w = np.zeros((0, 2, n)), np.zeros((0, n))

        # Message passing. to_feature[i]: the UE belief as feature i sees it (the prediction
        # times the messages of all other legacy features); to_new: the UE belief given all
        # legacy features. The first pass uses the prediction alone (Leitinger's schedule);
        # each further pass refines both with the messages of the previous one.
        to_feature = np.full((k_feat, n), 1.0 / n)
        to_new = np.full(n, 1.0 / n)
        for it in range(prm.message_iterations):
            # measurement evaluation, eqs. (33)-(34)
            beta = np.empty((k_feat, m + 1))
            beta[:, 0] = 1.0 - r * np.sum(to_feature * pd, axis=1)
            beta[:, 1:] = r[:, None] * np.matmul(pd_lik, to_feature[:, :, None])[:, :, 0]
            beta[:, 1:] /= clutter[None, :]
            nu_new = self._undetected * prm.p_detect * (new_w @ to_new) / clutter
            # probabilistic data association (Appendix A)
            if prm.association == "exact":
                assoc = associate_exact(beta, 1.0 + nu_new)
            else:
                assoc = associate_bp(
                    beta,
                    1.0 + nu_new,
                    max_iterations=prm.bp_max_iterations,
                    tolerance=prm.bp_tolerance,
                )
            # messages from the legacy features to the UE
            wf = (1.0 - pd) + np.matmul((assoc.kappa / clutter)[:, None, :], pd_lik)[:, 0, :]
            log_t = np.log((1.0 - r)[:, None] + r[:, None] * wf)
            log_w = log_t.sum(axis=0)
            if it + 1 < prm.message_iterations:
                to_feature = _normalised_exp(log_w[None, :] - log_t)
                to_new = _normalised_exp(log_w)
        return _Passes(log_w, to_feature, to_new, wf, nu_new, assoc, new_xy, new_w)

    def _update_ue(self, log_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The UE's MMSE estimate (eq. 15) and covariance; its particles resampled."""
        w = _normalised_exp(log_w)
        mean = w @ self._agent
        dxy = self._agent[:, :2] - mean[:2]
        cov = (dxy * w[:, None]).T @ dxy
        self._agent = self._agent[_systematic_resample(w[None, :], self._rng)[0]]
        return mean, cov

    def _update_features(self, passes: _Passes, m: int) -> None:
        """Existence of the legacy features (eq. 16) and of the new ones, P(b_m = 0) ν_m /
        (1 + ν_m); features below the unreliability threshold are pruned, the others'
        beliefs resampled (only those, to save the work on the many pruned candidates)."""
        prm, rng = self.params, self._rng
        n = prm.n_particles
        r = self._existence
        k_feat = len(r)
        thr = prm.unreliability_threshold
        parts_xy, parts_r, parts_id = [], [], []
        if k_feat:
            weights = passes.to_feature * passes.wf
            alive = r * np.sum(weights, axis=1)
            r_leg = alive / (alive + (1.0 - r))
            if prm.pa_always_exists:
                r_leg[: self._n_pa] = 1.0  # the BS is there (module docstring, "The PA")
            keep = r_leg >= thr
            self._n_pa = int(np.count_nonzero(keep[: self._n_pa]))
            if np.any(keep):
                idx = _systematic_resample(weights[keep], rng)
                parts_xy.append(_gather(self._xy[keep], idx))
                parts_r.append(r_leg[keep])
                parts_id.append(self._ids[keep])
        if m:
            nu_new = passes.nu_new
            r_new = passes.assoc.p_not_legacy * nu_new / (1.0 + nu_new)
            keep = r_new >= thr
            if np.any(keep):
                idx = _systematic_resample(passes.new_w[keep] * passes.to_new[None, :], rng)
                parts_xy.append(_gather(passes.new_xy[keep], idx))
                parts_r.append(r_new[keep])
                parts_id.append(self._next_id + np.flatnonzero(keep))
            self._next_id += m
        if parts_r:
            self._xy = np.concatenate(parts_xy, axis=0)
            self._existence = np.concatenate(parts_r)
            self._ids = np.concatenate(parts_id)
        else:
            self._xy = np.zeros((0, 2, n))
            self._existence = np.zeros(0)
            self._ids = np.zeros(0, dtype=np.int64)

    def step(
        self,
        measurements: ArrayLike,
        imu_accel: ArrayLike | None = None,
        angle_std_deg: ArrayLike | None = None,
    ) -> SlamEstimate:
        """Process one sweep's measurements (L, 2) of [aod_deg, aoa_deg] (global angles).

        ``imu_accel``: the accelerometer reading ζ_{t-1} (m/s², global x, y) over the interval
        since the previous step, used in the prediction by eq. (21); ignored at the first
        step, where the UE is at its known initial position. ``angle_std_deg`` (L, 2): the
        standard deviation of each measurement's AoD and AoA (e.g. from the beam-pattern fit
        of :mod:`processing.angle_extract`); ``None``: ``params.angle_std_deg`` for all.
        Either way ``params.angle_std_floor_deg`` is added in quadrature.
        """
        z = _measurements_rad(measurements)
        std_rad = self._angle_std_rad(z.shape[0], angle_std_deg)
        kappa = 1.0 / std_rad**2
        accel = None
        if imu_accel is not None:
            accel = np.asarray(imu_accel, dtype=float)
            if accel.shape != (2,) or not np.all(np.isfinite(accel)):
                raise ValueError(f"imu_accel must be [ax, ay] in m/s^2, got {imu_accel!r}")
        if self._step > 0:
            self._predict(accel)
        passes = self._message_passing(z, std_rad, kappa)
        mean, cov = self._update_ue(passes.log_w)
        self._update_features(passes, z.shape[0])
        self._undetected *= 1.0 - self.params.p_detect
        self._pa_hat = self._pa_estimate()
        self._step += 1
        return SlamEstimate(
            step=self._step - 1,
            ue_xy=mean[:2].copy(),
            ue_cov=cov,
            ue_velocity_mps=mean[2:].copy(),
            features=self.features(),
        )


# ----------------------------------------------------------------------------- tracks


@dataclass(frozen=True)
class UeTrack:
    """One UE's input: known start, per-step measurements, optional accelerometer readings
    (T-1, 2), ``imu_accel_mps2[t-1]`` being the interval ending at step t, and optional
    per-step (L_t, 2) angle standard deviations (:meth:`AngleSlam.step`)."""

    ue_initial_xy_m: tuple[float, float]
    measurements: Sequence[np.ndarray]
    imu_accel_mps2: np.ndarray | None = None
    ue_initial_velocity_mps: tuple[float, float] | None = None
    angle_std_deg: Sequence[np.ndarray] | None = None


@dataclass(frozen=True)
class TrackResult:
    """Per-step estimates of one UE, and the map it leaves."""

    estimates: list[SlamEstimate]
    ue_xy_m: np.ndarray  # (T, 2)
    ue_cov_m2: np.ndarray  # (T, 2, 2)
    final_map: FeatureMap

    @property
    def features(self) -> list[FeatureEstimate]:
        """The map after the last step."""
        return self.estimates[-1].features if self.estimates else []


def run_track(
    params: SlamParams,
    pa_xy_m: ArrayLike,
    ue_initial_xy_m: ArrayLike,
    measurements: Sequence[ArrayLike],
    *,
    imu_accel_mps2: ArrayLike | None = None,
    prior_map: FeatureMap | None = None,
    ue_initial_velocity_mps: ArrayLike | None = None,
    seed: int | None = None,
    angle_std_deg: Sequence[ArrayLike] | None = None,
) -> TrackResult:
    """Run :class:`AngleSlam` over a whole track (one (L_t, 2) measurement array per step).

    ``imu_accel_mps2`` (T-1, 2): accelerometer readings, row t-1 for the interval ending at
    step t. ``prior_map``, ``ue_initial_velocity_mps``, ``seed``: as for :class:`AngleSlam`.
    ``angle_std_deg``: one (L_t, 2) array of angle standard deviations per step, or ``None``.
    """
    if isinstance(measurements, np.ndarray) and measurements.ndim == 2:
        raise TypeError("measurements must be a sequence of (L_t, 2) arrays, one per step")
    steps = list(measurements)
    stds = None if angle_std_deg is None else list(angle_std_deg)
    if stds is not None and len(stds) != len(steps):
        raise ValueError(
            f"angle_std_deg must hold one array per step ({len(steps)}), got {len(stds)}"
        )
    accel = None
    if imu_accel_mps2 is not None:
        accel = np.asarray(imu_accel_mps2, dtype=float)
        if accel.shape != (max(len(steps) - 1, 0), 2):
            raise ValueError(
                f"imu_accel_mps2 must be ({len(steps) - 1}, 2) for {len(steps)} steps, "
                f"got {accel.shape}"
            )
    slam = AngleSlam(
        params,
        pa_xy_m,
        ue_initial_xy_m,
        prior_map=prior_map,
        ue_initial_velocity_mps=ue_initial_velocity_mps,
        seed=seed,
    )
    estimates = []
    for t, z in enumerate(steps):
        zeta = accel[t - 1] if (accel is not None and t > 0) else None
        std = None if stds is None else stds[t]
        estimates.append(slam.step(z, imu_accel=zeta, angle_std_deg=std))
    return TrackResult(
        estimates=estimates,
        ue_xy_m=np.array([e.ue_xy for e in estimates]).reshape(-1, 2),
        ue_cov_m2=np.array([e.ue_cov for e in estimates]).reshape(-1, 2, 2),
        final_map=slam.feature_map(),
    )


def run_crowdsourced(
    params: SlamParams, pa_xy_m: ArrayLike, tracks: Sequence[UeTrack]
) -> list[TrackResult]:
    """Crowdsourcing-based BP-SLAM (sec. V-A4): UE k starts from the map UE k-1 left.

    The UEs are processed one after another; UE k uses seed ``params.seed + k``.
    """
    results: list[TrackResult] = []
    prior: FeatureMap | None = None
    for k, track in enumerate(tracks):
        if not isinstance(track, UeTrack):
            raise TypeError(f"tracks[{k}] must be a UeTrack, got {type(track).__name__}")
        seed = None if params.seed is None else params.seed + k
        res = run_track(
            params,
            pa_xy_m,
            track.ue_initial_xy_m,
            track.measurements,
            imu_accel_mps2=track.imu_accel_mps2,
            prior_map=prior,
            ue_initial_velocity_mps=track.ue_initial_velocity_mps,
            seed=seed,
            angle_std_deg=track.angle_std_deg,
        )
        results.append(res)
        prior = res.final_map
    return results


def crowdsourced_map(results: Sequence[TrackResult]) -> list[FeatureEstimate]:
    """The map of a crowdsourced run (sec. V-A4): every feature that was confirmed when some
    UE's track ended, at the estimate of the last UE that still held it, by feature id.

    A later UE that does not detect a feature lowers its existence (eq. 16), but that is no
    evidence against it: P_d is zero only while that UE is behind the feature's wall
    (:meth:`AngleSlam._likelihood`), not while the reflection point falls off the wall's
    finite extent, which the 2-D model does not know. So the map of UE k is every map
    before it updated by UE k, not UE k's last map alone (for one UE the two are the same).
    """
    merged: dict[int, FeatureEstimate] = {}
    for res in results:
        if not isinstance(res, TrackResult):
            raise TypeError(f"results must hold TrackResult, got {type(res).__name__}")
        for feature in res.features:
            merged[feature.id] = feature  # the later UE's estimate replaces the earlier
    return sorted(merged.values(), key=lambda f: f.id)


def distinct_features(
    features: Sequence[FeatureEstimate],
    ue_xy_m: ArrayLike,
    *,
    aod_cell_deg: float,
    aoa_cell_deg: float,
    pa_xy_m: ArrayLike | None = None,
) -> list[FeatureEstimate]:
    """The features without those indistinguishable from a more probable one (module
    docstring, "One feature per resolution cell"): most probable first, a feature is dropped
    when its path's (AoD, AoA) lies within ``aod_cell_deg`` and ``aoa_cell_deg`` of a kept
    feature's at every UE position of ``ue_xy_m`` (M, 2). VA paths are predicted with the PA
    at ``pa_xy_m`` (default: the map's PA; without one nothing is dropped). Order is kept."""
    _check_number("aod_cell_deg", aod_cell_deg, "degrees", zero_ok=False)
    _check_number("aoa_cell_deg", aoa_cell_deg, "degrees", zero_ok=False)
    ue = _xy(ue_xy_m, "ue_xy_m").reshape(-1, 2)
    items = list(features)
    pas = [f for f in items if f.kind == "pa"]
    if pa_xy_m is None and not pas:
        return items
    pa = _point(pa_xy_m if pa_xy_m is not None else pas[0].xy, "pa_xy_m")
    if len(ue) == 0:
        return items
    cell = np.array([aod_cell_deg, aoa_cell_deg], dtype=float)
    angles = [
        pa_path_angles_deg(ue, pa) if f.kind == "pa" else va_path_angles_deg(ue, f.xy, pa)
        for f in items
    ]
    kept: list[int] = []
    for i in sorted(range(len(items)), key=lambda k: -items[k].existence):
        if not any(np.all(np.abs(wrap_angle_deg(angles[i] - angles[j])) < cell) for j in kept):
            kept.append(i)
    return [items[i] for i in sorted(kept)]
