"""Angle-only BP-SLAM (processing.slam) and IMU-Calib (processing.imu).

Ground truth is built here independently of the code under test: the empty hall of
``sims/scenarios/empty_hall.yaml`` (PA at (5.667, 6.290) m; walls y = 7.660, x = 0, y = 0),
the VAs as mirror images of the PA in each wall, and the reflection points as the
intersection of the UE–VA segment with the wall line. Measurements are LOS + one specular
path per wall, each detected with P_d = 0.95, 6 deg Gaussian noise on AoD and AoA, and
Poisson(0.1) false alarms uniform over both angles.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from instruments.antennas import wrap_angle_deg
from processing.imu import (
    AccelerometerModel,
    kinematic_track,
    motion_matrices,
    predict_states,
    true_accelerations,
)
from processing.metrics import ospa, position_errors_m
from processing.slam import (
    AngleSlam,
    FeatureEstimate,
    FeatureMap,
    SlamParams,
    UeTrack,
    associate_bp,
    associate_exact,
    crowdsourced_map,
    distinct_features,
    pa_path_angles_deg,
    reflection_point_xy_m,
    run_crowdsourced,
    run_track,
    second_order_path_angles_deg,
    va_from_angles,
    va_from_angles_jacobian_m2,
    va_path_angles_deg,
)

PA = np.array([5.667, 6.290])
WALLS = (("y", 7.660), ("x", 0.0), ("y", 0.0))  # walls 1, 2, 3 of the hall
X_GRID = 1.667 + 0.8 * np.arange(10)  # UE active zone, 0.8 m grid
Y_GRID = 1.490 + 0.8 * np.arange(5)


def mirror(point: np.ndarray, wall: tuple[str, float]) -> np.ndarray:
    axis, c = wall
    q = np.array(point, dtype=float)
    q[0 if axis == "x" else 1] = 2 * c - q[0 if axis == "x" else 1]
    return q


VAS = np.array([mirror(PA, w) for w in WALLS])
TRUE_MAP = np.vstack([PA, VAS])


def direction_deg(v: np.ndarray) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def wall_hit(ue: np.ndarray, va: np.ndarray, wall: tuple[str, float]) -> np.ndarray:
    """Where the UE–VA segment crosses the wall line (the specular reflection point)."""
    k = 0 if wall[0] == "x" else 1
    lam = (wall[1] - ue[k]) / (va[k] - ue[k])
    return ue + lam * (va - ue)


def true_paths_deg(ue: np.ndarray) -> np.ndarray:
    """(AoD, AoA) of LOS and the three single-bounce paths, from the hall's walls."""
    rows = [[direction_deg(ue - PA), direction_deg(PA - ue)]]
    for wall, va in zip(WALLS, VAS, strict=True):
        rsp = wall_hit(ue, va, wall)
        rows.append([direction_deg(rsp - PA), direction_deg(rsp - ue)])
    return np.array(rows)


def hall_measurements(
    track: np.ndarray, rng: np.random.Generator, *, std_deg: float = 6.0
) -> list[np.ndarray]:
    out = []
    for ue in track:
        paths = true_paths_deg(ue)
        paths = paths[rng.random(len(paths)) < 0.95]
        paths = paths + std_deg * rng.standard_normal(paths.shape)
        clutter = rng.uniform(-180.0, 180.0, (rng.poisson(0.1), 2))
        z = np.vstack([paths, clutter])
        out.append(z[rng.permutation(len(z))])
    return out


def grid_track(cells: list[tuple[int, int]]) -> np.ndarray:
    return np.array([[X_GRID[i], Y_GRID[j]] for i, j in cells])


# Perimeter of the UE zone from the bottom-left corner: up, along the top, down the right.
TRACK_PERIMETER = grid_track(
    [(0, j) for j in range(5)]
    + [(i, 4) for i in range(1, 10)]
    + [(9, j) for j in (3, 2, 1, 0)]
    + [(8, 0), (7, 0)]
)
TRACK_MIDDLE = grid_track([(i, 2) for i in range(9, -1, -1)])
TRACK_RIGHT_BOTTOM = grid_track(
    [(9, 4), (9, 3), (9, 2), (9, 1), (9, 0)] + [(i, 0) for i in (8, 7, 6, 5, 4)]
)


def mean_error_m(result, track: np.ndarray) -> float:
    return float(position_errors_m(track, result.ue_xy_m).mean())


def map_ospa_m(estimate) -> float:
    return ospa(TRUE_MAP, estimate.feature_xy_m(), c_m=5.0, p=2.0)


# ----------------------------------------------------------------------------- geometry


UE_POINTS = [np.array([x, y]) for x, y in itertools.product(X_GRID[::3], Y_GRID[::2])]


