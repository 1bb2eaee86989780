"""The floor plan a run's maps are drawn over (and scored against): walls and scatterers.

Processing reads the scenario file (``truth/scenario.yaml`` of a dry run, or the floor plan a
lab config names) through the scenario format, :mod:`acquisition.scenario` (one parser, one
validation, the same errors), and keeps only what maps need. The format lives in acquisition,
not in the simulator, so processing a lab run never imports :mod:`sims`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquisition.scenario import load_scenario


@dataclass(frozen=True)
class FloorWall:
    a: tuple[float, float]
    b: tuple[float, float]
    material: str
    name: str | None = None


@dataclass(frozen=True)
class FloorScatterer:
    name: str
    position: tuple[float, float]


@dataclass(frozen=True)
class FloorPlan:
    name: str
    walls: tuple[FloorWall, ...]
    scatterers: tuple[FloorScatterer, ...]

    def walls_array(self) -> np.ndarray:
        """(W, 2, 2) wall end points."""
        return np.array([[w.a, w.b] for w in self.walls], dtype=float).reshape(-1, 2, 2)

    def distance_to_walls_m(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (K, 2) to the nearest wall segment."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        walls = self.walls_array()
        if len(walls) == 0 or len(pts) == 0:
            return np.full(len(pts), math.inf)
        a, b = walls[:, 0], walls[:, 1]
        ab = b - a
        t = np.einsum("kwi,wi->kw", pts[:, None, :] - a[None], ab) / np.einsum("wi,wi->w", ab, ab)
        t = np.clip(t, 0.0, 1.0)
        nearest = a[None] + t[..., None] * ab[None]
        return np.min(np.linalg.norm(pts[:, None, :] - nearest, axis=2), axis=1)


def load_floor_plan(path: str | Path) -> FloorPlan:
    """The walls and scatterers of a scenario file, read and validated by
    :func:`acquisition.scenario.load_scenario` (a ConfigError names what is wrong)."""
    scenario = load_scenario(Path(path))
    walls = tuple(
        FloorWall((w.a[0], w.a[1]), (w.b[0], w.b[1]), w.material, w.name) for w in scenario.walls
    )
    scatterers = tuple(
        FloorScatterer(s.name, (s.position[0], s.position[1])) for s in scenario.scatterers
    )
    return FloorPlan(scenario.name, walls, scatterers)
