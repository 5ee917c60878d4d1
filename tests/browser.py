"""A headless Chromium for tests, driven by selenium, with a hard timeout and one retry.

Debian's ``chromium`` and ``chromium-driver`` packages (``apt-get install chromium
chromium-driver``); WebGL runs on SwiftShader (software). The machine has no network, so the
flags below switch off everything that would try to reach it.
"""

from __future__ import annotations

import base64
import io
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
INSTALL_HINT = "apt-get install chromium chromium-driver (and pip install selenium)"

T = TypeVar("T")


def missing() -> str | None:
    """Why the browser tests cannot run here, or None when they can."""
    for path in (CHROMIUM, CHROMEDRIVER):
        if not os.access(path, os.X_OK):
            return f"{path} not found: {INSTALL_HINT}"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return f"selenium is not installed: {INSTALL_HINT}"
    return None


class BrowserTimeout(RuntimeError):
    """The browser session was killed by the watchdog."""


def _options(width: int, height: int, user_data_dir: str):
    from selenium.webdriver.chrome.options import Options

    opts = Options()
    opts.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--use-gl=angle",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-default-apps",
        "--disable-extensions",
        "--no-first-run",
        "--disable-quic",
        "--disable-dev-shm-usage",
        f"--window-size={width},{height}",
        f"--user-data-dir={user_data_dir}",
    ):
        opts.add_argument(flag)
    return opts


def _kill_tree(pid: int) -> None:
    """Kill ``pid`` and its descendants (found through /proc), by process id."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    todo, seen = [pid], []
    while todo and len(seen) < 10000:
        p = todo.pop()
        seen.append(p)
        todo.extend(children.get(p, []))
    for p in seen:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass


def run(
    session: Callable[[Any], T], *, width: int = 900, height: int = 700, timeout: float = 60.0, retries: int = 1
) -> T:
    """Run ``session(driver)`` in a fresh headless Chromium; kill it after ``timeout`` s; retry once.

    Returns:
        What ``session`` returns.

    Raises:
        BrowserTimeout: every attempt hit the timeout.
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    last: Exception | None = None
    for _attempt in range(retries + 1):
        user_data = tempfile.mkdtemp(prefix="planner-chromium-")
        service = Service(CHROMEDRIVER, log_output=subprocess.DEVNULL)
        driver = None
        fired = threading.Event()
        watchdog: threading.Timer | None = None
        try:
            driver = webdriver.Chrome(service=service, options=_options(width, height, user_data))
            driver.set_page_load_timeout(timeout)
            driver.set_script_timeout(timeout)

            def kill(proc=service.process, fired=fired) -> None:
                fired.set()
                if proc is not None:
                    _kill_tree(proc.pid)

            watchdog = threading.Timer(timeout, kill)
            watchdog.daemon = True
            watchdog.start()
            return session(driver)
        except Exception as err:  # noqa: BLE001 - re-raised unless the watchdog fired
            if not fired.is_set():
                raise
            last = BrowserTimeout(f"the browser session took more than {timeout} s and was killed: {err}")
        finally:
            if watchdog is not None:
                watchdog.cancel()
            if driver is not None and not fired.is_set():
                try:
                    driver.quit()
                except Exception:  # noqa: BLE001 - cleanup only
                    pass
            if service.process is not None and service.process.poll() is None:
                _kill_tree(service.process.pid)
            shutil.rmtree(user_data, ignore_errors=True)
    assert last is not None
    raise last


def wait_for(driver: Any, script: str, timeout: float, poll: float = 0.25) -> Any:
    """Evaluate ``return (script)`` until it is truthy or ``timeout`` s pass; return its last value."""
    deadline = time.monotonic() + timeout
    value = None
    while time.monotonic() < deadline:
        value = driver.execute_script(f"return ({script});")
        if value:
            return value
        time.sleep(poll)
    return value


def data_url_to_array(url: str) -> np.ndarray:
    """A ``data:image/png;base64,...`` URL as an (h, w, 4) uint8 RGBA array."""
    from PIL import Image

    header, payload = url.split(",", 1)
    assert header.startswith("data:image/png"), header[:40]
    image = Image.open(io.BytesIO(base64.b64decode(payload))).convert("RGBA")
    return np.asarray(image)
