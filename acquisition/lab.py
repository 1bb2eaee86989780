"""Open every instrument a campaign config names, with the real drivers.

A dry run and a lab run open the *same* drivers; they differ only in where each instrument is
reached (:class:`Backends`): the config's resource strings and ports, or those of simulators
(a SCPI server on loopback, a pseudo-terminal, a simulated ``uhd``/``nirfsa`` module, a pyusb
backend). Instruments are opened in a fixed order and closed in reverse, RF sources first made
safe, whatever fails on the way.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar, cast

from acquisition.config import (
    BistaticCampaign,
    Campaign,
    MonostaticCampaign,
    RotatorConfig,
    SignalGeneratorConfig,
)
from instruments.base import InstrumentError
from instruments.catalog import driver
from instruments.clock import WALL_CLOCK, Clock
from instruments.codebook import codebook_for
from instruments.roles import BeamSwitch, Positioner, SdrRadio, SignalGenerator, Transceiver

log = logging.getLogger("mmsense.lab")


@dataclass
class Backends:
    """Where instruments are reached. Empty means: exactly as the config says (a lab run)."""

    addresses: dict[str, str] = field(default_factory=dict)  # role -> resource / port / args
    visa_library: str | None = None
    nirfsa_module: Any = None
    nirfsg_module: Any = None
    uhd_module: Any = None
    usb_backend: Any = None
    rotator_poll_interval_s: float | None = None
    clock: Clock = WALL_CLOCK  # what drivers and executors wait on (a dry run's is virtual)

    def address(self, role: str, configured: str) -> str:
        return self.addresses.get(role, configured)


def open_signal_generator(
    role: str, cfg: SignalGeneratorConfig, backends: Backends
) -> SignalGenerator:
    """The signal generator of ``role``, by its driver's registry entry (every signal
    generator driver takes these arguments: ``instruments.roles``)."""
    cls = driver(cfg.driver, "signal_generator").load()
    return cls(
        backends.address(role, cfg.resource),
        visa_library=backends.visa_library or cfg.visa_library,
        max_power_dbm=cfg.max_power_dbm,
        name=role,
        timeout_s=cfg.timeout_s,
    )


def open_rotator_for(role: str, cfg: RotatorConfig, backends: Backends) -> Positioner:
    """The rotator of ``role``, by its driver's registry entry."""
    from instruments.rotator import open_rotator

    cls = driver(cfg.driver, "rotator").load()
    kwargs: dict[str, Any] = {"limits_deg": cfg.limits_deg, "name": role, "clock": backends.clock}
    if backends.rotator_poll_interval_s is not None:
        kwargs["poll_interval_s"] = backends.rotator_poll_interval_s
    kwargs.update(cls.link_options(cfg))
    return open_rotator(cfg.driver, backends.address(role, cfg.port), **kwargs)


R = TypeVar("R")


class _Role(Generic[R]):
    """A typed attribute of :class:`Lab`: the instrument opened for one role."""

    def __init__(self, role_type: type[R]):
        self.role_type = role_type
        self.role = "?"

    def __set_name__(self, owner: type, name: str) -> None:
        self.role = name

    def __get__(self, lab: Lab | None, owner: type | None = None) -> R:
        if lab is None:
            return self  # type: ignore[return-value]  # the descriptor itself, on the class
        try:
            return cast(R, lab.instruments[self.role])
        except KeyError:
            raise AttributeError(f"no instrument {self.role!r} is open in this lab") from None


