"""``twolink train``: an SB3 agent on the native vector env, with validation and selection.

:func:`train` (behind ``twolink train`` and :func:`agents.train`) builds the env of the config
through the SB3 adapter (:func:`agents.vec_env.make_sb3_vec_env`: N arms in one batched kernel
call per step, SAME_STEP autoreset, wrapped in SB3's ``VecMonitor`` for episode statistics),
the SB3 model (:func:`agents.algorithms.build_model`, the policy started at zero output), and
learns for ``train.steps`` env steps with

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

A run is a :class:`_Session` read in three parts: set-up (the env, the model built or restored
from a checkpoint, the validation baseline, the callbacks), the bookkeeping of a new run or of a
resumed one, and the learn loop; saving an agent and writing a checkpoint are its methods.

Loading this module loads neither torch nor stable-baselines3 (:mod:`agents.api`, which
``twolink --help`` loads through :mod:`agents.cli`, imports it): the methods of a run import
them, and the modules that import them at their top (:mod:`agents.vec_env`,
:mod:`agents.algorithms`, :mod:`agents.callbacks`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, ensure_dir, package_versions, read_settings

from . import checkpoints as ck
from .config import AgentConfig
from .curves import plot_training_curve, write_curve
from .episodes import (
    COMMON_ENV_KEYS,
    EpisodeResults,
    PolicyEntry,
    baseline_entry,
    make_env,
    run_episodes,
)
from .model_io import DEPENDENCIES, AgentSettings, load_model, save_agent

__all__ = ["TrainRun", "baseline_for", "env_settings", "resume_config", "train"]

TEST_WORLDS = range(100, 110)
"""The held-out worlds ``twolink evaluate`` reports by default: never validation worlds."""


@dataclass(frozen=True)
class TrainRun:
    """A finished training run: what :func:`train` wrote and measured.

    - ``config``: the run's settings (as in ``config.toml``);
    - ``out``: the run folder; ``best``, ``final``: the kept and the last agent (paths without
      suffix: ``.zip`` + ``.json``); ``curve``: ``curve.csv``; ``figure``:
      ``training_curve.png``; ``summary_path``: ``summary.json``;
    - ``model``: the SB3 model at the end of training (the final agent, not the kept one);
    - ``rows``: the validation rows of the training curve (``curve.csv``; errors in rad,
      tv_rate in N m/s, wall time in s);
    - ``summary``: the content of ``summary.json``;
    - ``baseline``: the validation baseline (name, gains, mean ``rms_error`` [rad], mean
      ``tv_rate`` [N m/s], mean env return);
    - ``wall_s``: training wall time [s] (over all segments of a resumed run), ``eval_s``: the
      part of it spent on validation [s];
    - ``training_worlds``: the ``scenario_seed`` of every training episode.
    """

    config: AgentConfig
    out: Path
    best: Path
    final: Path
    curve: Path
    figure: Path
    summary_path: Path
    model: Any
    rows: tuple[dict[str, Any], ...]
    summary: dict[str, Any]
    baseline: dict[str, Any]
    wall_s: float
    eval_s: float
    training_worlds: tuple[int, ...] = ()

    @property
    def kept_row(self) -> dict[str, Any] | None:
        """The validation row of the kept model (``best``), or None."""
        kept = [r for r in self.rows if r["kept"]]
        return kept[-1] if kept else None


def env_settings(env_id: str, env_kwargs: dict[str, Any]) -> tuple[dict[str, Any], Any]:
    """The env's own plain-data settings (``EnvConfig.to_dict()`` without ``episode_metrics``)
    and a probe env (unwrapped single env; close it). A setting the env refuses is a
    ``ValueError`` prefixed with ``env_kwargs`` (the config table it came from)."""
    try:
        probe = make_env(env_id, env_kwargs)
    except ValueError as exc:
        raise InputError(f"env_kwargs: {exc}") from None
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
        raise InputError(f"--resume: no such run folder {str(out)!r}")
    if not path.is_file():
        raise InputError(f"--resume: {str(out)!r} holds no config.toml: not a twolink train "
                         "output folder")
    return AgentConfig.from_dict(read_settings(path, "--resume", formats=("toml",)),
                                 source=f"--resume {path}")


def train(cfg: AgentConfig, out: str | Path, *, command: str | None = None,
          verbose: int = 0, resume: bool = False) -> TrainRun:
    """Train ``cfg`` into folder ``out`` (see the module docstring); ``resume``: continue the
    run in ``out`` from its newest complete checkpoint (``cfg`` must be its config,
    :func:`resume_config`). ``command`` is recorded in the saved agents and ``summary.json``;
    ``verbose``: SB3's verbosity (0, 1, 2). Bad settings are a ``ValueError`` before any
    episode."""
    return _Session(cfg, out, command=command, verbose=verbose, resume=resume).run()


class _Session:
    """One run of :func:`train`: set-up in ``__init__``, then :meth:`run`."""

    def __init__(self, cfg: AgentConfig, out: str | Path, *, command: str | None,
                 verbose: int, resume: bool) -> None:
        import torch  # noqa: PLC0415  optional: the rl extra

        self.cfg = cfg
        self.t = t = cfg.train
        self.out = ensure_dir(out, "--resume" if resume else "--out")
        self.ckdir = self.out / "checkpoints"
        self.curve_path = self.out / "curve.csv"
        self.fig_path = self.out / "training_curve.png"
        self.command = command
        self.resumes: list[dict[str, Any]] = []
        torch.set_num_threads(t.torch_threads)
        self.off_policy = cfg.algo in ("sac", "td3")
        self.start = self._newest_checkpoint() if resume else None
        settings, probe = env_settings(cfg.env_id, cfg.env_kwargs)
        try:
            self.settings = settings
            self.layout = probe.observation_layout.to_dict()
            self.action_dim = int(probe.action_space.shape[0])
            base = baseline_for(cfg.env, probe, settings)
        finally:
            probe.close()
        overlap = sorted(set(t.eval_seeds) & set(TEST_WORLDS))
        if overlap:
            raise InputError(f"train.eval_seeds must not include the test worlds 100-109 that "
                             f"twolink evaluate reports by default, got {overlap}")
        self.venv = self._make_env()
        try:  # the model first: a bad [model] or [policy] entry fails before any episode
            self.model = self._build_model(verbose) if self.start is None \
                else self._restore_model(verbose)
        except BaseException:
            self.venv.close()
            raise
        self.baseline: EpisodeResults = run_episodes(base.policy, base.env_id, base.env_kwargs,
                                                     t.eval_seeds)
        self.ref: dict[str, Any] = {
            "name": base.name, "gains": base.env_kwargs.get("gains"),
            "rms_error": self.baseline.overall("rms_error"),
            "tv_rate": self.baseline.overall("tv_rate"),
            "return": float(self.baseline.returns.mean())}
        self.cfg_dict = cfg.to_dict()
        self.worlds, self.validation = self._callbacks()

    # --- set-up -------------------------------------------------------------------------------

    def _newest_checkpoint(self) -> tuple[int, dict[str, Any]]:
        """(step, state) of the checkpoint a resumed run continues from."""
        start = ck.newest_complete(self.ckdir, self.off_policy)
        if start[0] >= self.t.steps:
            raise InputError(f"--resume {self.out}: the newest checkpoint is at step "
                             f"{start[0]}, train.steps is {self.t.steps}: nothing left to train")
        return start

    def _make_env(self) -> Any:
        """The training env: ``train.n_envs`` arms through the SB3 adapter, in a VecMonitor."""
        from stable_baselines3.common.vec_env import VecMonitor  # noqa: PLC0415  the rl extra

        from .vec_env import make_sb3_vec_env  # noqa: PLC0415  loads SB3 (the rl extra)

        self.adapter = make_sb3_vec_env(self.cfg.env_id, self.t.n_envs, seed=self.t.seed,
                                        **{**self.settings, "episode_metrics": False})
        return VecMonitor(self.adapter)

    def _build_model(self, verbose: int) -> Any:
        """A new model (seeded with ``train.seed``, the policy started at zero output)."""
        from .algorithms import build_model  # noqa: PLC0415  loads SB3 (the rl extra)

        return build_model(self.cfg, self.venv, tensorboard_log=str(self.out / "tb"),
                           verbose=verbose)

    def _restore_model(self, verbose: int) -> Any:
        """The model of the checkpoint, its replay buffer and the arms' world generators."""
        assert self.start is not None
        n0, state = self.start
        p = ck.checkpoint_paths(self.ckdir, n0)
        model = load_model(p["zip"], self.cfg.algo, name="--resume", env=self.venv,
                           tensorboard_log=str(self.out / "tb"), verbose=verbose)
        if int(model.num_timesteps) != n0:
            raise InputError(f"--resume: {p['zip']} holds step {model.num_timesteps}, not {n0}")
        if self.off_policy:
            model.load_replay_buffer(p["replay"])
        self.adapter.drop_pending_seeds()  # SB3's load seeded the next reset: continue instead
        ck.restore_env_generators(self.venv, state["env_generators"])
        return model

    def _callbacks(self) -> tuple[Any, Any]:
        """The training-world log and the validation (selection, checkpoints) callbacks."""
        from .callbacks import (  # noqa: PLC0415  loads SB3 (the rl extra)
            CURVE_COLUMNS,
            ValidationCallback,
            WorldLogCallback,
        )

        def on_row(rows: list[dict[str, Any]]) -> None:
            write_curve(rows, self.curve_path, CURVE_COLUMNS)

        validation = ValidationCallback(
            self.cfg.env_id, self.settings, self.t.eval_seeds, self.baseline, self.out,
            self.save, eval_freq=self.t.eval_freq, checkpoint_freq=self.t.checkpoint_freq,
            tv_margin=self.t.tv_margin, selection=self.t.selection, on_row=on_row,
            checkpoint=self.checkpoint)
        return WorldLogCallback(), validation

    # --- a new run, or the bookkeeping of a resumed one ----------------------------------------

    def _begin_new(self) -> None:
        """A new run: an earlier run's checkpoints in OUT cannot be resumed; write the config."""
        ck.prune(self.ckdir, None)
        atomic_write_text(self.out / "config.toml", _toml(self.cfg_dict), "--out")

    def _restore_state(self) -> None:
        """A resumed run: the bookkeeping, the kept model and the random generators as of the
        checkpoint (:mod:`agents.checkpoints`)."""
        from .callbacks import CURVE_COLUMNS  # noqa: PLC0415  loads SB3 (the rl extra)

        assert self.start is not None
        n0, state = self.start
        self.resumes = [*state.get("resumes", []), {"from_step": n0, "command": self.command}]
        self.command = state.get("command")
        self.worlds.seeds = [int(k) for k in state["training_worlds"]]
        self.validation.restore(state)
        ck.restore_best(self.ckdir, n0, self.out)
        write_curve(self.validation.rows, self.curve_path, CURVE_COLUMNS)
        ck.restore_rng_state(state["rng"])
        self.model.action_space.np_random.bit_generator.state = state["action_space"]

    # --- saving -------------------------------------------------------------------------------

    def save(self, model: Any, path: Path, extra: dict[str, Any]) -> None:
        """Write ``model`` as an agent at ``path`` (``.zip`` + ``.json``) with the run's
        settings and ``extra`` in its ``train`` table."""
        t = self.t
        info = {"command": self.command, "seed": t.seed, "config": self.cfg_dict,
                "validation_seeds": list(t.eval_seeds), "validation_baseline": self.ref,
                "training_worlds": list(self.worlds.seeds),
                **({"resumes": self.resumes} if self.resumes else {}), **extra}
        save_agent(model, path, AgentSettings(
            algo=self.cfg.algo, env=self.cfg.env, env_id=self.cfg.env_id,
            env_kwargs=self.settings, observation_layout=self.layout,
            action_dim=self.action_dim, train=info,
            versions=package_versions(*DEPENDENCIES)))

    def checkpoint(self, model: Any, n: int) -> None:
        """Write checkpoint ``n``: the agent, then the resume files (:mod:`agents.checkpoints`)."""
        self.save(model, self.ckdir / f"step_{n}", {"timesteps": n})
        state = {"command": self.command, "resumes": self.resumes, "rng": ck.get_rng_state(),
                 "action_space": model.action_space.np_random.bit_generator.state,
                 "env_generators": ck.env_generators(self.venv),
                 "training_worlds": list(self.worlds.seeds), **self.validation.state()}
        best = self.out / "best_model" if self.validation.best_row is not None else None
        ck.write_checkpoint_extras(self.ckdir, n, model, best, state)
        ck.prune(self.ckdir, n)

    # --- the learn loop -----------------------------------------------------------------------

    def run(self) -> TrainRun:
        """Learn to ``train.steps`` env steps, save the final agent, write the curve figure
        and ``summary.json``."""
        t, cfg = self.t, self.cfg
        if self.start is None:
            self._begin_new()
            steps_left = t.steps
        else:
            self._restore_state()
            steps_left = t.steps - self.start[0]
        model, validation, worlds = self.model, self.validation, self.worlds
        t0 = time.perf_counter()
        try:
            model.learn(total_timesteps=steps_left, callback=[worlds, validation],
                        progress_bar=t.progress_bar, tb_log_name=cfg.algo,
                        reset_num_timesteps=self.start is None)
            wall = validation.wall() if self.start is not None else time.perf_counter() - t0
            final = self.out / "final_model"
            self.save(model, final, {"timesteps": int(model.num_timesteps)})
        finally:
            self.venv.close()
        leaked = sorted(set(worlds.seeds) & (set(t.eval_seeds) | set(TEST_WORLDS)))
        plot_training_curve(validation.rows, self.ref["rms_error"], self.ref["tv_rate"],
                            self.fig_path, title=f"{cfg.algo.upper()} on {cfg.env_id}, seed "
                                                 f"{t.seed}")
        summary = {"command": self.command, "wall_s": wall,
                   "validation_s": validation.eval_seconds,
                   "timesteps": int(model.num_timesteps), "baseline_validation": self.ref,
                   "kept": validation.best_row, "training_episodes": len(worlds.seeds),
                   "training_worlds_in_held_out_sets": leaked, "resumes": self.resumes}
        summary_path = atomic_write_text(self.out / "summary.json",
                                         json.dumps(summary, indent=1) + "\n", "--out")
        return TrainRun(config=cfg, out=self.out, best=self.out / "best_model", final=final,
                        curve=self.curve_path, figure=self.fig_path, summary_path=summary_path,
                        model=model, rows=tuple(validation.rows), summary=summary,
                        baseline=self.ref, wall_s=wall, eval_s=validation.eval_seconds,
                        training_worlds=tuple(worlds.seeds))


def _toml(data: dict[str, Any]) -> str:
    return tomli_w.dumps(data)
