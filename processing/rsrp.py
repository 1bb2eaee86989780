"""SSB detection and RSRP of the bistatic beam sweep: eq. (5), the RSRP matrix of eq. (8) and
its grouping over orientation pairs (``angle-based-slam-5g-mmwave.txt`` II-B, III-B/C, IV-A).

One capture is one 10 ms frame seen by the UE. Its 64 SS/PBCH blocks (TS 38.211 7.4.3.1;
the paper's burst at symbols 2 and 8 of every slot of subframes 0-3, III-C) each used one
beam pair of the exhaustive sweep: SSB k with BS beam k mod 8 and UE beam k div 8 (II-B2,
:func:`acquisition.schedule.ssb_sweep`). This module turns the I/Q into RSRP per beam pair.

Frame timing from the PSS
-------------------------
The capture starts near the frame start, at an unknown offset of up to
``max_offset_samples`` either way, possibly with a small carrier frequency offset (CFO).
The PSS (TS 38.211 7.4.2.2, symbol 0 of every SSB) is the same in all 64 blocks, so the
frame timing is the lag f that maximises the PSS correlation energy summed over all of them,

    M(f) = sum_k sum_s |c_{k,s}(f)|^2,   c_{k,s}(f) = sum_{m in segment s} x[f + u_k + m] p*[m],

with p the time-domain PSS (the useful 1024 samples of a symbol carrying only the PSS) and
u_k the frame sample where SSB k's PSS useful part starts. p is split into four segments of
256 samples that are combined non-coherently, so a CFO Δf costs about
sinc^2(Δf · 256 / fs) of the correlation (0.03 dB at 20 kHz, 0.2 dB at 60 kHz = half a
subcarrier) instead of sinc^2(Δf · 1024 / fs) (0.4 dB and 3.9 dB). The offset must stay
below half the spacing of consecutive PSS (the blocks all carry the same PSS, so larger
shifts are ambiguous).
The CFO is then estimated from the phase advance between consecutive segments,

    Δf = fs · arg(sum_k sum_s c_{k,s+1} c*_{k,s}) / (2 π Δm),

Δm the spacing of the segments' energy centroids (~256 samples; unambiguous to ±240 kHz),
and removed before the OFDM demodulation.

Detection, missing and corrupted SSBs
-------------------------------------
Each SSB's PSS is tested at the common timing with the normalised correlation

    ρ_k = sum_s |c_{k,s}|^2 / sum_s (||x_{k,s}||^2 ||p_s||^2)   (0 <= ρ_k <= 1),

which equals SNR_w / (1 + SNR_w) for a flat channel, SNR_w the signal-to-noise ratio over
the whole sampled band. For noise alone ρ_k is about Gamma(4) / 1024 distributed (mean
1/256); the default threshold 0.03 (SNR_w = -15 dB, i.e. -6 dB per resource element since
the PSS occupies 127 of the 1024 bins) is exceeded by noise with probability ~3e-10. An
SSB below it is reported **missing** (not received: blanked, blocked, or below
sensitivity), as is one whose samples are not all inside the capture; its RSRP is NaN
rather than a guess. A detected SSB is **corrupted** when any of
its samples is not finite, reaches ``clip_amplitude`` (a saturated ADC), or when its
channel changes inside the block: the power on the same subcarriers differs between the
PSS (symbol 0) and SSS (symbol 2) REs, or between the DM-RS REs of symbols 1 and 3, by more
than ``max_power_step_db`` (a beam switched mid-block, a burst of interference). Near the
detection threshold the DM-RS comparison (60 REs each) exceeds 3 dB by noise alone with
probability ~1e-4.

RSRP, eq. (5)
-------------
With y_n the received and s_n the known value of the n-th of the N_s known REs of a symbol
(PSS, SSS, PBCH DM-RS: :func:`acquisition.nr.ssb_known_subcarriers`, ascending subcarrier),

    r = 1 / (N_s - 1) | sum_{n=0}^{N_s-2} y_n y*_{n+1} / (s_n s*_{n+1}) |.       (5)

Each term is H_n H*_{n+1} plus noise terms whose mean is zero (the noise of different
subcarriers is uncorrelated, footnote 2 of the paper), so r estimates |H|^2, the received
power per RE of a unit-power reference, without the noise bias of a mean |y_n|^2. A common
phase (CFO, phase noise) cancels in each product. The four symbols of an SSB share one beam
pair, so the sum runs over the adjacent pairs of all four symbols (126 + 59 + 150 + 59 =
394 pairs for any cell id) inside one modulus, normalised by their count. Pairs are 1
(PSS, SSS), 4 (DM-RS) or 12 (across the SSS gap) subcarriers apart, so a residual timing
offset of d samples turns their terms by 2π Δk d / N; at the PSS timing (d = 0 for the
strongest path) that costs nothing.

Units. ``ofdm_demodulate`` scales REs so that a symbol's mean sample power equals the mean
power of its 240 REs; the power of one RE (a tone of amplitude A has power |A|^2) is
therefore |Y_k|^2 / 240 = |X_k / N|^2 with X the unnormalised FFT of N = fft_size samples.
Samples in sqrt(mW) give RSRP in mW per RE; full-scale samples are converted with
``dbm_per_full_scale``, the power in dBm of a unit-magnitude sample stream (0 for sqrt(mW)).

RSRP matrix, eq. (8), and its grouping
--------------------------------------
:func:`rsrp_matrix` reshapes the 64 values of one orientation pair into the 8 x 8 matrix of
eq. (8): row j and column i hold r_{i,j}, BS (PA) beam i and UE beam j, both in the order of
the angle dictionary of eq. (7) (:meth:`~instruments.codebook.DftCodebook.dictionary_beam_order`:
5, 6, 7, 0, 1, 2, 3, 4), so rows run over ascending array angle of arrival and columns over
ascending array angle of departure. Orientation compensation (eq. (1), (2)): a beam at
dictionary angle θ of an array with orientation α points at the global azimuth θ + α
(counterclockwise from +x, wrapped to (-180, 180]; :class:`acquisition.config.OrientationPair`).

:func:`group_rsrp_matrices` groups the orientation pairs into the paper's R = [R_{p,q}]:
row block p is the p-th distinct UE orientation, column block q the q-th distinct BS
orientation, so every row is one global AoA and every column one global AoD. With three
orientations 120 deg apart this is the paper's 24 x 24 matrix; the tables' sets (Table I:
four pairs, Table II: three pairs with repeated orientations) give 32 x 32 or 16 x 16 with
the unmeasured blocks empty (NaN in dBm, zero power). Blocks are placed in ascending
orientation angle, starting after the largest gap between orientations, so neighbouring
blocks are neighbours in angle as the successive-cancellation support boxes of
:mod:`processing.angle_extract` assume.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike
from scipy.fft import next_fast_len

from acquisition.nr import (
    N_ID_CELL_MAX,
    SSB_N_SUBCARRIERS,
    SSB_N_SYMBOLS,
    SSB_PER_BURST,
    SSB_PSS_SUBCARRIERS,
    SSB_PSS_SYMBOL,
    SSB_SSS_SYMBOL,
    Numerology,
    ofdm_demodulate,
    ofdm_modulate,
    pss,
    ssb_grid,
    ssb_known_subcarriers,
    ssb_start_symbols,
)
from acquisition.schedule import SsbSweep
from instruments.antennas import wrap_angle_deg
from instruments.checks import instance, integer
from instruments.codebook import DftCodebook

__all__ = [
    "DEFAULT_MAX_OFFSET_SAMPLES",
    "DEFAULT_MAX_POWER_STEP_DB",
    "DEFAULT_PSS_THRESHOLD",
    "PSS_SEGMENTS",
    "SSB_CORRUPTED",
    "SSB_MISSING",
    "SSB_OK",
    "FrameTiming",
    "RsrpMatrix",
    "SweepRsrp",
    "adjacent_product_rsrp",
    "estimate_frame_timing",
    "group_rsrp_matrices",
    "measure_sweep_rsrp",
    "pss_time_replica",
    "rsrp_matrix",
]

SSB_OK = "ok"
SSB_MISSING = "missing"
SSB_CORRUPTED = "corrupted"

DEFAULT_PSS_THRESHOLD = 0.03
"""Normalised PSS correlation ρ above which an SSB counts as received (module docstring)."""
DEFAULT_MAX_OFFSET_SAMPLES = 1024
"""Largest |capture offset| from the frame start searched, in samples (8.3 us at 122.88 MS/s)."""
DEFAULT_MAX_POWER_STEP_DB = 3.0
"""Largest power change on the same subcarriers inside one SSB before it counts as corrupted."""
PSS_SEGMENTS = 4
"""Segments of the PSS correlated coherently and combined non-coherently (CFO tolerance)."""

_ORIENTATION_TOL_DEG = 1e-6
_EMPTY_PSS_SUBCARRIERS = np.setdiff1d(np.arange(SSB_N_SUBCARRIERS), SSB_PSS_SUBCARRIERS)
"""Subcarriers of SSB symbol 0 that TS 38.211 Table 7.4.3.1-1 sets to zero: a noise probe."""


# ============================================================================ argument checks


def _check_real(name: str, value: object, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0.0):
        expected = "a positive, finite number" if positive else "a finite number"
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return v


def _check_samples(samples: object) -> np.ndarray:
    x = np.asarray(samples)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"samples must be a non-empty 1-D array of I/Q, got shape {x.shape}")
    if x.dtype == np.bool_ or not np.issubdtype(x.dtype, np.number):
        raise TypeError(f"samples must be numeric (complex I/Q), got dtype {x.dtype}")
    return x


def _gather(x: np.ndarray, index: np.ndarray) -> np.ndarray:
    """x[index] as complex128, zero where ``index`` falls outside the capture."""
    inside = (index >= 0) & (index < x.size)
    out = np.zeros(index.shape, dtype=np.complex128)
    out[inside] = x[index[inside]]
    return out


# ============================================================================ PSS and timing


def pss_time_replica(
    numerology: Numerology, n_id2: int, *, subcarrier_offset: int = 0
) -> np.ndarray:
    """Useful part (fft_size samples, no CP) of an OFDM symbol carrying only the PSS.

    The PSS d_PSS of TS 38.211 7.4.2.2 on SSB subcarriers 56..182 (Table 7.4.3.1-1), all
    other REs zero, modulated with :func:`acquisition.nr.ofdm_modulate`'s scaling.
    """
    numerology = instance("numerology", numerology, Numerology, "a Numerology")
    grid = np.zeros((1, SSB_N_SUBCARRIERS), dtype=np.complex128)
    grid[0, SSB_PSS_SUBCARRIERS] = pss(n_id2)
    # frame symbol 1 has a normal CP; the useful part does not depend on it
    symbol = ofdm_modulate(grid, numerology, first_symbol=1, subcarrier_offset=subcarrier_offset)
    return symbol[-numerology.fft_size :]


@dataclass(frozen=True, eq=False)
class FrameTiming:
    """Frame timing found from the PSS of a capture (:func:`estimate_frame_timing`).

    ``frame_start_sample`` is the capture index of frame sample 0 as received (it includes
    the propagation delay of the strongest path; negative when the capture started late);
    ``None`` when no SSB's PSS passed the threshold. ``pss_metric`` is ρ_k per SSB.
    """

    frame_start_sample: int | None
    cfo_hz: float
    pss_metric: np.ndarray
    detected: np.ndarray


def _min_pss_spacing(numerology: Numerology, pattern: str) -> int:
    starts = numerology.symbol_start_samples().ravel()[
        ssb_start_symbols(pattern, scs_khz=numerology.scs_khz)
    ]
    gaps = np.diff(np.append(starts, starts[0] + numerology.samples_per_frame))
    return int(gaps.min())


def estimate_frame_timing(
    samples: ArrayLike,
    numerology: Numerology,
    pattern: str,
    n_id_cell: int,
    *,
    subcarrier_offset: int = 0,
    max_offset_samples: int = DEFAULT_MAX_OFFSET_SAMPLES,
    pss_threshold: float = DEFAULT_PSS_THRESHOLD,
) -> FrameTiming:
    """Frame start and CFO of a one-frame capture from the PSS of its SSBs (module docstring).

    Searches lags -``max_offset_samples`` .. +``max_offset_samples`` around the nominal frame
    start (capture sample 0) with the segmented PSS correlation, jointly over all 64 SSB
    positions of ``pattern``, then tests each SSB's PSS against ``pss_threshold``.
    Non-finite samples are treated as zero here (the SSB holding them is flagged by
    :func:`measure_sweep_rsrp`).
    """
    numerology = instance("numerology", numerology, Numerology, "a Numerology")
    x = _check_samples(samples)
    n_id_cell = integer("n_id_cell", n_id_cell, 0, N_ID_CELL_MAX)
    max_offset = integer("max_offset_samples", max_offset_samples, 0)
    spacing = _min_pss_spacing(numerology, pattern)
    if 2 * max_offset >= spacing:
        raise ValueError(
            f"max_offset_samples={max_offset} is ambiguous: consecutive PSS of the {pattern!r} "
            f"burst are {spacing} samples apart, so expected max_offset_samples < {spacing // 2}"
        )
    threshold = _check_real("pss_threshold", pss_threshold, positive=True)
    if threshold >= 1.0:
        raise ValueError(
            f"pss_threshold must be in (0, 1) (a normalised correlation), got {threshold}"
        )

    n_fft = numerology.fft_size
    replica = pss_time_replica(numerology, n_id_cell % 3, subcarrier_offset=subcarrier_offset)
    seg_len = n_fft // PSS_SEGMENTS
    in_segment = np.arange(n_fft)[None, :] // seg_len == np.arange(PSS_SEGMENTS)[:, None]
    segments = np.where(in_segment, replica[None, :], 0.0)  # (segments, n_fft), zero-padded
    power = np.abs(segments) ** 2
    seg_energy = np.sum(power, axis=1)
    centroid = power @ np.arange(n_fft) / seg_energy
    centroid_step = float(np.mean(np.diff(centroid)))

    symbols = ssb_start_symbols(pattern, scs_khz=numerology.scs_khz)
    starts = numerology.symbol_start_samples().ravel()[symbols]
    useful = starts + numerology.cp_lengths_frame().ravel()[symbols]  # (64,)

    # correlation for every lag at once: one FFT per SSB window, one per replica segment
    window_len = 2 * max_offset + n_fft
    n_corr = next_fast_len(window_len)
    index = useful[:, None] - max_offset + np.arange(window_len)
    windows = _gather(x, index)
    windows[~np.isfinite(windows)] = 0.0
    spectra = np.fft.fft(windows, n_corr, axis=1)
    seg_spectra = np.conj(np.fft.fft(segments, n_corr, axis=1))
    corr = np.fft.ifft(spectra[:, None, :] * seg_spectra[None, :, :], axis=2)
    corr = corr[:, :, : 2 * max_offset + 1]  # (64, segments, lags)
    metric = np.sum(np.abs(corr) ** 2, axis=(0, 1))
    best = int(np.argmax(metric))

    c = corr[:, :, best]  # (64, segments)
    aligned = windows[:, best : best + n_fft].reshape(symbols.size, PSS_SEGMENTS, seg_len)
    window_energy = np.sum(np.abs(aligned) ** 2, axis=2)
    denominator = np.sum(window_energy * seg_energy[None, :], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(denominator > 0, np.sum(np.abs(c) ** 2, axis=1) / denominator, 0.0)
    detected = rho > threshold
    if not np.any(detected):
        return FrameTiming(None, math.nan, rho, detected)
    z = np.sum(c[detected, 1:] * np.conj(c[detected, :-1]))
    cfo_hz = float(np.angle(z) * numerology.sample_rate_hz / (2.0 * np.pi * centroid_step))
    return FrameTiming(best - max_offset, cfo_hz, rho, detected)


# ============================================================================ eq. (5)


def adjacent_product_rsrp(received: ArrayLike, known: ArrayLike) -> np.ndarray:
    """Eq. (5) along the last axis: |sum_n y_n y*_{n+1} / (s_n s*_{n+1})| / (N_s - 1).

    ``received`` holds y_n and ``known`` the transmitted reference values s_n of N_s >= 2
    known REs in ascending subcarrier order (shapes broadcast; the result drops the last
    axis). The units are those of |y|^2 per unit |s|^2.
    """
    y = np.asarray(received)
    s = np.asarray(known)
    if y.ndim == 0 or s.ndim == 0 or y.shape[-1] != s.shape[-1] or y.shape[-1] < 2:
        raise ValueError(
            f"received and known must hold the same N_s >= 2 REs along the last axis, got "
            f"shapes {y.shape} and {s.shape}"
        )
    if np.any(s == 0):
        raise ValueError("known reference values s_n must be non-zero (eq. (5) divides by them)")
    terms = (y[..., :-1] * np.conj(y[..., 1:])) / (s[..., :-1] * np.conj(s[..., 1:]))
    return np.abs(np.sum(terms, axis=-1)) / (y.shape[-1] - 1)


@lru_cache(maxsize=8)
def _known_pairs(n_id_cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(symbol, subcarrier n, subcarrier n+1) of every adjacent known-RE pair of an SSB."""
    sym, ka, kb = [], [], []
    for l, k in enumerate(ssb_known_subcarriers(n_id_cell)):
        sym.append(np.full(k.size - 1, l))
        ka.append(k[:-1])
        kb.append(k[1:])
    out = tuple(np.concatenate(a) for a in (sym, ka, kb))
    for a in out:
        a.flags.writeable = False
    return out  # type: ignore[return-value]


