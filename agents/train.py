"""``twolink train``: an SB3 agent on the native vector env, with validation and selection.

:func:`train` builds the env of the config through the SB3 adapter
(:func:`twolink_gym.envs.sb3.make_sb3_vec_env`: N arms in one batched kernel call per step,
SAME_STEP autoreset, wrapped in SB3's ``VecMonitor`` for episode statistics), the SB3 model
(:func:`agents.algorithms.build_model`, the policy started at zero output), and learns for
``train.steps`` env steps with

- SB3's progress bar and TensorBoard logs (``OUT/tb``);
- validation on held-out worlds (``train.eval_seeds``) every ``train.eval_freq`` steps, the
  kept model chosen by :mod:`agents.selection` (``OUT/best_model.zip`` + ``.json``);
- checkpoints every ``train.checkpoint_freq`` steps (``OUT/checkpoints/``);
- the training curve (``OUT/curve.csv``, ``OUT/training_curve.png``), the effective config
  (``OUT/config.toml``) and a summary (``OUT/summary.json``).

Every file is written atomically (temporary file, then rename). ``train(..., resume=True)``
(``twolink train --resume OUT``) continues a killed run from its newest complete checkpoint
to ``train.steps``; :mod:`agents.checkpoints` lists what that restores and what not.

ONE seed drives everything (``train.seed``): torch, numpy and SB3's action sampling, and the
training envs (env i starts from ``seed + i`` and draws each episode's world from its own
``np_random``). Same config, same seed, same machine: the same model.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_write_text, ensure_dir, read_settings

from .config import AgentConfig
from .evaluate import (
    COMMON_ENV_KEYS,
    EpisodeResults,
    PolicyEntry,
    baseline_entry,
    make_env,
    run_episodes,
)
from .model_io import AgentSettings, save_agent, versions

__all__ = ["TrainResult", "baseline_for", "env_settings", "resume_config", "train"]


@dataclass
class TrainResult:
    """What :func:`train` wrote and measured."""

    out: Path
    best: Path
    final: Path
    curve: Path
    figure: Path
    rows: list[dict[str, Any]]
    baseline: dict[str, float]
    wall_s: float
    eval_s: float
    training_worlds: list[int] = field(default_factory=list)


def env_settings(env_id: str, env_kwargs: dict[str, Any]) -> tuple[dict[str, Any], Any]:
    """The env's own plain-data settings (``EnvConfig.to_dict()`` without ``episode_metrics``)
    and a probe env (unwrapped single env; close it). A setting the env refuses is a
    ``ValueError`` prefixed with ``env_kwargs`` (the config table it came from)."""
    try:
        probe = make_env(env_id, env_kwargs)
    except ValueError as exc:
        raise ValueError(f"env_kwargs: {exc}") from None
    settings = probe.config.to_dict()
    settings.pop("episode_metrics", None)
    return settings, probe


def baseline_for(env: str, probe: Any, settings: dict[str, Any]) -> PolicyEntry:
    """The reference baseline of an agent on env ``env``: the agent's own action 0. On
    ``residual`` the base controller with its gains; on ``gains`` the controller it tunes with
    the gains of action 0 (the centres of the ranges: the paper's for NCSMC by default); on
    ``torque`` (no action 0 baseline) NCSMC with the paper's gains."""
    common = {k: v for k, v in settings.items() if k in COMMON_ENV_KEYS}
    if env in ("residual", "gains"):  # base_gains: the gains the env runs at action 0
        return baseline_entry(probe.controller_name, common, gains=probe.base_gains)
    return baseline_entry("ncsmc", common)


def resume_config(out: str | Path) -> AgentConfig:
    """The config of the run in folder ``out`` (its ``config.toml``), to resume it."""
    path = Path(out) / "config.toml"
    if not Path(out).is_dir():
        raise ValueError(f"--resume: no such run folder {str(out)!r}")
    if not path.is_file():
        raise ValueError(f"--resume: {str(out)!r} holds no config.toml: not a twolink train "
                         "output folder")
    return AgentConfig.from_dict(read_settings(path, "--resume", formats=("toml",)),
                                 source=f"--resume {path}")


def train(cfg: AgentConfig, out: str | Path, *, command: str | None = None,
          verbose: int = 0, resume: bool = False) -> TrainResult:
    """Train ``cfg`` into folder ``out`` (see the module docstring); ``resume``: continue the
    run in ``out`` from its newest complete checkpoint (``cfg`` must be its config,
    :func:`resume_config`)."""
    import torch
    from stable_baselines3.common.vec_env import VecMonitor

    from twolink_gym.envs.sb3 import make_sb3_vec_env

    from . import checkpoints as ck
    from .algorithms import build_model
    from .callbacks import CURVE_COLUMNS, ValidationCallback, WorldLogCallback
    from .curves import plot_training_curve, write_curve
    from .model_io import load_model

    out = ensure_dir(out, "--resume" if resume else "--out")
    ckdir = out / "checkpoints"
    torch.set_num_threads(cfg.train.torch_threads)
    t = cfg.train
    off_policy = cfg.algo in ("sac", "td3")
    start: tuple[int, dict[str, Any]] | None = None
    if resume:
        start = ck.newest_complete(ckdir, off_policy)
        if start[0] >= t.steps:
            raise ValueError(f"--resume {out}: the newest checkpoint is at step {start[0]}, "
                             f"train.steps is {t.steps}: nothing left to train")
    settings, probe = env_settings(cfg.env_id, cfg.env_kwargs)
    try:
        layout = probe.observation_layout.to_dict()
        action_dim = int(probe.action_space.shape[0])
        base = baseline_for(cfg.env, probe, settings)
    finally:
        probe.close()
    overlap = sorted(set(t.eval_seeds) & set(range(100, 110)))
    if overlap:
        raise ValueError(f"train.eval_seeds must not include the test worlds 100-109 that "
                         f"twolink evaluate reports by default, got {overlap}")
    venv = VecMonitor(make_sb3_vec_env(cfg.env_id, t.n_envs, seed=t.seed,
                                       **{**settings, "episode_metrics": False}))
    try:  # build the model first: a bad [model] or [policy] entry fails before any episode
        if start is None:
            model = build_model(cfg, venv, tensorboard_log=str(out / "tb"), verbose=verbose)
        else:
            n0, state = start
            p = ck.checkpoint_paths(ckdir, n0)
            model = load_model(p["zip"], cfg.algo, name="--resume", env=venv,
                               tensorboard_log=str(out / "tb"), verbose=verbose)
            if int(model.num_timesteps) != n0:
                raise ValueError(f"--resume: {p['zip']} holds step {model.num_timesteps}, "
                                 f"not {n0}")
            if off_policy:
                model.load_replay_buffer(p["replay"])
            venv.venv._reset_seeds()  # SB3's load seeded the next reset: continue instead
            ck.restore_env_generators(venv, state["env_generators"])
    except BaseException:
        venv.close()
        raise
    baseline: EpisodeResults = run_episodes(base.policy, base.env_id, base.env_kwargs,
                                            t.eval_seeds)
    ref = {"name": base.name, "gains": base.env_kwargs.get("gains"),
           "rms_error": baseline.overall("rms_error"), "tv_rate": baseline.overall("tv_rate"),
           "return": float(baseline.returns.mean())}
    worlds = WorldLogCallback()
    cfg_dict = cfg.to_dict()
    resumes: list[dict[str, Any]] = []
    if start is None:  # a new run: an earlier run's checkpoints in OUT cannot be resumed
        ck.prune(ckdir, None)
        atomic_write_text(out / "config.toml", _toml(cfg_dict), "--out")
    else:
        resumes = [*start[1].get("resumes", []), {"from_step": start[0], "command": command}]
        command = start[1].get("command")
        worlds.seeds = [int(k) for k in start[1]["training_worlds"]]

    def save(model: Any, path: Path, extra: dict[str, Any]) -> None:
        info = {"command": command, "seed": t.seed, "config": cfg_dict,
                "validation_seeds": list(t.eval_seeds), "validation_baseline": ref,
                "training_worlds": list(worlds.seeds), **({"resumes": resumes} if resumes
                                                          else {}), **extra}
        save_agent(model, path, AgentSettings(
            algo=cfg.algo, env=cfg.env, env_id=cfg.env_id, env_kwargs=settings,
            observation_layout=layout, action_dim=action_dim, train=info, versions=versions()))

    curve_path = out / "curve.csv"
    fig_path = out / "training_curve.png"

    def checkpoint(model: Any, n: int) -> None:
        save(model, ckdir / f"step_{n}", {"timesteps": n})
        state = {"command": command, "resumes": resumes, "rng": ck.get_rng_state(),
                 "action_space": model.action_space.np_random.bit_generator.state,
                 "env_generators": ck.env_generators(venv),
                 "training_worlds": list(worlds.seeds), **validation.state()}
        ck.write_checkpoint_extras(ckdir, n, model, out / "best_model"
                                   if validation.best_row is not None else None, state)
        ck.prune(ckdir, n)

    validation = ValidationCallback(
        cfg.env_id, settings, t.eval_seeds, baseline, out, save, eval_freq=t.eval_freq,
        checkpoint_freq=t.checkpoint_freq, tv_margin=t.tv_margin,
        on_row=lambda rows: write_curve(rows, curve_path, CURVE_COLUMNS),
        checkpoint=checkpoint)
    steps_left = t.steps
    if start is not None:
        n0, state = start
        validation.restore(state)
        ck.restore_best(ckdir, n0, out)
        write_curve(validation.rows, curve_path, CURVE_COLUMNS)
        ck.restore_rng_state(state["rng"])
        model.action_space.np_random.bit_generator.state = state["action_space"]
        steps_left = t.steps - n0
    t0 = time.perf_counter()
    try:
        model.learn(total_timesteps=steps_left, callback=[worlds, validation],
                    progress_bar=t.progress_bar, tb_log_name=cfg.algo,
                    reset_num_timesteps=start is None)
        wall = validation.wall() if start is not None else time.perf_counter() - t0
        final = out / "final_model"
        save(model, final, {"timesteps": int(model.num_timesteps)})
    finally:
        venv.close()
    leaked = sorted(set(worlds.seeds) & (set(t.eval_seeds) | set(range(100, 110))))
    plot_training_curve(validation.rows, ref["rms_error"], ref["tv_rate"], fig_path,
                        title=f"{cfg.algo.upper()} on {cfg.env_id}, seed {t.seed}")
    summary = {"command": command, "wall_s": wall, "validation_s": validation.eval_seconds,
               "timesteps": int(model.num_timesteps), "baseline_validation": ref,
               "kept": validation.best_row, "training_episodes": len(worlds.seeds),
               "training_worlds_in_held_out_sets": leaked, "resumes": resumes}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n", "--out")
    return TrainResult(out=out, best=out / "best_model", final=final, curve=curve_path,
                       figure=fig_path, rows=validation.rows, baseline=ref, wall_s=wall,
                       eval_s=validation.eval_seconds, training_worlds=list(worlds.seeds))


def _toml(data: dict[str, Any]) -> str:
    import tomli_w

    return tomli_w.dumps(data)
