"""Keysight N5183B MXG driver against the simulated instrument (raw socket, HiSLIP, pyvisa-sim).

Assertions look at the simulator's state and command record (what the instrument did), not at
the driver's answers. Expected numbers come from the instrument's documentation: option 520 is
a 20 GHz unit, 532 a 31.8 GHz unit, 540 a 40 GHz unit, the low end is 9 kHz; SCPI error codes
are the standard ones (SCPI-1999 Vol. 2, chapter 21).
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

import sims
from instruments.base import (
    BadReply,
    CommandRejected,
    InstrumentDisconnected,
    InstrumentTimeout,
    SafetyLimitError,
)
from instruments.siggen import KeysightMXG, RfOffNotConfirmed, turn_off_all_open_generators
from instruments.visa_transport import VisaTransport, resource_kind
from sims.scpi_server import HislipServer, ScpiServer
from sims.siggen_sim import SimulatedMXG

TIMEOUT_S = 0.3
MAX_POWER_DBM = 10.0
YAML = Path(sims.__file__).parent / "pyvisa_sim" / "n5183b.yaml"


@pytest.fixture
def sim() -> SimulatedMXG:
    return SimulatedMXG(options=("1E1", "520", "UNT"))


@pytest.fixture
def server(sim):
    with ScpiServer(sim) as srv:
        yield srv


@pytest.fixture
def mxg(server):
    gen = KeysightMXG(server.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
    yield gen
    gen.close()


def settings(sim: SimulatedMXG, name: str) -> list:
    """Accepted settings (not queries) of one command, in the order the instrument ran them."""
    return [c for c in sim.executed if c.command == name and not c.query and c.accepted]


def index_of_first(sim: SimulatedMXG, name: str, arg_is_true: bool | None = None) -> int:
    for i, c in enumerate(sim.executed):
        if c.command == name and not c.query and c.accepted:
            if arg_is_true is None or (c.args[0].upper() in ("ON", "1")) == arg_is_true:
                return i
    raise AssertionError(f"{name} never executed")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------- settings


def test_settings_land_on_the_instrument(sim, mxg):
    mxg.frequency_hz = 19.5e9
    mxg.power_dbm = -3.21
    mxg.modulation_enabled = False
    mxg.reference_auto = False
    mxg.rf_enabled = True
    s = sim.state
    assert abs(s.frequency_hz - 19.5e9) < 1e-3
    assert abs(s.power_dbm - (-3.21)) < 1e-9
    assert s.rf_on and not s.mod_on and not s.ref_auto
    assert abs(s.output_power_dbm - (-3.21)) < 0.01
    # reads are queries to the instrument, not a cache
    sim.handle("FREQ 1.25 GHz")
    assert mxg.frequency_hz == 1.25e9
    assert mxg.identify().split(",")[1] == "N5183B"
    assert mxg.options() == {"1E1", "520", "UNT"}


def test_frequency_change_is_synchronised_with_opc(sim, mxg):
    mxg.frequency_hz = 2.45e9
    names = [c.command for c in sim.executed]
    i = names.index("[:SOURce]:FREQuency[:CW]")
    assert names[i + 1] == "*OPC" and sim.executed[i + 1].query
    assert names[i + 2] == ":SYSTem:ERRor[:NEXT]"


@pytest.mark.parametrize(("option", "ceiling_hz"), [("520", 20e9), ("532", 31.8e9), ("540", 40e9)])
def test_frequency_above_the_option_ceiling_is_refused(option, ceiling_hz):
    sim = SimulatedMXG(options=("1E1", option))
    with (
        ScpiServer(sim) as srv,
        KeysightMXG(srv.resource, max_power_dbm=0.0, timeout_s=TIMEOUT_S) as gen,
    ):
        assert gen.frequency_range_hz == (9e3, ceiling_hz)
        gen.frequency_hz = ceiling_hz
        assert sim.state.frequency_hz == ceiling_hz
        gen.frequency_hz = 9e3
        assert sim.state.frequency_hz == 9e3
        before = sim.command_log
        for bad in (ceiling_hz + 1.0, 8999.0, math.nan, "28e9"):
            with pytest.raises(ValueError, match="frequency_hz"):
                gen.frequency_hz = bad
        assert sim.command_log == before
        assert sim.state.frequency_hz == 9e3


def test_power_above_max_raises_before_anything_is_sent(sim, mxg):
    mxg.power_dbm = MAX_POWER_DBM
    assert sim.state.power_dbm == MAX_POWER_DBM
    before = sim.command_log
    for bad in (MAX_POWER_DBM + 0.01, 10.006, 25.0):
        with pytest.raises(SafetyLimitError) as info:
            mxg.power_dbm = bad
        assert info.value.instrument == mxg.name
    assert sim.command_log == before
    assert sim.state.power_dbm == MAX_POWER_DBM


def test_power_outside_the_hardware_range_is_refused():
    sim = SimulatedMXG(options=("520",))  # no step attenuator: settable down to -20 dBm
    with (
        ScpiServer(sim) as srv,
        KeysightMXG(srv.resource, max_power_dbm=5.0, timeout_s=TIMEOUT_S) as gen,
    ):
        gen.power_dbm = -20.0
        assert sim.state.power_dbm == -20.0
        before = sim.command_log
        with pytest.raises(ValueError, match="settable range"):
            gen.power_dbm = -20.5
        assert sim.command_log == before


def test_user_power_limit_is_programmed_before_rf_can_go_on(sim, mxg):
    mxg.rf_enabled = True
    s = sim.state
    assert s.user_max_enabled and s.user_max_dbm == MAX_POWER_DBM
    rf_on = index_of_first(sim, ":OUTPut[:STATe]", arg_is_true=True)
    assert index_of_first(sim, "[:SOURce]:POWer:USER:MAX") < rf_on
    assert index_of_first(sim, "[:SOURce]:POWer:USER:ENABle", arg_is_true=True) < rf_on
    # and read back before RF went on
    queried = [i for i, c in enumerate(sim.executed) if c.query]
    names = [sim.executed[i].command for i in queried if i < rf_on]
    assert "[:SOURce]:POWer:USER:MAX" in names and "[:SOURce]:POWer:USER:ENABle" in names


def test_user_power_limit_is_rounded_down_to_the_wire_resolution(server, sim):
    with KeysightMXG(server.resource, max_power_dbm=7.259, timeout_s=TIMEOUT_S) as gen:
        assert abs(sim.state.user_max_dbm - 7.25) < 1e-9  # never above the configured 7.259
        with pytest.raises(SafetyLimitError):
            gen.power_dbm = 7.259  # 7.26 on the wire would exceed the programmed 7.25


def test_lost_user_limit_is_restored_before_rf_goes_on(sim, mxg):
    sim.handle("SOUR:POW:USER:ENAB OFF")  # e.g. changed at the front panel
    mark = len(sim.executed)
    mxg.rf_enabled = True
    rf_on = index_of_first(sim, ":OUTPut[:STATe]", arg_is_true=True)
    enables = [
        i
        for i, c in enumerate(sim.executed)
        if i >= mark and c.command == "[:SOURce]:POWer:USER:ENABle" and not c.query
    ]
    assert enables and enables[0] < rf_on
    assert sim.state.user_max_enabled and sim.state.rf_on


def test_instrument_clips_a_raw_write_above_the_user_limit(sim, mxg):
    mxg.write("SOUR:POW:LEV:IMM:AMPL 20")  # bypasses the driver's validator on purpose
    errors = mxg.errors()  # a query: the write has been executed once it returns
    assert sim.state.power_dbm == MAX_POWER_DBM
    assert [code for code, _ in errors] == [-221]
    assert errors[0][1].startswith("Settings conflict")


# --------------------------------------------------------------------------- errors


def test_rejected_setting_raises_command_rejected_with_the_instruments_text(sim, mxg):
    mxg.power_dbm = -5.0
    sim.inject("scpi_error", error=(-221, "Settings conflict"))
    with pytest.raises(CommandRejected) as info:
        mxg.power_dbm = 1.0
    assert info.value.errors == [(-221, "Settings conflict")]
    assert '-221,"Settings conflict"' in info.value.reply
    assert info.value.command == "SOUR:POW:LEV:IMM:AMPL 1.00"
    assert sim.state.power_dbm == -5.0
    assert sim.error_queue == []  # drained


def test_every_drained_error_is_reported(sim, mxg):
    mxg.write("FOO:BAR;*XYZ")  # two undefined headers
    with pytest.raises(CommandRejected) as info:
        mxg.modulation_enabled = False
    assert [code for code, _ in info.value.errors] == [-113, -113]
    assert mxg.errors() == []


def test_simulator_speaks_scpi_forms_and_standard_errors():
    sim = SimulatedMXG(options=("1E1", "532"))
    for command, hz in [
        ("FREQ 28 GHz", 28e9),
        (":FREQuency:CW 2.45E10", 2.45e10),
        ("sour:freq:cw 100 MHZ", 100e6),
        ("SOURce:FREQuency:FIXed 1500 kHz", 1.5e6),
        ("FREQ MAX", 31.8e9),
    ]:
        sim.handle(command)
        assert sim.state.frequency_hz == hz, command
    assert float(sim.handle("FREQ?").text) == 31.8e9
    sim.handle("SOUR:FREQ 1 GHZ;POW -5 DBM")  # POW resolves under SOUR (SCPI-1999 6.2.4)
    assert (sim.state.frequency_hz, sim.state.power_dbm) == (1e9, -5.0)
    assert sim.handle("POW?;:OUTP?").text == "-5.0000000000E+00;0"
    for command in ["FREQ 1 THZ", "FREQ abc", "FREQ 50 GHZ", "OUTP MAYBE", "FOO:BAR", "FREQ"]:
        assert sim.handle(command).text is None
    codes = [int(sim.handle("SYST:ERR?").text.split(",")[0]) for _ in range(7)]
    assert codes == [-131, -104, -222, -224, -113, -109, 0]
    assert sim.handle("SYST:ERR?").text == '+0,"No error"'
    assert sim.state.frequency_hz == 1e9  # refused settings left it alone


# --------------------------------------------------------------------------- faults


@pytest.mark.parametrize(
    ("fault", "error"),
    [
        ("no_reply", InstrumentTimeout),
        ("garbage", BadReply),
        ("disconnect", InstrumentDisconnected),
    ],
)
def test_injected_fault_raises_its_typed_error_in_time_and_rf_still_goes_off(
    sim, mxg, fault, error
):
    mxg.rf_enabled = True
    sim.inject(fault)
    t0 = time.monotonic()
    with pytest.raises(error) as info:
        mxg.frequency_hz = 1e9
    assert time.monotonic() - t0 < TIMEOUT_S + 0.5
    assert info.value.instrument == mxg.name
    assert sim.pending_faults() == {}
    mxg.close()  # over a fresh connection after "disconnect"
    assert not sim.state.rf_on
    assert not mxg.rf_state_unknown


def test_injected_scpi_error_is_a_command_rejected(sim, mxg):
    sim.inject("scpi_error")
    with pytest.raises(CommandRejected, match="Execution error"):
        mxg.rf_enabled = True
    assert not sim.state.rf_on


# --------------------------------------------------------------------------- RF-off paths


def _rf_off_then_read_back(sim: SimulatedMXG) -> bool:
    tail = [(c.command, c.query, c.args) for c in sim.executed[-2:]]
    return tail == [(":OUTPut[:STATe]", False, ("OFF",)), (":OUTPut[:STATe]", True, ())]


def test_rf_off_after_close(sim, mxg):
    mxg.rf_enabled = True
    assert sim.state.rf_on
    mxg.close()
    assert not sim.state.rf_on and mxg.closed
    assert _rf_off_then_read_back(sim)
    mxg.close()  # twice is fine


def test_rf_off_after_an_exception_in_the_with_block(sim, mxg):
    with pytest.raises(RuntimeError, match="boom"), mxg:
        mxg.rf_enabled = True
        raise RuntimeError("boom")
    assert not sim.state.rf_on and mxg.closed
    assert _rf_off_then_read_back(sim)


def test_rf_off_after_keyboard_interrupt_in_the_with_block(sim, mxg):
    with pytest.raises(KeyboardInterrupt), mxg:
        mxg.rf_enabled = True
        raise KeyboardInterrupt
    assert not sim.state.rf_on and mxg.closed


def test_rf_off_from_the_atexit_hook(sim, mxg):
    mxg.rf_enabled = True
    assert turn_off_all_open_generators() == []
    assert not sim.state.rf_on and mxg.closed
    assert _rf_off_then_read_back(sim)


def test_rf_off_at_real_interpreter_exit_for_a_generator_never_closed():
    # The probe's own atexit handler is registered first, so it runs last (LIFO) and sees
    # the state the driver's hook left behind -- after pyvisa's own exit handlers too.
    script = textwrap.dedent(
        """
        import atexit
        from sims.siggen_sim import SimulatedMXG
        from sims.scpi_server import ScpiServer
        from instruments.siggen import KeysightMXG
        sim = SimulatedMXG()
        atexit.register(lambda: print("RF at exit:", sim.state.rf_on, sim.command_log[-2:]))
        srv = ScpiServer(sim).start()
        gen = KeysightMXG(srv.resource, max_power_dbm=5.0, timeout_s=0.3)
        gen.rf_enabled = True
        print("RF before exit:", sim.state.rf_on)
        """
    )
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    assert "RF before exit: True" in done.stdout
    assert "RF at exit: False ['OUTP:STAT OFF', 'OUTP:STAT?']" in done.stdout
    assert "fresh connection" not in done.stderr  # the original link was still usable


def test_unconfirmed_rf_off_raises_after_release_and_atexit_retries(sim):
    port = free_port()
    srv = ScpiServer(sim, port=port).start()
    gen = KeysightMXG(srv.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
    gen.rf_enabled = True
    srv.stop()  # the instrument becomes unreachable with RF on
    with pytest.raises(RfOffNotConfirmed, match="may still be ON"):
        gen.close()
    assert gen.closed and gen.rf_state_unknown
    assert sim.state.rf_on  # it really is still on
    with ScpiServer(sim, port=port):  # reachable again: the exit hook finishes the job
        assert turn_off_all_open_generators() == []
    assert not sim.state.rf_on and not gen.rf_state_unknown


def test_keyboard_interrupt_survives_an_unconfirmed_rf_off(sim):
    port = free_port()
    srv = ScpiServer(sim, port=port).start()
    gen = KeysightMXG(srv.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
    with pytest.raises(KeyboardInterrupt) as info, gen:
        gen.rf_enabled = True
        srv.stop()
        raise KeyboardInterrupt
    assert any("may still be ON" in note for note in info.value.__notes__)
    with ScpiServer(sim, port=port):
        assert turn_off_all_open_generators() == []
    assert not sim.state.rf_on


# --------------------------------------------------------------------------- reference


def test_reference_lock_follows_the_simulated_external_reference(sim, mxg):
    assert mxg.reference_auto is True
    assert mxg.reference_source == "INT" and not mxg.external_reference_locked()
    sim.set_external_reference(True)  # 10 MHz at REF IN
    assert mxg.reference_source == "EXT" and mxg.reference_locked
    assert mxg.external_reference_locked()
    sim.set_external_reference(True, 10e6 + 100.0)  # present but off frequency
    assert mxg.reference_source == "EXT" and not mxg.reference_locked
    assert mxg.query("STAT:QUES:FREQ:COND?") == "+2"  # bit 1: 10 MHz Ref Unlocked
    sim.set_external_reference(False)
    assert mxg.reference_source == "INT" and mxg.reference_locked
    sim.set_external_reference(True)
    mxg.reference_auto = False
    assert mxg.reference_source == "INT"


def test_state_changes_are_published(sim, mxg):
    seen = []
    sim.on_change.append(lambda old, new: seen.append((old.frequency_hz, new.frequency_hz)))
    mxg.frequency_hz = 3e9
    assert seen[-1][1] == 3e9


# --------------------------------------------------------------------------- transports


def test_hislip_path_reaches_the_simulator(sim):
    with HislipServer(sim) as srv:
        assert resource_kind(srv.resource) == "hislip"
        with KeysightMXG(srv.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S) as gen:
            gen.frequency_hz = 12.5e9
            gen.rf_enabled = True
            assert sim.state.frequency_hz == 12.5e9 and sim.state.rf_on
            sim.inject("no_reply")
            with pytest.raises(InstrumentTimeout):
                gen.identify()
        assert not sim.state.rf_on


def test_resource_strings_are_classified_and_routed():
    assert resource_kind("TCPIP::192.168.1.20::5025::SOCKET") == "socket"
    assert resource_kind("TCPIP0::192.168.1.20::hislip0::INSTR") == "hislip"
    assert resource_kind("TCPIP::192.168.1.20::inst0::INSTR") == "vxi11"
    assert resource_kind("TCPIP::192.168.1.20::INSTR") == "vxi11"
    with pytest.raises(ValueError, match="not a VISA resource"):
        resource_kind("192.168.1.20:5025")
    # VXI-11 goes through pyvisa-py's VXI-11 client (port given, no portmapper needed)
    resource = f"TCPIP::127.0.0.1,{free_port()}::inst0::INSTR"
    with pytest.raises(InstrumentDisconnected) as info:
        VisaTransport(resource, timeout_s=TIMEOUT_S)
    assert resource in str(info.value) and "'@py'" in str(info.value)
    with pytest.raises(InstrumentDisconnected, match="Connection refused"):
        VisaTransport(f"TCPIP::127.0.0.1::{free_port()}::SOCKET", timeout_s=TIMEOUT_S)


def test_pyvisa_sim_yaml_runs_the_driver():
    library = f"{YAML}@sim"
    with KeysightMXG(
        "TCPIP0::127.0.0.1::inst0::INSTR", visa_library=library, max_power_dbm=10.0
    ) as gen:
        assert gen.identify().split(",")[:2] == ["Keysight Technologies", "N5183B"]
        assert gen.frequency_range_hz == (9e3, 20e9)
        gen.frequency_hz = 24.5e9 - 5e9
        gen.power_dbm = -7.25
        assert gen.frequency_hz == 19.5e9
        assert gen.power_dbm == -7.25
        assert float(gen.query("SOUR:POW:USER:MAX?")) == 10.0
        gen.rf_enabled = True
        assert gen.rf_enabled
    with KeysightMXG(
        "TCPIP0::127.0.0.1::inst0::INSTR", visa_library=library, max_power_dbm=10.0
    ) as again:
        assert again.rf_enabled is False  # the previous close left it off


# --------------------------------------------------------------------------- bad input


def test_bad_arguments_get_clear_errors(server, sim, mxg):
    with pytest.raises(ValueError, match="max_power_dbm"):
        KeysightMXG(server.resource, max_power_dbm="10")
    with pytest.raises(TypeError, match="Transport"):
        KeysightMXG(server.resource, max_power_dbm=1.0, transport=object())
    with pytest.raises(ValueError, match="settable range"):
        KeysightMXG(server.resource, max_power_dbm=31.0, timeout_s=TIMEOUT_S)
    with pytest.raises(ValueError, match="True or False"):
        mxg.rf_enabled = "on"
    with pytest.raises(AttributeError, match="read-only"):
        mxg.reference_source = "EXT"
    with pytest.raises(ValueError, match="unknown fault"):
        sim.inject("smoke")
    with pytest.raises(ValueError, match="loopback"):
        ScpiServer(sim, host="0.0.0.0")
    with pytest.raises(ValueError, match="timeout_s"):
        VisaTransport(server.resource, timeout_s=0)
    with pytest.raises(ValueError, match="frequency option"):
        SimulatedMXG(options=("1E1",))


def test_a_different_instrument_is_refused():
    sim = SimulatedMXG(idn="Rohde&Schwarz,SMW200A,101234,4.70")
    with ScpiServer(sim) as srv:
        with pytest.raises(BadReply, match="N5183B"):
            KeysightMXG(srv.resource, max_power_dbm=0.0, timeout_s=TIMEOUT_S)
    assert not sim.state.rf_on


# --------------------------------------------------------------------------- RF off: issue 13


def test_sigterm_in_a_script_turns_rf_off(sim, server):
    """A script that uses the driver and is stopped with SIGTERM (default action: die without
    atexit) still leaves RF off, and still dies of SIGTERM."""
    script = textwrap.dedent(
        f"""
        import sys, time
        from instruments.siggen import KeysightMXG
        gen = KeysightMXG({server.resource!r}, max_power_dbm=5.0, timeout_s=0.3)
        gen.rf_enabled = True
        print("on", flush=True)
        time.sleep(60)
        """
    )
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen(
        [sys.executable, "-c", script], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        assert proc.stdout.readline().strip() == b"on", proc.stderr.read()
        assert sim.state.rf_on
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGTERM
    assert not sim.state.rf_on
    assert sim.command_log[-2:] == ["OUTP:STAT OFF", "OUTP:STAT?"]


def test_opening_a_generator_left_on_switches_it_off(sim, server, caplog):
    sim.handle("OUTP:STAT ON")  # as a killed program (or a front-panel user) left it
    assert sim.state.rf_on
    with caplog.at_level("WARNING", logger="mmsense.instruments.siggen"):
        gen = KeysightMXG(server.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
    try:
        assert not sim.state.rf_on
        assert "RF was ON when the driver opened it" in caplog.text
        # switched off before any setting was made
        off = index_of_first(sim, ":OUTPut[:STATe]", arg_is_true=False)
        assert off < index_of_first(sim, "[:SOURce]:POWer:USER:MAX")
    finally:
        gen.close()


class _WebServer:
    """Something at the LO's address that is not an MXG: answers every line with HTML."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.received: list[bytes] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        conn, _ = self.sock.accept()
        with conn:
            buffer = b""
            while chunk := conn.recv(4096):
                buffer += chunk
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    self.received.append(line)
                    conn.sendall(b"<!DOCTYPE HTML><html><body>Router login</body></html>\n")

    def close(self) -> None:
        self.sock.close()


