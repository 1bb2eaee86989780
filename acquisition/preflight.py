"""Everything ``check`` verifies, verified the same way before ``dry-run`` and ``run``.

:func:`prepare` loads a campaign config, the scenario it names and its plan, and raises one
:class:`~instruments.validation.ConfigError` naming the config file with every problem found,
each with its key path: the config itself (:func:`acquisition.config.load_config`), the
scenario file (its problems are reported under the config's ``scenario`` key, with the
scenario's own file and key path), the plan against the instruments
(:meth:`acquisition.plan.Plan.check`), the plan against the floor plan (every location, track
point and the BS inside the scenario's bounds) and the dry-run fault specs against the
simulators (a role the campaign has, a fault that role's simulator knows, a capture the plan
has). ``check``, ``dry-run`` and ``run`` all call it, so a run refuses whatever ``check``
refuses, before a run directory exists or anything is switched on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from acquisition.config import BistaticCampaign, Campaign, MonostaticCampaign, load_config
from acquisition.plan import Plan, build_plan
from instruments.validation import ConfigError, Problem

if TYPE_CHECKING:
    from acquisition.scenario import Scenario

__all__ = ["Prepared", "channel_problems", "fault_problems", "prepare", "scenario_fit_problems"]


@dataclass(frozen=True)
class Prepared:
    """A campaign that passed every check, with its scenario and plan."""

    campaign: Campaign
    scenario_path: Path
    scenario: Scenario
    plan: Plan


def prepare(config_path: str | Path) -> Prepared:
    """Load and check ``config_path`` with its scenario and plan (see the module docstring)."""
    config_path = Path(config_path)
    source = str(config_path)
    campaign = load_config(config_path)
    scenario_path, scenario = _load_scenario(campaign, config_path)
    plan = build_plan(campaign)
    problems = scenario_fit_problems(campaign, scenario)
    problems += [Problem(p.key or "plan", str(p)) for p in plan.check()]
    problems += fault_problems(campaign, len(plan.captures()))
    problems += channel_problems(campaign, scenario)
    problems += tx_power_problems(campaign)
    if problems:
        raise ConfigError(source, problems)
    return Prepared(campaign, scenario_path, scenario, plan)


def _load_scenario(campaign: Campaign, config_path: Path) -> tuple[Path, Scenario]:
    from acquisition.scenario import ScenarioNotFoundError, find_scenario, load_scenario

    source = str(config_path)
    try:
        candidate = (config_path.parent / campaign.scenario).resolve()
        path = candidate if candidate.is_file() else find_scenario(campaign.scenario)
    except ScenarioNotFoundError as exc:
        raise ConfigError(source, [Problem("scenario", str(exc))]) from None
    except (OSError, ValueError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise ConfigError(
            source,
            [Problem("scenario", f"cannot resolve the path: {exc}", campaign.scenario, True)],
        ) from None
    try:
        scenario = load_scenario(path)
    except ConfigError as exc:
        raise ConfigError(
            source, [Problem("scenario", f"{path}: {p.render()}") for p in exc.problems]
        ) from None
    if not scenario.walls:
        raise ConfigError(
            source,
            [
                Problem(
                    "scenario",
                    f"{path}: walls: expected at least one wall; a campaign's floor plan "
                    "bounds its locations and is what the maps are scored against (got none)",
                )
            ],
        )
    return path, scenario


def scenario_fit_problems(campaign: Campaign, scenario: Scenario) -> list[Problem]:
    """Every location (monostatic), track point and the BS (bistatic) must lie inside the
    scenario's floor plan bounds."""
    xmin, ymin, xmax, ymax = scenario.bounds()
    bounds = f"[{xmin:g}, {xmax:g}] x [{ymin:g}, {ymax:g}] m"
    problems: list[Problem] = []

    def check(path: str, p: tuple[float, float]) -> None:
        if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
            problems.append(
                Problem(path, f"outside the scenario {scenario.name!r} {bounds}", list(p), True)
            )

    if isinstance(campaign, MonostaticCampaign):
        for i, p in enumerate(campaign.plan.location_points()):
            check(f"plan.locations[{i}]", p)
    else:
        check("plan.bs_position_m", campaign.plan.bs_position_m)
        for t, track in enumerate(campaign.plan.ue_tracks):
            for i, p in enumerate(track.points_m):
                check(f"plan.ue_tracks[{t}].points_m[{i}]", p)
    return problems


