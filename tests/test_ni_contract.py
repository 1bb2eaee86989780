"""Contract: everything the simulated nirfsa/nirfsg offer exists in the real packages.

The simulated sessions (``sims.ni_sim``) must be drop-in replacements for the subset of
nimi-python's ``nirfsa`` 1.0 / ``nirfsg`` 1.2 that ``instruments.ni_vst`` uses; otherwise a dry
run would exercise code that fails on the lab's VST. Checked against the installed real
packages by introspection (no NI runtime needed):

* every public module name of a simulated package exists in the real one;
* every enum member has the same name and value;
* every session property is a typed driver attribute of the real ``Session`` with the same
  Python type (float / int / bool / str / the same enum);
* every method (and ``__init__``, ``__enter__``, ``__exit__``) has the real signature:
  parameter names, order, kinds and defaults;
* the error classes and ``WaveformInfo`` have the real constructors;
* the channel-based members (``nirfsg._SessionBase``: what ``session.markers[0]`` returns)
  are channel-based in the real package too, and the repeated-capability containers
  (``markers``, ``waveforms``) exist with the real prefixes and build the real channel
  strings (``waveform::name/marker0``), compared with a real ``_SessionBase`` built without
  the runtime.

A negative test shows the checker catches wrong names, types and signatures.
"""

from __future__ import annotations

import datetime
import enum
import inspect
import types
from collections.abc import Iterator
from typing import Any

import pytest

from sims.ni_sim import nirfsa as sim_nirfsa
from sims.ni_sim import nirfsg as sim_nirfsg
from sims.ni_sim._session import SimAttribute, SimSessionBase

nirfsa = pytest.importorskip("nirfsa")
nirfsg = pytest.importorskip("nirfsg")

_REAL_ATTRIBUTE_TYPES = {
    "AttributeViReal64": float,
    "AttributeViInt32": int,
    "AttributeViInt64": int,
    "AttributeViBoolean": bool,
    "AttributeViString": str,
}
_CHECKED_DUNDERS = ("__init__", "__enter__", "__exit__")


def _normalised_default(value: Any) -> Any:
    if isinstance(value, datetime.timedelta):  # hightime.timedelta is a timedelta
        return ("timedelta", value.total_seconds())
    return value


def _parameters(fn: Any) -> list[tuple[str, Any, Any]]:
    return [
        (p.name, p.kind, _normalised_default(p.default))
        for p in inspect.signature(fn).parameters.values()
    ]


def _real_attribute_type(descriptor: Any) -> Any:
    kind = type(descriptor).__name__
    if kind == "AttributeEnum":
        return descriptor._attribute_type
    return _REAL_ATTRIBUTE_TYPES.get(kind)


def _same_type(sim_type: Any, real_type: Any) -> bool:
    if isinstance(sim_type, type) and issubclass(sim_type, enum.Enum):
        return isinstance(real_type, type) and real_type.__name__ == sim_type.__name__
    return sim_type is real_type


def _enum_mismatches(label: str, sim_enum: type, real_enum: Any) -> list[str]:
    if not (isinstance(real_enum, type) and issubclass(real_enum, enum.Enum)):
        return [f"{label}: real counterpart is not an Enum"]
    problems = []
    for member in sim_enum:
        real_member = real_enum.__members__.get(member.name)
        if real_member is None:
            problems.append(f"{label}.{member.name}: no such member in the real enum")
        elif real_member.value != member.value:
            problems.append(
                f"{label}.{member.name}: value {member.value!r}, real {real_member.value!r}"
            )
    return problems


def _public_members(cls: type) -> dict[str, Any]:
    members: dict[str, Any] = {}
    for klass in reversed(cls.__mro__[:-1]):
        if klass is SimSessionBase:
            continue  # the simulator's private plumbing
        for name, member in vars(klass).items():
            if not name.startswith("_") or name in _CHECKED_DUNDERS:
                members[name] = member
    return members


def class_mismatches(label: str, sim_cls: type, real_cls: type) -> list[str]:
    """What in ``sim_cls`` has no matching property or method in ``real_cls``."""
    problems = []
    for name, member in _public_members(sim_cls).items():
        where = f"{label}.{name}"
        real = inspect.getattr_static(real_cls, name, None)
        if real is None:
            problems.append(f"{where}: does not exist in the real class")
        elif isinstance(member, SimAttribute):
            real_type = _real_attribute_type(real)
            if real_type is None:
                problems.append(f"{where}: real member is {type(real).__name__}, not a property")
            elif not _same_type(member.value_type, real_type):
                problems.append(
                    f"{where}: type {member.value_type.__name__}, real {real_type.__name__}"
                )
        elif inspect.isfunction(member):
            if not callable(real):
                problems.append(f"{where}: real member is not a method")
            elif _parameters(member) != _parameters(getattr(real_cls, name)):
                problems.append(
                    f"{where}: signature {inspect.signature(member)}, "
                    f"real {inspect.signature(getattr(real_cls, name))}"
                )
        else:
            problems.append(f"{where}: unchecked kind of member {type(member).__name__}")
    return problems


