"""The ray-traced 3-D channel backend: the scenario as a Sionna RT scene, paths as :class:`Paths`.

:func:`sims.channel.trace_paths` (the image method) sees the floor plan in the antenna
plane. This backend extrudes the same floor plan into a 3-D scene and traces it with Sionna
RT's ``PathSolver`` (NVIDIA, Apache-2.0), so floor, ceiling, objects, diffuse scattering at
every bounce and the elevation of every path come out of a well-kept EM ray tracer. It
returns the project's own :class:`~sims.channel.Paths`, so :func:`~sims.channel.frequency_response`,
:class:`~sims.world.World` and the simulated VST/USRP are unchanged.

The 3-D scene (built once per scenario by :class:`RayTracer`, reused for every pose)
------------------------------------------------------------------------------------
* Floor at z = 0 and ceiling at ``ceiling_height_m``: rectangles over the scenario bounds
  plus a margin of :data:`FLOOR_MARGIN_M` = 5 m (nodes just outside the plan, beyond an
  open side, still have a floor), of ``floor_material`` and ``ceiling_material``. An empty
  floor plan (nothing to bound) is free space.
* Each wall ``i``: a vertical rectangle over its segment from the floor to
  ``Scenario.wall_top_m`` (``wall_height_m``, default the ceiling), mesh ``wall-<i>``.
* Objects: a box is a closed cuboid (footprint ``size_m`` turned by ``yaw_deg``), a vertical
  cylinder a closed prism of N facets with N the smallest number whose sagitta
  r (1 − cos(π/N)) is at most λ/16 (flat to a sixteenth of a wavelength, so a facet
  reflects like the curved surface within 22.5° of phase); both stand on the floor.
* Antennas: every TX/RX at ``antenna_height_m`` above the floor (default 1 m, mapping paper
  V-D), on the node's 2-D position.
* Point scatterers have no geometry: they keep the image method's analytic bistatic
  radar-equation paths (:mod:`sims.channel`, kind ``scatterer``, horizontal, at antenna
  height), added to the traced paths.

Materials
---------
Each scenario material becomes a Sionna ``ITURadioMaterial`` of its ITU-R P.2040 type
(:meth:`Scenario.itu_type_of`: drywall → plasterboard, the paper's "ITU layered drywall",
concrete, glass, metal, wood, ceiling board), a slab of ``thickness_m`` (Sionna's slab
reflection coefficient, internal reflections included), with the scenario's scattering
coefficient S (0.2 in the shipped files, the paper's value for all materials but glass,
which has 0: mapping paper V-C), a Lambertian pattern and the paper's cross-polarisation
fraction K_x = 0.4 (V-C). ``reflection_loss_db`` is the image method's number and is not
used here: the tracer computes the angle-dependent reflection from the ITU permittivity and
conductivity at the carrier. Specular fields are reduced by √(1 − S²) as in the image
method (Sionna's ER model). No transmission through walls (``refraction=False``, as the
image method: the rooms behind a wall are not in the floor plan) and no diffraction.

Tracing and the antenna patterns
--------------------------------
One trace per pose (TX, RX positions) with isotropic, single-element antennas; the horn and
array patterns are applied afterwards, per scan direction or beam, in azimuth and elevation,
from each path's angles (:func:`sims.channel.path_amplitudes`). Never re-traced per
direction. Sionna's CPU variant ``llvm_ad_mono_polarized`` is polarimetric; the project's
antenna model is scalar, so both ends are vertically polarised (``polarization="V"``) and
a path's gain is the co-polar (V→V) coefficient: the horns of the mapping paper stand
upright, and V at both ends keeps a wall bounce in TE and a floor/ceiling bounce in TM, the
cases the tests check against Fresnel. The depolarised part (K_x of diffuse scattering) is
lost to the cross-polar port, as with a real single-polarised receiver.

``Paths.gain`` keeps the project's convention: Sionna's passband coefficient ``a`` (free
space spreading λ/(4πL), reflection and scattering coefficients, no delay phase, patterns
isotropic). Sionna works in float32: the points of specular paths are recomputed in
float64 by the image method over the planes of the triangles Sionna hit (the exact mirror
points, so virtual anchors and truth are exact), and delays, lengths and the angles at both
ends follow from them; diffuse points are Sionna's.

Path kinds: depth 0 → ``los``; only specular bounces → ``reflection``; any diffuse bounce →
``diffuse``. ``order`` is the number of bounces, ``interactions`` their (x, y),
``interaction_z_m`` their heights, ``surfaces`` ``wall:<i>``, ``floor``, ``ceiling`` or
``object:<name>``, ``wall_index`` the walls among them.

Dense diffuse paths on a grid
-----------------------------
Diffuse scattering gives 10⁴–10⁵ paths per pose. They are aggregated into cells of
:data:`DIFFUSE_DELAY_BIN_S` = 0.1 ns in delay and :data:`DIFFUSE_ANGLE_BIN_DEG` = 1° in
departure and arrival azimuth and elevation (and per bounce count). Each cell becomes one
path: the cell's strongest member (its delay, angles and interaction points, which are
real points on a surface) with the gain Σ a_p e^{−j2π f_c (τ_p − τ_rep)}, exact at the
carrier. Across a band B the neglected phase is at most π B Δτ = 0.13 rad at the band
edge for B = 400 MHz (Δτ is 1/25 of the 2.5 ns resolution 1/B), and within ±0.5° the
17° horn's gain changes by at most 0.35 dB at its −3 dB edge (less at boresight); the
arrays' beams are wider still. Specular paths are never aggregated. Measured in the
Tampere corridor (depth 2): the cells hold one path almost always, at 10⁵ rays (7 800
diffuse paths, 7 808 cells) and at 10⁶ rays (75 000 paths, 74 600 cells), because each
ray leaves its own point on a surface, so the number of diffuse paths is set by the ray
count :data:`SAMPLES_PER_SOURCE`; their total power is the same at both counts (−86.9 and
−86.8 dB), so 10⁵ rays suffice.

Performance: the scene and the solver are built once (JIT on the first trace); a pose
costs one ``PathSolver`` call.

Availability: Sionna RT needs a recent LLVM for its CPU variant (Debian's LLVM 14 aborts at
the first trace). Before drjit is imported, ``DRJIT_LIBLLVM_PATH`` is set to a
``libLLVM.so.19*`` (or newer) in the standard Debian paths when it is unset;
:func:`raytrace_available` says whether the backend can run and why not, and
:class:`RaytraceUnavailableError` ("raytrace backend unavailable: ...") is raised on use.
"""

