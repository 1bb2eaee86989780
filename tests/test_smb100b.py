"""R&S SMB100B driver against its simulator over the real protocol (raw SCPI socket, HiSLIP).

The second signal-generator family is one driver module (``instruments/smb100b.py``), one
registry entry and its simulator (``sims/smb100b_sim.py``): these tests hold the driver and
the simulator to the same contract (what the instrument ends up doing, read from the
simulator's state and command record), and run a whole monostatic dry run on SMB100B LOs.
Expected numbers come from the R&S documentation: option SMBB-B131 is a 31.8 GHz unit,
SMBB-B120 a 20 GHz unit, the low end is 8 kHz; the user limit is ``SOUR:POW:LIM:AMPL``.
"""

from __future__ import annotations

import json
import math

import builders
import pytest
import yaml

from acquisition import session
from acquisition.config import load_config
from acquisition.lab import Backends, open_signal_generator
from instruments.base import BadReply, CommandRejected, InstrumentDisconnected, SafetyLimitError
from instruments.catalog import driver, drivers_of_kind
from instruments.roles import SignalGenerator
from instruments.smb100b import RohdeSchwarzSMB100B
from sims.scpi_server import HislipServer, ScpiServer
from sims.siggen_sim import SimulatedMXG
from sims.smb100b_sim import SimulatedSMB100B, for_config

TIMEOUT_S = 0.3
MAX_POWER_DBM = 10.0


@pytest.fixture
def sim() -> SimulatedSMB100B:
    return SimulatedSMB100B(options=("SMBB-B131", "SMBB-K22"))


@pytest.fixture
def gen(sim):
    """The driver on the simulator behind a raw SCPI socket, closed (RF off) after the test."""
    with (
        ScpiServer(sim) as srv,
        RohdeSchwarzSMB100B(srv.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S) as g,
    ):
        yield g


def accepted(sim: SimulatedSMB100B, name: str) -> list[tuple[str, ...]]:
    return [c.args for c in sim.executed if c.command == name and c.accepted and not c.query]


def test_opening_programs_the_user_limit_before_rf_can_go_on(sim, gen):
    assert sim.state.user_max_dbm == MAX_POWER_DBM
    limit_at = sim.command_log.index("SOUR:POW:LIM:AMPL 10.00")
    assert sim.command_log[0] == "*IDN?"
    assert "OUTP:STAT OFF" in sim.command_log[:limit_at]
    assert not sim.state.rf_on and sim.error_queue == []
    assert isinstance(gen, SignalGenerator)
    assert gen.frequency_range_hz == (8e3, 31.8e9)


def test_settings_land_on_the_instrument(sim, gen):
    gen.frequency_hz = 24.5e9
    gen.power_dbm = 5.0
    gen.rf_enabled = True
    gen.use_external_reference(True)
    s = sim.state
    assert (s.frequency_hz, s.power_dbm, s.rf_on, s.ref_source) == (24.5e9, 5.0, True, "EXT")
    assert s.output_power_dbm == 5.0
    names = [c.command for c in sim.executed]
    i = names.index("[:SOURce]:FREQuency[:CW]")
    assert names[i + 1 : i + 3] == ["*OPC", ":SYSTem:ERRor[:NEXT]"]
    gen.use_external_reference(False)
    assert sim.state.ref_source == "INT"


def test_power_above_max_raises_before_anything_is_sent(sim, gen):
    before = sim.command_log
    for bad in (MAX_POWER_DBM + 0.01, 25.0):
        with pytest.raises(SafetyLimitError):
            gen.power_dbm = bad
    for bad in (32e9, 7999.0, math.nan, "24.5e9"):
        with pytest.raises(ValueError, match="frequency_hz"):
            gen.frequency_hz = bad
    assert sim.command_log == before


def test_a_limit_lost_on_the_front_panel_is_restored_before_rf_on(sim, gen):
    gen.power_dbm = 8.0
    sim.handle(":SOURce:POWer:LIMit 25")  # someone raised the limit by hand
    assert sim.state.user_max_dbm == 25.0
    gen.rf_enabled = True
    assert sim.state.user_max_dbm == MAX_POWER_DBM and sim.state.rf_on
    assert accepted(sim, "[:SOURce]:POWer:LIMit[:AMPLitude]")[-1] == ("10.00",)


