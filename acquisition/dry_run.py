"""A simulated lab for dry runs: the world, and a simulator behind every instrument's protocol.

This is the one place outside the tests that imports :mod:`sims` (ARCHITECTURE.md: "nothing imports
sims except the place where a dry run swaps real backends for simulated ones").

:class:`SimulatedLab` builds the :class:`~sims.world.World` of the config's scenario, starts a
simulator for every instrument the config names (a SCPI server on loopback per signal
generator, a rotator on a pseudo-terminal or TCP port, simulated NI/UHD sessions, an emulated
USB bridge), wires them into the world, and hands the campaign runner :class:`Backends` that
point the *real* drivers at the simulators. It also stands in for the person who moves the cart
(:meth:`move_cart`), injects the faults the config asks for, and writes the ground truth.

Bistatic configs (:meth:`SimulatedLab._build_bistatic`): the world holds two phased-array
nodes, ``bs`` at ``plan.bs_position_m`` and ``ue`` (moved by :meth:`move_ue`), each with the
DFT codebook of its array config and a heading (broadside azimuth, alpha + 90 deg) that follows
its rotator simulator: alpha = rotator azimuth - mount_offset_deg. Each USRP is a
``sims.uhd_sim`` device on its node whose LO module shifts by carrier - IF (the 2.8 GHz IF
lands on 28 GHz), with the TX calibration and gain range of its USRP config; each array's
USB-SPI bridge is an emulated FT232H on one pyusb
backend (the bridge URL's serial selects it). With ``instruments.bs_agent`` the BS radio and
bridge live in the node agent's process instead (:class:`RemoteNodeSimulation`), acting on this
world through a :class:`~sims.world_service.WorldServer`; the BS rotator simulator stays here
(its pseudo-terminal is opened by the agent), so the BS heading is still read live.

Faults (``simulation.inject_faults``) are armed just before the plan's capture ``at_capture``:
the next commands of that instrument then fail ``count`` times, and the runner's recovery is
exercised. The phased arrays' faults (:data:`ARRAY_OPEN_TIME_FAULTS`) are not of that kind:
they are conditions of the hardware (unplugged, unpowered, a bad MISO line, a stuck register
bit) that last for the run and that the driver finds when it opens the array and reads its
codebook back. They are open-time faults: with ``at_capture: 0`` they are armed before the lab
is opened (the run then stops with the array's typed error); any other ``at_capture`` is
refused. ``pll_unlock`` is simulated (STATUS.PLL_LOCK reads 0) but no driver reads that flag
yet, so asking for it is refused rather than silently testing nothing.

The lab clock (``simulation.clock``, :mod:`instruments.clock`): by default a
:class:`~instruments.clock.VirtualClock` shared by the drivers, the executors and the rotator
simulators, so a slew, a mount's settle time and the person's cart move (``plan.relocation_s``)
take their modelled lab time at once, while the real drivers still poll the simulators over
their protocols at their own poll intervals. The runner's ETA and the manifest's per-capture
``duration_s`` are then the lab's; captures are byte-identical to a dry run on the real clock
(``simulation.clock: real``, every wait as long as in the lab). With ``bs_agent`` the clock is
kept in a file the node agent's process shares (:meth:`SimulatedLab.agent_simulation`).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import yaml

from acquisition.config import (
    BistaticCampaign,
    Campaign,
    MonostaticCampaign,
    PhasedArrayConfig,
    RotatorConfig,
    SignalGeneratorConfig,
    UsrpConfig,
)
from acquisition.lab import Backends, codebook_for
from acquisition.plan import Capture, MoveCart, MoveUe, Orient, Step, SweepCapture, build_plan
from acquisition.scenario import Scenario
from instruments.antennas import HornAntenna
from instruments.catalog import driver
from instruments.clock import WALL_CLOCK, Clock, VirtualClock, clock_from_spec
from sims.rotator_sim import RotatorSimulator
from sims.scpi_instrument import SimulatedScpiInstrument
from sims.scpi_server import ScpiServer
from sims.world import World, cart_antenna_positions
from sims.world_service import RemoteWorld, WorldServer

log = logging.getLogger("mmsense.dry_run")

CAPTURE_SLOT_S = 1.0  # world time between the starts of consecutive captures' slots
# Bistatic captures: the radios' common timebase is set at the first PPS edge (world 1 s), and
# a capture with retries, or a timebase set again after a lost radio (the next whole second),
# must stay inside its slot, so the slots are longer and start after that first edge.
BISTATIC_FIRST_SLOT_S = 2.0
BISTATIC_SLOT_S = 2.0
_VST_IDS = itertools.count()
# faults of the arrays' simulated beamformer/bridge: hardware conditions that last for the run
ARRAY_OPEN_TIME_FAULTS = ("no_device", "unpowered", "corrupt_readback", "stuck_bit")
# simulated, but no driver looks at it yet: STATUS.PLL_LOCK is not read when an array is prepared
ARRAY_UNCHECKED_FAULTS = ("pll_unlock",)


def _simulator_for(kind: str, cfg: Any, **context: Any) -> Any:
    """The dry-run simulator of one config section, built as its driver's registry entry says
    (:mod:`instruments.catalog`): a signal generator's SCPI model, a rotator protocol's
    controller on ``context['clock']``."""
    return driver(cfg.driver, kind).load_simulator()(cfg, **context)


class SimulatedLab:
    """Simulators for every instrument of ``campaign``, sharing one world."""

    def __init__(
        self,
        campaign: Campaign,
        scenario: Scenario,
        *,
        scenario_path: Path | None = None,
    ):
        self.campaign = campaign
        self.scenario = scenario
        self.scenario_path = scenario_path
        self._clock_dir: Path | None = None
        self.clock = self._lab_clock(campaign)
        self.world = World(
            scenario,
            carrier_hz=campaign.carrier_hz,
            seed=campaign.simulation.seed,
            max_reflection_order=campaign.simulation.max_reflection_order,
            channel=campaign.simulation.channel,
        )
        self.backends = Backends(visa_library="@py", clock=self.clock)
        self.servers: dict[str, ScpiServer] = {}
        self.signal_generators: dict[str, SimulatedScpiInstrument] = {}
        self.rotators: dict[str, RotatorSimulator] = {}
        self.devices: dict[str, Any] = {}
        self._pending_faults = list(campaign.simulation.inject_faults)
        # every capture happens in its own slot of world time, whatever ran before it, so a
        # capture's I/Q (noise included) is the same in a resumed run as in an uninterrupted one
        plan = build_plan(campaign)
        self._capture_slot = {c.capture_id: i for i, c in enumerate(plan.captures())}
        # the cart's next pose after each one, so its paths are traced while this one's run
        carts = [step for step in plan.steps if isinstance(step, MoveCart)]
        self._next_cart = dict(itertools.pairwise(carts))
        self._first_cart = carts[0] if carts else None
        self._poses: list[dict[str, Any]] = []
        self._cart_heading_deg = 0.0
        self._hand_alpha_deg: dict[str, float] = {"bs": 0.0, "ue": 0.0}
        self.bridges: dict[str, Any] = {}
        self.world_server: Any = None
        self.agent: Any = None  # the node agent's client, for faults of the BS in the agent
        try:
            if isinstance(campaign, MonostaticCampaign):
                self._build_monostatic(campaign)
            elif isinstance(campaign, BistaticCampaign):
                self._build_bistatic(campaign)
            else:
                raise TypeError(f"not a campaign: {type(campaign).__name__}")
            self._arm_open_time_faults()
        except BaseException:
            self.close()
            raise

    def _arm_open_time_faults(self) -> None:
        """Array faults are conditions of the hardware, found when the array is opened (chip
        ID, PLL lock, codebook read back) and lasting for the run: armed before anything is
        opened when asked for at capture 0, refused later (they would act only at a re-open
        that can then never succeed)."""
        for i, spec in enumerate(list(self._pending_faults)):
            where = f"simulation.inject_faults[{i}]"
            if spec.fault in ARRAY_UNCHECKED_FAULTS:
                raise ValueError(
                    f"{where}: {spec.fault!r} would go unnoticed: no driver reads the array's "
                    "STATUS.PLL_LOCK when it prepares the array, so the injection tests nothing"
                )
            if spec.fault not in ARRAY_OPEN_TIME_FAULTS:
                continue
            if spec.at_capture != 0:
                raise ValueError(
                    f"{where}: {spec.fault!r} on {spec.instrument!r} is an open-time fault (the "
                    "array finds it when opened and it lasts for the run); use at_capture: 0"
                )
            if spec.instrument in self.bridges:
                self._pending_faults.remove(spec)
                log.info("arming %s on %s before the array is opened", spec.fault, spec.instrument)
                _BridgeFaults(self.bridges[spec.instrument]).inject(spec.fault, spec.count)

    # ------------------------------------------------------------------ building
    def _lab_clock(self, campaign: Campaign) -> Clock:
        """``simulation.clock``: the wall clock, or a virtual one (in a file the node agent
        shares when the BS half runs there)."""
        if campaign.simulation.clock == "real":
            return WALL_CLOCK
        if isinstance(campaign, BistaticCampaign) and campaign.instruments.bs_agent:
            self._clock_dir = Path(tempfile.mkdtemp(prefix="mmsense-clock-"))
            return VirtualClock(path=self._clock_dir / "lab_clock")
        return VirtualClock()

    def _start_signal_generator(
        self, role: str, cfg: SignalGeneratorConfig
    ) -> SimulatedScpiInstrument:
        gen = _simulator_for("signal_generator", cfg)
        server = ScpiServer(gen).start()
        self.signal_generators[role], self.servers[role] = gen, server
        self.backends.addresses[role] = server.resource
        return gen

    def _start_rotator(self, role: str, cfg: RotatorConfig) -> RotatorSimulator:
        sim = _simulator_for("rotator", cfg, clock=self.clock).start()
        self.rotators[role] = sim
        self.backends.addresses[role] = sim.port
        return sim

    def _build_monostatic(self, c: MonostaticCampaign) -> None:
        from sims import ni_sim

        inst = c.instruments
        lo_tx = self._start_signal_generator("lo_tx", inst.lo_tx)
        lo_rx = self._start_signal_generator("lo_rx", inst.lo_rx)
        horn = HornAntenna(c.horn_gain_dbi, c.horn_beamwidth_deg)
        first = c.plan.location_points()[0]
        tx_xy, rx_xy = cart_antenna_positions(first, 0.0, c.antenna_separation_m)
        for node, role, xy in (("tx", "rotator_tx", tx_xy), ("rx", "rotator_rx", rx_xy)):
            sim = self._start_rotator(role, getattr(inst, role))
            offset = getattr(inst, role).mount_offset_deg
            self.world.add_node(
                node,
                xy,
                self._heading_source(sim, offset),
                antenna=horn,
                noise_figure_db=c.simulation.noise_figure_db,
            )
        if self._first_cart is not None:  # its paths are traced while the instruments open
            self.world.prefetch_paths(
                *cart_antenna_positions(
                    self._first_cart.position_m,
                    self._first_cart.heading_deg,
                    c.antenna_separation_m,
                )
            )
        resource = f"SIM-VST-{next(_VST_IDS)}"
        self.devices["vst"] = ni_sim.register_vst(
            resource,
            world=self.world,
            tx_node="tx",
            rx_node="rx",
            tx_lo=ni_sim.lo_from_mxg(lo_tx),
            rx_lo=ni_sim.lo_from_mxg(lo_rx),
        )
        self._vst_resource = resource
        self.backends.addresses["vst"] = resource
        self.backends.nirfsa_module = ni_sim.nirfsa
        self.backends.nirfsg_module = ni_sim.nirfsg

    def _build_bistatic(self, c: BistaticCampaign) -> None:
        from sims import uhd_sim
        from sims.ftdi_usb_sim import FtdiUsbBackend

        inst = c.instruments
        first_ue = c.plan.ue_tracks[0].points_m[0]
        for side, xy in (("bs", c.plan.bs_position_m), ("ue", first_ue)):
            rot_cfg: RotatorConfig | None = getattr(inst, f"{side}_rotator")
            sim = self._start_rotator(f"{side}_rotator", rot_cfg) if rot_cfg is not None else None
            self.world.add_node(
                side,
                xy,
                self._array_heading_source(side, sim, rot_cfg),
                codebook=codebook_for(getattr(inst, f"{side}_array")),
                noise_figure_db=c.simulation.noise_figure_db,
            )
        local = ("ue",) if inst.bs_agent else ("ue", "bs")
        self.backends.uhd_module = uhd_sim
        self.backends.usb_backend = FtdiUsbBackend()
        for side in local:
            usrp_cfg: UsrpConfig = getattr(inst, f"{side}_usrp")
            array_cfg: PhasedArrayConfig = getattr(inst, f"{side}_array")
            self.devices[f"{side}_usrp"] = uhd_sim.register_device(
                usrp_cfg.args,
                world=self.world,
                node=side,
                rf_offset_hz=c.carrier_hz - usrp_cfg.if_hz,
                pin_map=array_cfg.gpio,
                **usrp_hardware(usrp_cfg),
            )
            self.bridges[f"{side}_array"] = self.backends.usb_backend.add_device(
                bridge_serial(array_cfg.bridge, f"instruments.{side}_array.bridge")
            )
        if inst.bs_agent:
            self.world_server = WorldServer(self.world).start()

    def agent_simulation(self) -> dict[str, Any]:
        """What a node agent needs to simulate the BS in its own process (the ``simulation``
        of its ``configure`` request): this world's endpoint and the BS rotator's port."""
        if self.world_server is None:
            raise RuntimeError("this simulated lab serves no world: the config has no bs_agent")
        addresses = {r: self.backends.addresses[r] for r in ("bs_rotator",) if r in self.rotators}
        return {
            "world_endpoint": self.world_server.endpoint,
            "clock": self.world.clock,
            "lab_clock": self.clock.spec(),
            "addresses": addresses,
            "rotator_poll_interval_s": self.backends.rotator_poll_interval_s,
        }

    def _array_heading_source(
        self, side: str, sim: RotatorSimulator | None, cfg: RotatorConfig | None
    ) -> Callable[[], float]:
        """The array's broadside azimuth: alpha + 90 deg, with alpha = rotator azimuth -
        mount offset (``OrientationPair``); a node without a rotator holds what the person set.
        """
        if sim is None or cfg is None:
            return lambda: self._hand_alpha_deg[side] + 90.0
        offset = cfg.mount_offset_deg
        return lambda: sim.azimuth_deg - offset + 90.0

    def _heading_source(self, sim: RotatorSimulator, mount_offset_deg: float):
        """The horn's global heading: cart heading + (rotator azimuth - mount offset)."""

        def heading() -> float:
            return self._cart_heading_deg + sim.azimuth_deg - mount_offset_deg

        return heading

    # ------------------------------------------------------------------ the person
    def _relocate(self) -> None:
        """The person's walk to the next location takes ``plan.relocation_s`` of lab time (the
        first placement of a session is where the run starts, as in ``check``'s estimate)."""
        if self._poses:
            self.clock.sleep(self.campaign.plan.relocation_s)

    def move_cart(self, step: MoveCart) -> None:
        """In a dry run the simulator moves the cart (in the lab a person does)."""
        c = self.campaign
        self._relocate()
        tx_xy, rx_xy = cart_antenna_positions(
            step.position_m, step.heading_deg, c.antenna_separation_m
        )
        self._cart_heading_deg = step.heading_deg
        self.world.set_pose("tx", tx_xy)
        self.world.set_pose("rx", rx_xy)
        upcoming = self._next_cart.get(step)
        if upcoming is not None:
            self.world.prefetch_paths(
                *cart_antenna_positions(
                    upcoming.position_m, upcoming.heading_deg, c.antenna_separation_m
                )
            )
        self._poses.append(
            {
                "location": step.location_index,
                "position_m": list(step.position_m),
                "heading_deg": step.heading_deg,
                "tx_position_m": tx_xy.tolist(),
                "rx_position_m": rx_xy.tolist(),
            }
        )

    def move_ue(self, step: MoveUe) -> None:
        """In a dry run the simulator carries the UE to its next point (in the lab a person)."""
        self._relocate()
        self.world.set_pose("ue", step.position_m)
        self._poses.append(
            {
                "track": step.track,
                "point_index": step.point_index,
                "position_m": list(step.position_m),
                "bs_position_m": list(self.campaign.plan.bs_position_m),
            }
        )

    def turn_arrays(self, step: Orient) -> None:
        """A node without a rotator is turned by hand to the step's orientation (alpha)."""
        self._hand_alpha_deg["ue"] = step.ue_deg
        self._hand_alpha_deg["bs"] = step.bs_deg

    # ------------------------------------------------------------------ faults
    def slot_start_s(self, capture_index: int) -> float:
        """World time at which capture number ``capture_index`` of the plan starts its slot."""
        if isinstance(self.campaign, BistaticCampaign):
            return BISTATIC_FIRST_SLOT_S + capture_index * BISTATIC_SLOT_S
        return capture_index * CAPTURE_SLOT_S

    def before_step(self, index: int, step: Step) -> None:
        """Move the world clock to the capture's slot and inject the config's faults
        (``{instrument: ROLE, fault: NAME, at_capture: N}``, N the capture's index in the plan)."""
        if isinstance(step, Capture | SweepCapture):
            n = self._capture_slot[step.capture_id]
            self.world.advance_to(self.slot_start_s(n))
            for spec in list(self._pending_faults):
                if spec.at_capture == n:
                    self._pending_faults.remove(spec)
                    self.inject(spec.instrument, spec.fault, spec.count)

    def inject(self, role: str, fault: str, count: int = 1) -> None:
        """Inject ``fault`` into the simulator behind instrument ``role`` (the BS radio and
        bridge of a node agent: through the agent)."""
        target = (
            self.signal_generators.get(role) or self.rotators.get(role) or self.devices.get(role)
        )
        remote = self.remote_roles()
        if target is None and role in self.bridges:
            target = _BridgeFaults(self.bridges[role])
        if target is None and role not in remote:
            known = [*self.signal_generators, *self.rotators, *self.devices, *self.bridges]
            raise ValueError(
                f"simulation.inject_faults: no simulated instrument {role!r}; have "
                f"{sorted([*known, *remote])}"
            )
        log.info("injecting %s x%d into %s", fault, count, role)
        if target is None:
            if self.agent is None:
                raise ValueError(f"{role!r} is simulated in the node agent, which is not attached")
            self.agent.request("inject", role=role, fault=fault, count=count)
            return
        target.inject(fault, count)

    def remote_roles(self) -> tuple[str, ...]:
        """Roles simulated in the node agent's process (none without a node agent)."""
        if isinstance(self.campaign, BistaticCampaign) and self.campaign.instruments.bs_agent:
            return ("bs_usrp", "bs_array")
        return ()

    def attach_agent(self, client: Any) -> None:
        """The node agent's client, through which faults of the agent's simulators are sent."""
        self.agent = client

    # ------------------------------------------------------------------ truth
    def write_truth(self, truth_dir: Path) -> None:
        """Scenario and node poses as the simulator used them (the run's ``truth/``)."""
        truth_dir.mkdir(parents=True, exist_ok=True)
        if self.scenario_path is not None:
            shutil.copyfile(self.scenario_path, truth_dir / "scenario.yaml")
        else:
            (truth_dir / "scenario.yaml").write_text(
                yaml.safe_dump(self.scenario.model_dump(mode="json"), sort_keys=False)
            )
        with open(truth_dir / "poses.jsonl", "w", encoding="utf-8") as f:
            for pose in self._poses:
                f.write(json.dumps(pose) + "\n")
        (truth_dir / "instruments.json").write_text(json.dumps(self.instrument_states(), indent=2))
        if isinstance(self.campaign, MonostaticCampaign):
            self._write_monostatic_targets(truth_dir / "targets.jsonl")
        if isinstance(self.campaign, BistaticCampaign):
            features = self._bistatic_features()
            (truth_dir / "features.json").write_text(json.dumps(features, indent=2))
        world = self.world.truth()
        world["antenna_separation_m"] = getattr(self.campaign, "antenna_separation_m", None)
        (truth_dir / "world.json").write_text(json.dumps(world, indent=2, default=_jsonable))

    def _paths_at(self, tx: str, rx: str, tx_xy_m: Any, rx_xy_m: Any) -> Any:
        """The paths the world's channel gives between nodes ``tx`` and ``rx`` placed at the
        given points: :meth:`World.paths` itself (the config's backend, its cache), with the
        nodes put back where they were afterwards."""
        with self.world._lock:
            a, b = self.world.node(tx), self.world.node(rx)
            saved = a.position_m.copy(), b.position_m.copy()
            try:
                self.world.set_pose(tx, tx_xy_m)
                self.world.set_pose(rx, rx_xy_m)
                return self.world.paths(tx, rx)
            finally:
                a.position_m, b.position_m = saved

    def _write_monostatic_targets(self, path: Path) -> None:
        """Per planned location, what the channel lets the cart see (sims.truth): the GOSPA
        targets and the diffuse wall cells, computed from the plan so a resumed run's truth is
        the whole campaign's. No processing parameter enters except the chart's range."""
        from sims.truth import monostatic_truth

        c = self.campaign
        link = monostatic_link(c)
        with open(path, "w", encoding="utf-8") as f:
            for step in build_plan(c).steps:
                if not isinstance(step, MoveCart):
                    continue
                tx_xy, rx_xy = cart_antenna_positions(
                    step.position_m, step.heading_deg, c.antenna_separation_m
                )
                paths = self._paths_at("tx", "rx", tx_xy, rx_xy)
                seen = monostatic_truth(self.scenario, paths, tx_xy, rx_xy, step.heading_deg, link)
                record = {"location": step.location_index, "heading_deg": step.heading_deg}
                f.write(json.dumps({**record, **seen}) + "\n")

    def _bistatic_features(self) -> dict[str, Any]:
        """The PA and the VAs of the paths the channel produced between the BS and every UE
        point of the plan (sims.truth.bistatic_features)."""
        from sims.truth import bistatic_features

        c = self.campaign
        bs = c.plan.bs_position_m
        points = {tuple(p) for tr in c.plan.ue_tracks for p in tr.points_m}
        observations = [(p, self._paths_at("bs", "ue", bs, p)) for p in sorted(points)]
        return bistatic_features(self.scenario, bs, observations, bistatic_link(c))

    def instrument_states(self) -> dict[str, dict[str, Any]]:
        """What the simulated instruments are doing now, read from the simulators themselves."""
        states: dict[str, dict[str, Any]] = {}
        for role, mxg in self.signal_generators.items():
            st = mxg.state
            states[role] = {
                "rf_on": st.rf_on,
                "frequency_hz": st.frequency_hz,
                "power_dbm": st.power_dbm,
                "user_max_dbm": st.user_max_dbm,
            }
        for role, sim in self.rotators.items():
            states[role] = {"azimuth_deg": sim.azimuth_deg}
        if "vst" in self.devices:
            vst = self.devices["vst"]
            states["vst"] = {
                "rf_output_on": bool(vst.rf_output_on),
                "radiating": bool(vst.radiating),
            }
        for role in ("bs_usrp", "ue_usrp"):
            if role in self.devices:
                st = self.devices[role].state()
                states[role] = {
                    k: st[k] for k in ("tx_gain_db", "rx_gain_db", "tx_rf_hz", "rx_rf_hz")
                }
        return states

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        for server in self.servers.values():
            server.stop()
        for sim in self.rotators.values():
            sim.stop()
        if "vst" in self.devices:
            from sims import ni_sim

            ni_sim.unregister_vst(self._vst_resource)
        if self.world_server is not None:
            self.world_server.stop()
            self.world_server = None
        self.servers.clear()
        self.rotators.clear()
        self.devices.clear()
        self.world.close()
        if self._clock_dir is not None:  # the node agent has stopped with the session
            if isinstance(self.clock, VirtualClock):
                self.clock.close()
            shutil.rmtree(self._clock_dir, ignore_errors=True)
            self._clock_dir = None

    def __enter__(self) -> SimulatedLab:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RemoteNodeSimulation:
    """The simulated BS radio and array bridge inside a node agent (a dry run's other process).

    The radio is a ``sims.uhd_sim`` device on the controller's world node ``bs``, reached
    through :class:`~sims.world_service.RemoteWorld` (so its TX bursts and beam switches reach
    the UE's receiver in the controller); the bridge an emulated FT232H on a pyusb backend of
    this process; the rotator is the controller's simulator, at the port in
    ``spec["addresses"]``. ``spec`` is :meth:`SimulatedLab.agent_simulation`.
    """

    def __init__(self, campaign: BistaticCampaign, spec: dict[str, Any]):
        from sims import uhd_sim
        from sims.ftdi_usb_sim import FtdiUsbBackend

        if not isinstance(spec, dict) or not isinstance(spec.get("world_endpoint"), str):
            raise ValueError(
                f"simulation must be a mapping with a 'world_endpoint' string, got {spec!r}"
            )
        inst = campaign.instruments
        self.world = _AgentWorld(spec["world_endpoint"], clock=str(spec.get("clock", "virtual")))
        try:
            self.backends = Backends(
                addresses={str(k): str(v) for k, v in dict(spec.get("addresses", {})).items()},
                uhd_module=uhd_sim,
                usb_backend=FtdiUsbBackend(),
                rotator_poll_interval_s=spec.get("rotator_poll_interval_s"),
                clock=clock_from_spec(spec.get("lab_clock", WALL_CLOCK.spec()), "lab_clock"),
            )
            self.devices = {
                "bs_usrp": uhd_sim.register_device(
                    inst.bs_usrp.args,
                    world=self.world,  # type: ignore[arg-type]
                    node="bs",
                    rf_offset_hz=campaign.carrier_hz - inst.bs_usrp.if_hz,
                    pin_map=inst.bs_array.gpio,
                    **usrp_hardware(inst.bs_usrp),
                )
            }
            self.bridges = {
                "bs_array": self.backends.usb_backend.add_device(
                    bridge_serial(inst.bs_array.bridge, "instruments.bs_array.bridge")
                )
            }
        except BaseException:
            self.world.close()
            raise

    def inject(self, role: str, fault: str, count: int = 1) -> None:
        if role in self.devices:
            self.devices[role].inject(fault, count)
        elif role in self.bridges:
            _BridgeFaults(self.bridges[role]).inject(fault, count)
        else:
            raise ValueError(
                f"no simulated instrument {role!r} in the node agent; have "
                f"{sorted([*self.devices, *self.bridges])}"
            )

    def close(self) -> None:
        self.world.close()
        if isinstance(self.backends.clock, VirtualClock):
            self.backends.clock.close()  # the controller's file: stop sharing it


