"""What every simulator checks when a test or a dry run arms a fault: a known name, a count.

The simulators each model their own faults (:data:`sims.rotator_sim.FAULTS`,
:data:`sims.scpi_instrument.FAULTS`, :data:`sims.uhd_sim.device.FAULTS`,
:data:`sims.ni_sim.device.FAULTS`); arming one is checked the same way in all of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["check_fault"]


def check_fault(fault: Any, count: Any, known: Sequence[str], device: str = "") -> None:
    """Raise ``ValueError`` unless ``fault`` is one of ``known`` and ``count`` is a positive
    integer (bools refused); ``device`` (e.g. ``"USRP"``) is named in the message."""
    if fault not in known:
        what = f"{device} fault" if device else "fault"
        raise ValueError(f"unknown {what} {fault!r}; expected one of {', '.join(known)}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"fault count must be a positive integer, got {count!r}")
