"""A real browser drives the console: motion, upload, a live run, e-stop, results, access.

Headless Debian chromium through Playwright (never a downloaded browser). The console is
started by the test on 127.0.0.1 and a free port, bounded in time, and stopped in a
``finally``. Every request the page makes is checked to stay on the console's address (no
CDN). Screenshots of every step go to ``tests/artifacts/console/`` (git-ignored).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("nicegui")
playwright_api = pytest.importorskip("playwright.sync_api")

CHROMIUM = "/usr/bin/chromium"
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "tests" / "artifacts" / "console"
BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(url: str, headers: dict[str, str] | None = None) -> int:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as err:
        return err.code


@contextlib.contextmanager
def console_server(results: Path, *extra: str, startup_s: float = 300.0):
    """``tumourmimic console`` in a subprocess; yields its base URL; always stopped."""
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO / "src") + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    env.pop("PYTEST_CURRENT_TEST", None)  # NiceGUI would take itself for its own test mode
    log = open(results.parent / f"console-{port}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "tumourmimic", "console", "--host",
                             "127.0.0.1", "--port", str(port), "--results", str(results),
                             *extra], env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + startup_s
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"the console exited: {proc.returncode}; see {log.name}")
            try:
                _status(base + "/motion")
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if time.monotonic() > deadline:
                    raise AssertionError("the console did not start in time") from None
                time.sleep(0.5)
        yield base, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        log.close()


@pytest.fixture
def artifacts() -> Path:
    shutil.rmtree(ARTIFACTS, ignore_errors=True)
    ARTIFACTS.mkdir(parents=True)
    return ARTIFACTS


def _text(page, selector: str) -> str:
    return page.locator(selector).inner_text(timeout=10_000)


def _wait_text(page, selector: str, pred, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        with contextlib.suppress(Exception):
            last = page.locator(selector).inner_text(timeout=1000)
            if pred(last):
                return last
        time.sleep(0.2)
    raise AssertionError(f"{selector}: gave up waiting; last text {last!r}")


def test_a_browser_drives_the_whole_console(tmp_path, artifacts, cli_runner):
    from tumourmimic.cli import main

    trace = tmp_path / "breathing.csv"
    res = cli_runner.invoke(main, ["motion", "sin", "--period", "3.5", "--duration", "20",
                                   "--export", str(trace)])
    assert res.exit_code == 0, res.output
    bad = tmp_path / "broken.csv"
    bad.write_text("this is, not a trace\n1,2\nx;y;z\n")
    results = tmp_path / "results"
    with console_server(results) as (base, proc), playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=BROWSER_ARGS)
        try:
            ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
            ctx.set_default_timeout(120_000)  # a loaded machine serves pages slowly
            outside: list[str] = []
            ctx.on("request", lambda r: outside.append(r.url)
                   if not (r.url.startswith(base) or r.url.startswith("data:")) else None)
            page = ctx.new_page()

            # 1. motion: choose seppenwoolde, change the period, see the feasibility
            page.goto(base + "/motion")
            _wait_text(page, "#feasibility", lambda t: "feasible: yes" in t, 60)
            page.locator("#motion-source").click()
            page.get_by_role("option", name="seppenwoolde", exact=True).click()
            period = page.get_by_label("period [s]")
            period.fill("0.5")
            period.press("Enter")
            text = _wait_text(page, "#feasibility", lambda t: "NOT feasible" in t, 30)
            assert "violation" in text
            assert "CC" in _text(page, "#violations")
            page.screenshot(path=artifacts / "1-motion-infeasible.png", full_page=True)
            period.fill("12")
            period.press("Enter")
            _wait_text(page, "#feasibility", lambda t: "feasible: yes" in t, 30)
            page.screenshot(path=artifacts / "1-motion-feasible.png", full_page=True)

            # 2. a malformed upload: a clear message, and the server keeps running
            page.locator("#motion-upload input[type=file]").set_input_files(str(bad))
            msg = _wait_text(page, "#upload-message", lambda t: "refused" in t, 30)
            assert "broken.csv" in msg
            page.screenshot(path=artifacts / "2-upload-malformed.png", full_page=True)
            assert proc.poll() is None and _status(base + "/motion") == 200

            # 3. a good trace: loaded and plotted
            page.locator("#motion-upload input[type=file]").set_input_files(str(trace))
            _wait_text(page, "#upload-message", lambda t: "loaded breathing.csv" in t, 30)
            _wait_text(page, "#feasibility", lambda t: "feasible: yes" in t, 30)
            page.screenshot(path=artifacts / "3-upload-trace.png", full_page=True)
            # back to the model for the run (12 s periods: lead-in, 2 trials, lead-out: 48 s
            # of real time: trial 2 is still ahead when the second tab has been checked, and
            # an e-stop clicked early in trial 2 lands inside it even on a loaded machine,
            # where a click can take seconds to reach the server)
            page.locator("#motion-source").click()
            page.get_by_role("option", name="seppenwoolde", exact=True).click()
            _wait_text(page, "#feasibility", lambda t: "feasible: yes" in t, 30)

            # 4. a 2-trial run on the twin, live values change, a second tab sees it
            page.locator("#nav-run").click()
            trials = page.get_by_label("trials")
            trials.fill("2")
            trials.press("Tab")
            other = ctx.new_page()  # a second tab, opened before the run starts
            other.goto(base + "/run")
            _wait_text(other, "#run-status", lambda t: "status" in t, 60)
            page.locator("#run-start").click()
            first = _wait_text(page, "#run-live", lambda t: "trial 1" in t, 900)
            second = _wait_text(page, "#run-live", lambda t: t != first, 30)
            assert second.startswith("t = ")
            page.screenshot(path=artifacts / "4-run-live.png", full_page=True)
            # a background tab is throttled by Chromium: bring it to the front, and ask only
            # that it shows the running run's live line (which phase depends on the timing)
            other.bring_to_front()
            _wait_text(other, "#run-live", lambda t: t.startswith("t = "), 30)
            page.bring_to_front()
            other.close()  # a closed tab neither stops nor crashes the run
            third = _wait_text(page, "#run-live", lambda t: t != second, 30)
            assert "t = " in third

            # 5. e-stop mid-run, in trial 2: the safe-state banner
            _wait_text(page, "#run-live", lambda t: "trial 2" in t, 60)
            page.locator("#run-estop").click()
            banner = _wait_text(page, "#banner", lambda t: "SAFE STATE" in t, 30)
            assert "E-STOP" in banner
            page.screenshot(path=artifacts / "5-estop-banner.png", full_page=True)

            # 6. the finished run's results and its QA record
            page.locator("#run-results-link").click(timeout=300_000)
            page.wait_for_url("**/results/run-*")
            assert "trial" in _text(page, "#metrics-table")
            page.screenshot(path=artifacts / "6-results.png", full_page=True)
            with ctx.expect_page() as new:
                page.locator("#qa-html").click()
            qa = new.value
            qa.wait_for_load_state()
            verdict = qa.locator("#verdict").inner_text()
            assert verdict == "Verdict: FAIL"  # e-stopped: not every trial completed
            assert "ended by the operator: estop" in qa.content()
            qa.screenshot(path=artifacts / "7-qa-record.png", full_page=True)
            assert outside == [], f"requests that left the console: {outside[:5]}"
        except BaseException:
            with contextlib.suppress(Exception):
                page.screenshot(path=artifacts / "failure.png", full_page=True)
            raise
        finally:
            browser.close()
    run_dirs = [d for d in results.iterdir() if d.name.startswith("run-")]
    assert len(run_dirs) == 1 and (run_dirs[0] / "results.h5").is_file()


def test_a_request_without_the_token_is_refused(tmp_path):
    token = "s3cret-t0ken"
    with console_server(tmp_path / "results", "--token", token) as (base, _proc):
        assert _status(base + "/motion") == 401
        assert _status(base + "/motion?token=wrong-token") == 401
        assert _status(base + "/files/x/y.png") == 401
        assert _status(base + "/_nicegui_ws/socket.io/?EIO=4&transport=polling") == 401
        assert _status(base + f"/motion?token={token}") == 200
        assert _status(base + "/motion",
                       {"Cookie": f"tumourmimic_token={token}"}) == 200
        with playwright_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=BROWSER_ARGS)
            try:
                page = browser.new_page()
                page.set_default_timeout(120_000)
                page.goto(base + "/motion")
                assert "enter the token" in page.content()
                page.fill("input[name=token]", token)
                page.press("input[name=token]", "Enter")
                _wait_text(page, "#feasibility", lambda t: "feasible" in t, 60)
            finally:
                browser.close()


def test_another_host_needs_a_token(cli_runner, tmp_path):
    from tumourmimic.cli import main

    res = cli_runner.invoke(main, ["console", "--host", "0.0.0.0", "--results",
                                   str(tmp_path / "r")])
    assert res.exit_code == 2
    assert res.stderr.startswith("tumourmimic: error: --host: ") and "--token" in res.stderr
    assert not (tmp_path / "r").exists()
