"""What the simulated NI-RFSA and NI-RFSG sessions share: typed properties and session rules.

The real nimi-python sessions expose every driver attribute as a typed descriptor
(``_attributes.AttributeViReal64`` and friends): reading asks the driver, writing converts the
value to the C type (a wrong type is a ``TypeError``; an enum property accepts only a member
of its own enum) and the driver checks the range (a ``DriverError``). After construction a
session is *frozen*: assigning a name the class does not define raises ``AttributeError``,
so a misspelt property is an error rather than a silently ignored attribute. The simulated
sessions follow the same rules, through :class:`SimAttribute` and :class:`SimSessionBase`.

Repeated capabilities. Some NI-RFSG properties and methods act on a *channel*: a marker
(``"marker0"``), a waveform (``"waveform::name"``) or both (``"waveform::name/marker0"``, the
channel string of NI-RFSG's C API). nimi-python reaches them by indexing a container on the
session (``session.markers[0]``, ``session.waveforms["name"].markers[0]``), which returns a
view of the same session bound to those channels; a property read or set on the session
itself applies to all channels. :class:`SimRepeatedCapabilities` and
:meth:`SimSessionBase._view` reproduce that, with nimi-python's index syntax
(:func:`repeated_capability_names`).
"""

from __future__ import annotations

import datetime
import enum
import math
import numbers
import re
import threading
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

from sims.ni_sim import _errors

#: The default ``timeout`` of the real fetch/read methods: hightime.timedelta(seconds=10).
DEFAULT_TIMEOUT = datetime.timedelta(seconds=10.0)


def timeout_seconds(timeout: Any) -> float:
    """Seconds from a ``timeout`` argument as the real methods accept it (timedelta or float).

    ``-1`` waits forever (returned as ``math.inf``), as with the real drivers.
    """
    if isinstance(timeout, datetime.timedelta):
        seconds = timeout.total_seconds()
    elif isinstance(timeout, numbers.Real) and not isinstance(timeout, bool):
        seconds = float(timeout)
    else:
        raise TypeError(
            f"timeout must be a timedelta or a number of seconds, got {type(timeout).__name__}"
        )
    if seconds == -1.0:
        return math.inf
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"timeout must be >= 0 seconds or -1 (forever), got {seconds!r}")
    return seconds


class SimAttribute:
    """One typed session property: ``float``, ``int``, ``bool``, ``str`` or an ``Enum`` class.

    ``check(session, value)`` may raise the session's ``DriverError`` for an out-of-range
    value; the session's ``_attribute_changed(name, old, new)`` hook runs after a write.
    ``read_only`` properties raise IVI_ERROR_ATTR_NOT_WRITABLE when written, as the real ones.
    """

    def __init__(
        self,
        value_type: type,
        default: Any,
        *,
        check: Callable[[Any, Any], None] | None = None,
        read_only: bool = False,
        channels: str | None = None,
        doc: str = "",
    ):
        self.value_type = value_type
        self.default = default
        self.check = check
        self.read_only = read_only
        #: regular expression a channel must match for this property (None: no channels)
        self.channels = None if channels is None else re.compile(channels, re.IGNORECASE)
        self.name = "?"
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, session: SimSessionBase | None, owner: type | None = None) -> Any:
        if session is None:
            return self
        session._require_open()
        channels = self._channels_of(session)
        if len(channels) > 1:
            raise session._driver_error(
                _errors.INVALID_VALUE,
                f"Reading {self.name} needs one channel, got {','.join(channels)!r}.",
            )
        return session._root._get(self.name, channels[0] if channels else "")

    def __set__(self, session: SimSessionBase, value: Any) -> None:
        session._require_open()
        if self.read_only:
            raise session._driver_error(_errors.ATTRIBUTE_NOT_WRITABLE, "Attribute is read-only.")
        channels = self._channels_of(session)
        value = self._convert(value)
        root = session._root
        if self.check is not None:
            self.check(root, value)
        with root._lock:
            old = root._get(self.name, channels[0] if channels else "")
            if channels:
                for channel in channels:
                    root._values[(channel.lower(), self.name)] = value
            else:  # on the session itself: every channel
                for key in [k for k in root._values if isinstance(k, tuple) and k[1] == self.name]:
                    del root._values[key]
                root._values[self.name] = value
        root._attribute_changed(self.name, old, value)

    def _channels_of(self, session: SimSessionBase) -> list[str]:
        channels = session._channels
        if channels and (self.channels is None or not all(map(self.channels.fullmatch, channels))):
            raise session._driver_error(
                _errors.INVALID_VALUE,
                f"Invalid channel name {','.join(channels)!r} for {self.name}.",
            )
        return channels

    def _convert(self, value: Any) -> Any:
        t = self.value_type
        if isinstance(t, type) and issubclass(t, enum.Enum):
            if type(value) is not t:  # exactly the real AttributeEnum check
                raise TypeError("must be " + t.__name__ + " not " + type(value).__name__)
            return value
        if t is float:
            if not isinstance(value, numbers.Real):
                raise TypeError(f"must be real number, not {type(value).__name__}")
            return float(value)
        if t is int:
            if not isinstance(value, numbers.Integral):
                raise TypeError(f"int expected instead of {type(value).__name__}")
            return int(value)
        if t is bool:
            if not isinstance(value, numbers.Integral):
                raise TypeError(f"bool expected instead of {type(value).__name__}")
            return bool(value)
        if t is str:
            if not isinstance(value, str):
                raise TypeError(f"str expected instead of {type(value).__name__}")
            return value
        raise TypeError(f"unsupported attribute type {t!r}")  # pragma: no cover


