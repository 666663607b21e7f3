"""Debian's Chromium, headless, driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``).

The pipe needs nothing beyond the standard library and opens no port: Chromium
reads commands from its fd 3 and writes replies and events to its fd 4, each a
JSON message ended by a NUL byte (the transport Playwright and Puppeteer use).
A page is opened with a fresh profile and every flag that keeps Chromium off
the network of its own accord; what the page logs, throws or requests is
collected for the test to judge.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

#: Debian's package installs the browser here (``apt-get install -y chromium``).
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
MISSING = "Debian's Chromium is not installed (apt-get install -y chromium); .ci/run installs it"

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    # WebGL without a GPU: ANGLE on SwiftShader, the CPU renderer Chromium ships.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--mute-audio",
    "--hide-scrollbars",
)


class BrowserError(RuntimeError):
    """Chromium answered a command with an error, went away, or did not answer in time."""


@dataclass
class PageRecord:
    """What a page did while loaded: console messages, uncaught exceptions, log entries, requests."""

    console: list[dict] = field(default_factory=list)
    exceptions: list[dict] = field(default_factory=list)
    log: list[dict] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)

    def errors(self) -> list[str]:
        """Every console error, uncaught exception and error-level log entry, one line each."""
        found = []
        for message in self.console:
            if message.get("type") in ("error", "assert"):
                text = " ".join(str(arg.get("value", arg.get("description", ""))) for arg in message.get("args", []))
                found.append(f"console.{message['type']}: {text}")
        for exception in self.exceptions:
            details = exception.get("exceptionDetails", {})
            description = details.get("exception", {}).get("description") or details.get("text")
            found.append(f"uncaught: {description}")
        for entry in self.log:
            if entry.get("level") == "error":
                found.append(f"log ({entry.get('source')}): {entry.get('text')} {entry.get('url', '')}".strip())
        return found


class HeadlessChromium:
    """One Chromium process with one page (``open``, ``evaluate``, ``screenshot``); a context manager."""

    def __init__(self, width: int = 1280, height: int = 900, timeout_s: float = 60.0):
        self.width, self.height, self.timeout_s = width, height, timeout_s
        self._profile = tempfile.mkdtemp(prefix="ugg-chromium-")
        to_browser_read, to_browser_write = os.pipe()
        from_browser_read, from_browser_write = os.pipe()
        # Move the child's ends above 10 so that bash's 3<& and 4>& cannot overwrite one with the other.
        child_read = fcntl.fcntl(to_browser_read, fcntl.F_DUPFD_CLOEXEC, 10)
        child_write = fcntl.fcntl(from_browser_write, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(to_browser_read)
        os.close(from_browser_write)
        command = [CHROMIUM, *FLAGS, f"--user-data-dir={self._profile}", f"--window-size={width},{height}",
                   "--remote-debugging-pipe", "about:blank"]
        self._stderr = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            ["bash", "-c", f'exec "$0" "$@" 3<&{child_read} 4>&{child_write} {child_read}<&- {child_write}>&-', *command],
            pass_fds=(child_read, child_write), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )
        os.close(child_read)
        os.close(child_write)
        self._send_fd = to_browser_write
        self._receive_fd = from_browser_read
        self._messages: queue.Queue = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._next_id = 0
        self._events: list[dict] = []
        self._session: str | None = None
        self.record = PageRecord()

    # --- transport -----------------------------------------------------------------
    def _read(self) -> None:
        buffer = b""
        while True:
            try:
                chunk = os.read(self._receive_fd, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                self._messages.put(None)
                return
            buffer += chunk
            while b"\0" in buffer:
                message, buffer = buffer.split(b"\0", 1)
                self._messages.put(json.loads(message))

    def _next_message(self, deadline: float) -> dict:
        try:
            message = self._messages.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise BrowserError(f"no answer from Chromium within {self.timeout_s:g} s") from None
        if message is None:
            raise BrowserError(f"Chromium exited (code {self.process.poll()}): {self.stderr_tail()}")
        return message

    def _note(self, event: dict) -> None:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled":
            self.record.console.append(params)
        elif method == "Runtime.exceptionThrown":
            self.record.exceptions.append(params)
        elif method == "Log.entryAdded":
            self.record.log.append(params.get("entry", {}))
        elif method == "Network.requestWillBeSent":
            self.record.requests.append(params.get("request", {}).get("url", ""))
        self._events.append(event)

    def command(self, method: str, params: dict | None = None, *, browser: bool = False) -> dict:
        """Send one command (to the page's session unless ``browser``) and return its result."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if not browser and self._session is not None:
            message["sessionId"] = self._session
        os.write(self._send_fd, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        while True:
            reply = self._next_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self._note(reply)

    def wait_for_event(self, method: str) -> dict:
        """The first event ``method`` of the page seen so far or arriving within the timeout."""
        for event in self._events:
            if event.get("method") == method:
                return event
        deadline = time.monotonic() + self.timeout_s
        while True:
            message = self._next_message(deadline)
            if "method" in message:
                self._note(message)
                if message["method"] == method:
                    return message

    # --- page ----------------------------------------------------------------------
    def open(self, url: str) -> None:
        """Open ``url`` in a fresh page and wait for its load event, recording what it logs and requests."""
        target = self.command("Target.createTarget", {"url": "about:blank"}, browser=True)["targetId"]
        self._session = self.command("Target.attachToTarget", {"targetId": target, "flatten": True},
                                     browser=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.command(f"{domain}.enable")
        self.command("Emulation.setDeviceMetricsOverride",
                     {"width": self.width, "height": self.height, "deviceScaleFactor": 1, "mobile": False})
        self._events.clear()
        self.command("Page.navigate", {"url": url})
        self.wait_for_event("Page.loadEventFired")

    def evaluate(self, expression: str, await_promise: bool = False):
        """The value of a JavaScript expression in the page (an exception in it raises BrowserError)."""
        result = self.command("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                                   "awaitPromise": await_promise})
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression[:80]}: {result['exceptionDetails'].get('text')}")
        return result.get("result", {}).get("value")

    def wait_until(self, expression: str, timeout_s: float | None = None, poll_s: float = 0.2):
        """Poll a JavaScript expression until it is truthy; returns its value (BrowserError on timeout)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"still false after {timeout_s or self.timeout_s:g} s: {expression[:120]}")
            time.sleep(poll_s)

    def screenshot(self, selector: str | None = None) -> bytes:
        """PNG of the viewport, or of the element ``selector`` (scrolled into view, clipped to its box)."""
        params: dict = {"format": "png"}
        if selector is not None:
            box = self.evaluate(
                f"(() => {{ const e = document.querySelector({json.dumps(selector)}); if (!e) return null;"
                f" e.scrollIntoView(); const r = e.getBoundingClientRect();"
                f" return {{x: r.x + window.scrollX, y: r.y + window.scrollY, width: r.width, height: r.height}}; }})()"
            )
            if not box or box["width"] < 1 or box["height"] < 1:
                raise BrowserError(f"no visible element {selector!r}")
            params |= {"clip": {**box, "scale": 1}, "captureBeyondViewport": True}
        return base64.b64decode(self.command("Page.captureScreenshot", params)["data"])

    def stderr_tail(self, characters: int = 2000) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")[-characters:]

    def close(self) -> None:
        if self.process.poll() is None:
            try:
                self.command("Browser.close", browser=True)
            except BrowserError:
                pass
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        for fd in (self._send_fd, self._receive_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self._stderr.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def installed() -> bool:
    return Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)