from __future__ import annotations

import glob
import math
import os
import re
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from acquisition.scenario import Object3D, Scenario
from sims.channel import (
    SPEED_OF_LIGHT_M_S,
    Paths,
    trace_paths,
    wavelength_m,
    wrap_deg,
)

__all__ = [
    "DIFFUSE_ANGLE_BIN_DEG",
    "DIFFUSE_DELAY_BIN_S",
    "RayTracer",
    "RaytraceUnavailableError",
    "aggregate_diffuse",
    "raytrace_available",
]

#: Delay cell of the diffuse aggregation (module docstring): 1/25 of 1/(400 MHz).
DIFFUSE_DELAY_BIN_S = 0.1e-9
#: Angle cell (azimuth and elevation, departure and arrival) of the diffuse aggregation.
DIFFUSE_ANGLE_BIN_DEG = 1.0
#: Floor and ceiling extend this far beyond the scenario bounds.
FLOOR_MARGIN_M = 5.0
#: Cross-polarisation fraction of diffuse scattering, K_x (mapping paper V-C: 0.4).
XPD_COEFFICIENT = 0.4
#: Rays shot per trace. Their angular spacing sqrt(4π/N) = 0.64° is 1/27 of the 17° horn
#: beam, and the diffuse hit points they leave on a surface 30 m away are 0.34 m apart,
#: within one 0.375 m range cell c/(2B) of 400 MHz, so every resolution cell of a surface
#: within 30 m gets diffuse samples (10x more rays cost 10x the time and paths).
SAMPLES_PER_SOURCE = 100_000
#: Smallest LLVM major version the CPU variant traces with (14 aborts on ``fmaximum``).
MIN_LLVM_MAJOR = 19
#: Where Debian/Ubuntu put libLLVM.
LLVM_SEARCH_DIRS: tuple[str, ...] = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib",
    "/usr/lib64",
    "/usr/local/lib",
)

