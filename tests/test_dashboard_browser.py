"""The live view ``twolink tune`` points at, in a real browser.

``tune`` prints ``watch it live: optuna-dashboard <storage URL>``. Here a tiny study is run
with :func:`tuning.tune` (what ``twolink tune`` calls: the same SQLite storage), the printed
command is run as it stands (the venv's ``optuna-dashboard`` console script, plus ``--host``
and ``--port`` for a free loopback port), and headless system Chromium
(tests/browser_util.py) opens the study from the dashboard's home page: the study page must
show the study's best trial and value, the trial list every trial with its state, and no
console or page error may occur. Screenshots go to ``$TWOLINK_ARTIFACTS`` (else the test's
tmp folder). A missing Chromium, Playwright or optuna-dashboard fails the test in CI and
skips it elsewhere.
"""

from __future__ import annotations

import math
import re
import shlex
import sys
from pathlib import Path

import pytest

from tuning import Ensemble, tune

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
try:
    from browser_util import artifacts_dir, browser_page, free_port, missing, server
finally:
    sys.path.remove(str(TESTS))

HINT = "watch it live: "
# A tiny study (as in tests/test_tuning_api.py): 0.5 s runs on two worlds, six trials. With
# seed 3 the best trial is (when written) not the enqueued default gains of trial 0, so the
# best trial's number on the page means something.
ENS = Ensemble(n_seeds=1, holdout_seeds=1, duration=0.5)
TRIALS, SEED = 6, 3


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The tiny study: (TuneResult, the printed dashboard command as argv)."""
    lines: list[str] = []
    r = tune(controller="pd", ensemble=ENS, trials=TRIALS, batch=3, seed=SEED,
             out=tmp_path_factory.mktemp("tune"), report=False, figures=False,
             log=lines.append)
    hints = [ln.removeprefix(HINT) for ln in lines if ln.startswith(HINT)]
    assert len(hints) == 1, lines
    argv = shlex.split(hints[0])
    assert argv == ["optuna-dashboard", r.storage], hints
    assert r.storage.startswith("sqlite:///") and r.complete == TRIALS
    return r, argv


@pytest.fixture(scope="module")
def dashboard(study, tmp_path_factory):
    """The printed command, running on a free port: its base URL (stopped at the end, also
    when the test fails)."""
    _, argv = study
    exe = Path(sys.executable).parent / argv[0]
    if not exe.exists():
        missing("optuna-dashboard", "the tuning extra installs it",
                "pip install -e '.[tuning]'")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = tmp_path_factory.mktemp("dashboard") / "optuna-dashboard.log"
    # the study list API answers once the server is up and has opened the storage
    with server([exe, *argv[1:], "--host", "127.0.0.1", "--port", str(port)],
                f"{url}/api/studies", log, timeout=60.0):
        yield url


def _trials_shown(text: str) -> dict[int, str]:
    """Trial number -> state of the trial list's items ("Trial 3" then its state chip)."""
    return {int(n): state for n, state in re.findall(r"(?m)^Trial (\d+)\n(\w+)$", text)}


def test_dashboard_shows_the_study_its_trials_and_best_value(study, dashboard, tmp_path):
    r, _ = study
    trials = r.study.get_trials(deepcopy=False)
    best = r.study.best_trial
    shots = artifacts_dir(tmp_path, "dashboard")
    with browser_page() as b:
        page = b.page
        # the home page (/ redirects to /dashboard) lists the study; open it from there
        page.goto(f"{dashboard}/")
        page.get_by_role("link", name=re.compile(re.escape(r.study_name))).click()
        page.wait_for_url(re.compile(r"/dashboard/studies/\d+$"))
        study_url = page.url
        page.get_by_text(re.compile(rf"^{re.escape(r.study_name)} \(id=\d+\)$")).wait_for()
        page.get_by_text(re.compile(r"^Best Trial \(number=\d+\)$")).wait_for()
        page.wait_for_load_state("networkidle")  # the plots' data too, for the screenshot
        text = page.inner_text("body")
        shot = shots / "dashboard_study.png"
        page.screenshot(path=shot, full_page=True)
        print(f"screenshot of the study page: {shot}")
        # the best-trial card: "Best Trial (number=N)", then the value as JavaScript prints a
        # number (shortest round trip, as Python's repr)
        m = re.search(r"Best Trial \(number=(\d+)\)\s*\n\s*(\S+)", text)
        assert m, text
        assert int(m[1]) == best.number == r.best_trial
        shown = float(m[2])
        assert math.isclose(shown, r.study.best_value, rel_tol=1e-12), (m[2], best.value)

        # the trial list: every trial, its state, the best one marked
        page.goto(f"{study_url}/trials")
        page.get_by_text(f"{len(trials)} Trials", exact=True).wait_for()
        page.get_by_text(f"Trial {trials[-1].number}", exact=True).wait_for()
        page.wait_for_load_state("networkidle")
        text = page.inner_text("body")
        shot = shots / "dashboard_trials.png"
        page.screenshot(path=shot)
        print(f"screenshot of the trial list: {shot}")
        assert _trials_shown(text) == {t.number: t.state.name.capitalize() for t in trials}
        assert re.search(rf"(?m)^Trial {best.number}\n\w+\nBest Trial$", text), text

        # no console error (nothing filtered: the dashboard logs none, not even a favicon
        # 404) and no request without a response (the page needs nothing from outside)
        assert b.errors == []
        assert b.failed_requests == []