@pytest.mark.parametrize("ue", UE_POINTS, ids=lambda u: f"{u[0]:.1f},{u[1]:.1f}")
def test_path_angles_follow_the_walls(ue: np.ndarray) -> None:
    expected = true_paths_deg(ue)
    np.testing.assert_allclose(pa_path_angles_deg(ue, PA), expected[0], atol=1e-9)
    for k, (wall, va) in enumerate(zip(WALLS, VAS, strict=True), start=1):
        np.testing.assert_allclose(va_path_angles_deg(ue, va, PA), expected[k], atol=1e-9)
        rsp = reflection_point_xy_m(ue, va, PA)
        np.testing.assert_allclose(rsp, wall_hit(ue, va, wall), atol=1e-12)
        # law of reflection at the RSP: the wall-normal component of the direction flips,
        # the tangential one is kept
        d_in = (rsp - PA) / np.linalg.norm(rsp - PA)
        d_out = (ue - rsp) / np.linalg.norm(ue - rsp)
        n = 0 if wall[0] == "x" else 1
        assert d_out[n] == pytest.approx(-d_in[n], abs=1e-12)
        assert d_out[1 - n] == pytest.approx(d_in[1 - n], abs=1e-12)


@pytest.mark.parametrize("ue", UE_POINTS[:4], ids=lambda u: f"{u[0]:.1f},{u[1]:.1f}")
def test_va_from_angles_is_eq3(ue: np.ndarray) -> None:
    for k, va in enumerate(VAS, start=1):
        aod, aoa = true_paths_deg(ue)[k]
        est, valid = va_from_angles(aod, aoa, ue, PA)
        assert bool(valid)
        np.testing.assert_allclose(est, va, atol=1e-9)
        rsp = reflection_point_xy_m(ue, va, PA)
        # eq. (3): the VA lies ‖RSP − PA‖ beyond the RSP along the AoA
        assert np.linalg.norm(est - rsp) == pytest.approx(np.linalg.norm(rsp - PA), rel=1e-12)
    # the LOS pair is no reflection: its two rays are collinear, so no VA
    aod, aoa = true_paths_deg(ue)[0]
    assert not bool(va_from_angles(aod, aoa, ue, PA)[1])


def test_va_jacobian_matches_finite_differences() -> None:
    ue = np.array([3.267, 2.290])
    h = 1e-4  # degrees
    for aod, aoa in true_paths_deg(ue)[1:]:
        dt = (va_from_angles(aod + h, aoa, ue, PA)[0] - va_from_angles(aod - h, aoa, ue, PA)[0]) / (
            2 * math.radians(h)
        )
        dp = (va_from_angles(aod, aoa + h, ue, PA)[0] - va_from_angles(aod, aoa - h, ue, PA)[0]) / (
            2 * math.radians(h)
        )
        numeric = abs(dt[0] * dp[1] - dt[1] * dp[0])
        assert va_from_angles_jacobian_m2(aod, aoa, ue, PA) == pytest.approx(numeric, rel=1e-6)


def test_valid_angle_pairs_are_a_quarter_of_the_torus() -> None:
    """The new-feature prior's normalisation: for random AoD/AoA pairs, the rays from the PA
    and from the UE meet in front of both in 1/4 of the cases, whatever the geometry."""
    rng = np.random.default_rng(3)
    for ue in (np.array([1.667, 1.49]), np.array([8.867, 4.69]), np.array([5.0, 6.0])):
        aod, aoa = rng.uniform(-180.0, 180.0, (2, 400_000))
        _, valid = va_from_angles(aod, aoa, ue, PA)
        assert np.mean(valid) == pytest.approx(0.25, abs=0.003)


# ----------------------------------------------------------------------------- IMU


