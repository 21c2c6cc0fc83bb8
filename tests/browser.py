"""Headless Chromium for the tests that draw pages (the viewer's, the review app's): Debian's
``/usr/bin/chromium`` driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``,
stdlib only). Import the fixtures ``chromium`` and ``browser`` and the :class:`Page` class."""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

__all__ = ["CHROMIUM", "FLAGS", "DevTools", "Page", "chromium", "browser"]

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1200,900"]


@pytest.fixture(scope="session")
def chromium() -> Path:
    """Debian's chromium, installed with apt-get when missing (as root); skips when that cannot be done."""
    if not CHROMIUM.exists():
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            pytest.skip("chromium is not installed and apt-get cannot install it here (not root)")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        for cmd in (["apt-get", "update", "-q"], ["apt-get", "install", "-y", "-q", "chromium"]):
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
            if r.returncode != 0:
                pytest.skip(f"could not install chromium: {' '.join(cmd)}: {r.stderr.strip()[-300:]}")
    return CHROMIUM


def _above_9(fd: int) -> int:
    """A copy of ``fd`` numbered 10 or more (``fd`` is closed)."""
    high = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return high


class DevTools:
    """Chromium driven over ``--remote-debugging-pipe`` (JSON messages ending in NUL on fds 3/4)."""

    def __init__(self, exe: Path, profile: Path) -> None:
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()
        # the child's ends above 9, so that moving them to 3 and 4 (bash) never closes one of them
        to_chrome_r, from_chrome_w = (_above_9(fd) for fd in (to_chrome_r, from_chrome_w))
        script = f'exec "$0" "$@" 3<&{to_chrome_r} 4>&{from_chrome_w} {to_chrome_r}<&- {from_chrome_w}>&-'
        self.proc = subprocess.Popen(
            ["bash", "-c", script, str(exe), *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe"],
            pass_fds=(to_chrome_r, from_chrome_w), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._inbox: queue.Queue = queue.Queue()
        self.events: list[dict] = []
        self._id = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        buf = b""
        while chunk := os.read(self._r, 1 << 20):
            *msgs, buf = (buf + chunk).split(b"\0")
            for m in msgs:
                self._inbox.put(json.loads(m))

    def call(self, method: str, session: str | None = None, timeout: float = 30.0, **params) -> dict:
        """Send one command and return its result; events that arrive meanwhile go to ``events``."""
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params} | ({"sessionId": session} if session else {})
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            m = self._inbox.get(timeout=max(0.01, deadline - time.monotonic()))
            if m.get("id") != self._id:
                self.events.append(m)
            elif "error" in m:
                raise RuntimeError(f"{method}: {m['error']}")
            else:
                return m["result"]

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (RuntimeError, queue.Empty, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)


class Page:
    """One tab of a :class:`DevTools` browser."""

    def __init__(self, browser: DevTools) -> None:
        self.b = browser
        target = browser.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = browser.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            self.call(f"{domain}.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=1200, height=900, deviceScaleFactor=1, mobile=False)

    def call(self, method: str, **params) -> dict:
        return self.b.call(method, self.session, **params)

    def js(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(r["exceptionDetails"])
        return r["result"].get("value")

    def until(self, expression: str, seconds: float = 30.0):
        """Poll ``expression`` until it is truthy (or the time is up); returns its last value."""
        deadline = time.monotonic() + seconds
        while not (value := self.js(expression)) and time.monotonic() < deadline:
            time.sleep(0.2)
        return value

    def screenshot(self) -> np.ndarray:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return (imread(io.BytesIO(png))[..., :3] * 255).round().astype(np.uint8)

    def mouse(self, kind: str, x: float, y: float) -> None:
        """A mouse event; ``mouseMoved`` with no button down (a held button would drag the camera)."""
        press = {"button": "left", "clickCount": 1} if kind != "mouseMoved" else {"button": "none"}
        self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, **press)

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries of this page so far."""
        out = []
        for e in self.b.events:
            if e.get("sessionId") != self.session:
                continue
            p = e.get("params", {})
            if e["method"] == "Runtime.exceptionThrown":
                details = p["exceptionDetails"]
                out.append(details.get("exception", {}).get("description") or details["text"])
            elif e["method"] == "Runtime.consoleAPICalled" and p["type"] in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif e["method"] == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(p["entry"]["text"])
        return out

    def requested(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.b.events
                if e.get("sessionId") == self.session and e["method"] == "Network.requestWillBeSent"]


@pytest.fixture(scope="module")
def browser(chromium, tmp_path_factory):
    b = DevTools(chromium, tmp_path_factory.mktemp("chromium-profile"))
    yield b
    b.close()