def test_a_level_set_above_the_limit_by_hand_keeps_rf_off(sim, gen):
    sim.handle("SOUR:POW 20")  # accepted by the instrument: its limit caps the output only
    assert sim.state.power_dbm == 20.0 and sim.state.output_power_dbm == -math.inf
    with pytest.raises(SafetyLimitError, match="holds 20 dBm"):
        gen.rf_enabled = True
    assert not sim.state.rf_on


def test_the_error_queue_is_drained_after_every_setting(sim, gen):
    sim.inject("scpi_error", error=(-221, "Settings conflict"))
    with pytest.raises(CommandRejected, match="Settings conflict") as info:
        gen.power_dbm = 3.0
    assert info.value.command == "SOUR:POW:LEV:IMM:AMPL 3.00"
    assert sim.error_queue == []


def test_rf_left_on_is_switched_off_when_the_driver_opens(sim):
    sim.handle("OUTP ON")
    with (
        ScpiServer(sim) as srv,
        RohdeSchwarzSMB100B(srv.resource, max_power_dbm=0.0, timeout_s=TIMEOUT_S),
    ):
        assert not sim.state.rf_on
    assert not sim.state.rf_on


def test_close_and_a_failing_block_leave_rf_off(sim, gen):
    gen.rf_enabled = True
    with pytest.raises(RuntimeError, match="boom"), gen:
        raise RuntimeError("boom")
    assert not sim.state.rf_on and gen.closed
    with pytest.raises(InstrumentDisconnected):
        gen.power_dbm = 0.0


def test_another_instrument_at_the_address_is_refused_and_untouched():
    mxg = SimulatedMXG(options=("1E1", "520"))
    with ScpiServer(mxg) as srv:
        with pytest.raises(BadReply, match="SMB100B"):
            RohdeSchwarzSMB100B(srv.resource, max_power_dbm=0.0, timeout_s=TIMEOUT_S)
    assert mxg.command_log == ["*IDN?"]


def test_the_hislip_path_reaches_the_simulator(sim):
    with (
        HislipServer(sim) as srv,
        RohdeSchwarzSMB100B(srv.resource, max_power_dbm=0.0, timeout_s=1.0) as g,
    ):
        g.frequency_hz = 1e9
        assert sim.state.frequency_hz == 1e9


def test_the_registry_opens_the_smb100b_and_its_simulator():
    assert drivers_of_kind("signal_generator") == ["keysight_mxg", "rs_smb100b"]
    cfg = load_config(builders.ROOT / "configs" / "corridor_dry_run.yaml").instruments.lo_tx
    cfg = cfg.model_copy(update={"driver": "rs_smb100b"})
    assert driver("rs_smb100b", "signal_generator").load_simulator() is for_config
    sim = for_config(cfg)
    assert sim.options == ("SMBB-B131",)  # the smallest option above 24.5 GHz
    with ScpiServer(sim) as srv:
        backends = Backends(addresses={"lo_tx": srv.resource}, visa_library="@py")
        with open_signal_generator("lo_tx", cfg, backends) as lo:
            assert type(lo) is RohdeSchwarzSMB100B and lo.name == "lo_tx"
            assert sim.state.user_max_dbm == cfg.max_power_dbm


def test_a_monostatic_dry_run_on_smb100b_los(small_config, tmp_path):
    path = small_config(tmp_path, name="smb")
    data = yaml.safe_load(path.read_text())
    for role in ("lo_tx", "lo_rx"):
        data["instruments"][role]["driver"] = "rs_smb100b"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    run, outcome = session.start(path, tmp_path / "run", dry=True, live=False)
    assert outcome.interrupted is None and not outcome.skipped and outcome.completed
    reading = run.manifest.read()
    snap = next(iter(reading.of_type("instrument_snapshot")))["roles"]
    for role in ("lo_tx", "lo_rx"):
        assert snap[role]["driver"] == "instruments.smb100b.RohdeSchwarzSMB100B"
        assert snap[role]["identity"].startswith("Rohde&Schwarz,SMB100B,")
        assert (
            snap[role]["settings"]["power_limit_dbm"] == data["instruments"][role]["max_power_dbm"]
        )
    for cid in reading.completed_captures():
        meta = json.loads((run.captures / f"{cid}.sigmf-meta").read_text())
        assert meta["captures"][0]["mmsense:lo_tx_hz"] == pytest.approx(24.5e9)
