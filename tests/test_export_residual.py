"""The exported residual controller (NCSMC + the shipped SAC agent's network) in the loop.

``export_residual`` writes the base controller and ``twolink_residual.h/.c``; these tests
compile them with the system ``cc`` and run them as the simulator's controller with
``run_in_loop`` (every Hall sample, every control step) on three ``uncertain`` worlds:

- driven by the same network the C holds, the env (``Residual-v0`` with the agent's settings)
  and the C in the loop give the same torques bit for bit: observation builder, decision
  timing, action filter, residual scale, residual-before-limit and base controller are the
  env's;
- the C network gives the SB3 actor's deterministic actions to float32 round-off on every
  observation of those runs, and the C in the loop gives the ``twolink evaluate`` metrics of
  the SB3 zip to the spread that round-off makes (the loop amplifies a one-ulp change of one
  action through Hall quantisation and the switching law: SB3's own metrics move by as much
  when only the number of worlds it evaluates together changes);
- the float32 export keeps the arm on all three worlds.
"""

from __future__ import annotations

import ctypes
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cc_util import require_compiler

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from agents.episodes import make_env, run_episodes
from agents.model_io import load_agent, shipped_model
from agents.portable import policy_from_model
from twolink_gym.export import build_shared
from twolink_gym.export.c_policy import (
    RESIDUAL_HEADER,
    RESIDUAL_SOURCE,
    ResidualExport,
    export_residual,
)
from twolink_gym.export.cbuild import STRICT_FLAGS, load_library
from twolink_gym.export.loop import LoopRun, run_in_loop
from twolink_gym.export.policy import MLPPolicy

SEEDS = (100, 101, 102)
KEYS = ("rms_error", "tv_rate")

require_compiler()


# --- helpers ------------------------------------------------------------------------------


