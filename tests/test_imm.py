"""IMM-EKF scatterer tracking and the IMM smoother (monostatic paper IV-C, IV-D, VI-B).

Reference quantities come from outside the code under test: finite differences for the
Jacobian, the information form of the Kalman update, the Van Loan matrix exponential for the
discretised process noise, a batch least-squares (information-form) smoother for RTS, the
chi-square quantile from scipy.stats for the gate, plane geometry for the specular point, and
the simulator's traced interaction points (``sims.channel.trace_paths`` in the Tampere
corridor) as the ground truth of the synthetic detections.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from builders import detection_at
from scipy.linalg import expm
from scipy.stats import chi2

from acquisition.scenario import load_scenario
from processing.detection import Detection, LocationScan
from processing.imm import (
    CWNA_MODEL_INDEX,
    CWNV_MODEL_INDEX,
    CwnaModel,
    CwnvModel,
    ImmEstimator,
    ImmParams,
    ImmState,
    ImmTracker,
    SensorGeometry,
    associate,
    association_distances,
    cart_velocity_input,
    detection_measurement,
    ekf_update,
    gate_threshold,
    kalman_predict,
    kalman_update,
    measurement_function,
    measurement_jacobian,
    specular_point_velocity,
    velocity_input_offset,
)
from processing.imm_smoother import (
    SmoothedEstimate,
    rts_smooth,
    rts_step,
    scatterer_rows,
    separate_per_location,
    single_detection_std_m,
    smooth_imm,
    smooth_track,
    smooth_tracks,
    switch_transition,
)
from processing.range_angle import SPEED_OF_LIGHT_M_S, range_from_delay
from processing.static_map import SCATTERERS_CSV_COLUMNS
from sims.channel import trace_paths
from sims.world import cart_antenna_positions

D_ANT_M = 0.6
R_RANGE_BEARING = np.diag([math.radians(10.0) ** 2, 0.2**2])


def _geometry(ue_xy=(0.0, 0.0), heading_deg=0.0) -> SensorGeometry:
    tx, rx = cart_antenna_positions(ue_xy, heading_deg, D_ANT_M)
    return SensorGeometry(np.asarray(ue_xy, dtype=float), tx, rx)


def _spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n)) / n


def _detection(ue_xy, heading_deg, rho_m, global_angle_deg) -> Detection:
    return detection_at(ue_xy, heading_deg, rho_m, global_angle_deg, rss_db=0.0, amplitude=0j)


def _scan(location, time_s, ue_xy, detections, heading_deg=0.0) -> LocationScan:
    tx, rx = cart_antenna_positions(ue_xy, heading_deg, D_ANT_M)
    return LocationScan(
        location, float(time_s), tuple(ue_xy), heading_deg, tuple(tx), tuple(rx), tuple(detections)
    )


# ---------------------------------------------------------------------------------------
# measurement model, eqs. (22)-(23)
# ---------------------------------------------------------------------------------------


def test_measurement_function_is_bearing_and_half_path_of_eq22():
    geo = SensorGeometry(np.array([1.0, 2.0]), np.array([1.0, 2.3]), np.array([1.0, 1.7]))
    z = measurement_function([4.0, 6.0], geo)
    assert z[0] == pytest.approx(math.atan2(4.0, 3.0), abs=1e-15)
    assert z[1] == pytest.approx((math.hypot(3.0, 3.7) + math.hypot(3.0, 4.3)) / 2.0, abs=1e-14)


def test_jacobian_matches_finite_differences_of_eq22():
    geo = _geometry((2.0, 1.0), 30.0)
    for p in ([5.0, 4.0], [-1.0, 3.5], [2.5, -2.0]):
        p = np.asarray(p)
        h = measurement_jacobian(p, geo)
        eps = 1e-6
        fd = np.empty((2, 2))
        for j in range(2):
            dp = np.zeros(2)
            dp[j] = eps
            fd[:, j] = (measurement_function(p + dp, geo) - measurement_function(p - dp, geo)) / (
                2 * eps
            )
        np.testing.assert_allclose(h, fd, rtol=0, atol=1e-9)


def test_detection_measurement_recovers_half_round_trip_path_and_global_bearing():
    """Detection.range_m is eq. (4)'s rho; the filter's d must be c tau / 2 of that delay."""
    ue, heading = (3.0, 1.0), 20.0
    geo = _geometry(ue, heading)
    target = np.array([7.0, 4.5])
    tau = (np.linalg.norm(target - geo.tx_xy_m) + np.linalg.norm(target - geo.rx_xy_m)) / (
        SPEED_OF_LIGHT_M_S
    )
    global_deg = math.degrees(math.atan2(target[1] - ue[1], target[0] - ue[0]))
    rho = float(range_from_delay(tau, global_deg - heading, D_ANT_M))
    z = detection_measurement(_detection(ue, heading, rho, global_deg), geo)
    assert z[1] == pytest.approx(SPEED_OF_LIGHT_M_S * tau / 2.0, abs=1e-9)
    assert z[0] == pytest.approx(math.radians(global_deg), abs=1e-12)
    assert rho < SPEED_OF_LIGHT_M_S * tau / 2.0  # they do differ: rho is from the centre


def test_angle_residual_is_wrapped_across_the_branch_cut():
    geo = _geometry()
    prior = np.array([-5.0 * math.cos(math.radians(1.0)), 5.0 * math.sin(math.radians(1.0))])
    z_true = measurement_function(prior, geo)  # bearing 179 deg
    z = np.array([math.radians(-179.0), z_true[1]])
    result = ekf_update(prior, 0.01 * np.eye(2), z, geo, R_RANGE_BEARING)
    assert result.innovation[0] == pytest.approx(math.radians(2.0), abs=1e-12)


# ---------------------------------------------------------------------------------------
# Kalman filter primitives and motion models
# ---------------------------------------------------------------------------------------


def test_kalman_update_equals_information_form():
    rng = np.random.default_rng(1)
    p = _spd(rng, 4, 2.0)
    x = rng.normal(size=4)
    h = rng.normal(size=(2, 4))
    r = _spd(rng, 2, 0.3)
    z = rng.normal(size=2)
    out = kalman_update(x, p, z - h @ x, h, r)
    info = np.linalg.inv(p) + h.T @ np.linalg.solve(r, h)
    cov = np.linalg.inv(info)
    mean = cov @ (np.linalg.solve(p, x) + h.T @ np.linalg.solve(r, z))
    np.testing.assert_allclose(out.cov, cov, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.mean, mean, rtol=0, atol=1e-12)
    s = h @ p @ h.T + r
    nu = z - h @ x
    ref_ll = -0.5 * (nu @ np.linalg.solve(s, nu) + math.log(np.linalg.det(2 * math.pi * s)))
    assert out.log_likelihood == pytest.approx(ref_ll, abs=1e-12)


def test_ekf_update_equals_textbook_update_on_the_linearised_model():
    """With a tight prior the EKF is the Kalman update of the model linearised at the prior."""
    geo = _geometry((0.0, 1.0))
    rng = np.random.default_rng(2)
    x = np.array([6.0, 3.0, 0.7, -0.2])  # CWNA state: velocities correlated with position
    p = _spd(rng, 4, 0.05)
    z = measurement_function(x[:2], geo) + np.array([0.03, -0.1])
    eps = 1e-6
    h = np.zeros((2, 4))
    for j in range(2):
        dp = np.zeros(2)
        dp[j] = eps
        h[:, j] = (
            measurement_function(x[:2] + dp, geo) - measurement_function(x[:2] - dp, geo)
        ) / (2 * eps)
    s = h @ p @ h.T + R_RANGE_BEARING
    k = p @ h.T @ np.linalg.inv(s)
    ref_mean = x + k @ (z - measurement_function(x[:2], geo))
    ref_cov = (np.eye(4) - k @ h) @ p
    out = ekf_update(x, p, z, geo, R_RANGE_BEARING)
    np.testing.assert_allclose(out.mean, ref_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.cov, ref_cov, rtol=0, atol=1e-8)


@pytest.mark.parametrize("dt_s", [0.25, 1.0, 2.5])
def test_process_noise_is_the_van_loan_discretisation(dt_s):
    """Q = ∫ e^{A t} L Q_c L^T e^{A^T t} dt for the continuous CWNV and CWNA models."""
    for model, a, l_mat in (
        (CwnvModel(1e-6), np.zeros((2, 2)), np.eye(2)),
        (
            CwnaModel(0.05),
            np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]]),
            np.vstack([np.zeros((2, 2)), np.eye(2)]),
        ),
    ):
        qc = model.psd_m2_s if isinstance(model, CwnvModel) else model.psd_m2_s3
        n = a.shape[0]
        big = np.block([[-a, qc * l_mat @ l_mat.T], [np.zeros((n, n)), a.T]]) * dt_s
        e = expm(big)
        f_ref = e[n:, n:].T
        q_ref = f_ref @ e[:n, n:]
        np.testing.assert_allclose(model.transition(dt_s), f_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(model.process_noise(dt_s), q_ref, rtol=1e-10, atol=1e-15)


def _batch_smoother(m0, p0, zs, h, r, fs, qs, inputs=None):
    """Brute-force MAP of the whole linear-Gaussian sequence (information form);
    ``inputs[k]`` is a known b_k of x_(k+1) = F_k x_k + b_k + w_k."""
    n, d = len(zs), m0.shape[0]
    lam = np.zeros((n * d, n * d))
    eta = np.zeros(n * d)
    blk = [slice(k * d, (k + 1) * d) for k in range(n)]
    lam[blk[0], blk[0]] += np.linalg.inv(p0)
    eta[blk[0]] += np.linalg.solve(p0, m0)
    r_inv = np.linalg.inv(r)
    for k in range(n):
        lam[blk[k], blk[k]] += h.T @ r_inv @ h
        eta[blk[k]] += h.T @ r_inv @ zs[k]
    for k in range(n - 1):
        qi = np.linalg.inv(qs[k])
        f = fs[k]
        lam[blk[k], blk[k]] += f.T @ qi @ f
        lam[blk[k], blk[k + 1]] -= f.T @ qi
        lam[blk[k + 1], blk[k]] -= qi @ f
        lam[blk[k + 1], blk[k + 1]] += qi
        if inputs is not None:
            eta[blk[k]] -= f.T @ qi @ inputs[k]
            eta[blk[k + 1]] += qi @ inputs[k]
    cov = np.linalg.inv(lam)
    mean = cov @ eta
    return [mean[b] for b in blk], [cov[b, b] for b in blk]


def test_rts_equals_batch_least_squares_smoother():
    rng = np.random.default_rng(3)
    model = CwnaModel(0.05)
    dts = [1.0, 0.5, 2.0, 1.0, 1.5]
    fs = [model.transition(dt) for dt in dts]
    qs = [model.process_noise(dt) for dt in dts]
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    r = np.diag([0.04, 0.09])
    m0 = np.array([1.0, 2.0, 0.5, -0.3])
    p0 = np.diag([4.0, 4.0, 0.5, 0.5])
    zs = [rng.normal(size=2) * 2 for _ in range(len(dts) + 1)]
    means, covs = [], []
    x, p = m0, p0
    for k, z in enumerate(zs):
        if k > 0:
            x, p = kalman_predict(x, p, fs[k - 1], qs[k - 1])
        up = kalman_update(x, p, z - h @ x, h, r)
        x, p = up.mean, up.cov
        means.append(x)
        covs.append(p)
    sm, sp = rts_smooth(means, covs, fs, qs)
    ref_m, ref_p = _batch_smoother(m0, p0, zs, h, r, fs, qs)
    for k in range(len(zs)):
        np.testing.assert_allclose(sm[k], ref_m[k], rtol=0, atol=1e-8)
        np.testing.assert_allclose(sp[k], ref_p[k], rtol=0, atol=1e-8)
    # smoothing helps everywhere but at the end, where it is the filter
    assert np.trace(sp[0]) < np.trace(covs[0])
    np.testing.assert_allclose(sm[-1], means[-1], rtol=0, atol=1e-15)


def test_rts_with_a_known_input_equals_the_batch_smoother_with_it():
    """The cart-motion input: x_(k+1) = F x_k + F [0, dv_k] + w; the RTS step that subtracts
    the same input is the exact smoother (and differs from one that ignores it)."""
    rng = np.random.default_rng(5)
    model = CwnaModel(0.05)
    dts = [1.0, 1.0, 0.5, 1.0]
    fs = [model.transition(dt) for dt in dts]
    qs = [model.process_noise(dt) for dt in dts]
    dvs = [np.zeros(2), np.array([-1.0, 0.0]), np.array([0.0, 0.0]), np.array([0.3, 1.0])]
    bs = [velocity_input_offset(dv, dt) for dv, dt in zip(dvs, dts, strict=True)]
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    r = np.diag([0.04, 0.09])
    m0, p0 = np.array([0.0, 2.0, 1.0, 0.0]), np.diag([4.0, 4.0, 0.5, 0.5])
    zs = [rng.normal(size=2) for _ in range(len(dts) + 1)]
    means, covs = [], []
    x, p = m0, p0
    for k, z in enumerate(zs):
        if k > 0:
            x, p = kalman_predict(x, p, fs[k - 1], qs[k - 1])
            x = x + bs[k - 1]
        up = kalman_update(x, p, z - h @ x, h, r)
        x, p = up.mean, up.cov
        means.append(x)
        covs.append(p)
    sm, sp = [means[-1]], [covs[-1]]
    ignored = [means[-1]]
    for k in range(len(dts) - 1, -1, -1):
        m, c = rts_step(means[k], covs[k], fs[k], qs[k], sm[0], sp[0], bs[k])
        sm.insert(0, m)
        sp.insert(0, c)
        ignored.insert(0, rts_step(means[k], covs[k], fs[k], qs[k], ignored[0], sp[1])[0])
    ref_m, ref_p = _batch_smoother(m0, p0, zs, h, r, fs, qs, inputs=bs)
    for k in range(len(zs)):
        np.testing.assert_allclose(sm[k], ref_m[k], rtol=0, atol=1e-8)
        np.testing.assert_allclose(sp[k], ref_p[k], rtol=0, atol=1e-8)
    assert np.max(np.abs(ignored[0] - ref_m[0])) > 0.1


def test_rts_across_the_dimension_change_is_exact_gaussian_conditioning():
    """CWNV at k -> CWNA at k+1 (A = F [I; 0], rectangular): RTS = the joint-Gaussian answer."""
    rng = np.random.default_rng(6)
    imm = ImmParams().estimator()
    a, q = switch_transition(imm, 2, CwnaModel(0.05), 1.0)
    assert a.shape == (4, 2)
    m0, p0 = rng.normal(size=2), _spd(rng, 2, 0.2)
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    r = np.diag([0.04, 0.09])
    z1 = h @ a @ m0 + np.array([0.8, -0.1])
    # forward filter at k+1, then one RTS step back
    x1, p1 = a @ m0, a @ p0 @ a.T + q
    up = kalman_update(x1, p1, z1 - h @ x1, h, r)
    ms, ps = rts_step(m0, p0, a, q, up.mean, up.cov)
    # exact: x0 and z1 = H (A x0 + w) + v are jointly Gaussian
    s = h @ p1 @ h.T + r
    cross = p0 @ a.T @ h.T
    np.testing.assert_allclose(ms, m0 + cross @ np.linalg.solve(s, z1 - h @ x1), atol=1e-12)
    np.testing.assert_allclose(ps, p0 - cross @ np.linalg.solve(s, cross.T), atol=1e-12)


# ---------------------------------------------------------------------------------------
# the IMM
# ---------------------------------------------------------------------------------------


def _range_bearing_sequence(n, seed):
    """Geometries and noisy measurements of a point moving at (0.8, 0.1) m/s."""
    rng = np.random.default_rng(seed)
    geos, zs = [], []
    for k in range(n):
        geo = _geometry((1.0 * k, 1.0))
        truth = np.array([3.0 + 0.8 * k, 4.0 + 0.1 * k])
        geos.append(geo)
        zs.append(
            measurement_function(truth, geo)
            + rng.normal(size=2) * np.sqrt(np.diag(R_RANGE_BEARING))
        )
    return geos, zs


@pytest.mark.parametrize("backward", ["pairwise", "per_model"])
@pytest.mark.parametrize("n_models", [1, 2])
def test_imm_of_identical_models_reduces_to_ekf_and_rts(n_models, backward):
    model = CwnaModel(0.05)
    pi = np.array([[1.0]]) if n_models == 1 else np.array([[0.9, 0.1], [0.2, 0.8]])
    priors = np.array([1.0]) if n_models == 1 else np.array([0.3, 0.7])
    imm = ImmEstimator([model] * n_models, pi, augment_var=0.5)
    geos, zs = _range_bearing_sequence(8, seed=4)
    x0, p0 = np.array([3.2, 3.7, 0.0, 0.0]), np.diag([1.0, 1.0, 0.5, 0.5])
    state = ImmState((x0,) * n_models, (p0,) * n_models, priors)
    state, _ = imm.update(state, zs[0], geos[0], R_RANGE_BEARING)
    up = ekf_update(x0, p0, zs[0], geos[0], R_RANGE_BEARING)
    x, p = up.mean, up.cov
    ekf_means, ekf_covs = [x], [p]

    class _Rec:  # the smoother reads time_s, state and the cart-motion input only
        def __init__(self, t, s):
            self.time_s, self.state, self.velocity_input_m_s = t, s, None

    records = [_Rec(0.0, state)]
    for k in range(1, len(zs)):
        state, _ = imm.update(imm.predict(state, 1.0), zs[k], geos[k], R_RANGE_BEARING)
        x, p = kalman_predict(x, p, model.transition(1.0), model.process_noise(1.0))
        up = ekf_update(x, p, zs[k], geos[k], R_RANGE_BEARING)
        x, p = up.mean, up.cov
        ekf_means.append(x)
        ekf_covs.append(p)
        records.append(_Rec(float(k), state))
        pos, cov = imm.position(state)
        np.testing.assert_allclose(pos, x[:2], rtol=0, atol=1e-10)
        np.testing.assert_allclose(cov, p[:2, :2], rtol=0, atol=1e-10)
        for j in range(n_models):
            np.testing.assert_allclose(state.means[j], x, rtol=0, atol=1e-10)
    if n_models == 2:  # equal likelihoods: mu follows the Markov chain alone, mu_l = Pi^T mu_(l-1)
        mu = priors.copy()
        for _ in range(len(zs) - 1):
            mu = pi.T @ mu
        np.testing.assert_allclose(state.probabilities, mu, rtol=0, atol=1e-12)
    smoothed = smooth_imm(records, imm, backward=backward)
    fs = [model.transition(1.0)] * (len(zs) - 1)
    qs = [model.process_noise(1.0)] * (len(zs) - 1)
    rts_m, rts_p = rts_smooth(ekf_means, ekf_covs, fs, qs)
    for s, m, p in zip(smoothed, rts_m, rts_p, strict=True):
        for j in range(n_models):
            np.testing.assert_allclose(s.means[j], m, rtol=0, atol=1e-9)
            np.testing.assert_allclose(s.covariances[j], p, rtol=0, atol=1e-9)


def test_mixing_across_dimensions_preserves_the_mixture_moments():
    rng = np.random.default_rng(5)
    params = ImmParams()
    imm = params.estimator()
    x_v, p_v = rng.normal(size=2), _spd(rng, 2, 0.3)
    x_a, p_a = rng.normal(size=4), _spd(rng, 4, 0.6)
    mu = np.array([0.6, 0.4])
    mixed = imm.mix(ImmState((x_v, x_a), (p_v, p_a), mu))
    pi = np.asarray(params.transition_matrix)
    c = pi.T @ mu
    np.testing.assert_allclose(mixed.probabilities, c, rtol=0, atol=1e-15)
    w = pi * mu[:, None] / c[None, :]  # w[i, j] = mu_(i|j)

    def moments(weights, comps):  # via raw second moments E[x x^T] - E[x] E[x]^T
        mean = sum(wi * m for wi, (m, _) in zip(weights, comps, strict=True))
        second = sum(wi * (p + np.outer(m, m)) for wi, (m, p) in zip(weights, comps, strict=True))
        return mean, second - np.outer(mean, mean)

    # into CWNV: the position marginal of the CWNA component
    m_ref, p_ref = moments(w[:, 0], [(x_v, p_v), (x_a[:2], p_a[:2, :2])])
    np.testing.assert_allclose(mixed.means[CWNV_MODEL_INDEX], m_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mixed.covariances[CWNV_MODEL_INDEX], p_ref, rtol=0, atol=1e-12)
    # into CWNA: its 2-state part is the weighted combination of the position parts ...
    m_pos, p_pos = moments(w[:, 1], [(x_v, p_v), (x_a[:2], p_a[:2, :2])])
    np.testing.assert_allclose(mixed.means[CWNA_MODEL_INDEX][:2], m_pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mixed.covariances[CWNA_MODEL_INDEX][:2, :2], p_pos, atol=1e-12)
    # ... and the whole is the mixture with CWNV's velocity N(0, 0.5 I) independent of position
    aug_p = np.zeros((4, 4))
    aug_p[:2, :2] = p_v
    aug_p[2:, 2:] = params.initial_velocity_var_m2_s2 * np.eye(2)
    m_full, p_full = moments(w[:, 1], [(np.r_[x_v, 0.0, 0.0], aug_p), (x_a, p_a)])
    np.testing.assert_allclose(mixed.means[CWNA_MODEL_INDEX], m_full, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mixed.covariances[CWNA_MODEL_INDEX], p_full, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# association, eq. (25)
# ---------------------------------------------------------------------------------------


def test_gate_is_the_chi_square_quantile_with_two_degrees_of_freedom():
    for p in (0.9, 0.99, 0.999):
        assert gate_threshold(p) ** 2 == pytest.approx(chi2.ppf(p, 2), rel=1e-12)
    cov = 0.5 * np.eye(2)[None]  # detection + track covariance = I: D is the distance
    assert associate([[3.0, 0.0]], cov, [[0.0, 0.0]], cov, gate_probability=0.99) == [(0, 0)]
    assert associate([[3.1, 0.0]], cov, [[0.0, 0.0]], cov, gate_probability=0.99) == []


def test_global_assignment_beats_greedy_nearest_neighbour():
    tracks = np.array([[0.0, 0.0], [1.5, 0.0]])
    dets = np.array([[1.0, 0.0], [3.5, 0.0]])
    cov = np.repeat(0.5 * np.eye(2)[None], 2, axis=0)
    d = association_distances(dets, cov, tracks, cov)
    np.testing.assert_allclose(d, [[1.0, 0.5], [3.5, 2.0]], atol=1e-12)
    # greedy: take the closest pair first (det 0 - track 1), then det 1 - track 0 (3.5)
    greedy_cost = 0.5 + 3.5
    pairs = associate(dets, cov, tracks, cov, gate_probability=0.99)
    assert sorted(pairs) == [(0, 0), (1, 1)]
    total = sum(d[k, q] for k, q in pairs)
    assert total == pytest.approx(3.0)
    assert total < greedy_cost


def test_a_far_detection_starts_a_new_track_and_the_unassociated_track_ends():
    """The paper's literal IV-C rules: drop at the first miss, report every track."""
    ue0, ue1 = (0.0, 1.0), (1.0, 1.0)
    tracker = ImmTracker(ImmParams(max_missed_steps=0, confirmation_hits=1))
    tracker.step(_scan(0, 0.0, ue0, [_detection(ue0, 0.0, 4.0, 30.0)]))
    out = tracker.step(_scan(1, 1.0, ue1, [_detection(ue1, 0.0, 20.0, -60.0)]))
    first, second = tracker.histories
    assert first.terminated and len(first) == 1
    assert not second.terminated and [e.track_id for e in out] == [second.track_id]
    # a new track sits at its detection, with the priors of VI-B
    det = second.records[0].detection
    np.testing.assert_allclose(out[0].position_m, [det.x, det.y], atol=1e-9)
    np.testing.assert_allclose(out[0].model_probabilities, [0.85, 0.15], atol=1e-12)
    # a one-location track smooths to its filtered estimate
    (only,) = smooth_track(first, reliable_only=False)
    np.testing.assert_allclose(only.position_m, first.records[0].position_m, atol=0)