def tx_power_problems(campaign: Campaign) -> list[Problem]:
    """Bistatic: the SSB burst at ``waveform.tx_power_dbm`` must fit the BS DAC's full scale at
    the configured TX gain (the check the BS station makes when it prepares, made here too)."""
    if not isinstance(campaign, BistaticCampaign):
        return []
    from acquisition.bistatic import burst_tx_scale, tx_full_scale_dbm
    from acquisition.nr import Numerology
    from acquisition.schedule import sweep_from_config
    from acquisition.ssb_waveform import ssb_burst_waveform

    w, usrp = campaign.waveform, campaign.instruments.bs_usrp
    try:
        sweep = sweep_from_config(campaign)
    except ValueError:
        return []  # Plan.check reports the sweep
    unit = ssb_burst_waveform(Numerology(w.scs_khz, w.fft_size), w.burst_pattern, w.n_id_cell)
    try:
        burst_tx_scale(
            unit,
            sweep,
            tx_power_dbm=w.tx_power_dbm,
            full_scale_dbm=tx_full_scale_dbm(usrp, usrp.tx_gain_db),
        )
    except ValueError as exc:
        return [Problem("waveform.tx_power_dbm", str(exc).removeprefix("waveform.tx_power_dbm "))]
    return []


def channel_problems(campaign: Campaign, scenario: Scenario) -> list[Problem]:
    """The ray-traced channel backend needs an ITU type for every material the scene uses."""
    if getattr(campaign.simulation, "channel", "image") != "raytrace":
        return []
    used = {w.material for w in scenario.walls} | {o.material for o in scenario.objects}
    used |= {scenario.floor_material, scenario.ceiling_material}
    problems = []
    for name in sorted(used):
        try:
            scenario.itu_type_of(name)
        except ValueError as exc:
            problems.append(Problem("simulation.channel", f"raytrace: {exc}"))
    return problems


def _fault_catalog(campaign: Campaign) -> dict[str, tuple[str, ...]]:
    """The faults each simulated instrument of a dry run can inject, by role."""
    from sims import ftdi_usb_sim, rotator_sim, siggen_sim
    from sims.ni_sim import device as ni_device
    from sims.uhd_sim import device as uhd_device

    if isinstance(campaign, MonostaticCampaign):
        return {
            "vst": ni_device.FAULTS,
            "lo_tx": siggen_sim.FAULTS,
            "lo_rx": siggen_sim.FAULTS,
            "rotator_tx": rotator_sim.FAULTS,
            "rotator_rx": rotator_sim.FAULTS,
        }
    assert isinstance(campaign, BistaticCampaign)
    catalog = {
        "bs_usrp": uhd_device.FAULTS,
        "ue_usrp": uhd_device.FAULTS,
        "bs_array": ftdi_usb_sim.FAULTS,
        "ue_array": ftdi_usb_sim.FAULTS,
    }
    for role in ("bs_rotator", "ue_rotator"):
        if getattr(campaign.instruments, role) is not None:
            catalog[role] = rotator_sim.FAULTS
    return catalog


#: Faults that need parameters a fault spec may not carry: parameter -> what it is.
_NEEDS = {"stuck_bit": ("register", "bit")}


def fault_problems(campaign: Campaign, n_captures: int) -> list[Problem]:
    """``simulation.inject_faults`` entries a dry run could not inject: an instrument role the
    campaign does not have, a fault that role's simulator does not know, parameters a fault
    needs, or a capture number beyond the plan."""
    specs = campaign.simulation.inject_faults
    if not specs:
        return []
    catalog = _fault_catalog(campaign)
    problems = []
    for i, spec in enumerate(specs):
        key = f"simulation.inject_faults[{i}]"
        faults = catalog.get(spec.instrument)
        if faults is None:
            problems.append(
                Problem(
                    f"{key}.instrument",
                    f"no simulated instrument {spec.instrument!r}; expected a role of this "
                    f"campaign: {sorted(catalog)}",
                )
            )
        elif spec.fault not in faults:
            problems.append(
                Problem(
                    f"{key}.fault",
                    f"the {spec.instrument} simulator has no such fault; expected one of "
                    f"{list(faults)}",
                    spec.fault,
                    True,
                )
            )
        elif spec.fault in _NEEDS:
            missing = [p for p in _NEEDS[spec.fault] if getattr(spec, p, None) is None]
            if missing:
                problems.append(
                    Problem(
                        f"{key}.fault",
                        f"{spec.fault} needs {' and '.join(missing)}, which this fault spec "
                        "does not give",
                        spec.fault,
                        True,
                    )
                )
        if spec.at_capture >= n_captures:
            problems.append(
                Problem(
                    f"{key}.at_capture",
                    f"beyond the plan's {n_captures} captures; expected 0..{n_captures - 1}",
                    spec.at_capture,
                    True,
                )
            )
    return problems