def in_range(low: float, high: float, unit: str) -> Callable[[Any, Any], None]:
    """A SimAttribute check: the value must lie in [low, high] (the device's range)."""

    def check(session: SimSessionBase, value: Any) -> None:
        if not (math.isfinite(value) and low <= value <= high):
            raise session._driver_error(
                _errors.INVALID_VALUE,
                f"Invalid value for this property: {value!r} is outside the device's range "
                f"[{low:g}, {high:g}] {unit}.",
            )

    return check


def iq_rate_check(session: SimSessionBase, value: float, max_rate_hz: float) -> None:
    """An I/Q rate the device can run: positive, finite and at most ``max_rate_hz``."""
    if not (math.isfinite(value) and 0.0 < value <= max_rate_hz):
        raise session._driver_error(
            _errors.INVALID_VALUE, f"I/Q rate {value!r} outside (0, {max_rate_hz:g}] S/s."
        )


class Running:
    """What ``initiate()`` returns: the acquisition or generation already started; leaving a
    ``with`` block aborts it (nimi-python's ``_Acquisition`` / ``_Generation``)."""

    def __init__(self, session: Any):
        self._session = session
        self._session._initiate()

    def __enter__(self) -> Running:
        return self

    def __exit__(self, exc_type: Any, exc_value: Any, traceback: Any) -> None:
        self._session.abort()


def repeated_capability_names(item: Any, prefix: str) -> list[str]:
    """The channel names, without ``prefix``, that nimi-python's index syntax denotes.

    ``0`` -> ["0"]; ``"0, 2"`` -> ["0", "2"]; ``"0-2"`` or ``"0:2"`` -> ["0", "1", "2"];
    ``"marker1"`` (prefix "marker") -> ["1"]; lists, tuples, ranges and slices of those.
    """
    if isinstance(item, bool):
        raise TypeError(f"invalid repeated capability {item!r}")
    if isinstance(item, numbers.Integral):
        return [str(int(item))]
    if isinstance(item, str):
        parts = item.split(",")
        if len(parts) > 1:
            return repeated_capability_names(parts, prefix)
        bounds = item.strip().replace(prefix, "").replace(":", "-").split("-")
        if len(bounds) > 2:
            raise ValueError(f"invalid repeated capability {item!r}: more than one '-' or ':'")
        if len(bounds) == 2:
            try:
                first, last = int(bounds[0]), int(bounds[1])
            except ValueError:
                pass  # e.g. "dev/0-1": not a numeric range
            else:
                step = 1 if last >= first else -1
                return [str(i) for i in range(first, last + step, step)]
        return [item.replace(prefix, "").strip()]
    if isinstance(item, list | tuple | range):
        return [name for element in item for name in repeated_capability_names(element, prefix)]
    if isinstance(item, slice):
        start = 0 if item.start is None else item.start
        step = 1 if item.step is None else item.step
        return repeated_capability_names(range(start, item.stop, step), prefix)
    raise TypeError(f"invalid repeated capability type {type(item).__name__}")


class SimRepeatedCapabilities:
    """A channel container such as ``session.markers``: ``[item]`` is a view on those channels.

    The channel strings are those of nimi-python: the prefix and the name, appended with "/"
    to the channels of the view the container belongs to (``waveform::name/marker0``).
    """

    def __init__(self, session: SimSessionBase, prefix: str, channels: list[str]):
        self._session = session
        self._prefix = prefix
        self._current = channels

    def __getitem__(self, item: Any) -> SimSessionBase:
        names = [self._prefix + n for n in repeated_capability_names(item, self._prefix)]
        current = self._current or [""]
        return self._session._view(
            [f"{base}/{name}" if base else name for base in current for name in names]
        )


