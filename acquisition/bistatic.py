"""The bistatic SSB-sweep campaign: one USRP + phased array (+ rotator) per node, 64-SSB sweeps.

The angle-SLAM system (``papers/angle-based-slam-5g-mmwave.txt`` sec. II-B, III-A, III-C):
the base station (the physical anchor PA) transmits one NR SS-burst per 10 ms frame, 64 SSBs,
and both nodes switch their 8-beam arrays in step with the SSB resources so that SSB k is
received on the beam pair (BS beam ``k mod 8``, UE beam ``k div 8``) -- an exhaustive 8 x 8
sweep in one frame (:mod:`acquisition.schedule`). Every node is a USRP at the 2.8 GHz IF
behind a mmWave LO module, locked to a shared White-Rabbit 10 MHz + PPS (sec. III-A); the
beam index travels on the USRP's front-panel GPIO as timed commands, so a beam changes on a
known sample of the shared timebase.

Two halves
----------
:class:`BsNode` is the BS node's one interface: its radio, its array, its rotator and its half
of every sweep (the timed beam words and the TX burst). :class:`LocalBs` implements it on
instruments in this process: the controller's when the config has no ``instruments.bs_agent``,
or the node agent's on the BS host (``acquisition.node``, whose ``NodeAgent`` dispatches the
controller's calls to its :class:`LocalBs` and whose ``RemoteBs`` is the same interface over
ZMQ). :class:`BistaticExecutor` is the UE side and the conductor; the campaign runner
(``acquisition.campaign.CampaignRunner``) owns retries, faults and the manifest.

One sweep capture, on the shared PPS timebase
---------------------------------------------
1. A frame start ``t0``: the first 10 ms frame boundary at least ``lead_s`` after the UE's
   device time now (the lead covers the scheduling of both halves).
2. UE beam words (``SsbSweep.events(t0, "ue")``), then the BS beam words (``events(t0,
   "bs")``) and the TX burst at ``t0``: ``frames_per_capture`` frames of
   :func:`acquisition.ssb_waveform.ssb_burst_waveform` at the configured TX power.
3. One timed capture of the same frames at the UE, from ``t0``; then the burst's ACK is read.
   That is the working order on the simulated world's virtual clock (send_burst -> capture
   -> burst_events), and a real radio is indifferent to it.
4. The capture is saved (SigMF) with one annotation per SSB (``ssb_annotation``: SSB index,
   BS beam, UE beam) and what was measured (track, point, orientation pair, rotator
   readbacks, IF and LO).

TX power
--------
``waveform.tx_power_dbm`` is the mean power at the BS antenna port *during the SSBs* (the
silent rest of the frame does not count). A full-scale sample (|x| = 1) leaves the port at
``P_fs = power_at_max_gain_dbm + tx_gain_db - max_gain_db`` (the config's TX calibration), so
the burst is scaled by ``a = sqrt(10**((P - P_fs)/10) / mean_SSB |x|**2)``. The SSB's OFDM
symbols have a crest factor of about 8.6 dB (I or Q peak over mean power), so a requested
power closer than that to ``P_fs`` would clip the DAC: that is refused with the TX gain it
would need, rather than transmitted distorted.
"""

from __future__ import annotations

import contextlib
import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from acquisition.campaign import capture_record, longest_slew_s
from acquisition.config import BistaticCampaign, UsrpConfig
from acquisition.lab import Backends, Lab, open_role
from acquisition.nr import Numerology
from acquisition.plan import MoveUe, Orient, Step, SweepCapture
from acquisition.recorder import (
    CaptureFields,
    discard_incomplete,
    save_capture,
    save_reference,
    ssb_annotation,
)
from acquisition.run_dir import RunDirectory
from acquisition.schedule import SsbSweep, sweep_from_config
from acquisition.ssb_waveform import ssb_burst_grid, ssb_burst_waveform
from instruments.base import InstrumentDisconnected, InstrumentError

__all__ = [
    "BS_ROLES",
    "DEFAULT_LEAD_S",
    "UE_ROLES",
    "BistaticExecutor",
    "BsNode",
    "LocalBs",
    "RadioReadback",
    "burst_tx_scale",
    "next_frame_start_s",
    "open_node_role",
    "prepare_array",
    "prepare_radio",
    "ssb_spans",
    "tx_full_scale_dbm",
]

log = logging.getLogger("mmsense.bistatic")

