"""Scenario files: the 2-D floor plan a campaign runs in and the simulated world is made of.

The scenario *format* (parsing, validation) is shared data, not simulation: lab runs (the
plan's fit to the floor plan), processing (maps drawn over and scored against it) and the
simulators all read scenarios through this module, so nothing outside the dry-run swap
imports :mod:`sims`.

A scenario is a floor plan seen from above, in metres: straight wall segments of a named
material, point scatterers (lockers, pillars, corners) with a radar cross-section, and
optionally named anchor points (e.g. the physical anchor, PA, of the angle-SLAM paper). All
antennas are assumed to be at the same height, so propagation is traced in this plane by
:mod:`sims.channel`.

The file format is the contract in ARCHITECTURE.md ("Scenario files")::

    name: tampere-corridor
    units: m
    materials:                     # optional; defaults apply per name
      drywall: {reflection_loss_db: 6.0, scattering: 0.2}
    walls:
      - {a: [0.0, 0.0], b: [60.0, 0.0], material: drywall}
    scatterers:
      - {name: locker-D, position: [42.0, 0.45], rcs_dbsm: 10.0}
    anchors:                       # optional extension
      - {name: PA, position: [5.667, 6.29]}

Material parameters:

* ``reflection_loss_db`` — loss of the specular reflection, |Γ| = 10^(−loss/20), taken as
  independent of the incidence angle.
* ``scattering`` — the scattering coefficient S of the effective-roughness (ER) model
  (Degli-Esposti et al., IEEE Trans. Antennas Propag. 55(1), 2007): the fraction S² of the
  reflected power is re-radiated diffusely and the specular field is reduced by
  √(1 − S²). The monostatic paper's ray tracer used a Lambertian model with S = 0.2 on all
  materials except glass (mmwave-mobile-sensing-and-mapping, sec. V-C).

3-D fields (optional; used by the ray-traced backend, :mod:`sims.raytrace`). A file without
them runs unchanged under both backends with these defaults::

    ceiling_height_m: 3.0          # floor at z = 0; a typical office ceiling (no paper value)
    wall_height_m: null            # walls extruded from the floor to this height; null = ceiling
    antenna_height_m: 1.0          # every antenna, above the floor (mapping paper, sec. V-D)
    floor_material: concrete       # the floor slab (ITU "floorboard" is not defined at 28 GHz)
    ceiling_material: ceiling_board  # "floor or ceiling board" of the paper's ray tracer (V-C)
    objects:                       # boxes and vertical cylinders standing on the floor
      - {name: locker-D, shape: box, center: [42.0, 0.25], size_m: [0.9, 0.5], height_m: 1.8,
         material: metal}
      - {name: pillar-1, shape: cylinder, center: [10.0, 1.0], radius_m: 0.2, height_m: 3.0,
         material: concrete}

A box has footprint ``size_m`` = (length along ``yaw_deg``, width) centred on ``center``; a
cylinder has ``radius_m``. The image method is a 2-D floor-plan model: it does not see
``objects`` nor floor and ceiling (model a small object there as a point scatterer).

* ``itu_type`` (material, optional) — the ITU-R P.2040 material the ray tracer uses for it
  (permittivity and conductivity at the carrier). Defaults by name: drywall → plasterboard
  (the paper's "ITU layered drywall", V-C), concrete, glass, metal, wood, ceiling_board. A
  material of another name needs it for the ray-traced backend.
* ``thickness_m`` (material, default 0.1 m, Sionna's default slab) — slab thickness of the
  ray tracer's reflection model (multiple internal reflections of a slab).

Every problem with a file is reported at once by :func:`load_scenario` as a
:class:`~instruments.validation.ConfigError` naming the file, the key path (e.g.
``walls[3].material``) and the offending value.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from instruments.validation import ConfigError, Problem, StrictModel, load_yaml_model

__all__ = [
    "DEFAULT_ITU_TYPES",
    "DEFAULT_MATERIALS",
    "ITU_TYPES",
    "SCENARIO_DIR",
    "Anchor",
    "Material",
    "Object3D",
    "Scatterer",
    "Scenario",
    "ScenarioNotFoundError",
    "Wall",
    "find_scenario",
    "load_scenario",
]

#: The folder of scenario files shipped with mmsense.
#: The shipped scenario files (data of the ``sims`` package directory: the dry runs' worlds).
SCENARIO_DIR: Path = Path(__file__).resolve().parents[1] / "sims" / "scenarios"

#: Wall segments shorter than this are rejected as degenerate.
MIN_WALL_LENGTH_M = 1e-6

#: ITU-R P.2040 materials defined at 28 GHz (Sionna RT's ``ITURadioMaterial`` names).
ITU_TYPES: tuple[str, ...] = (
    "concrete",
    "plasterboard",
    "wood",
    "glass",
    "ceiling_board",
    "chipboard",
    "plywood",
    "marble",
    "metal",
    "vinyl_tile",
    "carpet_tile",
)
ITU_TYPES_LITERAL = Literal[ITU_TYPES]  # type: ignore[valid-type]

#: ITU type of a material that does not name one, by material name.
DEFAULT_ITU_TYPES: dict[str, str] = {
    "drywall": "plasterboard",
    "concrete": "concrete",
    "metal": "metal",
    "glass": "glass",
    "wood": "wood",
    "ceiling_board": "ceiling_board",
}

#: Limits on what a scenario file can make big (issue 13): names, coordinates, element counts.
MAX_NAME_CHARS = 64
MAX_COORDINATE_M = 1e5
MAX_ELEMENTS = 10_000  # walls, scatterers, anchors, objects (each)
MAX_MATERIALS = 100

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0.0, le=MAX_COORDINATE_M, allow_inf_nan=False)]


def _one_line(v: str) -> str:
    if v != v.strip() or any(c in v for c in "\t\r\n"):
        raise ValueError("expected a name on one line, without leading or trailing spaces")
    return v


Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
PointXY = tuple[Coordinate, Coordinate]
NonEmptyName = Annotated[
    str, Field(min_length=1, max_length=MAX_NAME_CHARS), AfterValidator(_one_line)
]


class Material(StrictModel):
    """Radio properties of a wall material at the carrier (angle-independent)."""

    reflection_loss_db: Annotated[float, Field(ge=0.0, le=300.0, allow_inf_nan=False)]
    scattering: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
    itu_type: ITU_TYPES_LITERAL | None = None  # type: ignore[valid-type]
    thickness_m: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 0.1

    @property
    def reflection_amplitude(self) -> float:
        """|Γ| = 10^(−loss/20), the field amplitude of a smooth-surface reflection."""
        return float(10.0 ** (-self.reflection_loss_db / 20.0))


#: Materials every scenario knows without defining them. A scenario's ``materials`` entry of
#: the same name overrides the default.
DEFAULT_MATERIALS: dict[str, Material] = {
    "drywall": Material(reflection_loss_db=6.0, scattering=0.2),
    "concrete": Material(reflection_loss_db=4.0, scattering=0.2),
    "metal": Material(reflection_loss_db=0.5, scattering=0.05),
    "glass": Material(reflection_loss_db=3.0, scattering=0.0),
    "wood": Material(reflection_loss_db=5.0, scattering=0.3),
    # normal-incidence Fresnel loss of ITU-R P.2040 ceiling board at 28 GHz (eps_r = 1.48):
    # |(1 - sqrt(1.48)) / (1 + sqrt(1.48))| = 0.098, i.e. 20.2 dB
    "ceiling_board": Material(reflection_loss_db=20.2, scattering=0.2),
}


class Wall(StrictModel):
    """A straight wall segment from ``a`` to ``b`` (metres) of a named material."""

    a: PointXY
    b: PointXY
    material: NonEmptyName
    name: NonEmptyName | None = None

    @model_validator(mode="after")
    def _not_zero_length(self) -> Wall:
        if self.length_m < MIN_WALL_LENGTH_M:
            raise ValueError(
                f"wall has zero length (a = b = {list(self.a)}); expected two distinct end points"
            )
        return self

    @property
    def length_m(self) -> float:
        return float(np.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1]))


class Scatterer(StrictModel):
    """A point scatterer with an angle-independent radar cross-section σ (dBsm)."""

    name: NonEmptyName
    position: PointXY
    rcs_dbsm: Annotated[float, Field(ge=-100.0, le=100.0)]  # 100 dBsm: 1e10 m^2

    @property
    def rcs_m2(self) -> float:
        return float(10.0 ** (self.rcs_dbsm / 10.0))


class Anchor(StrictModel):
    """A named point of interest (e.g. the physical anchor PA of the SLAM paper)."""

    name: NonEmptyName
    position: PointXY


class Object3D(StrictModel):
    """A 3-D object standing on the floor: a box (lockers, cabinets) or a vertical cylinder
    (pillars), of a named material. Seen only by the ray-traced backend."""

    name: NonEmptyName
    shape: Literal["box", "cylinder"]
    center: PointXY
    height_m: PositiveFloat
    material: NonEmptyName
    size_m: tuple[PositiveFloat, PositiveFloat] | None = None
    yaw_deg: FiniteFloat = 0.0
    radius_m: PositiveFloat | None = None

    @model_validator(mode="after")
    def _shape_parameters(self) -> Object3D:
        if self.shape == "box" and (self.size_m is None or self.radius_m is not None):
            raise ValueError("a box needs size_m: [length_m, width_m] and no radius_m")
        if self.shape == "cylinder" and (self.radius_m is None or self.size_m is not None):
            raise ValueError("a cylinder needs radius_m and no size_m")
        return self


def _duplicate_name_errors(
    items: list[Anchor] | list[Scatterer] | list[Object3D], key: str
) -> list:
    seen: set[str] = set()
    errors = []
    for i, item in enumerate(items):
        if item.name in seen:
            errors.append(
                InitErrorDetails(
                    type=PydanticCustomError(
                        "duplicate_name",
                        "duplicate name; expected every {key} name to be unique",
                        {"key": key},
                    ),
                    loc=(key, i, "name"),
                    input=item.name,
                )
            )
        seen.add(item.name)
    return errors


def _unknown_material_error(
    index: int | None, material: Any, known: Iterable[str], key: str = "walls"
) -> Any:
    loc = (key, index, "material") if index is not None else (key,)
    return InitErrorDetails(
        type=PydanticCustomError(
            "unknown_material",
            "unknown material; expected one defined under 'materials' or a default: {known}",
            {"known": ", ".join(sorted(known))},
        ),
        loc=loc,
        input=material,
    )


def _raw_material_errors(data: Any) -> list:
    """Unknown-material errors found in a raw (not yet validated) scenario document."""
    if not isinstance(data, Mapping):
        return []
    materials = data.get("materials")
    known = set(DEFAULT_MATERIALS) | (set(materials) if isinstance(materials, Mapping) else set())
    walls = data.get("walls")
    if not isinstance(walls, list):
        return []
    return [
        _unknown_material_error(i, w["material"], known)
        for i, w in enumerate(walls)
        if isinstance(w, Mapping)
        and isinstance(w.get("material"), str)
        and w["material"]
        and w["material"] not in known
    ]


class Scenario(StrictModel):
    """A floor plan: walls, point scatterers and anchors, in metres.

    Frozen: build a variant with ``model_copy(update=...)`` or ``model_validate`` of a new
    document, so a scenario can never be left half-changed by a rejected assignment.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: NonEmptyName
    units: Literal["m"] = "m"
    materials: dict[str, Material] = Field(
        default_factory=lambda: dict(DEFAULT_MATERIALS), max_length=MAX_MATERIALS
    )
    walls: list[Wall] = Field(default_factory=list, max_length=MAX_ELEMENTS)
    scatterers: list[Scatterer] = Field(default_factory=list, max_length=MAX_ELEMENTS)
    anchors: list[Anchor] = Field(default_factory=list, max_length=MAX_ELEMENTS)
    # 3-D fields (module docstring): defaults make every 2-D file a valid 3-D scene
    ceiling_height_m: PositiveFloat = 3.0
    wall_height_m: PositiveFloat | None = None
    antenna_height_m: PositiveFloat = 1.0
    floor_material: NonEmptyName = "concrete"
    ceiling_material: NonEmptyName = "ceiling_board"
    objects: list[Object3D] = Field(default_factory=list, max_length=MAX_ELEMENTS)

    @field_validator("materials", mode="after")
    @classmethod
    def _merge_default_materials(cls, value: dict[str, Material]) -> dict[str, Material]:
        # Defaults apply per name; an entry in the file overrides the default of that name.
        return {**DEFAULT_MATERIALS, **value}

    @model_validator(mode="wrap")
    @classmethod
    def _report_every_problem(cls, data: Any, handler: Any) -> Scenario:
        # When some field is invalid the "after" checks below never run; look up the wall
        # materials in the raw document too, so one ConfigError lists every problem.
        try:
            return handler(data)
        except ValidationError as err:
            found = err.errors(include_url=False)
            seen = {(tuple(e["loc"]), e["type"]) for e in found}
            extra = [
                e
                for e in _raw_material_errors(data)
                if (tuple(e["loc"]), "unknown_material") not in seen
            ]
            if not extra:
                raise
            keep = ("type", "loc", "input", "ctx")
            details = [{k: v for k, v in e.items() if k in keep} for e in found]
            raise ValidationError.from_exception_data(cls.__name__, details + extra) from None

    @model_validator(mode="after")
    def _references_resolve(self) -> Scenario:
        errors = [
            _unknown_material_error(i, wall.material, self.materials)
            for i, wall in enumerate(self.walls)
            if wall.material not in self.materials
        ]
        errors += [
            _unknown_material_error(i, obj.material, self.materials, "objects")
            for i, obj in enumerate(self.objects)
            if obj.material not in self.materials
        ]
        errors += [
            _unknown_material_error(None, getattr(self, key), self.materials, key)
            for key in ("floor_material", "ceiling_material")
            if getattr(self, key) not in self.materials
        ]
        errors += _duplicate_name_errors(self.scatterers, "scatterers")
        errors += _duplicate_name_errors(self.anchors, "anchors")
        errors += _duplicate_name_errors(self.objects, "objects")
        errors += self._height_errors()
        if errors:
            # Raised as a ValidationError so each problem keeps its own key path.
            raise ValidationError.from_exception_data(type(self).__name__, errors)
        return self

    def _height_errors(self) -> list:
        def error(loc: tuple, value: float, what: str) -> Any:
            return InitErrorDetails(
                type=PydanticCustomError("height", "{what}", {"what": what}),
                loc=loc,
                input=value,
            )

        h = self.ceiling_height_m
        errors = []
        if self.antenna_height_m >= h:
            errors.append(
                error(
                    ("antenna_height_m",),
                    self.antenna_height_m,
                    f"expected below the {h} m ceiling",
                )
            )
        if self.wall_height_m is not None and self.wall_height_m > h:
            errors.append(
                error(("wall_height_m",), self.wall_height_m, f"expected at most the {h} m ceiling")
            )
        for i, obj in enumerate(self.objects):
            if obj.height_m > h:
                errors.append(
                    error(
                        ("objects", i, "height_m"),
                        obj.height_m,
                        f"expected at most the {h} m ceiling",
                    )
                )
        return errors

    # -- convenience -------------------------------------------------------------------

    @property
    def wall_top_m(self) -> float:
        """Height of the walls' top edge: ``wall_height_m``, or the ceiling when not given."""
        return self.ceiling_height_m if self.wall_height_m is None else self.wall_height_m

    def itu_type_of(self, material: str) -> str:
        """The ITU-R P.2040 type of material ``material`` (its ``itu_type`` or the default).

        Raises ValueError naming the material when it has none (a custom material name
        without ``itu_type``): the ray-traced backend cannot model it.
        """
        itu = self.materials[material].itu_type or DEFAULT_ITU_TYPES.get(material)
        if itu is None:
            raise ValueError(
                f"scenario {self.name!r}: material {material!r} has no itu_type and no default "
                f"one; add materials.{material}.itu_type (one of {', '.join(ITU_TYPES)})"
            )
        return itu

    def material_of(self, wall_index: int) -> Material:
        """The material of wall ``wall_index``."""
        return self.materials[self.walls[wall_index].material]

    def walls_array(self) -> np.ndarray:
        """Wall end points as a float array of shape (W, 2, 2): ``[w, 0]`` = a, ``[w, 1]`` = b."""
        if not self.walls:
            return np.zeros((0, 2, 2))
        return np.array([[w.a, w.b] for w in self.walls], dtype=float)

    def scatterer_positions(self) -> np.ndarray:
        """Scatterer positions as a float array of shape (S, 2)."""
        if not self.scatterers:
            return np.zeros((0, 2))
        return np.array([s.position for s in self.scatterers], dtype=float)

    def anchor(self, name: str) -> Anchor:
        """The anchor called ``name``."""
        for a in self.anchors:
            if a.name == name:
                return a
        names = ", ".join(a.name for a in self.anchors) or "(none)"
        raise KeyError(f"scenario {self.name!r} has no anchor {name!r}; anchors: {names}")

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min_m, y_min_m, x_max_m, y_max_m) over walls, scatterers and anchors."""
        pts = [self.walls_array().reshape(-1, 2), self.scatterer_positions()]
        if self.objects:
            pts.append(np.array([o.center for o in self.objects], dtype=float))
        if self.anchors:
            pts.append(np.array([a.position for a in self.anchors], dtype=float))
        allpts = np.concatenate(pts, axis=0)
        if allpts.size == 0:
            raise ValueError(f"scenario {self.name!r} is empty: it has no bounds")
        lo = allpts.min(axis=0)
        hi = allpts.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class ScenarioNotFoundError(ValueError):
    """A scenario name or path does not resolve to a file."""


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped in :data:`SCENARIO_DIR`."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def find_scenario(name_or_path: str | Path) -> Path:
    """Resolve a scenario reference to a file.

    An existing path is returned as is. A bare name (``"tampere_corridor"``, also
    ``"tampere-corridor"`` or ``"tampere_corridor.yaml"``) resolves to the shipped file in
    :data:`SCENARIO_DIR`.
    """
    if not isinstance(name_or_path, str | Path):
        raise TypeError(f"scenario must be a name or a path, got {type(name_or_path).__name__}")
    p = Path(name_or_path)
    if p.is_file():
        return p
    if len(p.parts) == 1:
        stem = p.name.removesuffix(".yaml").removesuffix(".yml")
        for candidate in (stem, stem.replace("-", "_")):
            shipped = SCENARIO_DIR / f"{candidate}.yaml"
            if shipped.is_file():
                return shipped
    raise ScenarioNotFoundError(
        f"no scenario file {str(name_or_path)!r}; expected an existing path or one of the "
        f"shipped scenarios: {', '.join(available_scenarios()) or '(none)'}"
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario file (a path, or the name of a shipped scenario).

    Raises :class:`~instruments.validation.ConfigError` listing every problem in the file.
    """
    try:
        path = find_scenario(name_or_path)
    except ScenarioNotFoundError as exc:
        raise ConfigError(str(name_or_path), [Problem("", str(exc))]) from None
    return load_yaml_model(path, Scenario)
