"""Builders the test modules share: small dry-run configs, a run's capture bytes, a free port,
a dry run with injected faults.

``conftest.py`` offers each as a fixture; helpers that are not tests import them from here
(test modules never import each other).
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]


def corridor_config(
    tmp_path: Path, *, faults: list[dict] | None = None, name: str = "small"
) -> Path:
    """The corridor dry run cut to 2 locations x 3 directions (6 captures)."""
    data = yaml.safe_load((ROOT / "configs" / "corridor_dry_run.yaml").read_text())
    data["name"] = name
    data["scenario"] = "tampere_corridor"
    data["plan"]["locations"] = {"start_m": [40.0, 1.0], "step_m": [1.0, 0.0], "count": 2}
    data["plan"]["scan"] = {"start_deg": -10.0, "stop_deg": 10.0, "step_deg": 10.0}
    data["simulation"]["inject_faults"] = faults or []
    data["simulation"]["channel"] = "image"  # the runner is under test, not the channel
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def hall_config(
    tmp_path: Path, *, faults: list[dict] | None = None, name: str = "hall-small", **instruments
) -> Path:
    """The hall SLAM dry run cut to 2 UE points x 2 orientation pairs (4 captures).

    Pair 0 (UE -45 deg, BS 135 deg) faces both arrays' broadsides roughly along the LOS (Table
    I's O4 at points 1-25); pair 1 (45, 225) puts the LOS near endfire. The BS rotator slews
    faster than in the lab config so that the test spends its time on the radio, not the mount.
    """
    data = yaml.safe_load((ROOT / "configs" / "hall_slam_dry_run.yaml").read_text())
    data["name"] = name
    data["plan"]["ue_tracks"] = [{"name": "a", "points_m": [[3.267, 3.090], [4.067, 3.090]]}]
    data["plan"]["orientations"] = [
        {"ue_deg": -45.0, "bs_deg": 135.0},
        {"ue_deg": 45.0, "bs_deg": 225.0},
    ]
    data["instruments"]["bs_rotator"]["slew_deg_s"] = 30.0
    data["instruments"].update(instruments)
    data["simulation"]["inject_faults"] = faults or []
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def capture_data_bytes(run: Path) -> dict[str, bytes]:
    """Every capture's data file of a run directory, by capture id."""
    return {p.stem: p.read_bytes() for p in sorted((run / "captures").glob("*.sigmf-data"))}


def uninterrupted_capture_bytes(config: Path, tmp_path: Path) -> dict[str, bytes]:
    """The capture data files of one uninterrupted dry run of ``config`` (in
    ``tmp_path / "reference"``): what a killed and resumed run must reproduce byte for byte."""
    from acquisition import session

    reference, _ = session.start(config, tmp_path / "reference", dry=True, live=False)
    return capture_data_bytes(reference.path)


def assert_resumed_run_equals(run: Path, expected: dict[str, bytes]) -> None:
    """Check that ``run`` holds exactly the ``expected`` capture bytes and that its
    manifest's run events start, resume at least once and finish."""
    from acquisition.run_dir import Manifest

    got = capture_data_bytes(run)
    assert got.keys() == expected.keys()
    for cid in expected:
        assert got[cid] == expected[cid], f"{cid} differs from the uninterrupted run"
    events = [r["event"] for r in Manifest(run / "manifest.jsonl").read().of_type("run")]
    assert events[0] == "start" and events[-1] == "finished" and "resume" in events


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def count_rotator_queries(monkeypatch: Any) -> list[str]:
    """From now on (``monkeypatch``: pytest's), every azimuth query any rotator driver makes
    appends that rotator's name to the returned list."""
    from instruments.rotator import Rotator

    asked: list[str] = []
    original = Rotator.azimuth_deg.fget

    def counting(self: Rotator) -> float:
        asked.append(self.name)
        return original(self)

    monkeypatch.setattr(Rotator, "azimuth_deg", property(counting))
    return asked


def faulted_dry_run(config: Path, run_path: Path, n_captures: int) -> list[dict[str, Any]]:
    """The fault records of a dry run of ``config`` (with injected faults), after checking that
    every fault was retried and the run finished all ``n_captures`` captures, none skipped,
    each verified (size and sha512)."""
    from acquisition import session
    from acquisition.recorder import verify_capture

    run, outcome = session.start(config, run_path, dry=True, live=False)
    assert outcome.interrupted is None and not outcome.skipped
    reading = run.manifest.read()
    assert len(reading.completed_captures()) == n_captures
    assert all(verify_capture(run.captures, cid) for cid in reading.completed_captures())
    faults = reading.faults()
    assert all(f["action"] == "retry" for f in faults)
    return faults


def detection_at(
    ue_xy: tuple[float, float],
    heading_deg: float,
    range_m: float,
    global_deg: float,
    *,
    rss_db: float = -60.0,
    amplitude: complex = 1.0,
) -> Any:
    """A processing.detection.Detection at ``range_m`` and global angle ``global_deg`` seen
    from a cart at ``ue_xy`` heading ``heading_deg`` (x, y by eq. (4)); no chart cell."""
    import math

    from processing.detection import Detection
    from processing.range_angle import cells_to_xy

    x, y = cells_to_xy(range_m, global_deg - heading_deg, ue_xy, heading_deg)
    return Detection(
        range_m=float(range_m),
        angle_deg=float(global_deg - heading_deg),
        global_angle_deg=float(global_deg),
        x=float(x),
        y=float(y),
        rss_db=float(rss_db),
        snr_db=math.nan,
        range_index=0,
        angle_index=0,
        amplitude=complex(amplitude),
    )