BS_ROLES = ("bs_usrp", "bs_array", "bs_rotator")
UE_ROLES = ("ue_usrp", "ue_array", "ue_rotator")
DEFAULT_LEAD_S = 0.25
"""Frame start lead over the device time now: scheduling ~150 timed GPIO words and a
1.2 M-sample burst over the network takes tens of ms; 250 ms leaves margin."""
PPS_AGREEMENT_S = 0.5
"""Two radios on one PPS read times apart by far less than this after a common time set;
radios that latched different edges differ by a whole second."""
PPS_WAIT_S = 2.5
"""How long a radio waits for the armed PPS edge: one edge a second, with margin."""
REFERENCE_NAME = "ssb_burst"


# ============================================================================ helpers


def ssb_spans(sweep: SsbSweep, n_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(first sample, sample count) of every SSB over ``n_frames`` frames, from the capture's
    first sample: SSB k of frame f starts at ``f * samples_per_frame + start_sample[k]``."""
    spf = sweep.numerology.samples_per_frame
    frame = np.repeat(np.arange(n_frames), sweep.n_ssb)
    start = frame * spf + np.tile(sweep.start_sample, n_frames)
    count = np.tile(sweep.end_sample - sweep.start_sample, n_frames)
    return start.astype(np.int64), count.astype(np.int64)


def tx_full_scale_dbm(cfg: UsrpConfig, tx_gain_db: float) -> float:
    """Output power of a full-scale sample at ``tx_gain_db`` (the config's TX calibration)."""
    return cfg.power_at_max_gain_dbm + tx_gain_db - cfg.max_gain_db


def burst_tx_scale(
    burst: np.ndarray, sweep: SsbSweep, *, tx_power_dbm: float, full_scale_dbm: float
) -> float:
    """Digital scale that puts the mean SSB power at ``tx_power_dbm`` (module docstring).

    ``burst`` is one frame of the unit-scale burst. Raises ``ValueError`` when the scaled
    burst's I or Q peak would exceed the DAC's full scale.
    """
    start, count = ssb_spans(sweep)
    edges = np.zeros(burst.size + 1, dtype=np.int64)  # +1 where an SSB starts, -1 past its end
    np.add.at(edges, start, 1)
    np.add.at(edges, start + count, -1)
    in_ssb = np.cumsum(edges[:-1]) > 0
    mean_power = float(np.mean(np.abs(burst[in_ssb]) ** 2))
    peak = float(max(np.max(np.abs(burst.real)), np.max(np.abs(burst.imag))))
    scale = math.sqrt(10 ** ((tx_power_dbm - full_scale_dbm) / 10) / mean_power)
    if scale * peak > 1.0:
        crest_db = 10 * math.log10(peak**2 / mean_power)
        raise ValueError(
            f"waveform.tx_power_dbm {tx_power_dbm:g} dBm would clip the BS DAC: full scale is "
            f"{full_scale_dbm:g} dBm at this TX gain and the SSB's I/Q crest factor is "
            f"{crest_db:.2f} dB, so expected tx_power_dbm <= {full_scale_dbm - crest_db:.2f} "
            f"dBm, or a TX gain {tx_power_dbm + crest_db - full_scale_dbm:.2f} dB higher "
            "(instruments.bs_usrp.tx_gain_db, within its max_power_dbm)"
        )
    return scale


def next_frame_start_s(now_s: float, lead_s: float, frame_s: float) -> float:
    """The first frame boundary (a multiple of ``frame_s`` on the PPS timebase) at or after
    ``now_s + lead_s``; exact multiples are not pushed to the next frame by rounding."""
    k = math.ceil((now_s + lead_s) / frame_s - 1e-9)
    return k * frame_s


@dataclass(frozen=True)
class RadioReadback:
    """What one USRP reads back after :func:`prepare_radio`."""

    rx_if_hz: float
    tx_if_hz: float
    rx_rate_hz: float
    tx_rate_hz: float
    rx_gain_db: float
    tx_gain_db: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def prepare_radio(
    usrp: Any, cfg: UsrpConfig, sample_rate_hz: float, *, transmits: bool
) -> RadioReadback:
    """Clock and time source (reference lock checked), RX/TX tuned to the IF, both rates at
    ``sample_rate_hz``, gains. A node that does not transmit (the UE, TDD receive-only) gets
    its TX gain at the minimum, 0 dB; the BS gets ``cfg.tx_gain_db``, which the driver refuses
    above ``max_tx_gain_db`` (SafetyLimitError)."""
    usrp.set_clock_source(cfg.clock_source)
    usrp.set_time_source(cfg.time_source)
    usrp.check_ref_locked()
    rx_if = usrp.tune_rx(cfg.if_hz)
    tx_if = usrp.tune_tx(cfg.if_hz)
    rx_rate = usrp.set_rx_rate(sample_rate_hz)
    tx_rate = usrp.set_tx_rate(sample_rate_hz)
    rx_gain = usrp.set_rx_gain(cfg.rx_gain_db)
    tx_gain = usrp.set_tx_gain(cfg.tx_gain_db if transmits else 0.0)
    return RadioReadback(rx_if, tx_if, rx_rate, tx_rate, rx_gain, tx_gain)


def prepare_array(array: Any, usrp: Any, *, transmits: bool) -> None:
    """Codebook written and read back, TX/RX mode set, the GPIO pins made manual outputs."""
    array.load_codebook()
    array.verify_codebook()
    array.set_mode(transmits)
    usrp.configure_gpio_outputs(array.gpio_mask())


def open_node_role(campaign: BistaticCampaign, role: str, backends: Backends) -> Any:
    """Open one instrument of a bistatic node (``bs_usrp``, ``ue_array``, ``bs_rotator``...)
    with the real driver, reached where ``backends`` says (also used to re-open a lost link)."""
    if not isinstance(campaign, BistaticCampaign):
        raise TypeError(f"campaign must be a BistaticCampaign, got {type(campaign).__name__}")
    if role not in (*BS_ROLES, *UE_ROLES):
        raise ValueError(
            f"no instrument role {role!r} in a bistatic campaign; expected one of "
            f"{[*BS_ROLES, *UE_ROLES]}"
        )
    return open_role(campaign, role, backends)


def _unit_burst(campaign: BistaticCampaign) -> np.ndarray:
    w = campaign.waveform
    return ssb_burst_waveform(Numerology(w.scs_khz, w.fft_size), w.burst_pattern, w.n_id_cell)


# ============================================================================ the BS node


class BsNode(ABC):
    """The BS half of every sweep, as the executor sees it: the one interface of the BS node.

    Two implementations: :class:`LocalBs` drives the BS instruments in this process (the
    controller's, or the node agent's on the BS host), and ``acquisition.node.RemoteBs``
    carries every call over ZMQ to a node agent, which dispatches it to its :class:`LocalBs`.
    Every call raises InstrumentError subclasses for instrument faults.
    """

    #: the calls a node agent takes by these names (``acquisition.node``); ``prepare``,
    #: ``recover`` and ``make_safe`` are the agent's own ``configure``, ``recover``, ``make_safe``
    REMOTE_CALLS: ClassVar[tuple[str, ...]] = (
        "time_now_s",
        "arm_pps",
        "wait_pps",
        "start_orient",
        "wait_orient",
        "rotator_deg",
        "start_sweep",
        "finish_sweep",
    )

    @abstractmethod
    def prepare(self) -> dict[str, Any]:
        """Radio and array set up, the TX burst built; ``{"radio", "tx_scale",
        "full_scale_dbm"}`` (the radio's readbacks, :class:`RadioReadback`)."""

    @abstractmethod
    def time_now_s(self) -> float:
        """The BS radio's device time."""

    @abstractmethod
    def arm_pps(self, t_s: float) -> None:
        """``set_time_next_pps(t_s)``: the first half of a common time set."""

    @abstractmethod
    def wait_pps(self, t_s: float) -> float:
        """Wait for the armed edge; the device time right after."""

    @abstractmethod
    def start_orient(self, azimuth_deg: float) -> float | None:
        """Start the BS rotator towards ``azimuth_deg`` (None without a rotator)."""

    @abstractmethod
    def wait_orient(self) -> None:
        """Wait until the BS rotator is there (within its configured tolerance)."""

    @abstractmethod
    def rotator_deg(self) -> float | None:
        """The BS rotator's azimuth read back (None without a rotator)."""

    @abstractmethod
    def start_sweep(self, capture_id: str, t0_s: float) -> dict[str, Any]:
        """Queue the BS beam words of the frames from ``t0_s`` and the TX burst at ``t0_s``;
        ``{"capture_id", "t0_s", "gpio_words"}``."""

    @abstractmethod
    def finish_sweep(self, *, raise_on_error: bool = True) -> dict[str, Any]:
        """The burst's verdict from the radio's async messages: ``{"acked", "sent",
        "underflows", "sequence_errors", "time_errors"}`` (a BurstError when it failed and
        ``raise_on_error``)."""

    @abstractmethod
    def recover(self, error: InstrumentError) -> bool:
        """Bring back what ``error`` lost; True when the BS radio's timebase must be set
        again. Raises when the recovery itself fails."""

    @abstractmethod
    def make_safe(self) -> list[str]:
        """TX gain to minimum, array to receive, rotator stopped; what could not be confirmed."""


class LocalBs(BsNode):
    """The BS node's instruments in this process and its half of every sweep.

    ``lab`` holds the roles ``bs_usrp``, ``bs_array`` (and optionally ``bs_rotator``); its
    instruments are looked up on every use, so a re-opened one (``Lab.add``) takes over.
    ``reopen(role)`` opens a lost instrument again (none: a lost instrument is not recovered).
    """

    def __init__(
        self,
        campaign: BistaticCampaign,
        lab: Lab,
        *,
        reopen: Callable[[str], Any] | None = None,
    ):
        if not isinstance(campaign, BistaticCampaign):
            raise TypeError(f"campaign must be a BistaticCampaign, got {type(campaign).__name__}")
        missing = [r for r in ("bs_usrp", "bs_array") if r not in lab.instruments]
        if missing:
            raise ValueError(f"the BS station needs {missing}; got {sorted(lab.instruments)}")
        self.c = campaign
        self.lab = lab
        self.reopen = reopen
        self.sweep = sweep_from_config(campaign)
        self.frames = campaign.waveform.frames_per_capture
        self.sample_rate_hz = campaign.waveform.sample_rate_hz
        self.prepared = False
        self.tx_scale: float | None = None
        self._burst: np.ndarray | None = None

    @property
    def usrp(self) -> Any:
        return self.lab.instruments["bs_usrp"]

    @property
    def array(self) -> Any:
        return self.lab.instruments["bs_array"]

    @property
    def rotator(self) -> Any | None:
        return self.lab.instruments.get("bs_rotator")

    def prepare(self) -> dict[str, Any]:
        self.prepared = False
        cfg = self.c.instruments.bs_usrp
        readback = prepare_radio(self.usrp, cfg, self.sample_rate_hz, transmits=True)
        prepare_array(self.array, self.usrp, transmits=True)
        unit = _unit_burst(self.c)
        p_fs = tx_full_scale_dbm(cfg, readback.tx_gain_db)
        self.tx_scale = burst_tx_scale(
            unit, self.sweep, tx_power_dbm=self.c.waveform.tx_power_dbm, full_scale_dbm=p_fs
        )
        self._burst = np.tile(unit * self.tx_scale, self.frames).astype(np.complex64)
        self.prepared = True
        return {"radio": readback.as_dict(), "tx_scale": self.tx_scale, "full_scale_dbm": p_fs}

    def _require_prepared(self, what: str) -> np.ndarray:
        if not self.prepared or self._burst is None:
            raise InstrumentDisconnected(
                "the BS half is not set up (never prepared, or made safe since): prepare again",
                instrument="bs_usrp",
                command=what,
            )
        return self._burst

    # -- timebase
    def time_now_s(self) -> float:
        return float(self.usrp.time_now_s())

    def arm_pps(self, t_s: float) -> None:
        self.usrp.set_time_next_pps(t_s)

    def wait_pps(self, t_s: float) -> float:
        self.usrp.wait_for_pps(t_s, PPS_WAIT_S)
        return self.time_now_s()

    # -- rotator
    def start_orient(self, azimuth_deg: float) -> float | None:
        rot = self.rotator
        if rot is None:
            return None
        return float(rot.move_to(azimuth_deg, wait=False))

    def wait_orient(self) -> None:
        rot, cfg = self.rotator, self.c.instruments.bs_rotator
        if rot is None or cfg is None:
            return
        rot.wait_until_arrived(tolerance_deg=cfg.tolerance_deg, timeout_s=cfg.timeout_s)

    def rotator_deg(self) -> float | None:
        rot = self.rotator
        return None if rot is None else float(rot.azimuth_deg)

    # -- the sweep
    def start_sweep(self, capture_id: str, t0_s: float) -> dict[str, Any]:
        burst = self._require_prepared("start_sweep")
        events = self.sweep.events(t0_s, "bs", n_frames=self.frames)
        words = self.array.schedule_beams(self.usrp, events, tx=True)
        self.usrp.send_burst(burst, start_time_s=t0_s)
        return {"capture_id": capture_id, "t0_s": t0_s, "gpio_words": len(words)}

    def finish_sweep(self, *, raise_on_error: bool = True) -> dict[str, Any]:
        stats = self.usrp.burst_events(raise_on_error=raise_on_error)
        return {
            "acked": bool(stats.acked),
            "sent": int(stats.sent),
            "underflows": int(stats.underflows),
            "sequence_errors": int(stats.sequence_errors),
            "time_errors": int(stats.time_errors),
        }

    # -- faults
    def recover(self, error: InstrumentError) -> bool:
        """Re-open a lost BS instrument (:meth:`reopen_role`); other faults need nothing."""
        if not isinstance(error, InstrumentDisconnected) or error.instrument not in BS_ROLES:
            return False
        return self.reopen_role(error.instrument)

    def reopen_role(self, role: str) -> bool:
        """Close and open ``role`` again, and prepare again after the radio or the array;
        True when the radio restarted (its timebase must be set again)."""
        if self.reopen is None or role not in self.lab.instruments:
            return False
        log.warning("re-opening %s", role)
        with contextlib.suppress(InstrumentError):
            self.lab.instruments[role].close()
        self.lab.add(role, self.reopen(role))
        if role == "bs_rotator":
            return False
        self.prepare()
        return role == "bs_usrp"

    def make_safe(self) -> list[str]:
        self.prepared = False
        problems = []
        for role in BS_ROLES:
            inst = self.lab.instruments.get(role)
            if inst is None:
                continue
            try:
                inst.make_safe()
            except InstrumentError as exc:
                problems.append(f"{role}: {exc}")
        return problems


# ============================================================================ the executor


def ssb_annotations(sweep: SsbSweep, n_frames: int) -> list[Any]:
    """One SigMF annotation per SSB of ``n_frames`` frames (SSB index, BS beam, UE beam)."""
    start, count = ssb_spans(sweep, n_frames)
    beams_bs = np.tile(sweep.bs_beam, n_frames)
    beams_ue = np.tile(sweep.ue_beam, n_frames)
    ssb_k = np.tile(sweep.ssb_index, n_frames)
    return [
        ssb_annotation(int(s), int(n), ssb_index=int(k), bs_beam=int(b), ue_beam=int(u))
        for s, n, k, b, u in zip(start, count, ssb_k, beams_bs, beams_ue, strict=True)
    ]


class BistaticExecutor:
    """Steps of the bistatic SSB-sweep campaign (see the module docstring).

    ``lab`` holds the UE instruments (and, without a node agent, the BS ones); ``bs`` is the
    BS half (default: a :class:`LocalBs` on ``lab``). ``person`` moves the UE (and turns a
    node that has no rotator: ``turn_arrays(step)`` if it has one, else a prompt).
    """

    def __init__(
        self,
        campaign: BistaticCampaign,
        lab: Lab,
        run_dir: RunDirectory,
        person: Any,
        *,
        bs: BsNode | None = None,
        reopen: Callable[[str], Any] | None = None,
        lead_s: float = DEFAULT_LEAD_S,
    ):
        if not isinstance(campaign, BistaticCampaign):
            raise TypeError(f"campaign must be a BistaticCampaign, got {type(campaign).__name__}")
        if not (isinstance(lead_s, int | float) and math.isfinite(lead_s) and lead_s > 0):
            raise ValueError(f"lead_s must be a positive number of seconds, got {lead_s!r}")
        if bs is None:
            if campaign.instruments.bs_agent:
                raise ValueError(
                    f"instruments.bs_agent is {campaign.instruments.bs_agent!r}: the BS half runs "
                    "in the node agent, so pass bs=acquisition.node.RemoteBs(...)"
                )
            bs = LocalBs(campaign, lab, reopen=reopen)
        self.c, self.lab, self.run_dir, self.person = campaign, lab, run_dir, person
        self.bs = bs
        self.reopen = reopen
        self.lead_s = float(lead_s)
        self.sweep = sweep_from_config(campaign)
        self.frames = campaign.waveform.frames_per_capture
        self.sample_rate_hz = campaign.waveform.sample_rate_hz
        self.frame_s = self.sweep.numerology.samples_per_frame / self.sample_rate_hz
        n = self.frames * self.sweep.numerology.samples_per_frame
        self._buffer = np.zeros(n, dtype=np.complex64)
        self._ue_radio: RadioReadback | None = None
        self._bs_info: dict[str, Any] = {}
        self._prepared = False  # prepare() completed once: recoveries may re-prepare parts
        self._ue_prepared = False  # False after a UE re-open until its radio and array are set
        self._synced = False  # both radios on one PPS timebase
        self._recovery_faults: list[InstrumentError] = []
        self._observed: dict[str, dict[str, Any]] = {}  # what was commanded or read back

    # ------------------------------------------------------------------ instrument state
    def instrument_state(self) -> dict[str, dict[str, Any]]:
        """Per role, the settings last commanded and the readbacks last taken: the radios'
        IF, LO (RF = IF + LO), gains and TX state, the arrays' mode and beam, the rotators'
        targets and azimuths, the last burst's report. Built from what the steps returned,
        so it queries no instrument (nor the node agent)."""
        return {role: dict(values) for role, values in self._observed.items()}

    def _observe(self, role: str, **values: Any) -> None:
        self._observed.setdefault(role, {}).update(values)

    def _observe_radios(self) -> None:
        """The radios and arrays as :meth:`prepare` left them."""
        carrier = self.c.carrier_hz
        if self._ue_radio is not None:
            ue = self._ue_radio
            self._observe(
                "ue_usrp",
                rf_on=False,  # TDD receive-only: TX gain at its minimum
                rx_if_hz=ue.rx_if_hz,
                lo_hz=carrier - ue.rx_if_hz,
                rx_gain_db=ue.rx_gain_db,
                rate_hz=ue.rx_rate_hz,
            )
            self._observe("ue_array", mode="rx", beams=self.sweep.n_ue_beams)
        radio = self._bs_info.get("radio") or {}
        if radio:
            self._observe(
                "bs_usrp",
                rf_on=True,  # SS bursts at the configured power, every capture
                tx_if_hz=radio["tx_if_hz"],
                lo_hz=carrier - radio["tx_if_hz"],
                tx_gain_db=radio["tx_gain_db"],
                tx_power_dbm=self.c.waveform.tx_power_dbm,
                rate_hz=radio["tx_rate_hz"],
            )
            self._observe("bs_array", mode="tx", beams=self.sweep.n_bs_beams)

    # ------------------------------------------------------------------ prepare
    def _prepare_ue(self) -> None:
        self._ue_prepared = False
        inst = self.c.instruments
        self._ue_radio = prepare_radio(
            self.lab.ue_usrp, inst.ue_usrp, self.sample_rate_hz, transmits=False
        )
        prepare_array(self.lab.ue_array, self.lab.ue_usrp, transmits=False)
        self._ue_prepared = True

    def synchronize_timebase(self) -> float:
        """Both radios on one PPS timebase: ``set_time_next_pps(t)`` armed on both, then both
        waited for; ``t`` is the UE's next whole second, so a UE already on the timebase keeps
        it. Returns ``t``. Radios that latched different edges raise InstrumentError."""
        self._synced = False
        ue = self.lab.ue_usrp
        t_s = float(math.floor(ue.time_now_s()) + 1)
        self.bs.arm_pps(t_s)
        ue.set_time_next_pps(t_s)
        ue.wait_for_pps(t_s)
        bs_now = self.bs.wait_pps(t_s)
        ue_now = ue.time_now_s()
        if abs(bs_now - ue_now) > PPS_AGREEMENT_S:
            raise InstrumentError(
                f"BS and UE radios latched different PPS edges (device times {bs_now:.6f} and "
                f"{ue_now:.6f} s after arming {t_s:g} s); arm them again",
                instrument="bs_usrp, ue_usrp",
                command=f"set_time_next_pps({t_s:g})",
            )
        self._synced = True
        return t_s

    def prepare(self) -> None:
        self._prepared = False
        self._prepare_ue()
        self._bs_info = self.bs.prepare()
        self._observe_radios()
        self.synchronize_timebase()
        self._save_reference()
        self._prepared = True

    def _save_reference(self) -> None:
        w = self.c.waveform
        numerology = Numerology(w.scs_khz, w.fft_size)
        save_reference(
            self.run_dir.tx,
            REFERENCE_NAME,
            _unit_burst(self.c),
            ssb_burst_grid(numerology, w.burst_pattern, w.n_id_cell),
            self.sample_rate_hz,
            {
                "mmsense:scs_khz": w.scs_khz,
                "mmsense:fft_size": w.fft_size,
                "mmsense:burst_pattern": w.burst_pattern,
                "mmsense:n_id_cell": w.n_id_cell,
                "mmsense:n_ssb": self.sweep.n_ssb,
                "mmsense:ssb_start_samples": [int(s) for s in self.sweep.start_sample],
                "mmsense:tx_power_dbm": w.tx_power_dbm,
                "mmsense:tx_scale": float(self._bs_info.get("tx_scale", math.nan)),
                "mmsense:frames_per_capture": w.frames_per_capture,
            },
            frequency_hz=self.c.carrier_hz,
        )

    # ------------------------------------------------------------------ faults
    def recover(self, step: Step | None, error: InstrumentError) -> None:
        """Drop a partial capture; re-open what was lost (UE instrument, BS instrument or the
        node agent), prepare it again and put both radios on one timebase again when a radio
        restarted. A recovery that fails (the link drops again while re-opening, the agent
        does not come back) raises, as the monostatic executor's does: the runner records
        that fault too, and its next attempt meets the fault again and counts against
        ``faults.max_retries``. What a failed recovery left undone (a UE radio not set up,
        radios off the common timebase) is done by the next one."""
        if isinstance(step, SweepCapture):
            discard_incomplete(self.run_dir.captures, step.capture_id)
        role = error.instrument
        if isinstance(error, InstrumentDisconnected) and role in UE_ROLES:
            self._reopen_ue(role)
        elif self.bs.recover(error):
            self._synced = False
        if not self._prepared:
            return  # the runner's next attempt at prepare() does the rest
        if not self._ue_prepared:
            self._prepare_ue()
        if not self._synced:
            self.synchronize_timebase()

    def _reopen_ue(self, role: str) -> None:
        if self.reopen is None or role not in self.lab.instruments:
            return
        log.warning("re-opening %s", role)
        with contextlib.suppress(InstrumentError):
            self.lab.instruments[role].close()
        self.lab.add(role, self.reopen(role))
        if role != "ue_rotator":
            self._ue_prepared = False
            self._synced = self._synced and role != "ue_usrp"

    def recovery_faults(self) -> list[InstrumentError]:
        """Faults met and handled since the last call (a BS TX fault whose capture had failed
        at the UE already): the runner records them in the manifest."""
        faults, self._recovery_faults = self._recovery_faults, []
        return faults

    # ------------------------------------------------------------------ steps
    def execute(self, step: Step) -> dict[str, Any] | None:
        if isinstance(step, MoveUe):
            self.person.move_ue(step)
            return None
        if isinstance(step, Orient):
            self._orient(step)
            return None
        if isinstance(step, SweepCapture):
            return self._capture(step)
        raise TypeError(f"the bistatic executor cannot run a {step.kind} step")

    def _orient(self, step: Orient) -> None:
        """Both rotators turn at once (rotator azimuth = alpha + mount_offset_deg, see
        ``RotatorConfig.azimuth_for``); a node without one is turned by the person."""
        inst = self.c.instruments
        if step.needs_person:
            turn = getattr(self.person, "turn_arrays", None)
            if turn is not None:
                turn(step)
            else:
                ask = getattr(self.person, "ask", input)
                ask(f"{step.describe()} -- press Enter when done ")
        ue_rot = self.lab.instruments.get("ue_rotator")
        if ue_rot is not None and step.ue_azimuth_deg is not None:
            ue_rot.move_to(step.ue_azimuth_deg, wait=False)
            self._observe("ue_rotator", target_deg=step.ue_azimuth_deg)
        if step.bs_azimuth_deg is not None:
            self.bs.start_orient(step.bs_azimuth_deg)
            if inst.bs_rotator is not None:
                self._observe("bs_rotator", target_deg=step.bs_azimuth_deg)
        # no mount can be there before its slew at the configured rate: wait that long before
        # the first poll instead of asking a turning mount where it is
        self.lab.clock.sleep(self._slew_s())
        if ue_rot is not None and inst.ue_rotator is not None:
            ue_rot.wait_until_arrived(
                tolerance_deg=inst.ue_rotator.tolerance_deg, timeout_s=inst.ue_rotator.timeout_s
            )
        if step.bs_azimuth_deg is not None:
            self.bs.wait_orient()
        settle = max(
            (r.settle_s for r in (inst.ue_rotator, inst.bs_rotator) if r is not None), default=0.0
        )
        self.lab.clock.sleep(settle)  # let the mounts stop swinging (on the lab's clock)

    def _slew_s(self) -> float:
        """The longer of the two rotators' slews from the azimuths last read back to the targets
        last commanded (:func:`~acquisition.campaign.longest_slew_s`)."""
        inst = self.c.instruments
        return longest_slew_s(
            (
                self._observed.get(role, {}).get("azimuth_deg"),
                self._observed.get(role, {}).get("target_deg"),
                cfg.slew_deg_s,
            )
            for role, cfg in (("ue_rotator", inst.ue_rotator), ("bs_rotator", inst.bs_rotator))
            if cfg is not None
        )

    def _sweep(self, step: SweepCapture) -> tuple[float, Any, dict[str, Any]]:
        """Both halves of one sweep from the next frame start ``t0``: (t0, the UE's capture,
        the BS burst's report)."""
        ue = self.lab.ue_usrp
        t0 = next_frame_start_s(ue.time_now_s(), self.lead_s, self.frame_s)
        ue_events = self.sweep.events(t0, "ue", n_frames=self.frames)
        ue_words = self.lab.ue_array.schedule_beams(ue, ue_events, tx=False)
        bs_words = self.bs.start_sweep(step.capture_id, t0)["gpio_words"]
        try:
            rx = ue.capture(step.n_samples, start_time_s=t0, out=self._buffer)
        except InstrumentError:
            self._burst_report_after_failed_capture()
            raise
        burst = self.bs.finish_sweep()
        for role, words, beams in (
            ("ue_array", len(ue_words), self.sweep.ue_beam),
            ("bs_array", bs_words, self.sweep.bs_beam),
        ):  # after the sweep an array rests on the last beam it was switched to
            self._observe(role, beam=int(beams[-1]), gpio_words=int(words), frame_start_s=t0)
        self._observe("bs_usrp", burst_acked=burst["acked"], underflows=burst["underflows"])
        return t0, rx, burst

    def _burst_report_after_failed_capture(self) -> None:
        """The UE capture failed: the burst's report is read all the same (the next burst must
        not meet it), and a TX fault it holds is the BS radio's own, met in the same capture,
        so it is recorded too (:meth:`recovery_faults`), not dropped with the capture."""
        try:
            self.bs.finish_sweep(raise_on_error=True)
        except InstrumentError as exc:
            log.warning("the BS burst of the failed capture failed too: %s", exc)
            self._recovery_faults.append(exc)

    def _capture_fields(self, step: SweepCapture, t0: float, burst: dict[str, Any]) -> Any:
        """What one sweep capture measured: where, the rotators' readbacks, IF and LO."""
        inst = self.c.instruments
        ue_rot = self.lab.instruments.get("ue_rotator")
        ue_rot_deg = None if ue_rot is None else float(ue_rot.azimuth_deg)
        bs_rot_deg = self.bs.rotator_deg()
        for role, deg in (("ue_rotator", ue_rot_deg), ("bs_rotator", bs_rot_deg)):
            if deg is not None:
                self._observe(role, azimuth_deg=deg)
        rx_if = float(self.lab.ue_usrp.rx_freq_hz)
        lo_hz = self.c.carrier_hz - rx_if  # the mmWave LO module: RF = IF + LO
        radio = self._ue_radio.as_dict() if self._ue_radio is not None else {}
        extra = {
            "mmsense:track": step.track,
            "mmsense:point_index": step.point_index,
            "mmsense:orientation_index": step.orientation_index,
            "mmsense:ue_orientation_deg": step.ue_deg,
            "mmsense:bs_orientation_deg": step.bs_deg,
            "mmsense:ue_mount_offset_deg": (
                inst.ue_rotator.mount_offset_deg if inst.ue_rotator else None
            ),
            "mmsense:bs_mount_offset_deg": (
                inst.bs_rotator.mount_offset_deg if inst.bs_rotator else None
            ),
            "mmsense:position_m": list(step.position_m),
            "mmsense:bs_position_m": list(self.c.plan.bs_position_m),
            "mmsense:if_hz": rx_if,
            "mmsense:rx_gain_db": radio.get("rx_gain_db"),
            "mmsense:frame_start_s": t0,
            "mmsense:frames": self.frames,
            "mmsense:tx_power_dbm": self.c.waveform.tx_power_dbm,
            "mmsense:burst_acked": burst["acked"],
        }
        return CaptureFields(
            location=step.point_index,
            orientation_deg=step.ue_deg,
            rotator_tx_deg=bs_rot_deg,
            rotator_rx_deg=ue_rot_deg,
            lo_tx_hz=lo_hz,
            lo_rx_hz=lo_hz,
            extra={k: v for k, v in extra.items() if v is not None},
        )

    def _capture(self, step: SweepCapture) -> dict[str, Any]:
        t0, rx, burst = self._sweep(step)
        result = save_capture(
            self.run_dir.captures,
            step.capture_id,
            rx.samples,
            sample_rate_hz=self.sample_rate_hz,
            frequency_hz=self.c.carrier_hz,
            hw_time_s=rx.start_time_s,
            capture=self._capture_fields(step, t0, burst),
            global_fields={
                "mmsense:campaign": self.c.name,
                "mmsense:kind": self.c.kind,
                "mmsense:burst_pattern": self.c.waveform.burst_pattern,
                "mmsense:n_id_cell": self.c.waveform.n_id_cell,
            },
            annotations=ssb_annotations(self.sweep, self.frames),
        )
        return capture_record(
            step,
            result.sha512,
            track=step.track,
            point_index=step.point_index,
            orientation_index=step.orientation_index,
            frame_start_s=t0,
        )

    def make_safe(self) -> list[str]:
        """The BS half made safe (the lab's own instruments are the session's to close)."""
        try:
            return self.bs.make_safe()
        except InstrumentError as exc:
            return [f"bs: {exc}"]