# ---------------------------------------------------------------------------------------
# velocity initialisation at the second step (VI-B)
# ---------------------------------------------------------------------------------------


def test_specular_point_velocity_follows_the_foot_of_the_perpendicular():
    w0 = np.array([2.0, 5.0])
    t = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    p, v = np.array([1.0, 1.0]), np.array([0.7, -0.4])

    def foot(q):
        return w0 + ((q - w0) @ t) * t

    angle = math.atan2(*(foot(p) - p)[::-1])
    dt = 1e-6
    v_ref = (foot(p + v * dt) - foot(p)) / dt
    np.testing.assert_allclose(specular_point_velocity(v, angle), v_ref, rtol=0, atol=1e-9)


def test_second_step_initialises_the_cwna_velocity_from_the_cart_motion():
    """A wall at y = 2 seen at 90 deg from a cart moving +x at 2 m/s slides at (2, 0) m/s."""
    tracker = ImmTracker()
    ue0, ue1 = (10.0, 1.0), (11.0, 1.0)
    tracker.step(_scan(0, 0.0, ue0, [_detection(ue0, 0.0, 1.0, 90.0)]))
    tracker.step(_scan(1, 0.5, ue1, [_detection(ue1, 0.0, 1.0, 90.0)]))
    (history,) = tracker.histories
    first_cwna = history.records[0].state.means[CWNA_MODEL_INDEX]
    np.testing.assert_allclose(first_cwna[2:], [2.0, 0.0], atol=1e-12)
    # the point moved 1 m as predicted: CWNA explains it, CWNV (a static point) does not
    assert history.records[1].state.probabilities[CWNA_MODEL_INDEX] > 0.5


