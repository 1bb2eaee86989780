"""The simulated world that every simulated instrument shares.

Simulated instruments sit behind the real instruments' protocols (ARCHITECTURE.md, "The simulation
principle"); this module is what they have in common: the scenario's geometry, the nodes
(antennas or phased arrays with their poses), the beam each array holds at each instant,
and every waveform the simulated transmitters were actually given. A simulated receiver asks
:meth:`World.receive` for I/Q and gets what its antenna would see: each transmission in
flight, through the geometric channel of :mod:`sims.channel`, with the transmitter's and the
receiver's patterns at the departure and arrival angles *at the sample times the beams took
effect*, a frequency offset when the two RF centres differ, and thermal noise. A wrong command
therefore produces wrong data, exactly as in the lab.

Units. Samples handed to :meth:`World.transmit` and returned by :meth:`World.receive` are
complex baseband amplitudes at the antenna port in sqrt(mW): ``|x|**2`` is power in mW.
Simulated devices convert their own full-scale units with their gain settings.

Time. The world keeps one timeline in seconds (the shared PPS timebase of a lab where every
radio is locked to the same 10 MHz and PPS). Simulated devices map their device time onto it.
By default the clock is *virtual*: it only moves when a device advances it (a timed capture
that ends at t advances the clock to t), so a dry run runs as fast as the host computes and is
deterministic; ``clock="wall"`` follows the host's monotonic clock instead. Sample timing is on
the receiver's sample grid: a transmission starts at the nearest sample of that grid
(sub-sample clock offsets between radios are not modelled).

Signal model (baseband, per transmission, per beam pair held over a run of samples)::

    y[m] = e^{j2π Δf m/fs} Σ_p w_p e^{-j2π f_tx τ_p} Σ_k x[m-k] sinc(k - τ_p fs) + n[m]

with w_p the path amplitude with both patterns applied (``sims.channel.path_amplitudes``),
τ_p its delay, Δf = f_tx - f_rx the difference of the RF centres, the band-limited (Kaiser-
windowed sinc) representation of each delay, and n complex white noise of power kT·fs·F.
The TX beam applies to samples by their *transmit* time and the RX beam by their *receive*
time, so a TX beam switch reaches the receiver one propagation delay later, and an RX beam
switch changes the received power exactly at its sample.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.fft as sp_fft
from scipy import sparse, special

from acquisition.fft_length import fast_fft_length
from acquisition.scenario import Scenario
from instruments.antennas import Antenna, HornAntenna, cart_antenna_positions, horn_pair_field
from instruments.codebook import DftCodebook
from sims.channel import (
    BOLTZMANN_J_K,
    Paths,
    path_amplitudes,
    trace_paths,
    wrap_deg,
)

SINC_HALF_TAPS = 24  # one-sided length of the windowed-sinc fractional delay, in samples
SINC_KAISER_BETA = 8.0
NOISE_TEMPERATURE_K = 290.0
#: Channel backends of :class:`World` (``simulation.channel`` of a config).
CHANNELS = ("image", "raytrace")
DEFAULT_RETENTION_S = 5.0  # transmissions that ended this long before a new one are dropped
BEAM_TIME_TOLERANCE_SAMPLES = 1e-3  # a beam change counts from the sample it is within
#: Records at least this long have their noise drawn on the world's noise thread, in parallel
#: with the channel (a 2^15-sample draw takes about 0.5 ms, well above a thread hand-off).
NOISE_THREAD_MIN_SAMPLES = 1 << 15
#: A record's noise is drawn in chunks of this many samples, each from its own seed (the
#: record's key and the chunk's index), so either thread may draw any chunk and the samples
#: stay the same bits; a seed costs about 30 us, a chunk's draw about 0.5 ms.
NOISE_CHUNK_SAMPLES = 1 << 15


__all__ = ["Node", "SimulationError", "Transmission", "World", "cart_antenna_positions"]


class SimulationError(RuntimeError):
    """The simulation was asked for something it cannot model (e.g. mismatched sample rates)."""


def _isotropic(theta_deg: np.ndarray) -> np.ndarray:
    return np.ones_like(np.asarray(theta_deg, dtype=float), dtype=complex)


@dataclass
class _TapKernel:
    """The (T, P) tap kernel of one set of paths on one tap span, as a sparse matrix: path p's
    windowed sinc is non-zero only within SINC_HALF_TAPS + 1 samples of its delay, so each
    path has at most 2 (SINC_HALF_TAPS + 1) taps of the T the span holds. Kept by columns
    (one per path, as ``_tap_columns`` builds it); by rows for :meth:`taps`, made on first
    use."""

    paths: Paths
    span: tuple[float, int, int]  # (fs, k_lo, k_hi)
    columns: sparse.csc_array  # taps x paths, real
    rf_hz: float  # the transmit RF centre the phases are for
    phase: np.ndarray  # e^{-j2π f_tx τ_p}, (P,)
    _rows: sparse.csr_array | None = field(default=None, init=False, repr=False)
    # for the side-lobe-floor split (horn_taps): a · phase and its taps
    _gain_phase: np.ndarray | None = field(default=None, init=False, repr=False)
    _gain_taps: np.ndarray | None = field(default=None, init=False, repr=False)

    @classmethod
    def build(cls, paths: Paths, fs: float, rf_hz: float) -> _TapKernel:
        """The kernel of ``paths`` at sample rate ``fs`` on their own tap span (``_tap_span``),
        with the carrier phases of a transmitter at ``rf_hz``."""
        k_lo, k_hi = _tap_span(paths, fs)
        columns = _tap_columns(paths.delay_s * fs, k_lo, k_hi)
        return cls(paths, (fs, k_lo, k_hi), columns, rf_hz, _carrier_phase(paths, rf_hz))

    def taps(self, amplitudes: np.ndarray) -> np.ndarray:
        """h[k] = sum_p w_p kernel[k, p] for w = amplitudes · phase: two real sparse products
        by rows (one per quadrature; a complex product would copy the real kernel to
        complex)."""
        if self._rows is None:
            self._rows = self.columns.tocsr()
        return _real_kernel_product(self._rows, amplitudes * self.phase)

    @property
    def horns_ready(self) -> bool:
        """Whether :meth:`prepare_horn_taps` has run."""
        return self._gain_taps is not None

    def prepare_horn_taps(self) -> None:
        """Form what :meth:`horn_taps` needs at every heading: a · phase and its taps."""
        if self._gain_taps is None:
            gain_phase = self.paths.gain * self.phase
            self._gain_phase = gain_phase
            self._gain_taps = _real_kernel_product(self.columns, gain_phase)

    def horn_taps(self, tx: tuple[HornAntenna, float], rx: tuple[HornAntenna, float]) -> np.ndarray:
        """The taps of :meth:`taps` (path_amplitudes of both fields) between two horns, each
        given as (horn, heading deg), without evaluating their patterns on every path: a
        horn's gain is its side-lobe floor outside its main-lobe ellipse
        (``HornAntenna.floor_sector``). With f0 = field_tx field_rx on both floors, the
        amplitude of path p is a_p f0 + a_p (g_p - f0) for g_p = g_tx g_rx, and g_p = f0
        exactly unless p leaves or arrives inside a main lobe, so

            h = f0 K(a · phase) + K_S((a g - a f0) · phase)|_S,

        S those paths (about a tenth of the ray-traced corridor's 8000 at any heading of the
        paper's horns): the first product is the same at every heading (made once per
        kernel), the patterns are evaluated (``horn_pair_field``: one power for both horns)
        and the kernel multiplied on S alone. The same sums as :meth:`taps` in another order:
        equal to rounding (a relative 1e-15)."""
        (tx_horn, tx_deg), (rx_horn, rx_deg) = tx, rx
        tx_sector, rx_sector = tx_horn.floor_sector(), rx_horn.floor_sector()
        if tx_sector is None or rx_sector is None:
            raise ValueError("horn_taps needs two horns with a side-lobe floor")
        paths = self.paths
        self.prepare_horn_taps()
        f0 = 10.0 ** ((tx_sector[2] + rx_sector[2]) / 20.0)
        near = _in_main_lobe(paths.aod_deg, paths.zod_deg, tx_deg, tx_sector)
        near |= _in_main_lobe(paths.aoa_deg, paths.zoa_deg, rx_deg, rx_sector)
        which = np.flatnonzero(near)
        h = self._gain_taps * f0
        if which.size:
            three_d = bool(np.any(paths.zod_deg != 0.0) or np.any(paths.zoa_deg != 0.0))
            g = horn_pair_field(
                tx_horn,
                wrap_deg(paths.aod_deg[which] - tx_deg),
                rx_horn,
                wrap_deg(paths.aoa_deg[which] - rx_deg),
                paths.zod_deg[which] if three_d else None,
                paths.zoa_deg[which] if three_d else None,
            )
            g -= f0
            h += _real_kernel_product(self.columns[:, which], self._gain_phase[which] * g)
        return h


def _real_kernel_product(kernel: sparse.sparray, w: np.ndarray) -> np.ndarray:
    """kernel @ w for a real sparse kernel and complex w: two real sparse products, one per
    quadrature (a complex product would copy the real kernel to complex)."""
    h = np.empty(kernel.shape[0], dtype=complex)
    h.real = kernel @ np.ascontiguousarray(w.real)
    h.imag = kernel @ np.ascontiguousarray(w.imag)
    return h


def _in_main_lobe(
    azimuth_deg: np.ndarray,
    elevation_deg: np.ndarray,
    heading_deg: float,
    sector: tuple[float, float, float],
) -> np.ndarray:
    """Whether each direction (azimuth in (-180, 180], elevation) lies inside the main-lobe
    ellipse ``sector`` (``HornAntenna.floor_sector``) of a horn at ``heading_deg``: with
    the heading wrapped too, the azimuth offset on the circle is |a - h| or 360 - |a - h|
    (no modulo over the paths)."""
    half_az, half_el, _ = sector
    gap = np.abs(azimuth_deg - wrap_deg(float(heading_deg)))
    np.minimum(gap, 360.0 - gap, out=gap)
    gap *= 1.0 / half_az
    gap *= gap
    el = elevation_deg * (1.0 / half_el)
    el *= el
    gap += el
    return gap < 1.0


def _tap_span(paths: Paths, fs: float) -> tuple[int, int]:
    """(k_lo, k_hi): the taps at sample rate ``fs`` that every path's windowed sinc reaches."""
    k_lo = math.floor(paths.delay_s.min() * fs) - SINC_HALF_TAPS
    k_hi = math.ceil(paths.delay_s.max() * fs) + SINC_HALF_TAPS
    return k_lo, k_hi


