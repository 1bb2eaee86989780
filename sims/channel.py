"""The geometric radio channel of a 2-D floor plan: paths, and their frequency response.

This is the physical core of the simulator. Given a :class:`~acquisition.scenario.Scenario` and the
TX and RX positions (antennas at equal height, so everything happens in the floor plane),
:func:`trace_paths` finds the propagation paths and :func:`frequency_response` turns them
into the channel seen between two (possibly rotated, directive) antennas,

    H(f) = Σ_p a_p · g_tx(φ_p^D − ψ_tx) · g_rx(φ_p^A − ψ_rx) · exp(−j 2π f τ_p),

the OFDM radar model of the monostatic mapping paper (mmwave-mobile-sensing-and-mapping,
eq. (1) with the multipath coefficients of eq. (2) and frequency-flat patterns of eq. (6)),
with a_p the complex path gain, τ_p the delay (τ = (d_TX + d_RX)/c, sec. II-B), φ^D/φ^A
the departure and arrival azimuths and ψ the antenna headings. Eq. (2) is the monostatic
radar range equation (d⁴); here it appears in its bistatic form R_tx² R_rx².

Path types and their amplitudes a_p (λ the carrier wavelength, distances in metres):

* ``los`` — direct path, Friis free-space amplitude a = λ / (4π d).
* ``reflection`` — specular reflections found with the image method (mirror TX across the
  walls, intersect back from RX), up to ``max_reflection_order`` bounces. A path is kept only
  if every reflection point lies on its wall segment (half-open [a, b), so a wall split into
  collinear pieces reflects once at a junction) and no leg is blocked by another wall.
  a = λ / (4π L) · Π_bounces (−|Γ| √(1 − S²)), L the unfolded path length. |Γ| = 10^(−loss/20)
  is the material's reflection amplitude, the factor −1 the reflection phase π, and
  √(1 − S²) the effective-roughness (ER) reduction of the specular field by the energy that
  goes into diffuse scattering (Degli-Esposti et al., "Measurement and modelling of
  scattering from buildings", IEEE Trans. Antennas Propag. 55(1), 2007, the reflection
  reduction factor R; here S is taken relative to the reflected field, so specular and
  diffuse power together are |Γ|² of the incident power).
* ``scatterer`` — a point scatterer of radar cross-section σ, by the bistatic radar
  equation: P_r/P_t = G_t G_r λ² σ / ((4π)³ R_tx² R_rx²), so a = √σ λ / ((4π)^{3/2} R_tx R_rx)
  (real and positive: no phase is assigned to σ).
* ``diffuse`` — Lambertian diffuse scattering (the ER model's Lambertian pattern, as used by
  the paper's ray tracer with S = 0.2, sec. V-C). Each wall is cut into patches of at most
  ``diffuse_patch_m`` along the wall; a patch of area A = ℓ · h (ℓ its length, h =
  ``diffuse_patch_m`` the height of the wall strip at antenna height that the floor-plan
  model represents) intercepts cos θ_i A of the incident power density, re-radiates the
  fraction S² |Γ|² of it with the Lambertian intensity pattern cos θ_s / π, so its bistatic
  RCS is

      σ_patch = 4 S² |Γ|² A cos θ_i cos θ_s,

  (the Lambertian-surface RCS 4 A cos θ_i cos θ_s scaled by the diffuse albedo S²|Γ|²) and
  its amplitude follows the bistatic radar equation above, times a random phase e^{jϕ}
  (roughness), drawn once per patch from ``seed``. Both legs must be unobstructed and TX
  and RX on the same (front) side of the wall. Wall height outside that strip is neglected.

Ground truth for scoring (interaction points, walls, scatterer names) travels with every
path in :class:`Paths`.

Approximations stated: 2-D (no floor/ceiling bounces), angle-independent |Γ| and S, λ of
the carrier in the amplitudes across the band (the delay phase uses each frequency exactly),
no diffraction, no transmission through walls.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from acquisition.scenario import Scenario

__all__ = [
    "BOLTZMANN_J_K",
    "KINDS",
    "SPEED_OF_LIGHT_M_S",
    "FieldPattern",
    "Paths",
    "frequency_response",
    "path_amplitudes",
    "received_power_dbm",
    "thermal_noise_dbm",
    "trace_paths",
    "wavelength_m",
    "wrap_deg",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0  # exact (SI)
BOLTZMANN_J_K = 1.380649e-23  # exact (SI, 2019)

#: Path kinds, in the order :func:`trace_paths` returns them.
KINDS: tuple[str, ...] = ("los", "reflection", "scatterer", "diffuse")

#: Highest specular order :func:`trace_paths` accepts (candidates grow as W^order).
MAX_REFLECTION_ORDER = 4

#: Geometric tolerance: a wall closer than this to a leg's end point does not block the leg,
#: and TX/RX closer than this to a wall line do not reflect on it.
GEOMETRY_TOL_M = 1e-9

#: Largest (paths × frequencies) block evaluated at once by :func:`frequency_response`.
_MAX_BLOCK_ELEMENTS = 1 << 20

#: A complex amplitude pattern: local azimuth (deg, boresight 0, counterclockwise, in
#: (−180, 180]) → complex field, |field|² = linear power gain. A pattern that also takes a
#: second argument, the elevation (deg, 0 horizontal, positive up), is evaluated in 3-D
#: when paths leave the horizontal plane; an azimuth-only pattern is taken as constant in
#: elevation (an isotropic node, a test pattern).
FieldPattern = Callable[..., Any]


# ---------------------------------------------------------------------------------------
# small physics helpers
# ---------------------------------------------------------------------------------------


def wrap_deg(angle_deg: Any) -> Any:
    """Wrap angles (deg) into (−180, 180]; works on scalars and arrays."""
    a = np.asarray(angle_deg, dtype=float)
    wrapped = 180.0 - np.mod(180.0 - a, 360.0)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def wavelength_m(carrier_hz: float) -> float:
    """λ = c / f."""
    f = _positive_finite("carrier_hz", carrier_hz)
    return SPEED_OF_LIGHT_M_S / f


def thermal_noise_dbm(
    bandwidth_hz: float, noise_figure_db: float, temperature_k: float = 290.0
) -> float:
    """Receiver noise power N = k T B · F in dBm (kTB of the input plus the noise figure).

    At the standard reference temperature T0 = 290 K, kT = −173.98 dBm/Hz (usually rounded to
    −174 dBm/Hz); 400 MHz with a 5 dB noise figure gives −82.95 dBm.
    """
    b = _positive_finite("bandwidth_hz", bandwidth_hz)
    t = _positive_finite("temperature_k", temperature_k)
    nf = float(noise_figure_db)
    if not np.isfinite(nf) or nf < 0.0:
        raise ValueError(f"noise_figure_db must be a finite value >= 0 dB, got {noise_figure_db!r}")
    return float(10.0 * np.log10(BOLTZMANN_J_K * t * b / 1e-3) + nf)


def _positive_finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a finite value > 0, got {value!r}")
    return v


def _as_point(name: str, value: Any) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an [x, y] pair of numbers (m), got {value!r}") from None
    if p.shape != (2,):
        raise ValueError(f"{name} must be an [x, y] pair (m), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got {p.tolist()}")
    return p


# ---------------------------------------------------------------------------------------
# the path container
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Paths:
    """Propagation paths as a struct of arrays (length P), plus per-path ground truth.

    Attributes
    ----------
    kind : (P,) str — one of :data:`KINDS`.
    order : (P,) int — number of interactions (0 for LOS, bounces for reflections, 1 for a
        scatterer or a diffuse patch).
    delay_s : (P,) float — propagation delay τ = length / c.
    aod_deg : (P,) float — global azimuth (counterclockwise from +x) of the departure
        direction at TX, in (−180, 180].
    aoa_deg : (P,) float — global azimuth of the direction from RX toward the arriving wave.
    gain : (P,) complex — amplitude gain at the carrier, antenna patterns and the
        e^{−j2πfτ} delay phase excluded (spreading, reflection, RCS, reflection phase π).
    length_m : (P,) float — unfolded path length.
    interactions : P arrays of shape (k, 2) — interaction points in propagation order.
    wall_index : P tuples — the wall of each bounce (reflections) or the scattering wall
        (diffuse); empty for LOS and point scatterers.
    scatterer : (P,) str — point-scatterer name, "" for other kinds.
    zod_deg : (P,) float — elevation of the departure direction at TX (deg, 0 horizontal,
        positive up). Zero for the 2-D image method, whose paths all lie in the antenna plane.
    zoa_deg : (P,) float — elevation of the direction from RX toward the arriving wave.
    interaction_z_m : P arrays of shape (k,) — height above the floor of each interaction
        point; NaN where the backend does not model height (the 2-D image method: the
        antenna plane).
    surfaces : P tuples of str — what each bounce hit: ``"wall:<i>"`` (wall index i of the
        scenario), ``"floor"``, ``"ceiling"``, ``"object:<name>"`` (a 3-D object of the
        scenario) or ``"scatterer:<name>"`` (a point scatterer). Derived from ``kind``,
        ``wall_index`` and ``scatterer`` when not given.

    The optional fields default as stated, so 2-D code that builds ``Paths`` is unchanged.
    """

    kind: np.ndarray
    order: np.ndarray
    delay_s: np.ndarray
    aod_deg: np.ndarray
    aoa_deg: np.ndarray
    gain: np.ndarray
    length_m: np.ndarray
    interactions: tuple[np.ndarray, ...]
    wall_index: tuple[tuple[int, ...], ...]
    scatterer: np.ndarray
    zod_deg: np.ndarray | None = None
    zoa_deg: np.ndarray | None = None
    interaction_z_m: tuple[np.ndarray, ...] | None = None
    surfaces: tuple[tuple[str, ...], ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.delay_s)
        for name in ("zod_deg", "zoa_deg"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.zeros(n))
            else:
                object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        if self.interaction_z_m is None:
            z = tuple(np.full(len(x), np.nan) for x in self.interactions)
            object.__setattr__(self, "interaction_z_m", z)
        if self.surfaces is None:
            object.__setattr__(
                self,
                "surfaces",
                tuple(
                    _default_surfaces(str(k), w, str(sc))
                    for k, w, sc in zip(self.kind, self.wall_index, self.scatterer, strict=True)
                ),
            )
        if len(self.zod_deg) != n or len(self.zoa_deg) != n:
            raise ValueError(f"Paths.zod_deg and Paths.zoa_deg need {n} entries")
        if len(self.interaction_z_m) != n or len(self.surfaces) != n:
            raise ValueError("Paths.interaction_z_m and Paths.surfaces need one entry per path")
        for name in ("kind", "order", "aod_deg", "aoa_deg", "gain", "length_m", "scatterer"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Paths.{name} has {len(getattr(self, name))} entries, not {n}")
        if len(self.interactions) != n or len(self.wall_index) != n:
            raise ValueError("Paths.interactions and Paths.wall_index need one entry per path")
        bad = set(self.kind.tolist()) - set(KINDS)  # a set of P strings: no sort of them
        if bad:
            raise ValueError(f"unknown path kind(s) {sorted(bad)}; expected one of {KINDS}")

    def __len__(self) -> int:
        return len(self.delay_s)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}={v}" for k, v in self.counts().items())
        return f"Paths({len(self)} paths: {counts})"

    @classmethod
    def empty(cls) -> Paths:
        return cls(
            kind=np.zeros(0, dtype="<U10"),
            order=np.zeros(0, dtype=int),
            delay_s=np.zeros(0),
            aod_deg=np.zeros(0),
            aoa_deg=np.zeros(0),
            gain=np.zeros(0, dtype=complex),
            length_m=np.zeros(0),
            interactions=(),
            wall_index=(),
            scatterer=np.zeros(0, dtype="<U64"),
        )

    @classmethod
    def concatenate(cls, parts: Iterable[Paths]) -> Paths:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(
            kind=np.concatenate([p.kind for p in parts]).astype("<U10"),
            order=np.concatenate([p.order for p in parts]).astype(int),
            delay_s=np.concatenate([p.delay_s for p in parts]),
            aod_deg=np.concatenate([p.aod_deg for p in parts]),
            aoa_deg=np.concatenate([p.aoa_deg for p in parts]),
            gain=np.concatenate([p.gain for p in parts]).astype(complex),
            length_m=np.concatenate([p.length_m for p in parts]),
            interactions=tuple(x for p in parts for x in p.interactions),
            wall_index=tuple(w for p in parts for w in p.wall_index),
            scatterer=np.concatenate([p.scatterer for p in parts]).astype(str),
            zod_deg=np.concatenate([p.zod_deg for p in parts]),
            zoa_deg=np.concatenate([p.zoa_deg for p in parts]),
            interaction_z_m=tuple(z for p in parts for z in p.interaction_z_m),
            surfaces=tuple(s for p in parts for s in p.surfaces),
        )

    def select(self, which: Any) -> Paths:
        """The paths picked by a boolean mask of length P or an array of indices."""
        idx = np.asarray(which)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"mask must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        elif idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"select() takes a boolean mask or integer indices, got {idx.dtype}")
        idx = idx.astype(int).ravel()
        picks = idx.tolist()  # Python ints: the per-path tuples are indexed without numpy scalars

        def pick(items: tuple) -> tuple:
            return tuple([items[i] for i in picks])

        return Paths(
            kind=self.kind[idx],
            order=self.order[idx],
            delay_s=self.delay_s[idx],
            aod_deg=self.aod_deg[idx],
            aoa_deg=self.aoa_deg[idx],
            gain=self.gain[idx],
            length_m=self.length_m[idx],
            interactions=pick(self.interactions),
            wall_index=pick(self.wall_index),
            scatterer=self.scatterer[idx],
            zod_deg=self.zod_deg[idx],
            zoa_deg=self.zoa_deg[idx],
            interaction_z_m=pick(self.interaction_z_m),
            surfaces=pick(self.surfaces),
        )

    def of_kind(self, *kinds: str) -> Paths:
        """The paths of the given kind(s), e.g. ``paths.of_kind("los", "reflection")``."""
        bad = [k for k in kinds if k not in KINDS]
        if bad:
            raise ValueError(f"unknown path kind(s) {bad}; expected some of {KINDS}")
        return self.select(np.isin(self.kind, kinds))

    def counts(self) -> dict[str, int]:
        """Number of paths per kind."""
        return {k: int(np.count_nonzero(self.kind == k)) for k in KINDS}

    @property
    def power_db(self) -> np.ndarray:
        """|a_p|² in dB (path gain without antennas)."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.gain))

    def to_records(self) -> list[dict[str, Any]]:
        """One plain-Python dict per path (JSON/CSV-ready), for the run's truth files."""
        records = []
        for i in range(len(self)):
            g = complex(self.gain[i])
            records.append(
                {
                    "kind": str(self.kind[i]),
                    "order": int(self.order[i]),
                    "delay_s": float(self.delay_s[i]),
                    "length_m": float(self.length_m[i]),
                    "aod_deg": float(self.aod_deg[i]),
                    "aoa_deg": float(self.aoa_deg[i]),
                    "gain_re": g.real,
                    "gain_im": g.imag,
                    "gain_db": float(20.0 * np.log10(abs(g))) if g != 0 else float("-inf"),
                    "walls": [int(w) for w in self.wall_index[i]],
                    "scatterer": str(self.scatterer[i]) or None,
                    "interactions": np.asarray(self.interactions[i]).tolist(),
                    "zod_deg": float(self.zod_deg[i]),
                    "zoa_deg": float(self.zoa_deg[i]),
                    "interaction_z_m": [
                        None if np.isnan(z) else float(z) for z in self.interaction_z_m[i]
                    ],
                    "surfaces": list(self.surfaces[i]),
                }
            )
        return records