# ---------------------------------------------------------------------------------------
# end to end on the simulator's ground truth
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def corridor_run():
    """A cart along y = 1 m (x = 36..56 m, 1 m steps, 1 s apart) in the Tampere corridor.

    Ground truth from the simulator's ray tracer: the single-bounce specular point on the
    north wall (wall "north-4", y = 2) and the point scatterer locker-E at (46, 0.45).
    Detections: range from the centre and global angle with N(0, 0.2 m) and N(0, 10 deg)
    noise (VI-B's measurement std), positions by eq. (15).
    """
    scenario = load_scenario("tampere_corridor")
    wall_names = [w.name for w in scenario.walls]
    rng = np.random.default_rng(0)
    scans, label, truth = [], {}, {}
    for loc, x in enumerate(np.arange(36.0, 57.0, 1.0)):
        ue = (float(x), 1.0)
        tx, rx = cart_antenna_positions(ue, 0.0, D_ANT_M)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        dets = []
        for i in range(len(paths)):
            if paths.kind[i] == "reflection" and wall_names[paths.wall_index[i][0]] == "north-4":
                name = "wall"
            elif paths.kind[i] == "scatterer" and paths.scatterer[i] == "locker-E":
                name = "locker"
            else:
                continue
            point = paths.interactions[i][0]
            rel = point - np.asarray(ue)
            rho = math.hypot(*rel) + rng.normal(0.0, 0.2)
            angle = math.degrees(math.atan2(rel[1], rel[0])) + rng.normal(0.0, 10.0)
            det = _detection(ue, 0.0, rho, angle)
            dets.append(det)
            label[det] = name
            truth[(name, loc)] = point
        scans.append(_scan(loc, float(loc), ue, dets))
    tracker = ImmTracker()
    for scan in scans:
        tracker.step(scan)
    return tracker, label, truth, len(scans)


