"""Forward-backward IMM smoothing of scatterer tracks (monostatic paper IV-D, VI-B).

Section IV-D of ``mmwave-mobile-sensing-and-mapping.txt`` smooths each forward IMM-EKF track
(:mod:`processing.imm`) with the smoother of its [57] (Nadarajah, Tharmarasa, McDonald,
Kirubarajan, "IMM forward filtering and backward smoothing for maneuvering target tracking",
IEEE TAES 48(3), 2012): the backward pass mimics the forward IMM, each model running a
Rauch-Tung-Striebel (RTS) recursion [58] from a *backward-mixed* smoothed estimate, with the
backward model transition probabilities approximated from the forward quantities (the Markov
property of the mode sequence) and the smoothed density approximated by the Gaussian mixture
of the model-conditioned smoothed densities. It needs only the stored filtered states, not
the measurements.

The backward step from location k+1 to k, with forward (filtered) x_k^i, P_k^i, mu_k^i, and
the transition matrix p_ij = P{M_(k+1) = j | M_k = i}:

1. Backward transition probabilities, from the forward pass only:
   b_(j->i) = P{M_k = i | M_(k+1) = j, Z^k} = p_ij mu_k^i / c_j, c_j = sum_l p_lj mu_k^l
   (the forward mixing weights mu_(i|j) of the IMM at k+1).
2. Smoothed mode probabilities (the same approximation, P{M_k = i | M_(k+1) = j, Z^N} ≈
   b_(j->i); the Kim (1994) recursion): mu_(k|N)^i = sum_j b_(j->i) mu_(k+1|N)^j.
3. Backward mixing: P{M_(k+1) = j | M_k = i, Z^N} = b_(j->i) mu_(k+1|N)^j / mu_(k|N)^i; each
   model i gets the mixture of the smoothed model estimates at k+1 with these weights, the
   estimates first expressed in model i's state space (marginalised into CWNV, augmented
   with the zero-mean, ``augment_var`` velocity into CWNA, exactly as the forward mixing of
   :class:`processing.imm.ImmEstimator` does).
4. Model-matched RTS over dt = t_(k+1) - t_k, in one of two forms (``backward``):

   * ``"per_model"`` -- [57]'s recursion as the paper describes it: model i's RTS with its
     own dynamics from the backward-mixed estimate x̄^i, P̄^i of step 3:
     P-_i = F_i P_k^i F_i^T + Q_i, G_i = P_k^i F_i^T (P-_i)^-1,
     x_(k|N)^i = x_k^i + G_i (x̄^i - F_i x_k^i), P_(k|N)^i = P_k^i + G_i (P̄^i - P-_i) G_i^T.
   * ``"pairwise"`` (default, mmsense's refinement) -- in the forward IMM the transition from
     k to k+1 is the one of the model at k+1: mixing puts x_k^i into model j's space
     (marginalised or augmented) and F_j propagates it, x_(k+1) = A_ij x_k + noise with
     A_ij = F_j T_ij and Q_ij = F_j diag(0, augment_var I) F_j^T + Q_j
     (:func:`switch_transition`; A_ij is rectangular across the dimension change). One RTS
     step per pair (i, j), from the filtered x_k^i through A_ij, Q_ij to the smoothed
     x_(k+1|N)^j, and the pairs mixed with the step-3 weights. With a static CWNV hypothesis
     at k and a sliding CWNA point at k+1, the per-model form runs CWNV's "does not move"
     dynamics backwards from the k+1 (CWNA) position and places the CWNV estimate at k where
     the point is at k+1 -- a full step off, and a mixture spread that makes the smoothed
     covariance larger than the filtered one at the start of every wall track; the pairwise
     form lets the CWNA transition account for the motion. With a single model, or identical
     models, both forms are the plain RTS smoother.

5. Output: the moment-matched mixture of the model-conditioned smoothed estimates with
   mu_(k|N).

With one model (or identical models) this is exactly the RTS smoother; the tests check that,
and the RTS recursion itself against a batch information-form solution.

Which tracks and records are smoothed (:mod:`processing.imm`, "Track management"): the
confirmed tracks only, over their records up to the last associated detection (a tentative
track is not evidence of a scatterer; the coasted tail after the last detection is not an
estimate of anything seen).

Reliability (IV-D, last paragraph: "a thresholding operation is imposed on the refined
covariances of the smoothed scatterer position estimates in order to remove the unreliable
estimates"; the paper gives no number). By default (``max_position_std_m=None``) a smoothed
point is kept when its position standard deviation along its worst direction, sqrt(largest
eigenvalue of the 2 x 2 covariance), is at most that of a *single detection* of the same
point from the same cart pose, sqrt(largest eigenvalue of H^-1 R H^-T) with H of eq. (23) and
R = diag(10 deg, 0.2 m)^2 (VI-B): the smoother must have pinned the point down better than one
measurement does. The threshold is thus set by the measurement model and the geometry, not by
a number chosen for a scene; it drops what the paper says its threshold drops (the beginning
of a track before its velocity has been learnt, a point whose track is too short to average
out its measurements, multi-bounce ghosts whose detections disagree with every single-bounce
state model) and keeps a far scatterer that many detections agree on, where an absolute
threshold would remove every point beyond a few metres (10 deg at 5 m is 0.87 m across the
beam). ``max_position_std_m`` > 0 gives the absolute threshold instead (metres).

One target per resolution cell (:func:`separate_per_location`; not in the paper). The detector
reports at most one target within the paper's minimum separation, 2.3 m in range *and* 20 deg
in angle of a stronger one (:mod:`processing.detection`, VI-A): closer than that the sensor
cannot tell two scatterers apart. Tracks are not bound by that rule: a track coasting through
a location where another track took the detection, or two tracks born on one scatterer from
detections a step apart, give two smoothed points of one target at that location, and the map
counts it twice. So at each location the smoothed points obey the detector's separation, seen
from the cart centre as the detections' ranges and angles are: of two points closer than it in
both, the one with the smaller position std is kept. The separation is the detector's own
parameter, not a new one. Over the 24 raytrace monostatic suite scenes, re-tracking the same
detections (``bench/fidelity.py --kind monostatic --channel raytrace`` dry runs, their detections
cached by ``bench/sensitivity_monostatic.py --cache``): median GOSPA ratio smoothed/ISTA 0.85
without the separation -> 0.80 with it, scenes at or under 0.8 0.08 -> 0.50; with the separation
scaled by 0.5 and 1.5: 0.85 and 0.74.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from processing.detection import suppress_non_maxima
from processing.imm import (
    ImmEstimator,
    ImmState,
    MotionModel,
    TrackEstimate,
    TrackHistory,
    TrackRecord,
    detection_position_covariance,
    velocity_input_offset,
)

__all__ = [
    "DEFAULT_MAX_POSITION_STD_M",
    "BackwardDynamics",
    "SmoothedEstimate",
    "position_std_m",
    "rts_smooth",
    "rts_step",
    "scatterer_rows",
    "separate_per_location",
    "single_detection_std_m",
    "smooth_imm",
    "smooth_track",
    "smooth_tracks",
    "switch_transition",
]

#: Which dynamics the backward RTS step uses (module docstring, step 4).
BackwardDynamics = Literal["pairwise", "per_model"]

#: Default absolute reliability threshold (None: the relative rule of the module docstring).
DEFAULT_MAX_POSITION_STD_M: float | None = None

#: A smoothed mode probability below this is treated as zero in the backward mixing.
_MIN_PROBABILITY = 1e-300


def _symmetric(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p + p.T)


def rts_step(
    filtered_mean: ArrayLike,
    filtered_cov: ArrayLike,
    transition: ArrayLike,
    process_noise: ArrayLike,
    next_smoothed_mean: ArrayLike,
    next_smoothed_cov: ArrayLike,
    input_m: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One Rauch-Tung-Striebel step: the smoothed Gaussian at k from the one at k+1.

    P- = F P F^T + Q, G = P F^T (P-)^-1, x_s = x + G (x_s' - F x - b), P_s = P + G (P_s' - P-)
    G^T, with b (``input_m``) a known input the forward prediction added (zero if None).
    F may be rectangular (m x n: a transition into a state space of another dimension, as
    between the IMM's models); the smoothed Gaussian at k+1 then has m components.
    """
    x = np.asarray(filtered_mean, dtype=float)
    p = np.asarray(filtered_cov, dtype=float)
    f = np.asarray(transition, dtype=float)
    q = np.asarray(process_noise, dtype=float)
    if x.ndim != 1 or p.shape != (x.shape[0], x.shape[0]):
        raise ValueError(f"filtered mean/cov must be (n,) and (n, n), got {x.shape}, {p.shape}")
    m = f.shape[0]
    if f.shape != (m, x.shape[0]) or q.shape != (m, m):
        raise ValueError(
            f"transition must be (m, {x.shape[0]}) with an (m, m) process noise, got {f.shape} "
            f"and {q.shape}"
        )
    xs_next = np.asarray(next_smoothed_mean, dtype=float)
    ps_next = np.asarray(next_smoothed_cov, dtype=float)
    if xs_next.shape != (m,) or ps_next.shape != (m, m):
        raise ValueError(
            f"the smoothed estimate at k+1 must be ({m},) with a ({m}, {m}) covariance, got "
            f"{xs_next.shape} and {ps_next.shape}"
        )
    x_pred = f @ x
    if input_m is not None:
        x_pred = x_pred + np.asarray(input_m, dtype=float).reshape(m)
    p_pred = _symmetric(f @ p @ f.T + q)
    gain = np.linalg.solve(p_pred, f @ p).T  # P F^T P-^-1 (P-, P symmetric)
    mean = x + gain @ (xs_next - x_pred)
    cov = _symmetric(p + gain @ (ps_next - p_pred) @ gain.T)
    return mean, cov