def _default_surfaces(kind: str, walls: tuple[int, ...], scatterer: str) -> tuple[str, ...]:
    """Surface labels of a 2-D path's bounces, from its kind, walls and scatterer name."""
    if kind == "scatterer":
        return (f"scatterer:{scatterer}",)
    return tuple(f"wall:{int(w)}" for w in walls)


def _single_bounce_paths(
    kind: str,
    points: np.ndarray,
    d_tx_m: np.ndarray,
    d_rx_m: np.ndarray,
    tx: np.ndarray,
    rx: np.ndarray,
    *,
    gain: np.ndarray,
    wall_index: Sequence[tuple[int, ...]],
    scatterer: Sequence[str] | None = None,
) -> Paths:
    """First-order paths TX -> point -> RX (scatterers, diffuse patches), legs d_tx and d_rx."""
    return _make_paths(
        kind,
        order=np.ones(len(points)),
        length_m=d_tx_m + d_rx_m,
        first_xy=points,
        last_xy=points,
        tx=tx,
        rx=rx,
        gain=gain,
        interactions=list(points[:, None, :]),
        wall_index=wall_index,
        scatterer=scatterer,
    )


def _make_paths(
    kind: str,
    order: np.ndarray,
    length_m: np.ndarray,
    first_xy: np.ndarray,
    last_xy: np.ndarray,
    tx: np.ndarray,
    rx: np.ndarray,
    gain: np.ndarray,
    interactions: Sequence[np.ndarray],
    wall_index: Sequence[tuple[int, ...]],
    scatterer: Sequence[str] | None = None,
) -> Paths:
    """Assemble paths; angles from TX toward the first and from RX toward the last point."""
    n = len(length_m)
    dep = first_xy - tx
    arr = last_xy - rx
    return Paths(
        kind=np.full(n, kind, dtype="<U10"),
        order=np.asarray(order, dtype=int),
        delay_s=np.asarray(length_m, dtype=float) / SPEED_OF_LIGHT_M_S,
        aod_deg=wrap_deg(np.degrees(np.arctan2(dep[:, 1], dep[:, 0]))).reshape(n),
        aoa_deg=wrap_deg(np.degrees(np.arctan2(arr[:, 1], arr[:, 0]))).reshape(n),
        gain=np.asarray(gain, dtype=complex),
        length_m=np.asarray(length_m, dtype=float),
        interactions=tuple(np.asarray(x, dtype=float).reshape(-1, 2) for x in interactions),
        wall_index=tuple(tuple(int(w) for w in ws) for ws in wall_index),
        scatterer=np.asarray(list(scatterer) if scatterer is not None else [""] * n, dtype=str),
    )