@lru_cache(maxsize=8)
def _reference_grids(n_id_cell: int) -> np.ndarray:
    """The (64, 4, 240) grids of the burst's SSBs (only the known REs are used)."""
    grids = np.stack([ssb_grid(n_id_cell, i, l_max=SSB_PER_BURST) for i in range(SSB_PER_BURST)])
    grids.flags.writeable = False
    return grids


def _ssb_rsrp_re(grids: np.ndarray, n_id_cell: int) -> np.ndarray:
    """Eq. (5) over all adjacent known-RE pairs of each SSB's four symbols, (64,) in |Y|^2."""
    sym, ka, kb = _known_pairs(n_id_cell)
    ref = _reference_grids(n_id_cell)
    terms = (grids[:, sym, ka] * np.conj(grids[:, sym, kb])) / (
        ref[:, sym, ka] * np.conj(ref[:, sym, kb])
    )
    return np.abs(np.sum(terms, axis=1)) / sym.size


# ============================================================================ one capture


@dataclass(frozen=True, eq=False)
class SweepRsrp:
    """The 64 SSBs of one captured frame: timing, detection status, eq. (5) RSRP, beam pairs.

    Per-SSB arrays have one entry per SSB k in time order. ``rsrp_dbm`` is NaN unless the
    status is ``"ok"``; ``reason`` says why an SSB is missing or corrupted. ``snr_db`` is the
    RSRP over the noise per RE measured on the zero REs of the PSS symbol.
    """

    frame_start_sample: int | None
    cfo_hz: float
    n_bs_beams: int
    n_ue_beams: int
    ssb_index: np.ndarray
    bs_beam: np.ndarray
    ue_beam: np.ndarray
    pss_metric: np.ndarray
    status: np.ndarray
    reason: tuple[str, ...]
    rsrp_dbm: np.ndarray
    noise_dbm_per_re: np.ndarray
    snr_db: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """Mask of the SSBs whose RSRP is usable (status ``"ok"``)."""
        return self.status == SSB_OK

    @property
    def missing(self) -> np.ndarray:
        """Indices of the SSBs with no PSS above the threshold (or not in the capture)."""
        return np.flatnonzero(self.status == SSB_MISSING)

    @property
    def corrupted(self) -> np.ndarray:
        """Indices of the SSBs received but unusable (see the module docstring)."""
        return np.flatnonzero(self.status == SSB_CORRUPTED)

    def pair_rsrp_dbm(self) -> np.ndarray:
        """r_{i,j} in dBm, shape (n_bs_beams, n_ue_beams): BS beam i, UE beam j; NaN if unusable."""
        out = np.full((self.n_bs_beams, self.n_ue_beams), np.nan)
        out[self.bs_beam, self.ue_beam] = self.rsrp_dbm
        return out

    def pair_noise_dbm(self) -> np.ndarray:
        """Noise per RE in dBm per pair, laid out as :meth:`pair_rsrp_dbm`; NaN if unusable."""
        out = np.full((self.n_bs_beams, self.n_ue_beams), np.nan)
        ok = self.valid
        out[self.bs_beam[ok], self.ue_beam[ok]] = self.noise_dbm_per_re[ok]
        return out


