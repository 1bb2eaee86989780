"""Simulated ``uhd.usrp``: ``MultiUSRP``, ``StreamArgs``, ``RXStreamer``, ``TXStreamer``.

The subset of UHD 4.3's multi_usrp API that ``instruments.usrp`` uses, with the same names and
call signatures (``tests/test_uhd_contract.py`` checks them against the real ``uhd``). Every
call lands on a :class:`~sims.uhd_sim.device.SimulatedUsrpDevice` found through the registry
by the device args, so ``MultiUSRP(args)`` works exactly as with a radio on the network.

Deliberate differences from UHD, all stricter: ``recv``/``send`` check the buffer's dtype
against the stream's CPU format (UHD reinterprets the memory silently), and only one
motherboard and one channel exist (index 0; UHD's "all" sentinels are accepted where UHD has
them as defaults). Errors are raised as UHD's pybind11 layer raises them, ``RuntimeError``
with UHD's exception kind in the message.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sims.uhd_sim.device import (
    ALL_CHANS,
    ALL_MBOARDS,
    CLOCK_SOURCES,
    GPIO_ATTRS,
    GPIO_READ_ONLY_ATTRS,
    PPS_PERIOD_S,
    TIME_SOURCES,
    SimulatedUsrpDevice,
    uhd_error,
)
from sims.uhd_sim.registry import find_device
from sims.uhd_sim.types import (
    MetaRange,
    RXMetadata,
    SensorValue,
    StreamCMD,
    TimeSpec,
    TuneRequest,
    TuneRequestPolicy,
    TuneResult,
    TXAsyncMetadata,
    TXMetadata,
)

__all__ = ["MultiUSRP", "RXStreamer", "StreamArgs", "TXStreamer"]

_CPU_DTYPES = {"fc32": np.dtype(np.complex64), "fc64": np.dtype(np.complex128)}
_OTW_FORMATS = ("sc16",)
_GPIO_BANKS = ("FP0",)
_SENSORS = ("ref_locked",)
_MBOARD_NAME = "X310"


class StreamArgs:
    """Stream formats and channels (``uhd::stream_args_t``): CPU format, wire format."""

    __slots__ = ("channels", "cpu_format", "otw_format")

    def __init__(self, arg0: str, arg1: str, /):
        self.cpu_format = str(arg0)
        self.otw_format = str(arg1)
        self.channels: list[int] = []


def _check_stream_args(args: StreamArgs) -> np.dtype:
    if not isinstance(args, StreamArgs):
        raise TypeError(f"expected StreamArgs, got {args!r}")
    if args.cpu_format not in _CPU_DTYPES:
        raise uhd_error(
            "LookupError", f"cpu format {args.cpu_format!r}; simulated: {sorted(_CPU_DTYPES)}"
        )
    if args.otw_format not in _OTW_FORMATS:
        raise uhd_error("LookupError", f"otw format {args.otw_format!r}; simulated: sc16")
    if list(args.channels) not in ([], [0]):
        raise uhd_error("IndexError", f"channels {args.channels}: the simulated radio has chan 0")
    return _CPU_DTYPES[args.cpu_format]


def _samples_view(np_array: object, dtype: np.dtype, *, writable: bool) -> np.ndarray:
    """The one-channel sample buffer of a recv/send call, checked."""
    if not isinstance(np_array, np.ndarray):
        raise TypeError(f"expected a numpy array of {dtype}, got {type(np_array).__name__}")
    if np_array.dtype != dtype:
        raise TypeError(f"buffer dtype {np_array.dtype} does not match the stream's {dtype}")
    if (np_array.ndim == 2 and np_array.shape[0] != 1) or np_array.ndim > 2:
        raise ValueError(f"one-channel stream needs shape (n,) or (1, n), got {np_array.shape}")
    if not np_array.flags.c_contiguous or (writable and not np_array.flags.writeable):
        raise ValueError("the sample buffer must be C-contiguous (and writable for recv)")
    return np_array


class _Streamer:
    """What the receive and transmit streamers share: a checked one-channel stream."""

    def __init__(self, device: SimulatedUsrpDevice, args: StreamArgs, /):
        self._dev = device
        self._dtype = _check_stream_args(args)

    def get_num_channels(self) -> int:
        return 1

    def get_max_num_samps(self) -> int:
        return self._dev.samples_per_packet


class RXStreamer(_Streamer):
    """Receive streamer (``uhd::rx_streamer``): stream commands in, samples and metadata out."""

    def issue_stream_cmd(self, arg0: StreamCMD, /) -> None:
        if not isinstance(arg0, StreamCMD):
            raise TypeError(f"expected StreamCMD, got {arg0!r}")
        self._dev.issue_rx_command(arg0)

    def recv(self, np_array: object, metadata: RXMetadata, timeout: float = 0.1) -> int:
        """Fill ``np_array`` with the samples due within ``timeout`` s; returns how many."""
        buffer = _samples_view(np_array, self._dtype, writable=True)
        if not isinstance(metadata, RXMetadata):
            raise TypeError(f"expected RXMetadata, got {metadata!r}")
        return self._dev.recv(buffer, metadata, float(timeout))


class TXStreamer(_Streamer):
    """Transmit streamer (``uhd::tx_streamer``): samples and burst metadata in, events out."""

    def send(self, np_array: object, metadata: TXMetadata, timeout: float = 0.1) -> int:
        """Queue the samples of ``np_array`` for transmission; returns how many were taken."""
        samples = _samples_view(np_array, self._dtype, writable=False)
        if not isinstance(metadata, TXMetadata):
            raise TypeError(f"expected TXMetadata, got {metadata!r}")
        return self._dev.send(samples, metadata)

    def recv_async_msg(self, async_metadata: TXAsyncMetadata, timeout: float = 0.1) -> bool:
        """Wait up to ``timeout`` s for the next TX event (burst ack, underflow, late)."""
        if not isinstance(async_metadata, TXAsyncMetadata):
            raise TypeError(f"expected TXAsyncMetadata, got {async_metadata!r}")
        return self._dev.recv_async(async_metadata, float(timeout))


def _source_setter(field: str, choices: Sequence[str], what: str) -> Callable[..., None]:
    """``set_clock_source`` / ``set_time_source``: one of ``choices`` on one or all boards."""

    def set_source(self: MultiUSRP, source: str, mboard: int = ALL_MBOARDS) -> None:
        self._mboard(mboard, allow_all=True)
        if source not in choices:
            raise uhd_error("ValueError", f"{what} {source!r}; expected {choices}")
        setattr(self._dev, field, source)

    return set_source


def _mboard_reader(field: str) -> Callable[..., str]:
    """``get_clock_source`` / ``get_time_source``: the board's setting."""

    def read(self: MultiUSRP, arg0: int, /) -> str:
        self._mboard(arg0)
        return getattr(self._dev, field)

    return read


