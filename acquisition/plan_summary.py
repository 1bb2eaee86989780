"""What a campaign will do, counted before anything moves: the figures ``check`` prints.

Captures, samples and bytes follow from the config and the NR numerology exactly; wall time
is an estimate from the rotators' slew rates, settle times, capture durations and the time a
person needs to move the cart, so that a user can see whether a campaign fits a lab booking.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from acquisition.config import BistaticCampaign, Campaign, MonostaticCampaign, RotatorConfig
from acquisition.plan import (
    Capture,
    MoveCart,
    MoveUe,
    Orient,
    Plan,
    PointHorns,
    SweepCapture,
    build_plan,
)

BYTES_PER_SAMPLE_CI16 = 4  # interleaved int16 I and Q ("ci16_le" in SigMF)
PER_CAPTURE_OVERHEAD_S = 0.05  # arm, fetch and metadata per capture (estimate)
SPEED_OF_LIGHT_M_S = 299_792_458.0


@dataclass(frozen=True)
class InstrumentUse:
    """One instrument the campaign will open."""

    role: str
    driver: str
    address: str


@dataclass
class PlanSummary:
    """Counts and estimates for one campaign."""

    kind: str
    locations: int
    orientations: int  # orientation pairs (bistatic) or headings used (monostatic)
    directions_per_location: int  # scan directions (monostatic) or beam pairs (bistatic)
    captures: int
    samples_per_capture: int
    sample_rate_hz: float
    wall_time_s: float
    instruments: list[InstrumentUse] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def samples(self) -> int:
        return self.captures * self.samples_per_capture

    @property
    def bytes_on_disk(self) -> int:
        return self.samples * BYTES_PER_SAMPLE_CI16

    @property
    def capture_duration_s(self) -> float:
        return self.samples_per_capture / self.sample_rate_hz


def _slew_s(rotator: RotatorConfig | None, angle_deg: float) -> float:
    if rotator is None or not angle_deg:
        return 0.0
    return abs(angle_deg) / rotator.slew_deg_s + rotator.settle_s


def estimate_wall_time_s(plan: Plan) -> float:
    """Walk the plan: person moves, rotator slews (the slowest rotator counts), captures."""
    c = plan.campaign
    position: dict[str, float] = {}  # rotator role -> azimuth it stands at
    total = 0.0
    moved = False
    for step in plan.steps:
        if isinstance(step, MoveCart | MoveUe):
            total += c.plan.relocation_s if moved else 0.0
            moved = True
        elif isinstance(step, PointHorns | Orient):
            slews = []
            for role, target in step.rotator_targets().items():
                here = position.get(role)
                rotator = getattr(c.instruments, role)
                slews.append(_slew_s(rotator, 0.0 if here is None else target - here))
                position[role] = target
            total += max(slews, default=0.0)
        elif isinstance(step, Capture | SweepCapture):
            total += step.n_samples / step.sample_rate_hz + PER_CAPTURE_OVERHEAD_S
    return total


def summarize(campaign: Campaign, plan: Plan | None = None) -> PlanSummary:
    """Count what ``campaign`` will measure (from its plan, built here if not given) and
    estimate how long it takes."""
    plan = build_plan(campaign) if plan is None else plan
    captures = plan.captures()
    first = captures[0]
    if isinstance(campaign, MonostaticCampaign):
        return _summarize_monostatic(campaign, plan, first)
    return _summarize_bistatic(campaign, plan, first)


def _instrument_uses(
    instruments: object, roles: tuple[tuple[str, str], ...]
) -> list[InstrumentUse]:
    """The instruments a campaign opens: each ``(role, address field)`` whose config is set."""
    uses = []
    for role, address_field in roles:
        cfg = getattr(instruments, role)
        if cfg is not None:
            uses.append(InstrumentUse(role, cfg.driver, getattr(cfg, address_field)))
    return uses


def _summary(
    c: Campaign,
    plan: Plan,
    first: Capture | SweepCapture,
    *,
    locations: int,
    orientations: int,
    directions_per_location: int,
    instruments: list[InstrumentUse],
    notes: list[str],
) -> PlanSummary:
    """The summary's counts that follow from the plan alike for both kinds."""
    return PlanSummary(
        kind=c.kind,
        locations=locations,
        orientations=orientations,
        directions_per_location=directions_per_location,
        captures=len(plan.captures()),
        samples_per_capture=first.n_samples,
        sample_rate_hz=first.sample_rate_hz,
        wall_time_s=estimate_wall_time_s(plan),
        instruments=instruments,
        notes=notes,
    )


def _summarize_monostatic(c: MonostaticCampaign, plan: Plan, first: Capture) -> PlanSummary:
    w = c.waveform
    instruments = _instrument_uses(
        c.instruments,
        (
            ("vst", "resource"),
            ("lo_tx", "resource"),
            ("lo_rx", "resource"),
            ("rotator_tx", "port"),
            ("rotator_rx", "port"),
        ),
    )
    scan = c.plan.scan
    notes = [
        f"waveform: {w.n_active} subcarriers x {w.n_symbols} symbols, FFT {w.fft_size}, "
        f"{first.sample_rate_hz / 1e6:g} MS/s, range cell c/2B = "
        f"{SPEED_OF_LIGHT_M_S / (2 * w.n_active * w.scs_khz * 1e3):.3f} m",
        f"scan {scan.start_deg:g}..{scan.stop_deg:g} deg step {scan.step_deg:g}",
        f"cart moves between locations need a person (~{c.plan.relocation_s:g} s each)",
    ]
    return _summary(
        c,
        plan,
        first,
        locations=plan.count(MoveCart),
        orientations=len(set(c.plan.location_headings())),
        directions_per_location=len(scan.directions_deg()),
        instruments=instruments,
        notes=notes,
    )


def _summarize_bistatic(c: BistaticCampaign, plan: Plan, first: SweepCapture) -> PlanSummary:
    w, inst = c.waveform, c.instruments
    instruments = _instrument_uses(
        inst,
        (
            ("bs_usrp", "args"),
            ("ue_usrp", "args"),
            ("bs_array", "bridge"),
            ("ue_array", "bridge"),
            ("bs_rotator", "port"),
            ("ue_rotator", "port"),
        ),
    )
    notes = [
        f"SSB sweep: 64 SSBs ({w.burst_pattern} pattern) = {inst.bs_array.n_beams} BS x "
        f"{inst.ue_array.n_beams} UE beams per frame, {first.sample_rate_hz / 1e6:g} MS/s, "
        f"FFT {w.fft_size}",
        f"{len(c.plan.ue_tracks)} UE track(s); BS at {tuple(c.plan.bs_position_m)}",
    ]
    if inst.bs_agent:
        notes.append(f"BS half runs on the node agent at {inst.bs_agent}")
    return _summary(
        c,
        plan,
        first,
        locations=plan.count(MoveUe),
        orientations=len(c.plan.orientations),
        directions_per_location=inst.bs_array.n_beams * inst.ue_array.n_beams,
        instruments=instruments,
        notes=notes,
    )
