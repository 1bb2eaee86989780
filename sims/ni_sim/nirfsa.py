"""Simulated ``nirfsa``: the subset of NI-RFSA (nimi-python 1.0) the VST driver uses.

Same names, signatures, property names and enum members as the real package (checked by
``tests/test_ni_contract.py``), so ``instruments.ni_vst.NiVst(..., nirfsa_module=this)`` runs
its real code. The session captures from its resource's
:class:`~sims.ni_sim.device.SimulatedVst` (scaling conventions in that module).

What is simulated: finite I/Q acquisitions of one record, started either at the world time
of ``initiate()`` (``start_trigger_type = NONE``, the default) or by a rising digital edge
on a terminal (``configure_digital_edge_start_trigger(source, RISING)``, i.e.
``start_trigger_type = DIGITAL_EDGE`` with ``digital_edge_start_trigger_source``): the
record's first sample is the first edge on ``source`` at or after ``initiate()``, e.g. the
marker event a running simulated RFSG exports at every loop of its waveform
(:mod:`sims.ni_sim.device`, "Marker events and triggers"). The fetch waits for that edge
and the record (advancing a virtual world clock); an edge that never comes (nothing drives
the terminal) times out with the fetch-timeout ``DriverError``, as on the real instrument.
Records are fetched with ``fetch_iq_single_record_into`` (complex64,
complex128 or interleaved int16 buffers, read pointer advancing over successive fetches, as
with the real default fetch position) or ``read_iq_single_record_into`` (complex128 only,
as in the real package). As the real methods do, a buffer shorter than the record is resized
in place, and the returned ``WaveformInfo`` carries ``samples``, a view of the filled part.
Spectrum acquisitions, continuous acquisitions, multiple records, software and falling-edge
start triggers and reference triggers are not modelled; the first four raise a
``DriverError`` saying so at ``initiate()``.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Any

import numpy as np

from sims.ni_sim import _errors
from sims.ni_sim._session import (
    DEFAULT_TIMEOUT,
    Running,
    SimAttribute,
    VstSession,
    in_range,
    iq_rate_check,
    timeout_seconds,
)
from sims.ni_sim.device import (
    FREQUENCY_RANGE_HZ,
    MAX_IQ_RATE_HZ,
    REFERENCE_LEVEL_RANGE_DBM,
)

__all__ = [
    "AcquisitionType",
    "DriverWarning",
    "Error",
    "Session",
    "StartTriggerDigitalEdgeEdge",
    "StartTriggerType",
    "WaveformInfo",
    "errors",
]

errors = _errors.build_errors_module("NI-RFSA", __name__ + ".errors")
Error = errors.Error
DriverWarning = errors.DriverWarning


class AcquisitionType(Enum):
    IQ = 100
    SPECTRUM = 101


class StartTriggerType(Enum):
    NONE = 600
    DIGITAL_EDGE = 601
    SOFTWARE_EDGE = 604


class StartTriggerDigitalEdgeEdge(Enum):
    RISING = 900
    FALLING = 901


class WaveformInfo:
    """Timing and scaling of a fetched record (the real ``nirfsa.WaveformInfo`` fields).

    ``absolute_initial_x`` is always 0 on the PXIe-5840 (NI-RFSA documentation), as here;
    ``x_increment`` is dt = 1 / I/Q rate; ``gain`` the volts per int16 count.
    """

    def __init__(
        self,
        data=None,
        absolute_initial_x=0.0,
        relative_initial_x=0.0,
        x_increment=0.0,
        actual_samples=0,
        offset=0.0,
        gain=0.0,
        reserved1=0.0,
        reserved2=0.0,
    ):
        source = data if data is not None else None
        self.absolute_initial_x = source.absolute_initial_x if source else absolute_initial_x
        self.relative_initial_x = source.relative_initial_x if source else relative_initial_x
        self.x_increment = source.x_increment if source else x_increment
        self.actual_samples = source.actual_samples if source else actual_samples
        self.offset = source.offset if source else offset
        self.gain = source.gain if source else gain
        self.reserved1 = source.reserved1 if source else reserved1
        self.reserved2 = source.reserved2 if source else reserved2

    def __repr__(self) -> str:
        return (
            f"{type(self).__module__}.{type(self).__qualname__}(absolute_initial_x="
            f"{self.absolute_initial_x}, relative_initial_x={self.relative_initial_x}, "
            f"x_increment={self.x_increment}, actual_samples={self.actual_samples}, "
            f"offset={self.offset}, gain={self.gain})"
        )


def _iq_rate_check(session: Session, value: float) -> None:
    iq_rate_check(session, value, MAX_IQ_RATE_HZ)


def _positive_count(session: Session, value: int) -> None:
    if value < 1:
        raise session._driver_error(_errors.INVALID_VALUE, f"Count must be >= 1, got {value}.")


_Acquisition = Running  # nimi-python's name for what initiate() returns


class Session(VstSession):
    """An NI-RFSA session on a simulated VST (see the module docstring)."""

    _errors_module = errors
    _kind = "rfsa"

    acquisition_type = SimAttribute(AcquisitionType, AcquisitionType.IQ)
    iq_carrier_frequency = SimAttribute(float, 1e9, check=in_range(*FREQUENCY_RANGE_HZ, "Hz"))
    reference_level = SimAttribute(float, 0.0, check=in_range(*REFERENCE_LEVEL_RANGE_DBM, "dBm"))
    iq_rate = SimAttribute(float, 1e6, check=_iq_rate_check)
    number_of_samples = SimAttribute(int, 1000, check=_positive_count)
    number_of_samples_is_finite = SimAttribute(bool, True)
    number_of_records = SimAttribute(int, 1, check=_positive_count)
    number_of_records_is_finite = SimAttribute(bool, True)
    start_trigger_type = SimAttribute(StartTriggerType, StartTriggerType.NONE)
    digital_edge_start_trigger_source = SimAttribute(str, "")
    digital_edge_start_trigger_edge = SimAttribute(
        StartTriggerDigitalEdgeEdge, StartTriggerDigitalEdgeEdge.RISING
    )

    def _init_state(self) -> None:
        self._acquiring = False
        self._record: np.ndarray | None = None  # volts, computed at the first fetch
        self._armed_s = 0.0  # world time of initiate()
        self._record_t0_s: float | None = 0.0  # None: waiting for the start trigger
        self._trigger_source = ""  # digital edge start trigger source ("" = no trigger)
        self._read_position = 0
        self._settings: dict[str, Any] = {}

    def _end(self) -> None:
        self._acquiring = False

    # ------------------------------------------------------------------ plumbing

    def _initiate(self) -> None:
        self._require_open()
        if self._acquiring:
            raise self._driver_error(_errors.INVALID_STATE, "An acquisition is in progress.")
        unsupported = []
        if self._get("acquisition_type") is not AcquisitionType.IQ:
            unsupported.append("spectrum acquisitions")
        if not self._get("number_of_samples_is_finite"):
            unsupported.append("continuous acquisitions")
        if not self._get("number_of_records_is_finite") or self._get("number_of_records") != 1:
            unsupported.append("more than one record")
        trigger = self._get("start_trigger_type")
        source = ""
        if trigger is StartTriggerType.SOFTWARE_EDGE:
            unsupported.append("software start triggers")
        elif trigger is StartTriggerType.DIGITAL_EDGE:
            edge = self._get("digital_edge_start_trigger_edge")
            if edge is not StartTriggerDigitalEdgeEdge.RISING:
                unsupported.append("falling-edge start triggers")
            source = self._get("digital_edge_start_trigger_source").strip()
        if unsupported:
            raise self._driver_error(
                _errors.INVALID_STATE, f"simulator: {', '.join(unsupported)} not modelled."
            )
        if trigger is StartTriggerType.DIGITAL_EDGE and not source:
            raise self._driver_error(
                _errors.INVALID_VALUE,
                "A digital edge Start Trigger needs a source terminal "
                "(digital_edge_start_trigger_source), e.g. 'PXI_Trig0'.",
            )
        self._settings = {
            name: self._get(name)
            for name in ("iq_carrier_frequency", "reference_level", "iq_rate", "number_of_samples")
        }
        self._armed_s = self._device.world.now_s()
        self._trigger_source = source
        self._record_t0_s = None if source else self._armed_s
        self._record = None
        self._read_position = 0
        self._acquiring = True

    def _take_record(self, first: int, count: int, timeout: Any) -> tuple[np.ndarray, int]:
        """Samples [first, first + count) of the record (volts) and how many arrived."""
        s = self._settings
        fs = s["iq_rate"]
        wait_s = timeout_seconds(timeout)
        fault = self._device.take_fault("timeout", "overflow", "dropped")
        if self._record_t0_s is None:  # armed: the record starts at the trigger edge
            self._record_t0_s = self._device.next_marker_edge_s(self._trigger_source, self._armed_s)
        t0_s = math.inf if self._record_t0_s is None else self._record_t0_s
        if fault == "timeout" or not self._device.wait_for_record(
            t0_s + (first + count) / fs, wait_s
        ):
            undriven = (
                f" Nothing drives the Start Trigger source {self._trigger_source!r}."
                if self._record_t0_s is None and fault != "timeout"
                else ""
            )
            raise self._driver_error(
                _errors.SAMPLES_NOT_YET_ACQUIRED,
                "Some or all of the samples requested have not yet been acquired. "
                "Increase the timeout or check the trigger configuration." + undriven,
            )
        if fault == "overflow":
            raise self._driver_error(
                _errors.ACQUISITION_OVERFLOW,
                "The application is not able to keep up with the hardware acquisition; "
                "samples were overwritten before they were fetched.",
            )
        if self._record is None:
            self._record = self._device.capture_volts(
                t0_s,
                s["number_of_samples"],
                fs,
                s["iq_carrier_frequency"],
                s["reference_level"],
            )
        arrived = count // 2 if fault == "dropped" else count
        return self._record[first : first + arrived], arrived

    def _waveform_info(self, actual_samples: int, first: int) -> WaveformInfo:
        s = self._settings
        return WaveformInfo(
            absolute_initial_x=0.0,
            relative_initial_x=first / s["iq_rate"],
            x_increment=1.0 / s["iq_rate"],
            actual_samples=actual_samples,
            offset=0.0,
            gain=self._device.int16_gain_volts(s["reference_level"]),
        )

    # ------------------------------------------------------------------ API
    def initiate(self):
        return _Acquisition(self)

    def abort(self):
        self._require_open()
        self._acquiring = False

    def commit(self):
        self._require_open()

    def configure_digital_edge_start_trigger(self, source, edge):
        self.start_trigger_type = StartTriggerType.DIGITAL_EDGE
        self.digital_edge_start_trigger_source = source
        self.digital_edge_start_trigger_edge = edge

    def disable_start_trigger(self):
        self.start_trigger_type = StartTriggerType.NONE

    def check_acquisition_status(self):
        self._require_open()
        return not self._acquiring or self._record is not None

    def fetch_iq_single_record_into(
        self, iq_data_array, record_number=0, number_of_samples=None, timeout=DEFAULT_TIMEOUT
    ):
        self._require_open()
        if not isinstance(iq_data_array, np.ndarray):
            raise TypeError(
                f"Unsupported datatype. Expected numpy array of {np.complex128} or "
                f"{np.complex64} or {np.int16}"
            )
        if iq_data_array.dtype not in (np.complex128, np.complex64, np.int16):
            raise TypeError(
                f"Unsupported datatype. Is {iq_data_array.dtype}, expected {np.complex128} "
                f"or {np.complex64} or {np.int16}"
            )
        if not self._acquiring:
            raise self._driver_error(
                _errors.INVALID_STATE, "No acquisition in progress: call initiate() first."
            )
        if record_number != 0:
            raise self._driver_error(
                _errors.INVALID_VALUE, f"Record {record_number} does not exist (one record)."
            )
        total = self._settings["number_of_samples"]
        if number_of_samples is None:
            number_of_samples = total
        first = self._read_position
        if number_of_samples < 1 or first + number_of_samples > total:
            raise self._driver_error(
                _errors.INVALID_VALUE,
                f"Cannot fetch {number_of_samples} samples from position {first} of a "
                f"{total}-sample record.",
            )
        per_sample = 2 if iq_data_array.dtype == np.int16 else 1
        if len(iq_data_array) < per_sample * number_of_samples:
            iq_data_array.resize(per_sample * number_of_samples, refcheck=False)
        volts, arrived = self._take_record(first, number_of_samples, timeout)
        self._read_position = first + arrived
        info = self._waveform_info(arrived, first)
        if per_sample == 2:
            counts = np.clip(np.round(volts / info.gain), -32768, 32767)
            pairs = np.empty((arrived, 2), dtype=np.int16)
            pairs[:, 0] = counts.real
            pairs[:, 1] = counts.imag
            iq_data_array[: 2 * arrived] = pairs.ravel()
        else:
            iq_data_array[:arrived] = volts
        info.samples = memoryview(iq_data_array)[0 : per_sample * arrived]
        return info

    def read_iq_single_record_into(self, iq_data_array, timeout=DEFAULT_TIMEOUT):
        self._require_open()
        if not isinstance(iq_data_array, np.ndarray):
            raise TypeError(f"Unsupported datatype. Expected numpy array of {np.complex128}")
        if iq_data_array.dtype != np.complex128:
            raise TypeError(
                f"Unsupported dtype. Is {iq_data_array.dtype}, expected {np.complex128}"
            )
        with self.initiate():
            return self.fetch_iq_single_record_into(iq_data_array, timeout=timeout)

    def reset(self):
        self.abort()
        self._values = {
            k: v for k, v in self._values.items() if k in ("instrument_model", "serial_number")
        }
