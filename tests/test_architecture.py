"""The shape of the code, checked: the command registry, one-way imports, no private names
across packages, words a reader can follow.

- Every ``twolink`` subcommand is a :class:`twolink_gym.commands.Command` registered through the
  entry-point group ``twolink.commands``; ``twolink --help`` lists them, ``--version`` prints
  the installed distribution's version.
- Imports run one way (docs/design.md §7): ``twolink_gym`` imports nothing of ``tuning`` or
  ``agents`` (anywhere, function bodies included); ``tuning`` and ``agents`` do not import each
  other.
- No module of ``twolink_gym``, ``tuning``, ``agents`` or ``benchmarks`` imports a private
  name (a leading underscore: a module or an attribute) from another package, its own
  sub-packages and parent included, or from a third-party library; none reaches into a private
  attribute of an object it did not make (``obj._name`` on anything but ``self`` / ``cls``).
- No import circles between the modules of ``twolink_gym``, ``tuning``, ``agents`` and
  ``benchmarks``: the graph of every import statement (function bodies and ``TYPE_CHECKING``
  blocks included: an import moved into a function hides a circle, it does not untie it) has
  no cycle.
- Code, tests and docs cite the design notes inside the repository (``docs/design.md``), and no
  tracker a reader cannot see.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import tomllib

import twolink_gym
from twolink_gym.cli import main
from twolink_gym.commands import (
    EXIT_BAD_INPUT,
    EXIT_BUG,
    Command,
    InputError,
    available_commands,
    load_command,
    new_parser,
    run_command,
)

ROOT = Path(__file__).resolve().parents[1]
CODE_DIRS = ("twolink_gym", "tuning", "agents", "benchmarks")
COMMANDS = {"reproduce", "simulate", "bench", "tune", "train", "evaluate", "export",
            "identify"}


def _modules(*dirs: str, root: Path = ROOT) -> list[Path]:
    return sorted(p for d in dirs for p in (root / d).rglob("*.py"))


def _package_of(path: Path, root: Path = ROOT) -> str:
    """The dotted package a module file belongs to (``twolink_gym.envs``, ``benchmarks``)."""
    return ".".join(path.relative_to(root).parent.parts)


def _module_of(path: Path, root: Path = ROOT) -> str:
    """The dotted module a file is (``agents.api``; a package's ``__init__.py``: ``agents``)."""
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, root: Path = ROOT) -> list[tuple[int, str, list[str]]]:
    """(line, absolute module, imported names) of every import statement of a module file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = _package_of(path, root)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append((node.lineno, alias.name, []))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module, [a.name for a in node.names]))
    return found


def test_every_command_is_a_registered_plugin():
    eps = available_commands()
    assert COMMANDS <= set(eps), sorted(eps)
    for name in COMMANDS:
        cmd = load_command(name)
        assert isinstance(cmd, Command) and cmd.name == name and cmd.summary
        parser = cmd.build_parser()
        assert parser.prog == f"twolink {name}"
        assert "``" not in parser.format_help(), f"reST markup in twolink {name} --help"


def test_top_level_help_and_version(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "``" not in out and "cannot be loaded" not in out
    for name in COMMANDS:
        assert re.search(rf"^  {name}\s", out, re.M), out
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"twolink-gym {version('twolink-gym')}"
    assert main(["no-such-command"]) == 2
    assert "unknown command 'no-such-command'" in capsys.readouterr().err


def test_the_version_is_written_once():
    """pyproject.toml holds the version; ``__version__`` is read from the installed metadata."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert twolink_gym.__version__ == version("twolink-gym") == project["version"]
    assert not re.search(r"^__version__\s*=\s*['\"]", (ROOT / "twolink_gym" / "__init__.py")
                         .read_text(), re.M)