def measure_sweep_rsrp(
    samples: ArrayLike,
    sweep: SsbSweep,
    n_id_cell: int,
    *,
    dbm_per_full_scale: float = 0.0,
    subcarrier_offset: int = 0,
    max_offset_samples: int = DEFAULT_MAX_OFFSET_SAMPLES,
    pss_threshold: float = DEFAULT_PSS_THRESHOLD,
    max_power_step_db: float = DEFAULT_MAX_POWER_STEP_DB,
    clip_amplitude: float | None = None,
) -> SweepRsrp:
    """RSRP (eq. (5), dBm per RE) of each SSB of a one-frame capture, with its beam pair.

    ``sweep`` is the schedule the frame was transmitted with (numerology, burst pattern,
    BS/UE beam per SSB). ``dbm_per_full_scale`` is the power in dBm of unit-magnitude
    samples (0 for samples in sqrt(mW)); ``clip_amplitude``, if given, is the |I| or |Q|
    at which the ADC saturates. Timing, detection and corruption tests: module docstring.
    """
    sweep = instance("sweep", sweep, SsbSweep, "an acquisition.schedule.SsbSweep (from ssb_sweep)")
    x = _check_samples(samples)
    n_id_cell = integer("n_id_cell", n_id_cell, 0, N_ID_CELL_MAX)
    dbm_fs = _check_real("dbm_per_full_scale", dbm_per_full_scale)
    step_db = _check_real("max_power_step_db", max_power_step_db, positive=True)
    clip = (
        None
        if clip_amplitude is None
        else _check_real("clip_amplitude", clip_amplitude, positive=True)
    )
    timing = estimate_frame_timing(
        x,
        sweep.numerology,
        sweep.pattern,
        n_id_cell,
        subcarrier_offset=subcarrier_offset,
        max_offset_samples=max_offset_samples,
        pss_threshold=pss_threshold,
    )
    result = dict(
        frame_start_sample=timing.frame_start_sample,
        cfo_hz=timing.cfo_hz,
        n_bs_beams=sweep.n_bs_beams,
        n_ue_beams=sweep.n_ue_beams,
        ssb_index=sweep.ssb_index.copy(),
        bs_beam=sweep.bs_beam.copy(),
        ue_beam=sweep.ue_beam.copy(),
        pss_metric=timing.pss_metric,
    )
    if timing.frame_start_sample is None:
        return SweepRsrp(**result, **_SsbVerdicts(sweep.n_ssb).fields())
    blocks = _ssb_blocks(x, sweep, timing, clip, subcarrier_offset)
    verdicts = _judge_ssbs(blocks, timing, n_id_cell, dbm_fs, pss_threshold, step_db, clip)
    return SweepRsrp(**result, **verdicts.fields())