def _main_track(tracker, label, name):
    tracks = [h for h in tracker.histories if all(label[r.detection] == name for r in h.records)]
    return max(tracks, key=len)


def test_ground_truth_is_the_expected_geometry(corridor_run):
    _, _, truth, n = corridor_run
    for loc in range(n):  # the specular point lies straight across from the cart centre
        np.testing.assert_allclose(truth[("wall", loc)], [36.0 + loc, 2.0], atol=1e-9)
        np.testing.assert_allclose(truth[("locker", loc)], [46.0, 0.45], atol=1e-12)


@pytest.mark.parametrize("name", ["locker", "wall"])
def test_smoothed_track_beats_raw_detections_and_picks_the_right_model(corridor_run, name):
    tracker, label, truth, n = corridor_run
    history = _main_track(tracker, label, name)
    assert len(history) >= 0.8 * n  # one track follows the target through the run
    smoothed = smooth_track(history)
    assert len(smoothed) >= 0.6 * len(history)
    records = {r.location: r for r in history.records}
    r_cov = history.measurement_cov
    assert all(  # each kept point is better pinned down than one detection of it
        e.position_std_m <= single_detection_std_m(records[e.location], e.position_m, r_cov)
        for e in smoothed
    )
    by_loc = {r.location: r for r in history.records if r.detection is not None}
    raw_err = [
        np.hypot(r.detection.x - truth[(name, loc)][0], r.detection.y - truth[(name, loc)][1])
        for loc, r in by_loc.items()
    ]
    smooth_err = [np.linalg.norm(e.position_m - truth[(name, e.location)]) for e in smoothed]
    raw_rms = math.sqrt(np.mean(np.square(raw_err)))
    smooth_rms = math.sqrt(np.mean(np.square(smooth_err)))
    mu_cwna = np.mean([e.model_probabilities[CWNA_MODEL_INDEX] for e in smoothed])
    if name == "locker":  # static: CWNV, and averaging many detections of one point
        assert smooth_rms < 0.3 * raw_rms
        assert mu_cwna < 0.1
    else:  # a specular point sliding with the cart: CWNA
        assert smooth_rms < 0.9 * raw_rms
        assert mu_cwna > 0.9


