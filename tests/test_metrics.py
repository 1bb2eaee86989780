"""GOSPA and OSPA on cases worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.metrics import (
    gospa,
    gospa_false_estimates,
    ospa,
    ospa_parts,
    position_errors_m,
)


def test_gospa_empty_sets() -> None:
    g = gospa([], [], c_m=1.0, p=2)
    assert g.distance_m == 0.0 and g.n_missed == g.n_false == 0


def test_gospa_all_missed() -> None:
    # three true points, no estimate: each costs c^p / 2
    g = gospa([[0, 0], [5, 0], [9, 9]], [], c_m=1.0, p=2)
    assert g.n_missed == 3 and g.n_false == 0
    assert g.distance_m == pytest.approx(math.sqrt(3 * 1.0 / 2))
    assert g.missed_m == pytest.approx(g.distance_m) and g.localisation_m == 0.0


def test_gospa_one_false_and_one_localised() -> None:
    # truth (0,0); estimates (0.3, 0.4) at 0.5 m and a false one at (10, 0)
    g = gospa([[0, 0]], [[0.3, 0.4], [10, 0]], c_m=1.0, p=2)
    assert g.n_assigned == 1 and g.n_false == 1 and g.n_missed == 0
    assert g.localisation_m == pytest.approx(0.5)
    assert g.distance_m == pytest.approx(math.sqrt(0.25 + 0.5))


def test_gospa_pair_beyond_cutoff_counts_as_missed_and_false() -> None:
    g = gospa([[0, 0]], [[3, 0]], c_m=2.0, p=2)
    assert g.n_assigned == 0 and g.n_missed == 1 and g.n_false == 1
    assert g.distance_m == pytest.approx(math.sqrt(4 / 2 + 4 / 2))


def test_gospa_optimal_assignment_beats_nearest_neighbour() -> None:
    # on a line: truth 0 and 1.8, estimates 1.0 and 2.9. Greedy nearest neighbour takes the
    # closest pair first (1.8 -- 1.0, 0.8 m) and is left with 0 -- 2.9 (2.9 m): 0.64 + 8.41.
    # The optimum pairs 0 -- 1.0 and 1.8 -- 2.9: 1.0 + 1.21 = 2.21.
    truth = np.array([[0.0, 0.0], [1.8, 0.0]])
    est = np.array([[1.0, 0.0], [2.9, 0.0]])
    g = gospa(truth, est, c_m=3.0, p=2)
    assert g.n_assigned == 2
    assert g.distance_m**2 == pytest.approx(1.0 + 1.1**2)
    assert g.distance_m**2 < 0.8**2 + 2.9**2


def test_gospa_false_estimates_are_those_gospa_counts_as_false() -> None:
    # truth 0 and 1.8; estimates 0.9 (0.9 m from either: paired), 2.9 (1.1 m from 1.8 at
    # best: beyond c = 1 m, so false) and 10 (unpaired)
    truth = np.array([[0.0, 0.0], [1.8, 0.0]])
    est = np.array([[0.9, 0.0], [2.9, 0.0], [10.0, 0.0]])
    false = gospa_false_estimates(truth, est, c_m=1.0)
    assert false.tolist() == [False, True, True]
    assert int(false.sum()) == gospa(truth, est, c_m=1.0).n_false
    assert gospa_false_estimates(np.zeros((0, 2)), est).tolist() == [True, True, True]
    assert gospa_false_estimates(truth, np.zeros((0, 2))).size == 0


def test_ospa_splits_into_localisation_and_cardinality() -> None:
    # one pair at 0.5 m, one at 7 m (beyond c = 5: counts as cardinality), one estimate extra
    truth = [[0.0, 0.0], [10.0, 0.0]]
    est = [[0.3, 0.4], [10.0, 7.0], [50.0, 50.0]]
    parts = ospa_parts(truth, est, c_m=5.0, p=2)
    assert parts.n_matched == 1
    assert parts.localisation_m == pytest.approx(math.sqrt(0.25 / 3))
    assert parts.cardinality_m == pytest.approx(math.sqrt(50 / 3))
    assert parts.distance_m == pytest.approx(ospa(truth, est, c_m=5.0, p=2))
    assert parts.distance_m**2 == pytest.approx(parts.localisation_m**2 + parts.cardinality_m**2)


def test_ospa_cases() -> None:
    assert ospa([], [], c_m=5) == 0.0
    assert ospa([[0, 0]], [], c_m=5) == 5.0
    # one point 3 m off, one extra estimate: ((3^2 + 5^2) / 2)^(1/2)
    assert ospa([[0, 0]], [[3, 0], [40, 0]], c_m=5, p=2) == pytest.approx(math.sqrt(17))
    # a perfect match is zero, in any order
    assert ospa([[1, 2], [3, 4]], [[3, 4], [1, 2]]) == pytest.approx(0.0)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="cut-off"):
        gospa([[0, 0]], [[1, 1]], c_m=0)
    with pytest.raises(ValueError, match="order p"):
        ospa([[0, 0]], [[1, 1]], p=0.5)
    with pytest.raises(ValueError, match="non-finite"):
        gospa([[np.nan, 0]], [])
    with pytest.raises(ValueError, match="differ in shape"):
        position_errors_m([[0, 0]], [[0, 0], [1, 1]])


def test_position_errors() -> None:
    e = position_errors_m([[0, 0], [1, 1]], [[3, 4], [1, 1]])
    assert e.tolist() == [5.0, 0.0]
