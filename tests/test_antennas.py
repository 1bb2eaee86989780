"""Horn patterns, pattern CSV loading, and the SLAM paper's DFT phased-array codebook."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from instruments.antennas import (
    Antenna,
    AntennaPatternError,
    HornAntenna,
    combined_pattern,
    horn_pair_field,
    wrap_angle_deg,
)
from instruments.codebook import (
    DftCodebook,
    element_pattern,
    element_peak_gain_dbi,
    local_to_array_deg,
    ula_array_factor,
)

# angle-based-slam-5g-mmwave, eq. (7): the sorted angle dictionary, degrees.
EQ7_DICTIONARY_DEG = np.array([50.4, 64.8, 77.7, 90.0, 102.3, 115.2, 129.6, 148.3])
# eq. (8): the RSRP matrix columns, left to right, are beams 5, 6, 7, 0, 1, 2, 3, 4.
EQ8_COLUMN_BEAMS = np.array([5, 6, 7, 0, 1, 2, 3, 4])

FINE_GRID_DEG = np.linspace(0.0, 180.0, 180001)  # 0.001 deg steps over the front half-plane


def _parabolic_db(theta_deg: np.ndarray, g0_dbi: float, bw_deg: float, floor_db: float):
    """Independent reference: G0 - 12 (theta/bw)^2 floored at G0 + floor."""
    return np.maximum(g0_dbi - 12.0 * (theta_deg / bw_deg) ** 2, g0_dbi + floor_db)


def _write_csv(path: Path, angles_deg, gains_db, header: str = "angle_deg,gain_db") -> Path:
    lines = [header] + [f"{a:.6f},{g:.9f}" for a, g in zip(angles_deg, gains_db, strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# Horn


def test_horn_boresight_gain_and_3db_points():
    horn = HornAntenna()  # PE9851A-20: 20 dBi, 17 deg
    assert horn.gain_dbi(0.0) == pytest.approx(20.0, abs=1e-12)
    assert horn.gain_dbi([-8.5, 8.5]) == pytest.approx([17.0, 17.0], abs=0.01)
    # A different horn: -3 dB at half its own beamwidth.
    narrow = HornAntenna(gain_dbi=25.0, beamwidth_3db_deg=10.0, sidelobe_floor_db=-40.0)
    assert narrow.gain_dbi([-5.0, 5.0]) == pytest.approx([22.0, 22.0], abs=0.01)
    assert horn.beamwidth_3db_deg == 17.0


def test_horn_floor_symmetry_and_wrapping():
    horn = HornAntenna()
    theta = np.linspace(-180.0, 180.0, 3601)
    gain = horn.gain_dbi(theta)
    assert gain.min() == pytest.approx(-10.0, abs=1e-12)  # 20 dBi + (-30 dB)
    assert np.all(gain >= -10.0 - 1e-12)
    assert gain[np.abs(theta) > 90].max() == pytest.approx(-10.0, abs=1e-12)
    np.testing.assert_allclose(gain, horn.gain_dbi(-theta), atol=1e-12)
    # The pattern is periodic: 370 deg is 10 deg, -190 deg is 170 deg.
    np.testing.assert_allclose(horn.gain_dbi([370.0, -190.0]), horn.gain_dbi([10.0, 170.0]))
    assert wrap_angle_deg([180.0, -180.0, 540.0])[0] == 180.0
    np.testing.assert_array_equal(wrap_angle_deg([-180.0, 540.0, 190.0]), [180.0, 180.0, -170.0])


def test_horn_field_is_real_nonnegative_amplitude():
    horn = HornAntenna()
    theta = np.linspace(-180.0, 180.0, 720).reshape(3, -1)
    f = horn.field(theta)
    assert f.shape == theta.shape
    assert np.isrealobj(f) and np.all(f >= 0.0)
    np.testing.assert_allclose(np.abs(f) ** 2, 10 ** (horn.gain_dbi(theta) / 10), rtol=1e-12)
    assert isinstance(horn, Antenna)


def test_horn_rejects_bad_parameters():
    with pytest.raises(ValueError, match="beamwidth_3db_deg"):
        HornAntenna(beamwidth_3db_deg=0.0)
    with pytest.raises(ValueError, match="sidelobe_floor_db"):
        HornAntenna(sidelobe_floor_db=5.0)
    with pytest.raises(TypeError, match="gain_dbi"):
        HornAntenna(gain_dbi="20")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        HornAntenna().gain_dbi([0.0, np.nan])
    with pytest.raises(TypeError, match="theta_deg"):
        HornAntenna().gain_dbi(["ten"])


def test_combined_pattern_is_product_of_fields():
    tx = HornAntenna()
    rx = HornAntenna(gain_dbi=18.0, beamwidth_3db_deg=20.0)
    g = combined_pattern(tx, rx, [0.0, 8.5])
    # Two-way power gain in dB is the sum of the one-way gains (eq. (7) of the mobile paper).
    two_way_db = 20 * np.log10(np.abs(g))
    assert two_way_db[0] == pytest.approx(38.0, abs=1e-9)
    assert two_way_db[1] == pytest.approx(17.0 + 18.0 - 12.0 * (8.5 / 20.0) ** 2, abs=1e-9)
    sep = combined_pattern(tx, rx, [8.5], theta_rx_deg=[0.0])
    assert 20 * np.log10(np.abs(sep[0])) == pytest.approx(17.0 + 18.0, abs=0.01)


@pytest.mark.parametrize(
    ("beamwidth_deg", "floor_db", "elevation_bw_deg"), [(17.0, -30.0, None), (40.0, -20.0, 25.0)]
)
def test_floor_sector_is_where_the_gain_leaves_its_floor(beamwidth_deg, floor_db, elevation_bw_deg):
    horn = HornAntenna(20.0, beamwidth_deg, floor_db, elevation_bw_deg)
    half_az, half_el, floor_dbi = horn.floor_sector()
    assert floor_dbi == 20.0 + floor_db
    theta, el = np.meshgrid(np.linspace(-180.0, 180.0, 721), np.linspace(-90.0, 90.0, 361))
    g = horn.gain_dbi(theta, el)
    radius = (theta / half_az) ** 2 + (el / half_el) ** 2
    assert np.all(g[radius > 1.0 + 1e-9] == floor_dbi)  # outside the ellipse: the floor, exactly
    np.testing.assert_allclose(g[radius >= 1.0], floor_dbi, rtol=0, atol=1e-9)  # its rim
    assert np.all(g[radius < 1.0 - 1e-9] > floor_dbi)  # inside: above it
    assert horn.gain_dbi(half_az) == pytest.approx(floor_dbi, abs=1e-9)  # it meets the floor
    assert horn.gain_dbi(0.0, half_el) == pytest.approx(floor_dbi, abs=1e-9)


def test_floor_sector_is_none_for_a_table_and_a_lobe_wider_than_the_circle(tmp_path):
    angles = np.arange(-180.0, 180.0, 1.0)
    path = _write_csv(tmp_path / "horn.csv", angles, _parabolic_db(angles, 18.0, 22.0, -25.0))
    assert HornAntenna.from_csv(path).floor_sector() is None
    assert HornAntenna(10.0, 120.0, -40.0).floor_sector() is None  # 120 sqrt(40/12) > 180 deg


def test_horn_pair_field_is_the_product_of_the_two_fields():
    tx, rx = HornAntenna(), HornAntenna(15.0, 30.0, -25.0, 45.0)
    rng = np.random.default_rng(3)
    theta_tx, theta_rx = rng.uniform(-180.0, 180.0, (2, 500))
    el_tx, el_rx = rng.uniform(-60.0, 60.0, (2, 500))
    np.testing.assert_allclose(
        horn_pair_field(tx, theta_tx, rx, theta_rx, el_tx, el_rx),
        tx.field(theta_tx, el_tx) * rx.field(theta_rx, el_rx),
        rtol=1e-13,
    )
    np.testing.assert_allclose(
        horn_pair_field(tx, theta_tx, rx, theta_rx),
        tx.field(theta_tx) * rx.field(theta_rx),
        rtol=1e-13,
    )


# --------------------------------------------------------------------------------------------
# Measured pattern CSV


def test_csv_round_trip_absolute(tmp_path):
    angles = np.arange(-180.0, 180.0, 0.5)
    gains = _parabolic_db(angles, 18.0, 22.0, -25.0)
    horn = HornAntenna.from_csv(_write_csv(tmp_path / "horn.csv", angles, gains))
    assert horn.gain_dbi(0.0) == pytest.approx(18.0, abs=1e-9)
    assert horn.beamwidth_3db_deg == pytest.approx(22.0, abs=0.02)
    assert horn.sidelobe_floor_db == pytest.approx(-25.0, abs=1e-9)
    # Between samples the linear-in-dB interpolant stays within the parabola's curvature bound.
    mid = np.arange(-30.0, 30.0, 0.5) + 0.25
    np.testing.assert_allclose(horn.gain_dbi(mid), _parabolic_db(mid, 18.0, 22.0, -25.0), atol=2e-3)
    assert horn.source == str(tmp_path / "horn.csv")


def test_csv_relative_pattern_across_the_wrap(tmp_path):
    # A relative (peak 0 dB) pattern, sampled 0..359 deg, whose main lobe is centred at 175 deg
    # so it straddles +/-180: the loader must wrap angles to find the lobe and its width.
    angles = np.arange(0.0, 360.0, 1.0)
    offset = wrap_angle_deg(angles - 175.0)
    rel_db = _parabolic_db(offset, 0.0, 17.0, -30.0)
    path = _write_csv(tmp_path / "rotated.csv", angles, rel_db)
    horn = HornAntenna.from_csv(path, gain_dbi=20.0)
    assert horn.gain_dbi(175.0) == pytest.approx(20.0, abs=1e-9)
    assert horn.gain_dbi(-178.0) == pytest.approx(20.0 - 12.0 * (7.0 / 17.0) ** 2, abs=0.02)
    # Chords of the concave dB parabola sit below it by at most h^2 g''/8 = 0.0104 dB
    # (h = 1 deg); at a slope of 0.706 dB/deg that narrows each side by <= 0.015 deg.
    assert horn.beamwidth_3db_deg == pytest.approx(17.0, abs=0.03)
    assert horn.beamwidth_3db_deg < 17.0


def test_csv_partial_span_with_comments(tmp_path):
    angles = np.arange(-60.0, 60.5, 1.0)
    gains = _parabolic_db(angles, 20.0, 17.0, -30.0)
    path = tmp_path / "partial.csv"
    _write_csv(path, angles, gains)
    path.write_text("# PE9851A-20, 28 GHz, H-plane\n\n" + path.read_text(encoding="utf-8"))
    horn = HornAntenna.from_csv(path)
    assert horn.beamwidth_3db_deg == pytest.approx(17.0, abs=0.05)
    assert horn.gain_dbi(8.5) == pytest.approx(17.0, abs=0.02)


@pytest.mark.parametrize(
    ("body", "message", "line"),
    [
        ("angle,gain_db\n0,1\n1,2\n2,3\n", "missing column(s) angle_deg", 1),
        ("angle_deg,gain_db\n0,1\n1,abc\n2,3\n", "gain_db is not a number", 3),
        ("angle_deg,gain_db\n0,1\n2,2\n1,3\n", "unsorted angle_deg 1", 4),
        ("angle_deg,gain_db\n0,1\n1,2\n1,3\n", "duplicate angle_deg 1", 4),
        ("angle_deg,gain_db\n0,1\n1,inf\n2,3\n", "gain_db is not finite", 3),
        ("angle_deg,gain_db\n0,1\n1\n2,3\n", "expected 2 fields", 3),
        ("angle_deg,gain_db\n0,1\n1,2\n", "at least 3 pattern rows", None),
        ("", "empty file", None),
    ],
)
def test_bad_csv_errors_name_file_and_line(tmp_path, body, message, line):
    path = tmp_path / "bad_pattern.csv"
    path.write_text(body, encoding="utf-8")
    with pytest.raises(AntennaPatternError) as err:
        HornAntenna.from_csv(path)
    text = str(err.value)
    assert str(path) in text
    assert message in text
    assert err.value.line == line
    if line is not None:
        assert f"line {line}" in text


def test_csv_missing_file_and_wrong_relative_peak(tmp_path):
    with pytest.raises(AntennaPatternError, match="not found") as err:
        HornAntenna.from_csv(tmp_path / "nope.csv")
    assert "nope.csv" in str(err.value)
    angles = np.arange(-90.0, 91.0, 1.0)
    path = _write_csv(tmp_path / "abs.csv", angles, _parabolic_db(angles, 20.0, 17.0, -30.0))
    with pytest.raises(AntennaPatternError, match="relative to the peak"):
        HornAntenna.from_csv(path, gain_dbi=20.0)  # the column is absolute, not relative
    flat = _write_csv(tmp_path / "flat.csv", [0.0, 10.0, 20.0], [5.0, 4.0, 5.0])
    with pytest.raises(AntennaPatternError, match="never falls 3 dB"):
        HornAntenna.from_csv(flat)


# --------------------------------------------------------------------------------------------
# ULA array factor and element


@pytest.mark.parametrize("spacing_wl", [0.5, 0.588])
def test_uniform_ula_matches_closed_form(spacing_wl):
    n = 8
    theta = np.linspace(0.3, 179.7, 2001)
    x = 2 * np.pi * spacing_wl * np.cos(np.deg2rad(theta))
    # sum_n e^{j n x} = e^{j (N-1) x / 2} sin(N x / 2) / sin(x / 2): magnitude and phase.
    closed = np.exp(1j * (n - 1) * x / 2) * np.sin(n * x / 2) / np.sin(x / 2)
    af = ula_array_factor(np.ones(n), spacing_wl, theta)
    np.testing.assert_allclose(af, closed, atol=1e-9)
    assert ula_array_factor(np.ones(n), spacing_wl, 90.0) == pytest.approx(n)


def test_ula_array_factor_rejects_bad_input():
    with pytest.raises(ValueError, match="spacing_wl"):
        ula_array_factor(np.ones(4), 0.0, 90.0)
    with pytest.raises(ValueError, match="1-D"):
        ula_array_factor(np.ones((2, 2)), 0.5, 90.0)
    with pytest.raises(TypeError, match="weights"):
        ula_array_factor(np.array(["a", "b"]), 0.5, 90.0)


def test_element_pattern_normalised_over_the_sphere():
    # Rotationally symmetric about broadside: 2 pi * integral G(alpha) sin(alpha) = 4 pi.
    for q, floor_db in [(1.0, -20.0), (2.0, -15.0), (1.5, -30.0)]:
        alpha = np.linspace(0.0, 180.0, 400001)
        gain = element_pattern(90.0 + alpha, exponent_q=q, backlobe_floor_db=floor_db) ** 2
        integrand = gain * np.sin(np.deg2rad(alpha))
        total = (
            2 * np.pi * np.sum((integrand[1:] + integrand[:-1]) / 2 * np.diff(np.deg2rad(alpha)))
        )
        assert total == pytest.approx(4 * np.pi, rel=1e-4)
    # The cosine element (q = 1) is 3 dB down 60 deg off broadside and 20 dB down behind.
    g = 20 * np.log10(element_pattern([90.0, 30.0, 150.0, -90.0]))
    peak = element_peak_gain_dbi()
    assert g[0] == pytest.approx(peak, abs=1e-9)
    assert g[1:3] - peak == pytest.approx([-3.0103, -3.0103], abs=0.01)
    assert g[3] - peak == pytest.approx(-20.0, abs=1e-9)


# --------------------------------------------------------------------------------------------
# DFT codebook


def test_dictionary_reproduces_eq7_and_eq8_order():
    cb = DftCodebook()
    np.testing.assert_allclose(cb.dictionary_deg(), EQ7_DICTIONARY_DEG, atol=0.2)
    np.testing.assert_array_equal(cb.dictionary_beam_order(), EQ8_COLUMN_BEAMS)
    # Beam-index order: beam b sits at column position of b in eq. (8).
    np.testing.assert_allclose(cb.directions_deg()[EQ8_COLUMN_BEAMS], EQ7_DICTIONARY_DEG, atol=0.2)
    # "Grid error 6 to 9 deg" (sec. I): half the smallest and largest adjacent spacing.
    half_gaps = np.diff(cb.dictionary_deg()) / 2
    assert half_gaps.min() == pytest.approx(6.0, abs=0.35)
    assert half_gaps.max() == pytest.approx(9.0, abs=0.35)


def test_phase_codes_are_6_bit_integers_and_weights_normalised():
    cb = DftCodebook()
    np.testing.assert_array_equal(cb.enabled_mask(), [True] * 4 + [False] * 4)
    assert cb.phase_step_deg == 5.625
    for b in range(cb.n_beams):
        codes = cb.phase_codes(b)
        assert np.issubdtype(codes.dtype, np.integer)
        assert codes.shape == (8,)
        assert np.all((codes >= 0) & (codes < 64))
        assert np.all(codes[4:] == 0)
        w = cb.weights(b)
        assert np.sum(np.abs(w) ** 2) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_array_equal(w[4:], 0)
        # Phases sit exactly on the 5.625 deg grid and step by psi_b = 8 b * 5.625 deg.
        steps = np.angle(w[1:4] / w[:3], deg=True)
        expected = wrap_angle_deg(8 * b * 5.625)
        np.testing.assert_allclose(np.exp(1j * np.deg2rad(steps - expected)), 1.0, atol=1e-12)
    w0 = cb.weights(0)
    np.testing.assert_allclose(w0[:4], 0.5 + 0j, atol=1e-15)  # beam 0: all in phase
    np.testing.assert_array_equal(cb.phase_codes(3)[:4], [0, 24, 48, 8])  # 3 * 8 * n mod 64


def test_each_beam_array_factor_peaks_at_its_dictionary_angle():
    cb = DftCodebook()
    for b in range(cb.n_beams):
        af_db = 20 * np.log10(np.abs(cb.array_factor(b, FINE_GRID_DEG)))
        peak_deg = FINE_GRID_DEG[np.argmax(af_db)]
        assert af_db.max() == pytest.approx(10 * np.log10(4), abs=1e-6)  # coherent gain of 4
        if b == 4:
            # psi = 180 deg: twin lobes of equal height at 31.75 and 148.25 deg.
            twin = 20 * np.log10(np.abs(cb.array_factor(4, [31.7513, 148.2487])))
            assert twin[0] == pytest.approx(twin[1], abs=0.01)
            assert twin.min() == pytest.approx(af_db.max(), abs=0.01)
            assert cb.directions_deg()[4] == pytest.approx(148.3, abs=0.2)
        else:
            assert peak_deg == pytest.approx(cb.directions_deg()[b], abs=0.2)


def test_full_pattern_peaks_pulled_towards_broadside_by_the_element():
    cb = DftCodebook()
    peaks = cb.main_lobe_peaks_deg()
    for b in range(cb.n_beams):
        dictionary = cb.directions_deg()[b]
        if b == 4:  # the 148.25 deg lobe of the twin (its mirror at 31.75 is equal)
            lo, hi = 100.0, 180.0
        else:
            lo, hi = min(dictionary, 90.0) - 1.0, max(dictionary, 90.0) + 1.0
        window = FINE_GRID_DEG[(FINE_GRID_DEG >= lo) & (FINE_GRID_DEG <= hi)]
        found = window[np.argmax(cb.gain_dbi(b, window))]
        assert peaks[b] == pytest.approx(found, abs=0.02)
        # Between the array-factor direction and broadside (the element pattern peaks at 90).
        assert min(dictionary, 90.0) - 1e-9 <= peaks[b] <= max(dictionary, 90.0) + 1e-9
    assert peaks[0] == pytest.approx(90.0, abs=0.01)
    # Broadside gain: element peak plus the coherent gain of 4 unit-power elements.
    assert cb.gain_dbi(0, 90.0) == pytest.approx(
        element_peak_gain_dbi() + 10 * np.log10(4), abs=0.01
    )


def test_beam_direction_sign_from_path_length_differences():
    """Beam 6 (64.8 deg) must add up coherently where the element geometry says it does.

    Work in the local frame: boresight along +x, the array axis at local -90 deg, so element
    n sits at (0, -n d). A far point at local angle phi and distance R is reached from
    element n over an exact Euclidean path r_n; with exp(+j w t) propagation each element
    contributes c_n exp(-j 2 pi r_n / lambda).
    """
    cb = DftCodebook()
    beam = cb.beam(6)
    d = cb.spacing_wl
    positions = np.stack([np.zeros(8), -np.arange(8) * d], axis=1)  # wavelengths
    phi = np.linspace(-89.0, 89.0, 1781)
    far = 1e5 * np.stack([np.cos(np.deg2rad(phi)), np.sin(np.deg2rad(phi))], axis=1)
    r = np.linalg.norm(far[:, None, :] - positions[None, :, :], axis=2)
    # Phase referred to the centroid of the enabled elements 0..3, the beam's phase centre.
    r_centre = np.linalg.norm(far - np.array([0.0, -1.5 * d]), axis=1)
    field = np.exp(-1j * 2 * np.pi * (r - r_centre[:, None])) @ cb.weights(6)
    # The geometric sum peaks on the right-hand side (phi < 0), at 64.8 - 90 = -25.2 deg.
    geometric_peak = phi[np.argmax(np.abs(field))]
    assert geometric_peak == pytest.approx(64.8 - 90.0, abs=0.2)
    assert beam.direction_deg == pytest.approx(geometric_peak, abs=0.2)
    # And the codebook's pattern is that sum times the element pattern.
    expected = field * element_pattern(local_to_array_deg(phi))
    np.testing.assert_allclose(beam.field(phi), expected, rtol=1e-3, atol=1e-3)
    # The mirror direction (+25.2 deg) is far down: the wrong sign would put the peak there.
    assert beam.gain_dbi(25.2) < beam.gain_dbi(-25.2) - 10.0


def test_mirror_beams_and_front_back():
    cb = DftCodebook()
    theta = np.linspace(1.0, 179.0, 357)
    for b in range(1, cb.n_beams):
        mirror = (cb.n_beams - b) % cb.n_beams  # psi_{8-b} = -psi_b
        np.testing.assert_allclose(
            np.abs(cb.pattern(b, theta)) ** 2,
            np.abs(cb.pattern(mirror, 180.0 - theta)) ** 2,
            rtol=1e-9,
            atol=1e-12,
        )
    beam0 = cb.beam(0)
    # The array factor alone is the same in front and behind; the element sets 20 dB F/B.
    assert beam0.gain_dbi(0.0) - beam0.gain_dbi(180.0) == pytest.approx(20.0, abs=0.01)
    assert isinstance(beam0, Antenna)
    two_way = combined_pattern(beam0, beam0, [0.0])
    assert 10 * np.log10(np.abs(two_way[0])) == pytest.approx(beam0.gain_dbi(0.0), abs=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"active": 9}, ValueError, "active must be 1..8"),
        ({"active": 0}, ValueError, "active must be 1..8"),
        ({"n_beams": 9}, ValueError, "n_beams \\* index_step"),
        ({"index_step": 16}, ValueError, "exceeds the 64 phase codes"),
        ({"spacing_wl": 0.0}, ValueError, "spacing_wl must be a positive"),
        ({"spacing_wl": 0.3}, ValueError, "no main lobe in visible space"),
        ({"phase_bits": 0}, ValueError, "phase_bits"),
        ({"n_elements": 4.0}, TypeError, "n_elements must be an integer"),
        ({"element_exponent_q": -1.0}, ValueError, "exponent_q"),
    ],
)
def test_codebook_rejects_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        DftCodebook(**kwargs)


def test_beam_index_validation():
    cb = DftCodebook()
    for method in (cb.weights, cb.phase_codes, cb.beam):
        with pytest.raises(ValueError, match=r"beam index 8 is out of range; expected 0\.\.7"):
            method(8)
        with pytest.raises(ValueError, match="beam index -1"):
            method(-1)
    with pytest.raises(TypeError, match="beam index must be an integer"):
        cb.pattern(1.0, 90.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="beam index must be an integer"):
        cb.weights(True)
