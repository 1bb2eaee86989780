"""The live monitor page in a real headless browser during a dry run.

Debian's ``chromium`` driven through its own ``chromium-driver`` (WebDriver, by selenium; no
browser download: both come from apt, see ``.ci/setup``). ``dry-run --monitor`` serves the
page from a child process; the browser must see the progress advance, the LOs' RF on and then
off, the fault the config injects in the log, and a location's range-angle charts. The
screenshot is written under pytest's tmp dir (its path is printed).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from test_monitor import monitor_config

webdriver = pytest.importorskip("selenium.webdriver")

ROOT = Path(__file__).resolve().parents[1]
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
};
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser():  # type: ignore[no-untyped-def]
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for arg in CHROMIUM_ARGS:
        options.add_argument(arg)
    return webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)


def test_the_page_follows_a_dry_run(tmp_path: Path) -> None:
    config = monitor_config(tmp_path, locations=3, directions=2, name="browser")
    driver = _browser()  # started first: the campaign must not finish before the page loads
    port = _free_port()
    proc = subprocess.Popen(
        [
            *(sys.executable, str(ROOT / "run_campaign.py"), "dry-run", str(config)),
            *("--out", str(tmp_path / "run"), "--no-process", "--monitor"),
            *("--http", f"127.0.0.1:{port}"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
    )
    lines: list[str] = []
    url_ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("monitor: http"):
                url_ready.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        assert url_ready.wait(60), "".join(lines)
        url = next(x for x in lines if x.startswith("monitor: http")).split()[1]
        driver.get(url)

        progress_seen: list[str] = []
        rf_seen: set[str] = set()
        seen: dict = {}
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            seen = driver.execute_script(PAGE_READING)  # one reading of the page, atomically
            if not progress_seen or progress_seen[-1] != seen["progress"]:
                progress_seen.append(seen["progress"])
            rf_seen.add(seen["lo_tx_rf"])
            if seen["chart"] and seen["status"] == "finished" and "RF off" in rf_seen:
                break
            time.sleep(0.1)
        faults = seen["faults"]
        shot = tmp_path / "monitor.png"
        driver.save_screenshot(str(shot))
        print(f"monitor screenshot: {shot}")
    finally:
        driver.quit()
        try:
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()

    assert proc.returncode == 0, "".join(lines)
    done = [int(p.split("/")[0]) for p in progress_seen if "/" in p]
    assert done == sorted(done) and len(set(done)) >= 2, progress_seen  # it advanced
    assert progress_seen[-1].startswith("6 / 6"), progress_seen
    assert {"RF on", "RF off"} <= rf_seen, rf_seen  # on while measuring, off once safe
    assert "lo_tx" in faults and "InstrumentTimeout" in faults and "recovered" in faults, faults
    assert seen["chart"], "no range-angle chart image on the page"
    assert "location" in seen["chart_alt"]
    assert shot.stat().st_size > 10_000
