"""The one driver registry: what each driver name in a campaign config means.

Configs name drivers by a short string (``keysight_mxg``, ``gs232b``, ...). Each entry says
which role the driver fills (:mod:`instruments.roles`), which class implements it and which
simulator stands in for it in a dry run (both imported lazily, so ``check`` and ``schema``
work without vendor libraries, and nothing here imports :mod:`sims`), and what the hardware
itself can do. A config that asks for more than the hardware's limit is rejected at validation
time; the driver enforces the *configured* limit again at run time (see
``instruments.base.SafetyLimitError``).

Adding a signal generator or a rotator protocol is one driver module, one entry here and its
simulator (a module with ``for_config``): the config's validators, the lab
(:func:`acquisition.lab.open_role`) and the dry run all read this table.
Every driver of a role takes the same constructor arguments (``instruments.roles``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class DriverInfo:
    """One driver: where it lives, what simulates it, and the limits of its hardware."""

    name: str
    kind: str  # the role: "signal_generator", "rotator", "sdr", "phased_array"
    target: str  # "module:Class" of the driver
    description: str
    simulator: str | None = None  # "module:callable" building its dry-run simulator
    max_power_dbm: float | None = None  # highest output power the hardware can be set to
    min_frequency_hz: float | None = None
    max_frequency_hz: float | None = None

    def load(self) -> type:
        """Import and return the driver class."""
        return _load(self.target)

    def load_simulator(self) -> Callable[..., Any]:
        """Import and return what builds this driver's dry-run simulator from its config
        section (``for_config(cfg, **context)``); ValueError when there is none."""
        if self.simulator is None:
            raise ValueError(f"driver {self.name!r} has no simulator for a dry run")
        return _load(self.simulator)


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


DRIVERS: dict[str, DriverInfo] = {
    d.name: d
    for d in (
        DriverInfo(
            "keysight_mxg",
            "signal_generator",
            "instruments.siggen:KeysightMXG",
            "Keysight N5183B MXG microwave analog signal generator (SCPI over VISA)",
            simulator="sims.siggen_sim:for_config",
            max_power_dbm=30.0,  # settable range ends at +30 dBm (high-power option)
            min_frequency_hz=9e3,
            max_frequency_hz=40e9,  # option 540; *OPT? narrows this at run time
        ),
        DriverInfo(
            "rs_smb100b",
            "signal_generator",
            "instruments.smb100b:RohdeSchwarzSMB100B",
            "Rohde & Schwarz SMB100B RF and microwave signal generator (SCPI over VISA)",
            simulator="sims.smb100b_sim:for_config",
            max_power_dbm=30.0,  # the settable level range ends at +30 dBm
            min_frequency_hz=8e3,
            max_frequency_hz=40e9,  # option SMBB-B140; *OPT? narrows this at run time
        ),
        DriverInfo(
            "gs232b",
            "rotator",
            "instruments.rotator:GS232Rotator",
            "Yaesu GS-232B rotator controller (serial)",
            simulator="sims.rotator_sim:GS232Simulator.for_config",
        ),
        DriverInfo(
            "ptu",
            "rotator",
            "instruments.rotator:PTURotator",
            "FLIR pan-tilt unit, ASCII protocol (serial)",
            simulator="sims.rotator_sim:PTUSimulator.for_config",
        ),
        DriverInfo(
            "rotctld",
            "rotator",
            "instruments.rotator:RotctldRotator",
            "Hamlib rotctld network rotator daemon (TCP)",
            simulator="sims.rotator_sim:RotctldSimulator.for_config",
        ),
        DriverInfo(
            "ni_vst",
            "sdr",
            "instruments.ni_vst:NiVst",
            "NI PXIe-5840 vector signal transceiver (nirfsg + nirfsa)",
            max_power_dbm=20.0,  # RF output ceiling of the PXIe-5840 generator
            min_frequency_hz=9e3,
            max_frequency_hz=6e9,
        ),
        DriverInfo(
            "usrp",
            "sdr",
            "instruments.usrp:Usrp",
            "Ettus/NI USRP (X310 / USRP-RIO class) through UHD's Python API",
            max_power_dbm=20.0,  # about +20 dBm from UBX-160 daughterboards at full gain
            min_frequency_hz=10e6,
            max_frequency_hz=6e9,
        ),
        DriverInfo(
            "phased_array",
            "phased_array",
            "instruments.phased_array:PhasedArray",
            "8-element 28 GHz phased array: SPI over FT232H for tables, GPIO for beams",
        ),
    )
}


def drivers_of_kind(kind: str) -> list[str]:
    """Driver names that implement one kind of instrument."""
    return sorted(n for n, d in DRIVERS.items() if d.kind == kind)


def driver(name: str, kind: str) -> DriverInfo:
    """The entry of driver ``name``, which must fill role ``kind``; ValueError names the
    drivers that do."""
    info = DRIVERS.get(name) if isinstance(name, str) else None
    if info is None or info.kind != kind:
        raise ValueError(
            f"unknown {kind.replace('_', ' ')} driver {name!r}; expected one of "
            f"{', '.join(drivers_of_kind(kind))}"
        )
    return info