# ---------------------------------------------------------------------------------------
# 2-D geometry (vectorised)
# ---------------------------------------------------------------------------------------


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _mirror(points: np.ndarray, wa: np.ndarray, wb: np.ndarray) -> np.ndarray:
    """Mirror images of ``points`` across the lines through (wa, wb) (broadcasting)."""
    e = wb - wa
    e_hat = e / np.linalg.norm(e, axis=-1, keepdims=True)
    r = points - wa
    foot = wa + np.sum(r * e_hat, axis=-1, keepdims=True) * e_hat
    return 2.0 * foot - points


def _line_params(
    p0: np.ndarray, p1: np.ndarray, wa: np.ndarray, wb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s, t) with p0 + s (p1 − p0) = wa + t (wb − wa); NaN for parallel lines."""
    d = p1 - p0
    e = wb - wa
    den = _cross(d, e)
    r = wa - p0
    scale = np.linalg.norm(d, axis=-1) * np.linalg.norm(e, axis=-1)
    parallel = np.abs(den) <= 1e-12 * scale
    den = np.where(parallel, np.nan, den)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = _cross(r, e) / den
        t = _cross(r, d) / den
    return s, t


def _blocked(
    p0: np.ndarray, p1: np.ndarray, walls: np.ndarray, exclude: np.ndarray | None = None
) -> np.ndarray:
    """(N,) bool: does the leg p0 → p1 cross any wall?

    A wall blocks when the leg crosses it strictly between the leg's end points (by more than
    GEOMETRY_TOL_M) and within the wall segment, end points included. ``exclude`` is (N, k)
    wall indices (−1 = none) that a leg may not be blocked by: the walls it starts or ends on.
    """
    n = len(p0)
    if n == 0 or len(walls) == 0:
        return np.zeros(n, dtype=bool)
    s, t = _line_params(p0[:, None, :], p1[:, None, :], walls[None, :, 0, :], walls[None, :, 1, :])
    leg_len = np.linalg.norm(p1 - p0, axis=-1)[:, None]
    wall_len = np.linalg.norm(walls[:, 1] - walls[:, 0], axis=-1)[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        s_tol = GEOMETRY_TOL_M / leg_len
        t_tol = GEOMETRY_TOL_M / wall_len
        hit = (s > s_tol) & (s < 1.0 - s_tol) & (t >= -t_tol) & (t <= 1.0 + t_tol)
    if exclude is not None:
        rows = np.repeat(np.arange(n), exclude.shape[1])
        cols = exclude.ravel()
        keep = cols >= 0
        hit[rows[keep], cols[keep]] = False
    return hit.any(axis=1)


def _wall_sequences(n_walls: int, order: int) -> np.ndarray:
    """All (C, order) sequences of wall indices without the same wall twice in a row."""
    seqs = np.arange(n_walls)[:, None]
    for _ in range(order - 1):
        last = seqs[:, -1]
        nxt = np.tile(np.arange(n_walls), len(seqs))
        rep = np.repeat(seqs, n_walls, axis=0)
        ok = nxt != np.repeat(last, n_walls)
        seqs = np.concatenate([rep[ok], nxt[ok, None]], axis=1)
    return seqs


# ---------------------------------------------------------------------------------------
# path finders
# ---------------------------------------------------------------------------------------


def _los_path(walls: np.ndarray, tx: np.ndarray, rx: np.ndarray, lam: float) -> Paths:
    d = float(np.linalg.norm(rx - tx))
    if d <= GEOMETRY_TOL_M or _blocked(tx[None], rx[None], walls)[0]:
        return Paths.empty()
    return _make_paths(
        "los",
        order=np.zeros(1),
        length_m=np.array([d]),
        first_xy=rx[None],
        last_xy=tx[None],
        tx=tx,
        rx=rx,
        gain=np.array([lam / (4.0 * np.pi * d)]),  # Friis
        interactions=[np.zeros((0, 2))],
        wall_index=[()],
    )


def _specular_paths(
    walls: np.ndarray,
    bounce_factor: np.ndarray,
    tx: np.ndarray,
    rx: np.ndarray,
    order: int,
    lam: float,
) -> Paths:
    """Image-method reflections of exactly ``order`` bounces.

    The image of TX is mirrored across each wall of a sequence in turn; from RX the path is
    traced back toward the last image, intersecting each wall in reverse order. The path
    exists when each intersection lies on its wall segment (half-open, from a inclusive to b
    exclusive, so a wall split into collinear pieces reflects once at the junction) and
    strictly between the two points it joins (which also puts TX and RX on the reflecting
    sides), and when no leg is blocked by another wall.
    """
    n_walls = len(walls)
    if order < 1 or n_walls == 0 or (order > 1 and n_walls < 2):
        return Paths.empty()
    seqs = _wall_sequences(n_walls, order)  # (C, k)
    wa = walls[seqs, 0]  # (C, k, 2)
    wb = walls[seqs, 1]

    images = np.empty((*seqs.shape, 2))
    img = np.broadcast_to(tx, (len(seqs), 2))
    for m in range(order):
        img = _mirror(img, wa[:, m], wb[:, m])
        images[:, m] = img

    points = np.empty_like(images)
    valid = np.ones(len(seqs), dtype=bool)
    q = np.broadcast_to(rx, (len(seqs), 2)).copy()
    for m in range(order - 1, -1, -1):
        s, t = _line_params(q, images[:, m], wa[:, m], wb[:, m])
        seg = np.linalg.norm(images[:, m] - q, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            s_tol = GEOMETRY_TOL_M / seg
            # half-open [a, b): a point exactly at the junction of two collinear segments
            # (a wall split by a change of material) belongs to exactly one of them
            valid &= (t >= 0.0) & (t < 1.0) & (s > s_tol) & (s < 1.0 - s_tol)
        q = q + np.nan_to_num(s)[:, None] * (images[:, m] - q)
        points[:, m] = q
    seqs, points = seqs[valid], points[valid]
    if len(seqs) == 0:
        return Paths.empty()

    # legs: tx -> p_0 -> ... -> p_{k-1} -> rx; each may not be blocked by other walls
    nodes = np.concatenate(
        [np.broadcast_to(tx, (len(seqs), 1, 2)), points, np.broadcast_to(rx, (len(seqs), 1, 2))],
        axis=1,
    )
    none = np.full((len(seqs), 1), -1)
    blocked = np.zeros(len(seqs), dtype=bool)
    for j in range(order + 1):
        start_wall = seqs[:, j - 1 : j] if j > 0 else none
        end_wall = seqs[:, j : j + 1] if j < order else none
        excl = np.concatenate([start_wall, end_wall], axis=1)
        blocked |= _blocked(nodes[:, j], nodes[:, j + 1], walls, excl)
    seqs, points, nodes = seqs[~blocked], points[~blocked], nodes[~blocked]
    if len(seqs) == 0:
        return Paths.empty()

    length = np.linalg.norm(np.diff(nodes, axis=1), axis=-1).sum(axis=1)
    gain = lam / (4.0 * np.pi * length) * np.prod(bounce_factor[seqs], axis=1)
    return _make_paths(
        "reflection",
        order=np.full(len(seqs), order),
        length_m=length,
        first_xy=points[:, 0],
        last_xy=points[:, -1],
        tx=tx,
        rx=rx,
        gain=gain,
        interactions=list(points),
        wall_index=[tuple(s) for s in seqs],
    )


def _bistatic_amplitude(rcs_m2: np.ndarray, r_tx: np.ndarray, r_rx: np.ndarray, lam: float):
    """Bistatic radar equation as an amplitude: √σ λ / ((4π)^{3/2} R_tx R_rx)."""
    return np.sqrt(rcs_m2) * lam / ((4.0 * np.pi) ** 1.5 * r_tx * r_rx)


def _scatterer_paths(
    scenario: Scenario, walls: np.ndarray, tx: np.ndarray, rx: np.ndarray, lam: float
) -> Paths:
    pos = scenario.scatterer_positions()
    if len(pos) == 0:
        return Paths.empty()
    names = np.array([s.name for s in scenario.scatterers])
    rcs = np.array([s.rcs_m2 for s in scenario.scatterers])
    r_tx = np.linalg.norm(pos - tx, axis=1)
    r_rx = np.linalg.norm(pos - rx, axis=1)
    ok = (r_tx > GEOMETRY_TOL_M) & (r_rx > GEOMETRY_TOL_M)
    ok &= ~_blocked(np.broadcast_to(tx, pos.shape), pos, walls)
    ok &= ~_blocked(pos, np.broadcast_to(rx, pos.shape), walls)
    if not ok.any():
        return Paths.empty()
    pos, names, rcs, r_tx, r_rx = pos[ok], names[ok], rcs[ok], r_tx[ok], r_rx[ok]
    return _single_bounce_paths(
        "scatterer",
        pos,
        r_tx,
        r_rx,
        tx,
        rx,
        gain=_bistatic_amplitude(rcs, r_tx, r_rx, lam),
        wall_index=[()] * len(pos),
        scatterer=list(names),
    )


def _diffuse_patches(
    scenario: Scenario, patch_m: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Patch centres (N,2), wall index (N,), area (N,) m² and roughness phase (N,) rad.

    Each wall of scattering coefficient S > 0 is cut into ceil(L / patch_m) equal patches.
    The phases are drawn per wall from a generator seeded with (seed, wall index), so they
    depend only on the seed and the wall, not on TX/RX positions or other walls.
    """
    centres, wall_idx, area, phase = [], [], [], []
    for w, wall in enumerate(scenario.walls):  # per wall, not per sample
        if scenario.material_of(w).scattering <= 0.0:
            continue
        a = np.asarray(wall.a, dtype=float)
        b = np.asarray(wall.b, dtype=float)
        length = wall.length_m
        n = max(1, int(np.ceil(length / patch_m - 1e-9)))
        frac = (np.arange(n) + 0.5) / n
        centres.append(a + frac[:, None] * (b - a))
        wall_idx.append(np.full(n, w))
        area.append(np.full(n, (length / n) * patch_m))
        rng = np.random.default_rng([seed, w])
        phase.append(rng.uniform(0.0, 2.0 * np.pi, n))
    if not centres:
        return np.zeros((0, 2)), np.zeros(0, dtype=int), np.zeros(0), np.zeros(0)
    return (
        np.concatenate(centres),
        np.concatenate(wall_idx),
        np.concatenate(area),
        np.concatenate(phase),
    )


