"""The documentation's examples run and print what the documentation says they print.

- ``README.md`` and ``docs/getting-started.md``: every ``python`` block runs **on its own**,
  in a fresh Python process (``sys.executable``) in an empty folder, with only the extras the
  page says it needs: the prose before each block says "needs no extra" or "needs the `tuning`
  extra" (a test fails a block that says neither), and in the block's process the modules of
  every other extra cannot be imported (:func:`blocked_modules`, a meta-path filter set up
  before the block runs), so a block that silently needs an extra, or an import it leaves
  out, fails. Where a ``text`` block follows a ``python`` block, that block is the output
  shown on the page and must equal what the code printed, numbers within 5 % (a rounding on
  another CPU must not fail the page; a changed result must).
- The ``>>>`` examples in the docstrings (``DOCTEST_MODULES``) run as doctests, with
  ``ELLIPSIS`` and ``NORMALIZE_WHITESPACE`` on and numbers compared to the digits shown
  (``NumberChecker``).
"""

from __future__ import annotations

import doctest
import functools
import importlib
import json
import math
import re
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

import twolink_gym as tg

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
GETTING_STARTED = ROOT / "docs" / "getting-started.md"
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```\n", re.M | re.S)
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
# what the prose before an example says it needs: "needs no extra", "needs the `rl` extra",
# "needs the `rl` and `export` extras"
NEEDS = re.compile(r"[Nn]eeds (no extra|the (`[\w-]+`(?:(?:, | and )`[\w-]+`)*) extras?)")

# every module of the three packages whose docstrings hold ``>>>`` examples (a test below
# checks that this list misses none)
DOCTEST_MODULES = [
    "twolink_gym.rollout", "twolink_gym.params", "twolink_gym.scenarios",
    "twolink_gym.validation", "twolink_gym.verdict", "twolink_gym.files", "twolink_gym.errors",
    "twolink_gym.export.clit", "twolink_gym.envs.gains", "twolink_gym.riglog",
    "twolink_gym.envs.residual", "twolink_gym.envs.torque", "twolink_gym.rig.protocol",
    "twolink_gym.robustness", "tuning.api", "agents.api",
]

# Run in the example's process before the example: every import of a blocked top-level module
# fails as if it were not installed (each finder on sys.meta_path answers None for it).
PRELUDE = """
import json, runpy, sys
blocked = frozenset(json.loads(sys.argv[1]))
early = sorted(blocked & {name.partition(".")[0] for name in sys.modules})
if early:
    sys.exit(f"imported before the example started: {early}")
class Hidden:
    def __init__(self, finder):
        self._finder = finder
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in blocked:
            return None
        return self._finder.find_spec(name, path, target)
    def __getattr__(self, attr):
        return getattr(self._finder, attr)
sys.meta_path[:] = [Hidden(f) if hasattr(f, "find_spec") else f for f in sys.meta_path]
sys.argv = sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


class NumberChecker(doctest.OutputChecker):
    """doctest's checker, and where it fails, a match with every decimal number within 1e-3
    relative of the one shown or within its last shown digit (pytest's ``NUMBER`` in spirit:
    a rounding on another CPU must not fail an example; a changed result must)."""

    def check_output(self, want: str, got: str, optionflags: int) -> bool:
        if super().check_output(want, got, optionflags):
            return True
        return "..." not in want and same_output(" ".join(got.split()), " ".join(want.split()),
                                                 rel=1e-3)


@dataclass(frozen=True)
class Example:
    """A ``python`` block of a page: its code, the output shown under it (or None), the extras
    the prose before it says it needs (None: it does not say) and its line on the page."""

    code: str
    shown: str | None
    extras: frozenset[str] | None
    line: int


def examples(text: str) -> list[Example]:
    """Every ``python`` block of ``text``, in order (:class:`Example`)."""
    fences = list(FENCE.finditer(text))
    out = []
    for i, m in enumerate(fences):
        if m.group(1) != "python":
            continue
        nxt = fences[i + 1] if i + 1 < len(fences) else None
        shown = nxt.group(2) if nxt is not None and nxt.group(1) == "text" else None
        prose = text[fences[i - 1].end() if i else 0:m.start()]
        said = NEEDS.findall(prose)
        extras = None if not said else frozenset(re.findall(r"`([\w-]+)`", said[-1][1]))
        out.append(Example(m.group(2), shown, extras, text.count("\n", 0, m.start()) + 1))
    return out


@functools.cache
def _extras() -> tuple[tuple[Requirement, ...], dict[str, tuple[Requirement, ...]]]:
    """pyproject.toml's requirements: the core ones and each extra's (an extra that names
    ``twolink-gym[...]`` gets those extras' requirements)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    own = canonicalize_name(project["name"])
    table = project["optional-dependencies"]

    def expand(extra: str) -> tuple[Requirement, ...]:
        out: list[Requirement] = []
        for spec in table[extra]:
            req = Requirement(spec)
            if canonicalize_name(req.name) == own:
                for sub in sorted(req.extras):
                    out += expand(sub)
            else:
                out.append(req)
        return tuple(out)

    core = tuple(Requirement(spec) for spec in project["dependencies"])
    return core, {extra: expand(extra) for extra in table}


def installed_closure(reqs: tuple[Requirement, ...]) -> set[str]:
    """The installed distributions ``reqs`` pull in, with their own requirements (and those of
    the extras they ask for), recursively; canonical names."""
    seen: set[tuple[str, frozenset[str]]] = set()
    todo = list(reqs)
    while todo:
        req = todo.pop()
        key = (canonicalize_name(req.name), frozenset(req.extras))
        if key in seen or (req.marker is not None and not req.marker.evaluate({"extra": ""})):
            continue
        seen.add(key)
        try:
            specs = metadata.requires(req.name) or []
        except metadata.PackageNotFoundError:
            continue
        for spec in specs:
            sub = Requirement(spec)
            envs = [{"extra": e} for e in ("", *req.extras)]
            if sub.marker is None or any(sub.marker.evaluate(env) for env in envs):
                todo.append(Requirement(str(sub).split(";")[0]))
    return {name for name, _ in seen}


@functools.cache
def blocked_modules(named: frozenset[str]) -> tuple[str, ...]:
    """The top-level modules a block that needs only the extras ``named`` must not import:
    those of the distributions that the other extras pull in and that neither the core
    requirements nor the named extras do (a module that an allowed distribution also
    provides stays importable)."""
    core, extras = _extras()
    unknown = named - set(extras)
    assert not unknown, f"the page names extras pyproject.toml does not have: {sorted(unknown)}"
    allowed = installed_closure(core + tuple(r for e in sorted(named) for r in extras[e]))
    others = installed_closure(tuple(r for e in sorted(set(extras) - named)
                                     for r in extras[e]))
    modules: dict[str, set[str]] = {}
    for module, dists in metadata.packages_distributions().items():
        for dist in dists:
            modules.setdefault(canonicalize_name(dist), set()).add(module)
    keep = {m for d in allowed for m in modules.get(d, ())} | startup_modules()
    return tuple(sorted({m for d in others - allowed for m in modules.get(d, ())} - keep))


@functools.cache
def startup_modules() -> frozenset[str]:
    """The top-level modules a new interpreter has loaded before it runs anything (``.pth``
    hooks such as setuptools' ``_distutils_hack``): they cannot be hidden, and are no
    example's dependency."""
    r = subprocess.run([sys.executable, "-c", "import sys; print(' '.join(sys.modules))"],
                       capture_output=True, text=True, check=True, timeout=60)
    return frozenset(name.partition(".")[0] for name in r.stdout.split())


def run_alone(code: str, folder: Path, blocked: tuple[str, ...]) -> subprocess.CompletedProcess:
    """Run ``code`` as a script in a new interpreter in ``folder``, ``blocked`` unimportable."""
    script = folder / "example.py"
    script.write_text(code, encoding="utf-8")
    return subprocess.run([sys.executable, "-c", PRELUDE, json.dumps(blocked), str(script)],
                          cwd=folder, capture_output=True, text=True, timeout=900)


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


PAGE_EXAMPLES = [(page, i) for page in (README, GETTING_STARTED)
                 for i in range(len(examples(page.read_text(encoding="utf-8"))))]


def test_the_pages_have_their_examples():
    counts = {page.name: sum(p == page for p, _ in PAGE_EXAMPLES)
              for page in (README, GETTING_STARTED)}
    assert counts["README.md"] >= 1 and counts["getting-started.md"] >= 4, counts


@pytest.mark.parametrize(("page", "index"), PAGE_EXAMPLES,
                         ids=[f"{p.name}-{i}" for p, i in PAGE_EXAMPLES])
def test_example_runs_alone_with_the_extras_it_names(page, index, tmp_path):
    ex = examples(page.read_text(encoding="utf-8"))[index]
    where = f"{page.relative_to(ROOT)}:{ex.line}"
    assert ex.extras is not None, (
        f"{where}: the text before the example must say what it needs "
        "(\"needs no extra\" or \"needs the `tuning` extra\")")
    blocked = blocked_modules(ex.extras)
    r = run_alone(ex.code, tmp_path, blocked)
    assert r.returncode == 0, (
        f"{where} failed on its own with only {sorted(ex.extras) or 'no extra'} importable "
        f"(blocked: {', '.join(blocked)}):\n{r.stderr[-3000:]}\n\ncode:\n{ex.code}")
    if ex.shown is not None:
        assert same_output(r.stdout, ex.shown), (
            f"{where}: the page shows\n{ex.shown}\nthe code printed\n{r.stdout}\n\n"
            f"code:\n{ex.code}")


def test_the_same_output_compares_numbers_and_words():
    assert same_output("[0.0213 0.0587] rad", "[0.0213 0.0587] rad")
    assert same_output("30 1.43", "30 1.42")
    assert not same_output("30 1.60", "30 1.42")          # a changed result
    assert not same_output("[0.0213] N", "[0.0213] rad")  # changed words
    assert not same_output("29 1.42", "30 1.42")          # integers are counts: exact


def test_examples_read_what_each_needs():
    text = ("Needs no extra.\n\n```python\nprint(1)\n```\n\n```text\n1\n```\n\n"
            "This needs the `rl` and `export` extras.\n\n```python\nprint(2)\n```\n\n"
            "```python\nprint(3)\n```\n")
    got = examples(text)
    assert [e.extras for e in got] == [frozenset(), frozenset({"rl", "export"}), None]
    assert [e.shown for e in got] == ["1\n", None, None]


def test_the_blocker_hides_exactly_the_other_extras(tmp_path):
    """Without the ``tuning`` extra optuna cannot be imported, numpy (core) still can, and
    ``importlib.util.find_spec`` answers None as for a module that is not installed; with
    ``tuning`` named, optuna imports."""
    blocked = blocked_modules(frozenset())
    assert {"optuna", "torch", "stable_baselines3", "onnx"} <= set(blocked)
    assert not {"numpy", "scipy", "numba", "gymnasium", "matplotlib"} & set(blocked)
    assert "optuna" not in blocked_modules(frozenset({"tuning"}))
    assert "torch" in blocked_modules(frozenset({"tuning"}))
    probe = ("import importlib.util, numpy\n"
             "print(importlib.util.find_spec('optuna') is None)\n"
             "try:\n    import optuna\nexcept ModuleNotFoundError as e:\n    print(e.name)\n")
    r = run_alone(probe, tmp_path, blocked)
    assert (r.returncode, r.stdout.split()) == (0, ["True", "optuna"]), r.stderr
    r = run_alone("import optuna\n", tmp_path, blocked_modules(frozenset({"tuning"})))
    assert r.returncode == 0, r.stderr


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
    import agents  # noqa: PLC0415  the rl extra's package
    import tuning  # noqa: PLC0415  the tuning extra (optuna)

    names = {"twolink_gym.simulate": tg.simulate, "twolink_gym.evaluate": tg.evaluate,
             "twolink_gym.BatchSimulator": tg.BatchSimulator, "twolink_gym.Gains": tg.Gains,
             "twolink_gym.Scenario": tg.Scenario, "twolink_gym.GainsEnv": tg.GainsEnv,
             "twolink_gym.ResidualEnv": tg.ResidualEnv, "twolink_gym.TorqueEnv": tg.TorqueEnv,
             "twolink_gym.verdict.paper_verdict": importlib.import_module(
                 "twolink_gym.verdict").paper_verdict,
             "tuning.tune": tuning.tune, "agents.evaluate": agents.evaluate}
    missing = [n for n, obj in names.items() if ">>>" not in (obj.__doc__ or "")]
    assert not missing, f"no >>> example in the docstring of {missing}"
