"""The rig-log format (twolink_gym/riglog.py): writing, reading back bit for bit, and every
refusal naming the column or the data row."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from twolink_gym import riglog
from twolink_gym.cli import main
from twolink_gym.errors import InputError
from twolink_gym.riglog import RigLog, check_log, log_from_rollout, read_log, write_log
from twolink_gym.rollout import simulate


@pytest.fixture(scope="module")
def rollout():
    return simulate("ncsmc", scenario="paper", duration=2.5, seed=1)


def _log(n: int = 400, dt: float = 0.01, **kw) -> RigLog:
    t = np.arange(n) * dt
    q = np.column_stack([np.pi / 2 + 0.3 * np.sin(t), 0.2 * np.cos(t)])
    tau = np.column_stack([np.sin(3 * t), -np.cos(2 * t)])
    return RigLog(t=t, q=q, tau=tau, **kw)


def _csv(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def _rows(n: int = 400, dt: float = 0.01) -> list[str]:
    return [f"{i * dt!r},1.5,0.1,0.5,-0.5" for i in range(n)]


HEADER = "t,q1,q2,tau1,tau2"


def test_round_trip_of_a_rollout_is_bit_exact(rollout, tmp_path) -> None:
    log = log_from_rollout(rollout)
    np.testing.assert_array_equal(log.q, rollout.q_meas)
    np.testing.assert_array_equal(log.tau, rollout.tau)
    back = read_log(write_log(tmp_path / "run.csv", log))
    for f in ("t", "q", "tau", "q_des", "dq_meas"):
        a, b = getattr(back, f), getattr(rollout, {"q": "q_meas"}.get(f, f))
        assert a.dtype == np.float64 and a.tobytes() == np.ascontiguousarray(b).tobytes(), f
    assert back.source == str(tmp_path / "run.csv") and back.notes == ()
    assert back.segments() == (back,) and back.conditioning.regular
    assert back.conditioning.resampled == (False,)
    assert back.dt == pytest.approx(rollout.scenario.control_period, rel=1e-12)
    header = (tmp_path / "run.csv").read_text().splitlines()[0]
    assert header == "t,q1,q2,tau1,tau2,q1_des,q2_des,dq1_meas,dq2_meas"


def test_minimal_log_extra_columns_comments_and_window(tmp_path) -> None:
    rows = [f"{i * 0.01!r}, 1.5 ,0.1,0.5,-0.5,7" for i in range(300)]
    p = _csv(tmp_path / "a.csv", "# from the rig\n t , q1,q2,tau1,tau2,current", rows[:5]
             + ["# a comment"] + rows[5:])
    log = read_log(p)
    assert len(log) == 300 and log.q_des is None and log.dq_meas is None
    assert log.notes == ("ignored column(s) ['current']",)
    np.testing.assert_array_equal(log.q[0], [1.5, 0.1])
    w = log.window(10, 20)
    assert len(w) == 10 and w.t[0] == log.t[10] and w.notes == log.notes
    assert w.dt == pytest.approx(0.01)
    for bad in ((5, 6), (-1, 5), (0, 301), (1.0, 5)):
        with pytest.raises(ValueError, match="window"):
            log.window(*bad)  # type: ignore[arg-type]
    assert check_log(_log()) is not None
    # jitter up to 5 % of the step is fine
    t = np.arange(400) * 0.01 + np.where(np.arange(400) % 2, 0.0002, 0.0)
    jittered = check_log(RigLog(t=t, q=np.zeros((400, 2)), tau=np.zeros((400, 2))))
    assert len(jittered) == 400 and jittered.t.tobytes() == t.tobytes()


def test_a_late_row_is_kept_and_the_log_resampled(tmp_path) -> None:
    """A row 1.2 periods after the previous (refused before late rows were accepted): kept,
    reported, and the log resampled onto the grid through the other rows."""
    p = _csv(tmp_path / "late.csv", HEADER, _body("late"))
    log = read_log(p)
    c = log.conditioning
    assert c.late_rows == (101,) and c.early_rows == () and c.gaps == ()
    assert c.late_steps == (pytest.approx(1.2),) and c.resampled == (True,)
    assert c.period == pytest.approx(0.01, rel=1e-12)
    # the grid runs through rows 1-100; the rows after the late one sit 0.2 periods off it
    assert len(log) == 400 and np.all(np.diff(log.t) == pytest.approx(0.01, rel=1e-9))
    np.testing.assert_allclose(log.q, np.tile([1.5, 0.1], (400, 1)), rtol=1e-12)
    np.testing.assert_allclose(log.tau, np.tile([0.5, -0.5], (400, 1)), rtol=1e-12)
    assert "1 late" in " ".join(log.notes)


CASES = [
    ("empty", "", None, "is empty"),
    ("blank-lines", "\n\n", None, "is empty"),
    ("header-only", HEADER, "headeronly", "no data rows"),
    ("missing-tau2", "t,q1,q2,tau1,torque2", "rows5", r"'tau2' \(did you mean 'torque2'\?\)"),
    ("misnamed-case", "T,q1,q2,tau1,tau2", "rows5", r"'t' \(did you mean 'T'\?\)"),
    ("duplicate", "t,q1,q2,tau1,tau2,q1", "rows6", "'q1' appears twice"),
    ("half-pair", "t,q1,q2,tau1,tau2,q1_des", "rows6", "'q1_des' needs 'q2_des'"),
    ("non-numeric", HEADER, "text", r"data row 3, column 'q2': 'abc' is not a number"),
    ("empty-cell", HEADER, "emptycell", r"data row 3, column 'tau1': '' is not a number"),
    ("short-row", HEADER, "shortrow", "data row 3 has 4 cells, the header 5"),
    ("nan", HEADER, "nan", r"data row 3, column 'q1' is nan"),
    ("inf", HEADER, "inf", r"data row 3, column 'tau2' is inf"),
    ("not-increasing", HEADER, "repeat", r"strictly increasing; data row 4"),
    ("no-period", HEADER, "noperiod", r"column 't' must advance by one control period per "
     r"row: only \d+ of its 399 steps"),
    ("segments-too-short", HEADER, "gaps", r"column 't' has 3 gaps .* before data row 101\); "
     r"the longest segment .* data rows 1-100, covers 1 s"),
    ("too-few-rows", HEADER, "few", "150 rows; the fit needs at least 200 rows"),
    ("too-short", HEADER, "short", "covers 0.4 s; the fit needs at least 2 s"),
    ("degrees", HEADER, "degrees", r"column 'q1', data row 1 is 90: .*degrees"),
    ("degrees-range", HEADER, "range", r"column 'q2' spans .* over 4 pi.*degrees"),
]


def _body(kind: str) -> list[str]:
    rows = _rows()
    if kind == "headeronly":
        return []
    if kind == "rows5":
        return rows
    if kind == "rows6":
        return [r + ",0" for r in rows]
    if kind == "few":
        return _rows(150, 0.02)
    if kind == "short":
        return _rows(400, 0.001)
    if kind == "degrees":
        return [f"{i * 0.01!r},90,0.1,0.5,-0.5" for i in range(400)]
    if kind == "range":
        return [f"{i * 0.01!r},1.5,{-9 + 0.045 * i!r},0.5,-0.5" for i in range(400)]
    if kind == "late":  # one row 1.2 periods after the previous: a late row, kept
        return [f"{i * 0.01 + (0.002 if i >= 100 else 0)!r},1.5,0.1,0.5,-0.5"
                for i in range(400)]
    if kind == "noperiod":  # steps anywhere from 0.5 to 1.5 of the median
        t = np.cumsum(np.random.default_rng(0).uniform(0.005, 0.015, 400))
        return [f"{float(x)!r},1.5,0.1,0.5,-0.5" for x in t]
    if kind == "gaps":  # 4 pieces of 1 s (100 rows) between steps of 5 periods
        return [f"{i * 0.01 + 0.04 * (i // 100)!r},1.5,0.1,0.5,-0.5" for i in range(400)]
    bad = {"text": "0.02,1.5,abc,0.5,-0.5", "emptycell": "0.02,1.5,0.1,,-0.5",
           "shortrow": "0.02,1.5,0.1,0.5", "nan": "0.02,nan,0.1,0.5,-0.5",
           "inf": "0.02,1.5,0.1,0.5,inf", "repeat": rows[2]}[kind]
    if kind == "repeat":
        return rows[:3] + [bad] + rows[4:]
    return rows[:2] + [bad] + rows[3:]


@pytest.mark.parametrize("case,header,body,needle", CASES, ids=[c[0] for c in CASES])
def test_read_log_refuses(tmp_path, case, header, body, needle) -> None:
    p = tmp_path / f"{case}.csv"
    if body is None:
        p.write_text(header)
    else:
        _csv(p, header, _body(body))
    with pytest.raises(InputError, match=needle) as exc:
        read_log(p, name="LOG")
    assert str(exc.value).startswith(f"LOG: {str(p)!r}")
    assert "\n" not in str(exc.value)


def test_read_log_refuses_paths_and_huge_files(tmp_path, monkeypatch) -> None:
    with pytest.raises(ValueError, match="no such file"):
        read_log(tmp_path / "none.csv")
    with pytest.raises(ValueError, match="not a file"):
        read_log(tmp_path)
    with pytest.raises(ValueError, match="file path"):
        read_log(3)  # type: ignore[arg-type]
    p = _csv(tmp_path / "ok.csv", HEADER, _rows())
    (tmp_path / "latin.csv").write_bytes(b"t,q1,q2,tau1,tau\xe92\n")
    with pytest.raises(ValueError, match="not UTF-8"):
        read_log(tmp_path / "latin.csv")
    monkeypatch.setattr(riglog, "MAX_BYTES", 1000)
    with pytest.raises(ValueError, match="over the limit of 1e-06 GB"):
        read_log(p)
    monkeypatch.setattr(riglog, "MAX_BYTES", 2_000_000_000)
    monkeypatch.setattr(riglog, "MAX_ROWS", 100)
    with pytest.raises(ValueError, match="over 100 rows, the limit"):
        read_log(p)


def test_riglog_shapes_checked() -> None:
    with pytest.raises(ValueError, match=r"RigLog.q must have shape \(5, 2\)"):
        RigLog(t=np.arange(5.0), q=np.zeros((4, 2)), tau=np.zeros((5, 2)))
    with pytest.raises(ValueError, match="RigLog.t"):
        RigLog(t=[0.0], q=np.zeros((1, 2)), tau=np.zeros((1, 2)))
    with pytest.raises(ValueError, match="finite"):
        check_log(_log(q_des=np.full((400, 2), math.nan)))
    with pytest.raises(ValueError, match="RigLog"):
        write_log("x.csv", object())  # type: ignore[arg-type]


def test_cli_log_checked_up_front_and_written(tmp_path, capsys) -> None:
    base = ["simulate", "ncsmc", "--duration", "2.5"]
    assert main([*base, "--log", str(tmp_path / "run.txt")]) == 2
    assert "--log" in capsys.readouterr().err
    assert main([*base, "--log", str(tmp_path / "nofolder" / "run.csv")]) == 2
    assert "--log" in capsys.readouterr().err
    assert not (tmp_path / "nofolder").exists()
    out = tmp_path / "run.csv"
    assert main([*base, "--log", str(out), "--seed", "1"]) == 0
    got = read_log(out, name="--log")
    r = simulate("ncsmc", duration=2.5, seed=1)
    np.testing.assert_array_equal(got.q, r.q_meas)
    np.testing.assert_array_equal(got.tau, r.tau)
    np.testing.assert_array_equal(got.t, r.t)


def test_a_rig_s_own_column_names_are_mapped_by_columns(tmp_path, capsys) -> None:
    """A rig that names its columns its own way (time, pos_meas1, ..., tau_meas1, with a tau1
    of its own that is not the one to fit) is read with ``columns``: the named columns become
    the format's, the rest are ignored, and the arrays are those of the same log written with
    the format's names; bad mappings are one-line refusals."""
    ours = _csv(tmp_path / "ours.csv", HEADER, _rows())
    theirs_rows = [f"{i * 0.01!r},1.5,0.1,9.0,9.0,0.5,-0.5" for i in range(400)]
    theirs = _csv(tmp_path / "theirs.csv", "time,pos_meas1,pos_meas2,tau1,tau2,tau_meas1,"
                  "tau_meas2", theirs_rows)
    spec = "t=time,q1=pos_meas1,q2=pos_meas2,tau1=tau_meas1,tau2=tau_meas2"
    cols = riglog.parse_columns(spec)
    assert cols == {"time": "t", "pos_meas1": "q1", "pos_meas2": "q2", "tau_meas1": "tau1",
                    "tau_meas2": "tau2"}
    a, b = read_log(ours), read_log(theirs, columns=cols)
    for name in ("t", "q", "tau"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert "tau1 (as in the file)" in " ".join(b.notes)  # the rig's own tau1 is ignored
    with pytest.raises(InputError, match="missing required column"):
        read_log(theirs)  # without the mapping its names are not the format's
    for bad, needle in (("t=time,q1", "is not OURS=THEIRS"), ("x=time", "not a column of"),
                        ("t=time,t=pos1", "names a column twice")):
        with pytest.raises(InputError, match=needle):
            riglog.parse_columns(bad)
    with pytest.raises(InputError, match="are not in its header"):
        read_log(theirs, columns={"clock": "t"})
    # the command: --columns reaches the reader (the log is too short to fit: refused later)
    code = main(["identify", str(theirs), "--out", str(tmp_path / "o"), "--columns", "x=time"])
    assert code == 2 and "'x' is not a column of the format" in capsys.readouterr().err