class _SsbVerdicts:
    """Per-SSB status, reason, RSRP, noise and SNR, filled in by ``_judge_ssbs``."""

    def __init__(self, n: int) -> None:
        self.status = np.full(n, SSB_MISSING, dtype="<U9")
        self.reason = ["no PSS above the detection threshold"] * n
        self.rsrp_dbm = np.full(n, np.nan)
        self.noise_dbm = np.full(n, np.nan)
        self.snr_db = np.full(n, np.nan)

    def fields(self) -> dict[str, object]:
        """The ``SweepRsrp`` fields these verdicts fill."""
        return dict(
            status=self.status,
            reason=tuple(self.reason),
            rsrp_dbm=self.rsrp_dbm,
            noise_dbm_per_re=self.noise_dbm,
            snr_db=self.snr_db,
        )


@dataclass(frozen=True)
class _SsbBlocks:
    """The SSBs of one frame, cut out of the capture, CFO-removed and demodulated."""

    first: np.ndarray  # first sample of each SSB in the capture
    last: np.ndarray  # one past its last sample
    inside: np.ndarray  # all its samples are inside the capture
    finite: np.ndarray  # none of its samples is NaN or infinite
    clipped: np.ndarray  # some |I| or |Q| reaches the clip level
    grids: np.ndarray  # (n_ssb, 4, 240) resource grids


