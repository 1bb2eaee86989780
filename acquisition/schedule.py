"""Beam schedules: what switches when during an SSB sweep, and the orientation sets.

Pure data built from a validated config (campaign plans, the steps that use these, are in
:mod:`acquisition.plan`):

1. The **SSB beam sweep** of the bistatic SLAM system (``angle-based-slam-5g-mmwave.txt``
   II-B, III-A, III-C): which BS and UE beam each of the 64 SSBs of a frame uses, the sample
   at which each array's GPIO beam word must take effect, and the words themselves.
2. The **orientation sets** of the paper's Tables I and II: three or four (UE, BS) array
   orientation pairs per trajectory point, which together cover 360 deg.

SSB sweep timing
----------------
Exhaustive sweep [II-B1, II-B2]: "beam 0 is first fixed for receiving on the UE side in order
to measure the RSRPs of B_TX different beams sent by the PA. Subsequently, beam 1 to
B_RX - 1 on the UE side is fixed sequentially". With B_TX = B_RX = 8 and SSB index k
(0..63, in time order) that is

    BS beam = k mod 8,    UE beam = k div 8,

so the BS array switches before every SSB and the UE array before every eighth. The arrays
are switched from the USRP's GPIO "in strict accordance with the corresponding 5G NR SSB
resource" [III-A]; a beam word must therefore take effect *between* SSBs, never inside one.
The array needs < 300 ns to settle after a switch [III-B]. A word that takes effect
``guard`` samples before the SSB's first CP sample leaves the settling transient entirely
before the SSB when ``guard >= ceil(300 ns * fs)``: 37 samples at 122.88 MS/s (36.9 rounded
up). :func:`ssb_sweep`'s default guard is exactly that, derived from the sample rate; the
configs use 40 (326 ns). A shorter guard (32 = 260 ns, say) is not fatal, since the rest of
the transient falls in the first CP, but it eats into the CP's multipath margin, so
:meth:`acquisition.plan.Plan.check` reports it.

Where the previous SSB ends less than ``guard`` samples before the next begins, the guard
cannot be honoured. That happens in TS 38.213 4.1 case D, whose blocks at symbols 4 and 8
(and 16 and 20) of each 28-symbol group are back to back: zero samples apart. The paper's
own pattern (symbols 2 and 8) leaves at least two symbols (2192 samples) between blocks.
:func:`ssb_sweep` then either raises (``on_short_gap="error"``, the default) or, with
``on_short_gap="clip"``, switches at the end of the previous SSB, i.e. at the first CP
sample of the next one, so the transient falls inside that CP (72 samples = 586 ns at
FFT 1024, longer than the 300 ns transient), which the receiver discards before its FFT.
Either way a beam never changes during an SSB; a transient that would reach past the first
CP into the FFT window is always an error.

At the UE the switch happens at the receive time, so it must also clear the previous SSB's
propagation delay: :attr:`SsbSweep.clearance_samples` (switch sample minus the previous
SSB's end) bounds the delay spread a UE switch tolerates.

GPIO words
----------
Each array is driven by a pin map (:class:`acquisition.config.GpioPinMap`): bit i of the beam
index on pin ``beam_bits[i]``, the TX/RX select pin high for TX (the BS transmits, the UE
receives, TDD), and a latch (strobe) pin. The array latches the beam pins (and TX/RX) on the
strobe's rising edge and settles within 300 ns after it. For each beam change at time t the
schedule writes the data word with the strobe low ``latch_setup`` before t, then the same
word with the strobe high at t (the edge: the "switch" time of this module); the next change's
data word lowers the strobe again, so it must come at least ``latch_hold`` after the edge, and
a final word lowers it ``latch_hold`` after the last edge. This is the strobe protocol of
``instruments/phased_array.py`` (``PhasedArray.schedule_beams``, 100 ns setup and hold); the
word packing (``BeamPinMap.word``) and the strobe sequence (``strobe_sequence``) are defined
there once and used here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np

from acquisition.config import (
    BistaticCampaign,
    BistaticPlan,
    GpioPinMap,
    OrientationPair,
)
from acquisition.nr import (
    SSB_N_SYMBOLS,
    SSB_PER_BURST,
    Numerology,
    ssb_start_samples,
    ssb_start_symbols,
)
from instruments.checks import integer
from instruments.phased_array import BeamPinMap, strobe_sequence

__all__ = [
    "ARRAY_SWITCHING_TIME_S",
    "LATCH_HOLD_S",
    "LATCH_SETUP_S",
    "TABLE_II_ORIENTATIONS",
    "TABLE_I_ORIENTATIONS",
    "SsbSweep",
    "orientation_sets",
    "paper_orientations",
    "ssb_sweep",
    "sweep_from_config",
    "switching_samples",
]

ARRAY_SWITCHING_TIME_S = 300e-9
"""Beam switching time of the mmPSA-1808 phased array, "less than 300 ns" [III-B]."""

LATCH_SETUP_S = 100e-9
"""Beam data on the GPIO pins this long before the strobe's rising edge (13 samples)."""
LATCH_HOLD_S = 100e-9
"""Beam data held this long after the strobe's rising edge before the pins change again."""

