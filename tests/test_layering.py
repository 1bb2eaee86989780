"""The import direction of ARCHITECTURE.md: a lab run and processing never import ``sims``.

The scenario format lives in ``acquisition.scenario`` and the driver registry names simulators
as strings, so preparing a lab config, opening the lab module and reading a floor plan load no
simulator; only the dry-run swap does. Checked in a fresh interpreter (``sys.modules``).
"""

from __future__ import annotations

import subprocess
import sys

from builders import ROOT

SCRIPT = """
import sys
import acquisition.lab, acquisition.session, processing.monostatic, processing.bistatic
from acquisition.preflight import prepare
from instruments.catalog import DRIVERS
from processing.floorplan import load_floor_plan
prepare("configs/lab_monostatic_template.yaml")
load_floor_plan("sims/scenarios/tampere_corridor.yaml")
[d.load() for d in DRIVERS.values() if d.kind in ("signal_generator", "rotator")]
print(sorted(m for m in sys.modules if m == "sims" or m.startswith("sims.")))
import acquisition.dry_run
print("sims.world" in sys.modules)
"""


def test_a_lab_run_and_processing_import_no_simulator() -> None:
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    lab_modules, dry_run_loads_sims = result.stdout.split("\n")[:2]
    assert lab_modules == "[]"
    assert dry_run_loads_sims == "True"  # the swap itself does import them
