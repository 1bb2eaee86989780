"""A simulated Keysight N5183B MXG: its state and SCPI command interpreter, without a transport.

:class:`SimulatedMXG` interprets SCPI program messages exactly as a driver sends them to the real
instrument (``sims.scpi_server`` puts it behind a raw socket or HiSLIP). It implements the
subset of the MXG command tree that mmsense uses; the SCPI grammar, error queue, common
commands and faults are those of :class:`sims.scpi_instrument.SimulatedScpiInstrument`.

Instrument behaviour modelled (N5183B):

* frequency range 9 kHz .. the frequency option's ceiling (520: 20 GHz, 532: 31.8 GHz,
  540: 40 GHz); power range from the attenuator option (see ``instruments.siggen``).
  Out-of-range values are refused with -222 and leave the setting unchanged.
* user power limit (``SOUR:POW:USER:MAX``, ``SOUR:POW:USER:ENAB``): with the limit enabled, a
  power request above it is clipped to the limit and reported as -221 "Settings conflict"; a
  limit lowered (or enabled) below the present power pulls the power down to it. *Assumption*:
  the Keysight programming guide available here does not state whether the MXG clips or refuses;
  the simulator clips (the safe reading) and reports the conflict so a driver notices either way.
* reference oscillator: ``ROSC:SOUR:AUTO ON|OFF`` lets the instrument switch to a 10 MHz signal
  at REF IN; ``ROSC:SOUR?`` reports the reference in use (INT/EXT). Lock status is bit 1
  ("10 MHz Ref Unlocked", value 2) of the Data Questionable Frequency Condition register,
  ``STAT:QUES:FREQ:COND?`` (Keysight Signal Generators Programming Guide, table "Data
  Questionable Frequency Condition Register Bits"). The simulated external reference locks when
  its frequency is within ``ext_ref_lock_range_hz`` of 10 MHz (a simulator parameter, not a
  data-sheet figure).
* ``*RST``: CW frequency to the option ceiling, power to the minimum settable level, RF off,
  modulation on, automatic reference selection on. The user power limit is *not* reset
  (assumption: it is a persistent user setting on the real instrument).

:func:`for_config` builds the simulator of a signal generator config section (the driver
registry's dry-run hook, :mod:`instruments.catalog`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from instruments.siggen import (
    FREQUENCY_OPTION_CEILING_HZ,
    N5183B_MIN_FREQUENCY_HZ,
    frequency_ceiling_hz,
    power_range_dbm,
)
from sims.scpi_instrument import (
    ERROR_QUEUE_CAPACITY,
    FAULTS,
    SCPI_ERROR_TEXT,
    ScpiError,
    SimReply,
    SimulatedSignalSource,
    bool_reply,
    boolean_setting,
    command,
    parse_boolean,
    state_query,
)

__all__ = [
    "ERROR_QUEUE_CAPACITY",
    "FAULTS",
    "SCPI_ERROR_TEXT",
    "MxgState",
    "ScpiError",
    "SimReply",
    "SimulatedMXG",
    "for_config",
]

REFERENCE_FREQUENCY_HZ = 10e6  # the MXG's REF IN expects 10 MHz
QUES_FREQ_REF_UNLOCKED_BIT = 1 << 1  # "10 MHz Ref Unlocked"


@dataclass(frozen=True)
class MxgState:
    """A consistent snapshot of the simulated generator (what the instrument is doing)."""

    frequency_hz: float
    power_dbm: float
    rf_on: bool
    mod_on: bool
    ref_auto: bool
    ext_ref_present: bool
    ext_ref_frequency_hz: float
    ext_ref_lock_range_hz: float
    user_max_dbm: float
    user_max_enabled: bool

    @property
    def ref_source(self) -> str:
        """The reference in use: ``EXT`` when auto-selection is on and a signal is present."""
        return "EXT" if (self.ref_auto and self.ext_ref_present) else "INT"

    @property
    def ref_locked(self) -> bool:
        """Whether the 10 MHz reference loop is locked (internal reference always locks)."""
        if self.ref_source == "INT":
            return True
        return abs(self.ext_ref_frequency_hz - REFERENCE_FREQUENCY_HZ) <= self.ext_ref_lock_range_hz

    @property
    def output_power_dbm(self) -> float:
        """Power at the RF output connector: the set level when RF is on, else -inf."""
        return self.power_dbm if self.rf_on else -math.inf


class SimulatedMXG(SimulatedSignalSource):
    """The simulated N5183B: state, SCPI interpreter, error queue, fault injection.

    ``options`` are the ``*OPT?`` strings; exactly one frequency option (e.g. ``"520"`` for a
    20 GHz unit, ``"532"`` for 31.8 GHz) is required, ``"1E1"`` adds the step attenuator.
    """

    MIN_FREQUENCY_HZ = N5183B_MIN_FREQUENCY_HZ

    def __init__(
        self,
        options: Iterable[str] = ("1E1", "1EA", "520", "UNT"),
        idn: str | None = None,
        *,
        serial: str = "MY00000001",
        firmware: str = "B.01.86",
        ext_ref_lock_range_hz: float = 10.0,
    ):
        opts = tuple(str(o).strip().upper() for o in options)
        freq_opts = [o for o in opts if o in FREQUENCY_OPTION_CEILING_HZ]
        if len(freq_opts) != 1:
            raise ValueError(
                f"options must contain exactly one frequency option of "
                f"{sorted(FREQUENCY_OPTION_CEILING_HZ)}, got {list(opts)}"
            )
        if not (math.isfinite(ext_ref_lock_range_hz) and ext_ref_lock_range_hz >= 0):
            raise ValueError(f"ext_ref_lock_range_hz must be >= 0, got {ext_ref_lock_range_hz!r}")
        super().__init__(
            MxgState(
                frequency_hz=frequency_ceiling_hz(opts),
                power_dbm=power_range_dbm(opts)[0],
                rf_on=False,
                mod_on=True,
                ref_auto=True,
                ext_ref_present=False,
                ext_ref_frequency_hz=REFERENCE_FREQUENCY_HZ,
                ext_ref_lock_range_hz=float(ext_ref_lock_range_hz),
                user_max_dbm=power_range_dbm(opts)[1],
                user_max_enabled=False,
            )
        )
        self.options = opts
        self.idn = idn or f"Keysight Technologies,N5183B,{serial},{firmware}"
        self.max_frequency_hz = frequency_ceiling_hz(opts)
        self.min_power_dbm, self.max_power_dbm = power_range_dbm(opts)

    # ------------------------------------------------------------------ world-side controls

    def set_external_reference(
        self, present: bool, frequency_hz: float = REFERENCE_FREQUENCY_HZ
    ) -> None:
        """Connect (``present=True``) or remove the 10 MHz signal at REF IN."""
        if not isinstance(present, bool):
            raise TypeError(f"present must be a bool, got {present!r}")
        if not (math.isfinite(frequency_hz) and frequency_hz > 0):
            raise ValueError(f"frequency_hz must be a positive number, got {frequency_hz!r}")
        self._update(ext_ref_present=present, ext_ref_frequency_hz=float(frequency_hz))

    # ------------------------------------------------------------------ command handlers

    def _reset(self) -> None:
        self._set(
            frequency_hz=self.max_frequency_hz,
            power_dbm=self.min_power_dbm,
            rf_on=False,
            mod_on=True,
            ref_auto=True,
        )

    def _set_power(self, params: list[str]) -> None:
        value = self._level(params)
        s = self._state
        if s.user_max_enabled and value > s.user_max_dbm:
            self._set(power_dbm=s.user_max_dbm)
            raise ScpiError(-221, "power clipped to user max")
        self._set(power_dbm=value)

    def _set_user_max(self, params: list[str]) -> None:
        value = self._level(params)
        s = self._state
        power = min(s.power_dbm, value) if s.user_max_enabled else s.power_dbm
        self._set(user_max_dbm=value, power_dbm=power)

    def _set_user_enable(self, params: list[str]) -> None:
        enabled = parse_boolean(self._one(params))
        s = self._state
        power = min(s.power_dbm, s.user_max_dbm) if enabled else s.power_dbm
        self._set(user_max_enabled=enabled, power_dbm=power)

    _get_user_enable = state_query("user_max_enabled", bool_reply)
    _set_modulation = boolean_setting("mod_on")
    _get_modulation = state_query("mod_on", bool_reply)
    _get_ref_source = state_query("ref_source", str)
    _set_ref_auto = boolean_setting("ref_auto")
    _get_ref_auto = state_query("ref_auto", bool_reply)

    def _get_ques_freq_condition(self, params: list[str]) -> str:
        self._none(params)
        value = 0 if self._state.ref_locked else QUES_FREQ_REF_UNLOCKED_BIT
        return f"{value:+d}"


S = SimulatedMXG
SimulatedMXG.TREE = (
    *S.source_commands(),
    command("[:SOURce]:POWer:USER:MAX", S._set_user_max, S._get_user_max),
    command("[:SOURce]:POWer:USER:ENABle", S._set_user_enable, S._get_user_enable),
    command(":OUTPut:MODulation[:STATe]", S._set_modulation, S._get_modulation),
    command("[:SOURce]:ROSCillator:SOURce", None, S._get_ref_source),
    command("[:SOURce]:ROSCillator:SOURce:AUTO", S._set_ref_auto, S._get_ref_auto),
    command(":STATus:QUEStionable:FREQuency:CONDition", None, S._get_ques_freq_condition),
)
del S


def for_config(cfg: Any) -> SimulatedMXG:
    """The simulated MXG of a signal generator config section: a unit whose frequency option
    covers the configured LO (520: 20 GHz, 532: 31.8, 540: 40), with the step attenuator, and
    the external reference present when the config asks for it."""
    option = next(
        o for o, f in (("520", 20e9), ("532", 31.8e9), ("540", 40e9)) if cfg.frequency_hz <= f
    )
    mxg = SimulatedMXG(options=("1E1", "1EA", option, "UNT"))
    mxg.set_external_reference(cfg.reference == "external")
    return mxg
