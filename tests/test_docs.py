"""The documentation's examples run and print what the documentation says they print.

- ``README.md``: its ``python`` blocks run.
- ``docs/getting-started.md``: every ``python`` block runs, in order, in one namespace, in an
  empty folder; where a ``text`` block follows it, that block is the output shown on the page
  and must equal what the code printed, numbers within 5 % (a rounding on another CPU must not
  fail the page; a changed result must).
- The ``>>>`` examples in the docstrings (``DOCTEST_MODULES``) run as doctests, with
  ``ELLIPSIS`` and ``NORMALIZE_WHITESPACE`` on and numbers compared to the digits shown
  (``NumberChecker``).
"""

from __future__ import annotations

import contextlib
import doctest
import importlib
import io
import math
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GETTING_STARTED = ROOT / "docs" / "getting-started.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```\n", re.M | re.S)
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")

# every module of the three packages whose docstrings hold ``>>>`` examples (a test below
# checks that this list misses none)
DOCTEST_MODULES = [
    "twolink_gym.rollout", "twolink_gym.params", "twolink_gym.scenarios",
    "twolink_gym.validation", "twolink_gym.verdict", "twolink_gym.files", "twolink_gym.errors",
    "twolink_gym.export.clit", "twolink_gym.envs.gains",
    "twolink_gym.envs.residual", "twolink_gym.envs.torque", "tuning.api", "agents.api",
]


class NumberChecker(doctest.OutputChecker):
    """doctest's checker, and where it fails, a match with every decimal number within 1e-3
    relative of the one shown or within its last shown digit (pytest's ``NUMBER`` in spirit:
    a rounding on another CPU must not fail an example; a changed result must)."""

    def check_output(self, want: str, got: str, optionflags: int) -> bool:
        if super().check_output(want, got, optionflags):
            return True
        return "..." not in want and same_output(" ".join(got.split()), " ".join(want.split()),
                                                 rel=1e-3)


def code_blocks(text: str) -> list[tuple[str, str | None]]:
    """(code, the output shown under it or None) of every ``python`` fence, in order."""
    fences = [(m.group(1), m.group(2)) for m in FENCE.finditer(text)]
    out = []
    for i, (lang, body) in enumerate(fences):
        if lang == "python":
            shown = fences[i + 1][1] if i + 1 < len(fences) and fences[i + 1][0] == "text" \
                else None
            out.append((body, shown))
    return out


def same_output(printed: str, shown: str, rel: float = 0.05) -> bool:
    """Whether ``printed`` is ``shown`` with every decimal number within ``rel`` of the shown
    one (or within its last shown digit) and every integer equal."""
    if NUMBER.sub("#", printed.strip()) != NUMBER.sub("#", shown.strip()):
        return False
    for a, b in zip(NUMBER.findall(printed), NUMBER.findall(shown), strict=True):
        if re.fullmatch(r"[-+]?\d+", b):     # an integer is a count: exact
            if not re.fullmatch(r"[-+]?\d+", a) or int(a) != int(b):
                return False
            continue
        x, y = float(a), float(b)
        if not math.isclose(x, y, rel_tol=rel, abs_tol=10.0 ** -_decimals(b)):
            return False
    return True


def _decimals(number: str) -> int:
    mantissa = number.lower().split("e")[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def run_block(code: str, source: Path, namespace: dict) -> str:
    """Run one example in ``namespace``; what it printed."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, str(source), "exec"), namespace)  # noqa: S102
    return buf.getvalue()


def test_readme_python_examples_run(tmp_path, monkeypatch):
    """The README's Python examples run as written (they show no output to compare)."""
    blocks = code_blocks((ROOT / "README.md").read_text(encoding="utf-8"))
    assert blocks, "the README lost its example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for code, _ in blocks:
        run_block(code, ROOT / "README.md", namespace)


def test_same_output_compares_numbers_and_words():
    assert same_output("[0.0213 0.0587] rad", "[0.0213 0.0587] rad")
    assert same_output("30 1.43", "30 1.42")
    assert not same_output("30 1.60", "30 1.42")          # a changed result
    assert not same_output("[0.0213] N", "[0.0213] rad")  # changed words
    assert not same_output("29 1.42", "30 1.42")          # integers are counts: exact


def test_getting_started_blocks_run_and_print_what_the_page_shows(tmp_path, monkeypatch):
    blocks = code_blocks(GETTING_STARTED.read_text(encoding="utf-8"))
    assert len(blocks) >= 4, "the page lost its examples"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__getting_started__"}
    for code, shown in blocks:
        printed = run_block(code, GETTING_STARTED, namespace)
        if shown is not None:
            assert same_output(printed, shown), (
                f"the page shows\n{shown}\nthe code printed\n{printed}\n\ncode:\n{code}")


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    runner = doctest.DocTestRunner(checker=NumberChecker(), optionflags=flags)
    tests = doctest.DocTestFinder().find(module, name)
    for test in tests:
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.attempted > 0, f"{name} has no >>> example: take it off DOCTEST_MODULES"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_doctest_modules_miss_none():
    found = set()
    for pkg in ("twolink_gym", "tuning", "agents"):
        for path in (ROOT / pkg).rglob("*.py"):
            if ">>>" in path.read_text(encoding="utf-8"):
                rel = path.relative_to(ROOT).with_suffix("")
                found.add(".".join(rel.parts).removesuffix(".__init__"))
    assert found == set(DOCTEST_MODULES)


def test_number_checker_tolerates_rounding_not_changes():
    c = NumberChecker()
    assert c.check_output("0.0213 rad\n", "0.02130001 rad\n", 0)
    assert not c.check_output("0.0213 rad\n", "0.0250 rad\n", 0)
    assert not c.check_output("3 trials\n", "4 trials\n", 0)


def test_the_main_public_functions_have_examples():
    """The functions a newcomer reaches for first each carry a ``>>>`` example."""
    import agents
    import tuning
    import twolink_gym as tg

    names = {"twolink_gym.simulate": tg.simulate, "twolink_gym.evaluate": tg.evaluate,
             "twolink_gym.BatchSimulator": tg.BatchSimulator, "twolink_gym.Gains": tg.Gains,
             "twolink_gym.Scenario": tg.Scenario, "twolink_gym.GainsEnv": tg.GainsEnv,
             "twolink_gym.ResidualEnv": tg.ResidualEnv, "twolink_gym.TorqueEnv": tg.TorqueEnv,
             "twolink_gym.verdict.paper_verdict": importlib.import_module(
                 "twolink_gym.verdict").paper_verdict,
             "tuning.tune": tuning.tune, "agents.evaluate": agents.evaluate}
    missing = [n for n, obj in names.items() if ">>>" not in (obj.__doc__ or "")]
    assert not missing, f"no >>> example in the docstring of {missing}"
