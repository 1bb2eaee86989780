"""Rohde & Schwarz SMB100B RF and microwave signal generator, a second family of lab LOs.

The RF-safe sequence every SCPI generator shares lives in :mod:`instruments.scpi_source`
(identify first and refuse anything that is not an SMB100B, RF off at open, hard power limit,
error queue drained after every setting, ``*OPC?`` after a frequency change, RF off at close /
exception / exit / SIGTERM, :class:`~instruments.base.RfOffNotConfirmed` when that cannot be
confirmed). What is the SMB100B's own (R&S SMB100B user manual, remote-control commands):

* the user power limit is ``[:SOURce<hw>]:POWer:LIMit[:AMPLitude]``: it "limits the maximum RF
  output level in CW and sweep mode" and "does not influence the level display or the response
  to the query" ``[:SOURce<hw>]:POWer[:LEVel][:IMMediate][:AMPLitude]?``. It has no enable
  switch (it is always in force) and ``*RST`` does not change it (only a factory preset does,
  to +30 dBm). The driver programs ``max_power_dbm`` into it when it opens, reads it back, and
  re-checks it every time RF is switched on; because the level query does not show the limit,
  the driver's own check (a level above ``max_power_dbm`` raises
  :class:`~instruments.base.SafetyLimitError` before anything is sent) is what keeps the *set*
  level under it;
* the error queue is ``:SYSTem:ERRor[:NEXT]?`` (``0,"No error"`` when empty);
* the reference oscillator is selected outright with ``[:SOURce]:ROSCillator:SOURce
  INTernal|EXTernal`` (unlike the MXG, whose EXT selection is automatic);
* frequency options (``*OPT?``) SMBB-B103 / B106 / B112 / B120 / B131 / B140 set the ceiling
  (3 / 6 / 12.75 / 20 / 31.8 / 40 GHz); the low end is 8 kHz.

Command table (short forms on the wire):

=====================  =============================  =======================================
property               query / setting                notes
=====================  =============================  =======================================
``frequency_hz``       ``SOUR:FREQ:CW``               8 kHz .. option ceiling
``power_dbm``          ``SOUR:POW:LEV:IMM:AMPL``      0.01 dB steps, hard max, settable range
``rf_enabled``         ``OUTP:STAT``                  ON re-verifies the user power limit
``reference_source``   ``ROSC:SOUR``                  ``"INT"`` or ``"EXT"``
``power_limit_dbm``    ``SOUR:POW:LIM:AMPL?``         programmed at open (read-only here)
=====================  =============================  =======================================

*Assumption* (no data sheet in the repository): the settable level range is taken as -145 dBm
.. +30 dBm, the setting range of an SMB100B without a high-output-power option.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any, ClassVar

from instruments.base import Control, strict_bool
from instruments.scpi_source import (
    ScpiSignalGenerator,
    option_ceiling_hz,
    parse_reference_source,
)

#: Frequency options (``*OPT?`` codes) and the CW ceiling each one buys.
FREQUENCY_OPTION_CEILING_HZ: dict[str, float] = {
    "SMBB-B103": 3e9,
    "SMBB-B106": 6e9,
    "SMBB-B112": 12.75e9,
    "SMBB-B120": 20e9,
    "SMBB-B131": 31.8e9,
    "SMBB-B140": 40e9,
}
SMB100B_MIN_FREQUENCY_HZ = 8e3
MIN_SETTABLE_POWER_DBM = -145.0
MAX_SETTABLE_POWER_DBM = 30.0


def frequency_ceiling_hz(options: Iterable[str]) -> float:
    """The CW frequency ceiling bought by the frequency option among ``options``."""
    return option_ceiling_hz(options, FREQUENCY_OPTION_CEILING_HZ)


def _check_reference(inst: Any, value: Any) -> str:
    if not isinstance(value, str) or value.strip().upper()[:3] not in ("INT", "EXT"):
        raise ValueError(f"expected 'INT' or 'EXT', got {value!r}")
    return value.strip().upper()[:3]


class RohdeSchwarzSMB100B(ScpiSignalGenerator):
    """R&S SMB100B over VISA (raw socket on port 5025, HiSLIP or VXI-11), RF-safe by
    construction; arguments as :class:`~instruments.scpi_source.ScpiSignalGenerator`."""

    FAMILY: ClassVar[str] = "Rohde & Schwarz SMB100B signal generator"
    MODEL = re.compile(r"^SMB100B$")
    MODEL_EXAMPLE: ClassVar[str] = "SMB100B"
    LIMIT_QUERY: ClassVar[str] = "SOUR:POW:LIM:AMPL?"
    FREQUENCY_OPTIONS = FREQUENCY_OPTION_CEILING_HZ
    MIN_FREQUENCY_HZ = SMB100B_MIN_FREQUENCY_HZ

    reference_source = Control(
        "ROSC:SOUR?",
        "ROSC:SOUR {}",
        parse=parse_reference_source,
        validator=_check_reference,
        doc="The frequency reference: 'INT' or 'EXT'.",
    )
    power_limit_dbm = Control(
        "SOUR:POW:LIM:AMPL?",
        None,
        parse=float,
        doc="The instrument's user power limit in dBm (programmed from max_power_dbm at open).",
    )

    @property
    def power_range_dbm(self) -> tuple[float, float]:
        """The settable level range (before the user limit)."""
        return MIN_SETTABLE_POWER_DBM, MAX_SETTABLE_POWER_DBM

    def _program_power_limit(self, limit_dbm: float) -> None:
        self._set_checked(f"SOUR:POW:LIM:AMPL {limit_dbm:.2f}")

    def _read_power_limit(self) -> tuple[float, bool, str]:
        limit, reply = self._query_parsed(self.LIMIT_QUERY, float, "the user power limit")
        return limit, True, reply  # no enable switch: the limit is always in force

    def use_external_reference(self, external: bool) -> None:
        """Select the external 10 MHz reference (``ROSC:SOUR EXT``) or the internal one."""
        self.reference_source = "EXT" if strict_bool(self, external) else "INT"
