"""The floor plan a run's maps are drawn over (and scored against): walls and scatterers.

Processing reads the scenario YAML (``truth/scenario.yaml`` of a dry run, or the floor plan a
lab config names) with this light reader rather than the simulator's models, so processing a
lab run never imports the simulator. The format is ARCHITECTURE.md's "Scenario files".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from instruments.validation import ConfigError, Problem, read_yaml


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
    """Read the walls and scatterers of a scenario file (a ConfigError names what is wrong)."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(str(path), [Problem("", "expected a scenario mapping")])
    try:
        walls = tuple(
            FloorWall(
                tuple(map(float, w["a"])),
                tuple(map(float, w["b"])),
                str(w["material"]),
                w.get("name"),
            )
            for w in data.get("walls") or []
        )
        scatterers = tuple(
            FloorScatterer(str(s["name"]), tuple(map(float, s["position"])))
            for s in data.get("scatterers") or []
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(
            str(path), [Problem("walls/scatterers", f"malformed entry: {exc}")]
        ) from None
    return FloorPlan(str(data.get("name", Path(path).stem)), walls, scatterers)
