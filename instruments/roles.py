"""The roles an instrument fills in a campaign, as small typed interfaces.

In the style of Bluesky's ``protocols.py`` (``Movable``, ``Readable``, ``Stoppable``) and
PyMeasure's ``RFSignalGenerator``: each role is a :class:`typing.Protocol` naming only what the
executors use, so they depend on the role, not on a model, and any driver (or simulator-backed
test double) that has these members fills it. The registry (:mod:`instruments.catalog`) says
which role each driver fills; drivers of one role take the same constructor arguments:

=====================  =========================================================================
role                   constructor
=====================  =========================================================================
``signal_generator``   ``cls(resource, *, visa_library, max_power_dbm, name, timeout_s)``
``rotator``            ``cls(port, *, limits_deg, name, clock, [poll_interval_s],
                       **cls.link_options(cfg))``
=====================  =========================================================================

Every role also has the lifecycle of :class:`instruments.base.Instrument` (:class:`Lifecycle`):
``name``, ``identify()``, ``snapshot()``, ``make_safe()``, ``close()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Lifecycle(Protocol):
    """What every instrument has (``instruments.base.Instrument``)."""

    name: str

    def identify(self) -> str: ...

    def snapshot(self) -> dict[str, Any]: ...

    def make_safe(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class SignalGenerator(Lifecycle, Protocol):
    """A CW source with a hard power limit (the monostatic LOs).

    Reading an attribute queries the instrument; assigning it sets the instrument (validated,
    the power against ``max_power_dbm`` before anything is sent).
    """

    frequency_hz: float
    power_dbm: float
    rf_enabled: bool

    @property
    def max_power_dbm(self) -> float: ...

    def use_external_reference(self, external: bool) -> None: ...


@runtime_checkable
class Positioner(Lifecycle, Protocol):
    """An azimuth rotator (Bluesky's ``Movable`` + ``Stoppable`` + a readable position)."""

    @property
    def azimuth_deg(self) -> float: ...

    @property
    def limits_deg(self) -> tuple[float, float]: ...

    def move_to(
        self,
        azimuth_deg: float,
        *,
        wait: bool = True,
        tolerance_deg: float = 0.5,
        timeout_s: float = 60.0,
    ) -> None: ...

    def wait_until_arrived(
        self, *, tolerance_deg: float = 0.5, timeout_s: float = 60.0
    ) -> None: ...

    def stop(self) -> None: ...


@runtime_checkable
class Transceiver(Lifecycle, Protocol):
    """A radio that loops a waveform out and captures records in (the monostatic VST)."""

    def configure_generation(
        self, if_hz: float, power_dbm: float, iq_rate_hz: float, waveform: np.ndarray
    ) -> Any: ...

    def start_generation(self) -> None: ...

    def stop_generation(self) -> None: ...

    def configure_acquisition(
        self, if_hz: float, reference_level_dbm: float, iq_rate_hz: float, n_samples: int
    ) -> Any: ...

    def acquire(self, out: np.ndarray, *, triggered: bool | None = None) -> Any: ...


@runtime_checkable
class SdrRadio(Lifecycle, Protocol):
    """A timed-command SDR (the bistatic USRPs): tune, gains, rates, a shared timebase, timed
    bursts and captures, and the GPIO words that switch a phased array's beams."""

    def tune_rx(self, freq_hz: float, *, lo_offset_hz: float | None = None) -> float: ...

    def tune_tx(self, freq_hz: float, *, lo_offset_hz: float | None = None) -> float: ...

    def set_rx_gain(self, gain_db: float) -> float: ...

    def set_tx_gain(self, gain_db: float) -> float: ...

    def set_rx_rate(self, rate_hz: float) -> float: ...

    def set_tx_rate(self, rate_hz: float) -> float: ...

    def time_now_s(self) -> float: ...

    def set_time_next_pps(self, t_s: float) -> None: ...

    def capture(self, *args: Any, **kwargs: Any) -> Any: ...

    def transmit_burst(self, *args: Any, **kwargs: Any) -> Any: ...

    def schedule_gpio_words(self, *args: Any, **kwargs: Any) -> Any: ...


@runtime_checkable
class BeamSwitch(Lifecycle, Protocol):
    """A phased array whose beams are switched on a radio's timed GPIO (the bistatic arrays)."""

    def schedule_beams(self, usrp: Any, events: Sequence[Any], *, tx: bool) -> Any: ...
