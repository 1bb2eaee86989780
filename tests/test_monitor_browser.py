"""The live monitor page in a real headless browser during a dry run and its resume.

Debian's ``chromium`` driven through its own ``chromium-driver`` (WebDriver, by selenium; no
browser download: both come from apt, see ``.ci/setup``). ``run_campaign.py monitor --connect``
serves the page of a dry run's event stream from a child process, and the dry run starts once
the page follows it (on the virtual lab clock it takes seconds); the browser must see the
progress advance, the LOs' RF on and then off, the fault the config injects in the log, and a
location's range-angle charts. Then the last two locations' recordings are lost and ``resume
--monitor`` (the same code path as ``dry-run --monitor``) measures them again: the same browser
sees the live page of the resumed session finish. The screenshots are written under pytest's
tmp dir (the path is printed).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from builders import ROOT
from test_monitor import monitor_config

from acquisition import session
from acquisition.config import load_config
from acquisition.monitor.publisher import EventPublisher
from acquisition.plan import build_plan

webdriver = pytest.importorskip("selenium.webdriver")

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path(shutil.which("chromedriver") or "/usr/bin/chromedriver")
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1300,2200",
)

pytestmark = pytest.mark.skipif(
    not (CHROMIUM.is_file() and CHROMEDRIVER.exists()),
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)",
)


PAGE_READING = """
const $ = (id) => document.getElementById(id);
const rf = document.querySelector("#instruments tr[data-role='lo_tx'] .rf");
const chart = $("chart");
return {
  progress: $("progress-text").textContent,
  status: $("status").textContent,
  lo_tx_rf: rf ? rf.textContent : "",
  faults: $("faults").textContent,
  chart: chart.complete && chart.naturalWidth > 0 && !!chart.getAttribute("src"),
  chart_alt: chart.alt,
  connection: $("connection").textContent,
  title: $("title").textContent,
  power: $("power").textContent,
};
"""


def _browser():  # type: ignore[no-untyped-def]
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in CHROMIUM_ARGS:
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)


class _Command:
    """``run_campaign.py ARGS`` in a child process; :attr:`url` once its monitor page is up."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run_campaign.py"), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=ROOT,
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("monitor: http"):
                self._ready.set()

    @property
    def url(self) -> str:
        assert self._ready.wait(60), "".join(self.lines)
        return next(x for x in self.lines if x.startswith("monitor: http")).split()[1]

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def finish(self) -> int:
        try:
            self.proc.wait(timeout=180)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        return self.proc.returncode

    @property
    def output(self) -> str:
        return "".join(self.lines)


def _watch(driver, until, timeout_s: float = 90) -> list[dict]:  # type: ignore[no-untyped-def]
    """Readings of the page every 0.1 s until ``until(readings)`` or the timeout."""
    readings: list[dict] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readings.append(driver.execute_script(PAGE_READING))  # one reading, atomically
        if until(readings):
            break
        time.sleep(0.1)
    return readings


def test_the_page_follows_a_dry_run_and_its_resume(tmp_path: Path) -> None:
    config = monitor_config(tmp_path, locations=3, directions=2, name="browser")
    run = tmp_path / "run"
    driver = _browser()
    # port 0: each command's server binds a free port itself and prints its URL (a port
    # picked here and bound later by the child can be taken in between: CI saw EADDRINUSE)
    http = ("--http", "127.0.0.1:0")
    outcome: list = []

    def finished(readings: list[dict]) -> bool:
        rf = {r["lo_tx_rf"] for r in readings}
        last = readings[-1]
        return last["chart"] and last["status"] == "finished" and "RF off" in rf

    try:
        # on the lab's virtual clock a dry run takes seconds: the campaign starts once the page
        # (run_campaign.py monitor --connect, on this publisher) follows the stream
        with EventPublisher() as publisher:
            page = _Command("monitor", "--connect", publisher.endpoint, *http)
            try:
                driver.get(page.url)
                _watch(driver, lambda r: r[-1]["connection"] == "live", 60)
                campaign = threading.Thread(
                    target=lambda: outcome.append(
                        session.start(config, run, dry=True, live=False, observer=publisher)
                    ),
                    daemon=True,
                )
                campaign.start()
                readings = _watch(driver, finished)
                campaign.join(timeout=120)
                shot = tmp_path / "monitor.png"
                driver.save_screenshot(str(shot))
                print(f"monitor screenshot: {shot}")
            finally:
                page.stop()
        assert outcome and not outcome[0][1].skipped, outcome

        # the last two locations' recordings lost: resume measures them again, on a live page
        for path in sorted((run / "captures").glob("*.sigmf-*"))[-8:]:
            path.unlink()
        command = _Command("resume", str(run), "--monitor", *http)  # processing after it, too
        driver.get(command.url)
        last_id = build_plan(load_config(config)).capture_ids()[-1]
        resumed = _watch(
            driver,
            lambda r: (
                r[-1]["status"] == "finished"
                and r[-1]["connection"] == "live"
                and last_id in r[-1]["power"]  # the last capture's summary is in
            ),
        )
        resume_shot = tmp_path / "monitor_resume.png"
        driver.save_screenshot(str(resume_shot))
        assert command.finish() == 0, command.output
    finally:
        driver.quit()

    progress = [r["progress"] for r in readings]
    done = [int(p.split("/")[0]) for p in progress if "/" in p]
    assert done == sorted(done) and len(set(done)) >= 2, progress  # it advanced
    assert progress[-1].startswith("6 / 6"), progress
    rf_seen = {r["lo_tx_rf"] for r in readings}
    assert {"RF on", "RF off"} <= rf_seen, rf_seen  # on while measuring, off once safe
    faults = readings[-1]["faults"]
    assert "lo_tx" in faults and "InstrumentTimeout" in faults and "recovered" in faults, faults
    assert readings[-1]["chart"], "no range-angle chart image on the page"
    assert "location" in readings[-1]["chart_alt"]
    assert shot.stat().st_size > 10_000

    last = resumed[-1]
    assert last["status"] == "finished" and last["connection"] == "live", last
    assert last["progress"].startswith("6 / 6"), last
    assert last["title"].startswith("browser"), last
    lines = (run / "manifest.jsonl").read_text().splitlines()
    captured = [r["capture_id"] for r in map(json.loads, lines) if r["type"] == "capture"]
    assert captured[-4:] == build_plan(load_config(config)).capture_ids()[-4:]  # measured again
    assert last_id in last["power"], (last, captured)  # the resumed session's last capture
    assert last["lo_tx_rf"] == "RF off"
