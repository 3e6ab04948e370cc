"""Headless Chromium on the report, as a person opens it: the flags, the start, and the wait for a viewer.

Shared by the client tests (`tests/test_clients.py`) and the README's picture (`scripts/screenshot_report.py`).
Headless with no GPU, WebGL runs on SwiftShader; the networking flags keep Chromium from reaching out at
start (nothing may be fetched, and the page must not need it). Debian's chromium and chromium-driver,
driven through selenium (the `test` extra), imported only when a browser starts.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
)
LOAD_TIMEOUT_S = 90


def missing_tools() -> list[str]:
    """The browser's executables this machine lacks (scripts/setup.sh installs them)."""
    return [tool for tool in (CHROMIUM, CHROMEDRIVER) if not Path(tool).is_file()]


@contextlib.contextmanager
def chromium(*extra_flags: str, browser_log: bool = False):
    """A headless Chromium driver with a fresh profile, closed and its profile removed on exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="tritex-chromium-")
    for flag in (*CHROMIUM_FLAGS, *extra_flags, f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    if browser_log:
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_loaded(driver, viewer, timeout_s: float = LOAD_TIMEOUT_S) -> str:
    """A `<model-viewer>`'s final state: "loaded", "error", or "timeout" after `timeout_s`."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        state = viewer.get_attribute("data-state")
        if state in ("loaded", "error"):
            return state
        time.sleep(0.2)
    return "timeout"