def _diffuse_paths(
    scenario: Scenario,
    walls: np.ndarray,
    tx: np.ndarray,
    rx: np.ndarray,
    lam: float,
    patch_m: float,
    seed: int,
) -> Paths:
    centres, widx, area, phase = _diffuse_patches(scenario, patch_m, seed)
    if len(centres) == 0:
        return Paths.empty()
    wa = walls[widx, 0]
    e = walls[widx, 1] - wa
    e_len = np.linalg.norm(e, axis=1)
    normal = np.stack([-e[:, 1], e[:, 0]], axis=1) / e_len[:, None]
    side_tx = np.sum((tx - wa) * normal, axis=1)  # signed distances from the wall line
    side_rx = np.sum((rx - wa) * normal, axis=1)
    to_tx = tx - centres
    to_rx = rx - centres
    d_tx = np.linalg.norm(to_tx, axis=1)
    d_rx = np.linalg.norm(to_rx, axis=1)
    ok = (side_tx * side_rx > 0.0) & (np.abs(side_tx) > GEOMETRY_TOL_M)
    ok &= np.abs(side_rx) > GEOMETRY_TOL_M
    excl = widx[:, None]
    ok &= ~_blocked(np.broadcast_to(tx, centres.shape), centres, walls, excl)
    ok &= ~_blocked(centres, np.broadcast_to(rx, centres.shape), walls, excl)
    if not ok.any():
        return Paths.empty()
    centres, widx, area, phase = centres[ok], widx[ok], area[ok], phase[ok]
    d_tx, d_rx, side_tx, side_rx = d_tx[ok], d_rx[ok], side_tx[ok], side_rx[ok]
    cos_in = np.abs(side_tx) / d_tx
    cos_out = np.abs(side_rx) / d_rx
    mats = [scenario.material_of(int(w)) for w in range(len(scenario.walls))]
    s_coef = np.array([m.scattering for m in mats])[widx]
    gamma = np.array([m.reflection_amplitude for m in mats])[widx]
    rcs = 4.0 * s_coef**2 * gamma**2 * area * cos_in * cos_out  # Lambertian patch RCS
    gain = _bistatic_amplitude(rcs, d_tx, d_rx, lam) * np.exp(1j * phase)
    return _single_bounce_paths(
        "diffuse", centres, d_tx, d_rx, tx, rx, gain=gain, wall_index=[(int(w),) for w in widx]
    )


