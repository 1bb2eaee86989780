"""Simulated ``nirfsg``: the subset of NI-RFSG (nimi-python 1.2) the VST driver uses.

Same names, signatures, property names and enum members as the real package (checked by
``tests/test_ni_contract.py``), so ``instruments.ni_vst.NiVst(..., nirfsg_module=this)`` runs
its real code. The session drives the resource's :class:`~sims.ni_sim.device.SimulatedVst`.

NI-RFSG state model, as simulated: the session starts in the Configuration state;
``initiate()`` commits and enters the Generation state (and returns a context manager that
aborts on exit, like the real one); ``abort()`` returns to Configuration. In the Generation
state ``frequency``, ``power_level`` and ``output_enabled`` may change (PXIe-5840), but
writing waveforms, the generation mode, the I/Q rate or the repeat mode is an error.
Arbitrary-waveform generation repeats the selected waveform until aborted (the simulator
models ``arb_waveform_repeat_count_is_finite = False`` only).

Marker events (NI-RFSG "Marker Events"; PXIe-5840: markers 0-3). A waveform's marker
locations are set per waveform and marker,
``session.waveforms[name].markers[0].set_waveform_marker_event_locations([0.0])`` (channel
``"waveform::name/marker0"``), and each marker's event is routed to a terminal with
``session.markers[0].exported_marker_event_output_terminal = "PXI_Trig0"`` (both in the
Configuration state, as on the real device). While the generation runs, every loop of the
waveform puts a rising edge on that terminal at each marker location
(:class:`~sims.ni_sim.device.MarkerEvents`), which a simulated RFSA start trigger can wait
for. The nimi-python layout is kept: channel-based properties and methods live on
:class:`_SessionBase`, which ``session.markers[...]`` and ``session.waveforms[...]`` return.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from enum import Enum
from typing import Any, ClassVar

import numpy as np

from sims.ni_sim import _errors
from sims.ni_sim._session import (
    Running,
    SimAttribute,
    SimSessionBase,
    VstSession,
    in_range,
    iq_rate_check,
)
from sims.ni_sim.device import (
    FREQUENCY_RANGE_HZ,
    GENERATOR_POWER_RANGE_DBM,
    MAX_IQ_RATE_HZ,
    TxLoop,
    dbm_to_sqrt_mw,
)

__all__ = ["DriverWarning", "Error", "GenerationMode", "PowerLevelType", "Session", "errors"]

errors = _errors.build_errors_module("NI-RFSG", __name__ + ".errors")
Error = errors.Error
DriverWarning = errors.DriverWarning

#: Tolerance on "peak magnitude <= 1" for PEAK power-level waveforms (float32 rounding).
_PEAK_TOLERANCE = 1e-6
#: The PXIe-5840 has four marker events, Marker0 to Marker3.
N_MARKERS = 4
_MARKER_CHANNEL = r"marker[0-3]"
_WAVEFORM_MARKER_CHANNEL = re.compile(r"waveform::([A-Za-z0-9]+)/marker([0-3])", re.IGNORECASE)


class GenerationMode(Enum):
    CW = 1000
    ARB_WAVEFORM = 1001
    SCRIPT = 1002


class PowerLevelType(Enum):
    AVERAGE = 7000
    PEAK = 7001


def _configuration_state_only(session: Session, value: Any) -> None:
    if session._generating:
        raise session._driver_error(
            _errors.INVALID_STATE,
            "This property can be set only in the Configuration state; call abort() first.",
        )


def _iq_rate_check(session: Session, value: float) -> None:
    _configuration_state_only(session, value)
    iq_rate_check(session, value, MAX_IQ_RATE_HZ)


_Generation = Running  # nimi-python's name for what initiate() returns


class _SessionBase(SimSessionBase):
    """The channel-based part of a session, and what ``session.markers[...]`` /
    ``session.waveforms[...]`` return: a view of the session on those channels."""

    _errors_module = errors
    _repeated_capabilities: ClassVar[Mapping[str, str]] = {
        "markers": "marker",
        "waveforms": "waveform::",
    }

    exported_marker_event_output_terminal = SimAttribute(
        str, "", check=_configuration_state_only, channels=_MARKER_CHANNEL
    )

    def _waveform_markers(self) -> list[tuple[str, int]]:
        """(waveform key, marker number) of each ``waveform::name/markerN`` channel."""
        if not self._channels:
            raise self._driver_error(
                _errors.INVALID_VALUE,
                "Marker locations belong to a waveform and a marker: call this on "
                "session.waveforms[name].markers[n] (channel 'waveform::name/markerN').",
            )
        pairs = []
        for channel in self._channels:
            match = _WAVEFORM_MARKER_CHANNEL.fullmatch(channel)
            if match is None:
                raise self._driver_error(
                    _errors.INVALID_VALUE,
                    f"Invalid channel name {channel!r}: expected 'waveform::name/markerN' "
                    f"with N in 0..{N_MARKERS - 1}.",
                )
            pairs.append((match.group(1).lower(), int(match.group(2))))
        return pairs

    def set_waveform_marker_event_locations(self, locations):
        root = self._root
        root._require_open()
        pairs = self._waveform_markers()
        if isinstance(locations, str | bytes) or not hasattr(locations, "__iter__"):
            raise TypeError(
                f"locations must be a list of sample positions, not {type(locations).__name__}"
            )
        values = []
        for location in locations:
            if isinstance(location, bool) or not isinstance(location, numbers.Real):
                raise TypeError(f"a marker location must be a number, not {location!r}")
            value = float(location)
            if not (math.isfinite(value) and value >= 0 and value == int(value)):
                raise root._driver_error(
                    _errors.INVALID_VALUE,
                    f"Invalid marker location {location!r}: a whole sample index >= 0.",
                )
            values.append(value)
        if root._generating:
            raise root._driver_error(
                _errors.INVALID_STATE,
                "Marker locations can be set only in the Configuration state.",
            )
        for waveform, _ in pairs:
            if waveform not in root._waveforms:
                raise root._driver_error(
                    _errors.INVALID_VALUE,
                    f"No waveform {waveform!r} to place markers in; write it first.",
                )
        for key in pairs:
            root._marker_locations[key] = tuple(values)

    def get_waveform_marker_event_locations(self):
        root = self._root
        root._require_open()
        pairs = self._waveform_markers()
        if len(pairs) != 1:
            raise root._driver_error(
                _errors.INVALID_VALUE, "Reading marker locations needs exactly one channel."
            )
        return list(root._marker_locations.get(pairs[0], ()))


_SessionBase._view_class = _SessionBase


class Session(VstSession, _SessionBase):
    """An NI-RFSG session on a simulated VST (see the module docstring)."""

    _kind = "rfsg"

    generation_mode = SimAttribute(
        GenerationMode, GenerationMode.CW, check=_configuration_state_only
    )
    power_level_type = SimAttribute(
        PowerLevelType, PowerLevelType.AVERAGE, check=_configuration_state_only
    )
    power_level = SimAttribute(float, -174.0, check=in_range(*GENERATOR_POWER_RANGE_DBM, "dBm"))
    frequency = SimAttribute(float, 1e9, check=in_range(*FREQUENCY_RANGE_HZ, "Hz"))
    iq_rate = SimAttribute(float, 1e6, check=_iq_rate_check)
    output_enabled = SimAttribute(bool, True)  # the real default is True: RF on at initiate
    arb_waveform_repeat_count_is_finite = SimAttribute(bool, False, check=_configuration_state_only)
    arb_selected_waveform = SimAttribute(str, "", check=_configuration_state_only)

    def _init_state(self) -> None:
        self._waveforms: dict[str, np.ndarray] = {}
        self._pending: set[str] = set()  # waveforms written with more_data_pending=True
        self._marker_locations: dict[tuple[str, int], tuple[float, ...]] = {}
        self._generating = False
        self._generation_t0_s = 0.0

    def _end(self) -> None:
        if self._generating:  # closing a session stops its generation
            self._stop()

    # ------------------------------------------------------------------ plumbing

    def _attribute_changed(self, name: str, old: Any, new: Any) -> None:
        if self._generating and name in ("frequency", "power_level", "output_enabled"):
            self._update_output()

    def _waveform_key(self, waveform_name: Any) -> str:
        if not isinstance(waveform_name, str):
            raise TypeError(f"waveform_name must be str, not {type(waveform_name).__name__}")
        if not waveform_name or not waveform_name.isalnum():
            raise self._driver_error(
                _errors.INVALID_VALUE,
                f"Invalid waveform name {waveform_name!r}: names are alphanumeric.",
            )
        return waveform_name.lower()  # NI-RFSG waveform names are case-insensitive

    def _selected_name(self) -> str:
        name = self._get("arb_selected_waveform").lower()
        if not name and len(self._waveforms) == 1:
            name = next(iter(self._waveforms))
        return name

    def _selected_waveform(self) -> np.ndarray:
        name = self._selected_name()
        if name not in self._waveforms:
            raise self._driver_error(
                _errors.INVALID_STATE,
                f"No waveform {self._get('arb_selected_waveform')!r} to generate; written: "
                f"{sorted(self._waveforms)}.",
            )
        if name in self._pending:
            raise self._driver_error(
                _errors.INVALID_STATE,
                f"Waveform {name!r} is incomplete (written with more_data_pending=True).",
            )
        return self._waveforms[name]

    def _output_loop(self) -> TxLoop | None:
        """The RF OUT signal the present settings produce (None when output is disabled)."""
        if not self._get("output_enabled"):
            return None
        power_dbm = self._get("power_level")
        if self._get("generation_mode") is GenerationMode.CW:
            data = np.ones(1, dtype=np.complex128)
        else:
            data = self._selected_waveform().astype(np.complex128)
        if self._get("power_level_type") is PowerLevelType.PEAK:
            scale = dbm_to_sqrt_mw(power_dbm)  # |x| = 1 is power_level of envelope power
        else:
            mean_power = float(np.mean(np.abs(data) ** 2))
            scale = dbm_to_sqrt_mw(power_dbm) / math.sqrt(mean_power)
        return TxLoop(
            data * scale, self._get("iq_rate"), self._get("frequency"), self._generation_t0_s
        )

    def _update_output(self) -> None:
        self._device.set_tx_loop(self._output_loop(), self._device.world.now_s())

    def _initiate(self) -> None:
        self._require_open()
        if self._generating:
            raise self._driver_error(_errors.INVALID_STATE, "Generation is already in progress.")
        mode = self._get("generation_mode")
        if mode is GenerationMode.SCRIPT:
            raise self._driver_error(
                _errors.INVALID_STATE, "simulator: script generation is not modelled."
            )
        if mode is GenerationMode.ARB_WAVEFORM:
            if self._get("arb_waveform_repeat_count_is_finite"):
                raise self._driver_error(
                    _errors.INVALID_STATE,
                    "simulator: only continuous repetition "
                    "(arb_waveform_repeat_count_is_finite = False) is modelled.",
                )
            data = self._selected_waveform()
            if self._get("power_level_type") is PowerLevelType.PEAK:
                peak = float(np.max(np.abs(data)))
                if peak > 1.0 + _PEAK_TOLERANCE:
                    raise self._driver_error(
                        _errors.INVALID_VALUE,
                        f"With PowerLevelType.PEAK the waveform magnitude must not exceed 1; "
                        f"the selected waveform peaks at {peak:.6g}.",
                    )
            if not np.any(data):
                raise self._driver_error(_errors.INVALID_VALUE, "The waveform is all zeros.")
            markers = self._exported_markers(self._selected_name(), data.size)
        else:
            markers = {}
        self._generation_t0_s = self._device.world.now_s()
        self._generating = True
        if markers:
            self._device.start_marker_events(
                markers, self._generation_t0_s, data.size, self._get("iq_rate")
            )
        self._update_output()

    def _exported_markers(self, waveform: str, n_samples: int) -> dict[str, list[int]]:
        """Terminal -> marker sample offsets of ``waveform`` for every exported marker."""
        markers: dict[str, list[int]] = {}
        for marker in range(N_MARKERS):
            terminal = self._get("exported_marker_event_output_terminal", f"marker{marker}")
            locations = self._marker_locations.get((waveform, marker), ())
            beyond = [loc for loc in locations if loc >= n_samples]
            if beyond:
                raise self._driver_error(
                    _errors.INVALID_VALUE,
                    f"Marker{marker} location {beyond[0]:g} is beyond the end of waveform "
                    f"{waveform!r} ({n_samples} samples).",
                )
            if terminal.strip() and locations:
                markers.setdefault(terminal, []).extend(int(loc) for loc in locations)
        return markers

    def _stop(self) -> None:
        """Leave the Generation state: RF OUT and marker events stop now."""
        self._generating = False
        now_s = self._device.world.now_s()
        self._device.stop_marker_events(now_s)
        self._device.set_tx_loop(None, now_s)

    # ------------------------------------------------------------------ API
    def configure_rf(self, frequency, power_level):
        self.frequency = frequency
        self.power_level = power_level

    def write_arb_waveform(self, waveform_name, waveform_data_array, more_data_pending=False):
        self._require_open()
        key = self._waveform_key(waveform_name)
        if not isinstance(waveform_data_array, np.ndarray):
            raise TypeError(
                f"Unsupported datatype. Expected numpy array of {np.complex128}, "
                f"{np.complex64} or {np.int16}"
            )
        if waveform_data_array.dtype in (np.complex64, np.complex128):
            data = waveform_data_array.astype(np.complex128).ravel()
        elif waveform_data_array.dtype == np.int16:  # interleaved I, Q counts of full scale
            pairs = waveform_data_array.astype(np.float64).reshape(-1, 2) / 32767.0
            data = pairs[:, 0] + 1j * pairs[:, 1]
        else:
            raise TypeError(
                f"Unsupported datatype. Is {waveform_data_array.dtype}, expected "
                f"{np.complex128} or {np.complex64} or {np.int16}"
            )
        if self._generating:
            raise self._driver_error(
                _errors.INVALID_STATE, "Waveforms can be written only in the Configuration state."
            )
        if not np.all(np.isfinite(data)) or data.size == 0:
            raise self._driver_error(
                _errors.INVALID_VALUE, "Waveform data must be finite and non-empty."
            )
        if key in self._waveforms and key not in self._pending:
            raise self._driver_error(
                _errors.INVALID_STATE,
                f"The waveform {waveform_name!r} already exists; clear_arb_waveform() it first.",
            )
        previous = self._waveforms.get(key)
        self._waveforms[key] = data if previous is None else np.concatenate([previous, data])
        if more_data_pending:
            self._pending.add(key)
        else:
            self._pending.discard(key)

    def check_if_waveform_exists(self, waveform_name):
        self._require_open()
        return self._waveform_key(waveform_name) in self._waveforms

    def clear_arb_waveform(self, waveform_name):
        self._require_open()
        key = self._waveform_key(waveform_name)
        if self._generating:
            raise self._driver_error(
                _errors.INVALID_STATE, "Waveforms can be cleared only in the Configuration state."
            )
        if key not in self._waveforms:
            raise self._driver_error(_errors.INVALID_VALUE, f"No waveform {waveform_name!r}.")
        del self._waveforms[key]
        self._pending.discard(key)
        for marker_key in [k for k in self._marker_locations if k[0] == key]:
            del self._marker_locations[marker_key]

    def select_arb_waveform(self, waveform_name):
        self.arb_selected_waveform = waveform_name

    def initiate(self):
        return _Generation(self)

    def abort(self):
        self._require_open()
        if self._generating:
            self._stop()

    def commit(self):
        self._require_open()
        if self._get("generation_mode") is GenerationMode.ARB_WAVEFORM and self._waveforms:
            self._selected_waveform()

    def check_generation_status(self):
        self._require_open()
        return not self._generating  # continuous generation is never "done"

    def reset(self):
        self.abort()
        self._values = {
            k: v for k, v in self._values.items() if k in ("instrument_model", "serial_number")
        }
        self._waveforms.clear()
        self._pending.clear()
        self._marker_locations.clear()