def test_threshold_drops_only_unreliable_points(corridor_run):
    tracker, label, _, _ = corridor_run
    history = _main_track(tracker, label, "wall")
    everything = smooth_track(history, reliable_only=False)
    kept = smooth_track(history, max_position_std_m=0.3)
    assert len(everything) == len(history)
    assert {e.location for e in kept} == {e.location for e in everything if e.position_std_m <= 0.3}
    # smoothing never makes a point less certain than the forward filter left it
    for e, r in zip(everything, history.records, strict=True):
        assert np.trace(e.position_cov_m2) <= np.trace(r.position_cov_m2) + 1e-12


def test_pairwise_backward_step_handles_the_start_of_a_wall_track(corridor_run):
    """At a wall track's first location the model probabilities move from the priors (CWNV)
    to CWNA; the per-model RTS moves the CWNV hypothesis to the next location (a 1 m step),
    the pairwise one lets CWNA's transition explain the motion."""
    tracker, label, truth, _ = corridor_run
    history = _main_track(tracker, label, "wall")
    first = history.records[0]
    pair = smooth_track(history, reliable_only=False, backward="pairwise")[0]
    per = smooth_track(history, reliable_only=False, backward="per_model")[0]
    err = {
        name: np.linalg.norm(e.position_m - truth[("wall", e.location)])
        for name, e in (("pairwise", pair), ("per_model", per))
    }
    assert err["pairwise"] < err["per_model"]
    assert np.trace(pair.position_cov_m2) <= np.trace(first.position_cov_m2)
    assert np.trace(per.position_cov_m2) > np.trace(first.position_cov_m2)
    cwnv_per = per.state.means[CWNV_MODEL_INDEX]
    next_truth = truth[("wall", history.records[1].location)]
    this_truth = truth[("wall", first.location)]
    assert np.linalg.norm(cwnv_per - next_truth) < np.linalg.norm(cwnv_per - this_truth)