class _AgentWorld(RemoteWorld):
    """RemoteWorld as a simulated device's world: nodes are checked by the world's owner (an
    unknown node fails there), and the clock kind is the owner's."""

    def __init__(self, endpoint: str, *, clock: str):
        super().__init__(endpoint)
        self.clock = clock

    def node(self, name: str) -> None:
        return None


class _BridgeFaults:
    """Faults of an emulated USB bridge (``Ft232hSim.inject``): they last until cleared, so
    ``count`` does not apply."""

    def __init__(self, bridge: Any):
        self.bridge = bridge

    def inject(self, fault: str, count: int = 1) -> None:
        self.bridge.inject(fault)


def usrp_hardware(cfg: UsrpConfig) -> dict[str, Any]:
    """Hardware parameters of a simulated USRP that match the config's TX calibration: a
    full-scale sample leaves at ``power_at_max_gain_dbm`` at ``max_gain_db``."""
    return {
        "tx_max_output_dbm": cfg.power_at_max_gain_dbm,
        "gain_range_db": (0.0, cfg.max_gain_db, 0.5),
    }


def bridge_serial(url: str, where: str) -> str:
    """The serial a pyftdi URL ``ftdi://ftdi:232h:SERIAL/1`` selects (the simulated bridge's)."""
    netloc = urlsplit(url).netloc
    parts = netloc.split(":")
    if len(parts) < 3 or not parts[2]:
        raise ValueError(
            f"{where}: {url!r} names no serial; a dry run with two arrays needs each bridge "
            "URL to select its device, like 'ftdi://ftdi:232h:BS0001/1'"
        )
    return parts[2]