def _mboard_choices(choices: Sequence[str]) -> Callable[..., list[str]]:
    """``get_clock_sources`` / ``get_time_sources``: what the board offers."""

    def offered(self: MultiUSRP, arg0: int, /) -> list[str]:
        self._mboard(arg0)
        return list(choices)

    return offered


def _channel_reader(field: str, returns: type) -> Callable[..., Any]:
    """A ``get_*(chan=0) -> returns`` method that reads one field of the simulated device (a
    (start, stop) pair becomes UHD's ``MetaRange`` when ``returns`` is MetaRange)."""

    def read(self: MultiUSRP, chan: int = 0) -> Any:
        self._chan(chan)
        value = getattr(self._dev, field)
        return MetaRange(*value) if returns is MetaRange else value

    read.__annotations__["return"] = returns.__name__
    return read


def _tuner(field: str) -> Callable[..., TuneResult]:
    """``set_rx_freq`` / ``set_tx_freq``: tune one IF of the simulated device to a request."""

    def set_freq(self: MultiUSRP, tune_request: TuneRequest, chan: int = 0) -> TuneResult:
        self._chan(chan)
        value, result = self._tune(tune_request)
        setattr(self._dev, field, value)
        return result

    return set_freq


def _gain_setter(field: str) -> Callable[..., None]:
    """``set_rx_gain`` / ``set_tx_gain``: one gain of the simulated device, clipped to range."""

    def set_gain(self: MultiUSRP, gain: float, chan: int = 0) -> None:
        self._chan(chan)
        setattr(self._dev, field, self._dev.clip_gain(gain))

    return set_gain