def _carrier_phase(paths: Paths, rf_hz: float) -> np.ndarray:
    """e^{-j2π f τ_p} of every path for a transmitter at RF centre ``rf_hz``."""
    return np.exp(-2j * np.pi * rf_hz * paths.delay_s)


def _tap_columns(delay_samples: np.ndarray, k_lo: int, k_hi: int) -> sparse.csc_array:
    """Kaiser-windowed sinc of each path at taps k_lo..k_hi, evaluated only where the window
    is non-zero (|k - τ_p fs| < SINC_HALF_TAPS + 1): the same values as the dense (P, T)
    kernel there, zero elsewhere, as a (T, P) CSC matrix, built column by column as it is
    laid out (path p's taps are consecutive rows from floor(τ_p fs) - SINC_HALF_TAPS on), so
    nothing is sorted. The sinc of k - d, d = τ_p fs, is sin(π(m - f)) / (π(m - f)) for
    m = k - floor(d) and f = d - floor(d), and sin(π(m - f)) = -(-1)^m sin(π f): one sine per
    path instead of one per tap (the same values to a relative 1e-15)."""
    n_paths = delay_samples.size
    whole = np.floor(delay_samples)
    frac = delay_samples - whole  # exact
    m = np.arange(-SINC_HALF_TAPS, SINC_HALF_TAPS + 2)  # k - floor(d) of each path's taps
    k = whole.astype(np.int64)[:, None] + m  # (P, B)
    offset = m - frac[:, None]  # k - d, exactly as k - d would round
    # Kaiser window evaluated at the exact fractional offset of each tap
    arg = np.clip(1.0 - (offset / (SINC_HALF_TAPS + 1)) ** 2, 0.0, None)
    keep = (arg > 0) & (k <= k_hi)
    window = special.i0(SINC_KAISER_BETA * np.sqrt(arg[keep]))
    window *= 1.0 / special.i0(SINC_KAISER_BETA)
    # sin(π f) = sin(π (1 - f)), the smaller argument keeps it accurate next to f = 1
    sine = np.sin(np.pi * np.minimum(frac, 1.0 - frac))[:, None] * np.where(m % 2, 1.0, -1.0)
    x = np.pi * offset[keep]
    at_zero = x == 0.0  # a delay on the sample grid: the sinc's peak, exactly 1
    x[at_zero] = 1.0
    values = sine[keep] / x
    values[at_zero] = 1.0
    values *= window
    indptr = np.zeros(n_paths + 1, dtype=np.int64)
    np.cumsum(keep.sum(axis=1), out=indptr[1:])
    indices = (k - k_lo)[keep]
    shape = (k_hi - k_lo + 1, n_paths)
    index_dtype = np.int32 if max(indptr[-1], shape[0]) < 2**31 else np.int64
    return sparse.csc_array(
        (values, indices.astype(index_dtype), indptr.astype(index_dtype)), shape=shape
    )