def test_scatterer_rows_have_the_run_directory_columns(corridor_run):
    tracker, label, _, _ = corridor_run
    smoothed = smooth_track(_main_track(tracker, label, "locker"))
    rows = scatterer_rows(smoothed, "imm_smoothed", kinds=["static"] * len(smoothed))
    assert list(rows[0]) == list(SCATTERERS_CSV_COLUMNS)
    assert rows[0]["var_x"] > 0 and rows[0]["method"] == "imm_smoothed"
    assert rows[0]["kind"] == "static"
    assert scatterer_rows(smoothed, "imm_smoothed")[0]["kind"] == ""
    with pytest.raises(ValueError, match="one kind per estimate"):
        scatterer_rows(smoothed, "imm_smoothed", kinds=["static"])


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gate_probability": 1.5}, "gate_probability"),
        ({"transition_matrix": ((0.9, 0.2), (0.1, 0.9))}, "rows must sum to 1"),
        ({"model_priors": (0.5, 0.6)}, "model_priors"),
        ({"range_std_m": -0.2}, "range_std_m"),
        ({"max_missed_steps": -1}, "max_missed_steps"),
    ],
)
def test_bad_parameters_are_rejected_with_their_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ImmParams(**kwargs)


def test_bad_tracker_input_is_rejected():
    tracker = ImmTracker()
    with pytest.raises(TypeError, match="LocationScan"):
        tracker.step({"location": 0})
    tracker.step(_scan(0, 1.0, (0.0, 1.0), []))
    with pytest.raises(ValueError, match="time_s must increase"):
        tracker.step(_scan(1, 1.0, (1.0, 1.0), []))
    with pytest.raises(TypeError, match="ImmParams"):
        ImmTracker({"gate_probability": 0.9})


