"""A real headless browser for the tests: Debian's ``chromium``, driven over the DevTools protocol.

WebGL runs on SwiftShader (no GPU here). ``Chromium.screenshot()`` captures the page as it is at that
moment (PNG bytes), so a test can take shots a known time apart while the page keeps updating."""

from __future__ import annotations

import base64
import itertools
import json
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request

from websockets.sync.client import connect

__all__ = ["Chromium", "chromium_path"]


def chromium_path() -> str | None:
    """The chromium executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class Chromium:
    """A headless chromium with one page; ``with Chromium(w, h) as c: c.open(url); c.screenshot()``."""

    def __init__(self, width: int = 1280, height: int = 800, timeout: float = 60.0) -> None:
        exe = chromium_path()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        self._dir = tempfile.mkdtemp(prefix="view-chromium-")
        self.proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             "--no-first-run", "--no-default-browser-check", "--disable-extensions",
             f"--window-size={width},{height}", f"--user-data-dir={self._dir}", "--remote-debugging-port=0",
             "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        port = None
        deadline = time.monotonic() + timeout
        while port is None and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None:
                break
            m = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            if m:
                port = int(m.group(1))
        if port is None:
            self.close()
            raise RuntimeError("chromium did not open its DevTools port")
        # the rest of its stderr (GL driver chatter) must not fill the pipe
        self._drain = subprocess.Popen(["cat"], stdin=self.proc.stderr, stdout=subprocess.DEVNULL)
        self.port, self.timeout = port, timeout
        self._ws = None
        self._ids = itertools.count(1)
        self.events: list[dict] = []
        self._attach("about:blank", deadline)

    def _attach(self, url: str, deadline: float) -> None:
        """Drive the page showing ``url`` (a navigation may move the page to another target)."""
        while True:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r)
                         if t.get("type") == "page" and t.get("url", "").startswith(url)]
            if pages or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if not pages:
            raise RuntimeError(f"chromium shows no page at {url}")
        if self._ws is not None:
            self._ws.close()
        self._ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=self.timeout)

    def call(self, method: str, **params) -> dict:
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            m = json.loads(self._ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if "method" in m and m["method"] in ("Runtime.exceptionThrown", "Runtime.consoleAPICalled",
                                                  "Log.entryAdded"):
                self.events.append(m)  # the page's errors and console, for a test's message
                del self.events[:-200]
            if m.get("id") == i:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
        raise TimeoutError(method)

    def open(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)
        self._attach(url, time.monotonic() + self.timeout)

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        drain = getattr(self, "_drain", None)
        if drain is not None:
            drain.wait(5)
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
