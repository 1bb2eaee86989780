"""A simulated Rohde & Schwarz SMB100B: its state and SCPI command tree, without a transport.

The SCPI grammar, error queue, common commands and faults are those of
:class:`sims.scpi_instrument.SimulatedScpiInstrument`; ``sims.scpi_server`` puts it behind a
raw socket or HiSLIP, so the real :class:`instruments.smb100b.RohdeSchwarzSMB100B` driver talks
to it over its real protocol. Behaviour modelled (R&S SMB100B user manual, remote commands):

* frequency 8 kHz .. the frequency option's ceiling (``SMBB-B1xx``), level in the settable
  range of ``instruments.smb100b``; out-of-range values are refused with -222 and leave the
  setting unchanged;
* the user power limit ``[:SOURce<hw>]:POWer:LIMit[:AMPLitude]`` caps the level at the RF
  output and does *not* change the set level nor the answer of ``POW?``: a level above the
  limit is accepted (no error), the output delivers the limit
  (:attr:`SmbState.output_power_dbm`). The limit has no enable switch and survives ``*RST``;
* ``[:SOURce]:ROSCillator:SOURce INT|EXT`` selects the reference outright;
* ``*RST``: RF off, CW frequency 1 GHz, level -30 dBm (the manual's ``*RST`` values); the
  limit and the reference selection are kept;
* ``:SYSTem:ERRor[:NEXT]?`` answers ``0,"No error"`` when the queue is empty (R&S form).

:func:`for_config` builds the simulator of a signal generator config section (the driver
registry's dry-run hook, :mod:`instruments.catalog`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from instruments import smb100b as model
from sims.scpi_instrument import (
    ScpiError,
    SimulatedSignalSource,
    command,
    state_query,
)

RST_FREQUENCY_HZ = 1e9
RST_POWER_DBM = -30.0


@dataclass(frozen=True)
class SmbState:
    """A consistent snapshot of the simulated generator (what the instrument is doing)."""

    frequency_hz: float
    power_dbm: float  # the set level (what POW? answers)
    rf_on: bool
    user_max_dbm: float  # the user power limit, SOUR:POW:LIM:AMPL
    ref_source: str  # "INT" or "EXT"
    ext_ref_present: bool

    @property
    def ref_locked(self) -> bool:
        """Locked on the internal reference, or on an external one that is present."""
        return self.ref_source == "INT" or self.ext_ref_present

    @property
    def output_power_dbm(self) -> float:
        """Power at the RF output connector: the level capped by the limit, -inf when off."""
        return min(self.power_dbm, self.user_max_dbm) if self.rf_on else -math.inf


class SimulatedSMB100B(SimulatedSignalSource):
    """The simulated SMB100B; ``options`` are ``*OPT?`` codes with exactly one frequency
    option (e.g. ``"SMBB-B131"`` for a 31.8 GHz unit)."""

    MIN_FREQUENCY_HZ = model.SMB100B_MIN_FREQUENCY_HZ

    def __init__(
        self,
        options: Iterable[str] = ("SMBB-B131",),
        idn: str | None = None,
        *,
        serial: str = "1422.1000K02/102030",
        firmware: str = "5.00.122.24",
    ):
        opts = tuple(str(o).strip().upper() for o in options)
        freq_opts = [o for o in opts if o in model.FREQUENCY_OPTION_CEILING_HZ]
        if len(freq_opts) != 1:
            raise ValueError(
                f"options must contain exactly one frequency option of "
                f"{sorted(model.FREQUENCY_OPTION_CEILING_HZ)}, got {list(opts)}"
            )
        self.max_frequency_hz = model.frequency_ceiling_hz(opts)
        super().__init__(
            SmbState(
                frequency_hz=min(RST_FREQUENCY_HZ, self.max_frequency_hz),
                power_dbm=RST_POWER_DBM,
                rf_on=False,
                user_max_dbm=model.MAX_SETTABLE_POWER_DBM,  # the factory preset
                ref_source="INT",
                ext_ref_present=False,
            )
        )
        self.options = opts
        self.idn = idn or f"Rohde&Schwarz,SMB100B,{serial},{firmware}"
        self.min_power_dbm, self.max_power_dbm = (
            model.MIN_SETTABLE_POWER_DBM,
            model.MAX_SETTABLE_POWER_DBM,
        )

    def set_external_reference(self, present: bool) -> None:
        """Connect (``present=True``) or remove the 10 MHz signal at REF IN."""
        if not isinstance(present, bool):
            raise TypeError(f"present must be a bool, got {present!r}")
        self._update(ext_ref_present=present)

    # ------------------------------------------------------------------ command handlers

    def _reset(self) -> None:
        self._set(
            frequency_hz=min(RST_FREQUENCY_HZ, self.max_frequency_hz),
            power_dbm=RST_POWER_DBM,
            rf_on=False,
        )

    def _syst_err(self, params: list[str]) -> str:
        self._none(params)
        return self._errors.pop(0) if self._errors else '0,"No error"'

    def _set_power(self, params: list[str]) -> None:
        self._set(power_dbm=self._level(params))  # the limit caps the output, not the setting

    def _set_limit(self, params: list[str]) -> None:
        self._set(user_max_dbm=self._level(params))

    def _set_ref_source(self, params: list[str]) -> None:
        word = self._one(params).upper()
        if word in ("INT", "INTERNAL"):
            self._set(ref_source="INT")
        elif word in ("EXT", "EXTERNAL"):
            self._set(ref_source="EXT")
        else:
            raise ScpiError(-224)

    _get_ref_source = state_query("ref_source", str)


S = SimulatedSMB100B
SimulatedSMB100B.TREE = (
    *S.source_commands(),
    command("[:SOURce]:POWer:LIMit[:AMPLitude]", S._set_limit, S._get_user_max),
    command("[:SOURce]:ROSCillator:SOURce", S._set_ref_source, S._get_ref_source),
)
del S


def for_config(cfg: Any) -> SimulatedSMB100B:
    """The simulated SMB100B of a signal generator config section: the smallest frequency
    option that covers the configured LO, the external reference present when the config asks
    for it."""
    option = min(
        (o for o, f in model.FREQUENCY_OPTION_CEILING_HZ.items() if cfg.frequency_hz <= f),
        key=model.FREQUENCY_OPTION_CEILING_HZ.__getitem__,
    )
    gen = SimulatedSMB100B(options=(option,))
    gen.set_external_reference(cfg.reference == "external")
    return gen