Side = Literal["bs", "ue"]
GapPolicy = Literal["error", "clip"]
_SIDES = ("bs", "ue")


# ============================================================================ GPIO words


def _words(beams: np.ndarray, pins: BeamPinMap, *, tx: bool, latch: bool) -> np.ndarray:
    """GPIO word per beam index (``BeamPinMap.word``, the one definition of the packing)."""
    return np.array([pins.word(int(b), tx=tx, latch=latch) for b in beams], dtype=np.int64)


# ============================================================================ SSB sweep


def _time_to_samples(name: str, time_s: object, numerology: Numerology) -> int:
    """ceil(time_s * fs): whole samples covering a duration (exact multiples do not round up)."""
    if not isinstance(numerology, Numerology):
        raise TypeError(f"numerology must be a Numerology, got {type(numerology).__name__}")
    if (
        isinstance(time_s, bool)
        or not isinstance(time_s, int | float)
        or not math.isfinite(time_s)
        or time_s < 0
    ):
        raise ValueError(f"{name} must be a finite duration >= 0 s, got {time_s!r}")
    return math.ceil(time_s * numerology.sample_rate_hz - 1e-9)


def switching_samples(
    numerology: Numerology, switching_time_s: float = ARRAY_SWITCHING_TIME_S
) -> int:
    """Samples the array's beam switch takes: ceil(t_switch * fs) (37 at 122.88 MS/s, 300 ns)."""
    return _time_to_samples("switching_time_s", switching_time_s, numerology)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class SsbSweep:
    """The exhaustive 8 x 8 beam sweep of one frame, SSB by SSB (build with :func:`ssb_sweep`).

    Arrays have one entry per SSB k = 0..63 in time order. Sample indices count from the
    frame's first sample; ``switch_sample`` may be negative (the word for SSB 0 is written at
    the end of the previous frame).
    """

    numerology: Numerology
    pattern: str
    n_bs_beams: int
    n_ue_beams: int
    guard_samples: int
    switching_samples: int
    latch_setup_samples: int
    latch_hold_samples: int
    bs_pins: BeamPinMap
    ue_pins: BeamPinMap
    ssb_index: np.ndarray  # k
    bs_beam: np.ndarray  # k mod n_bs_beams
    ue_beam: np.ndarray  # k div n_bs_beams
    start_sample: np.ndarray  # first CP sample of the SSB's first symbol (the PSS)
    end_sample: np.ndarray  # one past the SSB's last sample
    switch_sample: np.ndarray  # where both arrays' words for SSB k take effect
    clearance_samples: np.ndarray  # switch_sample - end of the previous SSB (>= 0)
    first_cp_samples: np.ndarray  # CP length of the SSB's first symbol
    bs_word: np.ndarray = field(repr=False)  # BS word (TX), latch high
    ue_word: np.ndarray = field(repr=False)  # UE word (RX), latch high

    def __post_init__(self) -> None:
        # every array is a read-only copy, however the sweep is built (ssb_sweep, replace)
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                object.__setattr__(self, f.name, _readonly(value))

    # ----------------------------------------------------------------- derived arrays
    @property
    def n_ssb(self) -> int:
        return int(self.ssb_index.size)

    @property
    def sample_rate_hz(self) -> float:
        return self.numerology.sample_rate_hz

    @property
    def start_offset_s(self) -> np.ndarray:
        """Start of each SSB (first CP sample) from the frame start, in seconds."""
        return self.start_sample / self.sample_rate_hz

    @property
    def switch_offset_s(self) -> np.ndarray:
        """Time each SSB's beam words take effect, from the frame start, in seconds."""
        return self.switch_sample / self.sample_rate_hz

    @property
    def guard_used_samples(self) -> np.ndarray:
        """Samples between each switch and its SSB's start (the guard, or less where clipped)."""
        return self.start_sample - self.switch_sample

    @property
    def transient_in_cp_samples(self) -> np.ndarray:
        """Samples of each SSB's first CP that the switching transient still occupies (>= 0)."""
        return np.maximum(self.switching_samples - self.guard_used_samples, 0)

    def beams(self, side: Side) -> np.ndarray:
        """Beam index per SSB for ``side`` ("bs" or "ue")."""
        return self.bs_beam if _check_side(side) == "bs" else self.ue_beam

    def words(self, side: Side, *, latch: bool = True) -> np.ndarray:
        """GPIO word per SSB for ``side``: TX words for the BS, RX words for the UE."""
        if _check_side(side) == "bs":
            return _words(self.bs_beam, self.bs_pins, tx=True, latch=latch)
        return _words(self.ue_beam, self.ue_pins, tx=False, latch=latch)

    # ----------------------------------------------------------------- timed events
    def _changes(
        self, frame_start_s: float, side: Side, n_frames: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(switch sample from frame_start, SSB position) of every beam change, merged."""
        if not (isinstance(frame_start_s, int | float) and math.isfinite(frame_start_s)):
            raise ValueError(f"frame_start_s must be a finite time in s, got {frame_start_s!r}")
        if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
            raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
        beams = np.tile(self.beams(side), n_frames)
        frame = np.repeat(np.arange(n_frames), self.n_ssb)
        samples = frame * self.numerology.samples_per_frame + np.tile(self.switch_sample, n_frames)
        keep = np.ones(beams.size, dtype=bool)
        keep[1:] = beams[1:] != beams[:-1]
        return samples[keep], np.flatnonzero(keep) % self.n_ssb

    def events(
        self, frame_start_s: float, side: Side, *, n_frames: int = 1
    ) -> list[tuple[float, int]]:
        """(time_s, beam) of every beam change of ``side`` over ``n_frames`` frames.

        ``frame_start_s`` is the time of the first frame's first sample on the node's clock
        (transmit time at the BS, receive time at the UE). Consecutive SSBs with the same beam
        are merged, so the UE side has one event per eight SSBs; the first SSB always has one.
        """
        samples, k = self._changes(frame_start_s, side, n_frames)
        beams = self.beams(side)[k]
        fs = self.sample_rate_hz
        return [(frame_start_s + s / fs, int(b)) for s, b in zip(samples, beams, strict=True)]

    def gpio_events(
        self, frame_start_s: float, side: Side, *, n_frames: int = 1
    ) -> list[tuple[float, int]]:
        """(time_s, word) timed GPIO writes of ``side`` that latch its beams at :meth:`events`.

        Per beam change at time t: the data word with the strobe low at
        ``t - latch_setup_samples / fs``, the same word with the strobe high at t (the
        rising edge that latches); after the last change, the word with the strobe low
        ``latch_hold_samples / fs`` later. Ascending in time. See the module docstring.
        """
        fs = self.sample_rate_hz
        return strobe_sequence(
            self.events(frame_start_s, side, n_frames=n_frames),
            self.bs_pins if side == "bs" else self.ue_pins,
            tx=side == "bs",
            setup_s=self.latch_setup_samples / fs,
            hold_s=self.latch_hold_samples / fs,
        )


def _check_side(side: object) -> Side:
    if side not in _SIDES:
        raise ValueError(f"side must be 'bs' or 'ue', got {side!r}")
    return side  # type: ignore[return-value]


def _ssb_ends(numerology: Numerology, pattern: str) -> np.ndarray:
    """One past the last sample of each SSB (the start of the symbol after its fourth)."""
    symbols = ssb_start_symbols(pattern, scs_khz=numerology.scs_khz)
    starts = np.append(numerology.symbol_start_samples().ravel(), numerology.samples_per_frame)
    return starts[symbols + SSB_N_SYMBOLS]


def _exhaustive_beam_counts(n_bs_beams: object, n_ue_beams: object) -> tuple[int, int]:
    """BS and UE beam counts whose pairs are the 64 SSBs of a burst, one pair each."""
    n_bs = integer("n_bs_beams", n_bs_beams, 1)
    n_ue = integer("n_ue_beams", n_ue_beams, 1)
    if n_bs * n_ue != SSB_PER_BURST:
        raise ValueError(
            f"an exhaustive sweep needs n_bs_beams * n_ue_beams = {SSB_PER_BURST} SSBs, got "
            f"{n_bs} * {n_ue} = {n_bs * n_ue}"
        )
    return n_bs, n_ue


def _check_guard_fits(
    numerology: Numerology,
    pattern: str,
    guard: int,
    start: np.ndarray,
    prev_end: np.ndarray,
    changes: np.ndarray,
) -> None:
    """Every beam change ``guard`` samples before its SSB must come after the previous SSB
    ends (``on_short_gap="error"``); the first that does not is named."""
    gap = start - prev_end
    short = np.flatnonzero(changes & (gap < guard))
    if not short.size:
        return
    i = int(short[0])
    fs = numerology.sample_rate_hz
    prev = f"SSB {i - 1}" if i else f"SSB {start.size - 1} of the previous frame"
    raise ValueError(
        f"guard_samples={guard} ({guard / fs * 1e9:.0f} ns) does not fit before SSB {i} of "
        f"the {pattern!r} burst: it starts {int(gap[i])} samples after {prev} ends "
        f"({short.size} SSBs are affected), so the beam would change during {prev}; "
        f"expected guard_samples <= {int(gap[short].min())}, or on_short_gap='clip' to "
        "switch at the previous SSB's end (the transient then falls in the cyclic prefix)"
    )


def _check_transient_in_cp(
    t_switch: int, switch: np.ndarray, start: np.ndarray, first_cp: np.ndarray
) -> None:
    """The switching transient must end within each SSB's first cyclic prefix."""
    late = np.flatnonzero(switch + t_switch > start + first_cp)
    if late.size:
        i = int(late[0])
        raise ValueError(
            f"the {t_switch}-sample beam switching transient before SSB {i} would run "
            f"{int(switch[i] + t_switch - start[i] - first_cp[i])} samples past its first "
            f"cyclic prefix ({int(first_cp[i])} samples) into the FFT window; expected a "
            f"guard of at least {t_switch - int(first_cp[i])} samples there"
        )


def _check_latch_fits(setup: int, hold: int, switch: np.ndarray, samples_per_frame: int) -> None:
    """Latch setup and hold must fit between consecutive beam switches (the sweep repeats)."""
    spacing = np.diff(np.append(switch, switch[0] + samples_per_frame))
    if hold + setup > spacing.min():
        raise ValueError(
            f"latch hold + setup ({hold} + {setup} samples) must fit in the "
            f"{int(spacing.min())} samples between consecutive beam switches"
        )


def ssb_sweep(
    numerology: Numerology,
    pattern: Literal["paper", "case_d"],
    *,
    n_bs_beams: int = 8,
    n_ue_beams: int = 8,
    guard_samples: int | None = None,
    bs_pins: GpioPinMap | None = None,
    ue_pins: GpioPinMap | None = None,
    on_short_gap: GapPolicy = "error",
    switching_time_s: float = ARRAY_SWITCHING_TIME_S,
    latch_setup_s: float = LATCH_SETUP_S,
    latch_hold_s: float = LATCH_HOLD_S,
) -> SsbSweep:
    """The exhaustive beam sweep over the 64 SSBs of a frame [II-B1, II-B2, III-C].

    SSB k (time order, ``acquisition.nr.ssb_start_samples``) uses BS beam ``k mod n_bs_beams``
    and UE beam ``k div n_bs_beams``; ``n_bs_beams * n_ue_beams`` must be 64. Both arrays'
    words take effect ``guard_samples`` before the SSB's first CP sample; ``None`` means the
    array switching time rounded up to whole samples (:func:`switching_samples`, 37 at
    122.88 MS/s). ``on_short_gap`` decides what happens where the previous SSB ends less
    than the guard earlier: ``"error"`` raises ``ValueError``, ``"clip"`` switches right at
    the previous SSB's end (module docstring). A transient that would outlast the SSB's
    first cyclic prefix raises ``ValueError`` in both cases.
    """
    if not isinstance(numerology, Numerology):
        raise TypeError(f"numerology must be a Numerology, got {type(numerology).__name__}")
    n_bs, n_ue = _exhaustive_beam_counts(n_bs_beams, n_ue_beams)
    if on_short_gap not in ("error", "clip"):
        raise ValueError(f"on_short_gap must be 'error' or 'clip', got {on_short_gap!r}")
    bs_pins = BeamPinMap.coerce(GpioPinMap() if bs_pins is None else bs_pins)
    ue_pins = BeamPinMap.coerce(GpioPinMap() if ue_pins is None else ue_pins)
    t_switch = switching_samples(numerology, switching_time_s)
    guard = t_switch if guard_samples is None else integer("guard_samples", guard_samples, 0)
    setup = max(_time_to_samples("latch_setup_s", latch_setup_s, numerology), 1)
    hold = max(_time_to_samples("latch_hold_s", latch_hold_s, numerology), 1)

    start = ssb_start_samples(numerology, pattern)  # validates pattern and scs
    end = _ssb_ends(numerology, pattern)
    k = np.arange(start.size)
    bs_beam, ue_beam = k % n_bs, k // n_bs
    # the previous SSB of SSB 0 is the last SSB of the previous frame (the sweep repeats)
    prev_end = np.roll(end, 1)
    prev_end[0] -= numerology.samples_per_frame
    changes = (bs_beam != np.roll(bs_beam, 1)) | (ue_beam != np.roll(ue_beam, 1))
    if on_short_gap == "error":
        _check_guard_fits(numerology, pattern, guard, start, prev_end, changes)
    switch = np.maximum(start - guard, prev_end)
    first_cp = numerology.cp_lengths_frame().ravel()[
        ssb_start_symbols(pattern, scs_khz=numerology.scs_khz)
    ]
    _check_transient_in_cp(t_switch, switch, start, first_cp)
    _check_latch_fits(setup, hold, switch, numerology.samples_per_frame)
    return SsbSweep(
        numerology=numerology,
        pattern=pattern,
        n_bs_beams=n_bs,
        n_ue_beams=n_ue,
        guard_samples=guard,
        switching_samples=t_switch,
        latch_setup_samples=setup,
        latch_hold_samples=hold,
        bs_pins=bs_pins,
        ue_pins=ue_pins,
        ssb_index=k,
        bs_beam=bs_beam,
        ue_beam=ue_beam,
        start_sample=start,
        end_sample=end,
        switch_sample=switch,
        clearance_samples=switch - prev_end,
        first_cp_samples=first_cp,
        bs_word=_words(bs_beam, bs_pins, tx=True, latch=True),
        ue_word=_words(ue_beam, ue_pins, tx=False, latch=True),
    )


def sweep_from_config(
    campaign: BistaticCampaign, *, on_short_gap: GapPolicy | None = None
) -> SsbSweep:
    """The :func:`ssb_sweep` a bistatic config describes (numerology, pattern, guard, pins)."""
    if not isinstance(campaign, BistaticCampaign):
        raise TypeError(f"campaign must be a BistaticCampaign, got {type(campaign).__name__}")
    w, inst = campaign.waveform, campaign.instruments
    return ssb_sweep(
        Numerology(w.scs_khz, w.fft_size),
        w.burst_pattern,
        n_bs_beams=inst.bs_array.n_beams,
        n_ue_beams=inst.ue_array.n_beams,
        guard_samples=w.guard_samples,
        bs_pins=inst.bs_array.gpio,
        ue_pins=inst.ue_array.gpio,
        on_short_gap=w.on_short_gap if on_short_gap is None else on_short_gap,
    )


# ============================================================================ orientations


def _pair(ue_deg: float, bs_deg: float, points: tuple[int, int] | None = None) -> OrientationPair:
    return OrientationPair(ue_deg=ue_deg, bs_deg=bs_deg, points=points)


TABLE_I_ORIENTATIONS: tuple[OrientationPair, ...] = (
    _pair(0.0, 0.0),
    _pair(90.0, 90.0),
    _pair(180.0, 153.4, (1, 25)),
    _pair(180.0, 180.0, (26, 50)),
    _pair(-45.0, 135.0, (1, 25)),
    _pair(45.0, 225.0, (26, 50)),
)
"""Table I (scenario 1, empty hall, grid points 1-50): O1..O4, four pairs at every point."""

TABLE_II_ORIENTATIONS: tuple[OrientationPair, ...] = (
    _pair(-26.6, 0.0, (1, 10)),
    _pair(0.0, 0.0, (11, 65)),
    _pair(225.0, 153.4, (1, 10)),
    _pair(180.0, 180.0, (11, 65)),
    _pair(-26.6, 243.4, (1, 10)),
    _pair(180.0, 0.0, (11, 65)),
)
"""Table II (scenario 2, corridor, grid points 1-65): O1..O3, three pairs at every point."""


def paper_orientations(table: Literal["I", "II"]) -> list[OrientationPair]:
    """The orientation pairs (the paper's alpha_u, alpha_pa) of Table I or Table II.

    Each pair's ``points`` is the 1-based range of grid points it applies to; at any point
    the applicable pairs, in order, are the table's O1, O2, O3 (, O4) columns.
    """
    if table == "I":
        return list(TABLE_I_ORIENTATIONS)
    if table == "II":
        return list(TABLE_II_ORIENTATIONS)
    raise ValueError(f"table must be 'I' or 'II', got {table!r}")


def orientation_sets(plan: BistaticPlan, n_points: int) -> list[list[OrientationPair]]:
    """The orientation pairs measured at each of ``n_points`` trajectory points (0-based)."""
    if not isinstance(plan, BistaticPlan):
        raise TypeError(f"plan must be a BistaticPlan, got {type(plan).__name__}")
    n_points = integer("n_points", n_points, 0)
    return [plan.orientations_at(i) for i in range(n_points)]