def test_motion_matrices_are_eqs_20_and_22() -> None:
    a, b = motion_matrices(0.5)
    np.testing.assert_array_equal(a, [[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_array_equal(b, [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]])


def test_kinematic_track_is_constant_acceleration_motion() -> None:
    accel = np.tile([0.3, -0.2], (8, 1))
    dt = 0.25
    states = kinematic_track([1.0, 2.0, 0.8, 0.1], accel, dt)
    t = dt * np.arange(9)
    np.testing.assert_allclose(states[:, 0], 1.0 + 0.8 * t + 0.5 * 0.3 * t**2, atol=1e-12)
    np.testing.assert_allclose(states[:, 1], 2.0 + 0.1 * t - 0.5 * 0.2 * t**2, atol=1e-12)
    np.testing.assert_allclose(states[:, 3], 0.1 - 0.2 * t, atol=1e-12)
    np.testing.assert_allclose(true_accelerations(states, dt), accel, atol=1e-12)


def test_predict_states_applies_accel_and_driving_noise() -> None:
    rng = np.random.default_rng(1)
    u = np.tile([1.0, 2.0, 0.5, -0.5], (200_000, 1))
    out = predict_states(u, 2.0, accel_mps2=[0.1, 0.2], driving_noise_var_m2s4=0.04, rng=rng)
    np.testing.assert_allclose(out.mean(axis=0), [2.2, 1.4, 0.7, -0.1], atol=5e-3)
    # ω = B w: position variance σ² ΔT⁴/4, velocity variance σ² ΔT², covariance σ² ΔT³/2
    cov = np.cov(out.T)
    assert cov[0, 0] == pytest.approx(0.04 * 16 / 4, rel=0.02)
    assert cov[2, 2] == pytest.approx(0.04 * 4, rel=0.02)
    assert cov[0, 2] == pytest.approx(0.04 * 8 / 2, rel=0.02)
    assert abs(cov[0, 1]) < 0.01 * cov[0, 0]


def test_accelerometer_bias_noise_and_seed() -> None:
    states = kinematic_track([0, 0, 0, 0], np.tile([0.5, 0.0], (4000, 1)), 0.1)
    imu = AccelerometerModel(bias_mps2=(0.03, -0.02), noise_std_mps2=0.05, seed=7)
    a, b = imu.measure(states, 0.1), imu.measure(states, 0.1)
    np.testing.assert_array_equal(a, b)
    other = AccelerometerModel(bias_mps2=(0.03, -0.02), noise_std_mps2=0.05, seed=8)
    assert not np.allclose(other.measure(states, 0.1), a)
    err = a - [0.5, 0.0]
    np.testing.assert_allclose(err.mean(axis=0), [0.03, -0.02], atol=4 * 0.05 / math.sqrt(4000))
    np.testing.assert_allclose(err.std(axis=0), [0.05, 0.05], rtol=0.05)


def test_imu_bad_input() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        motion_matrices(-1.0)
    with pytest.raises(ValueError, match="states"):
        predict_states(np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="rng"):
        predict_states(np.zeros((3, 4)), 1.0, driving_noise_var_m2s4=0.1)
    with pytest.raises(ValueError, match="noise_std_mps2"):
        AccelerometerModel(noise_std_mps2=-1.0)


# ----------------------------------------------------------------------------- association


def brute_force_association(beta: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marginals by enumerating every joint association a allowed by the exclusion Ψ."""
    k, m = beta.shape[0], beta.shape[1] - 1
    p_legacy = np.zeros_like(beta)
    p_not = np.zeros(m)
    total = 0.0
    for a in itertools.product(range(m + 1), repeat=k):
        used = [j for j in a if j > 0]
        if len(used) != len(set(used)):
            continue  # one measurement generated by two features
        w = math.prod(beta[i, a[i]] for i in range(k))
        w *= math.prod(xi[j - 1] for j in range(1, m + 1) if j not in used)
        total += w
        for i in range(k):
            p_legacy[i, a[i]] += w
        for j in range(1, m + 1):
            if j not in used:
                p_not[j - 1] += w
    return p_legacy / total, p_not / total


def random_problem(rng: np.random.Generator, k: int, m: int, spread: float = 2.0):
    beta = np.exp(rng.normal(0.0, spread, (k, m + 1)))
    xi = 1.0 + np.exp(rng.normal(-2.0, spread, m))
    return beta, xi


@pytest.mark.parametrize("k,m", [(1, 1), (1, 4), (3, 1), (4, 1)])
def test_message_passing_is_exact_on_trees(k: int, m: int) -> None:
    rng = np.random.default_rng(10 * k + m)
    for _ in range(5):
        beta, xi = random_problem(rng, k, m)
        exact_legacy, exact_not = brute_force_association(beta, xi)
        bp = associate_bp(beta, xi)
        np.testing.assert_allclose(bp.p_legacy, exact_legacy, atol=1e-12)
        np.testing.assert_allclose(bp.p_not_legacy, exact_not, atol=1e-12)


@pytest.mark.parametrize("k,m", [(2, 2), (2, 3), (3, 3), (3, 4), (4, 3)])
def test_exact_association_equals_brute_force(k: int, m: int) -> None:
    rng = np.random.default_rng(100 + 10 * k + m)
    for _ in range(5):
        beta, xi = random_problem(rng, k, m)
        exact_legacy, exact_not = brute_force_association(beta, xi)
        dp = associate_exact(beta, xi)
        np.testing.assert_allclose(dp.p_legacy, exact_legacy, atol=1e-12)
        np.testing.assert_allclose(dp.p_not_legacy, exact_not, atol=1e-12)
        # every measurement has exactly one origin
        np.testing.assert_allclose(exact_legacy[:, 1:].sum(axis=0) + exact_not, 1.0, atol=1e-12)
        # the message to feature i reproduces its marginal from its own weights
        for res in (dp, associate_bp(beta, xi)):
            p = np.concatenate([beta[:, :1], beta[:, 1:] * res.kappa], axis=1)
            np.testing.assert_allclose(p / p.sum(1, keepdims=True), res.p_legacy, atol=1e-12)


@pytest.mark.parametrize("k,m", [(2, 3), (3, 3), (4, 5)])
def test_message_passing_on_loopy_slam_like_problems(k: int, m: int) -> None:
    """With loops BP is approximate; on SLAM-like problems (each feature explains one
    measurement far better than the others) it agrees with brute force to 1e-3."""
    rng = np.random.default_rng(7 * k + m)
    for _ in range(5):
        beta = np.exp(rng.normal(-3.0, 1.0, (k, m + 1)))
        beta[:, 0] = rng.uniform(0.05, 0.2, k)  # missed detection or absent
        for i, j in enumerate(rng.permutation(m)[:k]):
            beta[i, j + 1] = np.exp(rng.uniform(5.0, 8.0))  # the feature's own measurement
        xi = 1.0 + np.exp(rng.normal(-4.0, 1.0, m))
        exact_legacy, exact_not = brute_force_association(beta, xi)
        bp = associate_bp(beta, xi)
        np.testing.assert_allclose(bp.p_legacy, exact_legacy, atol=1e-3)
        np.testing.assert_allclose(bp.p_not_legacy, exact_not, atol=1e-3)


def test_association_bad_input() -> None:
    with pytest.raises(ValueError, match="not_legacy_weights"):
        associate_bp(np.ones((2, 3)), np.ones(3))
    with pytest.raises(ValueError, match="non-negative"):
        associate_exact(-np.ones((2, 3)), np.ones(2))


# ----------------------------------------------------------------------------- SLAM


def test_params_from_the_campaign_config() -> None:
    from acquisition.config import BistaticProcessing

    prm = SlamParams.from_processing(BistaticProcessing(), n_particles=1000)
    assert prm.n_particles == 1000
    assert prm.driving_noise_var_m2s4 == 0.0711  # scenario 1 of the paper, sec. V-A1
    assert (prm.p_detect, prm.p_survive, prm.mu_false, prm.mu_new) == (0.95, 0.999, 0.1, 1e-6)
    assert (prm.detection_threshold, prm.unreliability_threshold) == (0.5, 1e-4)


def test_params_and_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="p_detect"):
        SlamParams(p_detect=1.5)
    with pytest.raises(ValueError, match="unreliability_threshold"):
        SlamParams(unreliability_threshold=0.6)
    with pytest.raises(TypeError, match="SlamParams"):
        AngleSlam({"n_particles": 100}, PA, [1.0, 1.0])  # type: ignore[arg-type]
    slam = AngleSlam(SlamParams(n_particles=100), PA, [1.667, 1.49])
    with pytest.raises(ValueError, match=r"\(L, 2\)"):
        slam.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="imu_accel"):
        slam.step(np.zeros((1, 2)), imu_accel=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="imu_accel_mps2"):
        run_track(
            SlamParams(n_particles=100),
            PA,
            [1.667, 1.49],
            [np.zeros((0, 2))] * 3,
            imu_accel_mps2=np.zeros((3, 2)),
        )


def test_existence_of_a_missed_feature_follows_eqs_16_and_28() -> None:
    """A PA that survives (P_s) and is then missed (1 - P_d): r' = r P_s (1 - P_d) /
    (r P_s (1 - P_d) + 1 - r P_s), exactly, since P_d does not depend on the particles."""
    ue = TRACK_PERIMETER[0]
    slam = AngleSlam(SlamParams(n_particles=1_000, pa_always_exists=False), PA, ue)
    first = slam.step(true_paths_deg(ue)[:1])  # LOS only, at the known start
    assert [f.existence for f in first.features if f.kind == "pa"] == [1.0]
    second = slam.step(np.zeros((0, 2)))  # nothing detected
    r = 0.999
    expected = r * 0.05 / (r * 0.05 + (1.0 - r))
    (pa,) = [f for f in slam.features(include_unconfirmed=True) if f.kind == "pa"]
    assert pa.existence == pytest.approx(expected, rel=1e-12)
    assert second.step == 1 and slam.step_index == 2


def test_the_pa_exists_however_long_its_los_is_blocked() -> None:
    """The BS is there: with ``pa_always_exists`` its existence stays 1 through steps that do
    not detect the LOS (eq. 16 would prune it, as the paper's model does)."""
    track = TRACK_MIDDLE
    meas = [true_paths_deg(ue)[1:] for ue in track]  # the walls only: the LOS is blocked
    kept = {}
    for pin in (True, False):
        prm = SlamParams(n_particles=2_000, seed=3, pa_always_exists=pin)
        res = run_track(prm, PA, track[0], meas, angle_std_deg=[np.full((3, 2), 1.0)] * 10)
        kept[pin] = [f for f in res.features if f.kind == "pa"]
        assert len([f for f in res.features if f.kind == "va"]) == 3
    assert len(kept[True]) == 1 and kept[True][0].existence == 1.0
    assert np.linalg.norm(np.subtract(kept[True][0].xy, PA)) < 0.2
    assert kept[False] == []


def test_accurate_angles_give_an_accurate_track_and_map() -> None:
    """With 0.5 deg angle noise (and the filter told 1 deg) SLAM must be near exact."""
    track = TRACK_PERIMETER[:12]
    meas = hall_measurements(track, np.random.default_rng(5), std_deg=0.5)
    prm = SlamParams(n_particles=10_000, angle_std_deg=1.0, seed=1)
    res = run_track(prm, PA, track[0], meas)
    assert mean_error_m(res, track) < 0.15
    assert map_ospa_m(res.estimates[-1]) < 0.25
    kinds = sorted(f.kind for f in res.features)
    assert kinds == ["pa", "va", "va", "va"]


def test_feature_map_hand_over_keeps_the_beliefs() -> None:
    track = TRACK_PERIMETER[:4]
    meas = hall_measurements(track, np.random.default_rng(6), std_deg=1.0)
    slam = AngleSlam(SlamParams(n_particles=2_000, angle_std_deg=1.0), PA, track[0])
    for z in meas:
        slam.step(z)
    fmap = slam.feature_map()
    assert isinstance(fmap, FeatureMap)
    assert np.all(fmap.existence >= slam.params.unreliability_threshold)
    later = AngleSlam(SlamParams(n_particles=3_000), PA, track[0], prior_map=fmap)
    before = {f.id: f.xy for f in slam.features()}
    after = {f.id: f.xy for f in later.features()}
    assert before.keys() == after.keys()
    for fid, xy in before.items():  # re-drawn to 3000 particles: same cloud, same mean
        assert np.linalg.norm(np.subtract(after[fid], xy)) < 0.2


def test_single_ue_in_the_empty_hall() -> None:
    """Paper sec. V-A3 reports ≈ 0.5 m mean position error and ≈ 0.6 m OSPA map error.

    20-step perimeter track, 6 deg angle noise, missed detections and false alarms, 1e5
    particles (the paper's count), three noise realisations. Achieved (10 realisations,
    see the module report): mean position error 0.56 m on average (≤ 0.5 m in 4 of 10),
    converged OSPA 0.85 m (≤ 0.6 m in 2 of 10); with the true map known the localisation
    error at 6 deg on this track is already 0.46 m. The bounds below are the achieved
    figures with margin, not the paper's.
    """
    errors, ospas = [], []
    for realisation in range(3):
        meas = hall_measurements(TRACK_PERIMETER, np.random.default_rng(2024 + realisation))
        prm = SlamParams(n_particles=100_000, seed=3 + realisation)
        res = run_track(prm, PA, TRACK_PERIMETER[0], meas)
        errors.append(mean_error_m(res, TRACK_PERIMETER))
        ospas.append(max(map_ospa_m(e) for e in res.estimates[-5:]))  # after convergence
        # one PA and one VA per wall; false alarms never confirmed for good
        assert sorted(f.kind for f in res.features) == ["pa", "va", "va", "va"]
    print(f"single UE: mean errors {np.round(errors, 3)} m, OSPA {np.round(ospas, 3)} m")
    assert np.mean(errors) <= 0.75
    assert np.mean(ospas) <= 0.9
    assert min(errors) <= 0.5  # the paper's figure is reached on some realisations


def test_crowdsourcing_improves_later_ues() -> None:
    """Paper sec. V-A4: later UEs that inherit the map localise and map better."""
    tracks = [TRACK_PERIMETER, TRACK_MIDDLE, TRACK_RIGHT_BOTTOM]
    prm = SlamParams(n_particles=10_000, seed=0)
    multi_err, single_err, multi_ospa, single_ospa = [], [], [], []
    for realisation in range(3):
        rng = np.random.default_rng(300 + realisation)
        meas = [hall_measurements(t, rng) for t in tracks]
        prm_r = SlamParams(n_particles=prm.n_particles, seed=10 * realisation)
        multi = run_crowdsourced(
            prm_r, PA, [UeTrack(tuple(t[0]), m) for t, m in zip(tracks, meas, strict=True)]
        )
        for k in (1, 2):
            single = run_track(prm_r, PA, tracks[k][0], meas[k], seed=10 * realisation + k)
            multi_err.append(mean_error_m(multi[k], tracks[k]))
            single_err.append(mean_error_m(single, tracks[k]))
            multi_ospa.append(map_ospa_m(multi[k].estimates[-1]))
            single_ospa.append(map_ospa_m(single.estimates[-1]))
    multi_err, single_err = np.array(multi_err), np.array(single_err)
    print("later UEs, mean error MU / SU:", multi_err.round(2), single_err.round(2))
    print("later UEs, OSPA MU / SU:", np.round(multi_ospa, 2), np.round(single_ospa, 2))
    assert np.mean(multi_err) < 0.8 * np.mean(single_err)
    assert np.mean(multi_ospa) < 0.7 * np.mean(single_ospa)


def test_the_crowdsourced_map_keeps_what_an_earlier_ue_confirmed() -> None:
    """UE 1 sees the LOS and the three walls; UE 2, later, not wall 1 (its reflection points
    off the finite wall, which the model cannot know). UE 2's misses drop wall 1's VA from
    its own map, but the run's map still holds all four features, where UE 2 left them if
    it kept them."""
    rng = np.random.default_rng(11)
    tracks = [TRACK_PERIMETER[:10], TRACK_RIGHT_BOTTOM]
    seen = [np.array([0, 1, 2, 3]), np.array([0, 2, 3])]  # rows of true_paths_deg
    meas = [
        [true_paths_deg(ue)[rows] + 1.0 * rng.standard_normal((len(rows), 2)) for ue in track]
        for track, rows in zip(tracks, seen, strict=True)
    ]
    prm = SlamParams(n_particles=5_000, angle_std_deg=1.0, seed=2)
    results = run_crowdsourced(
        prm, PA, [UeTrack(tuple(t[0]), m) for t, m in zip(tracks, meas, strict=True)]
    )
    merged = crowdsourced_map(results)
    assert sorted(f.kind for f in merged) == ["pa", "va", "va", "va"]
    xy = np.array([f.xy for f in merged])
    assert ospa(TRUE_MAP, xy, c_m=5.0, p=2.0) < 0.5
    last = {f.id: f for f in results[-1].features}
    assert len(last) == 3  # wall 1's VA is not in UE 2's own map
    assert {f.id: f for f in merged if f.id in last} == last  # UE 2's estimates where it has one
    with pytest.raises(TypeError, match="TrackResult"):
        crowdsourced_map([merged])


def turning_track() -> np.ndarray:
    """A UE that starts at rest, speeds up to 0.8 m/s and drives a rounded rectangle."""
    v = np.zeros(2)
    accel = [np.array([0.8, 0.0])]
    v = v + accel[0]
    for turn_deg in [0, 0, 0, 0, 45, 45, 0, 45, 45, 0, 0, 0, 45, 45, 0, 0]:
        c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
        v_next = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        accel.append(v_next - v)
        v = v_next
    return kinematic_track([2.0, 1.7, 0.0, 0.0], np.array(accel), 1.0)


def test_imu_lowers_the_error_at_6_deg() -> None:
    """Paper sec. IV-C / V-B2: the accelerometer input of eq. (21) improves the track."""
    states = turning_track()
    track = states[:, :2]
    assert track[:, 0].min() >= X_GRID[0] and track[:, 0].max() <= X_GRID[-1]
    assert track[:, 1].min() >= Y_GRID[0] and track[:, 1].max() <= Y_GRID[-1]
    imu = AccelerometerModel(bias_mps2=(0.02, -0.01), noise_std_mps2=0.05, seed=4)
    accel = imu.measure(states, 1.0)
    prm = SlamParams(n_particles=10_000, seed=2, imu_driving_noise_var_m2s4=0.005)
    without, with_imu = [], []
    for realisation in range(2):
        meas = hall_measurements(track, np.random.default_rng(400 + realisation))
        a = run_track(prm, PA, track[0], meas, ue_initial_velocity_mps=(0.0, 0.0))
        b = run_track(prm, PA, track[0], meas, imu_accel_mps2=accel, ue_initial_velocity_mps=(0, 0))
        without.append(mean_error_m(a, track))
        with_imu.append(mean_error_m(b, track))
    print("mean error without / with IMU:", np.round(without, 2), np.round(with_imu, 2))
    assert np.mean(with_imu) < 0.75 * np.mean(without)


# ----------------------------------------------------------------------------- sub-beam angles


def _two_wall_paths_deg(ue: np.ndarray, pa: np.ndarray, order: int) -> np.ndarray:
    """(AoD, AoA) of the paths of at most ``order`` bounces between walls y = 0 and y = 6."""
    rows = [[direction_deg(ue - pa), direction_deg(pa - ue)]]
    walls = (("y", 0.0), ("y", 6.0))
    for seq in itertools.chain.from_iterable(
        itertools.product(range(2), repeat=k) for k in range(1, order + 1)
    ):
        if any(a == b for a, b in itertools.pairwise(seq)):
            continue  # the same wall twice in a row is no path
        images = [pa]
        for w in seq:
            images.append(mirror(images[-1], walls[w]))
        point, hits = ue, []
        for w, image in zip(reversed(seq), reversed(images[1:]), strict=True):
            point = wall_hit(point, image, walls[w])
            hits.append(point)
        rows.append([direction_deg(hits[-1] - pa), direction_deg(hits[0] - ue)])
    return np.array(rows)


def test_a_second_order_path_does_not_become_a_first_order_va() -> None:
    """Second-order paths are left to the clutter of the association: with the fit's sub-beam
    angle variance, no single first-order VA explains their (AoD, AoA) as the UE moves."""
    pa = np.array([3.0, 4.5])
    track = np.array([[1.0 + 0.8 * k, 2.0] for k in range(10)])
    first = np.array([mirror(pa, ("y", 0.0)), mirror(pa, ("y", 6.0))])
    second = np.array([mirror(first[1], ("y", 0.0)), mirror(first[0], ("y", 6.0))])
    rng = np.random.default_rng(5)
    meas = []
    for ue in track:
        z = _two_wall_paths_deg(ue, pa, 2)
        assert len(z) == 5  # LOS, two single and two double bounces
        meas.append(z + 0.5 * rng.standard_normal(z.shape))
    stds = [np.full(z.shape, 0.5) for z in meas]
    res = run_track(SlamParams(n_particles=20_000, seed=1), pa, track[0], meas, angle_std_deg=stds)
    vas = np.array([f.xy for f in res.features if f.kind == "va"]).reshape(-1, 2)
    assert len(vas) == 2
    assert np.all(np.min(np.linalg.norm(vas[:, None] - first[None], axis=2), axis=1) < 0.5)
    assert np.min(np.linalg.norm(vas[:, None] - second[None], axis=2)) > 1.0
    assert mean_error_m(res, track) < 0.2


@pytest.mark.parametrize(
    ("pa", "walls"),
    [
        ((3.0, 4.5), (("y", 0.0), ("y", 6.0))),  # parallel walls
        ((3.0, 4.0), (("y", 0.0), ("x", 0.0))),  # a corner
        ((5.667, 6.290), (("y", 7.660), ("x", 0.0))),  # the hall's walls 1 and 2
    ],
)
def test_second_order_path_angles_are_the_image_method(pa: tuple, walls: tuple) -> None:
    """The double bounce PA → wall 1 → wall 2 → UE, traced here by mirroring and hitting the
    walls one by one, against :func:`second_order_path_angles_deg` from the two VAs alone."""
    pa = np.asarray(pa)
    vas = [mirror(pa, w) for w in walls]
    rng = np.random.default_rng(11)
    checked = 0
    for ue in rng.uniform([0.5, 0.5], [5.5, 5.5], size=(20, 2)):
        for a, b in ((0, 1), (1, 0)):
            angles, exists = second_order_path_angles_deg(ue, vas[a], vas[b], pa)
            image = mirror(vas[a], walls[b])  # VA_12
            r2 = wall_hit(ue, image, walls[b])
            r1 = wall_hit(r2, vas[a], walls[a])
            expected = [direction_deg(r1 - pa), direction_deg(image - ue)]
            if exists:
                checked += 1
                assert np.allclose(wrap_angle_deg(angles - expected), 0.0, atol=1e-9)
    assert checked >= 20
    # a UE behind the second wall sees no double bounce
    behind = pa + 0.75 * (vas[1] - pa)  # past wall 2, the bisector of PA-VA_2
    assert not second_order_path_angles_deg(behind, vas[0], vas[1], pa)[1]


def test_double_bounces_of_the_map_are_clutter_not_new_features() -> None:
    """Two confirmed VAs predict their double bounces: a measurement on one raises the clutter
    intensity there by orders of magnitude, and a measurement elsewhere keeps the paper's
    uniform μ_false f_false."""
    pa = np.array([3.0, 4.0])
    walls = (("y", 0.0), ("x", 0.0))
    vas = np.array([mirror(pa, w) for w in walls])
    ue = np.array([1.0, 3.0])
    prm = SlamParams(n_particles=2_000, seed=4)
    prior = FeatureMap(
        particles_xy_m=np.concatenate(
            [np.repeat(p[None, None], 2_000, axis=1) for p in (pa, *vas)]
        ),
        existence=np.ones(3),
        is_pa=np.array([True, False, False]),
        ids=np.arange(3),
        undetected_mean=0.1,
        next_id=3,
    )
    slam = AngleSlam(prm, pa, ue, prior_map=prior)
    double, exists = second_order_path_angles_deg(ue, vas[0], vas[1], pa)
    assert exists
    z = np.radians(np.stack([double, double + np.array([40.0, -50.0])]))
    kappa = np.full((2, 2), 1.0 / math.radians(1.0) ** 2)
    clutter = slam._clutter_intensity(z, kappa)
    uniform = prm.mu_false / (2 * math.pi) ** 2
    assert clutter[1] == pytest.approx(uniform, rel=1e-6)
    assert clutter[0] > 1e3 * uniform
    off = AngleSlam(replace(prm, second_order_clutter=False), pa, ue, prior_map=prior)
    assert np.allclose(off._clutter_intensity(z, kappa), uniform)


def test_the_pa_of_a_short_clean_track_with_a_turn_is_kept() -> None:
    """An L-shaped grid track (a 90 deg turn) with sub-beam angles (0.5 deg): the UE follows
    the turn, the PA stays in the map, the track keeps its scale. With the paper's motion
    model alone (no heading change) the turn is four driving-noise deviations away."""
    track = grid_track([(i, 0) for i in range(5)] + [(4, j) for j in range(1, 5)])
    rng = np.random.default_rng(8)
    meas = [true_paths_deg(ue) + 0.5 * rng.standard_normal((4, 2)) for ue in track]
    stds = [np.full((4, 2), 0.5) for _ in track]
    errors = {}
    for p_turn in (0.5, 0.0):
        prm = SlamParams(n_particles=20_000, seed=2, heading_change_probability=p_turn)
        res = run_track(prm, PA, track[0], meas, angle_std_deg=stds)
        errors[p_turn] = mean_error_m(res, track)
        if p_turn:
            pa = [f for f in res.features if f.kind == "pa"]
            assert len(pa) == 1 and np.linalg.norm(np.subtract(pa[0].xy, PA)) < 0.2
            span = np.linalg.norm(res.ue_xy_m[-1] - res.ue_xy_m[0])
            assert span == pytest.approx(np.linalg.norm(track[-1] - track[0]), abs=0.3)
    print("L track, mean error with / without heading change:", errors)
    assert errors[0.5] < 0.15
    assert errors[0.0] > 2 * errors[0.5]


def test_per_measurement_angle_std_is_checked() -> None:
    slam = AngleSlam(SlamParams(n_particles=100), PA, [2.0, 2.0])
    with pytest.raises(ValueError, match="angle_std_deg"):
        slam.step(np.zeros((2, 2)), angle_std_deg=np.ones((3, 2)))
    with pytest.raises(ValueError, match="angle_std_floor_deg"):
        slam.step(np.zeros((1, 2)), angle_std_deg=np.zeros((1, 2)))


def test_a_copy_of_a_feature_that_was_never_measured_apart_is_dropped() -> None:
    # PA at the origin, a wall at y = -2 (VA at (0, -4)) and a copy of its VA 0.3 m off, a wall
    # at x = 5 (VA at (10, 0)); the UE walks from (2, 1) to (4, 1). The copy's path stays
    # within one dictionary cell of the first VA's in both angles at every point: one of the
    # two goes, the less probable; the other wall's VA and the PA stay
    ue = np.column_stack([np.linspace(2.0, 4.0, 5), np.ones(5)])
    pa = FeatureEstimate(0, "pa", (0.0, 0.0), 1.0)
    va = FeatureEstimate(1, "va", (0.0, -4.0), 0.99)
    copy = FeatureEstimate(2, "va", (0.3, -4.2), 0.9)
    other = FeatureEstimate(3, "va", (10.0, 0.0), 0.8)
    kept = distinct_features([pa, va, copy, other], ue, aod_cell_deg=18.6, aoa_cell_deg=18.6)
    assert [f.id for f in kept] == [0, 1, 3]
    more_probable_copy = copy._replace(existence=0.999)
    kept = distinct_features(
        [pa, va, more_probable_copy, other], ue, aod_cell_deg=18.6, aoa_cell_deg=18.6
    )
    assert [f.id for f in kept] == [0, 2, 3]
    # a finer codebook resolves them: all four stay
    assert len(distinct_features([pa, va, copy, other], ue, aod_cell_deg=1, aoa_cell_deg=1)) == 4
    with pytest.raises(ValueError, match="aod_cell_deg"):
        distinct_features([pa], ue, aod_cell_deg=0.0, aoa_cell_deg=18.6)