def test_bad_smoother_input_is_rejected(corridor_run):
    tracker, _, _, _ = corridor_run
    with pytest.raises(ValueError, match="max_position_std_m"):
        smooth_track(tracker.histories[0], max_position_std_m=-1.0)
    with pytest.raises(TypeError, match="TrackHistory"):
        smooth_track([1, 2, 3])
    with pytest.raises(ValueError, match="method"):
        scatterer_rows([], "ista")


# ---------------------------------------------------------------------------------------
# track management: birth, confirmation, deletion (module docstring of processing.imm)
# ---------------------------------------------------------------------------------------


def test_a_track_is_born_confirmed_at_its_third_detection_and_deleted_after_its_misses():
    """A locker-like point at (5, 3) seen from a cart moving +x: detections at locations
    0..2, none at 3..5; a clutter detection far away at location 1 only. Allowed to coast
    through 2 misses, the track is deleted at the third."""
    point = np.array([5.0, 3.0])
    tracker = ImmTracker(ImmParams(max_missed_steps=2))  # confirmation at 3 hits (default)
    reported = []
    for loc in range(7):
        ue = (float(loc), 1.0)
        rel = point - np.asarray(ue)
        dets = []
        if loc <= 2:
            dets.append(
                _detection(ue, 0.0, float(np.hypot(*rel)), math.degrees(math.atan2(rel[1], rel[0])))
            )
        if loc == 1:
            dets.append(_detection(ue, 0.0, 12.0, -120.0))  # a one-off return
        out = tracker.step(_scan(loc, float(loc), ue, dets))
        reported.append({e.track_id for e in out})
        live = tracker.live_track_ids
        if loc == 4:
            assert 0 in live  # coasting through two misses
        if loc == 5:
            assert 0 not in live  # deleted at the third consecutive miss
    locker, clutter = tracker.histories
    assert reported[:3] == [set(), set(), {0}]  # reported from its confirmation on
    assert all(0 not in r for r in reported[3:])  # a coasting track reports nothing
    assert locker.confirmed and locker.confirmed_location == 2 and locker.terminated
    assert [r.location for r in locker.records] == [0, 1, 2, 3, 4]
    assert [r.location for r in locker.reported_records()] == [0, 1, 2]
    assert not clutter.confirmed and clutter.hits == 1
    smoothed = smooth_tracks(tracker.histories, max_position_std_m=10.0)
    assert sorted(e.location for e in smoothed) == [0, 1, 2]  # no tentative, no coasted tail
    assert all(e.track_id == 0 for e in smoothed)
    # the default, the paper's drop at the first miss, ends the track at location 3
    literal = ImmTracker()
    for loc in range(4):
        ue = (float(loc), 1.0)
        rel = point - np.asarray(ue)
        dets = (
            [_detection(ue, 0.0, float(np.hypot(*rel)), math.degrees(math.atan2(rel[1], rel[0])))]
            if loc <= 2
            else []
        )
        literal.step(_scan(loc, float(loc), ue, dets))
    assert literal.histories[0].terminated and len(literal.histories[0]) == 3