def _ssb_blocks(
    x: np.ndarray,
    sweep: SsbSweep,
    timing: FrameTiming,
    clip: float | None,
    subcarrier_offset: int,
) -> _SsbBlocks:
    """Cut each SSB of the frame found at ``timing`` out of ``x``, remove the CFO, demodulate."""
    numerology = sweep.numerology
    n = sweep.n_ssb
    f = timing.frame_start_sample
    first = f + sweep.start_sample
    last = f + sweep.end_sample  # one past
    inside = (first >= 0) & (last <= x.size)
    symbols = ssb_start_symbols(sweep.pattern, scs_khz=numerology.scs_khz)
    length = int(np.max(sweep.end_sample - sweep.start_sample))
    index = first[:, None] + np.arange(length)
    raw = _gather(x, index)
    finite = np.all(np.isfinite(raw), axis=1)
    clipped = np.zeros(n, dtype=bool)
    if clip is not None:
        clipped = np.any((np.abs(raw.real) >= clip) | (np.abs(raw.imag) >= clip), axis=1)
    raw[~np.isfinite(raw)] = 0.0
    phase = np.exp(-2j * np.pi * timing.cfo_hz * index / numerology.sample_rate_hz)
    windows = raw * phase

    grids = np.zeros((n, SSB_N_SYMBOLS, SSB_N_SUBCARRIERS), dtype=np.complex128)
    for k in range(n):  # one 4-symbol demodulation per SSB
        grids[k] = ofdm_demodulate(
            windows[k],
            numerology,
            SSB_N_SYMBOLS,
            SSB_N_SUBCARRIERS,
            first_symbol=int(symbols[k]),
            subcarrier_offset=subcarrier_offset,
        )
    return _SsbBlocks(first, last, inside, finite, clipped, grids)