class SimSessionBase:
    """Frozen-after-init session with typed properties, a lock and open/closed state.

    Subclasses set ``_errors_module`` (their package's ``errors``) and define their
    properties as :class:`SimAttribute`; ``_attribute_changed`` is their state-machine hook.
    ``_repeated_capabilities`` maps container names (``markers``) to channel prefixes
    (``marker``) and ``_view_class`` is the class of the views they return (the package's
    ``_SessionBase``, holding the channel-based properties and methods).
    """

    _errors_module: Any = None
    _is_frozen = False
    _repeated_capabilities: ClassVar[Mapping[str, str]] = {}
    _view_class: ClassVar[type | None] = None

    def __init__(self, resource_name: str) -> None:
        self._resource_name = resource_name
        self._values: dict[Any, Any] = {}  # name, or (channel, name) for one channel
        self._lock = threading.RLock()
        self._open = True
        self._root: SimSessionBase = self
        self._channels: list[str] = []
        self._add_containers()

    def _add_containers(self) -> None:
        for name, prefix in self._repeated_capabilities.items():
            object.__setattr__(self, name, SimRepeatedCapabilities(self, prefix, self._channels))

    def _view(self, channels: list[str]) -> SimSessionBase:
        """This session bound to ``channels`` (what ``session.markers[0]`` returns)."""
        cls = self._view_class
        if cls is None:  # pragma: no cover - only sessions with containers make views
            raise TypeError(f"{type(self).__name__} has no repeated capabilities")
        view = object.__new__(cls)
        object.__setattr__(view, "_root", self._root)
        object.__setattr__(view, "_channels", list(channels))
        view._add_containers()
        object.__setattr__(view, "_is_frozen", True)
        return view

    @property
    def _repeated_capability(self) -> str:
        """The channel string of this view ("" for the session itself), as in nimi-python."""
        return ",".join(self._channels)

    def _freeze(self) -> None:
        self._is_frozen = True

    def __setattr__(self, key: str, value: Any) -> None:
        if self._is_frozen and key not in dir(self):
            raise AttributeError(f"'{type(self).__name__}' object has no attribute '{key}'")
        object.__setattr__(self, key, value)

    # -- helpers for subclasses
    def _driver_error(self, code: int, description: str) -> Exception:
        return self._errors_module.DriverError(code, description)

    def _require_open(self) -> None:
        if self._root is not self:
            self._root._require_open()
            return
        if not self._open:
            raise self._driver_error(
                _errors.INVALID_SESSION, "The session handle is not valid (session closed)."
            )

    def _get(self, name: str, channel: str = "") -> Any:
        """A property's value (on ``channel``, else the session-wide one) for the simulator's
        own use: no session checks, no faults."""
        values = self._root._values
        value = values.get(name, getattr(type(self), name).default)
        return values.get((channel.lower(), name), value) if channel else value

    def _attribute_changed(self, name: str, old: Any, new: Any) -> None:
        """Hook run after a property write (default: nothing)."""


class VstSession(SimSessionBase):
    """An NI-RFSA or NI-RFSG session on a simulated VST: the real ``Session`` constructor
    signature, the reservation of the device's ``_kind`` ("rfsa"/"rfsg") side, its identity
    properties, the ``disconnect`` fault at every call, and ``close``.

    Subclasses set up their state in :meth:`_init_state` (before the device is reserved and
    the session frozen) and stop what runs in :meth:`_end` (at close).
    """

    _kind: ClassVar[str] = "?"

    instrument_model = SimAttribute(str, "", read_only=True)
    serial_number = SimAttribute(str, "", read_only=True)

    def __init__(
        self,
        resource_name,
        id_query=False,
        reset_device=False,
        options={},  # noqa: B006 -- the real nirfsa/nirfsg.Session signature, default included
        *,
        grpc_options=None,
    ):
        from sims.ni_sim.device import attached_vst

        super().__init__(resource_name)
        self._device = device = attached_vst(resource_name, self._errors_module.DriverError)
        self._init_state()
        device.attach(self._kind, self, self._driver_error)
        self._values["instrument_model"] = device.model
        self._values["serial_number"] = device.serial_number
        self._freeze()

    def _init_state(self) -> None:
        """The subclass's own state (default: none)."""

    def _end(self) -> None:
        """Stop what the session runs, at close (default: nothing)."""

    def _require_open(self) -> None:
        super()._require_open()
        if self._device.take_fault("disconnect"):
            raise self._driver_error(
                _errors.DEVICE_NOT_PRESENT,
                "The specified device is not present or is not active in the system.",
            )

    def close(self):
        if not self._open:
            return
        try:
            self._end()
        finally:
            self._open = False
            self._device.detach(self._kind, self)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc_value, traceback):
        self.close()
