"""benchmarks/bench_identify.py's ``--three-logs`` case writes its own section of
benchmarks/IDENTIFY.md and keeps the rest (the ten-worlds table, other sections); bad
``--repeats`` is refused before any work."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_identify.py"


def _bench():
    name = "bench_identify"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


B = _bench()
HEAD = "# twolink identify on ten known worlds\n\nintro\n\n| a | b |\n|---|---|\n| 1 | 2 |\n"


def test_section_is_appended_then_replaced_and_the_rest_kept(tmp_path):
    path = tmp_path / "IDENTIFY.md"
    path.write_text(HEAD + "\n## Another case\n\nits numbers\n")
    first = B.MULTI_TITLE + "\n\nfirst run: 7.1 s\n"
    B.update_section(str(path), first)
    text = path.read_text()
    assert text.startswith(HEAD) and "## Another case\n\nits numbers" in text
    assert text.rstrip().endswith("first run: 7.1 s")
    B.update_section(str(path), B.MULTI_TITLE + "\n\nsecond run: 6.4 s\n")
    text = path.read_text()
    assert text.count(B.MULTI_TITLE) == 1 and "first run" not in text
    assert "second run: 6.4 s" in text and text.startswith(HEAD)
    assert "## Another case\n\nits numbers" in text
    assert [s.splitlines()[0] for s in B.sections(text)] == ["## Another case", B.MULTI_TITLE]


def test_section_into_a_new_file(tmp_path):
    path = tmp_path / "new.md"
    B.update_section(str(path), B.MULTI_TITLE + "\n\nnumbers\n")
    assert path.read_text() == B.MULTI_TITLE + "\n\nnumbers\n"


@pytest.mark.parametrize("value", ["0", "-2"])
def test_bad_repeats_is_refused(value, capsys):
    with pytest.raises(SystemExit) as exc:
        B.main(["--three-logs", "--repeats", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--repeats" in err and "Traceback" not in err
