"""The paper's claims as the documentation states them (docs/paper.md), pinned.

The rows and verdicts come from benchmarks/bench_reversal.py (one code path for the benchmark,
its REVERSAL.md table, the paper page's table and these tests; thresholds and their reasons are in
its docstring). Each row is two 10 s rollouts (about 20 ms): every row runs at full length.
A failure here means the simulator no longer shows what docs/paper.md and benchmarks/REVERSAL.md
say: rerun ``python benchmarks/bench_reversal.py --out benchmarks/REVERSAL.md`` and update them.
"""

from __future__ import annotations

import importlib.util
import pickle
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import optuna
import pytest

import agents.config
import agents.model_io
import tuning.space
import twolink_gym as tg

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_reversal.py"
_spec = importlib.util.spec_from_file_location("bench_reversal", _PATH)
rev = importlib.util.module_from_spec(_spec)
sys.modules["bench_reversal"] = rev  # dataclasses look their module up there
_spec.loader.exec_module(rev)


@pytest.fixture(scope="module")
def default_row():
    return rev.compute_row("default")


def test_paper_gains_nsmc_saturates(default_row):
    # NSMC's limit cycle between the +-40 N m limits: 47 % of the time on joint 1 (docs/paper.md).
    # The threshold (10 %) separates a limit cycle on the limits (24-55 %) from none (<= 1 %).
    r = default_row.nsmc
    assert r.lost is None
    assert r.saturation[0] > rev.NSMC_SATURATES, r.saturation
    assert r.saturation[0] > 0.3, r.saturation  # clearly: 0.47 today (docs/paper.md: 47 %)


def test_paper_gains_ncsmc_cuts_tv_rate_on_both_joints_without_saturating(default_row):
    row = default_row
    assert row.ncsmc.lost is None
    assert np.all(row.ncsmc.saturation < rev.NCSMC_SATURATES_MAX), row.ncsmc.saturation
    # 0.71 / 0.46 today (docs/paper.md: "drops by 29 % on joint 1 and 54 % on joint 2")
    assert np.all(row.tv_ratio <= rev.TV_CUT), row.tv_ratio
    assert row.ncsmc_cuts_tv


def test_paper_gains_ncsmc_tracks_better(default_row):
    assert np.all(default_row.rms_ratio < 1.0), default_row.rms_ratio
    assert default_row.holds


# (NSMC saturates, NCSMC cuts tv_rate on both joints, NCSMC tracks better) per case of the
# benchmark; None = within a few % of its threshold there, so not pinned (see REVERSAL.md).
EXPECTED = {
    "default": (True, True, True),
    "coulomb_0": (True, False, True),        # NCSMC saturates 12 %, joint-1 ratio 1.08
    "coulomb_0.5": (True, None, True),       # ratio 0.93 / 0.60, NCSMC saturates 2 %
    "coulomb_2": (False, False, True),       # friction damps NSMC's limit cycle
    "coulomb_3.4": (False, None, None),      # ratios 0.86 / 0.84; rms ratio 1.04
    "inertia_0.135": (True, True, True),
    "tustin": (True, True, True),
    "filter_angle": (False, False, False),   # both lose the arm (over-speed)
    "filter_angle_nolimits": (True, False, False),
    "filter_angle_only": (False, False, False),
    "filter_angle_only_nolimits": (False, False, False),
    "no_filter": (False, True, False),
}


def test_every_benchmark_case_has_a_pinned_verdict():
    assert set(EXPECTED) == set(rev.CASE_BY_KEY)


@pytest.mark.parametrize("key", list(EXPECTED))
def test_verdicts_of_the_reversal_benchmark(key):
    row = rev.compute_row(key)
    got = (row.nsmc_saturates, row.ncsmc_cuts_tv, row.ncsmc_tracks_better)
    for name, want, have in zip(("nsmc_saturates", "ncsmc_cuts_tv", "ncsmc_tracks_better"),
                                EXPECTED[key], got, strict=True):
        if want is not None:
            assert have == want, f"{key}: {name} is {have}, REVERSAL.md says {want}"
    assert row.holds == (key in ("default", "inertia_0.135", "tustin"))