def module_mismatches(sim_mod: Any, real_mod: Any) -> list[str]:
    """Every difference between a simulated package and the real one, as readable lines."""
    label = real_mod.__name__
    problems = []
    for name in sim_mod.__all__:
        sim_obj = getattr(sim_mod, name)
        if not hasattr(real_mod, name):
            problems.append(f"{label}.{name}: does not exist in the real package")
            continue
        real_obj = getattr(real_mod, name)
        if isinstance(sim_obj, type) and issubclass(sim_obj, enum.Enum):
            problems += _enum_mismatches(f"{label}.{name}", sim_obj, real_obj)
        elif name == "Session":
            problems += class_mismatches(f"{label}.Session", sim_obj, real_obj)
        elif name == "errors":
            for err_name, err_cls in vars(sim_obj).items():
                if not isinstance(err_cls, type):
                    continue
                real_err = getattr(real_obj, err_name, None)
                if real_err is None:
                    problems.append(f"{label}.errors.{err_name}: does not exist")
                elif _parameters(err_cls.__init__) != _parameters(real_err.__init__):
                    problems.append(f"{label}.errors.{err_name}: constructor differs")
        elif isinstance(sim_obj, type):
            if _parameters(sim_obj.__init__) != _parameters(real_obj.__init__):
                problems.append(f"{label}.{name}: constructor differs")
    return problems


@pytest.mark.parametrize(
    ("sim_mod", "real_mod"),
    [(sim_nirfsa, nirfsa), (sim_nirfsg, nirfsg)],
    ids=["nirfsa", "nirfsg"],
)
def test_simulated_package_matches_real(sim_mod: Any, real_mod: Any) -> None:
    assert module_mismatches(sim_mod, real_mod) == []


def test_channel_based_members_are_channel_based_in_the_real_package() -> None:
    # session.markers[0] is a real nirfsg._SessionBase: the simulated one may offer only what
    # the real one has
    real_base = nirfsg.session._SessionBase
    assert class_mismatches("nirfsg._SessionBase", sim_nirfsg._SessionBase, real_base) == []
    assert {"exported_marker_event_output_terminal", "set_waveform_marker_event_locations"} <= set(
        _public_members(sim_nirfsg._SessionBase)
    )


def _real_rfsg_base() -> Any:
    # a real channel container tree; building it calls no driver function
    return nirfsg.session._SessionBase(
        repeated_capability_list=[], all_channels_in_session=None, interpreter=None
    )


@pytest.fixture
def sim_vst() -> Iterator[str]:
    """A simulated VST between two nodes of a free-space world; yields its resource name."""
    from acquisition.scenario import Scenario
    from sims import ni_sim
    from sims.world import World

    world = World(Scenario(name="free"), carrier_hz=28e9)
    world.add_node("tx", (0.0, 0.0), 0.0)
    world.add_node("rx", (1.0, 0.0), 180.0)
    ni_sim.register_vst("ContractVST", world=world, tx_node="tx", rx_node="rx")
    try:
        yield "ContractVST"
    finally:
        ni_sim.unregister_vst("ContractVST")


@pytest.fixture
def sim_rfsg(sim_vst: str) -> Iterator[Any]:
    with sim_nirfsg.Session(sim_vst) as session:
        yield session


def test_repeated_capabilities_build_the_real_channel_strings(sim_rfsg: Any) -> None:
    real = _real_rfsg_base()
    for container, prefix in sim_nirfsg.Session._repeated_capabilities.items():
        assert getattr(real, container)._prefix == prefix, container
    for build in (
        lambda s: s.markers[0],
        lambda s: s.markers["marker2"],
        lambda s: s.markers["0-2"],
        lambda s: s.markers[1:3],
        lambda s: s.markers[(0, "3")],
        lambda s: s.waveforms["mmsense"],
        lambda s: s.waveforms["mmsense"].markers[0],
        lambda s: s.waveforms["a, b"].markers["0:1"],
    ):
        assert build(sim_rfsg)._repeated_capability == build(real)._repeated_capability
    assert sim_rfsg.waveforms["mmsense"].markers[0]._repeated_capability == (
        "waveform::mmsense/marker0"  # NI-RFSG's C channel string for a waveform's marker
    )
    # views are frozen like the real ones
    with pytest.raises(AttributeError, match="exported_marker_event_output_termnal"):
        sim_rfsg.markers[0].exported_marker_event_output_termnal = "PXI_Trig0"