def _judge_ssbs(
    blocks: _SsbBlocks,
    timing: FrameTiming,
    n_id_cell: int,
    dbm_fs: float,
    pss_threshold: float,
    step_db: float,
    clip: float | None,
) -> _SsbVerdicts:
    """RSRP, noise and SNR of each SSB, with the detection and corruption tests of the docstring."""
    grids = blocks.grids
    n = grids.shape[0]
    # power of one RE = |Y|^2 / 240 (module docstring, "Units"), in mW after the calibration
    to_mw_per_re = 10.0 ** (dbm_fs / 10.0) / SSB_N_SUBCARRIERS
    rsrp_mw = _ssb_rsrp_re(grids, n_id_cell) * to_mw_per_re
    noise_mw = np.mean(np.abs(grids[:, SSB_PSS_SYMBOL, _EMPTY_PSS_SUBCARRIERS]) ** 2, axis=1)
    noise_mw = noise_mw * to_mw_per_re
    step = _power_steps_db(grids, n_id_cell)

    with np.errstate(divide="ignore"):
        all_rsrp_dbm = 10.0 * np.log10(rsrp_mw)
        all_noise_dbm = 10.0 * np.log10(noise_mw)
    out = _SsbVerdicts(n)
    for k in range(n):
        if not blocks.inside[k]:
            out.reason[k] = (
                f"SSB samples {blocks.first[k]}..{blocks.last[k] - 1} not all inside the capture"
            )
            continue
        if not timing.detected[k]:
            out.reason[k] = (
                f"no PSS above the detection threshold (rho = {timing.pss_metric[k]:.4f} <= "
                f"{pss_threshold})"
            )
            continue
        out.status[k] = SSB_CORRUPTED
        if not blocks.finite[k]:
            out.reason[k] = "non-finite samples in the SSB"
        elif blocks.clipped[k]:
            out.reason[k] = f"samples reach the clip level {clip} (ADC saturated)"
        elif step[k] > step_db:
            out.reason[k] = (
                f"power changes by {step[k]:.1f} dB on the same subcarriers inside the SSB "
                f"(more than {step_db} dB): the channel or beam changed mid-block"
            )
        else:
            out.status[k] = SSB_OK
            out.reason[k] = ""
            out.rsrp_dbm[k] = all_rsrp_dbm[k]
        out.noise_dbm[k] = all_noise_dbm[k]
        out.snr_db[k] = all_rsrp_dbm[k] - all_noise_dbm[k]
    return out


