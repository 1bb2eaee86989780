"""Static maps (ISTA-based and grid-based [66]) and measurement selection, eqs. (18)-(19).

Test data are synthesised from ground truth, not from the I/Q chain: single-bounce points of
the Tampere corridor (from the simulator's path tracer), a cart moving along y = 1 m, and
Gaussian measurement noise of the paper's std (range 0.2 m, angle 10 deg, sec. VI-B); RSS
values drawn from the two path-loss hypotheses of eq. (18) with known parameters.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from builders import detection_at

from acquisition.scenario import load_scenario
from instruments.antennas import cart_antenna_positions
from processing.detection import Detection, LocationScan
from processing.range_angle import (
    RangeAngleGrid,
    cells_to_xy,
    delay_from_range,
)
from processing.selection import (
    MeasurementSelector,
    PathLossParameters,
    em_path_loss,
    h0_posterior,
    initial_parameters,
    select_measurements,
)
from processing.static_map import (
    SCATTERERS_CSV_COLUMNS,
    GridMap,
    LocationChart,
    detections_chart,
    gaussian_kernel,
    grid_static_map,
    ista_map_points,
    ista_static_map,
    location_chart,
    map_rows,
)
from sims.channel import trace_paths

RANGE_STD_M = 0.2  # sec. VI-B measurement std
ANGLE_STD_DEG = 10.0
D_ANT_M = 0.6


_detection = detection_at


def _scan(location: int, ue_xy: tuple[float, float], dets: list[Detection]) -> LocationScan:
    tx, rx = cart_antenna_positions(ue_xy, 0.0, D_ANT_M)
    return LocationScan(
        location=location,
        time_s=float(location),
        ue_xy_m=ue_xy,
        ue_heading_deg=0.0,
        tx_xy_m=(float(tx[0]), float(tx[1])),
        rx_xy_m=(float(rx[0]), float(rx[1])),
        detections=tuple(dets),
    )


# ---------------------------------------------------------------------------------------
# ISTA-based static map
# ---------------------------------------------------------------------------------------


def test_ista_static_map_puts_single_bounce_detections_on_the_true_interaction_points() -> None:
    scenario = load_scenario("tampere_corridor")
    scans, truth, truth_loc = [], [], []
    for loc, x_ue in enumerate([40.0, 44.0, 48.0]):
        tx, rx = cart_antenna_positions((x_ue, 1.0), 0.0, D_ANT_M)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        dets = []
        for kind, points in zip(paths.kind, paths.interactions, strict=True):
            if kind not in ("reflection", "scatterer"):
                continue
            p = points[0]
            rng_m = math.hypot(p[0] - x_ue, p[1] - 1.0)
            bearing = math.degrees(math.atan2(p[1] - 1.0, p[0] - x_ue))
            dets.append(_detection((x_ue, 1.0), 0.0, rng_m, bearing))
            truth.append(p)
            truth_loc.append(loc)
        scans.append(_scan(loc, (x_ue, 1.0), dets))
    pts = ista_map_points(scans)
    assert len(pts) == len(truth) > 9  # walls + the three lockers, from each location
    np.testing.assert_allclose(pts.xy_m, np.asarray(truth), atol=1e-9)
    np.testing.assert_array_equal(pts.location, truth_loc)
    np.testing.assert_array_equal(ista_static_map(scans), pts.xy_m)
    # the lockers (point scatterers) are among the map points
    for locker in ([42.0, 0.45], [46.0, 0.45], [50.0, 0.45]):
        assert np.min(np.linalg.norm(pts.xy_m - locker, axis=1)) < 1e-9


def test_ista_static_map_of_no_detections_is_empty() -> None:
    assert ista_static_map([_scan(0, (0.0, 1.0), [])]).shape == (0, 2)
    with pytest.raises(TypeError, match="LocationScan"):
        ista_static_map([object()])  # type: ignore[list-item]


# ---------------------------------------------------------------------------------------
# grid-based static map: kernel, binning, averaging
# ---------------------------------------------------------------------------------------


def test_gaussian_kernel_is_the_normalised_5x5_sigma_1_gaussian() -> None:
    k = gaussian_kernel()
    assert k.shape == (5, 5)
    assert k.sum() == pytest.approx(1.0, abs=1e-15)
    u = np.arange(-2, 3)
    expected_ratio = np.exp(-(u[:, None] ** 2 + u[None, :] ** 2) / 2.0)
    np.testing.assert_allclose(k / k[2, 2], expected_ratio, rtol=1e-14)
    one_d = np.exp(-(u**2) / 2.0).sum()
    assert k[2, 2] == pytest.approx(1.0 / one_d**2, rel=1e-14)  # 0.1621
    with pytest.raises(ValueError, match="odd"):
        gaussian_kernel(4, 5)
    with pytest.raises(ValueError, match="sigma"):
        gaussian_kernel(5, 5, 0.0)


def test_single_point_blob_sums_to_its_value_and_thresholds_to_its_cross() -> None:
    chart = LocationChart(np.array([3.7]), np.array([5.13]), np.array([3.31]))
    g = grid_static_map([chart], extent_m=(0.0, 10.0, 0.0, 8.0))
    assert isinstance(g, GridMap) and g.shape == (40, 50)
    assert g.values.sum() == pytest.approx(3.7, rel=1e-12)
    i, j = g.cell_of(5.13, 3.31)
    assert (int(i), int(j)) == (25, 16)
    support = np.argwhere(g.values > 0.0)
    assert support.min(axis=0).tolist() == [14, 23] and support.max(axis=0).tolist() == [18, 27]
    assert g.values[16, 25] == pytest.approx(3.7 * gaussian_kernel()[2, 2], rel=1e-12)
    # default threshold 0.5 x max: the 4-neighbours (exp(-1/2) = 0.61) stay, diagonals
    # (exp(-1) = 0.37) go
    centre = np.array([5.1, 3.3])
    expected = centre + 0.2 * np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]])
    got = g.points()
    assert len(got) == 5
    for p in expected:
        assert np.min(np.linalg.norm(got - p, axis=1)) < 1e-9


def test_average_is_per_location_maximum_then_mean_over_locations_or_coverage() -> None:
    # cell (i=2, j=1) of a 0.2 m map from (0, 0): x in [0.4, 0.6), y in [0.2, 0.4)
    loc0 = LocationChart(np.array([2.0, 1.5, 0.0]), np.array([0.45, 0.55, 3.0]), [0.25, 0.35, 3.0])
    loc1 = LocationChart(np.array([0.0]), np.array([0.5]), np.array([0.3]))  # covers, sees 0
    loc2 = LocationChart(np.array([0.0]), np.array([3.1]), np.array([3.1]))  # elsewhere
    ext = (0.0, 4.0, 0.0, 4.0)
    g_all = grid_static_map([loc0, loc1, loc2], extent_m=ext)
    g_cov = grid_static_map([loc0, loc1, loc2], extent_m=ext, average="coverage")
    assert g_all.average[1, 2] == pytest.approx(2.0 / 3.0)  # max(2.0, 1.5) once, over L = 3
    assert g_cov.average[1, 2] == pytest.approx(1.0)  # over the 2 locations covering it
    assert g_cov.coverage[1, 2] == 2 and g_all.n_locations == 3
    assert g_all.average.sum() == pytest.approx(2.0 / 3.0)
    # a callable source gives the same map
    charts = [loc0, loc1, loc2]
    g_fun = grid_static_map(lambda loc: charts[loc], n_locations=3, extent_m=ext)
    np.testing.assert_array_equal(g_fun.values, g_all.values)


def test_location_chart_places_a_polar_chart_cell_by_eqs_4_and_15() -> None:
    grid = RangeAngleGrid(max_range_m=10.0, n_range=131, n_angle=41, sector_deg=(-50.0, 50.0))
    ue, heading = (3.0, 1.0), 30.0
    target_range_m, target_rel_deg = 5.0, 20.0
    target = np.array(cells_to_xy(target_range_m, target_rel_deg, ue, heading), dtype=float)
    tau = delay_from_range(target_range_m, target_rel_deg, D_ANT_M)  # TX/RX 0.6 m apart
    chart = np.zeros(grid.shape)
    chart[int(grid.delay_index(tau)), int(grid.angle_index(target_rel_deg))] = 1.0
    lc = location_chart(chart, grid, d_ant_m=D_ANT_M, ue_xy_m=ue, ue_heading_deg=heading)
    assert lc.values.shape == grid.shape
    assert np.isnan(lc.x_m[0]).all()  # zero delay is shorter than the TX-RX path: no range
    g = grid_static_map([lc], cell_m=0.2)
    peak = np.unravel_index(np.argmax(g.values), g.shape)
    peak_xy = np.array([g.x_centres_m[peak[1]], g.y_centres_m[peak[0]]])
    # quantisation: half a range cell (0.04 m), half an angle cell (5 m x 1.25 deg = 0.11 m),
    # and half a map cell per axis
    assert np.all(np.abs(peak_xy - target) <= 0.2)


def _wall_scans(seed: int, *, noise_points: bool) -> list[LocationScan]:
    """A cart along y = 1 m (0.5 m steps, as in the RF campaign) seeing the corridor's south
    wall y = 0 at global bearings -150..-30 deg, with the paper's measurement noise; one
    uniformly placed isolated false detection per location if ``noise_points``."""
    scenario = load_scenario("tampere_corridor")
    south = scenario.walls_array()[0]
    assert np.allclose(south[:, 1], 0.0)  # the wall these tests recover
    rng = np.random.default_rng(seed)
    scans = []
    for loc, x_ue in enumerate(np.arange(0.0, 20.0 + 1e-9, 0.5)):
        bearings = np.arange(-150.0, -29.0, 10.0)
        true_range = 1.0 / np.sin(np.deg2rad(-bearings))  # from (x, 1) to y = 0
        noisy_range = true_range + rng.normal(0.0, RANGE_STD_M, bearings.size)
        noisy_bearing = bearings + rng.normal(0.0, ANGLE_STD_DEG, bearings.size)
        dets = [
            _detection((x_ue, 1.0), 0.0, r, b)
            for r, b in zip(noisy_range, noisy_bearing, strict=True)
        ]
        if noise_points:
            nx, ny = rng.uniform(1.0, 19.0), rng.uniform(3.0, 9.0)
            r = math.hypot(nx - x_ue, ny - 1.0)
            bearing = math.degrees(math.atan2(ny - 1.0, nx - x_ue))
            dets.append(_detection((x_ue, 1.0), 0.0, r, bearing))
        scans.append(_scan(loc, (float(x_ue), 1.0), dets))
    return scans


def test_grid_map_recovers_the_corridor_wall_within_one_cell() -> None:
    g = grid_static_map([detections_chart(s) for s in _wall_scans(0, noise_points=False)])
    assert g.cell_m == 0.2
    pts, w = g.points(), g.point_values()
    # every kept cell is the wall's cell row (centres at y = -0.1, 0.1) or its neighbour
    assert np.all(np.abs(pts[:, 1]) <= 1.5 * g.cell_m + 1e-9)
    # the value-weighted line through the kept cells lies within one cell of y = 0 along x
    a = np.column_stack([np.ones(len(pts)), pts[:, 0]]) * np.sqrt(w)[:, None]
    intercept, slope = np.linalg.lstsq(a, pts[:, 1] * np.sqrt(w), rcond=None)[0]
    x_span = np.linspace(2.0, 18.0, 17)
    assert np.all(np.abs(intercept + slope * x_span) < g.cell_m)
    # and the wall is continuous along the cart's path
    along = (g.x_centres_m > 2.0) & (g.x_centres_m < 18.0)
    assert g.mask[:, along].any(axis=0).mean() >= 0.9


def test_threshold_removes_isolated_noise_points() -> None:
    scans = _wall_scans(0, noise_points=True)
    charts = [detections_chart(s) for s in scans]
    g = grid_static_map(charts)
    noise_xy = np.array([[d.x, d.y] for s in scans for d in s.detections if d.y > 2.0])
    assert len(noise_xy) == len(scans)
    # the isolated returns are in the averaged map, but none survives the threshold
    ni, nj = g.cell_of(noise_xy[:, 0], noise_xy[:, 1])
    assert np.all(g.average[nj, ni] > 0.0)
    assert np.all(g.values[nj, ni] < g.threshold)
    assert not np.any(g.points()[:, 1] > 1.0)
    # control: a low threshold keeps them, so the test above can fail
    g_low = grid_static_map(charts, threshold_rel=0.05)
    assert np.count_nonzero(g_low.points()[:, 1] > 2.0) >= len(scans)


def test_grid_map_rejects_bad_input() -> None:
    chart = LocationChart(np.array([1.0]), np.array([0.0]), np.array([0.0]))
    with pytest.raises(ValueError, match="cell_m"):
        grid_static_map([chart], cell_m=0.0)
    with pytest.raises(ValueError, match="threshold_rel"):
        grid_static_map([chart], threshold_rel=1.5)
    with pytest.raises(ValueError, match="extent_m"):
        grid_static_map([chart], extent_m=(1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="n_locations"):
        grid_static_map(lambda loc: chart)
    with pytest.raises(TypeError, match="LocationChart"):
        grid_static_map([np.zeros(3)])
    with pytest.raises(ValueError, match="at least one"):
        grid_static_map([], extent_m=(0.0, 1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="same shape"):
        LocationChart(np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="grid's shape"):
        location_chart(
            np.zeros((3, 3)), RangeAngleGrid(), d_ant_m=0.6, ue_xy_m=(0, 0), ue_heading_deg=0.0
        )


# ---------------------------------------------------------------------------------------
# scatterers.csv rows
# ---------------------------------------------------------------------------------------


def test_map_rows_have_the_design_columns_and_empty_undefined_fields() -> None:
    assert SCATTERERS_CSV_COLUMNS == (
        "method",
        "location",
        "x",
        "y",
        "var_x",
        "var_y",
        "cov_xy",
        "track",
        "kind",
    )
    rows = map_rows("ista", [3, 4], [[1.0, 2.0], [3.0, 4.0]])
    assert [tuple(r) for r in rows] == [SCATTERERS_CSV_COLUMNS] * 2
    assert rows[1]["location"] == 4 and rows[1]["x"] == 3.0 and rows[1]["y"] == 4.0
    assert rows[0]["var_x"] == rows[0]["var_y"] == rows[0]["cov_xy"] == rows[0]["track"] == ""
    assert rows[0]["kind"] == ""
    grid_rows = map_rows("grid", None, np.zeros((0, 2)))
    assert grid_rows == []
    cov = np.array([[[0.04, 0.01], [0.01, 0.09]]])
    r = map_rows("imm_smoothed", 7, [[0.5, 0.5]], cov=cov, track=[12])[0]
    assert (r["var_x"], r["var_y"], r["cov_xy"], r["track"], r["location"]) == (
        0.04,
        0.09,
        0.01,
        12,
        7,
    )
    with pytest.raises(ValueError, match="method"):
        map_rows("kalman", 0, [[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        map_rows("ista", 0, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="symmetric"):
        map_rows("ista", 0, [[0.0, 0.0]], cov=[[[1.0, 0.5], [0.0, 1.0]]])
    with pytest.raises(ValueError, match="location"):
        map_rows("ista", [1, 2], [[0.0, 0.0]])


# ---------------------------------------------------------------------------------------
# measurement selection, eqs. (18)-(19)
# ---------------------------------------------------------------------------------------

TRUE = PathLossParameters(beta_db=-40.0, beta_prime_db=-55.0, alpha_prime=3.0)


def _rss_scans(
    seed: int, n_locations: int = 61, per_location: int = 10
) -> tuple[list[LocationScan], list[np.ndarray]]:
    """RSS drawn from eq. (18) with TRUE, s0 = 2 dB, s1 = 10 dB, p(H0) = 0.5. Distances
    log-uniform 1..20 m; multi-bounce paths only beyond d_th = 2.3 m (sec. IV-B, Fig. 3)."""
    rng = np.random.default_rng(seed)
    scans, labels = [], []
    for loc in range(n_locations):
        h0 = rng.random(per_location) < 0.5
        low = np.where(h0, math.log(1.0), math.log(2.3))
        d = np.exp(rng.uniform(low, math.log(20.0)))
        rss = np.where(
            h0,
            TRUE.mean_rss_h0_db(d) + rng.normal(0.0, 2.0, per_location),
            TRUE.mean_rss_h1_db(d) + rng.normal(0.0, 10.0, per_location),
        )
        dets = [
            _detection((float(loc), 1.0), 0.0, float(di), 0.0, rss_db=float(ri))
            for di, ri in zip(d, rss, strict=True)
        ]
        scans.append(_scan(loc, (float(loc), 1.0), dets))
        labels.append(h0)
    return scans, labels


def test_h0_posterior_is_bayes_rule_on_the_two_path_loss_lines() -> None:
    # on the H0 line at 10 m (-60 dB); the H1 line is at -55 - 30 = -85 dB there
    n0 = math.exp(0.0) / (2.0 * math.sqrt(2 * math.pi))
    n1 = math.exp(-0.5 * (25.0 / 10.0) ** 2) / (10.0 * math.sqrt(2 * math.pi))
    p = h0_posterior([10.0], [-60.0], TRUE)
    assert p[0] == pytest.approx(n0 / (n0 + n1), rel=1e-12)
    # prior 0.2 scales the odds by 0.25
    p2 = h0_posterior([10.0], [-60.0], TRUE, p_prior=0.2)
    assert p2[0] == pytest.approx(0.2 * n0 / (0.2 * n0 + 0.8 * n1), rel=1e-12)
    # on the H1 line far from H0 (20 m: H0 -66 dB, H1 -94 dB): almost surely H1
    assert h0_posterior([20.0], [-94.0], TRUE)[0] < 1e-20
    assert np.isnan(h0_posterior([5.0], [-np.inf], TRUE)[0])
    with pytest.raises(ValueError, match="> 0 m"):
        h0_posterior([0.0], [-50.0], TRUE)
    with pytest.raises(ValueError, match="p_prior"):
        h0_posterior([1.0], [-50.0], TRUE, p_prior=1.0)


def test_selection_rule_is_eq_19_on_hand_cases() -> None:
    p = np.array([0.5, 0.01, 0.0099, 0.0099, 0.0, np.nan, np.nan, 1e-30])
    d = np.array([10.0, 10.0, 10.0, 2.3, 2.2999, 2.3, 2.31, 30.0])
    keep = select_measurements(p, d, p_th=0.01, d_th_m=2.3)
    assert keep.tolist() == [True, True, False, True, True, True, False, False]
    # the distance clause alone keeps everything within d_th whatever the posterior
    assert select_measurements(np.zeros(3), np.array([0.5, 1.0, 2.3])).all()
    with pytest.raises(ValueError, match="equal length"):
        select_measurements([0.5], [1.0, 2.0])
    with pytest.raises(ValueError, match="probabilities"):
        select_measurements([1.5], [1.0])


def test_em_recovers_path_loss_parameters_and_classifies_over_90_percent() -> None:
    scans, labels = _rss_scans(seed=1)
    selector = MeasurementSelector(p_prior=0.5, p_th=0.01, d_th_m=2.3)
    correct = []
    for scan, h0 in zip(scans, labels, strict=True):
        keep = selector.update(scan)
        assert len(keep) == len(scan.detections)
        correct.append((selector.posterior_h0 > 0.5) == h0)
        d = np.array([det.range_m for det in scan.detections])
        np.testing.assert_array_equal(
            keep, (selector.posterior_h0 >= 0.01) | (d <= 2.3)
        )  # eq. (19) applied to this location's posteriors
    # tolerances ~3 standard errors of the class-known LS fits of the ~300 points per class:
    # beta: 2 dB / sqrt(300) = 0.12 dB; alpha': slope error 10 dB / (sqrt(300) std(log10 d))
    # = 10 / (17.3 x 0.27) = 2.1 dB/decade, i.e. 0.21 in alpha'; beta' is the H1 line
    # extrapolated to 1 m: 0.58 dB x sqrt(1 + 0.83^2 / 0.27^2) = 1.9 dB
    assert selector.beta_db == pytest.approx(TRUE.beta_db, abs=0.4)
    assert selector.alpha_prime == pytest.approx(TRUE.alpha_prime, abs=0.6)
    assert selector.beta_prime_db == pytest.approx(TRUE.beta_prime_db, abs=6.0)
    assert np.concatenate(correct).mean() > 0.9
    # H0 is kept, most far H1 is rejected
    d_all = np.array([det.range_m for s in scans for det in s.detections])
    p_final = h0_posterior(
        d_all, [det.rss_db for s in scans for det in s.detections], selector.params
    )
    keep_all = select_measurements(p_final, d_all)
    h0_all = np.concatenate(labels)
    assert keep_all[h0_all].mean() > 0.97
    assert keep_all[~h0_all].mean() < 0.3


def test_state_carries_over_from_location_to_location() -> None:
    scans, _ = _rss_scans(seed=2, n_locations=3)
    selector = MeasurementSelector()
    selector.update(scans[0])
    first = selector.params
    assert selector.history[0].start == initial_parameters(
        [d.range_m for d in scans[0].detections], [d.rss_db for d in scans[0].detections]
    )
    selector.update(scans[1])
    assert selector.history[1].start == first  # EM at location 1 starts from location 0's
    assert selector.history[1].n_em_measurements == 20  # all locations so far (default)

    # a location that cannot determine the H1 slope (two far measurements) keeps alpha'
    # from the previous location when EM runs on that location alone
    sparse = _scan(
        9,
        (0.0, 1.0),
        [
            _detection((0.0, 1.0), 0.0, 8.0, 0.0, rss_db=-90.0),
            _detection((0.0, 1.0), 0.0, 12.0, 0.0, rss_db=-95.0),
        ],
    )
    windowed = MeasurementSelector(history_locations=1, min_alpha_prime=None, one_sided=False)
    windowed.update(scans[0])
    alpha_before = windowed.alpha_prime
    windowed.update(sparse)
    assert windowed.history[-1].start.alpha_prime == alpha_before
    assert windowed.alpha_prime == alpha_before
    assert windowed.history[-1].n_em_measurements == 2
    fresh = MeasurementSelector(history_locations=1, min_alpha_prime=None, one_sided=False)
    fresh.update(sparse)
    assert fresh.alpha_prime == 2.0  # no previous estimate: the free-space default
    assert alpha_before != pytest.approx(2.0, abs=0.05)


def test_near_measurements_are_single_bounce_in_em_unless_asked_literally() -> None:
    # a weak return at 2 m (< d_th): 15 dB under the H0 line
    rss_db = float(TRUE.mean_rss_h0_db(2.0)) - 15.0
    scan = _scan(0, (0.0, 1.0), [_detection((0.0, 1.0), 0.0, 2.0, 0.0, rss_db=rss_db)])
    sel = MeasurementSelector(initial=TRUE, max_iter=0)
    sel.update(scan)
    assert sel.posterior_h0[0] == 1.0
    literal = MeasurementSelector(initial=TRUE, max_iter=0, near_is_h0=False)
    assert literal.update(scan) == [True]  # kept by d <= d_th anyway
    assert literal.posterior_h0[0] < 0.5
    assert h0_posterior([2.0], [rss_db], TRUE)[0] == pytest.approx(literal.posterior_h0[0])


def test_em_is_monotone_in_likelihood_and_converges() -> None:
    scans, _ = _rss_scans(seed=3, n_locations=20)
    d = np.array([det.range_m for s in scans for det in s.detections])
    rss = np.array([det.rss_db for s in scans for det in s.detections])
    start = initial_parameters(d, rss)
    prior = np.where(d <= 2.3, 1.0, 0.5)
    lls = [
        em_path_loss(d, rss, start, max_iter=k, p_prior=prior).log_likelihood
        for k in (0, 1, 2, 5, 50)
    ]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(lls))
    assert em_path_loss(d, rss, start).converged


@pytest.mark.parametrize(
    "bad",
    [{"p_prior": 0.0}, {"p_th": 1.5}, {"sigma_h1_db": -1.0}, {"history_locations": 0}],
    ids=lambda bad: next(iter(bad)),
)
def test_selector_refuses_a_bad_setting_naming_it(bad: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        MeasurementSelector(**bad)


def test_selector_rejects_bad_input() -> None:
    with pytest.raises(TypeError, match="LocationScan"):
        MeasurementSelector().update([])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="no path-loss estimate"):
        _ = MeasurementSelector().beta_db
    empty = MeasurementSelector()
    assert empty.update(_scan(0, (0.0, 1.0), [])) == []
    assert empty.params is None