def test_something_that_is_not_an_mxg_is_identified_first_and_left_alone(caplog):
    web = _WebServer()
    try:
        with caplog.at_level("WARNING", logger="mmsense.instruments.siggen"):
            with pytest.raises(BadReply, match="not a Keysight MXG") as info:
                KeysightMXG(
                    f"TCPIP::127.0.0.1::{web.port}::SOCKET",
                    max_power_dbm=MAX_POWER_DBM,
                    timeout_s=TIMEOUT_S,
                )
        assert "DOCTYPE" in str(info.value)
        assert web.received == [b"*IDN?"]  # nothing else was sent: no *CLS, no SYST:ERR?
        assert "may still be ON" not in caplog.text and "may still be ON" not in str(info.value)
        assert turn_off_all_open_generators() == []
    finally:
        web.close()


def test_a_generator_re_opened_after_a_lost_link_covers_the_lost_driver(sim, caplog):
    """The lost driver could not confirm RF off; the re-opened one did: the exit hook has
    nothing left to warn about (it used to say 'RF may still be ON' for every lost driver)."""
    port = free_port()
    srv = ScpiServer(sim, port=port).start()
    lost = KeysightMXG(srv.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
    lost.rf_enabled = True
    srv.stop()
    with pytest.raises(RfOffNotConfirmed):
        lost.close()
    with ScpiServer(sim, port=port) as again:
        fresh = KeysightMXG(again.resource, max_power_dbm=MAX_POWER_DBM, timeout_s=TIMEOUT_S)
        fresh.rf_enabled = True
        fresh.close()
    assert not sim.state.rf_on and not lost.rf_state_unknown
    with caplog.at_level("ERROR", logger="mmsense.instruments.siggen"):
        assert turn_off_all_open_generators() == []  # the servers are gone: nothing to retry
    assert "RF may still be ON at exit" not in caplog.text
