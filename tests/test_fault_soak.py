"""Every fault type at once, at a high rate, in both systems (issue 13, item 4's goal).

Each simulator's fault types (signal generators, rotators on a serial line and behind rotctld,
the VST, both USRPs' RX and TX) are injected over a whole dry run, several faults per capture.
The campaign must complete with 0 captures lost or corrupt, and every injected fault must be in
the manifest with the typed error the driver raises for it. Figures are printed (``-s``).

The array bridges' faults (``no_device``, ``pll_unlock``, ``unpowered``, ``corrupt_readback``,
``stuck_bit``) are conditions of the hardware that last until cleared, checked when an array is
opened: open-time faults (see :mod:`acquisition.dry_run`), not part of this soak.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml

from acquisition import session
from acquisition.config import load_config
from acquisition.integrity import INTACT, verify_run
from acquisition.plan import build_plan

# injected fault -> the error type the driver raises for it (what the manifest must show)
SIGGEN = {
    "no_reply": "InstrumentTimeout",
    "garbage": "BadReply",
    "disconnect": "InstrumentDisconnected",
}
ROTATOR = {
    "no_reply": "InstrumentTimeout",
    "garbage": "BadReply",
    "reject": ("CommandRejected", "RotctldError"),  # RotctldError: rotctld's RPRT -9
    "disconnect": "InstrumentDisconnected",
    "stall": "MoveTimeout",
}
VST = {
    "timeout": "InstrumentTimeout",
    "overflow": "StreamError",
    "dropped": "StreamError",
    "disconnect": "InstrumentDisconnected",
}


def _types(want: str | tuple[str, ...]) -> tuple[str, ...]:
    return (want,) if isinstance(want, str) else want


def _spread(pairs: list[tuple[str, str]], slots: list[int]) -> list[dict[str, Any]]:
    """Fault i at capture slots[i % len(slots)]: several faults per capture."""
    return [
        {"instrument": role, "fault": fault, "at_capture": slots[i % len(slots)]}
        for i, (role, fault) in enumerate(pairs)
    ]


def _unmatched(
    expected: list[tuple[str, str, tuple[str, ...]]], records: list[dict[str, Any]]
) -> list[str]:
    """Injected faults (role, fault, acceptable error types) without a fault record of their
    own: each record stands for one injected fault at most."""
    left = Counter((f["error"]["instrument"], f["error"]["type"]) for f in records)
    missing = []
    for role, fault, types in sorted(expected, key=lambda e: len(e[2])):
        hit = next((t for t in types if left[(role, t)] > 0), None)
        if hit is None:
            missing.append(f"{role}:{fault}")
        else:
            left[(role, hit)] -= 1
    return missing


def _soak(
    config: Path, out: Path, expected: list[tuple[str, str, tuple[str, ...]]]
) -> dict[str, Any]:
    run, outcome = session.start(config, out, dry=True, live=False)
    reading = run.manifest.read()
    planned = [c.capture_id for c in build_plan(load_config(config)).captures()]
    report = verify_run(run, planned)
    missing = _unmatched(expected, reading.faults())
    figures = {
        "captures": len(planned),
        "faults_injected": len(expected),
        "fault_records": len(reading.faults()),
        "captures_lost": len(planned) - report.counts()[INTACT],
        "skipped": len(outcome.skipped),
        "injected_but_not_in_manifest": missing,
    }
    print(f"\nfault soak {config.stem}: {figures}")
    assert outcome.interrupted is None
    return figures


@pytest.mark.slow
def test_monostatic_survives_every_fault_type_at_once(small_config, tmp_path: Path) -> None:
    config = small_config(tmp_path, name="soak-mono")
    data = yaml.safe_load(config.read_text())
    data["plan"]["locations"]["count"] = 3  # 9 captures, 3 per location
    data["faults"] = {"max_retries": 8, "on_exhausted": "skip"}
    n = 9
    # scpi_error is met at the next setting: the LOs are set when the cart has moved, so arm it
    # at a location's last capture; stall at the next move, so never at the plan's last capture
    pairs = [(role, f) for role in ("lo_tx", "lo_rx") for f in SIGGEN]
    pairs += [(role, f) for role in ("rotator_tx", "rotator_rx") for f in ROTATOR]
    pairs += [("vst", f) for f in VST]
    faults = _spread(pairs, list(range(n - 1)))
    faults += [
        {"instrument": "lo_tx", "fault": "scpi_error", "at_capture": 2},
        {"instrument": "lo_rx", "fault": "scpi_error", "at_capture": 5},
    ]
    data["simulation"]["inject_faults"] = faults
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    # a refused setting is a CommandRejected; when the refused setting was the RF-off of a
    # connection being given up after a lost link, the driver says RfOffNotConfirmed
    lo = {**SIGGEN, "scpi_error": ("CommandRejected", "RfOffNotConfirmed")}
    table = {"lo": lo, "rotator": ROTATOR, "vst": VST}
    expected = [
        (f["instrument"], f["fault"], _types(table[f["instrument"].split("_")[0]][f["fault"]]))
        for f in faults
    ]
    figures = _soak(config, tmp_path / "run", expected)
    assert figures["captures_lost"] == 0 and figures["skipped"] == 0, figures
    assert figures["injected_but_not_in_manifest"] == [], figures
    assert figures["fault_records"] >= figures["faults_injected"]


USRP_RX = {
    "overflow": "CaptureError",
    "dropped": "CaptureError",
    "late": "CaptureError",
    "timeout": "CaptureError",
    "broken_chain": "CaptureError",
    "alignment": "CaptureError",
}
USRP_TX = {"underflow": "BurstError", "tx_late": "BurstError"}


@pytest.mark.slow
@pytest.mark.parametrize("bs_in_agent", [False, True], ids=["local", "node-agent"])
def test_bistatic_survives_every_fault_type_at_once(
    small_hall_config, tmp_path: Path, bs_in_agent: bool
) -> None:
    config = small_hall_config(tmp_path, name="soak-bi")
    data = yaml.safe_load(config.read_text())
    if bs_in_agent:  # the BS radio and bridge in a node agent: its faults come back over ZMQ
        data["instruments"]["bs_agent"] = "tcp://127.0.0.1:5555"
    data["faults"] = {"max_retries": 8, "on_exhausted": "skip"}
    points = [[3.267 + 0.8 * k, 3.090] for k in range(4)]  # 4 points x 2 orientations
    data["plan"]["ue_tracks"] = [{"name": "a", "points_m": points}]
    # one fault per instrument per capture (a radio's faults met in one capture make one
    # error); the BS's TX faults where the UE's capture is clean, since the BS burst's report
    # is read and dropped when the UE capture has failed already
    faults = [{"instrument": "ue_usrp", "fault": f, "at_capture": i} for i, f in enumerate(USRP_RX)]
    faults += [
        {"instrument": "bs_usrp", "fault": f, "at_capture": 6 + i} for i, f in enumerate(USRP_TX)
    ]
    for role, first in (("bs_rotator", 0), ("ue_rotator", 2)):
        faults += [
            {"instrument": role, "fault": f, "at_capture": first + i} for i, f in enumerate(ROTATOR)
        ]
    data["simulation"]["inject_faults"] = faults
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    table = {"ue_usrp": USRP_RX, "bs_usrp": USRP_TX}
    expected = [
        (f["instrument"], f["fault"], _types(table.get(f["instrument"], ROTATOR)[f["fault"]]))
        for f in faults
    ]
    figures = _soak(config, tmp_path / "run", expected)
    assert figures["captures_lost"] == 0 and figures["skipped"] == 0, figures
    assert figures["injected_but_not_in_manifest"] == [], figures