def _smoothed_at(
    location: int, xy: tuple[float, float], std_m: float, track: int
) -> SmoothedEstimate:
    state = ImmState((np.zeros(4),), (np.eye(4),), np.array([1.0]))
    cov = np.diag([std_m**2, (std_m / 2) ** 2])
    return SmoothedEstimate(track, location, float(location), np.array(xy), cov, np.ones(1), state)


def test_smoothed_points_keep_the_detectors_target_separation_per_location():
    # seen from the cart at the origin: a and b are 1 m apart in range and 10 deg apart in angle
    # (inside 2.3 m and 20 deg: one target for the detector), c is 35 deg off a; at the next
    # location the same two positions as a and b are both kept only if they are resolved there
    sensor = {0: (0.0, 0.0), 1: (0.0, 0.0), 2: (2.0, 1.0)}
    a = _smoothed_at(0, (3.0, 0.0), 0.3, 1)
    b = _smoothed_at(
        0, (4.0 * math.cos(math.radians(10)), 4.0 * math.sin(math.radians(10))), 0.2, 2
    )
    c = _smoothed_at(
        0, (3.0 * math.cos(math.radians(35)), 3.0 * math.sin(math.radians(35))), 0.5, 3
    )
    # across the angle branch cut: 179 and -179 deg are 2 deg apart
    d = _smoothed_at(1, (-5.0, 5.0 * math.tan(math.radians(1))), 0.4, 4)
    e = _smoothed_at(1, (-5.5, -5.5 * math.tan(math.radians(1))), 0.1, 5)
    # from (2, 1) the positions of a and b are 36 deg apart: both kept
    f = _smoothed_at(2, (3.0, 0.0), 0.3, 6)
    g = _smoothed_at(2, b.position_m, 0.2, 7)
    kept = separate_per_location(
        [a, b, c, d, e, f, g], sensor, min_separation_m=2.3, min_separation_deg=20.0
    )
    assert [k.track_id for k in kept] == [2, 3, 5, 6, 7]  # the more certain of each pair, in order
    with pytest.raises(ValueError, match="location 0"):
        separate_per_location([a], {}, min_separation_m=2.3, min_separation_deg=20.0)


def test_cart_velocity_input_is_the_change_of_the_specular_points_velocity():
    """VI-B's geometry at every step: a cart turning from +x to +y changes the velocity of a
    side wall's specular point (normal +y) by -x (it stops) and an end wall's (normal +x) by
    +y (it starts to slide); a cart that keeps its velocity changes nothing."""
    before, after = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    np.testing.assert_allclose(
        cart_velocity_input(before, after, math.pi / 2), [-1.0, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(cart_velocity_input(before, after, 0.0), [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(cart_velocity_input(after, after, 0.3), [0.0, 0.0], atol=1e-12)


def _there_and_back_wall_run(follow_cart_motion: bool, seed: int):
    """The north wall's specular point (ray-traced) seen from a cart that drives x = 38..44 m
    along y = 1 m, stops for one location and drives back, with VI-B's measurement noise."""
    scenario = load_scenario("tampere_corridor")
    walls = [w.name for w in scenario.walls]
    rng = np.random.default_rng(seed)
    xs = [38.0, 39.0, 40.0, 41.0, 42.0, 43.0, 44.0, 44.0, 43.0, 42.0, 41.0, 40.0, 39.0]
    tracker = ImmTracker(ImmParams(follow_cart_motion=follow_cart_motion))
    truth = {}
    for loc, x in enumerate(xs):
        ue, heading = (x, 1.0), 0.0 if loc < 7 else 180.0
        tx, rx = cart_antenna_positions(ue, heading, D_ANT_M)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        (i,) = [
            i
            for i in range(len(paths))
            if paths.kind[i] == "reflection" and walls[paths.wall_index[i][0]] == "north-4"
        ]
        point = paths.interactions[i][0]
        truth[loc] = point
        rel = point - np.asarray(ue)
        rho = math.hypot(*rel) + rng.normal(0.0, 0.2)
        angle = math.degrees(math.atan2(rel[1], rel[0])) + rng.normal(0.0, 10.0)
        tracker.step(_scan(loc, float(loc), ue, [_detection(ue, heading, rho, angle)], heading))
    return tracker, truth, len(xs)


def test_a_specular_track_follows_the_cart_through_a_stop_and_a_turnaround():
    """With the cart-motion input the wall's point stays one track through the stop and the
    return; with the paper's constant velocity alone the prediction carries the point on past
    the stop, out of the gate, and the track breaks. Measured over 10 noise draws: 9 whole
    tracks against 1."""
    errors, raw = [], []
    whole = {True: 0, False: 0}
    for seed in range(10):
        for follow in (True, False):
            tracker, truth, n = _there_and_back_wall_run(follow, seed)
            longest = max(tracker.histories, key=len)
            whole[follow] += len(longest) == n
            if follow and len(longest) == n:
                errors += [
                    float(np.linalg.norm(e.position_m - truth[e.location]))
                    for e in smooth_track(longest)
                ]
                raw += [
                    math.hypot(
                        r.detection.x - truth[r.location][0], r.detection.y - truth[r.location][1]
                    )
                    for r in longest.records
                ]
    assert whole[True] >= 8 and whole[False] <= 3
    # and the whole track is smoothed to better than its detections
    assert math.sqrt(np.mean(np.square(errors))) < math.sqrt(np.mean(np.square(raw)))
