"""Helpers of the browser tests: headless Chromium through Playwright, a local server on a free
loopback port, and where the tests put their screenshots.

Imported by tests as ``from browser_util import ...`` (tests/ is put on ``sys.path`` the way
tests/test_identify.py does for tests/independent_rig.py).

The browser is the system's Chromium (Debian's ``chromium``); no browser is ever downloaded
(no ``playwright install``). Like the PostgreSQL test (tests/test_tuning_postgres.py), a
missing Chromium (or Playwright) fails the test in CI (``CI`` set: .ci/run installs Debian's
chromium) and skips it elsewhere.

>>> with browser_page() as b:                                         # doctest: +SKIP
...     b.page.goto("http://127.0.0.1:8000/")
...     assert b.errors == [] and b.failed_requests == []
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import pytest

__all__ = ["CHROMIUM_ARGS", "IN_CI", "BrowserPage", "artifacts_dir", "browser_page",
           "chromium_path", "free_port", "missing", "server", "stop_process", "wait_for_http"]

IN_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")

# The machine's network is closed: without the background-networking flags Chromium keeps
# trying (and failing) to reach its update, sync and field-trial services.
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync")


def missing(what: str, ci_hint: str, local_hint: str) -> NoReturn:
    """A tool the test needs is missing: fail in CI (``ci_hint``: what CI should have done),
    skip elsewhere (``local_hint``: how to install it). Never returns."""
    if IN_CI:
        pytest.fail(f"{what} is not installed ({ci_hint})", pytrace=False)
    pytest.skip(f"{what} is not installed ({local_hint})")


def chromium_path() -> str:
    """The system's Chromium: /usr/bin/chromium, else ``chromium`` or ``chromium-browser`` on
    PATH (in CI a missing one fails the test, elsewhere it is skipped)."""
    if os.access("/usr/bin/chromium", os.X_OK):
        return "/usr/bin/chromium"
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    missing("Chromium", ".ci/run installs Debian's chromium: apt-get install chromium",
            "Debian: apt-get install chromium")


@dataclass
class BrowserPage:
    """A Playwright (sync API) page and what went wrong on it: ``errors`` holds the console
    messages of type "error" and the uncaught page errors (``"console: ..."``,
    ``"pageerror: ..."``); ``failed_requests`` the requests that got no response (URL and
    reason). HTTP error statuses show up in ``errors`` as Chromium's "Failed to load
    resource" console message."""

    page: Any
    errors: list[str] = field(default_factory=list)
    failed_requests: list[str] = field(default_factory=list)


@contextmanager
def browser_page(*, width: int = 1400, height: int = 1000,
                 timeout: float = 15.0) -> Iterator[BrowserPage]:
    """A page in headless system Chromium (:func:`chromium_path`), ``width`` x ``height``
    pixels, ``timeout`` [s] the default of every Playwright wait; the browser is closed on
    exit."""
    executable = chromium_path()
    try:
        from playwright.sync_api import sync_playwright  # noqa: PLC0415  optional (docs extra)
    except ImportError:
        missing("Playwright", "the docs extra installs it", "pip install -e '.[docs]'")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, headless=True,
                                    args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.set_default_timeout(timeout * 1000.0)
            b = BrowserPage(page)

            def on_console(msg: Any) -> None:
                if msg.type == "error":
                    loc = msg.location or {}
                    where = f" ({loc.get('url')}:{loc.get('lineNumber')})" if loc.get("url") else ""
                    b.errors.append(f"console: {msg.text}{where}")

            page.on("console", on_console)
            page.on("pageerror", lambda exc: b.errors.append(f"pageerror: {exc}"))
            page.on("requestfailed",
                    lambda req: b.failed_requests.append(f"{req.url}: {req.failure}"))
            yield b
        finally:
            browser.close()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS's pick; bind it soon)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tail(log: Path | None, n: int = 4000) -> str:
    if log is None:
        return ""
    try:
        text = Path(log).read_text(errors="replace")
    except OSError as exc:
        return f"\n(no log: {exc})"
    return f"\n--- {log} (last {n} characters) ---\n{text[-n:]}"


def wait_for_http(url: str, *, timeout: float = 30.0,
                  process: subprocess.Popen | None = None, log: Path | None = None) -> float:
    """Poll ``url`` until it answers with any HTTP status (redirects followed), for at most
    ``timeout`` [s]; returns the seconds waited. Fails the test when the time is up or when
    ``process`` (the server) exits first, with the tail of ``log`` (the server's output)."""
    t0 = time.monotonic()
    last: object = None
    while True:
        if process is not None and process.poll() is not None:
            pytest.fail(f"the server exited with code {process.returncode} before {url} "
                        f"answered: {process.args!r}{_tail(log)}", pytrace=False)
        try:
            with urllib.request.urlopen(url, timeout=2.0):
                return time.monotonic() - t0
        except urllib.error.HTTPError:
            return time.monotonic() - t0  # an error status is an answer: the server is up
        except (OSError, ValueError) as exc:
            last = exc
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"{url} did not answer within {timeout:g} s (last: {last!r})"
                        f"{_tail(log)}", pytrace=False)
        time.sleep(0.1)


def stop_process(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """Terminate ``proc`` and its process group (:func:`server` starts it in its own session),
    then kill it if it is still there after ``grace`` [s]."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        proc.terminate()
    try:
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            proc.kill()
        proc.wait(grace)


@contextmanager
def server(cmd: Sequence[str | os.PathLike], url: str, log: Path, *, timeout: float = 30.0,
           cwd: str | os.PathLike | None = None,
           env: dict[str, str] | None = None) -> Iterator[subprocess.Popen]:
    """Start ``cmd`` (its stdout and stderr into the file ``log``, in a session of its own),
    wait until ``url`` answers (:func:`wait_for_http`) and yield the process; it is stopped
    on exit (:func:`stop_process`), also when the wait or the body fails."""
    log = Path(log)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as out:
        proc = subprocess.Popen([os.fspath(c) for c in cmd], stdin=subprocess.DEVNULL,
                                stdout=out, stderr=subprocess.STDOUT, cwd=cwd, env=env,
                                start_new_session=True)
    try:
        wait_for_http(url, timeout=timeout, process=proc, log=log)
        yield proc
    finally:
        stop_process(proc)


def artifacts_dir(fallback: Path, sub: str | None = None) -> Path:
    """Where a test saves screenshots and other artefacts: ``$TWOLINK_ARTIFACTS`` when set,
    else ``fallback`` (the test's tmp_path; never a folder of the repository), and ``sub``
    below it; created."""
    top = os.environ.get("TWOLINK_ARTIFACTS")
    d = Path(top) if top else Path(fallback)
    if sub:
        d = d / sub
    d.mkdir(parents=True, exist_ok=True)
    return d
