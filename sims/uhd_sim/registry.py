"""Which simulated USRP answers to which device args.

The real constructor is ``MultiUSRP(args: str)``: nothing but the device args reaches the
device. So a dry run (or a test) registers each simulated radio here first, under the args
or serial the campaign config names, with the world node it stands on; ``MultiUSRP(args)``
then finds it exactly as UHD finds a radio on the network, and the driver code is unchanged.
"""

from __future__ import annotations

import threading
from typing import Any

from sims.uhd_sim.device import SimulatedUsrpDevice, describe, matches

__all__ = ["clear_registry", "find_device", "register_device", "registered_devices"]

_devices: list[SimulatedUsrpDevice] = []
_lock = threading.Lock()


def register_device(args_or_serial: str, **device: Any) -> SimulatedUsrpDevice:
    """Put a simulated USRP on world node ``node``, reachable as ``MultiUSRP(args)``.

    ``args_or_serial`` is device args (``"addr=192.168.40.2"``; every pair must appear in the
    args the driver opens) or a bare serial/name. ``device`` are the keyword arguments of
    :class:`SimulatedUsrpDevice`: ``world`` and ``node`` (required), ``rf_offset_hz`` the
    mmWave LO module's shift (RF = IF + offset), ``pin_map`` wiring the node's phased array to
    GPIO bank FP0 (a :class:`GpioPinMap` or the campaign config's pin map), ``faults``
    pre-arming faults (``{"overflow": 1}``), and the hardware parameters (gain model, master
    clock, ...); the serial is the bare name, if that is what was given.
    Registering the same key again replaces the earlier device.
    """
    if not isinstance(args_or_serial, str) or not args_or_serial.strip():
        raise ValueError(
            f"device args or serial must be a non-empty string, got {args_or_serial!r}"
        )
    key = args_or_serial.strip()
    usrp = SimulatedUsrpDevice(key, serial=None if "=" in key else key, **device)
    with _lock:
        _devices[:] = [d for d in _devices if d.key != key]
        _devices.append(usrp)
    return usrp


def find_device(args: str) -> SimulatedUsrpDevice:
    """The registered device that answers to ``args`` (UHD's device discovery).

    Raises ``RuntimeError("LookupError: KeyError: No devices found ...")`` as UHD does when
    nothing answers, naming the registered devices.
    """
    with _lock:
        found = [d for d in _devices if matches(d.key, args)]
        known = describe(_devices)
    if not found:
        raise RuntimeError(
            f"LookupError: KeyError: No devices found for ----->\n{args or 'Empty Device Address'}"
            f"\n(simulated devices registered: {known})"
        )
    return found[-1]


def registered_devices() -> list[SimulatedUsrpDevice]:
    with _lock:
        return list(_devices)


def clear_registry() -> None:
    """Forget every registered device (tests call this between cases)."""
    with _lock:
        _devices.clear()
