"""Shared test configuration: the ``vcan`` marker skips, with its reason, without SocketCAN; the
``browser`` marker skips, with its reason, without Debian's chromium and chromium-driver (the
``chromium`` fixture below is their headless browser, driven by Selenium)."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from typing import Any

import pytest

# Debian's packages (`make browser` installs them as root): never a browser or driver that
# selenium-manager would download.
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


@cache
def vcan_unavailable_reason(channel: str = "vcan0") -> str | None:
    """None when ``channel`` is a usable SocketCAN interface, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN support"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no SocketCAN ({exc.strerror}, errno {exc.errno})"
    try:
        sock.bind((channel,))
    except OSError as exc:
        hint = f"create it with `ip link add dev {channel} type vcan`"
        return f"no {channel} interface ({exc.strerror}); {hint}"
    finally:
        sock.close()
    return None


@cache
def browser_unavailable_reason() -> str | None:
    """None when Selenium, Debian's chromium and its chromedriver are there, else why not."""
    hint = "`apt-get install chromium chromium-driver` installs them (`make test` does, as root)"
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.access(p, os.X_OK)]
    if missing:
        return f"no {' and no '.join(missing)}; {hint}"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (it is in the dev extra: pip install -e '.[dev]')"
    return None


@pytest.fixture
def chromium() -> Iterator[Any]:
    """A headless Chromium (Selenium 4 webdriver) at 1280x720, closed after the test."""
    with headless_chromium() as driver:
        yield driver


@contextmanager
def headless_chromium() -> Iterator[Any]:
    """A headless Chromium with its own profile (a test skips without one): the ``chromium``
    fixture's, and a second person's browser where a test needs two."""
    reason = browser_unavailable_reason()
    if reason:
        pytest.skip(f"browser: {reason}")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
    for arg in ("--headless=new", "--no-sandbox", "--window-size=1280,720",
                "--disable-dev-shm-usage", "--disable-gpu", "--no-first-run",
                "--disable-extensions", "--disable-background-networking"):  # fmt: skip
        options.add_argument(arg)
    # The explicit driver path means Selenium never runs selenium-manager (no download).
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


#: The test files that take a worker longest (10-80 s each, measured on the 2-core machine), the
#: longest first. They are collected first, so that with ``--dist loadfile
#: --no-loadscope-reorder`` (the Makefile) each starts while the others still have work, and none
#: starts last to leave the other workers idle (xdist's own order, by number of tests, put the
#: one-test files of 40 s last). Only the order depends on this list; a file not in it runs after.
LONGEST_FIRST = (
    "test_web.py",
    "test_client.py",
    "test_experiment.py",
    "test_motors.py",
    "test_hardening_startup.py",
    "test_experiment_plots.py",
    "test_handover.py",
    "test_handover_study.py",
    "test_hand_target.py",
    "test_handover_crash.py",
    "test_motor_setup.py",
    "test_feetech_setup.py",
    "test_store_hostile.py",
    "test_reliability_api.py",
    "test_hardening_api.py",
    "test_person_plugins.py",
    "test_record_session.py",
    "test_export_lerobot.py",
    "test_export_video.py",
    "test_twin_layout.py",
    "test_api.py",
    "test_zenoh_security.py",
    "test_run.py",
    "test_layers.py",
    "test_calibration.py",
    "test_feetech_calibration.py",
    "test_reliability_outside.py",
    "test_odrive_tools.py",
)


def _longest_first(item: pytest.Item) -> int:
    name = item.path.name
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=_longest_first)  # stable: each file's tests keep their order
    reason = None
    for item in items:
        if item.get_closest_marker("vcan") is None:
            continue
        reason = reason or vcan_unavailable_reason()
        if reason:
            item.add_marker(pytest.mark.skip(reason=f"vcan: {reason}"))
    browser_reason = None
    for item in items:
        if item.get_closest_marker("browser") is None:
            continue
        browser_reason = browser_reason or browser_unavailable_reason()
        if browser_reason:
            item.add_marker(pytest.mark.skip(reason=f"browser: {browser_reason}"))
