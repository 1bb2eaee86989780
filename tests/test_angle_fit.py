"""Sub-beam angles: the beam-pattern fit of processing.angle_extract on noiseless RSRP matrices.

The matrices are built from the codebook's own patterns (eq. (7) and the array model of
instruments.codebook): a path at global AoD θ and AoA φ gives R(i, j) = P A_i(φ) B_j(θ) in
every measured cell. Three orientations 120 deg apart on both sides (the paper's 24 x 24 R).
"""

from __future__ import annotations

import numpy as np
import pytest

from instruments.codebook import DftCodebook
from processing.angle_extract import angle_extract
from processing.rsrp import RsrpMatrix, group_rsrp_matrices, rsrp_matrix

CODEBOOK = DftCodebook()
ALPHAS_DEG = (0.0, 120.0, 240.0)


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def noiseless_matrix(
    paths: list[tuple[float, ...]],
    pairs: list[tuple[float, float]] | None = None,
    noise_mw: float | None = None,
) -> RsrpMatrix:
    """Grouped R of paths (aod_deg, aoa_deg, power_mw[, elevation_deg]) over the orientation
    pairs (UE, BS); a path with an elevation arrives and departs at it (a floor or ceiling
    bounce), which the fit's azimuth-cut model does not know.

    With ``noise_mw`` (noise power per RE) every cell also gets the error of eq. (5) on
    noise, |mean of 239 products of unit complex Gaussians| x noise, and carries the noise.
    """
    pairs = pairs or [(u, b) for u in ALPHAS_DEG for b in ALPHAS_DEG]
    rng = np.random.default_rng(12)
    mats = []
    for ue_deg, bs_deg in pairs:
        pair = np.full((8, 8), 1e-20)
        for aod, aoa, p, *el in paths:
            elevation = None if not el else np.array([el[0]])
            gb = [CODEBOOK.pattern(i, np.array([aod - bs_deg]), elevation) for i in range(8)]
            gu = [CODEBOOK.pattern(j, np.array([aoa - ue_deg]), elevation) for j in range(8)]
            pair += p * np.outer(np.abs(np.ravel(gb)) ** 2, np.abs(np.ravel(gu)) ** 2)
        noise = None
        if noise_mw is not None:
            z = rng.standard_normal((8, 8, 2)) @ np.array([1.0, 1j]) / np.sqrt(2 * 239)
            pair = pair + noise_mw * np.abs(z)
            noise = np.full((8, 8), 10 * np.log10(noise_mw))
        mats.append(
            rsrp_matrix(
                10 * np.log10(pair),
                ue_orientation_deg=ue_deg,
                bs_orientation_deg=bs_deg,
                noise_dbm_per_re=noise,
            )
        )
    return group_rsrp_matrices(mats)


@pytest.mark.parametrize(
    ("aod_deg", "aoa_deg"),
    [(96.1, -71.3), (-155.0, 35.0), (-40.0, 60.0), (30.0, 150.0)],
)
def test_a_path_between_two_beams_gets_its_angle_within_one_degree(
    aod_deg: float, aoa_deg: float
) -> None:
    # between the dictionary angles, so Algorithm 1 as written is several degrees off;
    # (30, 150) sits at the twin lobe of beam 4 (psi = 180 deg) of the orientation-0 arrays
    m = noiseless_matrix([(aod_deg, aoa_deg, 1e-8)])
    (fit,) = angle_extract(m)  # one path, reported once: no side lobes, no twin, no duplicate
    assert abs(_wrap(fit.aod_deg - aod_deg)) < 1.0
    assert abs(_wrap(fit.aoa_deg - aoa_deg)) < 1.0
    assert 0.0 < fit.aod_std_deg < 0.1 and 0.0 < fit.aoa_std_deg < 0.1  # a perfect fit
    dictionary = angle_extract(m, angle_method="dictionary")[0]
    worst = max(abs(_wrap(dictionary.aod_deg - aod_deg)), abs(_wrap(dictionary.aoa_deg - aoa_deg)))
    assert worst > 1.5


def test_two_paths_in_neighbouring_beams_are_both_resolved() -> None:
    truth = [(100.0, -80.0, 1e-8), (-20.0, 25.0, 2e-9)]
    found = angle_extract(noiseless_matrix(truth))
    assert len(found) == 2
    for (aod, aoa, _), fit in zip(truth, found, strict=True):
        assert abs(_wrap(fit.aod_deg - aod)) < 1.0
        assert abs(_wrap(fit.aoa_deg - aoa)) < 1.0


def test_a_badly_explained_support_gets_a_wide_variance() -> None:
    # two paths of equal power 8 deg apart in both angles: one support, a poor one-path fit
    blend = angle_extract(noiseless_matrix([(95.0, -75.0, 1e-8), (103.0, -67.0, 1e-8)]))
    clean = angle_extract(noiseless_matrix([(95.0, -75.0, 1e-8)]))
    assert max(blend[0].aod_std_deg, blend[0].aoa_std_deg) > 10 * clean[0].aod_std_deg


def test_angle_method_is_checked() -> None:
    with pytest.raises(ValueError, match="angle_method"):
        angle_extract(noiseless_matrix([(96.1, -71.3, 1e-8)]), angle_method="peak")


def test_a_path_behind_the_arrays_is_not_reported_at_its_mirror_image() -> None:
    # AoD -100 deg is behind the BS array in both measured orientations (0 and 10 deg); its
    # mirror image about the first array's axis (+100 deg) is broadside to the second one,
    # which would then have received about 20 dB more than it did
    m = noiseless_matrix([(-100.0, 90.0, 1e-8)], pairs=[(0.0, 0.0), (0.0, 10.0)])
    fit = angle_extract(m)[0]
    assert abs(_wrap(fit.aod_deg + 100.0)) < 1.0
    assert abs(_wrap(fit.aoa_deg - 90.0)) < 1.0
    # one orientation pair alone cannot tell front from back: the front is kept
    (front,) = angle_extract(noiseless_matrix([(100.0, 90.0, 1e-8)], pairs=[(0.0, 0.0)]))
    assert abs(_wrap(front.aod_deg - 100.0)) < 1.0