def monostatic_link(c: MonostaticCampaign) -> Any:
    """The physical quantities that decide what a monostatic location sees (sims.truth).

    Link budget of one location's chart: mean TX power at the antenna port (the VST's peak
    power minus the waveform's PAPR) spread over the N active subcarriers, thermal noise
    kT·Δf·F per subcarrier, and the coherent gain of N subcarriers x M symbols, so
    SNR = |a|² + G_tx + G_rx + P_mean - 10 log10 N - kTΔfF + 10 log10(N M). The horns'
    pattern (gain, 3 dB beamwidth) applies at each path's elevation; the scan sector (the full
    circle for a -180..170 deg scan) and the chart's ``max_range_m`` bound what is seen.
    """
    from sims.channel import thermal_noise_dbm
    from sims.truth import MonostaticLink, range_resolution_m

    w = c.waveform
    x = w.build().time_samples()
    papr_db = 10 * math.log10(float(np.max(np.abs(x) ** 2) / np.mean(np.abs(x) ** 2)))
    tx_mean_dbm = c.instruments.vst.tx_power_dbm - papr_db
    noise_dbm = thermal_noise_dbm(w.scs_khz * 1e3, c.simulation.noise_figure_db)
    link_db = tx_mean_dbm - noise_dbm + 10 * math.log10(w.n_symbols)
    scan = c.plan.scan
    sector = (scan.start_deg, scan.stop_deg)
    if scan.stop_deg - scan.start_deg + scan.step_deg >= 360.0 - 1e-9:
        # a full-circle scan (-180..170 step 10): every bearing is seen by some beam
        sector = (scan.start_deg, scan.start_deg + 360.0)
    horn = HornAntenna(c.horn_gain_dbi, c.horn_beamwidth_deg)  # the horn the world radiates with

    def gain_at_elevation_dbi(elevation_deg: np.ndarray) -> np.ndarray:
        el = np.asarray(elevation_deg, dtype=float)
        return horn.gain_dbi(np.zeros_like(el), el)  # pointed at the path in azimuth

    return MonostaticLink(
        sector_deg=sector,
        max_range_m=c.processing.max_range_m,
        beamwidth_deg=horn.elevation_beamwidth_3db_deg,
        horn_gain_dbi=gain_at_elevation_dbi,
        link_db=link_db,
        range_resolution_m=range_resolution_m(w.bandwidth_hz),
    )


