"""Simulated NI VST: drop-in ``nirfsa`` / ``nirfsg`` modules over the simulated world.

The VST driver takes its NI packages as arguments, so a dry run hands it these instead of
the real ones and runs the driver's code unchanged (ARCHITECTURE.md, "The simulation principle")::

    from sims import ni_sim
    vst_sim = ni_sim.register_vst(
        "PXI1Slot2", world=world, tx_node="tx", rx_node="rx",
        tx_lo=ni_sim.lo_from_mxg(mxg_tx), rx_lo=ni_sim.lo_from_mxg(mxg_rx),
    )
    vst = NiVst("PXI1Slot2", max_power_dbm=10.0,
                nirfsa_module=ni_sim.nirfsa, nirfsg_module=ni_sim.nirfsg)
    vst_sim.inject("timeout")          # the next fetch times out

Modules: :mod:`~sims.ni_sim.nirfsa` and :mod:`~sims.ni_sim.nirfsg` (the sessions, enums and
errors), :mod:`~sims.ni_sim.device` (the simulated instrument: mixers, scaling, faults, and
the registry keyed by resource name).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sims.ni_sim import nirfsa, nirfsg
from sims.ni_sim.device import (
    FAULTS,
    SimulatedVst,
    find_vst,
    register_vst,
    registered_resources,
    unregister_vst,
)

__all__ = [
    "FAULTS",
    "SimulatedVst",
    "find_vst",
    "lo_from_mxg",
    "nirfsa",
    "nirfsg",
    "register_vst",
    "registered_resources",
    "unregister_vst",
]


def lo_from_mxg(mxg: Any) -> Callable[[], tuple[float, bool]]:
    """An LO callable reading a simulated MXG's live state (``sims.siggen_sim.SimulatedMXG``:
    ``state.frequency_hz`` and ``state.rf_on``), for ``register_vst(tx_lo=..., rx_lo=...)``."""

    def lo() -> tuple[float, bool]:
        state = mxg.state
        return float(state.frequency_hz), bool(state.rf_on)

    return lo
