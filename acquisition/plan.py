"""Campaign plans as data: the ordered steps of a campaign, before anything moves.

A plan is what to measure and in what order (move the cart or the UE, point the horns or
orient the arrays, capture); the campaign runner executes it and owns retries, faults and
safety. Each capture has a stable, human-readable id (``loc007_dir012``, ``a_p003_o2``) that
is the file stem of its SigMF recording, so ``resume`` can tell what is done. A plan can be
printed (:meth:`Plan.describe`), counted (:meth:`Plan.count`) and checked against the
instruments' limits (:meth:`Plan.check`) before the lab is booked.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

from acquisition.config import (
    BistaticCampaign,
    Campaign,
    MonostaticCampaign,
    RotatorConfig,
)
from acquisition.nr import Numerology, ofdm_symbol_layout
from acquisition.schedule import (
    ARRAY_SWITCHING_TIME_S,
    orientation_sets,
    sweep_from_config,
)
from instruments.rotator import equivalent_azimuths_deg

__all__ = [
    "Capture",
    "MoveCart",
    "MoveUe",
    "Orient",
    "Plan",
    "PlanProblem",
    "PointHorns",
    "Step",
    "SweepCapture",
    "bistatic_capture_id",
    "build_plan",
    "monostatic_capture_id",
]


# ============================================================================ plan steps

_STEM = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


def _width(n: int, minimum: int) -> int:
    return max(minimum, len(str(max(n - 1, 0))))


def monostatic_capture_id(
    location_index: int, direction_index: int, *, widths: tuple[int, int] = (3, 3)
) -> str:
    """``loc007_dir012``: 0-based location and scan-direction indices, zero padded."""
    return f"loc{location_index:0{widths[0]}d}_dir{direction_index:0{widths[1]}d}"


def bistatic_capture_id(
    track: str, point_index: int, orientation_index: int, *, widths: tuple[int, int] = (3, 1)
) -> str:
    """``a_p003_o2``: track name, 0-based point index and orientation index at that point."""
    if not isinstance(track, str) or not _STEM.match(track):
        raise ValueError(
            f"UE track name {track!r} cannot start a capture file stem; expected letters, "
            "digits, '-' or '_' (starting with a letter or digit)"
        )
    return f"{track}_p{point_index:0{widths[0]}d}_o{orientation_index:0{widths[1]}d}"


def _fmt_xy(p: tuple[float, float]) -> str:
    return f"({p[0]:g}, {p[1]:g}) m"


def _fmt_samples(n_samples: int, sample_rate_hz: float) -> str:
    return (
        f"{n_samples} samples ({n_samples / sample_rate_hz * 1e3:.4g} ms) at "
        f"{sample_rate_hz / 1e6:g} MS/s"
    )


@dataclass(frozen=True)
class Step:
    """One thing a campaign does. ``kind`` names the step type in counts and listings."""

    kind: ClassVar[str] = "step"
    summary: ClassVar[str] = ""

    def describe(self) -> str:
        return repr(self)

    def rotator_targets(self) -> dict[str, float]:
        """The azimuth each rotator role turns to in this step (none for most steps)."""
        return {}


@dataclass(frozen=True)
class MoveCart(Step):
    """Move the monostatic cart to a location and heading (a person pushes it)."""

    kind: ClassVar[str] = "move_cart"
    summary: ClassVar[str] = "a person moves the cart to the next location and heading"
    location_index: int
    position_m: tuple[float, float]
    heading_deg: float
    needs_person: bool = True

    def describe(self) -> str:
        return (
            f"move cart to location {self.location_index} at {_fmt_xy(self.position_m)}, "
            f"heading {self.heading_deg:g} deg"
        )


@dataclass(frozen=True)
class PointHorns(Step):
    """Turn both horn rotators to one scan direction (relative to the cart heading).

    The two horns stand side by side on the cart and look the same way [monostatic paper
    V-D]; each rotator's target is ``RotatorConfig.azimuth_for(direction)`` (direction plus
    its ``mount_offset_deg``).
    """

    kind: ClassVar[str] = "point_horns"
    summary: ClassVar[str] = "both rotators turn the horns to the scan direction"
    direction_deg: float  # relative to the cart heading
    tx_azimuth_deg: float  # rotator_tx target: direction + its mount_offset_deg
    rx_azimuth_deg: float  # rotator_rx target: direction + its mount_offset_deg
    location_index: int
    direction_index: int

    def rotator_targets(self) -> dict[str, float]:
        return {"rotator_tx": self.tx_azimuth_deg, "rotator_rx": self.rx_azimuth_deg}

    def describe(self) -> str:
        return (
            f"horns to {self.direction_deg:g} deg (rotator_tx {self.tx_azimuth_deg:g}, "
            f"rotator_rx {self.rx_azimuth_deg:g} deg) at location {self.location_index}"
        )


@dataclass(frozen=True)
class Capture(Step):
    """Transmit the uplink OFDM radar waveform and record the echoes: one SigMF recording."""

    kind: ClassVar[str] = "capture"
    summary: ClassVar[str] = "record one direction's echoes (one SigMF recording each)"
    capture_id: str
    location_index: int
    direction_index: int
    n_samples: int
    sample_rate_hz: float
    direction_deg: float  # relative to the cart heading
    azimuth_deg: float  # global azimuth of the scan direction: heading + direction
    position_m: tuple[float, float]

    def describe(self) -> str:
        return (
            f"{self.capture_id}: {_fmt_samples(self.n_samples, self.sample_rate_hz)}, "
            f"looking at {self.azimuth_deg:g} deg"
        )


@dataclass(frozen=True)
class MoveUe(Step):
    """Move the UE to its next trajectory point (a person carries it)."""

    kind: ClassVar[str] = "move_ue"
    summary: ClassVar[str] = "a person moves the UE to the next trajectory point"
    track: str
    point_index: int
    position_m: tuple[float, float]
    needs_person: bool = True

    def describe(self) -> str:
        return (
            f"move UE of track {self.track!r} to point {self.point_index} at "
            f"{_fmt_xy(self.position_m)}"
        )


@dataclass(frozen=True)
class Orient(Step):
    """Turn the UE and BS arrays to one orientation pair (the paper's alpha_u, alpha_pa).

    A beam at dictionary angle theta (eq. 7) then points at global azimuth theta + alpha
    (eq. 1). Each rotator's target is ``RotatorConfig.azimuth_for(alpha)`` (alpha plus its
    ``mount_offset_deg``); ``None`` where the node has no rotator and a person turns it.
    """

    kind: ClassVar[str] = "orient"
    summary: ClassVar[str] = "turn UE and BS arrays to an orientation pair (Tables I/II)"
    ue_deg: float
    bs_deg: float
    track: str
    point_index: int
    orientation_index: int
    ue_azimuth_deg: float | None = None  # ue_rotator target
    bs_azimuth_deg: float | None = None  # bs_rotator target
    needs_person: bool = False  # a side without a rotator must be turned by hand

    def rotator_targets(self) -> dict[str, float]:
        targets = {"ue_rotator": self.ue_azimuth_deg, "bs_rotator": self.bs_azimuth_deg}
        return {role: az for role, az in targets.items() if az is not None}

    def describe(self) -> str:
        hand = " (by hand)" if self.needs_person else ""
        targets = [f"{role} {az:g}" for role, az in self.rotator_targets().items()]
        rotators = f" [{', '.join(targets)} deg]" if targets else ""
        return (
            f"orient UE {self.ue_deg:g} deg, BS {self.bs_deg:g} deg{rotators}{hand} "
            f"(track {self.track!r} point {self.point_index}, pair {self.orientation_index})"
        )


@dataclass(frozen=True)
class SweepCapture(Step):
    """Record ``frames`` frames of the 64-SSB exhaustive beam sweep at the UE."""

    kind: ClassVar[str] = "sweep_capture"
    summary: ClassVar[str] = "record SSB beam-sweep frames at the UE (one SigMF recording each)"
    capture_id: str
    track: str
    point_index: int
    orientation_index: int
    frames: int
    n_samples: int
    sample_rate_hz: float
    ue_deg: float
    bs_deg: float
    position_m: tuple[float, float]

    def describe(self) -> str:
        return (
            f"{self.capture_id}: {self.frames} frame(s), "
            f"{_fmt_samples(self.n_samples, self.sample_rate_hz)}"
        )


_STEP_KINDS: dict[str, type[Step]] = {
    cls.kind: cls for cls in (MoveCart, PointHorns, Capture, MoveUe, Orient, SweepCapture)
}


@dataclass(frozen=True)
class PlanProblem:
    """Something in a plan that would fail or misbehave, found before anything moves."""

    message: str
    step_index: int | None = None
    step: Step | None = None
    key: str = ""  # the config key path to fix ("instruments.rotator_tx.limits_deg")

    def __str__(self) -> str:
        if self.step_index is None or self.step is None:
            return self.message
        return f"step {self.step_index} ({self.step.kind}): {self.message}"


# ============================================================================ plans


@dataclass(frozen=True, eq=False)
class Plan:
    """The ordered steps of a campaign, built by :func:`build_plan` from its config."""

    campaign: Campaign
    steps: tuple[Step, ...]

    def __len__(self) -> int:
        return len(self.steps)

    def __iter__(self) -> Iterator[Step]:
        return iter(self.steps)

    def __getitem__(self, i: int) -> Step:
        return self.steps[i]

    @property
    def kind(self) -> str:
        return self.campaign.kind

    def captures(self) -> list[Capture | SweepCapture]:
        """Every capture step, in execution order."""
        return [s for s in self.steps if isinstance(s, Capture | SweepCapture)]

    def capture_ids(self) -> list[str]:
        """The capture ids (SigMF file stems), in execution order."""
        return [c.capture_id for c in self.captures()]

    def count(self, kind: str | type[Step]) -> int:
        """Number of steps of ``kind``: a step class or its ``kind`` name ("capture", ...)."""
        if isinstance(kind, type) and issubclass(kind, Step):
            cls = kind
        elif isinstance(kind, str) and kind in _STEP_KINDS:
            cls = _STEP_KINDS[kind]
        else:
            raise ValueError(
                f"kind must be a Step class or one of {sorted(_STEP_KINDS)}, got {kind!r}"
            )
        return sum(isinstance(s, cls) for s in self.steps)

    def describe(self) -> str:
        """A short listing: per step kind its count, what it does, and its first and last step."""
        lines = [
            f"{self.campaign.name} ({self.kind}): {len(self.steps)} steps, "
            f"{len(self.captures())} captures"
        ]
        seen: dict[str, list[Step]] = {}
        for s in self.steps:
            seen.setdefault(s.kind, []).append(s)
        for kind, steps in seen.items():
            lines.append(f"  {kind:<14} x{len(steps):<6} {type(steps[0]).summary}")
            lines.append(f"      first: {steps[0].describe()}")
            if len(steps) > 1:
                lines.append(f"      last:  {steps[-1].describe()}")
        return "\n".join(lines)

    def check(self) -> list[PlanProblem]:
        """Problems found without touching hardware; an empty list means the plan can run.

        Rotator targets with no equivalent (mod 360, as the drivers command them) inside a
        rotator's ``limits_deg``; bistatic: trajectory points with
        no orientation pair, an SSB sweep that cannot be scheduled with the configured guard,
        and a guard shorter than the array's switching time; duplicate capture ids.
        """
        problems: list[PlanProblem] = []
        inst = self.campaign.instruments
        for i, s in enumerate(self.steps):
            for role, target_deg in s.rotator_targets().items():
                rotator = getattr(inst, role)
                if rotator is not None:
                    problems += _limit_problems(i, s, role, rotator, target_deg)
        if isinstance(self.campaign, BistaticCampaign):
            problems += self._check_bistatic()
        ids = self.capture_ids()
        if len(set(ids)) != len(ids):
            dup = sorted({c for c in ids if ids.count(c) > 1})
            problems.append(PlanProblem(f"capture ids are not unique: {dup[:5]}", key="plan"))
        return problems

    def _check_bistatic(self) -> list[PlanProblem]:
        c = self.campaign
        assert isinstance(c, BistaticCampaign)
        problems: list[PlanProblem] = []
        for track in c.plan.ue_tracks:
            for j, pairs in enumerate(orientation_sets(c.plan, len(track.points_m))):
                if not pairs:
                    problems.append(
                        PlanProblem(
                            f"track {track.name!r} point {j} (1-based {j + 1}) has no "
                            "orientation pair in plan.orientations; it will not be measured",
                            key="plan.orientations",
                        )
                    )
        try:
            sweep = sweep_from_config(c)
        except ValueError as exc:
            problems.append(
                PlanProblem(f"SSB sweep (waveform, bs_array/ue_array): {exc}", key="waveform")
            )
        else:
            # back-to-back SSBs (case D, on_short_gap="clip") put the transient in the CP by
            # design; only a guard shorter than the switching time is a mistake
            eaten = int(sweep.transient_in_cp_samples.max())
            if eaten and sweep.guard_samples < sweep.switching_samples:
                problems.append(
                    PlanProblem(
                        f"waveform.guard_samples={sweep.guard_samples} is shorter than the "
                        f"array's {ARRAY_SWITCHING_TIME_S * 1e9:g} ns switching time "
                        f"({sweep.switching_samples} samples at "
                        f"{sweep.sample_rate_hz / 1e6:g} MS/s): the transient takes {eaten} "
                        "samples of each SSB's first cyclic prefix; expected guard_samples >= "
                        f"{sweep.switching_samples}",
                        key="waveform.guard_samples",
                    )
                )
        return problems


def _limit_problems(
    index: int, step: Step, role: str, rotator: RotatorConfig, target_deg: float
) -> list[PlanProblem]:
    lo, hi = rotator.limits_deg
    # the drivers command any azimuth by an equivalent (mod 360) inside the limits
    if equivalent_azimuths_deg(target_deg, (lo, hi)).size:
        return []
    return [
        PlanProblem(
            f"{role} target {target_deg:g} deg (or any equivalent mod 360) is outside "
            f"instruments.{role}.limits_deg [{lo:g}, {hi:g}] ({step.describe()})",
            index,
            step,
            key=f"instruments.{role}.limits_deg",
        )
    ]


def build_plan(campaign: Campaign) -> Plan:
    """The steps of ``campaign``, in execution order (see the step classes).

    Monostatic [monostatic paper V-D]: at each cart location, :class:`MoveCart`, then per
    scan direction :class:`PointHorns` (both rotators to the direction, relative to the
    cart) and :class:`Capture`. Bistatic [SLAM paper II-B, IV-A, V-A]: per UE track and
    trajectory point, :class:`MoveUe`, then per orientation pair applicable at that point
    :class:`Orient` and :class:`SweepCapture`.
    """
    if isinstance(campaign, MonostaticCampaign):
        steps = _monostatic_steps(campaign)
    elif isinstance(campaign, BistaticCampaign):
        steps = _bistatic_steps(campaign)
    else:
        raise TypeError(
            f"campaign must be a MonostaticCampaign or BistaticCampaign, got "
            f"{type(campaign).__name__}"
        )
    return Plan(campaign, tuple(steps))


def _monostatic_steps(c: MonostaticCampaign) -> list[Step]:
    w, plan = c.waveform, c.plan
    numerology = Numerology(w.scs_khz, w.fft_size)
    cp, starts = ofdm_symbol_layout(numerology, w.n_symbols)
    n_samples = int(starts[-1] + cp[-1] + w.fft_size)
    rot_tx, rot_rx = c.instruments.rotator_tx, c.instruments.rotator_rx
    points, headings = plan.location_points(), plan.location_headings()
    directions = plan.scan.directions_deg()
    widths = (_width(len(points), 3), _width(len(directions), 3))
    steps: list[Step] = []
    for i, (xy, heading) in enumerate(zip(points, headings, strict=True)):
        position = (float(xy[0]), float(xy[1]))
        steps.append(MoveCart(i, position, float(heading)))
        for j, direction in enumerate(directions):
            steps.append(
                PointHorns(
                    direction, rot_tx.azimuth_for(direction), rot_rx.azimuth_for(direction), i, j
                )
            )
            steps.append(
                Capture(
                    capture_id=monostatic_capture_id(i, j, widths=widths),
                    location_index=i,
                    direction_index=j,
                    n_samples=n_samples,
                    sample_rate_hz=numerology.sample_rate_hz,
                    direction_deg=direction,
                    azimuth_deg=heading + direction,
                    position_m=position,
                )
            )
    return steps


def _azimuth(rotator: RotatorConfig | None, alpha_deg: float) -> float | None:
    return None if rotator is None else rotator.azimuth_for(alpha_deg)


def _bistatic_steps(c: BistaticCampaign) -> list[Step]:
    w, plan, inst = c.waveform, c.plan, c.instruments
    numerology = Numerology(w.scs_khz, w.fft_size)
    n_samples = w.frames_per_capture * numerology.samples_per_frame
    n_points_max = max(len(t.points_m) for t in plan.ue_tracks)
    n_pairs_max = max(len(plan.orientations_at(i)) for i in range(n_points_max))
    widths = (_width(n_points_max, 3), _width(n_pairs_max, 1))
    steps: list[Step] = []
    held: tuple[float, float] | None = None  # orientation the arrays hold now
    for track in plan.ue_tracks:
        for j, xy in enumerate(track.points_m):
            position = (float(xy[0]), float(xy[1]))
            steps.append(MoveUe(track.name, j, position))
            for o, pair in enumerate(plan.orientations_at(j)):
                by_hand = (
                    inst.ue_rotator is None and (held is None or held[0] != pair.ue_deg)
                ) or (inst.bs_rotator is None and (held is None or held[1] != pair.bs_deg))
                held = (pair.ue_deg, pair.bs_deg)
                steps.append(
                    Orient(
                        pair.ue_deg,
                        pair.bs_deg,
                        track.name,
                        j,
                        o,
                        ue_azimuth_deg=_azimuth(inst.ue_rotator, pair.ue_deg),
                        bs_azimuth_deg=_azimuth(inst.bs_rotator, pair.bs_deg),
                        needs_person=by_hand,
                    )
                )
                steps.append(
                    SweepCapture(
                        capture_id=bistatic_capture_id(track.name, j, o, widths=widths),
                        track=track.name,
                        point_index=j,
                        orientation_index=o,
                        frames=w.frames_per_capture,
                        n_samples=n_samples,
                        sample_rate_hz=numerology.sample_rate_hz,
                        ue_deg=pair.ue_deg,
                        bs_deg=pair.bs_deg,
                        position_m=position,
                    )
                )
    return steps