def test_a_new_package_adds_a_command_without_touching_the_core(tmp_path):
    """A distribution of its own, with only an entry point, adds ``twolink hello``."""
    pkg = tmp_path / "hello_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from twolink_gym.commands import Command, InputError, new_parser\n"
        "def _parser():\n"
        "    p = new_parser('hello', 'Say hello.')\n"
        "    p.add_argument('--times', type=int, default=1)\n"
        "    return p\n"
        "def _run(args):\n"
        "    if args.times < 1:\n"
        "        raise InputError(f'--times must be >= 1, got {args.times}')\n"
        "    print('hello ' * args.times)\n"
        "    return 0\n"
        "COMMAND = Command('hello', 'says hello', _parser, _run)\n")
    dist = tmp_path / "hello_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: hello-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[twolink.commands]\nhello = hello_plugin:COMMAND\n")
    code = ("import sys\nfrom twolink_gym.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    env_path = f"{tmp_path}"
    run = [sys.executable, "-c", code]
    ok = subprocess.run([*run, "hello", "--times", "2"], capture_output=True, text=True,
                        env={"PYTHONPATH": env_path, "PATH": ""}, check=False)
    assert ok.returncode == 0 and ok.stdout.strip() == "hello hello", ok.stderr
    bad = subprocess.run([*run, "hello", "--times", "0"], capture_output=True, text=True,
                         env={"PYTHONPATH": env_path, "PATH": ""}, check=False)
    assert bad.returncode == 2 and bad.stderr.strip() == \
        "twolink hello: error: --times must be >= 1, got 0"
    listing = subprocess.run([*run, "--help"], capture_output=True, text=True,
                             env={"PYTHONPATH": env_path, "PATH": ""}, check=False)
    assert re.search(r"^  hello\s+says hello", listing.stdout, re.M), listing.stdout


def test_interrupted_command_exits_130(capsys):
    def run(args):
        raise KeyboardInterrupt

    assert run_command(Command("x", "x", lambda: new_parser("x", "x"), run), []) == 130
    assert capsys.readouterr().err.strip() == "twolink x: interrupted"


def test_missing_extra_is_named(capsys):
    def run(args):
        import twolink_no_such_module  # noqa: F401, PLC0415  the missing module, at run time

        return 0

    cmd = Command("x", "x", lambda: new_parser("x", "x"), run, extra="demo",
                  requires=("twolink_no_such_module",))
    assert run_command(cmd, []) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("twolink x: error: it needs the demo extra") and \
        'pip install "twolink-gym[demo]"' in err


@pytest.mark.parametrize("package,forbidden", [("twolink_gym", ("tuning", "agents")),
                                               ("tuning", ("agents",)),
                                               ("agents", ("tuning",))])
def test_imports_run_one_way(package, forbidden):
    bad = [f"{p.relative_to(ROOT)}:{line} imports {mod}"
           for p in _modules(package) for line, mod, _ in _imports(p)
           if mod.split(".")[0] in forbidden]
    assert not bad, "\n".join(bad)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_private_name_imported_across_packages():
    bad = []
    for path in _modules(*CODE_DIRS):
        pkg = _package_of(path)
        for line, module, names in _imports(path):
            parts = module.split(".")
            if module.startswith("__future__"):
                continue
            # the package the imported module lives in (a module of pkg itself is fine)
            target_pkg = ".".join(parts[:-1])
            mod_private = [p for p in parts if _private(p)]
            if target_pkg != pkg and mod_private:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports private module {module}")
            # names imported from pkg itself (``from . import _mod``) are modules of pkg: fine
            if module != pkg and not (target_pkg == pkg and not mod_private):
                for n in names:
                    if _private(n):
                        bad.append(f"{path.relative_to(ROOT)}:{line} imports {n} from {module}")
    assert not bad, "\n".join(bad)


def _import_graph(dirs: tuple[str, ...] = CODE_DIRS, root: Path = ROOT
                  ) -> tuple[dict[str, Path], dict[str, dict[str, list[int]]]]:
    """The house's modules (dotted name -> file) and who imports whom: module -> {imported
    module of the house: the lines}. ``from pkg import name`` is an import of the module
    ``pkg.name`` when there is one (``from . import api``), else of ``pkg``."""
    files = {_module_of(p, root): p for p in _modules(*dirs, root=root)}
    graph: dict[str, dict[str, list[int]]] = {m: {} for m in files}
    for mod, path in files.items():
        for line, target, names in _imports(path, root):
            found = [f"{target}.{n}" if f"{target}.{n}" in files else target
                     for n in names] or [target]
            for t in found:
                if t in files and t != mod and line not in graph[mod].get(t, []):
                    graph[mod].setdefault(t, []).append(line)
    return files, graph


def _circles(graph: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm): each
    a set of modules every one of which imports, through the others, every other."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _circle_report(files: dict[str, Path], graph: dict[str, dict[str, list[int]]],
                   root: Path = ROOT) -> list[str]:
    """One line per circle: its files, and each import that closes it (file:line -> module)."""
    out = []
    for comp in _circles(graph):
        edges = [f"{files[m].relative_to(root)}:{line} -> {t}" for m in comp
                 for t, lines in sorted(graph[m].items()) if t in comp for line in lines]
        out.append(f"{' <-> '.join(str(files[m].relative_to(root)) for m in comp)} "
                   f"({'; '.join(edges)})")
    return out


def test_no_import_circles_between_modules():
    files, graph = _import_graph()
    bad = _circle_report(files, graph)
    assert not bad, "import circles:\n" + "\n".join(bad)