def test_paths_within_one_dictionary_cell_are_reported_once() -> None:
    # two equal paths 12 deg apart in both angles: closer than one cell of the codebook in
    # both, so one report between them, not two (which the SLAM would take for two features)
    found = angle_extract(noiseless_matrix([(40.0, 60.0, 1e-8), (52.0, 72.0, 1e-8)]))
    near = [
        p for p in found if abs(_wrap(p.aod_deg - 46.0)) < 18 and abs(_wrap(p.aoa_deg - 66.0)) < 18
    ]
    assert len(near) == 1
    assert 40.0 <= near[0].aod_deg <= 52.0 and 60.0 <= near[0].aoa_deg <= 72.0


def test_the_noise_stop_extracts_a_weak_path_above_the_noise() -> None:
    # a wall 16 dB under the LOS (2.5 % of the energy) but 24 dB above the noise per RE:
    # the paper's relative ε_re (95 % explained) stops before it, the noise stop finds it
    truth = [(100.0, -80.0, 1e-8), (-30.0, 40.0, 1e-8 * 10**-1.6)]
    m = noiseless_matrix(truth, noise_mw=1e-12)
    by_noise = angle_extract(m)
    by_energy = angle_extract(m, stop="energy")
    assert len(by_energy) == 1
    assert len(by_noise) == 2
    for (aod, aoa, _), fit in zip(truth, by_noise, strict=True):
        assert abs(_wrap(fit.aod_deg - aod)) < 1.0
        assert abs(_wrap(fit.aoa_deg - aoa)) < 1.0


def test_a_support_box_does_not_wipe_the_next_orientation_block() -> None:
    # a wall 12 dB under the LOS, above the noise; the LOS's copies in the other orientation
    # blocks are cancelled by its fitted footprint. Grown across a block edge (eqs. (9)-(12)
    # on the grouped R), a cancelled copy's box zeroed the wall's peak in the next block and
    # its leftovers came out as two ghost paths; kept in its block, the two paths and only
    # they are reported
    truth = [(-47.0, -149.5, 1e-8), (-110.0, -103.0, 1e-8 * 10**-1.2)]
    found = angle_extract(noiseless_matrix(truth, noise_mw=1e-13))
    assert len(found) == 2
    for (aod, aoa, _), fit in zip(truth, found, strict=True):
        assert abs(_wrap(fit.aod_deg - aod)) < 1.0
        assert abs(_wrap(fit.aoa_deg - aoa)) < 1.0


def test_a_path_with_its_floor_and_ceiling_bounces_is_fitted_where_it_is_seen_best() -> None:
    # a path with its floor (-6 dB, 25 deg down) and ceiling (-9 dB, 20 deg up) bounces: the
    # same azimuths, other cone angles for the linear arrays, which the azimuth-cut model
    # cannot follow, worst near endfire. Refitted on the main lobes of every orientation
    # that sees it (not only the support box where it peaked), its angles stay within about
    # a degree; fitted on the box alone the median error over these draws was 1.06 deg, the
    # 90th percentile 1.66 deg
    rng = np.random.default_rng(5)
    errors = []
    for _ in range(30):
        aod, aoa = rng.uniform(-180.0, 180.0, 2)
        truth = [(aod, aoa, 1e-8, 0.0), (aod, aoa, 1e-8 * 10**-0.6, -25.0)]
        truth.append((aod, aoa, 1e-8 * 10**-0.9, 20.0))
        (first, *_) = angle_extract(noiseless_matrix(truth, noise_mw=1e-13))
        errors.append(max(abs(_wrap(first.aod_deg - aod)), abs(_wrap(first.aoa_deg - aoa))))
    assert np.median(errors) < 0.85
    assert np.percentile(errors, 90) < 1.5


def test_the_noise_stop_extracts_nothing_from_noise_alone() -> None:
    m = noiseless_matrix([], noise_mw=1e-12)
    assert angle_extract(m) == []
    assert len(angle_extract(m, stop="energy")) >= 1  # ε_re keeps explaining the noise
    with pytest.raises(ValueError, match="stop"):
        angle_extract(m, stop="snr")


def test_a_weaker_path_inside_a_stronger_ones_support_box_is_found() -> None:
    # a wall 10 dB under the LOS, 20-45 deg away in both angles: inside the LOS's support box
    # of the same orientation block. Zeroing that box (eq. (11)) wiped the wall in 6 of these
    # 20 draws, and what the box left of the LOS's skirt came out as 14 ghost reports;
    # subtracting the LOS's fitted footprint leaves the wall, and only the two are reported
    rng = np.random.default_rng(1)
    for _ in range(20):
        aod, aoa = rng.uniform(-180.0, 180.0, 2)
        d_aod, d_aoa = rng.uniform(20.0, 45.0, 2) * rng.choice([-1.0, 1.0], 2)
        truth = [(aod, aoa, 1e-8), (aod + d_aod, aoa + d_aoa, 1e-9)]
        found = angle_extract(noiseless_matrix(truth, noise_mw=1e-13))
        assert len(found) == 2
        for t_aod, t_aoa, _ in truth:
            assert any(
                abs(_wrap(p.aod_deg - t_aod)) < 1.5 and abs(_wrap(p.aoa_deg - t_aoa)) < 1.5
                for p in found
            )