class ResidualBank:
    """The exported residual controller of one library as a ``run_in_loop`` callback: one
    ``twolink_residual_state`` per arm. Logs the observation and action of every decision."""

    def __init__(self, library: Path, n_arms: int, trajectories: list[Any],
                 preview: tuple[float, ...]) -> None:
        lib = load_library(library)
        vp = ctypes.c_void_p
        lib.twolink_residual_state_size.restype = ctypes.c_size_t
        lib.twolink_real_size.restype = ctypes.c_size_t
        for name, n in (("twolink_residual_init", 3), ("twolink_residual_sense", 2),
                        ("twolink_residual_control", 6), ("twolink_residual_observe", 6),
                        ("twolink_residual_policy", 2), ("twolink_residual_preview_times", 1)):
            getattr(lib, name).argtypes = [vp] * n
            getattr(lib, name).restype = None
        self.lib = lib
        self.dtype = np.dtype(np.float32 if lib.twolink_real_size() == 4 else np.float64)
        size = int(lib.twolink_residual_state_size())
        self.states = [np.zeros(-(-size // 8), dtype=np.float64) for _ in range(n_arms)]
        self.n_arms = n_arms
        self.trajectories = trajectories
        self.preview = np.array(preview, dtype=np.float64)
        p = np.zeros(len(preview))
        lib.twolink_residual_preview_times(p.ctypes.data)
        assert np.array_equal(p, self.preview)
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.K = int(re.search(r"DECISION_PERIOD (\d+)", Path(library).parent.joinpath(
            RESIDUAL_HEADER).read_text()).group(1))  # type: ignore[union-attr]  # always there

    def _a(self, x: Any) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=self.dtype)

    def init(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        for i, s in enumerate(self.states):
            a, b = self._a(q0[i]), self._a(dq0[i])  # kept alive over the call
            self.lib.twolink_residual_init(s.ctypes.data, a.ctypes.data, b.ctypes.data)

    def __call__(self, k: int, t: float, samples: np.ndarray, qd: np.ndarray,
                 dqd: np.ndarray, ddqd: np.ndarray) -> np.ndarray:
        tau = np.zeros((self.n_arms, 2))
        out = np.zeros(2, dtype=self.dtype)
        lib = self.lib
        for i, s in enumerate(self.states):
            sp = s.ctypes.data
            for m in range(samples.shape[1]):
                q = self._a(samples[i, m])  # kept alive over the call
                lib.twolink_residual_sense(sp, q.ctypes.data)
            ahead = self.trajectories[i].evaluate(t + self.preview)[0]  # (n_preview, 2)
            a, b, c, pv = (self._a(qd[i]), self._a(dqd[i]), self._a(ddqd[i]),
                           self._a(ahead.reshape(-1)))
            if k % self.K == 0:
                obs = np.zeros(20, dtype=np.float32)
                act = np.zeros(2, dtype=self.dtype)
                lib.twolink_residual_observe(sp, a.ctypes.data, b.ctypes.data, c.ctypes.data,
                                             pv.ctypes.data, obs.ctypes.data)
                lib.twolink_residual_policy(obs.ctypes.data, act.ctypes.data)
                self.obs.append(obs)
                self.actions.append(act.astype(np.float64))
            lib.twolink_residual_control(sp, a.ctypes.data, b.ctypes.data, c.ctypes.data,
                                         pv.ctypes.data, out.ctypes.data)
            tau[i] = out
        return tau


class CNetworkPolicy:
    """The C network (``twolink_residual_policy``) with SB3's ``predict`` signature."""

    def __init__(self, bank: ResidualBank) -> None:
        self.bank = bank

    def predict(self, obs: np.ndarray, **_: Any) -> tuple[np.ndarray, None]:
        out = np.zeros((obs.shape[0], 2), dtype=np.float32)
        for r, o in enumerate(np.ascontiguousarray(obs, dtype=np.float32)):
            act = np.zeros(2, dtype=self.bank.dtype)
            self.bank.lib.twolink_residual_policy(o.ctypes.data, act.ctypes.data)
            out[r] = act
        return out, None


def run_exported(export: ResidualExport, library: Path) -> tuple[LoopRun, ResidualBank]:
    cfg = export.settings.config
    traj = [cfg.trajectory] * len(SEEDS)
    bank = ResidualBank(library, len(SEEDS), traj, export.settings.preview)
    run = run_in_loop(bank, cfg.scenario, list(SEEDS), traj, cfg.duration, init=bank.init)
    return run, bank


def metric_table(run_metrics: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    return {k: np.array([np.asarray(m[k], dtype=np.float64) for m in run_metrics])
            for k in KEYS}


def rel_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    return max(float(np.max(np.abs(a[k] - b[k]) / np.abs(b[k]))) for k in KEYS)


# --- fixtures -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def agent() -> tuple[Any, Any]:
    return load_agent(shipped_model("residual_sac"))


@pytest.fixture(scope="module")
def policy(agent: tuple[Any, Any]) -> MLPPolicy:
    return policy_from_model(agent[0])


def _export(tmp: Path, policy: MLPPolicy, settings: Any, float32: bool
            ) -> tuple[ResidualExport, Path]:
    ex = export_residual(policy, settings.env_kwargs, tmp, float32=float32)
    lib = build_shared(list(ex.sources), tmp / "libresidual.so", include_dirs=[tmp],
                       strict=True)
    return ex, lib


@pytest.fixture(scope="module")
def double_run(tmp_path_factory: pytest.TempPathFactory, agent: tuple[Any, Any],
               policy: MLPPolicy) -> tuple[ResidualExport, Path, LoopRun, ResidualBank]:
    ex, lib = _export(tmp_path_factory.mktemp("residual64"), policy, agent[1], False)
    run, bank = run_exported(ex, lib)
    return ex, lib, run, bank


@pytest.fixture(scope="module")
def sb3_results(agent: tuple[Any, Any]) -> Any:
    model, settings = agent
    return run_episodes(model, settings.env_id, settings.env_kwargs, SEEDS,
                        record_seed=SEEDS[0])


# --- the files ----------------------------------------------------------------------------


def test_files_and_api(double_run: tuple[ResidualExport, Path, LoopRun, ResidualBank]
                       ) -> None:
    ex, lib, _, _ = double_run
    names = [p.name for p in ex.paths]
    assert names == ["twolink_controller.h", "twolink_controller.c", RESIDUAL_HEADER,
                     RESIDUAL_SOURCE]
    assert lib.is_file()  # built with -Wall -Wextra -Werror -pedantic
    assert "-Werror" in STRICT_FLAGS
    src = (ex.base.folder / RESIDUAL_SOURCE).read_text()
    assert re.findall(r"#include [<\"](\S+)[>\"]", src) == ["math.h", RESIDUAL_HEADER]
    assert "malloc" not in src
    assert re.findall(r"^static (?!const)[^(]*[;=]", src, re.M) == []  # no mutable globals
    assert "static const float tlr_w0[1280]" in src  # the weights as const arrays (20 x 64)
    st = ex.settings
    assert st.decision_period == 8 and st.residual_scale == 5.0 and st.preview == (0.05, 0.1)
    assert st.alpha == pytest.approx(1 - np.exp(-2 * np.pi * 5.0 * 0.01))


def test_bad_input(tmp_path: Path, agent: tuple[Any, Any], policy: MLPPolicy) -> None:
    kw = agent[1].env_kwargs
    with pytest.raises(ValueError, match="policy must be an MLPPolicy"):
        export_residual("net", kw, tmp_path)  # type: ignore[arg-type]  # the bad input
    small = MLPPolicy(weights=(np.zeros((2, 19), np.float32),), biases=(np.zeros(2, np.float32),),
                      activation="relu", squash=True)
    with pytest.raises(ValueError, match="takes 19 inputs"):
        export_residual(small, kw, tmp_path)
    with pytest.raises(ValueError, match="unknown keyword"):
        export_residual(policy, {**kw, "torque_scale": 3.0}, tmp_path)
    with pytest.raises(ValueError, match="env_settings must be a dict"):
        export_residual(policy, "residual", tmp_path)  # type: ignore[arg-type]  # bad input
    assert not (tmp_path / RESIDUAL_SOURCE).exists()


# --- in the loop --------------------------------------------------------------------------


def test_env_with_the_c_network_equals_c_in_loop(
        double_run: tuple[ResidualExport, Path, LoopRun, ResidualBank],
        agent: tuple[Any, Any]) -> None:
    """Same network, same numbers: the env and the C in the loop agree bit for bit."""
    ex, _, run, bank = double_run
    settings = agent[1]
    net = CNetworkPolicy(bank)
    for i, seed in enumerate(SEEDS):
        env = make_env(settings.env_id, settings.env_kwargs)
        obs, _ = env.reset(options={"scenario_seed": seed})
        env_obs = [obs]
        done = False
        while not done:
            a, _ = net.predict(obs[None])
            obs, _, term, trunc, info = env.step(a[0])
            env_obs.append(obs)
            done = term or trunc
        assert not term
        rec = env.episode_record()
        n = rec["tau"].shape[0]
        assert n == run.tau.shape[1]
        np.testing.assert_array_equal(run.tau[i], rec["tau"])
        np.testing.assert_array_equal(run.q[i], rec["q"])
        c_obs = np.array(bank.obs[i::len(SEEDS)])
        np.testing.assert_array_equal(c_obs, np.array(env_obs[:len(c_obs)]))
        for k in KEYS:
            np.testing.assert_allclose(run.metrics[i][k], info["metrics"][k], rtol=1e-12)
        env.close()


def test_reproduces_the_sb3_agent(double_run: tuple[ResidualExport, Path, LoopRun,
                                                    ResidualBank],
                                  agent: tuple[Any, Any], sb3_results: Any) -> None:
    """The C network is the SB3 actor to float32 round-off, and the C controller's metrics are
    ``twolink evaluate``'s to the spread that round-off makes in the loop."""
    model, settings = agent
    _, _, run, bank = double_run
    assert not run.diverged.any()
    obs = np.array(bank.obs)
    c_act = np.array(bank.actions)
    sb3_act, _ = model.predict(obs, deterministic=True)
    act_diff = float(np.max(np.abs(c_act - sb3_act)))
    assert act_diff <= 1e-5  # float32 round-off of the 64-wide layers (about 6e-8 an ulp)
    c_metrics = metric_table(run.metrics)
    sb3 = {k: sb3_results.metrics[k] for k in KEYS}
    d_c = rel_diff(c_metrics, sb3)
    # SB3's own metrics with another evaluation batch (one world at a time): float32
    # round-off of the torch actor depends on the batch size
    solo = [run_episodes(model, settings.env_id, settings.env_kwargs, [s]) for s in SEEDS]
    sb3_solo = {k: np.concatenate([r.metrics[k] for r in solo]) for k in KEYS}
    d_solo = rel_diff(sb3_solo, sb3)
    print(f"\nC action vs SB3 predict: max |diff| = {act_diff:.3g} over {len(obs)} "
          f"observations ({np.mean(c_act == sb3_act):.1%} equal)")
    print(f"C in the loop vs twolink evaluate (SB3 zip): max relative diff {d_c:.3g}")
    print(f"SB3, one world at a time vs three together: max relative diff {d_solo:.3g}")
    for k in KEYS:
        print(f"  {k}: C {np.round(c_metrics[k], 6).tolist()}  SB3 {np.round(sb3[k], 6).tolist()}")
    tau_sb3 = sb3_results.record["tau"]
    d_tau = np.abs(run.tau[0] - tau_sb3)
    first = int(np.argmax(d_tau.max(axis=1) > 1e-3))
    print(f"  torque, world {SEEDS[0]}: max |diff| {d_tau[:8].max():.3g} N m over the first "
          f"decision, {d_tau[:800].max():.3g} N m over the first second (first > 1 mN m at "
          f"step {first}), {d_tau.max():.3g} N m over the episode")
    assert d_tau[:8].max() <= 1e-5
    # The loop is chaotic: the C actions equal SB3's to float32 round-off (above), the torques
    # agree to 1 mN m for the first 4545 control steps of world 100, and then the round-off
    # has grown into another pattern of the agent's switching bursts: world 100's joint-1
    # tv_rate is 229 N m/s in C against 193 through SB3 (0.18 relative, measured with the
    # five-seed shipped agent; 0.05 held for the 200k-step agent shipped before it).
    assert d_c <= 0.25
    assert not sb3_results.diverged.any()


def test_float32_export_keeps_the_arm(tmp_path: Path, agent: tuple[Any, Any],
                                      policy: MLPPolicy,
                                      double_run: tuple[ResidualExport, Path, LoopRun,
                                                        ResidualBank]) -> None:
    ex, lib = _export(tmp_path, policy, agent[1], True)
    assert "typedef float twolink_real;" in ex.base.header.read_text()
    run, bank = run_exported(ex, lib)
    assert bank.dtype == np.float32
    assert not run.diverged.any()
    m32 = metric_table(run.metrics)
    m64 = metric_table(double_run[2].metrics)
    d = rel_diff(m32, m64)
    print(f"\nfloat32 vs double export in the loop: max relative metric change {d:.3g}")
    for k in KEYS:
        print(f"  {k}: float32 {np.round(m32[k], 6).tolist()}  double "
              f"{np.round(m64[k], 6).tolist()}")
    assert np.all(m32["rms_error"] <= 1.05 * m64["rms_error"])  # tracking kept (0.3 % apart)
    assert d <= 0.2