def _paths_key(tx_xy_m: np.ndarray, rx_xy_m: np.ndarray) -> tuple:
    """The paths cache's key of a TX and an RX position (to a nanometre)."""
    return (tuple(np.round(tx_xy_m, 9)), tuple(np.round(rx_xy_m, 9)))


#: Below this many multiply-adds a piece is convolved directly (np.convolve), above by FFT.
_DIRECT_CONVOLUTION_MACS = 20_000


def _convolve(
    x: np.ndarray, h: np.ndarray, spectra: dict[tuple[int, int, int], np.ndarray], key: tuple
) -> np.ndarray:
    """The full linear convolution x * h (complex128): directly when short, else by FFT at a
    5-smooth length (``fast_fft_length``), the spectrum of h kept in ``spectra`` under
    (key, length) for the other pieces of the same taps."""
    if x.size * h.size <= _DIRECT_CONVOLUTION_MACS:
        return np.convolve(x, h)
    length = fast_fft_length(x.size + h.size - 1)
    h_spectrum = spectra.get((*key, length))
    if h_spectrum is None:
        h_spectrum = spectra[(*key, length)] = sp_fft.fft(h, length)
    spectrum = sp_fft.fft(x, length)
    spectrum *= h_spectrum
    return sp_fft.ifft(spectrum, overwrite_x=True)[: x.size + h.size - 1]


def _add_period(out: np.ndarray, rows: np.ndarray, period: int, phase: int) -> None:
    """out[i] += c[(phase + i) mod period] for c the rows of ``rows`` laid end to end (its
    first ``period`` samples), without laying them out: whole rows are added through a
    (rows, hop) view of ``out``, the partial ones as slices."""
    n, hop = len(out), rows.shape[1]
    pos, q = 0, phase
    while pos < n:
        b, j = divmod(q, hop)
        whole = 0 if j else min(period - q, n - pos) // hop
        if whole:
            take = whole * hop
            view = out[pos : pos + take].reshape(whole, hop)
            view += rows[b : b + whole]
        else:
            take = min(hop - j, period - q, n - pos)
            out[pos : pos + take] += rows[b, j : j + take]
        pos, q = pos + take, q + take
        if q == period:
            q = 0


@dataclass
class Node:
    """One antenna (a horn, or a phased array whose beam follows its timeline) at one pose."""

    name: str
    position_m: np.ndarray
    heading: float | Callable[[], float]  # boresight/broadside azimuth, or a live source
    antenna: Antenna | None = None
    codebook: DftCodebook | None = None
    noise_figure_db: float = 8.0
    # beam timeline: sorted change times (world s) and the beam held from each on
    beam_times_s: list[float] = field(default_factory=lambda: [-math.inf])
    beams: list[int] = field(default_factory=lambda: [0])

    def heading_deg(self) -> float:
        h = self.heading() if callable(self.heading) else self.heading
        return float(h)

    def field_for_beam(self, beam: int) -> Callable[[np.ndarray], np.ndarray]:
        if self.codebook is not None:
            return self.codebook.beam(beam).field
        if self.antenna is not None:
            return self.antenna.field
        return _isotropic

    def floor_horn(self) -> bool:
        """Whether the node is a horn model with a side-lobe floor (``HornAntenna.floor_sector``
        not None): a phased array, a measured table or an isotropic node is not."""
        return (
            self.codebook is None
            and isinstance(self.antenna, HornAntenna)
            and self.antenna.floor_sector() is not None
        )

    def beam_runs(self, t0_s: float, n: int, fs: float) -> list[tuple[int, int, int]]:
        """Runs (start, stop, beam) of sample indices 0..n-1 at t0_s + i/fs holding one beam.

        Compared on the absolute sample grid: a change at time t takes effect from the first
        sample at or after t (within 1e-3 sample, well above float rounding at hours of
        world time and far below any physical switching time).
        """
        if self.codebook is None:
            return [(0, n, 0)]
        n0 = round(t0_s * fs)
        times = np.asarray(self.beam_times_s[1:])  # [0] is -inf: the initial beam
        change = np.ceil(times * fs - BEAM_TIME_TOLERANCE_SAMPLES).astype(np.int64) - n0
        first = int(np.searchsorted(change, 0, side="right"))  # changes at or before sample 0
        runs = []
        start, beam = 0, self.beams[first]
        for j in range(first, len(change)):
            i = int(change[j])
            if i >= n:
                break
            if i > start:
                runs.append((start, i, beam))
                start = i
            beam = self.beams[j + 1]
        runs.append((start, n, beam))
        return runs