def test_filtering_the_angle_loses_the_arm():
    """docs/paper.md: with filter_angle=True both lose the arm; without limits NCSMC spins."""
    row = rev.compute_row("filter_angle")
    for run in (row.nsmc, row.ncsmc):
        assert run.lost is not None and "max_speed" in run.lost
    free = rev.compute_row("filter_angle_nolimits")
    assert free.nsmc.lost is None and free.ncsmc.lost is None
    np.testing.assert_allclose(free.ncsmc.rms_error, [3.75, 5.44], rtol=0.05)
    assert np.all(free.ncsmc.saturation > 0.9)
    assert free.ncsmc.peak_speed > 4 * 10.5  # far beyond the motor's limit: the arm spins
    np.testing.assert_allclose(free.nsmc.rms_error, [0.32, 0.64], rtol=0.05)
    assert free.nsmc.peak_speed > 10.5  # why the limits stop NSMC too


def test_tustin_changes_little():
    z, t = rev.compute_row("default"), rev.compute_row("tustin")
    np.testing.assert_allclose(t.ncsmc.tv_rate, z.ncsmc.tv_rate, rtol=0.1)
    np.testing.assert_allclose(t.nsmc.saturation[0], z.nsmc.saturation[0], atol=0.05)


def test_reversal_benchmark_cli_writes_its_table(tmp_path):
    out = tmp_path / "REVERSAL.md"
    assert rev.main(["--out", str(out), "--duration", "2"]) == 0
    text = out.read_text()
    assert text.count("\n| ") == len(rev.CASES) + 1  # header + one row per case
    loop = text.split("## The verdict against the loop's delay")[1]
    assert sum(line.startswith(("0 |", "1 |", "2 |", "3 |", "4 |", "6 |"))
               for line in loop.splitlines()) == len(rev.LOOP_CASES)
    assert "bench_reversal.py --out" in text and "--duration 2" in text


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf"], ids=lambda b: f"reversal-duration-{b}")
def test_reversal_benchmark_rejects_bad_duration(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        rev.main(["--duration", bad])
    assert exc.value.code == 2
    assert "--duration" in capsys.readouterr().err


# ---------------------------------------------------------------- docs/reliability.md, "Security"

_ROOT = Path(__file__).resolve().parents[1]


class _Payload:
    """Unpickling this creates ``marker``: proof that a loader ran pickled code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _settings_loaders():
    return [
        ("gains-json", "gains.json", tg.Gains.load, "gains"),
        ("gains-toml", "gains.toml", tg.Gains.load, "gains"),
        ("scenario-toml", "scenario.toml", tg.Scenario.load, "scenario"),
        ("space-toml", "space.toml", tuning.space.load_space, "space"),
        ("train-config-toml", "config.toml", lambda p: agents.config.load_config(path=p),
         "--config"),
        ("agent-settings-json", "agent.json", agents.model_io.load_settings, "--model"),
    ]


_LOADER_IDS = ["gains-json", "gains-toml", "scenario-toml", "space-toml", "train-config-toml",
               "agent-settings-json"]


# protocol 0 is ASCII (it reaches the TOML/JSON parser), protocol 4 binary (not UTF-8)
@pytest.mark.parametrize("protocol", [0, 4], ids=["pickle-ascii", "pickle-binary"])
@pytest.mark.parametrize("i", range(len(_LOADER_IDS)), ids=_LOADER_IDS)
def test_settings_loaders_never_unpickle_a_pickle_payload(i, protocol, tmp_path):
    case, fname, load, name = _settings_loaders()[i]
    marker = tmp_path / "ran"
    path = tmp_path / fname
    path.write_bytes(pickle.dumps(_Payload(marker), protocol=protocol))
    assert pickle.loads(path.read_bytes()) is not None and marker.exists()  # the payload works
    marker.unlink()
    if fname == "agent.json":
        (tmp_path / "agent.zip").write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip
    with pytest.raises(ValueError, match=name) as exc:
        load(path)
    assert fname in str(exc.value)  # names the argument and the file
    assert not marker.exists(), case


def test_package_code_calls_no_unsafe_loader():
    """docs/reliability.md: beyond SB3's load and load_replay_buffer, no pickle, np.load or
    torch.load."""
    bad = re.compile(r"^\s*(import|from)\s+(pickle|cloudpickle|dill|marshal|shelve|joblib)\b"
                     r"|\b(np|numpy|torch)\.load\(|\beval\(|\bexec\(", re.M)
    hits = [f"{p.relative_to(_ROOT)}: {m.group(0).strip()}"
            for pkg in ("twolink_gym", "tuning", "agents") for p in (_ROOT / pkg).rglob("*.py")
            for m in bad.finditer(p.read_text(encoding="utf-8"))]
    assert hits == []
    unpickling = sorted(str(p.relative_to(_ROOT)) for p in (_ROOT / "agents").rglob("*.py")
                        if re.search(r"load_replay_buffer\(|\bcls\.load\(",
                                     p.read_text(encoding="utf-8")))
    assert unpickling == ["agents/model_io.py", "agents/training.py"]  # docs/reliability.md's table


def test_optuna_cmaes_stores_a_pickle_in_the_study():
    """docs/reliability.md: a CMA-ES study's storage holds pickled optimizers (so it is not
    safe data)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        study = optuna.create_study(sampler=optuna.samplers.CmaEsSampler(seed=0, popsize=2))
        study.optimize(lambda t: t.suggest_float("x", -1, 1) ** 2
                       + t.suggest_float("y", -1, 1) ** 2, n_trials=4)
    first = [t.system_attrs["cma:optimizer:0"] for t in study.trials
             if "cma:optimizer:0" in t.system_attrs]
    assert first and first[0].startswith("80")  # hex of a pickle's PROTO opcode, 0x80