def test_the_circle_check_sees_circles_hidden_in_functions(tmp_path):
    """The check itself: a circle closed by an import in a function body, through ``from .
    import mod`` and ``from .sub import mod``, is found; a one-way chain is not a circle."""
    pkg = tmp_path / "twolink_gym"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import c\n")
    (pkg / "sub" / "c.py").write_text("def f():\n    from .. import b\n    return b\n")
    (pkg / "b.py").write_text("import os\n\n\ndef g():\n    from . import a\n    return a\n")
    (pkg / "d.py").write_text("from twolink_gym.a import c\nfrom . import b\n")
    files, graph = _import_graph(("twolink_gym",), tmp_path)
    assert graph["twolink_gym.a"] == {"twolink_gym.sub.c": [1]}
    assert graph["twolink_gym.sub.c"] == {"twolink_gym.b": [2]}
    assert graph["twolink_gym.d"] == {"twolink_gym.a": [1], "twolink_gym.b": [2]}
    assert _circles(graph) == [["twolink_gym.a", "twolink_gym.b", "twolink_gym.sub.c"]]
    report = _circle_report(files, graph, tmp_path)
    assert len(report) == 1 and "twolink_gym/b.py:5 -> twolink_gym.a" in report[0]
    (pkg / "b.py").write_text("import os\n")
    assert _circles(_import_graph(("twolink_gym",), tmp_path)[1]) == []


def test_no_private_attribute_of_a_foreign_object():
    """``obj._name`` only on ``self``/``cls`` (an object's own state), nowhere else."""
    bad = []
    for path in _modules(*CODE_DIRS):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                base = node.value
                if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                    continue
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}")
    assert not bad, "\n".join(bad)


_TEXT_FILES = ("*.py", "*.md", "*.toml", "*.ipynb", "*.cfg", "*.txt")
_TRACKER = re.compile(r"\b(?:issue|issues|ticket)\s*#?\d+|\bissue's\b|\bthe issue\b"
                      r"|(?-i:DESIGN\.md)", re.I)


def test_no_citation_a_reader_cannot_follow():
    files = [p for pat in _TEXT_FILES for p in ROOT.rglob(pat)
             if not any(part.startswith(".") or part in ("build", "__pycache__")
                        or part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)]
    bad = []
    for path in files:
        if path == Path(__file__).resolve():
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if _TRACKER.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not bad, "\n".join(bad)
    assert (ROOT / "docs" / "design.md").is_file()


def test_every_type_ignore_names_its_error_and_says_why():
    """mypy runs in .ci/run with warn_unused_ignores; an ignore left must say what and why."""
    bad = []
    for path in _modules("twolink_gym", "tuning", "agents"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if "type: ignore" in line and not re.search(r"type: ignore\[[a-z,-]+\]  # \S", line):
                bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


def _bug_command(exc: BaseException) -> Command:
    def run(args):
        raise exc

    return Command("x", "x", lambda: new_parser("x", "x"), run)


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast together"),
                                 IndexError("index 3 is out of bounds"), KeyError("gains")])
def test_a_library_bug_is_not_reported_as_bad_input(exc, capsys):
    """A plain ValueError (numpy's broadcasting error, say) or any other exception is a defect
    of the library: exit 70 and a line that says so and where to report it, never exit 2 with
    the message passed off as the user's mistake; ``debug=True`` (``twolink --debug``) raises
    it with its traceback."""

    assert run_command(_bug_command(exc), []) == EXIT_BUG == 70
    err = capsys.readouterr().err
    assert f"twolink x: internal error: {type(exc).__name__}" in err
    assert "this is a bug in twolink-gym, not a problem with your input" in err
    assert "twolink --debug x" in err and "Traceback" not in err
    with pytest.raises(type(exc)):
        run_command(_bug_command(exc), [], debug=True)


def test_input_error_is_bad_input_and_debug_flag_reaches_the_command(capsys):
    assert run_command(_bug_command(InputError("--steps must be >= 1, got 0")), []) == \
        EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == "twolink x: error: --steps must be >= 1, got 0"
    # the real command line: --debug before the command shows the traceback of a defect
    code = ("import sys, twolink_gym.cli as c, twolink_gym.reproduce as r\n"
            "def boom(*a, **k):\n    raise IndexError('a defect')\n"
            "c.reproduce = r.reproduce = boom\n"
            "sys.exit(c.main(sys.argv[1:]))\n")
    plain = subprocess.run([sys.executable, "-c", code, "reproduce", "--duration", "0.1"],
                           capture_output=True, text=True, check=False)
    debug = subprocess.run([sys.executable, "-c", code, "--debug", "reproduce", "--duration",
                            "0.1"], capture_output=True, text=True, check=False)
    assert plain.returncode == 70 and "internal error: IndexError: a defect" in plain.stderr
    assert "Traceback" not in plain.stderr
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "a defect" in debug.stderr
