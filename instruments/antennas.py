"""Azimuth-cut antenna patterns: the monostatic system's horns and the common antenna protocol.

Angle convention
----------------
Every antenna in mmsense is described in its own *local* frame. An antenna's local angle
``theta_deg`` is the azimuth of a direction relative to the antenna's boresight, measured
counterclockwise (seen from above, +90 deg is to the left of an observer looking out along
the boresight), wrapped to (-180, 180]. The simulator converts a global azimuth to a local one
by subtracting the node heading (the global azimuth of the boresight):
``theta_local = wrap(azimuth_global - heading)``.

Patterns are azimuth cuts (the papers treat the 2-D, equal-height case), with an optional
elevation ``elevation_deg`` (0 = the horizontal plane of a horizontal boresight, positive
up) for the 3-D ray-traced world; omitted or None, it is the azimuth cut, unchanged. Each
antenna gives

* ``gain_dbi(theta_deg, elevation_deg=None)``: the power gain over isotropic, in dBi;
* ``field(theta_deg, elevation_deg=None)``: the complex far-field amplitude pattern
  normalised so that ``|field|**2`` is the linear power gain. For a horn it is real and
  non-negative; for a phased-array beam (``instruments.codebook``) it carries the array
  factor's phase.

Horn model
----------
The monostatic mapping paper (mmwave-mobile-sensing-and-mapping, sec. V-D) uses two
PE9851A-20 horns: 20 dBi nominal gain, 17 deg 3 dB beamwidth. Their main lobe is modelled by
the ITU-R style parabolic (Gaussian-in-dB) law

    G(theta) = G0 - 12 (theta / theta_3dB)**2   [dBi],

which is exactly 3 dB down at theta = +/- theta_3dB / 2, clipped below at the side-lobe floor
``G0 + sidelobe_floor_db``. A measured pattern can be loaded from CSV instead
(:meth:`HornAntenna.from_csv`).

In elevation the same law applies separably (ITU-R F.1336-style elliptical main lobe),

    G(theta, e) = G0 - 12 (theta / theta_3dB)**2 - 12 (e / e_3dB)**2   [dBi],

clipped at the same floor, with e_3dB the elevation (E-plane) beamwidth, by default equal
to the azimuth one: the paper gives one 17 deg beamwidth, and 20 dBi is the gain of a
pencil beam of 17 deg x 17 deg (41253 / 17**2 = 21.5 dBi at 70 % efficiency). A measured
(azimuth) table gets the elevation term subtracted from its azimuth cut.

Two-way pattern
---------------
The monostatic range-angle processing uses the combined TX-RX pattern of the paper's
eq. (7), g(phi) = g_RX(phi) g_TX(phi), as :func:`combined_pattern`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from instruments.checks import finite, finite_array

__all__ = [
    "Antenna",
    "AntennaPatternError",
    "HornAntenna",
    "as_angles_deg",
    "combined_pattern",
    "horn_pair_field",
    "wrap_angle_deg",
]

#: Parabolic main-lobe constant: G = G0 - 12 (theta/theta_3dB)^2 is -3 dB at theta_3dB/2.
_PARABOLIC_MAIN_LOBE_DB = 12.0
#: A relative pattern (``gain_dbi`` given to from_csv) must peak this close to 0 dB.
_RELATIVE_PEAK_TOLERANCE_DB = 1.0


@runtime_checkable
class Antenna(Protocol):
    """Anything with an azimuth pattern in the local-angle convention of this module."""

    def field(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Complex amplitude pattern; ``|field|**2`` is the linear power gain over isotropic."""
        ...

    def gain_dbi(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Power gain over isotropic in dBi."""
        ...


class AntennaPatternError(ValueError):
    """A measured pattern file is unusable; the message names the file (and line)."""

    def __init__(self, path: str | Path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


def as_angles_deg(theta_deg: ArrayLike, name: str = "theta_deg") -> np.ndarray:
    """Return ``theta_deg`` as a float array, rejecting non-real and non-finite values
    (:class:`instruments.checks.InvalidArgument`, both a ``TypeError`` and a ``ValueError``)."""
    return finite_array(name, theta_deg, "deg")


def wrap_angle_deg(theta_deg: ArrayLike) -> np.ndarray:
    """Wrap angles to (-180, 180] degrees."""
    arr = as_angles_deg(theta_deg)
    wrapped = np.mod(arr + 180.0, 360.0) - 180.0  # [-180, 180)
    return np.where(wrapped == -180.0, 180.0, wrapped)


class HornAntenna:
    """A horn antenna: parabolic-in-dB main lobe over a side-lobe floor, or a measured table.

    Parameters
    ----------
    gain_dbi:
        Boresight (peak) gain G0 in dBi. PE9851A-20: 20 dBi.
    beamwidth_3db_deg:
        Full 3 dB beamwidth theta_3dB in degrees, in (0, 360). PE9851A-20: 17 deg.
    sidelobe_floor_db:
        Floor of the pattern relative to the peak (negative): the gain never drops below
        ``gain_dbi + sidelobe_floor_db``. Default -30 dB.
    elevation_beamwidth_3db_deg:
        Full 3 dB beamwidth in elevation, in (0, 360); None (default) = ``beamwidth_3db_deg``.
    """

    def __init__(
        self,
        gain_dbi: float = 20.0,
        beamwidth_3db_deg: float = 17.0,
        sidelobe_floor_db: float = -30.0,
        elevation_beamwidth_3db_deg: float | None = None,
    ) -> None:
        self.peak_gain_dbi = finite("gain_dbi", gain_dbi, "dBi")
        bw = finite("beamwidth_3db_deg", beamwidth_3db_deg, "degrees")
        if not 0.0 < bw < 360.0:
            raise ValueError(f"beamwidth_3db_deg must be in (0, 360) degrees, got {bw}")
        floor = finite("sidelobe_floor_db", sidelobe_floor_db, "dB")
        if floor >= 0.0:
            raise ValueError(
                f"sidelobe_floor_db is relative to the peak and must be negative, got {floor}"
            )
        self._beamwidth_3db_deg = bw
        self.sidelobe_floor_db = floor
        ebw = bw
        if elevation_beamwidth_3db_deg is not None:
            ebw = finite("elevation_beamwidth_3db_deg", elevation_beamwidth_3db_deg, "degrees")
            if not 0.0 < ebw < 360.0:
                raise ValueError(
                    f"elevation_beamwidth_3db_deg must be in (0, 360) degrees, got {ebw}"
                )
        #: Full 3 dB beamwidth in elevation, degrees.
        self.elevation_beamwidth_3db_deg = ebw
        #: Measured table (angles wrapped to (-180, 180], gains in dBi), or None for the model.
        self._table: tuple[np.ndarray, np.ndarray] | None = None
        #: The CSV file a measured pattern came from, or None.
        self.source: str | None = None

    # -- pattern -----------------------------------------------------------------------------

    def gain_dbi(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Power gain in dBi at local angles ``theta_deg`` (any shape; wrapped to (-180, 180]).

        ``elevation_deg`` (broadcast against ``theta_deg``) adds the elevation taper of the
        module docstring; None is the azimuth cut.
        """
        theta = wrap_angle_deg(theta_deg)
        if self._table is not None:
            angles, gains = self._table
            # Linear interpolation in dB on the circle: np.interp's period wraps the table.
            azimuth_cut = np.interp(theta, angles, gains, period=360.0)
            if elevation_deg is None:
                return azimuth_cut
            floor = gains.min()
        else:
            azimuth_cut = (
                self.peak_gain_dbi
                - _PARABOLIC_MAIN_LOBE_DB * (theta / self._beamwidth_3db_deg) ** 2
            )
            floor = self.peak_gain_dbi + self.sidelobe_floor_db
            if elevation_deg is None:
                return np.maximum(azimuth_cut, floor)
        el = as_angles_deg(elevation_deg, "elevation_deg")
        taper = _PARABOLIC_MAIN_LOBE_DB * (el / self.elevation_beamwidth_3db_deg) ** 2
        return np.maximum(azimuth_cut - taper, floor)

    def gain_linear(
        self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None
    ) -> np.ndarray:
        """Linear power gain over isotropic."""
        return 10.0 ** (self.gain_dbi(theta_deg, elevation_deg) / 10.0)

    def field(self, theta_deg: ArrayLike, elevation_deg: ArrayLike | None = None) -> np.ndarray:
        """Real, non-negative amplitude pattern sqrt(G(theta, e)) (a horn has no phase steering)."""
        return np.sqrt(self.gain_linear(theta_deg, elevation_deg))

    def floor_sector(self) -> tuple[float, float, float] | None:
        """(azimuth half-width deg, elevation half-width deg, floor dBi) of the model's main
        lobe: the gain is above its side-lobe floor G0 + sidelobe_floor_db only inside the
        ellipse (theta / a)**2 + (e / b)**2 < 1, a = theta_3dB sqrt(-floor_db / 12) and b the
        same of the elevation beamwidth (where the parabolic law of the module docstring
        meets the floor), and is the floor everywhere else. None for a measured table (it may
        touch its floor anywhere) and for a main lobe wider than the circle."""
        if self._table is not None:
            return None
        depth = math.sqrt(-self.sidelobe_floor_db / _PARABOLIC_MAIN_LOBE_DB)
        azimuth_deg = self._beamwidth_3db_deg * depth
        if azimuth_deg >= 180.0:
            return None
        elevation_deg = self.elevation_beamwidth_3db_deg * depth
        return azimuth_deg, elevation_deg, self.peak_gain_dbi + self.sidelobe_floor_db

    @property
    def beamwidth_3db_deg(self) -> float:
        """Full 3 dB beamwidth in degrees (measured from the table for a loaded pattern)."""
        return self._beamwidth_3db_deg

    def __repr__(self) -> str:
        kind = f"from_csv({self.source!r})" if self.source else "parabolic"
        return (
            f"HornAntenna({kind}, gain_dbi={self.peak_gain_dbi:.2f}, "
            f"beamwidth_3db_deg={self._beamwidth_3db_deg:.2f}, "
            f"sidelobe_floor_db={self.sidelobe_floor_db:.2f})"
        )

    # -- measured patterns -------------------------------------------------------------------

    @classmethod
    def from_csv(cls, path: str | Path, *, gain_dbi: float | None = None) -> HornAntenna:
        """Load a measured azimuth pattern from a CSV file with header ``angle_deg,gain_db``.

        ``angle_deg`` must be strictly increasing (no duplicates) and span less than 360 deg
        (a final row exactly 360 deg after the first, repeating the same direction, is dropped
        if its gain agrees within 0.1 dB). Lines starting with ``#`` and blank lines are
        ignored; extra columns are ignored.

        If ``gain_dbi`` is None the ``gain_db`` column is absolute gain in dBi. Otherwise the
        column is relative to the peak (it must peak within 1 dB of 0 dB) and the pattern is
        shifted so that its peak is exactly ``gain_dbi``.

        Between samples, and across any unmeasured gap (periodically, through +/-180 deg), the
        gain is interpolated linearly in dB. The 3 dB beamwidth is measured on that
        interpolant; the side-lobe floor is the lowest measured value relative to the peak.
        """
        angles, gains = _read_pattern_csv(Path(path))
        if gain_dbi is not None:
            peak_db = finite("gain_dbi", gain_dbi, "dBi")
            if abs(gains.max()) > _RELATIVE_PEAK_TOLERANCE_DB:
                raise AntennaPatternError(
                    path,
                    f"gain_dbi={peak_db} was given, so gain_db must be relative to the peak "
                    f"(peak 0 dB), but it peaks at {gains.max():.2f} dB; pass gain_dbi=None "
                    "for an absolute (dBi) column",
                )
            gains = gains - gains.max() + peak_db
        peak_index = int(np.argmax(gains))
        try:
            beamwidth = _measure_beamwidth_3db_deg(angles, gains)
        except ValueError as exc:
            raise AntennaPatternError(path, str(exc)) from None
        floor_db = float(gains.min() - gains[peak_index])
        horn = cls(
            gain_dbi=float(gains[peak_index]),
            beamwidth_3db_deg=beamwidth,
            sidelobe_floor_db=floor_db,
        )
        wrapped = wrap_angle_deg(angles)
        order = np.argsort(wrapped)
        horn._table = (wrapped[order], gains[order])
        horn.source = str(path)
        return horn


def _data_rows(text: str) -> Iterator[tuple[int, list[str]]]:
    """Yield (line number, fields) for non-blank, non-comment CSV lines."""
    reader = csv.reader(text.splitlines())
    for fields in reader:
        stripped = [f.strip() for f in fields]
        if not any(stripped) or stripped[0].startswith("#"):
            continue
        yield reader.line_num, stripped


def _read_pattern_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse and check a pattern CSV; return (angles_deg, gains_db) in file order."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AntennaPatternError(path, "pattern file not found") from None
    except UnicodeDecodeError:
        raise AntennaPatternError(path, "not UTF-8 text") from None
    except OSError as exc:
        raise AntennaPatternError(path, f"cannot read pattern file: {exc.strerror}") from None
    rows = _data_rows(text)
    header = next(rows, None)
    if header is None:
        raise AntennaPatternError(path, "empty file; expected a header 'angle_deg,gain_db'")
    header_line, names = header
    missing = [c for c in ("angle_deg", "gain_db") if c not in names]
    if missing:
        raise AntennaPatternError(
            path,
            f"header is missing column(s) {', '.join(missing)}; expected 'angle_deg,gain_db', "
            f"got {','.join(names)!r}",
            header_line,
        )
    i_angle, i_gain = names.index("angle_deg"), names.index("gain_db")
    angles: list[float] = []
    gains: list[float] = []
    lines: list[int] = []
    for line, fields in rows:
        if len(fields) != len(names):
            raise AntennaPatternError(
                path, f"expected {len(names)} fields like the header, got {len(fields)}", line
            )
        values = []
        for column, index in (("angle_deg", i_angle), ("gain_db", i_gain)):
            try:
                value = float(fields[index])
            except ValueError:
                raise AntennaPatternError(
                    path, f"{column} is not a number: {fields[index]!r}", line
                ) from None
            if not math.isfinite(value):
                raise AntennaPatternError(path, f"{column} is not finite: {fields[index]!r}", line)
            values.append(value)
        if angles and values[0] <= angles[-1]:
            what = "duplicate" if values[0] == angles[-1] else "unsorted"
            raise AntennaPatternError(
                path,
                f"{what} angle_deg {values[0]:g} after {angles[-1]:g} (line {lines[-1]}); "
                "angles must be strictly increasing",
                line,
            )
        angles.append(values[0])
        gains.append(values[1])
        lines.append(line)
    if len(angles) >= 2 and angles[-1] - angles[0] == 360.0:
        if abs(gains[-1] - gains[0]) > 0.1:
            raise AntennaPatternError(
                path,
                f"angle_deg {angles[-1]:g} is the same direction as {angles[0]:g} "
                f"(line {lines[0]}) but the gains differ ({gains[-1]:g} vs {gains[0]:g} dB)",
                lines[-1],
            )
        angles.pop()
        gains.pop()
        lines.pop()
    if len(angles) < 3:
        raise AntennaPatternError(path, f"need at least 3 pattern rows, got {len(angles)}")
    if angles[-1] - angles[0] > 360.0:
        raise AntennaPatternError(
            path,
            f"angles span {angles[-1] - angles[0]:g} deg (from {angles[0]:g} to "
            f"{angles[-1]:g}); a pattern must cover less than one turn",
            lines[-1],
        )
    return np.asarray(angles), np.asarray(gains)


def _measure_beamwidth_3db_deg(angles_deg: np.ndarray, gains_db: np.ndarray) -> float:
    """Full width between the -3 dB crossings either side of the peak of a periodic table.

    The pattern is the periodic piecewise-linear (in dB) interpolant of the samples, so the
    crossings are found exactly by linear interpolation between the bracketing samples.
    """
    order = np.argsort(np.mod(angles_deg, 360.0))
    a = np.mod(angles_deg, 360.0)[order]
    g = gains_db[order]
    k = int(np.argmax(g))
    threshold = g[k] - 3.0
    n = a.size
    # Walk once around the circle starting at the peak, in both directions, with unwrapped
    # angle offsets from the peak (a full turn closes the loop back on the peak).
    idx_right = (k + np.arange(n + 1)) % n
    off_right = np.mod(a[idx_right] - a[k], 360.0)
    off_right[-1] = 360.0
    idx_left = (k - np.arange(n + 1)) % n
    off_left = -np.mod(a[k] - a[idx_left], 360.0)
    off_left[-1] = -360.0
    crossings = []
    for idx, off in ((idx_right, off_right), (idx_left, off_left)):
        below = g[idx] < threshold
        if not below.any():
            raise ValueError("the pattern never falls 3 dB below its peak; no 3 dB beamwidth")
        j = int(np.argmax(below))
        g0, g1 = g[idx[j - 1]], g[idx[j]]
        frac = (g0 - threshold) / (g0 - g1)
        crossings.append(off[j - 1] + frac * (off[j] - off[j - 1]))
    width = crossings[0] - crossings[1]
    if width >= 360.0:
        raise ValueError("the -3 dB crossings overlap; no 3 dB beamwidth")
    return float(width)


def combined_pattern(
    tx: Antenna,
    rx: Antenna,
    theta_deg: ArrayLike,
    *,
    theta_rx_deg: ArrayLike | None = None,
) -> np.ndarray:
    """Combined two-way TX-RX pattern g = g_RX g_TX (mobile sensing paper, eq. (7)).

    ``g(phi) = field_rx(phi_rx) * field_tx(phi_tx)``: a complex amplitude whose squared
    magnitude is the product of the two linear power gains. The paper evaluates both at the
    same local angle (co-located horns, far field), which is the default; for a separated
    TX-RX pair (eq. (5)) give the RX local angles separately as ``theta_rx_deg``.
    """
    theta_tx = as_angles_deg(theta_deg)
    theta_rx = theta_tx if theta_rx_deg is None else as_angles_deg(theta_rx_deg, "theta_rx_deg")
    return np.asarray(tx.field(theta_tx)) * np.asarray(rx.field(theta_rx))


def horn_pair_field(
    tx: HornAntenna,
    theta_tx_deg: ArrayLike,
    rx: HornAntenna,
    theta_rx_deg: ArrayLike,
    elevation_tx_deg: ArrayLike | None = None,
    elevation_rx_deg: ArrayLike | None = None,
) -> np.ndarray:
    """field_tx(theta_tx, e_tx) field_rx(theta_rx, e_rx) of two horns, as one power:
    10**((G_tx + G_rx) / 20) (a horn's field is the real sqrt(G), so the product of the two
    square roots of two powers is one power of the summed gains in dB; equal to rounding)."""
    gain_db = tx.gain_dbi(theta_tx_deg, elevation_tx_deg) + rx.gain_dbi(
        theta_rx_deg, elevation_rx_deg
    )
    return 10.0 ** (gain_db / 20.0)


def cart_antenna_positions(
    centre_m: Sequence[float], heading_deg: float, separation_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """TX and RX horn positions on the monostatic cart.

    The horns stand side by side ``separation_m`` apart (0.6 m in the paper, "d_ant" of eq. (4)),
    across the cart's heading: TX on the left (counterclockwise side), RX on the right.
    """
    c = np.asarray(centre_m, dtype=float)
    h = math.radians(heading_deg)
    left = np.array([-math.sin(h), math.cos(h)])
    return c + 0.5 * separation_m * left, c - 0.5 * separation_m * left