def _rate_setter(field: str) -> Callable[..., None]:
    """``set_rx_rate`` / ``set_tx_rate``: one sample rate, coerced to what the clock divides."""

    def set_rate(self: MultiUSRP, rate: float, chan: int = ALL_CHANS) -> None:
        self._chan(chan, allow_all=True)
        setattr(self._dev, field, self._dev.coerce_rate(rate))

    return set_rate


def _direction_methods(d: str) -> dict[str, Callable[..., Any]]:
    """UHD's tuning, gain, rate and antenna reads of one direction (``"rx"`` or ``"tx"``), each
    on the device's field of that direction (the ranges are shared by both)."""
    return {
        f"set_{d}_freq": _tuner(f"{d}_if_hz"),
        f"get_{d}_freq": _channel_reader(f"{d}_if_hz", float),
        f"get_{d}_freq_range": _channel_reader("if_range_hz", MetaRange),
        f"set_{d}_gain": _gain_setter(f"{d}_gain_db"),
        f"get_{d}_gain": _channel_reader(f"{d}_gain_db", float),
        f"get_{d}_gain_range": _channel_reader("gain_range_db", MetaRange),
        f"set_{d}_rate": _rate_setter(f"{d}_rate_hz"),
        f"get_{d}_rate": _channel_reader(f"{d}_rate_hz", float),
        f"get_{d}_antenna": _channel_reader(f"{d}_antenna", str),
    }


def _source_methods(kind: str, choices: Sequence[str]) -> dict[str, Callable[..., Any]]:
    """``set_<kind>_source``, ``get_<kind>_source`` and ``get_<kind>_sources`` (``kind``
    "clock" or "time") on the board's setting of that name."""
    field = f"{kind}_source"
    return {
        f"set_{field}": _source_setter(field, choices, f"{kind} source"),
        f"get_{field}": _mboard_reader(field),
        f"get_{field}s": _mboard_choices(choices),
    }


