"""The lifecycle base every driver shares: one RF-off registry, close makes safe, snapshots.

A minimal driver of each kind (one that radiates, one that does not) stands in for the real
ones, whose own tests (test_siggen, test_ni_vst, test_smb100b) run the same base end to end.
"""

from __future__ import annotations

from typing import Any

import pytest

from instruments import base
from instruments.base import (
    Instrument,
    InstrumentDisconnected,
    RfOffNotConfirmed,
    make_all_rf_sources_safe,
)


class Source(Instrument):
    """A radiating instrument whose RF-off can be made to fail."""

    radiates = True

    def __init__(self, name: str, *, fail_off: bool = False):
        self.rf_on = True
        self.fail_off = fail_off
        self.released = False
        super().__init__(name=name, resource=f"sim::{name}")

    def identify(self) -> str:
        if self.fail_off:
            raise InstrumentDisconnected("link lost", instrument=self.name, command="*IDN?")
        return f"source {self.name}"

    def settings(self) -> dict[str, Any]:
        return {"rf_on": self.rf_on}

    def _make_safe(self) -> None:
        if self.fail_off:
            self.rf_state_unknown = True
            raise RfOffNotConfirmed("RF may still be ON", instrument=self.name)
        self.rf_on = False
        self.rf_state_unknown = False

    def _release(self) -> None:
        self.released = True


class Mount(Instrument):
    """An instrument that does not radiate: never in the RF-off registry."""

    def identify(self) -> str:
        return "mount"


def test_a_radiating_instrument_left_open_is_made_safe_by_the_registry() -> None:
    src = Source("lo")
    assert src in base._RF_SOURCES
    assert make_all_rf_sources_safe() == []
    assert src.closed and not src.rf_on and src.released
    assert src not in base._RF_SOURCES


def test_an_unconfirmed_rf_off_stays_registered_and_is_reported() -> None:
    src = Source("stuck", fail_off=True)
    with pytest.raises(RfOffNotConfirmed):
        src.close()
    assert src.closed and src.released and src in base._RF_SOURCES
    assert make_all_rf_sources_safe() == ["stuck"]  # no way to reconnect: still unknown
    src.rf_state_unknown = False  # confirmed by hand
    assert make_all_rf_sources_safe() == []
    assert src not in base._RF_SOURCES


def test_a_non_radiating_instrument_is_not_tracked_and_closes_once() -> None:
    mount = Mount(name="rotator_tx", resource="/dev/ttySIM")
    assert mount not in base._RF_SOURCES
    with mount:
        pass
    assert mount.closed
    mount.close()  # safe to call twice
    with pytest.raises(InstrumentDisconnected, match="closed"):
        mount.make_safe()


def test_a_snapshot_records_a_failed_read_instead_of_raising() -> None:
    good, bad = Source("lo_tx"), Source("lo_rx", fail_off=True)
    snap = good.snapshot()
    assert snap["identity"] == "source lo_tx" and snap["settings"] == {"rf_on": True}
    assert snap["driver"].endswith("Source") and snap["resource"] == "sim::lo_tx"
    failed = bad.snapshot()
    assert failed["identity"] is None and failed["settings"] == {"rf_on": True}
    assert failed["errors"][0]["type"] == "InstrumentDisconnected"
    good.close()
    bad.fail_off = False
    bad.close()
    assert not base._RF_SOURCES & {good, bad}


def test_keyboard_interrupt_keeps_propagating_with_the_rf_failure_noted() -> None:
    src = Source("lo", fail_off=True)
    with pytest.raises(KeyboardInterrupt) as info, src:
        raise KeyboardInterrupt
    assert any("RF may still be ON" in note for note in info.value.__notes__)
    src.rf_state_unknown = False
    assert make_all_rf_sources_safe() == []