class Lab:
    """The opened instruments of one campaign, by role. Close it to make everything safe.

    ``clock`` is the lab clock the instruments run on (``Backends.clock``): what executors wait
    on for what takes time in the lab (a mount settling).
    """

    def __init__(self, clock: Clock = WALL_CLOCK) -> None:
        self.instruments: dict[str, Any] = {}
        self.clock = clock

    def add(self, role: str, instrument: Any) -> Any:
        """Add (or, after a lost link, replace) the instrument of ``role``."""
        self.instruments[role] = instrument
        return instrument

    # the roles, typed by what the executors use of them (instruments.roles)
    lo_tx = _Role(SignalGenerator)
    lo_rx = _Role(SignalGenerator)
    rotator_tx = _Role(Positioner)
    rotator_rx = _Role(Positioner)
    vst = _Role(Transceiver)
    bs_usrp = _Role(SdrRadio)
    ue_usrp = _Role(SdrRadio)
    bs_array = _Role(BeamSwitch)
    ue_array = _Role(BeamSwitch)
    bs_rotator = _Role(Positioner)
    ue_rotator = _Role(Positioner)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """role -> QCoDeS-style snapshot (driver, identity, present settings), for the run's
        manifest at the start of a run (``Instrument.snapshot``)."""
        return {role: inst.snapshot() for role, inst in self.instruments.items()}

    def make_safe(self) -> list[str]:
        """RF off on every source, motion stopped; returns what could not be confirmed."""
        problems = []
        for role, inst in self.instruments.items():
            try:
                inst.make_safe()
            except InstrumentError as exc:
                problems.append(f"{role}: {exc}")
        return problems

    def close(self) -> None:
        """Close in reverse order of opening; every driver's close makes it safe first."""
        for role in reversed(list(self.instruments)):
            try:
                self.instruments.pop(role).close()
            except InstrumentError as exc:
                log.error("%s: close failed: %s", role, exc)

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_lab(campaign: Campaign, backends: Backends | None = None) -> Lab:
    """Open every instrument ``campaign`` names; on any failure close what was opened."""
    backends = backends or Backends()
    lab = Lab(backends.clock)
    try:
        if isinstance(campaign, MonostaticCampaign):
            _open_monostatic(lab, campaign, backends)
        elif isinstance(campaign, BistaticCampaign):
            _open_bistatic_ue(lab, campaign, backends)
        else:
            raise TypeError(f"not a campaign: {type(campaign).__name__}")
    except BaseException:
        lab.close()
        raise
    return lab


MONOSTATIC_ROLES = ("lo_tx", "lo_rx", "rotator_tx", "rotator_rx", "vst")


def open_role(campaign: Campaign, role: str, backends: Backends) -> Any:
    """Open the one instrument ``role`` of ``campaign`` (also used to re-open a lost link).

    Monostatic roles: ``lo_tx``, ``lo_rx``, ``rotator_tx``, ``rotator_rx``, ``vst``; bistatic:
    ``bs_usrp``, ``bs_array``, ``bs_rotator`` and the same for ``ue_``.
    """
    inst = campaign.instruments
    if role in ("lo_tx", "lo_rx"):
        return open_signal_generator(role, getattr(inst, role), backends)
    if role.endswith("rotator") or role.startswith("rotator_"):
        rot = getattr(inst, role, None)
        if rot is None:
            raise ValueError(f"instruments.{role} is not configured: this node has no rotator")
        return open_rotator_for(role, rot, backends)
    if role == "vst" and isinstance(campaign, MonostaticCampaign):
        from instruments.ni_vst import NiVst

        return NiVst(
            backends.address("vst", inst.vst.resource),
            name="vst",
            max_power_dbm=inst.vst.max_power_dbm,
            nirfsa_module=backends.nirfsa_module,
            nirfsg_module=backends.nirfsg_module,
            timeout_s=inst.vst.timeout_s,
        )
    if role in ("bs_usrp", "ue_usrp") and isinstance(campaign, BistaticCampaign):
        from instruments.usrp import Usrp

        cfg = getattr(inst, role)
        return Usrp(
            backends.address(role, cfg.args),
            name=role,
            uhd_module=backends.uhd_module,
            clock_source=cfg.clock_source,
            time_source=cfg.time_source,
            timeout_s=cfg.timeout_s,
            gpio_bank=cfg.gpio_bank,
            max_tx_gain_db=cfg.max_tx_gain_db,
        )
    if role in ("bs_array", "ue_array") and isinstance(campaign, BistaticCampaign):
        from instruments.phased_array import PhasedArray

        cfg = getattr(inst, role)
        return PhasedArray(
            backends.address(role, cfg.bridge),
            codebook=codebook_for(cfg),
            pin_map=cfg.gpio,
            name=role,
            backend=backends.usb_backend,
        )
    raise ValueError(f"no instrument role {role!r} in a {campaign.kind} campaign")


def _open_monostatic(lab: Lab, c: MonostaticCampaign, backends: Backends) -> None:
    for role in MONOSTATIC_ROLES:
        lab.add(role, open_role(c, role, backends))


def _open_bistatic_ue(lab: Lab, c: BistaticCampaign, backends: Backends) -> None:
    """The UE side (and, without a node agent, the BS side too) of a bistatic campaign."""
    inst = c.instruments
    for side in ("ue",) if inst.bs_agent else ("ue", "bs"):
        for kind in ("usrp", "array", "rotator"):
            role = f"{side}_{kind}"
            if kind != "rotator" or getattr(inst, role) is not None:
                lab.add(role, open_role(c, role, backends))
