"""The bistatic SLAM system's phased-array beams: ULA array factor, patch element, DFT codebook.

Hardware (angle-based-slam-5g-mmwave, sec. III-B): the mmPSA-1808 is a linear array of eight
elements, 6.3 mm = 0.588 lambda apart at 28 GHz, one RF chain, a 6-bit phase shifter per
element (Delta psi = 360/64 = 5.625 deg). Four elements are switched on to form wide beams.

Array convention
----------------
Like the paper, ``theta_deg`` in this module is measured from the array axis, so 90 deg is
broadside, and counterclockwise (the paper's eq. (1) adds the array orientation to it to get a
global azimuth). Element ``n`` (``n = 0 .. n_elements-1``) sits at ``x_n = n d`` along the
axis direction theta = 0. A far-field direction at angle theta from the axis is reached from
element ``n`` by a path ``n d cos(theta)`` shorter than from element 0, so with the
``exp(+j omega t)`` convention element ``n`` leads by ``2 pi n d cos(theta) / lambda``. The
azimuth-cut array factor is therefore (the same for transmit and, by reciprocity, receive)

    F(theta) = sum_n c_n exp(+j 2 pi (d / lambda) n cos(theta)),

where ``c_n`` is the complex multiplier that phase shifter ``n`` applies (``weights(b)``).

Codebook and its sign
---------------------
The paper writes the beta-th DFT codebook vector as w = [1, e^{-j beta dpsi}, ...,
e^{-j (N-1) beta dpsi}] in the steering-vector notation g = a^H(theta) w (mobile sensing
paper, eq. (6)), and prints the codebook matrix with the conjugate phases e^{+j 8 b n dpsi}:
the physical multipliers are c = conj(w), i.e. phase shifter ``n`` of beam ``b`` advances the
signal by ``code_n * dpsi`` with ``code_n = (n * index_step * b) mod 2**phase_bits``. The beam
then points where the progressive phase is cancelled by the geometry,

    2 pi d cos(theta_b) = -psi_b,   psi_b = index_step * b * dpsi wrapped to (-180, 180] deg.

This is the sign that reproduces the paper: eq. (8) orders the RSRP matrix columns as beams
5, 6, 7, 0, 1, 2, 3, 4, and (7) lists the sorted angle dictionary 50.4, 64.8, 77.7, 90, 102.3,
115.2, 129.6, 148.3 deg, so beam 0 is broadside (90), beams 1-4 step towards 180 deg (102.3,
115.2, 129.6, 148.3) and beams 5-7 come back from the theta = 0 side (50.4, 64.8, 77.7).
Beam 4 (psi = 180 deg) is the ambiguous one: its codes alternate 0, 32, 0, 32, so its pattern
has two equal lobes, at 148.25 deg and at 31.75 deg (cos theta = -/+ 0.850); the wrap of
psi_b to (-180, 180] picks 148.25, which is the paper's choice.

Local frame (``instruments.antennas``): local angle 0 is broadside, counterclockwise
positive, and ``theta_array = 90 + theta_local``. So the axis direction (theta = 0, where the
higher-numbered elements are) is at local -90 deg, to the right of an observer looking out
along the boresight; beam 5 (50.4 deg) points to local -39.6 deg.

Elevation
---------
The array axis and the broadside normal are horizontal. A direction at array angle theta and
elevation e (deg, positive up; ``elevation_deg``, optional everywhere, None = the azimuth
cut) has direction cosine ``u = cos(e) cos(theta)`` on the axis, which replaces
``cos(theta)`` in the array factor and the phase centre, and ``cos(alpha) = cos(e) sin(theta)``
on the broadside normal, the angle the rotationally symmetric element pattern depends on.

Gain normalisation
------------------
Weights carry unit total power (sum |c_n|^2 = 1). Each element has the embedded pattern of
:func:`element_pattern`, whose square is its power gain over isotropic, so the beam's power
gain is ``G(theta) = G_e(theta) |F(theta)|^2`` (``G_e`` times N at the peak for N active
elements): the standard embedded-element model, mutual coupling folded into ``G_e``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from instruments.antennas import as_angles_deg, wrap_angle_deg
from instruments.checks import integer

__all__ = [
    "ArrayBeam",
    "DftCodebook",
    "array_to_local_deg",
    "element_pattern",
    "element_peak_gain_dbi",
    "local_to_array_deg",
    "ula_array_factor",
]

#: Default patch element: power pattern cos(angle from broadside)**1, back-lobe floor -20 dB.
DEFAULT_ELEMENT_EXPONENT_Q = 1.0
DEFAULT_ELEMENT_BACKLOBE_FLOOR_DB = -20.0
#: Largest phase-shifter resolution accepted (more bits than any real shifter has).
_MAX_PHASE_BITS = 16
#: Angular grid resolution used to locate main-lobe peaks of the full beam pattern.
_PEAK_SEARCH_POINTS = 20001


def local_to_array_deg(theta_local_deg: ArrayLike) -> np.ndarray:
    """Local angle (0 = broadside, CCW) to the paper's array angle (from the axis, 90 = broadside).

    ``theta_array = 90 + theta_local``, wrapped to (-180, 180]; the back half-plane maps to
    negative array angles.
    """
    return wrap_angle_deg(90.0 + wrap_angle_deg(theta_local_deg))


def array_to_local_deg(theta_array_deg: ArrayLike) -> np.ndarray:
    """Inverse of :func:`local_to_array_deg`: ``theta_local = theta_array - 90``, wrapped."""
    return wrap_angle_deg(as_angles_deg(theta_array_deg, "theta_array_deg") - 90.0)


def _check_spacing_wl(spacing_wl: object) -> float:
    if isinstance(spacing_wl, bool) or not isinstance(
        spacing_wl, int | float | np.integer | np.floating
    ):
        raise TypeError(f"spacing_wl must be a real number of wavelengths, got {spacing_wl!r}")
    d = float(spacing_wl)
    if not (math.isfinite(d) and d > 0.0):
        raise ValueError(f"spacing_wl must be a positive, finite number of wavelengths, got {d}")
    return d


def ula_array_factor(weights: np.ndarray, spacing_wl: float, theta_deg: ArrayLike) -> np.ndarray:
    """Complex array factor F(theta) = sum_n w_n exp(+j 2 pi d n cos theta) of a ULA.

    ``weights[n]`` is the complex multiplier of element ``n`` at ``x_n = n * spacing_wl``
    wavelengths along the array axis; ``theta_deg`` is measured from that axis (90 deg =
    broadside), any shape. The phase reference is element 0. Uniform unit weights give
    ``|F| = |sin(N x / 2) / sin(x / 2)|`` with ``x = 2 pi d cos(theta)``.
    """
    w = np.asarray(weights)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {w.shape}")
    if not (np.issubdtype(w.dtype, np.number) and not np.issubdtype(w.dtype, np.bool_)):
        raise TypeError(f"weights must be numeric (complex), got dtype {w.dtype}")
    d = _check_spacing_wl(spacing_wl)
    theta = as_angles_deg(theta_deg)
    n = np.arange(w.size)
    phase = 2.0 * np.pi * d * np.cos(np.deg2rad(theta))[..., np.newaxis] * n
    return np.exp(1j * phase) @ w.astype(complex)


def _check_element_params(exponent_q: float, backlobe_floor_db: float) -> tuple[float, float]:
    for name, value in (("exponent_q", exponent_q), ("backlobe_floor_db", backlobe_floor_db)):
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise TypeError(f"{name} must be a real number, got {value!r}")
    q = float(exponent_q)
    floor_db = float(backlobe_floor_db)
    if not (math.isfinite(q) and q > 0.0):
        raise ValueError(f"exponent_q must be a positive, finite number, got {exponent_q!r}")
    if not (math.isfinite(floor_db) and floor_db < 0.0):
        raise ValueError(
            f"backlobe_floor_db is relative to the peak and must be negative, got "
            f"{backlobe_floor_db!r}"
        )
    return q, floor_db


def element_peak_gain_dbi(
    exponent_q: float = DEFAULT_ELEMENT_EXPONENT_Q,
    backlobe_floor_db: float = DEFAULT_ELEMENT_BACKLOBE_FLOOR_DB,
) -> float:
    """Peak directivity of the patch-element model of :func:`element_pattern`, in dBi.

    The 3-D power pattern is taken as rotationally symmetric about the broadside normal,
    ``f(alpha) = max(cos(alpha)**q, floor)`` in front (alpha < 90 deg) and ``floor`` behind.
    With ``c = floor**(1/q)`` (the cosine where the floor takes over),

        integral f dOmega = 2 pi [(1 - c**(q+1)) / (q+1) + floor (1 + c)],

    and the peak directivity is 4 pi divided by that (q = 1, floor -20 dB: 5.93 dBi).
    """
    q, floor_db = _check_element_params(exponent_q, backlobe_floor_db)
    floor = 10.0 ** (floor_db / 10.0)
    c = floor ** (1.0 / q)
    integral_over_2pi = (1.0 - c ** (q + 1.0)) / (q + 1.0) + floor * (1.0 + c)
    return 10.0 * math.log10(2.0 / integral_over_2pi)


def element_pattern(
    theta_deg: ArrayLike,
    *,
    elevation_deg: ArrayLike | None = None,
    exponent_q: float = DEFAULT_ELEMENT_EXPONENT_Q,
    backlobe_floor_db: float = DEFAULT_ELEMENT_BACKLOBE_FLOOR_DB,
) -> np.ndarray:
    """Real amplitude pattern of one patch element; its square is the power gain over isotropic.

    ``theta_deg`` is the array angle (from the axis, 90 = broadside, any shape). With ``alpha``
    the angle from broadside, the power pattern is ``G_e0 * max(cos(alpha)**q, floor)`` for
    the front half-plane (``|alpha| < 90``) and ``G_e0 * floor`` behind the ground plane: a
    cos**q patch with a finite front-to-back ratio, so the array has a front and a back.
    ``G_e0`` (:func:`element_peak_gain_dbi`) makes the 3-D pattern integrate to 4 pi. The
    default q = 1 (the "cosine element") has a 120 deg 3 dB beamwidth and 5.93 dBi peak.
    """
    q, floor_db = _check_element_params(exponent_q, backlobe_floor_db)
    alpha_rad = np.deg2rad(wrap_angle_deg(as_angles_deg(theta_deg) - 90.0))
    cos_alpha = np.cos(alpha_rad)
    if elevation_deg is not None:
        cos_alpha = cos_alpha * np.cos(np.deg2rad(as_angles_deg(elevation_deg, "elevation_deg")))
    floor = 10.0 ** (floor_db / 10.0)
    shape = np.maximum(np.clip(cos_alpha, 0.0, None) ** q, floor)
    peak = 10.0 ** (element_peak_gain_dbi(q, floor_db) / 10.0)
    return np.sqrt(peak * shape)


class DftCodebook:
    """The SLAM paper's DFT beam codebook for the mmPSA-1808 (sec. III-B, eqs. (6)-(8)).

    Beam ``b`` (0 .. n_beams-1) uses codebook index ``beta = index_step * b`` and progressive
    phase ``psi_b = beta * dpsi`` with ``dpsi = 360 / 2**phase_bits`` deg. Elements
    ``0 .. active-1`` are enabled (the paper's vector starts with 1 on element 0); the rest are
    switched off. See the module docstring for the geometry and sign convention.

    Parameters beyond the paper's: ``element_exponent_q`` and ``element_backlobe_floor_db``
    of the patch element (:func:`element_pattern`).
    """

    def __init__(
        self,
        n_elements: int = 8,
        active: int = 4,
        phase_bits: int = 6,
        spacing_wl: float = 0.588,
        n_beams: int = 8,
        index_step: int = 8,
        *,
        element_exponent_q: float = DEFAULT_ELEMENT_EXPONENT_Q,
        element_backlobe_floor_db: float = DEFAULT_ELEMENT_BACKLOBE_FLOOR_DB,
    ) -> None:
        self.n_elements = integer("n_elements", n_elements, 1)
        self.active = integer("active", active, 1, self.n_elements)
        self.phase_bits = integer("phase_bits", phase_bits, 1, _MAX_PHASE_BITS)
        self.spacing_wl = _check_spacing_wl(spacing_wl)
        self.n_beams = integer("n_beams", n_beams, 1)
        self.index_step = integer("index_step", index_step, 1)
        if self.n_beams * self.index_step > self.n_codes:
            raise ValueError(
                f"n_beams * index_step = {self.n_beams} * {self.index_step} = "
                f"{self.n_beams * self.index_step} exceeds the {self.n_codes} phase codes of a "
                f"{self.phase_bits}-bit shifter; expected n_beams * index_step <= {self.n_codes}"
            )
        self.element_exponent_q, self.element_backlobe_floor_db = _check_element_params(
            element_exponent_q, element_backlobe_floor_db
        )
        u = -self._progressive_phases_deg() / (360.0 * self.spacing_wl)
        invisible = np.flatnonzero(np.abs(u) > 1.0)
        if invisible.size:
            b = int(invisible[0])
            raise ValueError(
                f"beam {b} (progressive phase {self._progressive_phases_deg()[b]:g} deg) has no "
                f"main lobe in visible space at spacing_wl={self.spacing_wl}: it needs "
                f"|cos(theta)| = {abs(u[b]):.3f} > 1; use a larger spacing or fewer beams"
            )
        self._main_lobe_peaks: np.ndarray | None = None

    # -- codes and weights -------------------------------------------------------------------

    @property
    def n_codes(self) -> int:
        """Number of distinct phase-shifter codes, 2**phase_bits."""
        return 2**self.phase_bits

    @property
    def phase_step_deg(self) -> float:
        """Phase-shifter resolution dpsi = 360 / 2**phase_bits (5.625 deg for 6 bits)."""
        return 360.0 / self.n_codes

    def _check_beam(self, b: object) -> int:
        if not 0 <= integer("beam index", b) < self.n_beams:
            raise ValueError(
                f"beam index {int(b)} is out of range; expected 0..{self.n_beams - 1} "
                f"(n_beams={self.n_beams})"
            )
        return int(b)

    def codebook_index(self, b: int) -> int:
        """DFT codebook index beta = index_step * b of beam ``b``."""
        return self.index_step * self._check_beam(b)

    def enabled_mask(self) -> np.ndarray:
        """Boolean mask of the elements that are switched on (elements 0 .. active-1)."""
        return np.arange(self.n_elements) < self.active

    def phase_codes(self, b: int) -> np.ndarray:
        """Integer phase-shifter codes (0 .. 2**phase_bits - 1) of beam ``b``, one per element.

        ``code_n = (n * beta) mod 2**phase_bits``; the shifter advances the phase by
        ``code_n * dpsi``. Disabled elements get code 0 (see :meth:`enabled_mask`).
        """
        beta = self.codebook_index(b)
        n = np.arange(self.n_elements, dtype=np.int64)
        return np.where(self.enabled_mask(), (n * beta) % self.n_codes, 0)

    def weights(self, b: int) -> np.ndarray:
        """Complex element multipliers c_n = exp(+j code_n dpsi) / sqrt(active) of beam ``b``.

        Exactly on the ``phase_bits`` grid, zero on disabled elements, sum |c_n|^2 = 1. This is
        the conjugate of the paper's codebook vector [1, e^{-j beta dpsi}, ...] (sec. III-B).
        """
        phase_rad = self.phase_codes(b) * (2.0 * np.pi / self.n_codes)
        return np.where(self.enabled_mask(), np.exp(1j * phase_rad), 0.0) / math.sqrt(self.active)

    def _weight_matrix(self) -> np.ndarray:
        """All beams' weights, shape (n_beams, n_elements)."""
        return np.stack([self.weights(b) for b in range(self.n_beams)])

    def _progressive_phases_deg(self) -> np.ndarray:
        beta = self.index_step * np.arange(self.n_beams)
        return wrap_angle_deg(beta * self.phase_step_deg)

    def progressive_phase_deg(self, b: int) -> float:
        """Element-to-element phase psi_b = index_step * b * dpsi, wrapped to (-180, 180] deg."""
        return float(self._progressive_phases_deg()[self._check_beam(b)])

    # -- directions ----------------------------------------------------------------------------

    def directions_deg(self) -> np.ndarray:
        """Array-factor main-lobe direction of each beam, in beam-index order (array angles).

        theta_b = arccos(-psi_b / (2 pi d)): the direction in which the ideal phase
        progression adds coherently (paper eq. (7); for the defaults 90, 102.27, 115.16,
        129.62, 148.25, 50.38, 64.84, 77.73 deg for b = 0..7). Beam 4 has an equal twin lobe
        at 31.75 deg (see the module docstring).
        """
        u = -self._progressive_phases_deg() / (360.0 * self.spacing_wl)
        return np.rad2deg(np.arccos(u))

    def dictionary_deg(self) -> np.ndarray:
        """The angle dictionary Theta of eq. (7): :meth:`directions_deg` sorted ascending."""
        return np.sort(self.directions_deg())

    def dictionary_cell_deg(self) -> float:
        """The widest gap between neighbouring dictionary angles (degrees): the coarsest
        angle step the codebook's beams resolve."""
        return float(np.max(np.diff(self.dictionary_deg())))

    def dictionary_beam_order(self) -> np.ndarray:
        """Beam index of each dictionary entry (eq. (8) column order: 5, 6, 7, 0, 1, 2, 3, 4)."""
        return np.argsort(self.directions_deg(), kind="stable")

    def main_lobe_half_width_u(self) -> float:
        """Half the null-to-null main-lobe width in direction cosine: 1 / (N d) for the N active
        elements at spacing d wavelengths."""
        return 1.0 / (self.active * self.spacing_wl)

    def main_lobe_peaks_deg(self) -> np.ndarray:
        """Peak of each beam's full pattern (element pattern included), in beam-index order.

        Searched on a fine grid (< 0.01 deg) within the array-factor main lobe, between the
        first nulls of an ``active``-element uniform array around :meth:`directions_deg`. The
        element pattern pulls off-broadside beams towards broadside, so these differ from the
        dictionary (defaults: by up to about 2 deg for beams 3 and 5, about 6 deg for beam 4).
        """
        if self._main_lobe_peaks is None:
            u_b = np.cos(np.deg2rad(self.directions_deg()))
            half_width_u = self.main_lobe_half_width_u()
            theta_lo = np.rad2deg(np.arccos(np.minimum(u_b + half_width_u, 1.0)))
            theta_hi = np.rad2deg(np.arccos(np.maximum(u_b - half_width_u, -1.0)))
            frac = np.linspace(0.0, 1.0, _PEAK_SEARCH_POINTS)
            grid = theta_lo[:, None] + (theta_hi - theta_lo)[:, None] * frac
            gain = np.abs(self._patterns(grid)) ** 2
            self._main_lobe_peaks = grid[np.arange(self.n_beams), np.argmax(gain, axis=1)]
        return self._main_lobe_peaks.copy()

    # -- patterns ------------------------------------------------------------------------------

    def _phase_centre(self, theta_deg: np.ndarray) -> np.ndarray:
        """exp(-j 2 pi d n_c cos theta): moves the phase reference to the enabled centroid."""
        centroid = float(np.mean(np.flatnonzero(self.enabled_mask())))
        return np.exp(
            -1j * 2.0 * np.pi * self.spacing_wl * centroid * np.cos(np.deg2rad(theta_deg))
        )

    def _patterns(self, theta_deg: np.ndarray) -> np.ndarray:
        """Full patterns for all beams at once: ``theta_deg`` (n_beams, m) -> (n_beams, m)."""
        n = np.arange(self.n_elements)
        steering = np.exp(
            1j * 2.0 * np.pi * self.spacing_wl * np.cos(np.deg2rad(theta_deg))[..., None] * n
        )
        af = np.einsum("bmn,bn->bm", steering, self._weight_matrix())
        return self._element(theta_deg) * af * self._phase_centre(theta_deg)

    def _element(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        return element_pattern(
            theta_deg,
            elevation_deg=elevation_deg,
            exponent_q=self.element_exponent_q,
            backlobe_floor_db=self.element_backlobe_floor_db,
        )

    def array_factor(self, b: int, theta_deg: ArrayLike) -> np.ndarray:
        """Array factor of beam ``b`` (unit-power weights, phase reference element 0)."""
        return ula_array_factor(self.weights(b), self.spacing_wl, theta_deg)

    def pattern(
        self, b: int, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None
    ) -> np.ndarray:
        """Complex far-field pattern of beam ``b``; ``|pattern|**2`` is the power gain.

        ``pattern = sqrt(G_e(theta)) * F_b(theta) * exp(-j 2 pi d n_c cos theta)``: element
        pattern times array factor, with the phase referred to the centroid ``n_c`` of the
        enabled elements (so a node's position is the beam's phase centre). ``theta_deg`` is
        the array angle (from the axis, 90 = broadside, any real value, any shape);
        ``elevation_deg`` the elevation (module docstring), None for the azimuth cut.
        """
        theta = as_angles_deg(theta_deg)
        if elevation_deg is None:
            return self._element(theta) * self.array_factor(b, theta) * self._phase_centre(theta)
        el = as_angles_deg(elevation_deg, "elevation_deg")
        theta, el = np.broadcast_arrays(theta, el)
        u = np.cos(np.deg2rad(el)) * np.cos(np.deg2rad(theta))  # direction cosine on the axis
        centroid = float(np.mean(np.flatnonzero(self.enabled_mask())))
        n = np.arange(self.n_elements)
        af = np.exp(1j * 2.0 * np.pi * self.spacing_wl * u[..., np.newaxis] * n) @ self.weights(b)
        centre = np.exp(-1j * 2.0 * np.pi * self.spacing_wl * centroid * u)
        return self._element(theta, el) * af * centre

    def gain_dbi(
        self, b: int, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None
    ) -> np.ndarray:
        """Power gain of beam ``b`` in dBi at array angles ``theta_deg`` (and elevations)."""
        power = np.abs(self.pattern(b, theta_deg, elevation_deg)) ** 2
        with np.errstate(divide="ignore"):
            return 10.0 * np.log10(power)

    def beam(self, b: int) -> ArrayBeam:
        """Beam ``b`` as an :class:`instruments.antennas.Antenna` in the local-angle convention."""
        return ArrayBeam(self, self._check_beam(b))

    def __repr__(self) -> str:
        return (
            f"DftCodebook(n_elements={self.n_elements}, active={self.active}, "
            f"phase_bits={self.phase_bits}, spacing_wl={self.spacing_wl}, "
            f"n_beams={self.n_beams}, index_step={self.index_step})"
        )


@dataclass(frozen=True)
class ArrayBeam:
    """One codebook beam seen as an antenna: local angle 0 = broadside, CCW positive.

    ``theta_array = 90 + theta_local`` (module docstring), so this satisfies the
    :class:`instruments.antennas.Antenna` protocol used by the simulator and processing.
    """

    codebook: DftCodebook
    index: int

    @property
    def direction_deg(self) -> float:
        """Dictionary (eq. (7)) direction of this beam as a local angle."""
        return float(array_to_local_deg(self.codebook.directions_deg()[self.index]))

    def field(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Complex field at local angles ``theta_deg``; ``|field|**2`` is the power gain."""
        return self.codebook.pattern(self.index, local_to_array_deg(theta_deg), elevation_deg)

    def gain_linear(
        self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None
    ) -> np.ndarray:
        """Linear power gain over isotropic at local angles ``theta_deg``."""
        return np.abs(self.field(theta_deg, elevation_deg)) ** 2

    def gain_dbi(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Power gain in dBi at local angles ``theta_deg``."""
        return self.codebook.gain_dbi(self.index, local_to_array_deg(theta_deg), elevation_deg)


class CodebookConfig(Protocol):
    """The fields of a phased array's config that fix its codebook, named as
    :class:`DftCodebook`'s parameters (``acquisition.config.PhasedArrayConfig`` has them)."""

    n_elements: int
    active: int
    phase_bits: int
    spacing_wl: float
    n_beams: int
    index_step: int


def codebook_for(cfg: CodebookConfig) -> DftCodebook:
    """The codebook of a phased array's config: what the driver, its simulator and the
    processing all use (instruments sit below acquisition and processing)."""
    return DftCodebook(**{field: getattr(cfg, field) for field in CodebookConfig.__annotations__})