# --- the verdict against the loop's delay and measurement noise (REVERSAL.md's third table) ---
# Pinned: the findings that held on every seed of the benchmark (docs/paper.md, "The verdict
# against the loop's delay and measurement noise"), each with its margin there.

def _loop_case(delay: int, noise: str):
    return next(c for c in rev.LOOP_CASES if c.delay_periods == delay
                and c.noise_label.startswith(noise))


def test_one_control_period_of_delay_keeps_the_papers_picture():
    """1.25 ms of delay: NSMC on the limit 50 % (threshold 10 %), NCSMC's tv_rate 0.66 / 0.42
    of NSMC's (threshold 0.9) with joint 1 on the limit 0.25 % (threshold 1 %), tracking better
    on both joints (ratios 0.26 / 0.28)."""
    row = rev.compute_loop_row(_loop_case(1, "no"))
    (v,) = row.verdicts()
    assert v.holds, (v.tv_ratio, v.ncsmc.saturation, v.rms_ratio)


def test_two_control_periods_of_delay_put_ncsmc_in_a_saturated_limit_cycle():
    """2.5 ms of delay, with and without noise: NCSMC's joint 1 on the limit 36-39 % of the time
    on every seed (the verdict allows 1 %), so it no longer cuts NSMC's chattering."""
    for noise in ("no", "angle", "speed", "both"):
        for v in rev.compute_loop_row(_loop_case(2, noise)).verdicts():
            assert v.ncsmc.saturation[0] > 0.2, (noise, v.ncsmc.saturation)
            assert not v.ncsmc_cuts_tv


def test_angle_noise_of_two_hall_quanta_makes_ncsmc_chatter_more_than_nsmc():
    """Without delay, on every seed: NCSMC's joint-1 tv_rate 1.9-2.4x NSMC's, while it still
    tracks better on both joints."""
    for v in rev.compute_loop_row(_loop_case(0, "angle")).verdicts():
        assert v.tv_ratio[0] > 1.3, v.tv_ratio
        assert v.ncsmc_tracks_better, v.rms_ratio