def _power_steps_db(grids: np.ndarray, n_id_cell: int) -> np.ndarray:
    """Largest |power ratio| in dB between SSB symbols on the same known subcarriers, (64,).

    PSS (symbol 0) against SSS (symbol 2) on subcarriers 56..182, and the DM-RS of symbol 1
    against that of symbol 3 (the same subcarriers, v = N_ID^cell mod 4).
    """
    known = ssb_known_subcarriers(n_id_cell)
    power = np.abs(grids) ** 2
    pss_p = np.mean(power[:, SSB_PSS_SYMBOL, SSB_PSS_SUBCARRIERS], axis=1)
    sss_p = np.mean(power[:, SSB_SSS_SYMBOL, SSB_PSS_SUBCARRIERS], axis=1)
    dmrs1 = np.mean(power[:, 1, known[1]], axis=1)
    dmrs3 = np.mean(power[:, 3, known[3]], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.abs(10.0 * np.log10(np.stack([pss_p / sss_p, dmrs1 / dmrs3])))
    return np.nan_to_num(np.max(steps, axis=0), nan=0.0, posinf=np.inf)


# ============================================================================ eq. (8) and R


@dataclass(frozen=True, eq=False)
class RsrpMatrix:
    """An RSRP matrix with global angles: one orientation pair (eq. (8)) or the grouped R.

    ``rsrp_dbm[row, col]`` is the RSRP received with the UE beam of the row and the BS beam
    of the column (NaN: not measured or unusable). ``aoa_deg[row]`` / ``aod_deg[col]`` are
    the orientation-compensated global azimuths (dictionary angle + orientation, wrapped to
    (-180, 180]) of those beams; ``ue_beam``, ``bs_beam`` their codebook indices and
    ``ue_orientation_deg``, ``bs_orientation_deg`` the orientation (the paper's alpha) of
    the array each row / column was measured with. ``noise_dbm_per_re[row, col]``, when
    known, is the noise power per RE measured with that cell's SSBs (:class:`SweepRsrp`,
    the zero REs of the PSS symbol; NaN where not measured), which lets Angle-Extract stop
    at the noise (:mod:`processing.angle_extract`); ``None`` when no noise was measured.
    """

    rsrp_dbm: np.ndarray
    aoa_deg: np.ndarray
    aod_deg: np.ndarray
    ue_beam: np.ndarray
    bs_beam: np.ndarray
    ue_orientation_deg: np.ndarray
    bs_orientation_deg: np.ndarray
    noise_dbm_per_re: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.rsrp_dbm.shape  # type: ignore[return-value]

    @property
    def measured(self) -> np.ndarray:
        """Mask of the cells that hold a measured RSRP (-inf dBm, zero power, counts)."""
        return ~np.isnan(self.rsrp_dbm)

    @property
    def power_mw(self) -> np.ndarray:
        """RSRP in mW per RE, zero where nothing was measured (the energy of Algorithm 1)."""
        with np.errstate(invalid="ignore"):
            return np.where(self.measured, 10.0 ** (self.rsrp_dbm / 10.0), 0.0)


def _check_codebook(name: str, codebook: object) -> DftCodebook:
    if codebook is None:
        return DftCodebook()
    if not isinstance(codebook, DftCodebook):
        raise TypeError(f"{name} must be an instruments.codebook.DftCodebook, got {codebook!r}")
    return codebook


def rsrp_matrix(
    pair_rsrp_dbm: ArrayLike | SweepRsrp,
    *,
    ue_orientation_deg: float,
    bs_orientation_deg: float,
    bs_codebook: DftCodebook | None = None,
    ue_codebook: DftCodebook | None = None,
    noise_dbm_per_re: ArrayLike | None = None,
) -> RsrpMatrix:
    """The RSRP matrix R_{p,q} of eq. (8) for one orientation pair, orientation-compensated.

    ``pair_rsrp_dbm[i, j]`` is r_{i,j} (BS beam i, UE beam j, :meth:`SweepRsrp.pair_rsrp_dbm`)
    or a :class:`SweepRsrp`. Row ``m`` of the result is UE beam ``ue_order[m]`` and column
    ``n`` BS beam ``bs_order[n]``, with the orders of the eq. (7) dictionary (5, 6, 7, 0, 1,
    2, 3, 4 for the default codebook), so ``R[m, n] = r[bs_order[n], ue_order[m]]``. The
    orientations are the paper's alpha_u and alpha_pa (degrees; Tables I/II).
    ``noise_dbm_per_re`` (same layout as ``pair_rsrp_dbm``; a :class:`SweepRsrp` brings its
    own) is the measured noise per RE of each pair, kept in the matrix's layout.
    """
    bs_cb = _check_codebook("bs_codebook", bs_codebook)
    ue_cb = _check_codebook("ue_codebook", ue_codebook)
    if isinstance(pair_rsrp_dbm, SweepRsrp):
        if noise_dbm_per_re is None:
            noise_dbm_per_re = pair_rsrp_dbm.pair_noise_dbm()
        pair_rsrp_dbm = pair_rsrp_dbm.pair_rsrp_dbm()
    r = np.asarray(pair_rsrp_dbm)
    if r.dtype == np.bool_ or not (
        np.issubdtype(r.dtype, np.floating) or np.issubdtype(r.dtype, np.integer)
    ):
        raise TypeError(f"pair_rsrp_dbm must be real numbers in dBm, got dtype {r.dtype}")
    expected = (bs_cb.n_beams, ue_cb.n_beams)
    if r.shape != expected:
        raise ValueError(
            f"pair_rsrp_dbm must have shape (n_bs_beams, n_ue_beams) = {expected}, indexed "
            f"[BS beam, UE beam], got {r.shape}"
        )
    r = r.astype(float)
    if np.any(np.isinf(r) & (r > 0)):
        raise ValueError("pair_rsrp_dbm must not contain +inf")
    alpha_ue = _check_real("ue_orientation_deg", ue_orientation_deg)
    alpha_bs = _check_real("bs_orientation_deg", bs_orientation_deg)
    ue_order = ue_cb.dictionary_beam_order()
    bs_order = bs_cb.dictionary_beam_order()
    matrix = r[np.ix_(bs_order, ue_order)].T
    noise = _pair_noise(noise_dbm_per_re, expected)
    return RsrpMatrix(
        rsrp_dbm=matrix,
        noise_dbm_per_re=None if noise is None else noise[np.ix_(bs_order, ue_order)].T,
        aoa_deg=wrap_angle_deg(ue_cb.dictionary_deg() + alpha_ue),
        aod_deg=wrap_angle_deg(bs_cb.dictionary_deg() + alpha_bs),
        ue_beam=ue_order.copy(),
        bs_beam=bs_order.copy(),
        ue_orientation_deg=np.full(ue_order.size, alpha_ue),
        bs_orientation_deg=np.full(bs_order.size, alpha_bs),
    )


def _pair_noise(noise_dbm_per_re: ArrayLike | None, shape: tuple[int, int]) -> np.ndarray | None:
    """``noise_dbm_per_re`` checked to be real dBm of shape (n_bs_beams, n_ue_beams), or None."""
    if noise_dbm_per_re is None:
        return None
    noise = np.asarray(noise_dbm_per_re)
    if noise.dtype == np.bool_ or not np.issubdtype(noise.dtype, np.number):
        raise TypeError(f"noise_dbm_per_re must be real numbers in dBm, got dtype {noise.dtype}")
    if noise.shape != shape or np.iscomplexobj(noise):
        raise ValueError(
            f"noise_dbm_per_re must be real dBm of shape (n_bs_beams, n_ue_beams) = {shape}, "
            f"got {noise.shape}"
        )
    return noise.astype(float)


def _distinct_orientations(values: Sequence[float]) -> np.ndarray:
    """Distinct orientations (mod 360) in ascending angle, starting after the largest gap."""
    wrapped = np.mod(np.asarray(values, dtype=float), 360.0)
    distinct: list[float] = []
    for v in wrapped:
        if not any(_same_angle(v, d) for d in distinct):
            distinct.append(float(v))
    ordered = np.sort(np.asarray(distinct))
    if ordered.size > 1:
        # gaps[i] follows ordered[i]; the last one wraps around. Ties keep plain ascending
        # order (0, 120, 240 stays so), otherwise the seam goes into the largest gap.
        gaps = np.diff(np.append(ordered, ordered[0] + 360.0))
        largest = gaps.size - 1 - int(np.argmax(gaps[::-1]))
        ordered = np.roll(ordered, -(largest + 1))
    return ordered


def _same_angle(a: float, b: float) -> bool:
    return abs(float(wrap_angle_deg(a - b))) < _ORIENTATION_TOL_DEG


def _block_of(value: float, distinct: np.ndarray) -> int:
    return next(i for i, d in enumerate(distinct) if _same_angle(value, d))


def group_rsrp_matrices(matrices: Sequence[RsrpMatrix]) -> RsrpMatrix:
    """The grouped matrix R = [R_{p,q}] over all orientation pairs (IV-A, after eq. (8)).

    Each input is one orientation pair's :func:`rsrp_matrix`. Row block p holds the p-th
    distinct UE orientation, column block q the q-th distinct BS orientation (module
    docstring for the order); R_{p,q} is the matrix measured with that pair, and blocks of
    pairs that were not measured are NaN. A pair given twice is an error.
    """
    if isinstance(matrices, RsrpMatrix) or not isinstance(matrices, Sequence):
        raise TypeError("matrices must be a sequence of RsrpMatrix (one per orientation pair)")
    if len(matrices) == 0:
        raise ValueError("matrices must hold at least one orientation pair's RsrpMatrix")
    for i, m in enumerate(matrices):
        instance(f"matrices[{i}]", m, RsrpMatrix, "an RsrpMatrix")
        if np.ptp(m.ue_orientation_deg) > 0 or np.ptp(m.bs_orientation_deg) > 0:
            raise ValueError(
                f"matrices[{i}] is already grouped; expected single orientation-pair matrices "
                "from rsrp_matrix"
            )
    ue_alpha = [float(m.ue_orientation_deg[0]) for m in matrices]
    bs_alpha = [float(m.bs_orientation_deg[0]) for m in matrices]
    ue_blocks = _distinct_orientations(ue_alpha)
    bs_blocks = _distinct_orientations(bs_alpha)

    # the rows (columns) of one block: taken from the first matrix with that orientation
    row_src: dict[int, RsrpMatrix] = {}
    col_src: dict[int, RsrpMatrix] = {}
    placed: dict[tuple[int, int], int] = {}
    for i, m in enumerate(matrices):
        p, q = _block_of(ue_alpha[i], ue_blocks), _block_of(bs_alpha[i], bs_blocks)
        if (p, q) in placed:
            raise ValueError(
                f"matrices[{placed[(p, q)]}] and matrices[{i}] are the same orientation pair "
                f"(UE {ue_alpha[i]:g} deg, BS {bs_alpha[i]:g} deg); give each pair once"
            )
        placed[(p, q)] = i
        for src, key, angles, name in (
            (row_src, p, m.aoa_deg, "UE"),
            (col_src, q, m.aod_deg, "BS"),
        ):
            ref = src.setdefault(key, m)
            ref_angles = ref.aoa_deg if name == "UE" else ref.aod_deg
            if ref_angles.shape != angles.shape or not np.allclose(
                wrap_angle_deg(ref_angles - angles), 0.0, atol=1e-9
            ):
                raise ValueError(
                    f"matrices[{i}] has different {name} beam angles than another matrix with "
                    f"the same {name} orientation; expected one codebook per side"
                )
    row_sizes = [row_src[p].shape[0] for p in range(ue_blocks.size)]
    col_sizes = [col_src[q].shape[1] for q in range(bs_blocks.size)]
    row_at = np.concatenate([[0], np.cumsum(row_sizes)])
    col_at = np.concatenate([[0], np.cumsum(col_sizes)])
    grouped = np.full((row_at[-1], col_at[-1]), np.nan)
    with_noise = all(m.noise_dbm_per_re is not None for m in matrices)
    noise = np.full_like(grouped, np.nan) if with_noise else None
    for (p, q), i in placed.items():
        block = (slice(row_at[p], row_at[p + 1]), slice(col_at[q], col_at[q + 1]))
        grouped[block] = matrices[i].rsrp_dbm
        if noise is not None:
            noise[block] = matrices[i].noise_dbm_per_re

    def stack(src: dict[int, RsrpMatrix], attr: str, n_blocks: int) -> np.ndarray:
        return np.concatenate([getattr(src[b], attr) for b in range(n_blocks)])

    return RsrpMatrix(
        rsrp_dbm=grouped,
        aoa_deg=stack(row_src, "aoa_deg", ue_blocks.size),
        aod_deg=stack(col_src, "aod_deg", bs_blocks.size),
        ue_beam=stack(row_src, "ue_beam", ue_blocks.size),
        bs_beam=stack(col_src, "bs_beam", bs_blocks.size),
        ue_orientation_deg=stack(row_src, "ue_orientation_deg", ue_blocks.size),
        bs_orientation_deg=stack(col_src, "bs_orientation_deg", bs_blocks.size),
        noise_dbm_per_re=noise,
    )
