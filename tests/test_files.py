"""Safe reading of settings files and atomic writing of results (twolink_gym.files)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from twolink_gym.errors import InputError
from twolink_gym.files import (
    atomic_output,
    atomic_write_text,
    check_finite_tree,
    ensure_dir,
    input_file,
    read_settings,
)
from twolink_gym.riglog import read_log
from twolink_gym.trajectories import load_fourier_table


def test_read_settings_parses_toml_and_json(tmp_path):
    (tmp_path / "a.toml").write_text("k1 = 1.5\n[x]\ny = [1, 2]\n")
    (tmp_path / "a.json").write_text('{"k1": 1.5}')
    assert read_settings(tmp_path / "a.toml") == {"k1": 1.5, "x": {"y": [1, 2]}}
    assert read_settings(tmp_path / "a.json") == {"k1": 1.5}


@pytest.mark.parametrize("name,content,match", [
    ("missing.toml", None, "no such file"),
    ("bad.toml", "k1 = = 3\n", "not valid TOML"),
    ("bad.json", "{k1: 3", "not valid JSON"),
    ("nan.json", '{"k1": NaN}', "non-finite number NaN"),
    ("inf.json", '{"k1": -Infinity}', "non-finite number -Infinity"),
    ("list.json", "[1, 2]", "must hold a table"),
    ("latin1.toml", b"k1 = 'caf\xe9'\n", "not UTF-8"),
])
def test_read_settings_rejects(tmp_path, name, content, match):
    p = tmp_path / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    elif content is not None:
        p.write_text(content)
    with pytest.raises(ValueError, match=match) as info:
        read_settings(p, name="--gains")
    assert str(info.value).startswith("--gains")


def test_read_settings_rejects_a_folder(tmp_path):
    with pytest.raises(ValueError, match="is not a file"):
        read_settings(tmp_path, name="scenario")


def test_input_file_names_the_argument(tmp_path):
    (tmp_path / "f.csv").write_text("t\n")
    assert input_file(str(tmp_path / "f.csv"), "LOG") == tmp_path / "f.csv"
    for bad, msg in ((tmp_path / "none.csv", f"LOG: no such file {str(tmp_path / 'none.csv')!r}"),
                     (tmp_path, f"LOG: {str(tmp_path)!r} is not a file"),
                     (3, "LOG must be a file path, got int")):
        with pytest.raises(InputError) as info:
            input_file(bad, "LOG")  # type: ignore[arg-type]  # 3: the bad input
        assert str(info.value) == msg


@pytest.mark.parametrize("reader", [read_log, load_fourier_table])
def test_the_file_readers_check_through_input_file(tmp_path, reader):
    for bad in (tmp_path / "none.csv", tmp_path):
        with pytest.raises(InputError) as info:
            reader(bad, "F")
        with pytest.raises(InputError) as direct:
            input_file(bad, "F")
        assert str(info.value) == str(direct.value)


def test_check_finite_tree_names_the_key():
    check_finite_tree("cfg", {"a": [1.0, 2], "b": {"c": "x"}})
    with pytest.raises(ValueError, match=r"cfg\.b\.c\[1\] must be a finite number"):
        check_finite_tree("cfg", {"b": {"c": [0.0, float("nan")]}})


def test_ensure_dir(tmp_path):
    assert ensure_dir(tmp_path / "a" / "b").is_dir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="--out: .* exists and is not a folder"):
        ensure_dir(tmp_path / "f")
    with pytest.raises(ValueError, match="--out: cannot create folder"):
        ensure_dir(tmp_path / "f" / "sub")


def test_ensure_dir_in_a_read_only_file_system():
    # CI runs as root, which ignores folder permissions; /proc refuses new folders to anyone
    with pytest.raises(ValueError, match="--out: cannot create folder '/proc/twolink'"):
        ensure_dir("/proc/twolink")
    # /proc exists and os.access calls it writable for root, but it takes no new files
    with pytest.raises(ValueError, match="--out: cannot write in folder '/proc'"):
        ensure_dir("/proc")


def test_ensure_dir_leaves_no_probe_behind(tmp_path):
    ensure_dir(tmp_path / "out")
    assert os.listdir(tmp_path / "out") == []


def test_atomic_write_replaces_and_leaves_no_temporaries(tmp_path):
    p = tmp_path / "t.md"
    atomic_write_text(p, "old\n")
    atomic_write_text(p, "new\n")
    assert p.read_text() == "new\n"
    assert sorted(os.listdir(tmp_path)) == ["t.md"]


def test_a_failing_writer_leaves_the_old_file(tmp_path):
    p = tmp_path / "r.npz"
    np.savez(p, x=np.zeros(3))
    before = p.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_output(p) as tmp:
            assert tmp.suffix == ".npz" and tmp.parent == tmp_path
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["r.npz"]
    with atomic_output(p) as tmp:
        np.savez(tmp, x=np.ones(3))  # keeps its name: the suffix is already .npz
    assert np.load(p)["x"].tolist() == [1.0, 1.0, 1.0]


def test_a_process_killed_before_the_rename_leaves_the_old_file(tmp_path):
    """Fault injection: the writer process is SIGKILLed between writing and renaming."""
    p = tmp_path / "gains.json"
    p.write_text('{"k1": 580.0}\n')
    code = textwrap.dedent(f"""
        import os, signal
        from twolink_gym import files
        files.os.replace = lambda a, b: os.kill(os.getpid(), signal.SIGKILL)
        files.atomic_write_text({str(p)!r}, '{{"k1": 1.0}}\\n' * 100000)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert proc.returncode == -9
    assert p.read_text() == '{"k1": 580.0}\n'