_IMPORT_LOCK = threading.Lock()
_SIONNA: dict[str, Any] = {}


class RaytraceUnavailableError(RuntimeError):
    """The raytrace backend cannot run here (Sionna RT or a recent LLVM is missing)."""


# ---------------------------------------------------------------------------------------
# availability
# ---------------------------------------------------------------------------------------


def _llvm_major(path: str) -> int:
    m = re.search(r"libLLVM(?:\.so\.|-)(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else -1


def find_libllvm() -> str | None:
    """The newest ``libLLVM.so.<major>*`` (major >= 19) in :data:`LLVM_SEARCH_DIRS`, or None."""
    found = []
    for d in LLVM_SEARCH_DIRS:
        found += glob.glob(os.path.join(d, "libLLVM.so.*")) + glob.glob(
            os.path.join(d, "libLLVM-*.so*")
        )
    found += glob.glob("/usr/lib/llvm-*/lib/libLLVM.so.*")
    good = sorted((p for p in found if _llvm_major(p) >= MIN_LLVM_MAJOR), key=_llvm_major)
    return good[-1] if good else None


def _import_sionna() -> dict[str, Any]:
    """Import mitsuba, drjit and sionna.rt once (CPU variant), or raise the unavailable error."""
    with _IMPORT_LOCK:
        if _SIONNA:
            return _SIONNA
        if "error" in _SIONNA:
            raise RaytraceUnavailableError(_SIONNA["error"])
        if not os.environ.get("DRJIT_LIBLLVM_PATH"):
            lib = find_libllvm()
            if lib is None:
                raise RaytraceUnavailableError(
                    f"raytrace backend unavailable: no libLLVM.so.{MIN_LLVM_MAJOR} or newer in "
                    f"{', '.join(LLVM_SEARCH_DIRS)} (Debian: apt-get install libllvm19), and "
                    "DRJIT_LIBLLVM_PATH is not set"
                )
            os.environ["DRJIT_LIBLLVM_PATH"] = lib
        try:
            import drjit as dr
            import mitsuba as mi

            if mi.variant() is None:
                mi.set_variant("llvm_ad_mono_polarized")
            import sionna.rt as rt
        except Exception as exc:  # ImportError, or drjit failing to load LLVM
            raise RaytraceUnavailableError(
                f"raytrace backend unavailable: cannot import sionna-rt ({type(exc).__name__}: "
                f"{exc}); install it with pip install 'sionna-rt' and libLLVM 19 "
                f"(DRJIT_LIBLLVM_PATH={os.environ.get('DRJIT_LIBLLVM_PATH')})"
            ) from None
        _SIONNA.update(dr=dr, mi=mi, rt=rt, llvm=os.environ.get("DRJIT_LIBLLVM_PATH", ""))
        return _SIONNA


def raytrace_available() -> tuple[bool, str]:
    """(True, "sionna-rt <version>, <variant>, LLVM <path>") or (False, why not)."""
    try:
        s = _import_sionna()
    except RaytraceUnavailableError as exc:
        return False, str(exc)
    return True, f"sionna-rt {s['rt'].__version__}, {s['mi'].variant()}, LLVM {s['llvm']}"


# ---------------------------------------------------------------------------------------
# the 3-D scene
# ---------------------------------------------------------------------------------------


def _quad(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray):
    return np.array([p0, p1, p2, p3], dtype=float), np.array([[0, 1, 2], [0, 2, 3]])


def _wall_mesh(a: Any, b: Any, top_m: float):
    a3, b3 = np.array([a[0], a[1], 0.0]), np.array([b[0], b[1], 0.0])
    up = np.array([0.0, 0.0, top_m])
    return _quad(a3, b3, b3 + up, a3 + up)


def _prism_mesh(footprint_xy: np.ndarray, height_m: float):
    """A closed vertical prism over a convex counterclockwise footprint (n, 2)."""
    n = len(footprint_xy)
    bottom = np.column_stack([footprint_xy, np.zeros(n)])
    top = np.column_stack([footprint_xy, np.full(n, height_m)])
    verts = np.concatenate([bottom, top, bottom.mean(0, keepdims=True), top.mean(0, keepdims=True)])
    cb, ct = 2 * n, 2 * n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]  # side facet, outward
        faces += [[cb, j, i], [ct, n + i, n + j]]  # bottom and top caps
    return verts, np.array(faces)


