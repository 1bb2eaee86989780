"""CP-OFDM modulation and demodulation on an NR numerology (TS 38.211 5.3.1).

Subcarrier mapping
    A grid of shape (n_symbols, n_subcarriers) holds contiguous active subcarriers in
    ascending frequency. Subcarrier k (0-based) sits at baseband frequency
    (k - n_subcarriers // 2 + subcarrier_offset) · Δf and therefore in FFT bin
    (k - n_subcarriers // 2 + subcarrier_offset) mod fft_size. DC *is* used: with zero
    offset, k = n_subcarriers // 2 is the DC bin, as in NR, which reserves no DC subcarrier:
    the 38.211 5.3.1 baseband signal puts subcarrier k at (k + k0 - N_grid N_sc / 2) Δf, so
    with k0 = 0 the grid centre is at the carrier. The optional uplink 7.5 kHz shift is not
    applied. The shifted band must fit in the sampled band (no aliasing).

Power convention
    The IFFT is scaled by fft_size / sqrt(n_subcarriers), so the mean power of the time
    samples of a symbol (over its fft_size useful samples, and in expectation over the CP)
    equals the mean power of its n_subcarriers grid values: a grid of unit-power symbols
    gives a unit-power waveform whatever the FFT size. Demodulation applies the inverse
    scale, so RE values come back unchanged (round trip exact to float precision).

Timing
    Each symbol is its cyclic prefix (the last N_CP samples of the useful part) followed by
    the fft_size useful samples. Symbol m takes the CP length of frame symbol
    first_symbol + m (long on the first symbol of every 0.5 ms), wrapping into the next frame.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sp_fft

from acquisition.nr._checks import check_int
from acquisition.nr.numerology import Numerology


def _check_numerology(numerology: object) -> Numerology:
    if not isinstance(numerology, Numerology):
        raise TypeError(f"numerology must be a Numerology, got {type(numerology).__name__}")
    return numerology


def _check_band(n_subcarriers: int, fft_size: int) -> int:
    n_subcarriers = check_int("n_subcarriers", n_subcarriers, 1)
    if n_subcarriers > fft_size:
        raise ValueError(f"n_subcarriers ({n_subcarriers}) must not exceed fft_size ({fft_size})")
    return n_subcarriers


def subcarrier_indices(n_subcarriers: int, subcarrier_offset: int = 0) -> np.ndarray:
    """Signed subcarrier numbers k - n_subcarriers // 2 + subcarrier_offset, ascending."""
    n_subcarriers = check_int("n_subcarriers", n_subcarriers, 1)
    subcarrier_offset = check_int("subcarrier_offset", subcarrier_offset)
    return np.arange(n_subcarriers) - n_subcarriers // 2 + subcarrier_offset


def subcarrier_fft_bins(
    n_subcarriers: int, fft_size: int, subcarrier_offset: int = 0
) -> np.ndarray:
    """FFT bin of each grid subcarrier: (k - n_subcarriers // 2 + subcarrier_offset) mod N.

    The shifted band must stay inside the sampled band, subcarrier numbers in
    -fft_size/2 .. fft_size/2 - 1, so that no subcarrier aliases onto another frequency.
    """
    n_subcarriers = _check_band(n_subcarriers, fft_size)
    index = subcarrier_indices(n_subcarriers, subcarrier_offset)
    if index[0] < -fft_size // 2 or index[-1] >= fft_size // 2:
        raise ValueError(
            f"subcarrier_offset {subcarrier_offset} moves subcarriers {index[0]}..{index[-1]} "
            f"outside the sampled band -{fft_size // 2}..{fft_size // 2 - 1} (fft_size "
            f"{fft_size})"
        )
    return index % fft_size


def subcarrier_frequencies_hz(
    n_subcarriers: int, numerology: Numerology, subcarrier_offset: int = 0
) -> np.ndarray:
    """Baseband frequency of each grid subcarrier, (k - n // 2 + offset) · Δf, ascending."""
    numerology = _check_numerology(numerology)
    subcarrier_fft_bins(n_subcarriers, numerology.fft_size, subcarrier_offset)  # validates
    return subcarrier_indices(n_subcarriers, subcarrier_offset) * numerology.scs_hz


def _symbol_layout(
    numerology: Numerology, first_symbol: int, n_symbols: int
) -> tuple[np.ndarray, np.ndarray]:
    cp = numerology.cp_lengths_run(first_symbol, n_symbols)
    starts = np.zeros(n_symbols, dtype=np.int64)
    np.cumsum(cp[:-1] + numerology.fft_size, out=starts[1:])
    return cp, starts


