"""Set-distance metrics that score maps against ground truth: GOSPA and OSPA.

Both compare a set of estimated points with a set of true points when the two sets may
differ in size; the optimal assignment between them is a linear assignment problem, solved
with :func:`scipy.optimize.linear_sum_assignment`.

* GOSPA (Rahmathullah, García-Fernández, Svensson, "Generalized optimal sub-pattern
  assignment metric", FUSION 2017), with alpha = 2, as the monostatic paper scores its maps
  (sec. VI-B): localisation error of assigned pairs plus c^p/2 for every missed or false
  point, so it splits into localisation, missed and false parts.
* OSPA (Schuhmacher, Vo, Vo, "A consistent metric for performance evaluation of multi-object
  filters", IEEE TSP 2008), as the SLAM paper scores its feature maps (sec. V-A): the mean
  per-point error, cut off at c, with c for every cardinality mismatch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment


def _points(name: str, value: ArrayLike) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.size == 0:
        return np.zeros((0, 2))
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"{name} must be an (n, d) array of points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains non-finite coordinates")
    return p


def _check_cp(c: float, p: float) -> None:
    if not (c > 0 and np.isfinite(c)):
        raise ValueError(f"cut-off c must be a positive distance, got {c!r}")
    if not (p >= 1 and np.isfinite(p)):
        raise ValueError(f"order p must be >= 1, got {p!r}")


def _assignment(
    truth: np.ndarray, est: np.ndarray, c: float, p: float
) -> tuple[np.ndarray, np.ndarray]:
    """(estimate index, distance) of each pair of the optimal assignment on min(d, c)^p."""
    if truth.shape[1] != est.shape[1]:
        raise ValueError(
            f"truth and estimates have different dimensions ({truth.shape[1]} vs {est.shape[1]})"
        )
    d = np.linalg.norm(truth[:, None, :] - est[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(np.minimum(d, c) ** p)
    return cols, d[rows, cols]


def _assigned_distances(truth: np.ndarray, est: np.ndarray, c: float, p: float) -> np.ndarray:
    """Distances of the pairs of the optimal assignment on min(d, c)^p."""
    return _assignment(truth, est, c, p)[1]


def gospa_false_estimates(
    truth: ArrayLike, estimates: ArrayLike, *, c_m: float = 1.0, p: float = 2.0
) -> np.ndarray:
    """Which estimates GOSPA counts as false (bool per estimate): those its optimal
    assignment leaves unpaired or pairs at c_m or more, as :func:`gospa` counts them."""
    _check_cp(c_m, p)
    x, y = _points("truth", truth), _points("estimates", estimates)
    false = np.ones(len(y), dtype=bool)
    if len(x) and len(y):
        cols, dist = _assignment(x, y, c_m, p)
        false[cols[dist < c_m]] = False
    return false


@dataclass(frozen=True)
class Gospa:
    """A GOSPA value and its decomposition (alpha = 2).

    ``distance_m`` is the metric; ``localisation_m``, ``missed_m`` and ``false_m`` are the
    three parts, each raised to 1/p so that ``distance_m**p`` is the sum of their p-th powers.
    """

    distance_m: float
    localisation_m: float
    missed_m: float
    false_m: float
    n_assigned: int
    n_missed: int
    n_false: int
    c_m: float
    p: float

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def gospa(truth: ArrayLike, estimates: ArrayLike, *, c_m: float = 1.0, p: float = 2.0) -> Gospa:
    """GOSPA distance with alpha = 2 between true and estimated point sets.

    d = ( min_γ Σ_{(i,j)∈γ} d(x_i, y_j)^p + c^p/2 (|X| + |Y| − 2|γ|) )^{1/p},
    where the assignment γ only pairs points closer than c.
    """
    _check_cp(c_m, p)
    x, y = _points("truth", truth), _points("estimates", estimates)
    if len(x) and len(y):
        dist = _assigned_distances(x, y, c_m, p)
        keep = dist < c_m
        loc = float(np.sum(dist[keep] ** p))
        n_assigned = int(np.count_nonzero(keep))
    else:
        loc, n_assigned = 0.0, 0
    n_missed, n_false = len(x) - n_assigned, len(y) - n_assigned
    missed, false = c_m**p / 2 * n_missed, c_m**p / 2 * n_false
    return Gospa(
        distance_m=(loc + missed + false) ** (1 / p),
        localisation_m=loc ** (1 / p),
        missed_m=missed ** (1 / p),
        false_m=false ** (1 / p),
        n_assigned=n_assigned,
        n_missed=n_missed,
        n_false=n_false,
        c_m=float(c_m),
        p=float(p),
    )


@dataclass(frozen=True)
class OspaParts:
    """An OSPA value and its two parts, ``distance_m**p = localisation_m**p +
    cardinality_m**p``: pairs closer than c (their distances) and the rest (c for every
    point left without a partner or paired at c or more). ``n_matched``: pairs closer than c."""

    distance_m: float
    localisation_m: float
    cardinality_m: float
    n_matched: int


def ospa_parts(
    truth: ArrayLike, estimates: ArrayLike, *, c_m: float = 5.0, p: float = 2.0
) -> OspaParts:
    """:func:`ospa` split into its localisation and cardinality parts."""
    _check_cp(c_m, p)
    x, y = _points("truth", truth), _points("estimates", estimates)
    m, n = len(x), len(y)
    if m == 0 and n == 0:
        return OspaParts(0.0, 0.0, 0.0, 0)
    if m == 0 or n == 0:
        return OspaParts(float(c_m), 0.0, float(c_m), 0)
    dist = _assigned_distances(x, y, c_m, p)
    near = dist < c_m
    loc = float(np.sum(dist[near] ** p))
    card = c_m**p * (abs(n - m) + int(np.count_nonzero(~near)))
    size = max(m, n)
    return OspaParts(
        distance_m=((loc + card) / size) ** (1 / p),
        localisation_m=(loc / size) ** (1 / p),
        cardinality_m=(card / size) ** (1 / p),
        n_matched=int(np.count_nonzero(near)),
    )


def ospa(truth: ArrayLike, estimates: ArrayLike, *, c_m: float = 5.0, p: float = 2.0) -> float:
    """OSPA distance of order p with cut-off c.

    For |X| = m <= |Y| = n: d = ( (1/n) (min_π Σ_i min(d(x_i, y_π(i)), c)^p + c^p (n − m)) )^{1/p};
    0 when both sets are empty and c when exactly one is.
    """
    return ospa_parts(truth, estimates, c_m=c_m, p=p).distance_m


def position_errors_m(truth: ArrayLike, estimates: ArrayLike) -> np.ndarray:
    """Euclidean error per step between a true and an estimated trajectory (same length)."""
    x, y = _points("truth", truth), _points("estimates", estimates)
    if x.shape != y.shape:
        raise ValueError(f"trajectories differ in shape: {x.shape} vs {y.shape}")
    return np.linalg.norm(x - y, axis=1)