def trace_paths(
    scenario: Scenario,
    tx_xy_m: Any,
    rx_xy_m: Any,
    *,
    carrier_hz: float,
    max_reflection_order: int = 2,
    include_diffuse: bool = True,
    diffuse_patch_m: float = 0.5,
    seed: int = 0,
) -> Paths:
    """All propagation paths from TX to RX in ``scenario`` (see the module docstring).

    Works for the bistatic case in general; the monostatic cart of the mapping paper is the
    special case of TX and RX 0.6 m apart. Co-located TX and RX have no LOS path.
    Deterministic: the same inputs and ``seed`` give identical paths.

    Returns LOS, then reflections by increasing order, then point scatterers, then diffuse
    patches.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    tx = _as_point("tx_xy_m", tx_xy_m)
    rx = _as_point("rx_xy_m", rx_xy_m)
    lam = wavelength_m(carrier_hz)
    if isinstance(max_reflection_order, bool) or not isinstance(
        max_reflection_order, int | np.integer
    ):
        raise TypeError(
            f"max_reflection_order must be an int, got {type(max_reflection_order).__name__}"
        )
    if not 0 <= max_reflection_order <= MAX_REFLECTION_ORDER:
        raise ValueError(
            f"max_reflection_order must be in 0..{MAX_REFLECTION_ORDER}, got {max_reflection_order}"
        )
    patch_m = _positive_finite("diffuse_patch_m", diffuse_patch_m)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")

    walls = scenario.walls_array()
    mats = [scenario.material_of(w) for w in range(len(scenario.walls))]
    bounce = np.array(
        [-m.reflection_amplitude * np.sqrt(1.0 - m.scattering**2) for m in mats], dtype=float
    )
    parts = [_los_path(walls, tx, rx, lam)]
    for k in range(1, max_reflection_order + 1):
        parts.append(_specular_paths(walls, bounce, tx, rx, k, lam))
    parts.append(_scatterer_paths(scenario, walls, tx, rx, lam))
    if include_diffuse:
        parts.append(_diffuse_paths(scenario, walls, tx, rx, lam, patch_m, int(seed)))
    return Paths.concatenate(parts)


# ---------------------------------------------------------------------------------------
# antennas and the frequency response
# ---------------------------------------------------------------------------------------


def _headings(tx_heading_deg: Any, rx_heading_deg: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    tx_h = np.asarray(tx_heading_deg, dtype=float)
    rx_h = np.asarray(rx_heading_deg, dtype=float)
    for name, h in (("tx_heading_deg", tx_h), ("rx_heading_deg", rx_h)):
        if h.ndim > 1:
            raise ValueError(f"{name} must be a scalar or a 1-D array (D,), got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError(f"{name} must be finite")
    scalar = tx_h.ndim == 0 and rx_h.ndim == 0
    if tx_h.ndim == 1 and rx_h.ndim == 1 and tx_h.shape != rx_h.shape:
        raise ValueError(
            f"tx_heading_deg and rx_heading_deg must have the same length, got "
            f"{tx_h.shape[0]} and {rx_h.shape[0]}"
        )
    tx_h, rx_h = np.broadcast_arrays(np.atleast_1d(tx_h), np.atleast_1d(rx_h))
    return tx_h, rx_h, scalar


def _takes_elevation(field: FieldPattern) -> bool:
    """Whether ``field`` accepts a second (elevation) argument (remembered per callable: a
    signature costs 0.1 ms, and every capture of a scan asks again for the same horns)."""
    try:
        return _binds_two_arguments(field)
    except TypeError:  # an unhashable callable
        return _binds_two_arguments.__wrapped__(field)


@functools.lru_cache(maxsize=256)
def _binds_two_arguments(field: FieldPattern) -> bool:
    try:
        inspect.signature(field).bind(0.0, 0.0)
    except (TypeError, ValueError):
        return False
    return True


def _evaluate_field(
    name: str, field: FieldPattern, local_deg: np.ndarray, elevation_deg: np.ndarray | None = None
) -> np.ndarray:
    if not callable(field):
        raise TypeError(f"{name} must be a callable pattern(theta_deg) -> complex field")
    flat = local_deg.ravel()
    if elevation_deg is not None and _takes_elevation(field):
        el = np.broadcast_to(elevation_deg, local_deg.shape).ravel()
        out = np.asarray(field(flat, el), dtype=complex)
    else:
        out = np.asarray(field(flat), dtype=complex)
    if out.shape != flat.shape:
        try:
            out = np.broadcast_to(out, flat.shape)
        except ValueError:
            raise ValueError(
                f"{name} returned shape {out.shape} for {flat.shape[0]} angles; expected one "
                "complex field value per angle"
            ) from None
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} returned non-finite field values")
    return out.reshape(local_deg.shape)


def path_amplitudes(
    paths: Paths,
    *,
    tx_field: FieldPattern,
    rx_field: FieldPattern,
    tx_heading_deg: Any,
    rx_heading_deg: Any,
) -> np.ndarray:
    """a_p g_tx(φ^D_p − ψ_tx, θ^D_p) g_rx(φ^A_p − ψ_rx, θ^A_p): (P,), or (D, P) for D headings.

    θ^D, θ^A are the paths' elevations (``zod_deg``, ``zoa_deg``; antennas have horizontal
    boresights). When every path is horizontal (the 2-D image method) the patterns are
    called with the azimuth only, exactly as in 2-D.
    """
    if not isinstance(paths, Paths):
        raise TypeError(f"paths must be Paths, got {type(paths).__name__}")
    tx_h, rx_h, scalar = _headings(tx_heading_deg, rx_heading_deg)
    local_tx = wrap_deg(paths.aod_deg[None, :] - tx_h[:, None])
    local_rx = wrap_deg(paths.aoa_deg[None, :] - rx_h[:, None])
    local_tx = np.asarray(local_tx).reshape(len(tx_h), len(paths))
    local_rx = np.asarray(local_rx).reshape(len(rx_h), len(paths))
    three_d = bool(np.any(paths.zod_deg != 0.0) or np.any(paths.zoa_deg != 0.0))
    el_tx = paths.zod_deg[None, :] if three_d else None
    el_rx = paths.zoa_deg[None, :] if three_d else None
    w = (
        paths.gain[None, :]
        * _evaluate_field("tx_field", tx_field, local_tx, el_tx)
        * _evaluate_field("rx_field", rx_field, local_rx, el_rx)
    )
    return w[0] if scalar else w


def frequency_response(
    paths: Paths,
    freqs_hz: Any,
    *,
    tx_field: FieldPattern,
    rx_field: FieldPattern,
    tx_heading_deg: Any,
    rx_heading_deg: Any,
) -> np.ndarray:
    """Channel frequency response H(f) between two rotated antennas.

    H(f) = Σ_p a_p g_tx(φ^D_p − ψ_tx) g_rx(φ^A_p − ψ_rx) exp(−j2π f τ_p), with ``freqs_hz``
    absolute RF frequencies (e.g. 28e9 + subcarrier offsets) and field patterns taking local
    azimuths in degrees (boresight 0, counterclockwise, wrapped to (−180, 180]).

    Scalar headings give shape (F,); headings of shape (D,) (either or both) give (D, F), one
    row per scan direction, computed as one matrix product per block of paths.
    """
    f = np.asarray(freqs_hz, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"freqs_hz must be a non-empty 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)) or np.any(f <= 0.0):
        raise ValueError("freqs_hz must be finite absolute RF frequencies > 0 Hz")
    w = path_amplitudes(
        paths,
        tx_field=tx_field,
        rx_field=rx_field,
        tx_heading_deg=tx_heading_deg,
        rx_heading_deg=rx_heading_deg,
    )
    scalar = w.ndim == 1
    w = np.atleast_2d(w)
    h = np.zeros((w.shape[0], f.size), dtype=complex)
    block = max(1, _MAX_BLOCK_ELEMENTS // f.size)
    for start in range(0, len(paths), block):
        tau = paths.delay_s[start : start + block]
        steering = np.exp(-2j * np.pi * np.outer(tau, f))  # (block, F)
        h += w[:, start : start + block] @ steering
    return h[0] if scalar else h


def received_power_dbm(
    paths: Paths,
    *,
    tx_power_dbm: float,
    tx_field: FieldPattern,
    rx_field: FieldPattern,
    tx_heading_deg: Any,
    rx_heading_deg: Any,
) -> Any:
    """Received power as the sum of path powers, P_tx + 10 log10 Σ_p |a_p g_tx g_rx|².

    This is the band-averaged |H(f)|² when the paths are resolvable (delays further apart than
    1/B), i.e. the power a wideband receiver collects, without the fading of a single tone.
    A float for scalar headings, an array (D,) for D headings; −inf with no paths.
    """
    p_tx = float(tx_power_dbm)
    if not np.isfinite(p_tx):
        raise ValueError(f"tx_power_dbm must be finite, got {tx_power_dbm!r}")
    w = path_amplitudes(
        paths,
        tx_field=tx_field,
        rx_field=rx_field,
        tx_heading_deg=tx_heading_deg,
        rx_heading_deg=rx_heading_deg,
    )
    with np.errstate(divide="ignore"):
        p = 10.0 * np.log10(np.sum(np.abs(w) ** 2, axis=-1)) + p_tx
    return float(p) if np.ndim(p) == 0 else p
