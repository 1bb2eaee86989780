"""A seeded suite of varied scenes: the development benchmark of both processing chains.

Every figure of the processing is reported over many scenes, never one (ARCHITECTURE.md). This
module generates them: each :class:`Scene` is a :class:`Scenario` plus a campaign
config, built from one integer seed, deterministically (the same seed gives the same files
byte for byte). The suite is shipped as fixed seed lists, :data:`MONOSTATIC_SEEDS` and
:data:`BISTATIC_SEEDS` (24 scenes each); ``bench/fidelity.py`` runs them.

Monostatic scenes (:func:`monostatic_scene`): office corridors 18-40 m long and 1.6-3.5 m wide,
straight or with an L or T junction (seed mod 3), with side openings (a doorway into nothing, a
side corridor or a side room), glass sections, end walls of concrete (an open end sometimes),
and lockers, cabinets and pillars. The cart track has 6 locations 1 m apart along the corridor's
centre line (the step of the shipped corridor configs), with turns: at an L or T junction it
turns 90 deg into the branch, in a straight corridor it may come back (heading + 180 deg) 0.5 m
to one side.

Bistatic scenes (:func:`bistatic_scene`): rooms and halls 6-20 m by 5-14 m, closed (four walls)
or open (three walls as the SLAM paper's hall, or two), concrete or drywall with glass
sections, with furniture (tables, cabinets, pillars), the PA (the BS) near a wall, near a
corner or inside the room, and a UE track on the paper's 0.8 m grid shaped as a line, an L, a
U or a diagonal staircase, 8-14 points (two tracks of 8-11 points in every fifth scene, for
multi-UE mapping); a track that does not fit the room is shortened, to 6 points at least.

Objects. The ray-traced backend sees 3-D objects (:class:`~acquisition.scenario.Object3D`: boxes and
vertical cylinders); the 2-D image method does not, so for it each object becomes a point
scatterer (the shipped corridor models its lockers so): at the centre of the box face that
looks into the room for an object against a wall, at the centre of a free-standing object. Its
radar cross-section is the shipped corridor's 10 dBsm for a metal locker, scaled by the
material's reflection power relative to metal (|Γ|² / |Γ_metal|²), so a wooden cabinet is
weaker than a metal locker by the ratio of their reflection losses. :meth:`Scene.scenario`
takes the backend (``"image"`` or ``"raytrace"``) and returns the variant for it.

Configs are the shipped ones with only the scene-dependent fields changed: ``name``,
``description``, ``scenario`` and ``plan`` (and ``simulation.channel`` when the config model
has it), from ``configs/corridor_ray_tracing_dry_run.yaml`` (the paper's VI-B setting: a
full-circle scan) and ``configs/hall_slam_dry_run.yaml``. Bistatic orientation pairs follow
the scene as the paper's IV-A measures them: one array covers about 120°, so each node takes
three orientations 120° apart (the UE's broadsides φ, φ + 120°, φ + 240° with φ the azimuth
from the track's centre to the BS, the BS's φ + 180°, φ + 300°, φ + 60°: the first pair faces
each other) and every UE orientation is swept with every BS orientation, the nine pairs of the
grouped matrix R = [R_{p,q}], p, q = 1, 2, 3. A path is then measured whichever directions it
leaves and arrives from, through the main lobes of both arrays.

Command line::

    python -m sims.scene_suite list [--kind monostatic|bistatic]
    python -m sims.scene_suite write KIND SEED DIR [--channel image|raytrace]

``write`` puts ``SCENE.scenario.yaml`` and ``SCENE.yaml`` (the config, naming the scenario by
its relative path) into DIR, ready for ``run_campaign.py check|dry-run DIR/SCENE.yaml``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from acquisition.config import Campaign, SimulationConfig, parse_config
from acquisition.scenario import DEFAULT_MATERIALS, Scenario

__all__ = [
    "BISTATIC_SEEDS",
    "MONOSTATIC_SEEDS",
    "Scene",
    "bistatic_scene",
    "monostatic_scene",
    "scene",
    "suite",
]

#: The shipped suite: scene seeds of each kind.
MONOSTATIC_SEEDS: tuple[int, ...] = tuple(range(1, 25))
BISTATIC_SEEDS: tuple[int, ...] = tuple(range(101, 125))

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
MONOSTATIC_BASE = CONFIG_DIR / "corridor_ray_tracing_dry_run.yaml"
BISTATIC_BASE = CONFIG_DIR / "hall_slam_dry_run.yaml"

Kind = Literal["monostatic", "bistatic"]
Channel = Literal["image", "raytrace"]

#: Monostatic track: locations and their spacing (the shipped corridor configs' 1 m step).
CART_LOCATIONS = 6
CART_STEP_M = 1.0
#: Horns stand 0.3 m either side of the cart centre (0.6 m apart); keep this much more
#: clearance between a horn and any wall or object face.
HORN_HALF_SEPARATION_M = 0.3
CLEARANCE_M = 0.3
#: The SLAM paper's UE grid step.
UE_GRID_M = 0.8
#: Orientations per node in a bistatic campaign: the SLAM paper's three, 120 deg apart, one
#: array covering about 120 deg (IV-A); all their UE x BS pairs are measured.
ARRAY_ORIENTATIONS = 3
#: Point-scatterer RCS of a metal locker (the shipped Tampere corridor's value).
LOCKER_RCS_DBSM = 10.0


@dataclass(frozen=True)
class _Object:
    """A 3-D object and where its point-scatterer stand-in goes."""

    name: str
    shape: Literal["box", "cylinder"]
    center: tuple[float, float]
    height_m: float
    material: str
    size_m: tuple[float, float] | None = None
    yaw_deg: float = 0.0
    radius_m: float | None = None
    face_point: tuple[float, float] | None = None  # where the image backend's scatterer sits

    def object_doc(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "name": self.name,
            "shape": self.shape,
            "center": [_r(self.center[0]), _r(self.center[1])],
            "height_m": _r(self.height_m),
            "material": self.material,
        }
        if self.shape == "box":
            assert self.size_m is not None
            doc["size_m"] = [_r(self.size_m[0]), _r(self.size_m[1])]
            if self.yaw_deg:
                doc["yaw_deg"] = _r(self.yaw_deg)
        else:
            doc["radius_m"] = _r(self.radius_m or 0.0)
        return doc

    def scatterer_doc(self) -> dict[str, Any]:
        p = self.face_point or self.center
        loss = DEFAULT_MATERIALS[self.material].reflection_loss_db
        metal = DEFAULT_MATERIALS["metal"].reflection_loss_db
        rcs = LOCKER_RCS_DBSM - (loss - metal)
        return {"name": self.name, "position": [_r(p[0]), _r(p[1])], "rcs_dbsm": _r(rcs)}


@dataclass(frozen=True)
class Scene:
    """One scene of the suite: a floor plan (both backends' variants) and its campaign config."""

    kind: Kind
    seed: int
    name: str
    description: str
    base_doc: dict[str, Any]  # the scenario without objects or scatterers
    objects: tuple[_Object, ...]
    plan: dict[str, Any]
    extra_scatterers: tuple[dict[str, Any], ...] = field(default_factory=tuple)

    def scenario_doc(self, channel: Channel = "image") -> dict[str, Any]:
        """The scenario document for a backend: 3-D objects for the ray tracer, their point-
        scatterer stand-ins for the image method."""
        _check_channel(channel)
        doc = dict(self.base_doc)
        if channel == "raytrace":
            doc["objects"] = [o.object_doc() for o in self.objects]
            doc["scatterers"] = list(self.extra_scatterers)
        else:
            doc["scatterers"] = [o.scatterer_doc() for o in self.objects] + list(
                self.extra_scatterers
            )
        return doc

    def scenario(self, channel: Channel = "image") -> Scenario:
        return Scenario.model_validate(self.scenario_doc(channel))

    def config_doc(self, scenario_ref: str, channel: Channel = "image") -> dict[str, Any]:
        """The campaign config: the shipped base with only scene-dependent fields changed."""
        _check_channel(channel)
        base = MONOSTATIC_BASE if self.kind == "monostatic" else BISTATIC_BASE
        doc = yaml.safe_load(base.read_text())
        doc["name"] = self.name
        doc["description"] = self.description
        doc["scenario"] = scenario_ref
        doc["plan"] = {**doc["plan"], **self.plan}
        if "channel" in SimulationConfig.model_fields:
            doc.setdefault("simulation", {})["channel"] = channel
        elif channel != "image":
            raise ValueError(
                f"channel {channel!r}: this mmsense has no simulation.channel (image method only)"
            )
        return doc

    def campaign(self, channel: Channel = "image") -> Campaign:
        ref = f"{self.name}.scenario.yaml"
        return parse_config(self.config_doc(ref, channel), f"{self.name}.yaml")

    def write(self, directory: str | Path, channel: Channel = "image") -> Path:
        """Write ``NAME.scenario.yaml`` and ``NAME.yaml`` into ``directory``; return the
        config's path."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        scen = out / f"{self.name}.scenario.yaml"
        origin = f"generated by sims.scene_suite ({self.kind}, seed {self.seed})"
        header = f"# {self.description}\n# {origin}\n"
        scen.write_text(header + yaml.safe_dump(self.scenario_doc(channel), sort_keys=False))
        cfg = out / f"{self.name}.yaml"
        doc = self.config_doc(scen.name, channel)
        cfg.write_text(header + yaml.safe_dump(doc, sort_keys=False))
        return cfg


def _check_channel(channel: str) -> None:
    if channel not in ("image", "raytrace"):
        raise ValueError(f"channel must be 'image' or 'raytrace', got {channel!r}")


def _r(v: float) -> float:
    """Coordinates rounded to the millimetre, so files are short and exact."""
    return round(float(v), 3)


# ------------------------------------------------------------------------------ walls


@dataclass
class _Line:
    """A straight wall line from a to b, with gaps (openings) and glass sections along it."""

    name: str
    a: tuple[float, float]
    b: tuple[float, float]
    material: str
    gaps: list[tuple[float, float]] = field(default_factory=list)
    glass: list[tuple[float, float]] = field(default_factory=list)

    @property
    def length_m(self) -> float:
        return math.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1])

    def at(self, t: float) -> tuple[float, float]:
        f = t / self.length_m
        return (self.a[0] + f * (self.b[0] - self.a[0]), self.a[1] + f * (self.b[1] - self.a[1]))

    def free(self, t0: float, t1: float, margin: float) -> bool:
        """Whether [t0, t1] keeps ``margin`` from the ends, the gaps and the glass."""
        if t0 < margin or t1 > self.length_m - margin:
            return False
        return all(t1 + margin <= g0 or t0 - margin >= g1 for g0, g1 in self.gaps + self.glass)

    def segments(self) -> list[dict[str, Any]]:
        cuts = sorted({0.0, self.length_m, *[t for g in self.gaps + self.glass for t in g]})
        out = []
        for i, (t0, t1) in enumerate(itertools.pairwise(cuts)):
            mid = 0.5 * (t0 + t1)
            if t1 - t0 < 1e-6 or any(g0 <= mid <= g1 for g0, g1 in self.gaps):
                continue
            glass = any(g0 <= mid <= g1 for g0, g1 in self.glass)
            a, b = self.at(t0), self.at(t1)
            out.append(
                {
                    "name": f"{self.name}-{i}" if len(cuts) > 2 else self.name,
                    "a": [_r(a[0]), _r(a[1])],
                    "b": [_r(b[0]), _r(b[1])],
                    "material": "glass" if glass else self.material,
                }
            )
        return out


def _u(rng: np.random.Generator, lo: float, hi: float, step: float = 0.1) -> float:
    """A uniform draw in [lo, hi] on a grid of ``step`` (so the files hold short numbers)."""
    n = round((hi - lo) / step)
    return round(lo + step * int(rng.integers(0, n + 1)), 6)


# ------------------------------------------------------------------------------ monostatic


def monostatic_scene(seed: int, cart_locations: int = CART_LOCATIONS) -> Scene:
    """A corridor scene (module docstring) from ``seed``, its cart track ``cart_locations``
    long (the suite's 6 unless asked; 11, the shipped ray-tracing config's, fits every suite
    corridor).

    Steps, each drawing from the one generator in this order (so a seed gives the same files):
    the corridor's walls, its side openings, glass sections, objects, and the cart track.
    """
    rng = np.random.default_rng([seed, 10])
    shape = ("straight", "L", "T")[seed % 3]
    width = _u(rng, 1.6, 3.5)
    length = _u(rng, 18.0, 40.0, 0.5)
    ceiling = _u(rng, 2.6, 3.4)
    c = _corridor_walls(rng, shape, width, length)
    extra = _side_openings(rng, c)
    _glass_sections(rng, c)
    objects = _wall_objects(rng, c, width, ceiling)
    points, headings, turn = _cart_track(rng, shape, c, width, length, cart_locations)
    walls = [s for line in c.lines + extra for s in line.segments()]
    name = f"corridor-{seed:03d}"
    description = (
        f"{shape} corridor {length:g} m x {width:g} m, {len(objects)} objects{turn}"
        " (sims.scene_suite)"
    )
    base = {
        "name": name,
        "units": "m",
        "ceiling_height_m": ceiling,
        "walls": walls,
    }
    plan = {
        "locations": [[_r(x), _r(y)] for x, y in points],
        "headings_deg": [float(h) for h in headings],
    }
    return Scene("monostatic", seed, name, description, base, tuple(objects), plan)


@dataclass
class _Corridor:
    """The corridor's wall lines while a scene is drawn: the two long walls, all lines, the
    branch of an L or T (x0, width, length) and whether the west end is open."""

    south: _Line
    north: _Line
    lines: list[_Line]
    branch: tuple[float, float, float] | None
    open_end: bool


def _corridor_walls(rng: np.random.Generator, shape: str, width: float, length: float) -> _Corridor:
    """The long walls, the end walls (the west one open sometimes) and an L or T branch."""
    south = _Line("south", (0.0, 0.0), (length, 0.0), "drywall")
    north = _Line("north", (0.0, width), (length, width), "drywall")
    lines = [south, north]
    open_end = bool(rng.random() < 0.25)
    if not open_end:
        lines.append(_Line("west-end", (0.0, 0.0), (0.0, width), "concrete"))
    branch: tuple[float, float, float] | None = None  # x0, width, length of the branch
    if shape == "straight":
        lines.append(_Line("east-end", (length, 0.0), (length, width), "concrete"))
    else:
        bw = _u(rng, 1.6, 3.0)
        bl = _u(rng, 6.0, 14.0, 0.5)
        x0 = length - bw if shape == "L" else _u(rng, 0.4 * length, 0.6 * length - bw)
        branch = (x0, bw, bl)
        north.gaps.append((x0, x0 + bw))
        lines += [
            _Line("branch-west", (x0, width), (x0, width + bl), "drywall"),
            _Line("branch-east", (x0 + bw, width), (x0 + bw, width + bl), "drywall"),
            _Line("branch-end", (x0, width + bl), (x0 + bw, width + bl), "concrete"),
        ]
        if shape == "L":
            north.b = (x0, width)  # the branch takes the corridor's east end on the north side
            north.gaps.clear()
        lines.append(_Line("east-end", (length, 0.0), (length, width), "concrete"))
    return _Corridor(south, north, lines, branch, open_end)


def _side_openings(rng: np.random.Generator, c: _Corridor) -> list[_Line]:
    """Side openings on the long walls: a doorway, a side corridor or a side room; what lies
    behind a wall (side corridors and rooms, the branch) never overlaps."""
    extra: list[_Line] = []
    behind: dict[str, list[tuple[float, float]]] = {"south": [], "north": []}
    if c.branch is not None:
        behind["north"].append((c.branch[0], c.branch[0] + c.branch[1]))
    for k in range(int(rng.integers(0, 4))):
        line = c.south if rng.random() < 0.5 else c.north
        w_open = _u(rng, 1.0, 2.5)
        t0 = _u(rng, 1.0, max(1.0, line.length_m - w_open - 1.0))
        if not line.free(t0, t0 + w_open, 1.5):
            continue
        kind = ("doorway", "corridor", "room")[int(rng.integers(0, 3))]
        depth = _u(rng, 3.0, 7.0)
        ext = _u(rng, 0.5, 2.0) if kind == "room" else 0.0
        xa, xb = t0 - ext, t0 + w_open + ext
        if kind != "doorway" and any(
            not (xb + 0.5 <= a or xa - 0.5 >= b) for a, b in behind[line.name]
        ):
            continue
        line.gaps.append((t0, t0 + w_open))
        sign = -1.0 if line is c.south else 1.0
        y = line.a[1]
        if kind == "doorway":
            continue
        behind[line.name].append((xa, xb))
        yd = y + sign * depth
        extra += [
            _Line(f"side{k}-a", (xa, y), (xa, yd), "drywall"),
            _Line(f"side{k}-b", (xb, y), (xb, yd), "drywall"),
            _Line(f"side{k}-end", (xa, yd), (xb, yd), "drywall"),
        ]
    return extra


def _glass_sections(rng: np.random.Generator, c: _Corridor) -> None:
    """Up to two glass sections on the long walls, where the wall is free."""
    for _ in range(int(rng.integers(0, 3))):
        line = c.south if rng.random() < 0.5 else c.north
        g = _u(rng, 2.0, 6.0, 0.5)
        t0 = _u(rng, 1.0, max(1.0, line.length_m - g - 1.0))
        if line.free(t0, t0 + g, 0.5):
            line.glass.append((t0, t0 + g))


def _wall_objects(
    rng: np.random.Generator, c: _Corridor, width: float, ceiling: float
) -> list[_Object]:
    """Objects against the long walls: lockers (a row of 1-3), cabinets and pillars, each
    leaving the cart's horns their clearance and not overlapping another."""
    objects: list[_Object] = []
    max_depth = width / 2 - HORN_HALF_SEPARATION_M - CLEARANCE_M
    taken: dict[str, list[tuple[float, float]]] = {"south": [], "north": []}
    for k in range(int(rng.integers(1, 6))):
        line = c.south if rng.random() < 0.5 else c.north
        what = ("locker", "cabinet", "pillar")[int(rng.integers(0, 3))]
        if what == "locker":
            n, size, h, mat = int(rng.integers(1, 4)), (0.9, 0.5), 1.8, "metal"
        elif what == "cabinet":
            n, size, h, mat = 1, (_u(rng, 0.8, 1.6), _u(rng, 0.4, 0.6)), _u(rng, 0.8, 2.0), "wood"
        else:
            r = _u(rng, 0.15, 0.3, 0.05)
            n, size, h, mat = 1, (2 * r, 2 * r), ceiling, "concrete"
        depth = size[1]
        if depth > max_depth:
            continue
        run = n * size[0]
        t0 = _u(rng, 1.0, max(1.0, line.length_m - run - 1.0))
        if not line.free(t0, t0 + run, 0.3) or any(
            not (t0 + run + 0.3 <= a or t0 - 0.3 >= b) for a, b in taken[line.name]
        ):
            continue
        taken[line.name].append((t0, t0 + run))
        sign = 1.0 if line is c.south else -1.0
        y_wall = line.a[1]
        for j in range(n):
            xc = t0 + (j + 0.5) * size[0]
            yc = y_wall + sign * depth / 2
            face = (xc, y_wall + sign * depth)
            name = f"{what}-{k}{'abc'[j] if n > 1 else ''}"
            if what == "pillar":
                objects.append(
                    _Object(
                        name, "cylinder", (xc, yc), h, mat, radius_m=size[0] / 2, face_point=face
                    )
                )
            else:
                objects.append(_Object(name, "box", (xc, yc), h, mat, size_m=size, face_point=face))
    return objects


def _cart_track(
    rng: np.random.Generator,
    shape: str,
    c: _Corridor,
    width: float,
    length: float,
    n: int = CART_LOCATIONS,
) -> tuple[list[tuple[float, float]], list[float], str]:
    """The cart's locations and headings on the centre line, and the description's turn: into
    the branch at an L (always) or T (sometimes), there and back in a straight corridor
    (sometimes), else straight one way or the other."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 3:
        raise ValueError(f"cart_locations must be an int >= 3, got {n!r}")
    y_c = width / 2
    step = CART_STEP_M
    points: list[tuple[float, float]] = []
    headings: list[float] = []
    if c.branch is not None and (shape == "L" or rng.random() < 0.6):
        x0, bw, _ = c.branch
        xc = x0 + bw / 2
        k1 = int(rng.integers(2, n - 1))  # locations before the turn, the corner included
        for i in range(k1):
            points.append((xc - (k1 - 1 - i) * step, y_c))
            headings.append(0.0)
        headings[-1] = 90.0
        for i in range(1, n - k1 + 1):
            points.append((xc, y_c + i * step))
            headings.append(90.0)
        return points, headings, f", turning into the {shape} branch"
    lo = 1.5 + (1.0 if c.open_end else 0.0)
    span = (n - 1) * step
    back = shape == "straight" and rng.random() < 0.5
    x_start = _u(rng, lo, length - 1.5 - span, 0.5)
    if back:
        k1 = n // 2 + 1
        offset = 0.25 if width >= 2.2 else 0.0
        for i in range(k1):
            points.append((x_start + i * step, y_c - offset))
            headings.append(0.0)
        for i in range(n - k1):
            points.append((x_start + (k1 - 1 - i) * step, y_c + offset))
            headings.append(180.0)
        return points, headings, ", there and back"
    forward = rng.random() < 0.5
    for i in range(n):
        x = x_start + i * step if forward else x_start + span - i * step
        points.append((x, y_c))
        headings.append(0.0 if forward else 180.0)
    return points, headings, ""


# ------------------------------------------------------------------------------ bistatic


def bistatic_scene(seed: int) -> Scene:
    """A room or hall scene (module docstring) from ``seed``."""
    rng = np.random.default_rng([seed, 20])
    w = _u(rng, 6.0, 20.0, 0.2)
    h = _u(rng, 5.0, 14.0, 0.2)
    material = "concrete" if rng.random() < 0.6 else "drywall"
    enclosure = ("closed", "three walls", "two walls")[int(rng.integers(0, 3))]
    lines = _room_walls(rng, w, h, material, enclosure)
    where, bs = _room_bs(rng, w, h)
    # randomise which side is which by mirroring the whole scene
    flip_x, flip_y = bool(rng.random() < 0.5), bool(rng.random() < 0.5)

    def mirror(p: tuple[float, float]) -> tuple[float, float]:
        return (w - p[0] if flip_x else p[0], h - p[1] if flip_y else p[1])

    n_tracks = 2 if seed % 5 == 4 else 1
    tracks = []
    for t in range(n_tracks):
        track = _ue_track(
            rng, w, h, bs, n_points=int(rng.integers(8, 15)) // n_tracks + 4 * (n_tracks - 1)
        )
        tracks.append({"name": "ab"[t], "points_m": [[_r(x), _r(y)] for x, y in track]})

    objects = _room_furniture(rng, w, h, bs, tracks)

    walls = []
    for line in lines:
        line.a, line.b = mirror(line.a), mirror(line.b)
        walls += line.segments()
    objects = [
        _Object(
            o.name,
            o.shape,
            mirror(o.center),
            o.height_m,
            o.material,
            o.size_m,
            o.yaw_deg,
            o.radius_m,
        )
        for o in objects
    ]
    for tr in tracks:
        tr["points_m"] = [[_r(p[0]), _r(p[1])] for p in (mirror(tuple(q)) for q in tr["points_m"])]
    bs = mirror(bs)
    name = f"room-{seed:03d}"
    description = (
        f"{enclosure} room {w:g} m x {h:g} m of {material}, BS {where}, {len(objects)} objects, "
        f"{n_tracks} UE track(s) (sims.scene_suite)"
    )
    base = {
        "name": name,
        "units": "m",
        "walls": walls,
        "anchors": [{"name": "PA", "position": [_r(bs[0]), _r(bs[1])]}],
    }
    plan = {
        "bs_position_m": [_r(bs[0]), _r(bs[1])],
        "ue_tracks": tracks,
        "orientations": _room_orientations(bs, tracks),
    }
    return Scene("bistatic", seed, name, description, base, tuple(objects), plan)


def _room_walls(
    rng: np.random.Generator, w: float, h: float, material: str, enclosure: str
) -> list[_Line]:
    """The room's walls kept by ``enclosure``, some with a glass section or (closed) a door."""
    lines = [
        _Line("wall-south", (0.0, 0.0), (w, 0.0), material),
        _Line("wall-east", (w, 0.0), (w, h), material),
        _Line("wall-north", (w, h), (0.0, h), material),
        _Line("wall-west", (0.0, h), (0.0, 0.0), material),
    ]
    n_keep = {"closed": 4, "three walls": 3, "two walls": 2}[enclosure]
    start = int(rng.integers(0, 4))
    lines = [lines[(start + i) % 4] for i in range(n_keep)]
    for line in lines:
        if rng.random() < 0.3:
            g = _u(rng, 1.5, min(5.0, line.length_m - 2.0), 0.5)
            t0 = _u(rng, 1.0, max(1.0, line.length_m - g - 1.0))
            if line.free(t0, t0 + g, 0.5):
                line.glass.append((t0, t0 + g))
        if enclosure == "closed" and rng.random() < 0.3:
            t0 = _u(rng, 1.0, max(1.0, line.length_m - 2.0))
            if line.free(t0, t0 + 1.0, 0.5):
                line.gaps.append((t0, t0 + 1.0))  # a door
    return lines


def _room_bs(rng: np.random.Generator, w: float, h: float) -> tuple[str, tuple[float, float]]:
    """The BS (the PA): near a wall, near a corner, or inside the room; (where, position)."""
    where = ("wall", "corner", "inside")[int(rng.integers(0, 3))]
    if where == "wall":
        bs = (_u(rng, 0.3 * w, 0.7 * w), h - _u(rng, 1.0, 1.8))
    elif where == "corner":
        bs = (_u(rng, 1.0, 2.0), _u(rng, 1.0, 2.0))
    else:
        bs = (_u(rng, 0.3 * w, 0.7 * w), _u(rng, 0.3 * h, 0.7 * h))
    return where, bs


def _room_furniture(
    rng: np.random.Generator,
    w: float,
    h: float,
    bs: tuple[float, float],
    tracks: list[dict[str, Any]],
) -> list[_Object]:
    """Tables, cabinets and pillars away from the BS, the UE tracks and each other."""
    objects: list[_Object] = []
    track_pts = np.array([p for tr in tracks for p in tr["points_m"]], float)
    for k in range(int(rng.integers(0, 6))):
        what = ("table", "cabinet", "pillar")[int(rng.integers(0, 3))]
        if what == "table":
            size, height, mat = (_u(rng, 1.2, 2.0), _u(rng, 0.6, 1.0)), 0.75, "wood"
        elif what == "cabinet":
            size, height, mat = (_u(rng, 0.8, 1.6), 0.5), _u(rng, 1.2, 2.0), "metal"
        else:
            r = _u(rng, 0.2, 0.35, 0.05)
            size, height, mat = (2 * r, 2 * r), 3.0, "concrete"
        c = (_u(rng, 1.0, w - 1.0), _u(rng, 1.0, h - 1.0))
        half = 0.5 * math.hypot(*size)
        if np.min(np.hypot(*(track_pts - c).T)) < half + 0.8:
            continue
        if math.hypot(c[0] - bs[0], c[1] - bs[1]) < half + 0.8:
            continue
        if any(math.hypot(c[0] - o.center[0], c[1] - o.center[1]) < half + 1.0 for o in objects):
            continue
        name = f"{what}-{k}"
        if what == "pillar":
            objects.append(_Object(name, "cylinder", c, height, mat, radius_m=size[0] / 2))
        else:
            objects.append(_Object(name, "box", c, height, mat, size_m=size))
    return objects


def _room_orientations(
    bs: tuple[float, float], tracks: list[dict[str, Any]]
) -> list[dict[str, float]]:
    """The ARRAY_ORIENTATIONS^2 orientation pairs: the first has the arrays facing each other
    along the line from the tracks' centre to the BS, the others step by 120 deg."""
    centre = np.mean(np.array([p for tr in tracks for p in tr["points_m"]], float), axis=0)
    phi = math.degrees(math.atan2(bs[1] - centre[1], bs[0] - centre[0]))
    pairs = [
        (phi + 120.0 * p, phi + 180.0 + 120.0 * q)
        for p, q in itertools.product(range(ARRAY_ORIENTATIONS), repeat=2)
    ]
    return [
        {"ue_deg": _alpha(ue_broadside), "bs_deg": _alpha(bs_broadside)}
        for ue_broadside, bs_broadside in pairs
    ]


def _alpha(broadside_deg: float) -> float:
    """The orientation angle alpha of a broadside azimuth (alpha = broadside - 90 deg), in
    [-90, 270) so it is inside both shipped rotators' limits."""
    a = (broadside_deg - 90.0 + 90.0) % 360.0 - 90.0
    return round(a, 1)


def _ue_track(
    rng: np.random.Generator, w: float, h: float, bs: tuple[float, float], n_points: int
) -> list[tuple[float, float]]:
    """A UE track on the 0.8 m grid, kept 0.8 m from the walls and 1.5 m from the BS; shorter
    than ``n_points`` when no track of that length fits (at least 6 points)."""
    for n in range(n_points, 5, -1):
        pts = _try_ue_track(rng, w, h, bs, n)
        if pts is not None:
            return pts
    raise RuntimeError(f"no UE track fits a {w} m x {h} m room")  # pragma: no cover


def _try_ue_track(
    rng: np.random.Generator, w: float, h: float, bs: tuple[float, float], n_points: int
) -> list[tuple[float, float]] | None:
    g = UE_GRID_M
    margin = 0.8
    for _attempt in range(100):
        shape = ("line", "L", "U", "staircase")[int(rng.integers(0, 4))]
        x0, y0 = _u(rng, margin, w - margin), _u(rng, margin, h - margin)
        dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        d0 = dirs[int(rng.integers(0, 4))]
        left = (-d0[1], d0[0]) if rng.random() < 0.5 else (d0[1], -d0[0])
        back = (-d0[0], -d0[1])
        if shape == "line":
            legs = [(d0, n_points - 1)]
        elif shape == "L":
            k = int(rng.integers(2, n_points - 2))
            legs = [(d0, k), (left, n_points - 1 - k)]
        elif shape == "U":
            k = max(2, (n_points - 1) // 3)
            legs = [(d0, k), (left, n_points - 1 - 2 * k), (back, k)]
        else:
            legs = [(d0 if i % 2 == 0 else left, 1) for i in range(n_points - 1)]
        pts = [(x0, y0)]
        for d, m in legs:
            for _ in range(m):
                pts.append((pts[-1][0] + d[0] * g, pts[-1][1] + d[1] * g))
        arr = np.array(pts)
        if (
            arr[:, 0].min() >= margin
            and arr[:, 0].max() <= w - margin
            and arr[:, 1].min() >= margin
            and arr[:, 1].max() <= h - margin
            and np.min(np.hypot(arr[:, 0] - bs[0], arr[:, 1] - bs[1])) >= 1.5
            and len({(round(x, 6), round(y, 6)) for x, y in pts}) == len(pts)
        ):
            return pts
    return None


# ------------------------------------------------------------------------------ the suite


def scene(kind: Kind, seed: int, cart_locations: int = CART_LOCATIONS) -> Scene:
    """The scene of ``kind`` generated from ``seed`` (``cart_locations``: monostatic only)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if kind == "monostatic":
        return monostatic_scene(seed, cart_locations)
    if kind == "bistatic":
        return bistatic_scene(seed)
    raise ValueError(f"kind must be 'monostatic' or 'bistatic', got {kind!r}")


def suite(kind: Kind) -> list[Scene]:
    """The shipped suite of ``kind``: one scene per seed of its fixed list."""
    seeds = MONOSTATIC_SEEDS if kind == "monostatic" else BISTATIC_SEEDS
    return [scene(kind, s) for s in seeds]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sims.scene_suite", description=__doc__.split("\n")[0]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="list the shipped scenes")
    p.add_argument("--kind", choices=("monostatic", "bistatic"))
    p = sub.add_parser("write", help="write a scene's scenario and config files")
    p.add_argument("kind", choices=("monostatic", "bistatic"))
    p.add_argument("seed", type=int)
    p.add_argument("dir", type=Path)
    p.add_argument("--channel", choices=("image", "raytrace"), default="image")
    args = parser.parse_args(argv)
    if args.command == "list":
        kinds = [args.kind] if args.kind else ["monostatic", "bistatic"]
        for kind in kinds:
            for i, s in enumerate(suite(kind)):
                print(f"{kind:10s} {i:3d}  seed {s.seed:4d}  {s.name:14s} {s.description}")
        return 0
    if args.seed < 0:
        print(f"seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        cfg = scene(args.kind, args.seed).write(args.dir, args.channel)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(cfg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
