"""``twolink rig serve`` as a real subprocess on loopback, for the rig and runner tests.

:func:`start_rig` starts ``python -m twolink_gym.rig.cli serve --port 0 ...`` (the same
command as ``twolink rig serve``), reads the port from its first line and returns a
:class:`RigProcess`; :meth:`RigProcess.finish` waits for it and returns its exit code and
output. :func:`read_csv` reads a CSV with a header into a dict of columns (comment lines
``#`` kept apart).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class RigProcess:
    proc: subprocess.Popen[str]
    port: int
    first_line: str

    @property
    def uri(self) -> str:
        return f"udp://127.0.0.1:{self.port}"

    def finish(self, timeout: float = 60.0) -> tuple[int, str, str]:
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            raise AssertionError(f"the rig did not end within {timeout} s: {out} {err}") from None
        return self.proc.returncode, self.first_line + out, err


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return e


def rig_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "twolink_gym.rig.cli", *args]


def start_rig(*args: str) -> RigProcess:
    """``twolink rig serve --port 0 ARGS`` started and listening."""
    proc = subprocess.Popen(rig_command("serve", "--port", "0", *args), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"udp://[\d.]+:(\d+)", line)
    if m is None:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"the rig did not start: {line!r} {err}")
    return RigProcess(proc, int(m.group(1)), line)


def read_csv(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], list[str]]:
    """Columns by name (float arrays) and the comment lines of a CSV with one header row."""
    lines = Path(path).read_text().splitlines()
    comments = [x for x in lines if x.startswith("#")]
    rows = [x for x in lines if x and not x.startswith("#")]
    names = rows[0].split(",")
    if len(rows) == 1:
        return {n: np.zeros(0) for n in names}, comments
    table = np.array([[float(c) for c in r.split(",")] for r in rows[1:]], dtype=np.float64)
    return {n: table[:, i] for i, n in enumerate(names)}, comments
