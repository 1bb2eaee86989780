"""Keysight N5183B MXG microwave signal generator (the LOs of the monostatic 28 GHz set-up).

In the monostatic system (``papers/mmwave-mobile-sensing-and-mapping.txt``, section V-D) two
N5183B generators drive the external mixers as local oscillators at 24.5 GHz (28 GHz RF minus
the 3.5 GHz IF). The RF-safe sequence every SCPI generator shares lives in
:mod:`instruments.scpi_source` (identify first and refuse anything that is not an MXG/EXG, RF
off at open, hard power limit, error queue drained after every setting, ``*OPC?`` after a
frequency change, RF off at close / exception / exit / SIGTERM, :class:`RfOffNotConfirmed`
when that cannot be confirmed). This module holds what is the MXG's own: the user power limit
is ``[:SOURce]:POWer:USER:MAX`` with ``[:SOURce]:POWer:USER:ENABle ON`` (programmed before RF
can be enabled, read back, re-checked every time RF is switched on), the frequency and
attenuator options, and the command table.

Command table (Keysight X-Series Signal Generators SCPI reference; short forms on the wire):

=====================  =============================  =======================================
property               query / setting                notes
=====================  =============================  =======================================
``frequency_hz``       ``SOUR:FREQ:CW``               9 kHz .. option ceiling, 1 mHz steps
``power_dbm``          ``SOUR:POW:LEV:IMM:AMPL``      0.01 dB steps, hard max, hardware range
``rf_enabled``         ``OUTP:STAT``                  ON re-verifies the user power limit
``modulation_enabled`` ``OUTP:MOD``
``reference_auto``     ``ROSC:SOUR:AUTO``             auto-select EXT when 10 MHz is at REF IN
``reference_source``   ``ROSC:SOUR?`` (query only)    INT or EXT: the reference in use
``reference_locked``   ``STAT:QUES:FREQ:COND?``       bit 1 "10 MHz Ref Unlocked" clear
=====================  =============================  =======================================

The N5183B cannot be forced onto the external reference: with ``ROSC:SOUR:AUTO ON`` it uses
EXT when a valid 10 MHz signal is present, with OFF it always uses INT. So ``reference_source``
is read-only and :meth:`KeysightMXG.external_reference_locked` combines it with the lock bit.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import ClassVar

from instruments.base import (
    Control,
    RfOffNotConfirmed,
    make_all_rf_sources_safe,
    parse_bool,
    strict_bool,
)
from instruments.scpi_source import (
    POWER_STEP_DB,
    ScpiSignalGenerator,
    normalise_options,
    on_off,
    option_ceiling_hz,
    parse_error_entry,
    parse_options,
    parse_reference_source,
)

__all__ = [
    "FREQUENCY_OPTION_CEILING_HZ",
    "N5183B_MIN_FREQUENCY_HZ",
    "POWER_STEP_DB",
    "KeysightMXG",
    "RfOffNotConfirmed",
    "frequency_ceiling_hz",
    "parse_error_entry",
    "parse_options",
    "power_range_dbm",
    "turn_off_all_open_generators",
]

#: Close every open RF source (RF off) and retry unconfirmed RF-offs; the RF-off registry of
#: :mod:`instruments.base`, under the name this module has always given it.
turn_off_all_open_generators = make_all_rf_sources_safe

# --------------------------------------------------------------------------- hardware tables

#: Frequency options of the MXG/EXG family (``*OPT?``) and the CW ceiling each one buys.
#: The N5183B is sold with 520 (20 GHz), 532 (31.8 GHz) or 540 (40 GHz).
FREQUENCY_OPTION_CEILING_HZ: dict[str, float] = {
    "501": 1e9,
    "503": 3e9,
    "506": 6e9,
    "513": 13e9,
    "520": 20e9,
    "532": 31.8e9,
    "540": 40e9,
}
N5183B_MIN_FREQUENCY_HZ = 9e3
#: Settable output level. Without the step attenuator (option 1E1) the ALC range ends near
#: -20 dBm; with it the settable range reaches -130 dBm. +30 dBm is the settable top (the
#: specified, levelled maximum is lower and frequency dependent).
MAX_SETTABLE_POWER_DBM = 30.0
MIN_SETTABLE_POWER_DBM = -20.0
MIN_SETTABLE_POWER_1E1_DBM = -130.0
STEP_ATTENUATOR_OPTION = "1E1"


def frequency_ceiling_hz(options: Iterable[str]) -> float:
    """The CW frequency ceiling bought by the frequency option among ``options``."""
    return option_ceiling_hz(options, FREQUENCY_OPTION_CEILING_HZ)


def power_range_dbm(options: Iterable[str]) -> tuple[float, float]:
    """(minimum, maximum) settable output level for the installed options, in dBm."""
    low = (
        MIN_SETTABLE_POWER_1E1_DBM
        if STEP_ATTENUATOR_OPTION in normalise_options(options)
        else MIN_SETTABLE_POWER_DBM
    )
    return low, MAX_SETTABLE_POWER_DBM


def _reference_locked_from_condition(reply: str) -> bool:
    """Data Questionable Frequency Condition register -> 10 MHz reference locked (bit 1 clear)."""
    return not (int(float(reply.strip())) & 0b10)


# --------------------------------------------------------------------------- the driver


class KeysightMXG(ScpiSignalGenerator):
    """Keysight N5183B MXG over VISA (raw socket, HiSLIP or VXI-11), RF-safe by construction.

    ``resource`` is a VISA resource string (``TCPIP::host::5025::SOCKET``,
    ``TCPIP::host::hislip0::INSTR``, ``TCPIP::host::inst0::INSTR``); ``visa_library`` the pyvisa
    backend (``"@py"``, or ``"path/n5183b.yaml@sim"`` for the static pyvisa-sim model).
    ``max_power_dbm`` is mandatory: there is no default RF limit. ``transport`` replaces the
    VISA transport (tests, other links); it must implement :class:`~instruments.base.Transport`.
    """

    FAMILY: ClassVar[str] = "Keysight MXG/EXG signal generator"
    MODEL = re.compile(r"^N51[78][123][AB]$")  # MXG N518xA/B and EXG N517xA/B share commands
    MODEL_EXAMPLE: ClassVar[str] = "N5183B"
    LIMIT_QUERY: ClassVar[str] = "SOUR:POW:USER:MAX?"
    FREQUENCY_OPTIONS = FREQUENCY_OPTION_CEILING_HZ
    MIN_FREQUENCY_HZ = N5183B_MIN_FREQUENCY_HZ

    modulation_enabled = Control(
        "OUTP:MOD?",
        "OUTP:MOD {}",
        parse=parse_bool,
        format=on_off,
        validator=strict_bool,
        doc="Modulation master switch (off for a clean CW LO).",
    )
    reference_auto = Control(
        "ROSC:SOUR:AUTO?",
        "ROSC:SOUR:AUTO {}",
        parse=parse_bool,
        format=on_off,
        validator=strict_bool,
        doc="Automatic selection of a 10 MHz external reference present at REF IN.",
    )
    reference_source = Control(
        "ROSC:SOUR?",
        None,
        parse=parse_reference_source,
        doc="The frequency reference in use: 'INT' or 'EXT' (read-only on the N5183B).",
    )
    reference_locked = Control(
        "STAT:QUES:FREQ:COND?",
        None,
        parse=_reference_locked_from_condition,
        doc="True when the 10 MHz reference loop is locked (questionable-frequency bit 1 clear).",
    )

    # ------------------------------------------------------------------ model hooks

    @property
    def power_range_dbm(self) -> tuple[float, float]:
        """The settable level range for this unit's options (before the user limit)."""
        return power_range_dbm(self._options)

    def _program_power_limit(self, limit_dbm: float) -> None:
        self._set_checked(f"SOUR:POW:USER:MAX {limit_dbm:.2f}")
        self._set_checked("SOUR:POW:USER:ENAB ON")

    def _read_power_limit(self) -> tuple[float, bool, str]:
        programmed, reply = self._query_parsed("SOUR:POW:USER:MAX?", float, "the user power limit")
        enabled, enabled_reply = self._query_parsed(
            "SOUR:POW:USER:ENAB?", parse_bool, "the user power limit state"
        )
        return programmed, enabled, f"{reply}; {enabled_reply}"

    def use_external_reference(self, external: bool) -> None:
        """Let the generator switch to a 10 MHz signal at REF IN (``ROSC:SOUR:AUTO ON``) or
        keep it on the internal reference (OFF): the N5183B cannot be forced onto EXT."""
        self.reference_auto = external

    def external_reference_locked(self) -> bool:
        """True when the generator runs on the external 10 MHz reference and is locked to it."""
        return self.reference_source == "EXT" and self.reference_locked
