"""End to end over scenes of the suite: dry runs on simulated instruments, then processing.

Figures of the processing are asserted over several scenes of ``sims.scene_suite`` (the first
three of the shipped seed list, full-circle scans, the image backend), not on one scene: the
median over the scenes of GOSPA(IMM smoothed) / GOSPA(ISTA), and the false points summed over
them (truth: the dry run's physics truth, ``truth/targets.jsonl``). Each dry run is 6
locations x 36 directions.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from acquisition import session
from acquisition.recorder import verify_capture
from processing.detection import detections_to_rows
from processing.monostatic import map_by_tracking, plan_run, process_location, process_run
from sims.scene_suite import MONOSTATIC_SEEDS, scene

SCENES = MONOSTATIC_SEEDS[:3]


def test_each_stage_runs_alone_and_gives_what_the_pipeline_wrote(tmp_path: Path) -> None:
    """The runner tests' small corridor (2 locations x 3 directions, coarse charts): the
    plan's per-location jobs run alone by process_location give detections.csv's rows, and the
    tracking stage over them the pipeline's track counts."""
    import builders
    import yaml

    config = builders.corridor_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    data["processing"].update({"range_cells": 131, "angle_cells": 41})
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    run, _ = session.start(config, tmp_path / "run", dry=True, live=False)
    metrics = process_run(run.path, workers=1, figures=False)
    plan = plan_run(run.path)
    assert [j.location for j in plan.parts] == [0, 1]
    assert all(len(j.capture_ids) == 3 for j in plan.parts)
    scans = [process_location(job).scan for job in plan.parts]
    with open(run.path / "processed" / "detections.csv", newline="") as f:
        written = list(csv.DictReader(f))
    rows = [r for s in scans for r in detections_to_rows(s.location, s.detections)]
    assert [{k: str(v) for k, v in r.items()} for r in rows] == written
    tracking = map_by_tracking(scans, plan.campaign.processing)
    assert len(tracking.tracker.histories) == metrics["tracks"]
    assert len(tracking.smoothed) == metrics["smoothed_points"]


@pytest.fixture(scope="module")
def suite_runs(tmp_path_factory) -> list[tuple[Path, dict]]:
    base = tmp_path_factory.mktemp("suite")
    out = []
    for k, seed in enumerate(SCENES):
        sc = scene("monostatic", seed)
        config = sc.write(base / "scenes", "image")
        run, outcome = session.start(config, base / sc.name, dry=True, live=False)
        assert not outcome.skipped and outcome.interrupted is None
        out.append((run.path, process_run(run.path, workers=2, figures=k == 0)))
    return out


@pytest.mark.slow
def test_suite_dry_runs_capture_and_write_every_output(suite_runs) -> None:
    run, metrics = suite_runs[0]
    metas = sorted((run / "captures").glob("*.sigmf-meta"))
    assert len(metas) == len(metrics["locations"]) * 36
    assert all(verify_capture(run / "captures", m.name.removesuffix(".sigmf-meta")) for m in metas)
    with open(run / "processed" / "detections.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["location", "range_m", "angle_deg", "x", "y", "rss_db"]
    with open(run / "processed" / "scatterers.csv") as f:
        methods = {r["method"] for r in csv.DictReader(f)}
    assert methods == {"ista", "grid", "imm_filtered", "imm_smoothed"}
    for name in ("maps.png", "gospa.png"):
        assert (run / "processed" / "figures" / name).stat().st_size > 10_000
    assert metrics["gospa"]["c_m"] == 1.0 and metrics["gospa"]["p"] == 2.0
    json.dumps(metrics)  # metrics.json content is plain JSON


@pytest.mark.slow
def test_tracking_and_smoothing_improve_on_the_ista_detections_over_the_suite(
    suite_runs,
) -> None:
    """Over the scenes, the smoothed map's point targets score better than the ISTA detections
    at the median (measured 0.78: ratios 0.62, 0.99, 0.78 on these three scenes) and hold
    fewer false points
    than the ISTA map in every scene (what confirmation, deletion and the reliability test
    remove); every scene's tracker confirmed some tracks and left tentative ones out."""
    ratios = [m["gospa_smoothed_over_ista"] for _, m in suite_runs]
    assert float(np.median(ratios)) < 0.9
    for _, m in suite_runs:
        assert m["gospa_imm_smoothed"]["false"] < m["gospa_ista"]["false"]
        assert 0 < m["confirmed_tracks"] < m["tracks"]
        assert m["smoothed_points"] > 0