def test_the_contract_covers_what_the_driver_uses() -> None:
    # the names instruments.ni_vst relies on are part of the checked simulated API
    rfsg = _public_members(sim_nirfsg.Session)
    rfsa = _public_members(sim_nirfsa.Session)
    for name in (
        "generation_mode", "power_level_type", "iq_rate", "configure_rf", "write_arb_waveform",
        "arb_waveform_repeat_count_is_finite", "select_arb_waveform", "output_enabled",
        "initiate", "abort", "commit", "check_if_waveform_exists", "clear_arb_waveform",
        "power_level", "frequency", "__init__", "exported_marker_event_output_terminal",
        "set_waveform_marker_event_locations",
    ):  # fmt: skip
        assert name in rfsg, name
    assert {"markers", "waveforms"} <= set(sim_nirfsg.Session._repeated_capabilities)
    for name in (
        "acquisition_type", "iq_carrier_frequency", "reference_level", "iq_rate",
        "number_of_samples", "number_of_samples_is_finite", "number_of_records",
        "number_of_records_is_finite", "fetch_iq_single_record_into", "initiate", "abort",
        "instrument_model", "serial_number", "__init__", "configure_digital_edge_start_trigger",
        "disable_start_trigger", "start_trigger_type", "digital_edge_start_trigger_source",
        "digital_edge_start_trigger_edge",
    ):  # fmt: skip
        assert name in rfsa, name
    assert "RISING" in sim_nirfsa.StartTriggerDigitalEdgeEdge.__members__
    assert {"NONE", "DIGITAL_EDGE"} <= set(sim_nirfsa.StartTriggerType.__members__)
    assert {"ARB_WAVEFORM"} <= set(sim_nirfsg.GenerationMode.__members__)
    assert {"PEAK", "AVERAGE"} <= set(sim_nirfsg.PowerLevelType.__members__)
    assert "IQ" in sim_nirfsa.AcquisitionType.__members__
    assert {"Error", "DriverError", "DriverNotInstalledError"} <= set(vars(sim_nirfsa.errors))


def test_the_checker_catches_wrong_names_types_and_signatures() -> None:
    class PowerLevelType(enum.Enum):
        AVERAGE = 7000
        PEAK = 7002  # wrong value
        MAXIMUM = 7003  # no such member

    class Session:
        iq_rate = SimAttribute(int, 1)  # real iq_rate is a float attribute
        power_levle = SimAttribute(float, 0.0)  # misspelt

        def configure_rf(self, frequency_hz, power_level):  # real: (self, frequency, ...)
            pass

        def write_arb_waveform(self, waveform_name, waveform_data_array, more_data_pending=True):
            pass  # real default is False

    fake = types.SimpleNamespace(
        __all__=["PowerLevelType", "Session", "NoSuchThing"],
        PowerLevelType=PowerLevelType,
        Session=Session,
        NoSuchThing=object(),
    )
    problems = "\n".join(module_mismatches(fake, nirfsg))
    for expected in (
        "nirfsg.PowerLevelType.PEAK: value 7002",
        "nirfsg.PowerLevelType.MAXIMUM: no such member",
        "nirfsg.Session.iq_rate: type int, real float",
        "nirfsg.Session.power_levle: does not exist",
        "nirfsg.Session.configure_rf: signature",
        "nirfsg.Session.write_arb_waveform: signature",
        "nirfsg.NoSuchThing: does not exist",
    ):
        assert expected in problems, problems
    assert len(problems.splitlines()) == 7


def test_the_sessions_reject_unknown_attributes_like_the_real_ones(sim_vst: str) -> None:
    # the real sessions are frozen after construction; so are the simulated ones
    assert "__setattr__" in vars(nirfsa.session._SessionBase)
    with sim_nirfsa.Session(sim_vst) as session:
        with pytest.raises(AttributeError, match="refernce_level"):
            session.refernce_level = -10.0
        with pytest.raises(TypeError, match="must be AcquisitionType not int"):
            session.acquisition_type = 100