#: Resource elements of one SSB: 240 subcarriers x 4 OFDM symbols (TS 38.211 sec. 7.4.3).
SSB_SUBCARRIERS, SSB_SYMBOLS = 240, 4


def bistatic_link(c: BistaticCampaign) -> Any:
    """What decides whether a BS-UE path is seen (sims.truth.BistaticLink): the SSB's mean
    power (``waveform.tx_power_dbm``) over its 240 subcarriers, noise kT·Δf·F per subcarrier,
    the coherent gain of the SSB's 240 x 4 resource elements, and both arrays' peak beam gain
    (some beam pair of the exhaustive sweep points at the path)."""
    from sims.channel import thermal_noise_dbm
    from sims.truth import BistaticLink

    w = c.waveform
    gains = 0.0
    for cfg in (c.instruments.bs_array, c.instruments.ue_array):
        book = codebook_for(cfg)
        peaks = book.main_lobe_peaks_deg()
        gains += max(float(book.gain_dbi(b, peaks[b])) for b in range(book.n_beams))
    noise_dbm = thermal_noise_dbm(w.scs_khz * 1e3, c.simulation.noise_figure_db)
    link_db = w.tx_power_dbm - noise_dbm + 10 * math.log10(SSB_SYMBOLS)
    return BistaticLink(gains_dbi=gains, link_db=link_db)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(type(value).__name__)
