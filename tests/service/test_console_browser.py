"""The operator console end to end: a real ``herdsman serve`` and Debian's chromium (Playwright).

The page loads and draws the robots moving; Arm, a slider and the e-stop button act on the
emulated robots; the arrow keys drive the herder; Esc is an e-stop; and the e-stop still
works when the page's script fails to load. Screenshots are kept in
``test-artifacts/console/`` (or ``$HERDSMAN_TEST_ARTIFACTS``).

Chromium comes from ``.ci/install-chromium`` (part of the README's test command); without
it this test fails rather than skips, so CI cannot pass without running it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from playwright.sync_api import Browser, Page, sync_playwright

from tests.service.serve_fixtures import TOKEN, wait_for

pytestmark = pytest.mark.timeout(240)

_CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(os.environ.get("HERDSMAN_TEST_ARTIFACTS", "test-artifacts")) / "console"


@dataclass
class Service:
    """A running ``herdsman serve`` process."""

    process: subprocess.Popen[str]
    url: str
    folder: Path

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=10) as answer:
            return json.load(answer)


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    """``herdsman serve turtles_dynamixel --emulate`` on a free port."""
    folder = tmp_path / "run"
    process = subprocess.Popen(
        [
            *(sys.executable, "-m", "herdsman", "serve", "turtles_dynamixel", "--emulate"),
            "--herder",
            *("--http-port", "0", "--out", str(folder), "--token", TOKEN, "--gate-seconds", "2"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        url = ""
        for line in process.stdout:
            found = re.search(r"console\s+(http://[^/]+)/", line)
            if found:
                url = found.group(1)
                break
        assert url, process.stderr.read() if process.stderr else "no console line"
        yield Service(process, url, folder)
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture
def browser() -> Iterator[Browser]:
    """Headless Debian chromium."""
    executable = shutil.which("chromium")
    if executable is None:
        pytest.fail("chromium is missing: run sh .ci/install-chromium (the README's test command)")
    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(
            executable_path=executable, headless=True, args=_CHROMIUM_ARGS
        )
        try:
            yield launched
        finally:
            launched.close()


def _speeds(service: Service) -> list[float]:
    return list(service.get("/api/state")["speed_m_s"])


def _shot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def test_the_console_shows_the_group_and_drives_it(service: Service, browser: Browser) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.goto(f"{service.url}/#token={TOKEN}")
    page.wait_for_selector("#robots tbody tr:nth-child(3)")
    version = int(page.eval_on_selector("#map", "c => c.dataset.version || 0"))
    page.wait_for_function(
        f"document.getElementById('map').dataset.version > {version}", timeout=10_000
    )
    assert page.inner_text("#mode").startswith("disarmed")
    assert "token" not in page.url  # taken out of the address bar
    _shot(page, "disarmed")

    page.click("#arm")
    page.wait_for_selector("#mode.armed", timeout=20_000)
    wait_for(lambda: max(_speeds(service)) > 0.05, timeout_s=30.0, what="robots moving after Arm")
    time.sleep(1.0)  # trails to draw
    _shot(page, "armed")

    herder_x = service.get("/api/state")["characters"][0]["x_m"]
    page.keyboard.down("ArrowRight")
    time.sleep(1.0)
    page.keyboard.up("ArrowRight")
    moved = service.get("/api/state")["characters"][0]["x_m"] - herder_x
    assert moved > 0.1, moved  # the herder drove to +x while the key was held
    _shot(page, "herder")

    page.eval_on_selector(
        "#speed", "e => { e.value = '0.1'; e.dispatchEvent(new Event('change')); }"
    )
    wait_for(
        lambda: service.get("/api/status")["navigation"]["nominal_speed_m_s"] == 0.1,
        timeout_s=30.0,
        what="the slider's speed in force",
    )
    wait_for(
        lambda: all(abs(s - 0.1) < 0.02 for s in _speeds(service)),
        timeout_s=30.0,
        what="robots at the slider's speed",
    )

    page.click("#estop")
    page.wait_for_selector("#mode.emergency_stop", timeout=10_000)
    assert "EMERGENCY STOP latched" in page.inner_text("#estop-status")
    wait_for(
        lambda: max(_speeds(service)) < 0.02, timeout_s=30.0, what="robots stopped by the e-stop"
    )
    _shot(page, "emergency-stop")

    page.click("#rearm")
    page.wait_for_selector("#mode.disarmed", timeout=10_000)
    page.click("#arm")
    page.wait_for_selector("#mode.armed", timeout=20_000)
    page.keyboard.press("Escape")
    page.wait_for_selector("#mode.emergency_stop", timeout=10_000)
    assert service.get("/api/status")["emergency_stop"] == "emergency stop (console)"


def test_the_emergency_stop_works_when_the_page_script_fails(
    service: Service, browser: Browser
) -> None:
    page = browser.new_page()
    page.route("**/console/console.js", lambda route: route.abort())
    page.goto(f"{service.url}/")
    page.click("#estop")
    page.wait_for_function(
        "document.getElementById('estop-status').textContent.includes('latched')",
        timeout=10_000,
    )
    assert service.get("/api/status")["mode"] == "emergency_stop"


def test_sigterm_stops_the_service_and_leaves_a_readable_log(service: Service) -> None:
    wait_for(
        lambda: service.get("/api/status")["loop"]["cycles"] > 20,
        timeout_s=30.0,
        what="loop running",
    )
    service.process.send_signal(signal.SIGTERM)
    assert service.process.wait(timeout=30) == 128 + signal.SIGTERM
    with (service.folder / "telemetry.mcap").open("rb") as stream:
        topics = {channel.topic for _, channel, _ in make_reader(stream).iter_messages()}
    assert {"/herdsman/team", "/herdsman/robots", "/herdsman/events"} <= topics