class MultiUSRP:
    """A session on one simulated USRP, found by its device args (``uhd.usrp.MultiUSRP``).

    The calls that come in rx/tx or clock/time pairs are set below the class, one definition
    per pair (:func:`_direction_methods`, :func:`_source_methods`)."""

    def __init__(self, args: str = "") -> None:
        self._dev = find_device(args)
        self._dev.power_on()

    # ------------------------------------------------------------------ checks

    @staticmethod
    def _mboard(mboard: int, *, allow_all: bool = False) -> None:
        if mboard == 0 or (allow_all and mboard == ALL_MBOARDS):
            return
        raise uhd_error("IndexError", f"multi_usrp: motherboard index {mboard} out of range (1)")

    @staticmethod
    def _chan(chan: int, *, allow_all: bool = False) -> None:
        if chan == 0 or (allow_all and chan == ALL_CHANS):
            return
        raise uhd_error("IndexError", f"multi_usrp: channel {chan} out of range (1 channel)")

    # ------------------------------------------------------------------ identity

    def get_pp_string(self) -> str:
        d = self._dev
        return (
            f"Single USRP:\n  Device: X-Series Device (simulated)\n"
            f"  Mboard 0: {_MBOARD_NAME}\n  serial: {d.serial}\n"
            f"  RX Channel: 0\n    RX DSP: 0\n    RX Dboard: A\n    RX Subdev: UBX RX\n"
            f"  TX Channel: 0\n    TX DSP: 0\n    TX Dboard: A\n    TX Subdev: UBX TX\n"
        )

    def get_mboard_name(self, mboard: int = 0) -> str:
        self._mboard(mboard)
        return _MBOARD_NAME

    def get_num_mboards(self) -> int:
        return 1

    def get_rx_num_channels(self) -> int:
        return 1

    def get_tx_num_channels(self) -> int:
        return 1

    def get_usrp_rx_info(self, chan: int = 0) -> dict[str, str]:
        return self._usrp_info("rx", chan)

    def get_usrp_tx_info(self, chan: int = 0) -> dict[str, str]:
        return self._usrp_info("tx", chan)

    def _usrp_info(self, d: str, chan: int) -> dict[str, str]:
        """UHD's info dict of direction ``d`` ("rx" or "tx"): the board and that front end."""
        self._chan(chan)
        return {
            "mboard_id": _MBOARD_NAME,
            "mboard_name": "simulated",
            "mboard_serial": self._dev.serial,
            f"{d}_id": "UBX-160",
            f"{d}_subdev_name": f"UBX {d.upper()}",
            f"{d}_subdev_spec": "A:0",
            f"{d}_antenna": getattr(self._dev, f"{d}_antenna"),
        }

    # ------------------------------------------------------------------ clocking

    # set_/get_clock_source, get_clock_sources and the same for time: below the class

    def get_mboard_sensor_names(self, mboard: int = 0) -> list[str]:
        self._mboard(mboard)
        return list(_SENSORS)

    def get_mboard_sensor(self, name: str, mboard: int = 0) -> SensorValue:
        self._mboard(mboard)
        if name != "ref_locked":
            raise uhd_error("LookupError", f"KeyError: no mboard sensor {name!r}")
        return SensorValue("Ref", self._dev.ref_locked(), "locked", "unlocked")

    def get_master_clock_rate(self, mboard: int = 0) -> float:
        self._mboard(mboard)
        return self._dev.master_clock_rate_hz

    # ------------------------------------------------------------------ time

    def get_time_now(self, mboard: int = 0) -> TimeSpec:
        self._mboard(mboard)
        return TimeSpec(self._dev.now_device_s())

    def get_time_last_pps(self, mboard: int = 0) -> TimeSpec:
        self._mboard(mboard)
        return TimeSpec(self._dev.time_last_pps_s())

    def set_time_now(self, time_spec: TimeSpec, mboard: int = ALL_MBOARDS) -> None:
        self._mboard(mboard, allow_all=True)
        self._dev.set_time_now(_timespec(time_spec).get_real_secs())

    def set_time_next_pps(self, time_spec: TimeSpec, mboard: int = ALL_MBOARDS) -> None:
        self._mboard(mboard, allow_all=True)
        self._dev.set_time_next_pps(_timespec(time_spec).get_real_secs())

    def set_time_unknown_pps(self, arg0: TimeSpec, /) -> None:
        """Wait for a PPS edge, arm ``arg0`` for the next one, and wait for that one."""
        dev = self._dev
        dev.time_last_pps_s()
        now_w = dev.world.now_s()
        next_edge = (int(now_w // PPS_PERIOD_S) + 1) * PPS_PERIOD_S
        dev.wait_for_world(next_edge, 2 * PPS_PERIOD_S)
        dev.set_time_next_pps(_timespec(arg0).get_real_secs())
        dev.time_last_pps_s()

    def set_command_time(self, time_spec: TimeSpec, mboard: int = ALL_MBOARDS) -> None:
        self._mboard(mboard, allow_all=True)
        self._dev.command_time = _timespec(time_spec)

    def clear_command_time(self, mboard: int = ALL_MBOARDS) -> None:
        self._mboard(mboard, allow_all=True)
        self._dev.command_time = None

    # ------------------------------------------------------------------ tuning

    def _tune(self, tune_request: TuneRequest) -> tuple[float, TuneResult]:
        if not isinstance(tune_request, TuneRequest):
            raise TypeError(f"expected TuneRequest, got {tune_request!r}")
        target = tune_request.target_freq
        clipped = self._dev.clip_if(target)
        result = TuneResult()
        result.clipped_rf_freq = clipped
        result.target_rf_freq = clipped
        result.actual_rf_freq = clipped
        if tune_request.rf_freq_policy == TuneRequestPolicy.manual:
            lo = self._dev.clip_if(tune_request.rf_freq)
            result.target_rf_freq = result.actual_rf_freq = lo
            result.target_dsp_freq = result.actual_dsp_freq = lo - clipped
        return clipped, result

    # set_/get_<rx|tx>_freq, _gain, _rate, get_*_range, get_*_antenna: below the class

    # ------------------------------------------------------------------ antennas

    def set_rx_antenna(self, ant: str, chan: int = 0) -> None:
        self._chan(chan)
        if ant not in ("TX/RX", "RX2"):
            raise uhd_error("LookupError", f"RX antenna {ant!r}; expected TX/RX or RX2")
        self._dev.rx_antenna = ant

    def get_rx_antennas(self, chan: int = 0) -> list[str]:
        self._chan(chan)
        return ["TX/RX", "RX2"]

    def set_tx_antenna(self, ant: str, chan: int = 0) -> None:
        self._chan(chan)
        if ant != "TX/RX":
            raise uhd_error("LookupError", f"TX antenna {ant!r}; expected TX/RX")
        self._dev.tx_antenna = ant

    def get_tx_antennas(self, chan: int = 0) -> list[str]:
        self._chan(chan)
        return ["TX/RX"]

    # ------------------------------------------------------------------ streams

    def get_rx_stream(self, arg0: StreamArgs, /) -> RXStreamer:
        return RXStreamer(self._dev, arg0)

    def get_tx_stream(self, arg0: StreamArgs, /) -> TXStreamer:
        return TXStreamer(self._dev, arg0)

    # ------------------------------------------------------------------ GPIO

    def get_gpio_banks(self, arg0: int, /) -> list[str]:
        self._mboard(arg0)
        return list(_GPIO_BANKS)

    @staticmethod
    def _gpio_bank(bank: str) -> None:
        if bank not in _GPIO_BANKS:
            raise uhd_error("LookupError", f"GPIO bank {bank!r}; this device has {_GPIO_BANKS}")

    def set_gpio_attr(
        self, bank: str, attr: str, value: int, mask: int = 0xFFFFFFFF, mboard: int = 0
    ) -> None:
        self._mboard(mboard)
        self._gpio_bank(bank)
        if attr not in GPIO_ATTRS:
            raise uhd_error("LookupError", f"GPIO attribute {attr!r}; expected {GPIO_ATTRS}")
        for name, v in (("value", value), ("mask", mask)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= v < 2**32:
                raise TypeError(f"set_gpio_attr: {name} must be a uint32, got {v!r}")
        self._dev.write_gpio(attr, int(value), int(mask))

    def get_gpio_attr(self, bank: str, attr: str, mboard: int = 0) -> int:
        self._mboard(mboard)
        self._gpio_bank(bank)
        if attr == "READBACK":
            return self._dev.pin_levels()
        if attr not in GPIO_ATTRS:
            raise uhd_error(
                "LookupError",
                f"GPIO attribute {attr!r}; expected {GPIO_ATTRS + GPIO_READ_ONLY_ATTRS}",
            )
        return self._dev.gpio[attr]


for _methods in (
    _direction_methods("rx"),
    _direction_methods("tx"),
    _source_methods("clock", CLOCK_SOURCES),
    _source_methods("time", TIME_SOURCES),
):
    for _name, _method in _methods.items():
        _method.__name__ = _name
        _method.__qualname__ = f"MultiUSRP.{_name}"
        setattr(MultiUSRP, _name, _method)


def _timespec(value: object) -> TimeSpec:
    if not isinstance(value, TimeSpec):
        raise TypeError(f"expected a TimeSpec, got {value!r}")
    return value
