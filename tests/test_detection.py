"""Detection sensitivity from the noise, and the circular angle axis of a full-circle scan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from instruments.antennas import HornAntenna
from processing.detection import (
    detect_targets,
    full_circle_sector_deg,
    is_full_circle,
    noise_lambda,
)
from processing.range_angle import (
    RangeAngleGrid,
    RangeAngleModel,
    fista_chart,
    ls_chart,
    ls_noise_std,
)

N_SC, SCS_HZ, M_SYM = 792, 120e3, 8  # a narrower band than the paper's, to keep the test quick
D_ANT_M = 0.6


def _model(grid: RangeAngleGrid, directions_deg: np.ndarray) -> RangeAngleModel:
    offsets = (np.arange(N_SC) - N_SC // 2) * SCS_HZ
    horn = HornAntenna(20.0, 17.0)
    return RangeAngleModel.build(grid, offsets, directions_deg, horn, horn)


def _capture(
    model: RangeAngleModel, cells: list[tuple[int, int, float]], sigma2: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Z (N, I) of targets on grid cells (p, q, |b|) plus the coherent integration's noise.

    The noise of Z = (1/M) sum_m X_m^* (X_m H + V_m) is white with variance sigma^2 / M for
    unit-modulus symbols; returns (Z, X)."""
    rng = np.random.default_rng(seed)
    x = np.exp(1j * np.pi / 2 * rng.integers(0, 4, (M_SYM, N_SC)))
    b = np.zeros(model.grid.shape, dtype=complex)
    for p, q, amp in cells:
        b[p, q] = amp * np.exp(2j * np.pi * rng.random())
    shape = (N_SC, model.n_directions)
    noise = rng.normal(size=shape) + 1j * rng.normal(size=shape)
    return model.synthesize(b) + noise * math.sqrt(sigma2 / M_SYM / 2), x


def _detections(model, z, x, sigma2, lam, lam_scale, **kw):
    chart = fista_chart(z, model, lam=lam, lam_scale=lam_scale, max_iter=400, tol=1e-4).chart
    ls = ls_chart(z, model)
    return detect_targets(
        chart,
        model.grid,
        d_ant_m=D_ANT_M,
        reference_chart=ls,
        noise_std=ls_noise_std(model, sigma2, x),
        **kw,
    )


def _near(found, grid, cell, tol_m, tol_deg):
    p, q = cell
    return [
        d
        for d in found
        if abs(grid.ranges_m[d.range_index] - grid.ranges_m[p]) <= tol_m
        and abs(grid.angles_deg[d.angle_index] - grid.angles_deg[q]) <= tol_deg
    ]


def test_a_far_target_above_the_noise_survives_the_noise_lambda_and_not_the_relative_one():
    """A wall 2 m away at 60 dB SNR and a target at 12 m, 35 dB weaker (25 dB above the noise
    of the LS chart): lambda from the noise keeps the far target, the paper's 0.08 relative to
    the strongest return (22 dB of dynamic range) removes it."""
    grid = RangeAngleGrid(15.0, 121, 41, (-40.0, 40.0))
    model = _model(grid, np.arange(-40.0, 41.0, 8.0))
    near, far = (16, 20, 1.0), (97, 30, 10 ** (-35 / 20))
    sigma2 = 100.0
    z, x = _capture(model, [near, far], sigma2, seed=3)
    lam = noise_lambda(model, sigma2, x)
    found = _detections(model, z, x, sigma2, lam, "absolute")
    resolution_m = 299_792_458.0 / (2 * N_SC * SCS_HZ)  # 1.6 m for this band
    assert _near(found, grid, near[:2], resolution_m, 8.5)
    (far_det,) = _near(found, grid, far[:2], resolution_m, 8.5)  # one detection, in place
    assert far_det.snr_db > 13.0  # above the detection floor, as designed
    assert 55.0 < max(d.snr_db for d in found) < 65.0  # the wall, as simulated
    relative = _detections(model, z, x, sigma2, 0.08, "relative")
    assert _near(relative, grid, near[:2], resolution_m, 8.5)
    assert not _near(relative, grid, far[:2], resolution_m, 8.5)


def test_noise_lambda_leaves_a_noise_only_chart_empty():
    grid = RangeAngleGrid(15.0, 121, 41, (-40.0, 40.0))
    model = _model(grid, np.arange(-40.0, 41.0, 8.0))
    sigma2 = 100.0
    empty = 0
    for seed in range(5):
        z, x = _capture(model, [], sigma2, seed=seed)
        lam = noise_lambda(model, sigma2, x)
        chart = fista_chart(
            z, model, lam=lam, lam_scale="absolute", max_iter=200, working_set=False
        ).chart
        # B = 0 is optimal iff max |2 C^H Z G^H| <= lambda (the noise never crosses it here)
        empty += int(2 * np.max(np.abs(model.back_projection(z))) <= lam)
        assert np.count_nonzero(chart) <= 0.001 * chart.size
    assert empty >= 4
    # lambda scales with the noise amplitude
    assert noise_lambda(model, 4 * sigma2, x) == pytest.approx(2 * lam, rel=1e-12)


def test_full_circle_scan_and_its_circular_sector():
    assert is_full_circle(np.arange(-180.0, 180.0, 10.0))
    assert not is_full_circle(np.arange(-50.0, 51.0, 5.0))
    assert not is_full_circle([0.0])
    assert full_circle_sector_deg(-180.0, 360) == (-180.0, 179.0)
    with pytest.raises(ValueError, match="n_angle"):
        full_circle_sector_deg(-180.0, 1)


def test_a_target_on_the_seam_of_a_full_circle_chart_is_one_detection():
    """Two adjacent cells across the -180/+179 deg seam hold one return: with the angle axis
    circular only the stronger is a local maximum."""
    grid = RangeAngleGrid(10.0, 81, 36, full_circle_sector_deg(-180.0, 36))
    chart = np.zeros(grid.shape)
    chart[40, 0], chart[40, 35] = 1.0, 0.8  # -180 deg and +170 deg: neighbours on the circle
    found = detect_targets(
        chart, grid, d_ant_m=D_ANT_M, min_separation_m=0.1, min_separation_deg=0.1
    )
    assert [(d.range_index, d.angle_index) for d in found] == [(40, 0)]
    # the same chart on a sector that is not circular has two maxima (one at each edge)
    open_grid = RangeAngleGrid(10.0, 81, 36, (-180.0, 170.0 - 1e-6 - 100.0))
    found_open = detect_targets(
        chart, open_grid, d_ant_m=D_ANT_M, min_separation_m=0.1, min_separation_deg=0.1
    )
    assert len(found_open) == 2
