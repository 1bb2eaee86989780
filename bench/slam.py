"""Benchmark of one angle-only BP-SLAM step (prints; never asserts).

Times :meth:`processing.slam.AngleSlam.step` against the particle count (1e3 .. 1e5), the
number of legacy features K and the number of measurements M, and reports the peak memory
that one step allocates (tracemalloc, numpy buffers included). The target of the SLAM
paper's setting is < 0.15 s per step at 1e5 particles, 4 features (PA + 3 VAs), 5
measurements.

Each case builds a filter in the empty hall (PA at (5.667, 6.290) m), gives it K − 1 VAs
with broad particle clouds around mirror images of the PA, and times steps on M
measurements (the K − 1 specular paths and LOS, padded with false alarms), restoring the
filter's state before every timed step so that K stays fixed. The last row repeats the
paper setting with a per-measurement angle standard deviation (the beam-pattern fit of
``processing.angle_extract``), which the default Angle-Extract hands to the SLAM.

Run: ``python bench/slam.py``
"""

from __future__ import annotations

import copy
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processing.slam import (
    AngleSlam,
    FeatureMap,
    SlamParams,
    pa_path_angles_deg,
    va_path_angles_deg,
)

PA = np.array([5.667, 6.290])
UE = np.array([3.267, 3.090])


def virtual_anchors(n: int) -> np.ndarray:
    """n VAs: mirror images of the PA in walls around it at 1.4 .. 6 m."""
    angles = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False) + 0.3
    dist = np.linspace(1.4, 6.0, max(n, 1))[:n]
    return PA + 2.0 * dist[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def build(n_particles: int, n_features: int, n_measurements: int, rng: np.random.Generator):
    vas = virtual_anchors(n_features - 1)
    clouds = [PA + 0.05 * rng.standard_normal((n_particles, 2))]
    clouds += [va + 0.5 * rng.standard_normal((n_particles, 2)) for va in vas]
    fmap = FeatureMap(
        particles_xy_m=np.stack(clouds),
        existence=np.full(n_features, 0.99),
        is_pa=np.arange(n_features) == 0,
        ids=np.arange(n_features),
        undetected_mean=1e-3,
        next_id=n_features,
    )
    slam = AngleSlam(SlamParams(n_particles=n_particles, seed=1), PA, UE, prior_map=fmap)
    slam.step(np.zeros((0, 2)))  # first step: no prediction; later steps predict
    rows = [pa_path_angles_deg(UE, PA)] + [va_path_angles_deg(UE, va, PA) for va in vas]
    z = np.array(rows[:n_measurements])
    if len(z) < n_measurements:
        z = np.vstack([z, rng.uniform(-180, 180, (n_measurements - len(z), 2))])
    return slam, z + 2.0 * rng.standard_normal(z.shape)


def time_step(
    n_particles: int, n_features: int, n_measurements: int, repeats: int = 3, fit: bool = False
):
    rng = np.random.default_rng(0)
    slam, z = build(n_particles, n_features, n_measurements, rng)
    # fit: per-measurement angle std of the beam-pattern fit (processing.angle_extract)
    std = rng.uniform(0.3, 3.0, z.shape) if fit else None
    state = copy.deepcopy(slam.__dict__)
    best = np.inf
    for _ in range(repeats):
        slam.__dict__.update(copy.deepcopy(state))
        t0 = time.perf_counter()
        slam.step(z, angle_std_deg=std)
        best = min(best, time.perf_counter() - t0)
    slam.__dict__.update(copy.deepcopy(state))
    tracemalloc.start()
    slam.step(z, angle_std_deg=std)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return best, peak


def main() -> None:
    print("angle-only BP-SLAM, one step (best of 3), peak memory of that step")
    print(f"{'particles':>10} {'K':>3} {'M':>3} {'time [ms]':>10} {'peak [MB]':>10}")
    cases = [(n, 4, 5) for n in (1_000, 10_000, 100_000)]
    cases += [(100_000, k, 5) for k in (2, 8)]
    cases += [(100_000, 4, m) for m in (3, 8)]
    for n, k, m in cases:
        t, peak = time_step(n, k, m)
        mark = "  <- paper setting (target < 150 ms)" if (n, k, m) == (100_000, 4, 5) else ""
        print(f"{n:>10} {k:>3} {m:>3} {1e3 * t:>10.1f} {peak / 1e6:>10.1f}{mark}")
    t, peak = time_step(100_000, 4, 5, fit=True)
    print(f"{100_000:>10} {4:>3} {5:>3} {1e3 * t:>10.1f} {peak / 1e6:>10.1f}  <- fit angle std")


if __name__ == "__main__":
    main()