def ofdm_symbol_layout(
    numerology: Numerology, n_symbols: int, *, first_symbol: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(cp_lengths, start_samples) of ``n_symbols`` symbols as :func:`ofdm_modulate` lays them.

    ``start_samples[m]`` is the index, within the modulated output, of symbol m's first CP
    sample; its useful part starts ``cp_lengths[m]`` samples later.
    """
    return _symbol_layout(_check_numerology(numerology), first_symbol, n_symbols)


def ofdm_modulate(
    grid: np.ndarray,
    numerology: Numerology,
    *,
    first_symbol: int = 0,
    subcarrier_offset: int = 0,
) -> np.ndarray:
    """Time samples (complex128, with cyclic prefixes) of a (n_symbols, n_subcarriers) grid.

    See the module docstring for the subcarrier mapping, the power convention and which CP
    each symbol gets. The output length is sum(N_CP + fft_size) over the symbols.
    """
    numerology = _check_numerology(numerology)
    values = np.asarray(grid)
    if values.ndim != 2 or not np.issubdtype(values.dtype, np.number):
        raise ValueError(
            f"grid must be a 2-D numeric array (n_symbols, n_subcarriers), "
            f"got shape {values.shape} dtype {values.dtype}"
        )
    n_symbols, n_subcarriers = values.shape
    fft_size = numerology.fft_size
    bins = subcarrier_fft_bins(n_subcarriers, fft_size, subcarrier_offset)
    if n_symbols == 0:
        raise ValueError("grid must hold at least one OFDM symbol")
    cp, starts = _symbol_layout(numerology, first_symbol, n_symbols)

    spectrum = np.zeros((n_symbols, fft_size), dtype=np.complex128)
    spectrum[:, bins] = values
    useful = np.fft.ifft(spectrum, axis=1) * (fft_size / np.sqrt(n_subcarriers))

    out = np.empty(int(starts[-1] + cp[-1] + fft_size), dtype=np.complex128)
    out[(starts + cp)[:, None] + np.arange(fft_size)] = useful
    for cp_len in np.unique(cp):  # at most two distinct CP lengths: a vectorised copy each
        rows = np.flatnonzero(cp == cp_len)
        out[starts[rows][:, None] + np.arange(cp_len)] = useful[rows, fft_size - cp_len :]
    return out


def ofdm_demodulate(
    samples: np.ndarray,
    numerology: Numerology,
    n_symbols: int,
    n_subcarriers: int,
    *,
    first_symbol: int = 0,
    subcarrier_offset: int = 0,
) -> np.ndarray:
    """Resource grid (n_symbols, n_subcarriers) from time samples: drop each CP, FFT, pick bins.

    The exact inverse of :func:`ofdm_modulate` with the same arguments. ``samples[0]`` must
    be the first CP sample of frame symbol ``first_symbol``; samples after the last symbol
    are ignored. A delay of d samples (0 <= d <= every CP in the run) multiplies RE k by
    exp(-j 2π f_k d / fs), the OFDM radar phase ramp. Single-precision samples give a
    complex64 grid (the FFTs run in single precision), others complex128.
    """
    numerology = _check_numerology(numerology)
    x = np.asarray(samples)
    if x.ndim != 1 or not np.issubdtype(x.dtype, np.number):
        raise ValueError(f"samples must be a 1-D numeric array, got shape {x.shape}")
    n_symbols = check_int("n_symbols", n_symbols, 1)
    fft_size = numerology.fft_size
    bins = subcarrier_fft_bins(n_subcarriers, fft_size, subcarrier_offset)
    cp, starts = _symbol_layout(numerology, first_symbol, n_symbols)
    needed = int(starts[-1] + cp[-1] + fft_size)
    if x.size < needed:
        raise ValueError(
            f"{n_symbols} symbols from frame symbol {first_symbol} need {needed} samples, "
            f"got {x.size}"
        )
    single = x.dtype in (np.float32, np.complex64)
    windows = np.empty((n_symbols, fft_size), dtype=np.complex64 if single else np.complex128)
    for m, first in enumerate((starts + cp).tolist()):  # each symbol's useful part, CP dropped
        windows[m] = x[first : first + fft_size]
    spectrum = sp_fft.fft(windows, axis=1, overwrite_x=True)
    # the bins are one band wrapped around DC: at most two runs of consecutive bins, copied
    # as slices (a fancy-index gather of every RE cost more than the FFT)
    grid = np.empty((n_symbols, bins.size), dtype=spectrum.dtype)
    cuts = np.flatnonzero(np.diff(bins) != 1) + 1
    for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), bins.size], strict=True):
        grid[:, lo:hi] = spectrum[:, bins[lo] : bins[lo] + hi - lo]
    grid *= grid.real.dtype.type(np.sqrt(bins.size) / fft_size)
    return grid