def cylinder_facets(radius_m: float, wavelength: float) -> int:
    """Smallest N >= 8 whose facets deviate from the circle by at most λ/16 (sagitta)."""
    n = 8
    while radius_m * (1.0 - math.cos(math.pi / n)) > wavelength / 16.0:
        n += 1
    return n


def object_mesh(obj: Object3D, wavelength: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of a box or a vertical cylinder on the floor."""
    c = np.asarray(obj.center, dtype=float)
    if obj.shape == "box":
        hl, hw = 0.5 * obj.size_m[0], 0.5 * obj.size_m[1]
        yaw = math.radians(obj.yaw_deg)
        u = np.array([math.cos(yaw), math.sin(yaw)])
        v = np.array([-u[1], u[0]])
        foot = np.array(
            [c - hl * u - hw * v, c + hl * u - hw * v, c + hl * u + hw * v, c - hl * u + hw * v]
        )
    else:
        n = cylinder_facets(obj.radius_m, wavelength)
        ang = 2.0 * np.pi * np.arange(n) / n
        foot = c + obj.radius_m * np.column_stack([np.cos(ang), np.sin(ang)])
    return _prism_mesh(foot, obj.height_m)


@dataclass(frozen=True)
class _Surface:
    name: str  # the Paths.surfaces label
    wall: int  # wall index, or -1


class RayTracer:
    """A scenario's 3-D Sionna RT scene and path solver, traced once per pose.

    Thread-safe (one trace at a time). ``max_depth`` is the highest number of bounces of
    any path (specular or diffuse), ``diffuse`` enables diffuse reflection at every bounce.
    The same scenario, poses and ``seed`` give identical paths (deterministic solver).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        carrier_hz: float = 28e9,
        max_depth: int = 2,
        diffuse: bool = True,
        seed: int = 0,
        samples_per_src: int = SAMPLES_PER_SOURCE,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise TypeError(
                f"scenario must be an acquisition.scenario.Scenario, got {type(scenario).__name__}"
            )
        if isinstance(max_depth, bool) or not isinstance(max_depth, int) or not 0 <= max_depth <= 8:
            raise ValueError(f"max_depth must be an int in 0..8, got {max_depth!r}")
        self.scenario = scenario
        self.carrier_hz = float(carrier_hz)
        self.wavelength_m = wavelength_m(carrier_hz)
        self.max_depth = max_depth
        self.diffuse = bool(diffuse)
        self.seed = int(seed)
        self.samples_per_src = int(samples_per_src)
        self._lock = threading.Lock()
        self._s = _import_sionna()
        self._build()

    # -- scene -------------------------------------------------------------------------

    def _material(self, name: str) -> Any:
        rt = self._s["rt"]
        mat = self._materials.get(name)
        if mat is None:
            m = self.scenario.materials[name]
            try:
                itu = self.scenario.itu_type_of(name)
            except ValueError as exc:
                raise RaytraceUnavailableError(f"raytrace backend cannot model: {exc}") from None
            mat = rt.ITURadioMaterial(
                name=f"mat-{name}",
                itu_type=itu,
                thickness=m.thickness_m,
                scattering_coefficient=m.scattering,
                xpd_coefficient=XPD_COEFFICIENT if m.scattering > 0 else 0.0,
            )
            self._materials[name] = mat
        return mat

    def _mesh(self, name: str, verts: np.ndarray, faces: np.ndarray, material: str) -> Any:
        mi, dr, rt = self._s["mi"], self._s["dr"], self._s["rt"]
        bsdf = self._material(material)
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(name, len(verts), len(faces), props=props)
        params = mi.traverse(mesh)
        params["vertex_positions"] = dr.ravel(mi.Point3f(np.asarray(verts, np.float32).T))
        params["faces"] = dr.ravel(mi.Vector3u(np.asarray(faces, np.uint32).T))
        params.update()
        self._geometry[name] = (np.asarray(verts, dtype=float), np.asarray(faces, dtype=int))
        return rt.SceneObject(mi_mesh=mesh, name=name, radio_material=bsdf)

    def _build(self) -> None:
        rt, mi = self._s["rt"], self._s["mi"]
        sc = self.scenario
        self._materials: dict[str, Any] = {}
        self._geometry: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        objs, surfaces = [], {}
        for i, wall in enumerate(sc.walls):
            objs.append(
                self._mesh(f"wall-{i}", *_wall_mesh(wall.a, wall.b, sc.wall_top_m), wall.material)
            )
            surfaces[f"wall-{i}"] = _Surface(f"wall:{i}", i)
        try:
            x0, y0, x1, y1 = sc.bounds()
            planes = (
                ("floor", 0.0, sc.floor_material),
                ("ceiling", sc.ceiling_height_m, sc.ceiling_material),
            )
        except ValueError:  # an empty floor plan: free space
            x0 = y0 = x1 = y1 = 0.0
            planes = ()
        x0, y0, x1, y1 = (
            x0 - FLOOR_MARGIN_M,
            y0 - FLOOR_MARGIN_M,
            x1 + FLOOR_MARGIN_M,
            y1 + FLOOR_MARGIN_M,
        )
        for name, z, material in planes:
            corners = [np.array([x, y, z]) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
            objs.append(self._mesh(name, *_quad(*corners), material))
            surfaces[name] = _Surface(name, -1)
        for k, obj in enumerate(sc.objects):
            mesh_name = f"object-{k}"
            objs.append(self._mesh(mesh_name, *object_mesh(obj, self.wavelength_m), obj.material))
            surfaces[mesh_name] = _Surface(f"object:{obj.name}", -1)
        scene = rt.Scene()
        scene.frequency = self.carrier_hz
        scene.edit(add=objs)
        array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
        scene.tx_array = array
        scene.rx_array = array
        h = sc.antenna_height_m
        self._tx = rt.Transmitter("tx", position=mi.Point3f(0.0, 0.0, h))
        self._rx = rt.Receiver("rx", position=mi.Point3f(0.0, 0.1, h))
        scene.add(self._tx)
        scene.add(self._rx)
        self._scene = scene
        self._solver = rt.PathSolver(deterministic=True)
        self._surface_of_id = {
            int(o.object_id): surfaces[name] for name, o in scene.objects.items()
        }
        self._geometry_of_id = {
            int(o.object_id): self._geometry[name] for name, o in scene.objects.items()
        }

    # -- tracing -----------------------------------------------------------------------

    def trace(self, tx_xy_m: Any, rx_xy_m: Any) -> Paths:
        """All paths between antennas at ``tx_xy_m`` and ``rx_xy_m`` (antenna height).

        LOS, reflections by order, point scatterers, then the aggregated diffuse paths.
        """
        tx = np.asarray(tx_xy_m, dtype=float).reshape(2)
        rx = np.asarray(rx_xy_m, dtype=float).reshape(2)
        h = self.scenario.antenna_height_m
        tx3, rx3 = np.array([*tx, h]), np.array([*rx, h])
        mi = self._s["mi"]
        with self._lock:
            self._tx.position = mi.Point3f(*(float(v) for v in tx3))
            self._rx.position = mi.Point3f(*(float(v) for v in rx3))
            sp = self._solver(
                self._scene,
                max_depth=self.max_depth,
                samples_per_src=self.samples_per_src,
                synthetic_array=True,
                los=True,
                specular_reflection=True,
                diffuse_reflection=self.diffuse,
                refraction=False,
                diffraction=False,
                seed=self.seed,
            )
            raw = _raw_paths(sp, self.max_depth)
        traced = self._to_paths(raw, tx3, rx3)
        scat = trace_paths(
            self.scenario,
            tx,
            rx,
            carrier_hz=self.carrier_hz,
            max_reflection_order=0,
            include_diffuse=False,
        ).of_kind("scatterer")
        scat = Paths(
            **{f: getattr(scat, f) for f in _PLAIN_FIELDS},
            interaction_z_m=tuple(np.full(len(x), h) for x in scat.interactions),
        )
        spec = traced.select(traced.kind != "diffuse")
        diff = aggregate_diffuse(traced.select(traced.kind == "diffuse"), self.carrier_hz)
        order = np.lexsort((spec.delay_s, spec.order))
        return Paths.concatenate([spec.select(order), scat, diff])

    def _plane(self, object_id: int, primitive: int) -> tuple[np.ndarray, np.ndarray]:
        """(unit normal, point) of triangle ``primitive`` of a scene object, in float64."""
        verts, faces = self._geometry_of_id[object_id]
        v0, v1, v2 = verts[faces[primitive]]
        normal = np.cross(v1 - v0, v2 - v0)
        return normal / np.linalg.norm(normal), v0

    def _to_paths(self, raw: dict[str, np.ndarray], tx3: np.ndarray, rx3: np.ndarray) -> Paths:
        inter, objs, verts = raw["interactions"], raw["objects"], raw["vertices"]
        n = len(raw["a"])
        order = np.sum(inter != 0, axis=0)
        diffuse = np.any(inter == _DIFFUSE, axis=0)
        angles = {k: raw[k].copy() for k in ("phi_t", "theta_t", "phi_r", "theta_r")}
        for p in np.flatnonzero((order > 0) & ~diffuse):
            k = int(order[p])
            planes = [
                self._plane(int(o), int(t))
                for o, t in zip(objs[:k, p], raw["primitives"][:k, p], strict=True)
            ]
            exact = _specular_points(tx3, rx3, planes)
            if exact is not None and np.max(np.abs(exact - verts[:k, p])) < _REFINE_TOL_M:
                verts[:k, p] = exact
                for name, a, b in (("t", tx3, exact[0]), ("r", rx3, exact[-1])):
                    d = b - a
                    angles[f"phi_{name}"][p] = math.atan2(d[1], d[0])
                    angles[f"theta_{name}"][p] = math.acos(d[2] / np.linalg.norm(d))
        # float64 lengths through the interaction points (module docstring)
        length = np.empty(n)
        los = order == 0
        length[los] = np.linalg.norm(rx3 - tx3)
        for k in np.unique(order[~los]):
            sel = order == k
            pts = np.concatenate(
                [
                    np.broadcast_to(tx3, (1, sel.sum(), 3)),
                    verts[:k, sel],
                    np.broadcast_to(rx3, (1, sel.sum(), 3)),
                ]
            )
            length[sel] = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum(axis=0)
        kind = np.where(los, "los", np.where(diffuse, "diffuse", "reflection"))
        surf_of = self._surface_of_id
        interactions, z, walls, surfaces = [], [], [], []
        for p in range(n):
            k = int(order[p])
            interactions.append(verts[:k, p, :2].copy())
            z.append(verts[:k, p, 2].copy())
            s = [surf_of[int(o)] for o in objs[:k, p]]
            surfaces.append(tuple(x.name for x in s))
            walls.append(tuple(x.wall for x in s if x.wall >= 0))
        return Paths(
            kind=kind.astype("<U10"),
            order=order.astype(int),
            delay_s=length / SPEED_OF_LIGHT_M_S,
            aod_deg=wrap_deg(np.degrees(angles["phi_t"])),
            aoa_deg=wrap_deg(np.degrees(angles["phi_r"])),
            gain=raw["a"],
            length_m=length,
            interactions=tuple(interactions),
            wall_index=tuple(walls),
            scatterer=np.full(n, "", dtype="<U64"),
            zod_deg=90.0 - np.degrees(angles["theta_t"]),
            zoa_deg=90.0 - np.degrees(angles["theta_r"]),
            interaction_z_m=tuple(z),
            surfaces=tuple(surfaces),
        )


_DIFFUSE = 2  # sionna.rt.constants.InteractionType.DIFFUSE
#: A specular point recomputed in float64 replaces Sionna's (float32) only this close to it.
_REFINE_TOL_M = 1e-3


def _specular_points(
    tx: np.ndarray, rx: np.ndarray, planes: list[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray | None:
    """The image method in 3-D, in float64: the reflection points (k, 3) of the specular path
    from ``tx`` to ``rx`` over the given planes (unit normal, point), or None if degenerate."""
    images = [tx]
    for normal, point in planes:
        images.append(images[-1] - 2.0 * np.dot(images[-1] - point, normal) * normal)
    q, points = rx, []
    for j in range(len(planes) - 1, -1, -1):
        normal, point = planes[j]
        d = images[j + 1] - q
        den = np.dot(d, normal)
        if abs(den) < 1e-12:
            return None
        q = q + (np.dot(point - q, normal) / den) * d
        points.append(q)
    return np.array(points[::-1])


_PLAIN_FIELDS = (
    "kind",
    "order",
    "delay_s",
    "aod_deg",
    "aoa_deg",
    "gain",
    "length_m",
    "interactions",
    "wall_index",
    "scatterer",
    "zod_deg",
    "zoa_deg",
    "surfaces",
)


def _raw_paths(sp: Any, max_depth: int) -> dict[str, np.ndarray]:
    """Sionna's paths of the single TX/RX pair as flat numpy arrays (valid, non-zero only)."""
    a_re, a_im = sp.a
    a = (a_re.numpy().astype(float) + 1j * a_im.numpy().astype(float)).reshape(-1)
    n = a.size
    valid = sp.valid.numpy().reshape(-1).astype(bool) & (np.abs(a) > 0.0)
    out = {"a": a[valid]}
    for name in ("theta_t", "phi_t", "theta_r", "phi_r"):
        out[name] = getattr(sp, name).numpy().astype(float).reshape(-1)[valid]
    depth = max(max_depth, 1)
    if max_depth == 0 or n == 0:
        out["interactions"] = np.zeros((depth, valid.sum()), dtype=np.uint32)
        out["objects"] = np.zeros((depth, valid.sum()), dtype=np.uint32)
        out["primitives"] = np.zeros((depth, valid.sum()), dtype=np.uint32)
        out["vertices"] = np.zeros((depth, valid.sum(), 3))
        return out
    out["interactions"] = sp.interactions.numpy().reshape(-1, n)[:, valid]
    out["objects"] = sp.objects.numpy().reshape(-1, n)[:, valid]
    out["primitives"] = sp.primitives.numpy().reshape(-1, n)[:, valid]
    out["vertices"] = sp.vertices.numpy().astype(float).reshape(-1, n, 3)[:, valid]
    return out


def aggregate_diffuse(
    paths: Paths,
    carrier_hz: float,
    *,
    delay_bin_s: float = DIFFUSE_DELAY_BIN_S,
    angle_bin_deg: float = DIFFUSE_ANGLE_BIN_DEG,
) -> Paths:
    """Dense diffuse paths summed into (delay, AoD, ZoD, AoA, ZoA, order) cells.

    Each cell is represented by its strongest path, with the gain Σ_p a_p e^{−j2π f_c (τ_p −
    τ_rep)}: the cell's response at the carrier is exact (module docstring for the error
    across the band). Returns the cells ordered by delay.
    """
    if len(paths) == 0:
        return paths
    key = np.column_stack(
        [
            np.floor(paths.delay_s / delay_bin_s),
            np.floor(paths.aod_deg / angle_bin_deg),
            np.floor(paths.zod_deg / angle_bin_deg),
            np.floor(paths.aoa_deg / angle_bin_deg),
            np.floor(paths.zoa_deg / angle_bin_deg),
            paths.order,
        ]
    ).astype(np.int64)
    _, cell = np.unique(key, axis=0, return_inverse=True)
    cell = cell.ravel()
    power = np.abs(paths.gain) ** 2
    by_cell = np.lexsort((-power, cell))  # within each cell, strongest first
    first = np.ones(len(by_cell), dtype=bool)
    first[1:] = cell[by_cell][1:] != cell[by_cell][:-1]
    rep_of_cell = by_cell[first]  # cell c -> index of its strongest path
    rep = rep_of_cell[cell]
    rotated = paths.gain * np.exp(-2j * np.pi * carrier_hz * (paths.delay_s - paths.delay_s[rep]))
    n_cells = len(rep_of_cell)
    summed = np.bincount(cell, rotated.real, n_cells) + 1j * np.bincount(
        cell, rotated.imag, n_cells
    )
    out = paths.select(rep_of_cell)
    fields = {f: getattr(out, f) for f in _PLAIN_FIELDS}
    fields["gain"] = summed
    agg = Paths(**fields, interaction_z_m=out.interaction_z_m)
    return agg.select(np.argsort(agg.delay_s, kind="stable"))