@dataclass
class Transmission:
    """A waveform given to a simulated transmitter, as it leaves the antenna port."""

    node: str
    t0_s: float
    samples: np.ndarray  # complex, sqrt(mW)
    sample_rate_hz: float
    rf_center_hz: float
    periodic: bool = False
    until_s: float | None = None
    _blocks: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _blocks_taps: int = field(default=0, init=False, repr=False, compare=False)
    _products: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _support: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def circular_response(self, h: np.ndarray) -> np.ndarray:
        """One period of a periodic transmission through taps h: c[r] = sum_j x[(r - j) mod N] h[j].

        By overlap-save on blocks of a 5-smooth length F (``fast_fft_length``): output block b
        (hop F - T + 1 samples) is the valid part of the inverse transform of X_b H, with X_b
        the spectrum of the period's samples from b·hop - (T - 1) on, taken circularly. The
        block spectra depend only on the waveform and T and are kept (a looped waveform is
        received many times with taps of one length per pose), so a capture costs one short
        transform of h and the inverse transforms: F ≈ 4T (at least 1024 samples, so each
        transform is long enough to amortise its own overhead) keeps the overlap a quarter of
        each block, and short transforms are cheaper per sample than one of the whole period
        (whose own length may have large prime factors). In complex64: the transforms are over
        twice as fast, and their relative error (about 1e-7 of the strongest sample) is far
        below the receiver noise and the sc16 grid (3e-5 of full scale) the samples are
        quantised to. Returns the output blocks as a (blocks, hop) complex64 view, c being
        its rows laid end to end (``_add_period`` adds them); valid until the next call (the
        block products are formed in a buffer kept with the block spectra).
        """
        n, taps = len(self.samples), len(h)
        if taps > n:  # taps longer than the period wrap around it
            h = np.add.reduceat(np.pad(h, (0, -taps % n)).reshape(-1, n), [0], axis=0)[0]
            taps = n
        length = min(fast_fft_length(max(4 * taps, 1024)), fast_fft_length(n + taps - 1))
        hop = length - taps + 1
        blocks = self._blocks
        if blocks is None or blocks.shape[1] != length or self._blocks_taps != taps:
            starts = np.arange(-(-n // hop)) * hop - (taps - 1)
            period = self.samples.astype(np.complex64)
            segments = period[(starts[:, None] + np.arange(length)) % n]
            blocks = self._blocks = sp_fft.fft(segments, axis=-1, overwrite_x=True)
            self._blocks_taps = taps
            self._products = np.empty_like(blocks)
        h_spectrum = sp_fft.fft(h.astype(np.complex64), length)
        spectra = np.multiply(blocks, h_spectrum, out=self._products)
        return sp_fft.ifft(spectra, axis=-1, overwrite_x=True)[:, taps - 1 :]

    @property
    def end_s(self) -> float:
        if self.periodic:
            return math.inf if self.until_s is None else self.until_s
        end = self.t0_s + len(self.samples) / self.sample_rate_hz
        return end if self.until_s is None else min(end, self.until_s)

    def sounding(self, i0: int, i1: int, fs: float) -> tuple[int, np.ndarray]:
        """The samples at absolute indices [i0, i1) of the fs grid from the first non-zero one
        to the last, as (offset from i0, samples); (0, empty) when none sounds there.

        A view of the waveform when it is not looped (its non-zero samples are located once
        per transmission), so a frame that is mostly silence is never copied or scanned again.
        """
        if self.periodic:
            x = self.window(i0, i1, fs)
            nz = np.flatnonzero(x)
            return (int(nz[0]), x[nz[0] : nz[-1] + 1]) if nz.size else (0, x[:0])
        a0, n = round(self.t0_s * fs), len(self.samples)
        lo, hi = max(i0, a0) - a0, min(i1, round(self.end_s * fs), a0 + n) - a0
        if self._support is None:
            self._support = np.flatnonzero(self.samples)
        j0, j1 = np.searchsorted(self._support, (lo, hi)) if hi > lo else (0, 0)
        if j1 <= j0:
            return 0, self.samples[:0]
        first, last = int(self._support[j0]), int(self._support[j1 - 1])
        return first + a0 - i0, self.samples[first : last + 1]

    def window(self, i0: int, i1: int, fs: float) -> np.ndarray:
        """Samples at absolute indices [i0, i1) of the fs grid (zeros where it is silent)."""
        out = np.zeros(i1 - i0, dtype=complex)
        a0 = round(self.t0_s * fs)
        stop = math.inf if self.end_s == math.inf else round(self.end_s * fs)
        lo, hi = max(i0, a0), min(i1, stop)
        if hi <= lo:
            return out
        n = len(self.samples)
        if self.periodic:  # whole periods copied as slices, no index array
            pos, phase = lo - i0, (lo - a0) % n
            while pos < hi - i0:
                take = min(n - phase, hi - i0 - pos)
                out[pos : pos + take] = self.samples[phase : phase + take]
                pos, phase = pos + take, 0
        else:
            hi = min(hi, a0 + n)
            if hi > lo:
                out[lo - i0 : hi - i0] = self.samples[lo - a0 : hi - a0]
        return out


@dataclass(frozen=True)
class _Link:
    """One transmission reaching one receiver in one window: its paths and the tap span.

    Taps h[k], k = ``k_lo``..``k_hi``, at sample rate ``fs`` cover every path's delay.
    """

    tr: Transmission
    tx: Node
    rx: Node
    paths: Paths
    fs: float
    k_lo: int
    k_hi: int


class _NoiseDraw:
    """One record's receiver noise, drawn chunk by chunk by up to two threads.

    The record (``dtype``, sqrt(mW)) is cut into chunks of :data:`NOISE_CHUNK_SAMPLES`; chunk k
    is 2m float32 Gaussians (I, Q interleaved; the float32 ziggurat is the cheapest draw, and
    24-bit draws are far finer than the noise) from the seed (world seed, node, start sample,
    length, k), scaled to the noise power kT·fs·F. :meth:`from_first` takes chunks from the
    start and :meth:`from_last` from the end until no chunk is left, so the world's noise
    thread and the receiving thread share a record whatever their speeds, and the bits depend
    on the seeds alone. In complex64 the draws go straight into the record and are scaled in
    place; in complex128 into a float32 buffer kept per thread and scaled into the record.
    """

    def __init__(self, world: World, name: str, n0: int, n: int, fs: float, dtype: Any) -> None:
        self._world = world
        self.record = np.empty(n, dtype=dtype)
        self._sigma = math.sqrt(world.noise_power_mw(name, fs) / 2)
        self._key = [world.seed, zlib.crc32(name.encode()), n0 & 0xFFFFFFFF, (n0 >> 32) & 0xFFFF, n]
        self._lock = threading.Lock()
        self._next_first = 0  # the first chunk nobody has taken yet
        self._next_last = -(-n // NOISE_CHUNK_SAMPLES) - 1  # the last chunk nobody has taken

    def from_first(self) -> None:
        """Draw chunks from the start of the record until none is left."""
        while (k := self._take(first=True)) is not None:
            self._draw(k)

    def from_last(self) -> None:
        """Draw chunks from the end of the record until none is left."""
        while (k := self._take(first=False)) is not None:
            self._draw(k)

    def _take(self, *, first: bool) -> int | None:
        with self._lock:
            if self._next_first > self._next_last:
                return None
            if first:
                k, self._next_first = self._next_first, self._next_first + 1
            else:
                k, self._next_last = self._next_last, self._next_last - 1
            return k

    def _draw(self, k: int) -> None:
        lo = k * NOISE_CHUNK_SAMPLES
        hi = min(lo + NOISE_CHUNK_SAMPLES, self.record.size)
        rng = np.random.default_rng([*self._key, k])
        sigma = np.float32(self._sigma)
        if self.record.dtype == np.complex64:
            draws = self.record[lo:hi].view(np.float32)
            rng.standard_normal(dtype=np.float32, out=draws)
            draws *= sigma
            return
        local = self._world._draws
        buffer = getattr(local, "buffer", None)
        if buffer is None or buffer.size < 2 * NOISE_CHUNK_SAMPLES:
            buffer = local.buffer = np.empty(2 * NOISE_CHUNK_SAMPLES, dtype=np.float32)
        draws = buffer[: 2 * (hi - lo)]
        rng.standard_normal(dtype=np.float32, out=draws)
        np.multiply(draws, sigma, out=self.record[lo:hi].view(np.float64))


class World:
    """Scenario, nodes, beams and transmissions, shared by all simulated instruments.

    Thread-safe: simulated instruments run in server threads and call in concurrently.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        carrier_hz: float = 28e9,
        seed: int = 0,
        clock: str = "virtual",
        max_reflection_order: int = 2,
        include_diffuse: bool = True,
        diffuse_patch_m: float = 0.5,
        retention_s: float = DEFAULT_RETENTION_S,
        channel: str = "image",
    ):
        if clock not in ("virtual", "wall"):
            raise ValueError(f"clock must be 'virtual' or 'wall', got {clock!r}")
        if channel not in CHANNELS:
            raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
        #: The channel backend: "image" (sims.channel.trace_paths, 2-D image method) or
        #: "raytrace" (sims.raytrace, Sionna RT; max_reflection_order bounds the bounces of
        #: any kind, include_diffuse enables diffuse reflection, diffuse_patch_m is unused).
        self.channel = channel
        self._raytracer: Any = None
        self._tap_kernel: _TapKernel | None = None
        self._kernels_ahead: dict[Paths, _TapKernel] = {}  # the tracer's, by their paths
        self.scenario = scenario
        self.carrier_hz = float(carrier_hz)
        self.seed = int(seed)
        self.clock = clock
        self.trace_options = {
            "max_reflection_order": max_reflection_order,
            "include_diffuse": include_diffuse,
            "diffuse_patch_m": diffuse_patch_m,
        }
        self.retention_s = retention_s
        self.nodes: dict[str, Node] = {}
        self.transmissions: list[Transmission] = []
        self._lock = threading.RLock()
        self._draws = threading.local()  # per thread: the float32 buffer of the noise draws
        self._paths_cache: dict[tuple, Paths] = {}
        self._traces: dict[tuple, Future[Paths]] = {}  # ray traces asked for, not yet collected
        self._tracer_thread: ThreadPoolExecutor | None = None
        self._noise_executor: ThreadPoolExecutor | None = None
        self._t_start = time.monotonic()
        self._virtual_s = 0.0

    # ------------------------------------------------------------------ clock
    def now_s(self) -> float:
        """The world's clock, in seconds."""
        if self.clock == "wall":
            return time.monotonic() - self._t_start
        with self._lock:
            return self._virtual_s

    def advance_to(self, t_s: float) -> None:
        """Move the virtual clock forward to ``t_s`` (never backwards; no-op on a wall clock)."""
        with self._lock:
            if self.clock == "virtual" and t_s > self._virtual_s:
                self._virtual_s = float(t_s)

    # ------------------------------------------------------------------ nodes
    def add_node(
        self,
        name: str,
        position_m: Sequence[float],
        heading_deg: float | Callable[[], float],
        *,
        antenna: Antenna | None = None,
        codebook: DftCodebook | None = None,
        noise_figure_db: float = 8.0,
    ) -> Node:
        """Add an antenna (``antenna``), a phased array (``codebook``) or an isotropic node."""
        if antenna is not None and codebook is not None:
            raise ValueError(f"node {name!r}: give an antenna or a codebook, not both")
        with self._lock:
            if name in self.nodes:
                raise ValueError(f"node {name!r} already exists")
            node = Node(
                name,
                np.asarray(position_m, dtype=float).reshape(2),
                heading_deg,
                antenna,
                codebook,
                float(noise_figure_db),
            )
            self.nodes[name] = node
            return node

    def node(self, name: str) -> Node:
        try:
            return self.nodes[name]
        except KeyError:
            raise KeyError(f"no node {name!r} in the world; nodes: {sorted(self.nodes)}") from None

    def set_pose(
        self,
        name: str,
        position_m: Sequence[float] | None = None,
        heading_deg: float | Callable[[], float] | None = None,
    ) -> None:
        """Move a node (the cart, a UE) and/or turn it."""
        with self._lock:
            node = self.node(name)
            if position_m is not None:
                node.position_m = np.asarray(position_m, dtype=float).reshape(2)
            if heading_deg is not None:
                node.heading = heading_deg

    def set_beam(self, name: str, t_s: float, beam: int) -> None:
        """From world time ``t_s`` on, the node's phased array holds codebook beam ``beam``."""
        with self._lock:
            node = self.node(name)
            if node.codebook is None:
                raise SimulationError(f"node {name!r} has no phased array to switch beams on")
            if not 0 <= beam < node.codebook.n_beams:
                raise SimulationError(
                    f"node {name!r}: beam {beam} outside 0..{node.codebook.n_beams - 1}"
                )
            times = node.beam_times_s
            j = int(np.searchsorted(times, t_s, side="right"))
            if j > 0 and times[j - 1] == t_s:
                node.beams[j - 1] = beam
            else:
                times.insert(j, float(t_s))
                node.beams.insert(j, int(beam))

    def beam_at(self, name: str, t_s: float) -> int:
        with self._lock:
            node = self.node(name)
            j = int(np.searchsorted(node.beam_times_s, t_s, side="right")) - 1
            return node.beams[max(j, 0)]

    # ------------------------------------------------------------------ transmissions
    def transmit(
        self,
        name: str,
        t0_s: float,
        samples: np.ndarray,
        sample_rate_hz: float,
        rf_center_hz: float,
        *,
        periodic: bool = False,
        until_s: float | None = None,
    ) -> Transmission:
        """Record a waveform leaving node ``name``'s antenna port from ``t0_s`` on."""
        x = np.asarray(samples, dtype=complex).ravel()
        if x.size == 0:
            raise SimulationError(f"node {name!r}: empty transmission")
        tx = Transmission(
            name,
            float(t0_s),
            x.copy(),
            float(sample_rate_hz),
            float(rf_center_hz),
            periodic,
            until_s,
        )
        with self._lock:
            self.node(name)
            horizon = t0_s - self.retention_s
            self.transmissions = [t for t in self.transmissions if t.end_s >= horizon]
            self.transmissions.append(tx)
        return tx

    def stop_transmissions(self, name: str, t_s: float) -> None:
        """Every transmission of ``name`` still on at ``t_s`` ends there (RF off)."""
        with self._lock:
            for t in self.transmissions:
                if t.node == name and t.end_s > t_s:
                    t.until_s = max(t.t0_s, float(t_s))

    # ------------------------------------------------------------------ channel
    def paths(self, tx_name: str, rx_name: str) -> Paths:
        """Propagation paths between two nodes at their current positions (cached)."""
        with self._lock:
            tx, rx = self.node(tx_name), self.node(rx_name)
            key = _paths_key(tx.position_m, rx.position_m)
            paths = self._paths_cache.get(key)
            if paths is None:
                if self.channel == "raytrace":
                    future = self._tracing(key, tx.position_m, rx.position_m)
                    try:
                        paths = future.result()
                    finally:
                        self._traces.pop(key, None)
                else:
                    paths = trace_paths(
                        self.scenario,
                        tx.position_m,
                        rx.position_m,
                        carrier_hz=self.carrier_hz,
                        seed=self.seed,
                        **self.trace_options,
                    )
                if len(self._paths_cache) > 256:
                    self._paths_cache.clear()
                self._paths_cache[key] = paths
            return paths

    def prefetch_paths(self, tx_xy_m: Sequence[float], rx_xy_m: Sequence[float]) -> None:
        """Start tracing the paths between two points that nodes will be moved to, while the
        receivers go on with the paths where they are (the ray-traced backend; a no-op for the
        image method, which is cheap). :meth:`paths` there then waits for this trace instead
        of starting its own; the paths are the same as without the prefetch."""
        if self.channel != "raytrace":
            return
        tx = np.asarray(tx_xy_m, dtype=float).reshape(2)
        rx = np.asarray(rx_xy_m, dtype=float).reshape(2)
        with self._lock:
            key = _paths_key(tx, rx)
            if key not in self._paths_cache:
                self._tracing(key, tx, rx)

    def _tracing(self, key: tuple, tx_xy_m: np.ndarray, rx_xy_m: np.ndarray) -> Future[Paths]:
        """The trace of ``key`` under way, or a new one. Every trace runs on the world's one
        tracing thread, in the order asked for, so the ray tracer (and Dr.Jit under it) is
        only ever used from that thread; callers hold ``_lock``, the tracer never takes it."""
        future = self._traces.get(key)
        if future is None:
            if self._tracer_thread is None:
                self._tracer_thread = ThreadPoolExecutor(1, thread_name_prefix="world-raytrace")
            kernel = self._tap_kernel  # what the receivers used last: the hint for the next
            hint = None if kernel is None else (kernel.span[0], kernel.rf_hz, kernel.horns_ready)
            future = self._tracer_thread.submit(self._trace, tx_xy_m.copy(), rx_xy_m.copy(), hint)
            self._traces[key] = future
        return future

    def _trace(
        self, tx_xy_m: np.ndarray, rx_xy_m: np.ndarray, hint: tuple[float, float, bool] | None
    ) -> Paths:
        """On the tracing thread: the ray-traced paths and, with ``hint`` = (fs, rf_hz, horns)
        of the tap kernel the receivers used last, the paths' kernel for the same sample rate
        and transmitter (with the horns' heading-independent products when those were
        used), kept in ``_kernels_ahead`` for :meth:`_impulse_response` to take: a new cart
        location then builds none of it in a capture (about 40 ms alone, 150 ms among the
        threads of a dry run). The same kernel it would build there."""
        paths = self._raytrace(tx_xy_m, rx_xy_m)
        if hint is not None and len(paths):
            fs, rf_hz, horns = hint
            kernel = _TapKernel.build(paths, fs, rf_hz)
            if horns:
                kernel.prepare_horn_taps()
            if len(self._kernels_ahead) >= 4:  # ahead of locations never received at
                self._kernels_ahead.clear()
            self._kernels_ahead[paths] = kernel  # one dict operation: atomic, no lock
        return paths

    def close(self) -> None:
        """Stop the tracing thread (traces not started are dropped) and the noise thread. The
        world stays usable: a later trace or long record starts a new thread."""
        with self._lock:
            executor, self._tracer_thread = self._tracer_thread, None
            noise, self._noise_executor = self._noise_executor, None
            self._traces.clear()
            self._kernels_ahead.clear()
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
        if noise is not None:
            noise.shutdown(wait=True)

    def _raytrace(self, tx_xy_m: np.ndarray, rx_xy_m: np.ndarray) -> Paths:
        """Paths of the ray-traced backend; its 3-D scene is built on first use and kept."""
        if self._raytracer is None:
            from sims.raytrace import RayTracer  # imports Sionna RT only when used

            self._raytracer = RayTracer(
                self.scenario,
                carrier_hz=self.carrier_hz,
                max_depth=self.trace_options["max_reflection_order"],
                diffuse=self.trace_options["include_diffuse"],
                seed=self.seed,
            )
        return self._raytracer.trace(tx_xy_m, rx_xy_m)

    def _impulse_response(
        self, link: _Link, tx_beam: int, rx_beam: int, amplitudes: np.ndarray | None = None
    ) -> np.ndarray:
        """Taps h[k], k = k_lo..k_hi, of the band-limited baseband channel for one beam pair.

        ``amplitudes``: the paths' amplitudes with both patterns applied, when the caller has
        them (``sims.channel.path_amplitudes`` of this beam pair).
        """
        paths, tx, rx, fs, k_lo, k_hi = link.paths, link.tx, link.rx, link.fs, link.k_lo, link.k_hi
        f_tx = link.tr.rf_center_hz
        # The tap kernel and the paths' carrier phases do not depend on the beams: kept for the
        # last paths, so a scan over many beam pairs at one pose (10^4 ray-traced paths)
        # computes them once.
        span = (fs, k_lo, k_hi)
        kernel = self._tap_kernel
        same_taps = kernel is not None and kernel.paths is paths and kernel.span == span
        if kernel is None or not same_taps or kernel.rf_hz != f_tx:
            ahead = self._kernels_ahead.pop(paths, None)  # built by the tracer with the paths
            if ahead is not None and ahead.span == span and ahead.rf_hz == f_tx:
                kernel = ahead
            elif same_taps:
                kernel = _TapKernel(paths, span, kernel.columns, f_tx, _carrier_phase(paths, f_tx))
            else:
                kernel = _TapKernel.build(paths, fs, f_tx)
            self._tap_kernel = kernel
        if amplitudes is None:
            tx_deg, rx_deg = tx.heading_deg(), rx.heading_deg()
            if tx.floor_horn() and rx.floor_horn():  # most paths on both side-lobe floors
                return kernel.horn_taps((tx.antenna, tx_deg), (rx.antenna, rx_deg))
            amplitudes = path_amplitudes(
                paths,
                tx_field=tx.field_for_beam(tx_beam),
                rx_field=rx.field_for_beam(rx_beam),
                tx_heading_deg=tx_deg,
                rx_heading_deg=rx_deg,
            )
        return kernel.taps(amplitudes)

    def noise_power_mw(self, name: str, sample_rate_hz: float) -> float:
        """Thermal noise power kT·fs·F at node ``name``'s receiver, in mW."""
        nf = self.node(name).noise_figure_db
        return BOLTZMANN_J_K * NOISE_TEMPERATURE_K * sample_rate_hz * 10 ** (nf / 10) * 1e3

    def receive(
        self,
        name: str,
        t0_s: float,
        n_samples: int,
        sample_rate_hz: float,
        rf_center_hz: float,
        *,
        noise: bool = True,
        dtype: str = "complex128",
    ) -> np.ndarray:
        """I/Q at node ``name``'s antenna port for ``n_samples`` from world time ``t0_s``.

        Returns ``dtype`` in sqrt(mW) (a name, so it travels to a ``RemoteWorld`` as it is):
        "complex128" (the default), or "complex64", half the memory traffic, for a receiver
        that quantises to far fewer than float32's 24 bits anyway (an ADC: float32 rounding,
        a relative 6e-8, is a thousandth of a 14-bit LSB at full scale). Deterministic for
        the same world, node, start sample, length and dtype (noise is seeded from them), so
        the same capture repeats byte for byte.
        """
        n = int(n_samples)
        fs = float(sample_rate_hz)
        if n <= 0:
            raise SimulationError(f"node {name!r}: n_samples must be positive, got {n}")
        if np.dtype(dtype) not in (np.complex128, np.complex64):
            raise SimulationError(
                f"node {name!r}: dtype must be complex128 or complex64, got {dtype!r}"
            )
        dtype = np.dtype(dtype)
        n0 = round(t0_s * fs)  # first output sample on the fs grid
        # A long record's noise is drawn on the world's noise thread, first chunk first, while
        # this thread works out the channel (both release the GIL in their numerical kernels);
        # then this thread draws the chunks not yet taken, last first, until the two meet. Each
        # chunk has its own seed, so who draws it changes no bit; the transmissions are added
        # to the whole record in the same order as ever.
        drawing = noise and n >= NOISE_THREAD_MIN_SAMPLES
        if noise:
            draw = _NoiseDraw(self, name, n0, n, fs, dtype)
            y = draw.record
            if drawing:
                y_future = self._noise_thread().submit(draw.from_first)
            else:
                draw.from_first()
        else:
            y = np.zeros(n, dtype=dtype)
        with self._lock:
            rx = self.node(name)
            rx_runs = rx.beam_runs(n0 / fs, n, fs)
            adds = []
            for tr in self.transmissions:
                if tr.node == name:
                    continue
                add = self._contribution(tr, rx, n0, n, fs, float(rf_center_hz), rx_runs)
                if add is not None:
                    adds.append(add)
            if drawing:
                draw.from_last()
                y_future.result()
            for add in adds:
                add(y)
        return y

    def _noise_thread(self) -> ThreadPoolExecutor:
        """The world's one noise-drawing thread (started on first use)."""
        with self._lock:
            if self._noise_executor is None:
                self._noise_executor = ThreadPoolExecutor(1, thread_name_prefix="world-noise")
            return self._noise_executor

    def _contribution(
        self,
        tr: Transmission,
        rx: Node,
        n0: int,
        n: int,
        fs: float,
        f_rx: float,
        rx_runs: list[tuple[int, int, int]],
    ) -> Callable[[np.ndarray], None] | None:
        """What this transmission puts on the receiver's n samples from n0, as a function that
        adds it to the record (None when it puts nothing there). Called and applied under
        ``_lock``; whatever needs no record (a looped waveform's circular response) is done
        before the function is returned, so it overlaps the noise draw."""
        df = tr.rf_center_hz - f_rx
        if abs(df) >= fs / 2:
            return None  # outside the receiver's band
        paths = self.paths(tr.node, rx.name)
        if len(paths) == 0:
            return None
        k_lo, k_hi = _tap_span(paths, fs)
        if tr.t0_s * fs > n0 + n - k_lo or tr.end_s * fs < n0 - k_hi:
            return None  # not in flight during this window
        if not math.isclose(tr.sample_rate_hz, fs, rel_tol=1e-12):
            raise SimulationError(
                f"node {rx.name!r} samples at {fs:g} S/s but {tr.node!r} transmits at "
                f"{tr.sample_rate_hz:g} S/s; resampling between radios is not modelled"
            )
        tx = self.node(tr.node)
        link = _Link(tr, tx, rx, paths, fs, k_lo, k_hi)
        i0, i1 = n0 - k_hi, n0 + n - k_lo  # transmit samples that can reach this window
        tx_runs = tx.beam_runs(i0 / fs, i1 - i0, fs)
        a0 = round(tr.t0_s * fs)
        c: np.ndarray | None = None
        if (
            tr.periodic
            and len(tx_runs) == 1
            and len(rx_runs) == 1
            and a0 <= i0
            and (tr.end_s == math.inf or round(tr.end_s * fs) >= i1)
        ):
            # a looped waveform on for the whole window through one beam pair: the received
            # samples are a circular convolution over one period, y[m] = c[(m - k_lo - a0) mod N]
            h = self._impulse_response(link, tx_runs[0][2], rx_runs[0][2])
            c = tr.circular_response(h)

        def add(acc: np.ndarray) -> None:
            out = acc if df == 0 else np.zeros(n, dtype=acc.dtype)
            if c is not None:
                period = len(tr.samples)
                _add_period(out, c, period, (n0 - k_lo - a0) % period)
            else:
                self._convolve_runs(link, i0, n0, tx_runs, rx_runs, out)
            if df:
                m = np.arange(n0, n0 + n, dtype=float)
                out *= np.exp(2j * np.pi * df * m / fs)
                acc += out

        return add

    def _convolve_runs(
        self,
        link: _Link,
        i0: int,
        n0: int,
        tx_runs: list[tuple[int, int, int]],
        rx_runs: list[tuple[int, int, int]],
        out: np.ndarray,
    ) -> None:
        """Add each (TX run, RX run) piece of the transmission, convolved with its taps, to out."""
        tr, fs, k_lo, k_hi = link.tr, link.fs, link.k_lo, link.k_hi
        n_taps = k_hi - k_lo + 1
        pair_taps = self._beam_pair_taps(link, tx_runs, rx_runs)
        spectra: dict[tuple[int, int, int], np.ndarray] = {}
        for s, e, tb in tx_runs:
            offset, seg = tr.sounding(i0 + s, i0 + e, fs)  # its silence adds nothing
            if seg.size == 0:
                continue
            s, e = s + offset, s + offset + seg.size
            # this TX run reaches output indices [s + i0 + k_lo - n0, e - 1 + i0 + k_hi - n0]
            reach_lo = s + i0 + k_lo - n0
            reach_hi = e + i0 + k_hi - n0
            for rs, re_, rb in rx_runs:
                lo, hi = max(rs, reach_lo), min(re_, reach_hi)
                if hi <= lo:
                    continue
                # output (reach_lo + q) = sum_j seg[q - j] h[j]: only seg[a:b] reaches [lo, hi)
                q0 = lo - reach_lo
                a, b = max(0, q0 - n_taps + 1), min(len(seg), q0 + (hi - lo))
                full = _convolve(seg[a:b], pair_taps(tb, rb), spectra, (tb, rb))
                out[lo:hi] += full[q0 - a : q0 - a + (hi - lo)]

    def _beam_pair_taps(
        self,
        link: _Link,
        tx_runs: list[tuple[int, int, int]],
        rx_runs: list[tuple[int, int, int]],
    ) -> Callable[[int, int], np.ndarray]:
        """taps(tx beam, rx beam): the impulse response of each beam pair, computed once."""
        paths, tx, rx = link.paths, link.tx, link.rx
        taps: dict[tuple[int, int], np.ndarray] = {}
        # many beam pairs: each beam's pattern at the paths' angles once, not once per pair;
        # (gain g_tx) g_rx is path_amplitudes' own product, so the taps are the same bits
        per_beam = len(tx_runs) * len(rx_runs) > 2
        unit = replace(paths, gain=np.ones(len(paths), dtype=complex)) if per_beam else None
        headings = {"tx_heading_deg": tx.heading_deg(), "rx_heading_deg": rx.heading_deg()}
        tx_part: dict[int, np.ndarray] = {}
        rx_part: dict[int, np.ndarray] = {}

        def pair(tb: int, rb: int) -> np.ndarray:
            h = taps.get((tb, rb))
            if h is not None:
                return h
            amplitudes = None
            if unit is not None:
                if tb not in tx_part:
                    tx_part[tb] = path_amplitudes(
                        paths, tx_field=tx.field_for_beam(tb), rx_field=_isotropic, **headings
                    )
                if rb not in rx_part:
                    rx_part[rb] = path_amplitudes(
                        unit, tx_field=_isotropic, rx_field=rx.field_for_beam(rb), **headings
                    )
                amplitudes = tx_part[tb] * rx_part[rb]
            h = self._impulse_response(link, tb, rb, amplitudes)
            taps[(tb, rb)] = h
            return h

        return pair

    # ------------------------------------------------------------------ truth
    def truth(self) -> dict[str, Any]:
        """Scenario and node poses as the simulator uses them (for ``truth/``)."""
        with self._lock:
            return {
                "scenario": self.scenario.name,
                "carrier_hz": self.carrier_hz,
                "seed": self.seed,
                "channel": self.channel,
                "nodes": {
                    n.name: {
                        "position_m": [float(v) for v in n.position_m],
                        "heading_deg": n.heading_deg(),
                        "kind": "array" if n.codebook else "antenna" if n.antenna else "iso",
                    }
                    for n in self.nodes.values()
                },
            }