def rts_smooth(
    means: Sequence[ArrayLike],
    covs: Sequence[ArrayLike],
    transitions: Sequence[ArrayLike],
    process_noises: Sequence[ArrayLike],
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The RTS smoother of a filtered sequence; ``transitions[k]`` maps step k to k+1.

    ``means``/``covs`` have N entries, ``transitions``/``process_noises`` N - 1.
    """
    n = len(means)
    if len(covs) != n or len(transitions) != n - 1 or len(process_noises) != n - 1:
        raise ValueError(
            f"need N means and covariances and N - 1 transitions and process noises, got "
            f"{len(means)}, {len(covs)}, {len(transitions)}, {len(process_noises)}"
        )
    if n == 0:
        return [], []
    sm = [np.asarray(means[-1], dtype=float)]
    sp = [np.asarray(covs[-1], dtype=float)]
    for k in range(n - 2, -1, -1):
        m, p = rts_step(means[k], covs[k], transitions[k], process_noises[k], sm[0], sp[0])
        sm.insert(0, m)
        sp.insert(0, p)
    return sm, sp


def _moment_match(
    weights: np.ndarray, means: np.ndarray, covs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the Gaussian mixture sum_i w_i N(means[i], covs[i])."""
    x = weights @ means
    dev = means - x
    p = np.einsum("i,ijk->jk", weights, covs) + np.einsum("i,ij,ik->jk", weights, dev, dev)
    return x, _symmetric(p)


def _mixture(
    estimator: ImmEstimator, state: ImmState, weights: np.ndarray, dim: int
) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched mixture of ``state``'s model Gaussians expressed in ``dim`` components."""
    converted = [
        estimator.convert(m, c, dim) for m, c in zip(state.means, state.covariances, strict=True)
    ]
    return _moment_match(
        weights, np.stack([m for m, _ in converted]), np.stack([c for _, c in converted])
    )


def switch_transition(
    estimator: ImmEstimator, source_dim: int, model: MotionModel, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The forward IMM's transition from a ``source_dim`` state into ``model`` over dt.

    Mixing expresses the source estimate in the model's state space (T = [I 0] marginalises,
    T = [I; 0] plus N(0, ``augment_var`` I) on the new components augments) and the model
    propagates it: x' = F T x + F a + w, i.e. A = F T (rectangular when the dimensions differ)
    and Q_A = F diag(0, augment_var I) F^T + Q.
    """
    f = model.transition(dt_s)
    q = model.process_noise(dt_s)
    d = model.dim
    t = np.eye(d, source_dim)
    if d <= source_dim:
        return f @ t, q
    added = np.zeros((d, d))
    added[source_dim:, source_dim:] = estimator.augment_var * np.eye(d - source_dim)
    return f @ t, _symmetric(f @ added @ f.T + q)


def smooth_imm(
    records: Sequence[TrackRecord],
    estimator: ImmEstimator,
    *,
    backward: BackwardDynamics = "pairwise",
) -> list[ImmState]:
    """The smoothed model-conditioned states and mode probabilities of a forward IMM pass.

    ``records`` are the forward filtered states in time order (a :class:`TrackHistory`'s),
    ``estimator`` the IMM that produced them. Returns one :class:`ImmState` per record.
    ``backward`` selects the model-matched RTS step (module docstring, step 4).
    """
    if not isinstance(estimator, ImmEstimator):
        raise TypeError(f"estimator must be an ImmEstimator, got {type(estimator).__name__}")
    if backward not in ("pairwise", "per_model"):
        raise ValueError(f"backward must be 'pairwise' or 'per_model', got {backward!r}")
    n = len(records)
    if n == 0:
        return []
    for a, b in itertools.pairwise(records):
        if b.time_s <= a.time_s:
            raise ValueError(
                f"records must be in increasing time order, got {b.time_s} s after {a.time_s} s"
            )
    smoothed = [records[-1].state]
    for k in range(n - 2, -1, -1):
        fwd = records[k].state
        nxt = smoothed[0]
        dt = records[k + 1].time_s - records[k].time_s
        dv = records[k + 1].velocity_input_m_s  # the forward prediction's cart-motion input
        offset = None if dv is None else velocity_input_offset(dv, dt)
        b, _ = estimator.mixing_weights(fwd.probabilities)  # b[i, j] = b_(j->i)
        mu_s = b @ nxt.probabilities
        mu_s = mu_s / mu_s.sum()
        means, covs = [], []
        for i, model in enumerate(estimator.models):
            if mu_s[i] > _MIN_PROBABILITY:
                back = b[i, :] * nxt.probabilities / mu_s[i]
                back = back / back.sum()
            else:  # a model with no smoothed weight: any valid mixture, it carries weight 0
                back = nxt.probabilities
            if backward == "per_model":
                x_bar, p_bar = _mixture(estimator, nxt, back, model.dim)
                m, p = rts_step(
                    fwd.means[i],
                    fwd.covariances[i],
                    model.transition(dt),
                    model.process_noise(dt),
                    x_bar,
                    p_bar,
                    offset if model.dim == 4 else None,
                )
            else:
                pair_means, pair_covs = [], []
                for j, next_model in enumerate(estimator.models):
                    a_ij, q_ij = switch_transition(estimator, model.dim, next_model, dt)
                    m_ij, p_ij = rts_step(
                        fwd.means[i],
                        fwd.covariances[i],
                        a_ij,
                        q_ij,
                        nxt.means[j],
                        nxt.covariances[j],
                        offset if next_model.dim == 4 else None,
                    )
                    pair_means.append(m_ij)
                    pair_covs.append(p_ij)
                m, p = _moment_match(back, np.stack(pair_means), np.stack(pair_covs))
            means.append(m)
            covs.append(p)
        smoothed.insert(0, ImmState(tuple(means), tuple(covs), mu_s))
    return smoothed


def position_std_m(position_cov_m2: ArrayLike) -> float:
    """Standard deviation along the worst direction: sqrt(largest eigenvalue), metres."""
    cov = np.asarray(position_cov_m2, dtype=float)
    if cov.shape != (2, 2):
        raise ValueError(f"position_cov_m2 must be 2 x 2, got {cov.shape}")
    return math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))


@dataclass(frozen=True)
class SmoothedEstimate:
    """A track's smoothed estimate at one location."""

    track_id: int
    location: int
    time_s: float
    position_m: np.ndarray
    position_cov_m2: np.ndarray
    model_probabilities: np.ndarray  # smoothed (CWNV, CWNA)
    state: ImmState  # model-conditioned smoothed means and covariances

    @property
    def position_std_m(self) -> float:
        return position_std_m(self.position_cov_m2)


def _threshold(value: float | None) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"max_position_std_m must be a number of metres or None, got {value!r}")
    out = float(value)
    if not (out > 0.0) or math.isnan(out):
        raise ValueError(f"max_position_std_m must be > 0 m (or None for no threshold), got {out}")
    return out


def single_detection_std_m(record: TrackRecord, position_m: ArrayLike, r: np.ndarray) -> float:
    """Worst-direction std of one detection at ``position_m`` from the record's cart pose."""
    if record.geometry is None:
        raise ValueError(f"record at location {record.location} has no sensor geometry")
    return position_std_m(detection_position_covariance(position_m, record.geometry, r))


def smooth_track(
    history: TrackHistory,
    *,
    max_position_std_m: float | None = DEFAULT_MAX_POSITION_STD_M,
    backward: BackwardDynamics = "pairwise",
    reliable_only: bool = True,
    reliability_factor: float = 1.0,
) -> list[SmoothedEstimate]:
    """Smoothed estimates of one track over its reported records, the reliable ones (IV-D).

    ``reliable_only=False`` returns every smoothed point; otherwise the relative test of the
    module docstring (``max_position_std_m=None``: std at most ``reliability_factor`` times a
    single detection's, 1 by the rule's definition) or the absolute one. The records smoothed
    are :meth:`TrackHistory.reported_records` (up to the last detection); ``backward`` as
    :func:`smooth_imm`.
    """
    if not isinstance(history, TrackHistory):
        raise TypeError(f"history must be a TrackHistory, got {type(history).__name__}")
    limit = _threshold(max_position_std_m)
    records = history.reported_records()
    if not records:
        return []
    states = smooth_imm(records, history.estimator, backward=backward)
    r = history.measurement_cov
    out = []
    for rec, state in zip(records, states, strict=True):
        pos, cov = history.estimator.position(state)
        est = SmoothedEstimate(
            history.track_id, rec.location, rec.time_s, pos, cov, state.probabilities, state
        )
        if not reliable_only:
            out.append(est)
        elif limit is not None:
            if est.position_std_m <= limit:
                out.append(est)
        elif r is None or rec.geometry is None:
            raise ValueError(
                f"track {history.track_id}: the relative reliability test needs the records' "
                "sensor geometry and the measurement covariance (tracks made by ImmTracker "
                "carry both); pass max_position_std_m for an absolute threshold"
            )
        elif est.position_std_m <= reliability_factor * single_detection_std_m(rec, pos, r):
            out.append(est)
    return out


def smooth_tracks(
    histories: Iterable[TrackHistory],
    *,
    max_position_std_m: float | None = DEFAULT_MAX_POSITION_STD_M,
    backward: BackwardDynamics = "pairwise",
    confirmed_only: bool = True,
    reliability_factor: float = 1.0,
) -> list[SmoothedEstimate]:
    """:func:`smooth_track` over the confirmed tracks (all with ``confirmed_only=False``)."""
    return [
        est
        for history in histories
        if history.confirmed or not confirmed_only
        for est in smooth_track(
            history,
            max_position_std_m=max_position_std_m,
            backward=backward,
            reliability_factor=reliability_factor,
        )
    ]


def separate_per_location(
    estimates: Iterable[SmoothedEstimate],
    sensor_xy_m: dict[int, tuple[float, float]],
    *,
    min_separation_m: float,
    min_separation_deg: float,
) -> list[SmoothedEstimate]:
    """The smoothed points with the detector's target separation at every location (module
    docstring, "One target per resolution cell"): most certain first (smallest
    :attr:`SmoothedEstimate.position_std_m`), a point is dropped when a kept one of the same
    location is within ``min_separation_m`` in range *and* ``min_separation_deg`` in angle of
    it, both seen from ``sensor_xy_m[location]`` (the cart centre). Order is kept otherwise."""
    sep_m, sep_deg = float(min_separation_m), float(min_separation_deg)
    if not (sep_m >= 0.0 and sep_deg >= 0.0):
        raise ValueError(
            f"separations must be >= 0, got {min_separation_m} m, {min_separation_deg} deg"
        )
    items = list(estimates)
    at: dict[int, list[int]] = {}
    for k, est in enumerate(items):
        at.setdefault(est.location, []).append(k)
    keep: set[int] = set()
    for location, idx in at.items():
        if location not in sensor_xy_m:
            raise ValueError(f"no sensor position for location {location}")
        d = np.array([items[k].position_m for k in idx], dtype=float).reshape(-1, 2)
        d -= np.asarray(sensor_xy_m[location], dtype=float)
        std = np.array([items[k].position_std_m for k in idx])
        accepted = suppress_non_maxima(  # the detector's own rule, most certain first
            1.0 / np.maximum(std, 1e-300),
            np.hypot(d[:, 0], d[:, 1]),
            np.degrees(np.arctan2(d[:, 1], d[:, 0])),
            sep_m,
            sep_deg,
            len(idx),
        )
        keep.update(idx[a] for a in accepted)
    return [est for k, est in enumerate(items) if k in keep]


def scatterer_rows(
    estimates: Iterable[TrackEstimate | SmoothedEstimate],
    method: str,
    *,
    kinds: Sequence[str] | None = None,
) -> list[dict[str, float | int | str]]:
    """Rows of ``processed/scatterers.csv``: method,location,x,y,var_x,var_y,cov_xy,track,kind.

    ``method`` is ``"imm_filtered"`` or ``"imm_smoothed"`` (ARCHITECTURE.md, "Run directory");
    ``kinds`` one kind per estimate (:mod:`processing.point_kinds`) or None (empty cells).
    """
    if method not in ("imm_filtered", "imm_smoothed"):
        raise ValueError(f"method must be 'imm_filtered' or 'imm_smoothed', got {method!r}")
    estimates = list(estimates)
    if kinds is not None and len(kinds) != len(estimates):
        raise ValueError(
            f"kinds must give one kind per estimate ({len(estimates)}), got {len(kinds)}"
        )
    rows: list[dict[str, float | int | str]] = []
    for k, est in enumerate(estimates):
        if not isinstance(est, TrackEstimate | SmoothedEstimate):
            raise TypeError(
                f"estimates must be TrackEstimate or SmoothedEstimate, got {type(est).__name__}"
            )
        cov = est.position_cov_m2
        rows.append(
            {
                "method": method,
                "location": int(est.location),
                "x": float(est.position_m[0]),
                "y": float(est.position_m[1]),
                "var_x": float(cov[0, 0]),
                "var_y": float(cov[1, 1]),
                "cov_xy": float(cov[0, 1]),
                "track": int(est.track_id),
                "kind": "" if kinds is None else str(kinds[k]),
            }
        )
    return rows
