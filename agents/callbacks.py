"""SB3 callbacks of ``twolink train``: validation with model selection, and the training worlds.

:class:`ValidationCallback` evaluates the deterministic policy on the validation worlds
(``train.eval_seeds``) at the start, every ``train.eval_freq`` env steps and at the end, with
:func:`agents.episodes.run_episodes` (the evaluation function of ``twolink evaluate``); it logs
``val/*`` to TensorBoard, appends a row to the training curve, keeps the best model by
:func:`agents.selection.selection_key` (``best_model.zip`` + ``.json``) and writes periodic
checkpoints (``checkpoints/step_<N>.zip`` + ``.json``, and through ``checkpoint`` the resume
files of :mod:`agents.checkpoints`). :meth:`ValidationCallback.state` and
:meth:`ValidationCallback.restore` carry its bookkeeping across a resume.

:class:`WorldLogCallback` records every training episode's ``scenario_seed`` so that the saved
agent lists the worlds it was trained on and ``twolink evaluate`` can refuse test worlds that
training saw.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from .episodes import EpisodeResults, run_episodes
from .selection import selection_key

__all__ = ["CURVE_COLUMNS", "ValidationCallback", "WorldLogCallback"]

CURVE_COLUMNS = ("timesteps", "wall_s", "val_rms_error", "val_tv_rate", "val_rms_error_j1",
                 "val_rms_error_j2", "val_tv_rate_j1", "val_tv_rate_j2", "val_return",
                 "val_diverged", "train_ep_return", "admissible", "kept")


class WorldLogCallback(BaseCallback):
    """Collects the ``scenario_seed`` of every training episode (from the reset infos of the
    SB3 adapter, at the first reset and at every autoreset)."""

    def __init__(self) -> None:
        super().__init__()
        self.seeds: list[int] = []

    def _adapter(self) -> Any:
        env = self.training_env
        while isinstance(env, VecEnvWrapper):  # VecMonitor & co. keep their own reset_infos
            env = env.venv
        return env

    def _on_training_start(self) -> None:
        for info in getattr(self._adapter(), "reset_infos", []):
            if "scenario_seed" in info:
                self.seeds.append(int(info["scenario_seed"]))

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None and np.any(dones):
            infos = self._adapter().reset_infos
            for i in np.flatnonzero(dones):
                if "scenario_seed" in infos[i]:
                    self.seeds.append(int(infos[i]["scenario_seed"]))
        return True


class ValidationCallback(BaseCallback):
    """Validation, model selection and checkpoints (module docstring).

    ``save``: ``save(model, path_without_suffix, extra_train_info)`` writes an agent with its
    settings (:func:`agents.model_io.save_agent` bound to the run's settings).
    ``checkpoint``: ``checkpoint(model, n)`` writes checkpoint ``n`` (default: the agent only,
    through ``save``).
    """

    def __init__(self, env_id: str, env_kwargs: dict[str, Any], seeds: tuple[int, ...],
                 baseline: EpisodeResults, out: Path, save: Callable[[Any, Path, dict], None],
                 eval_freq: int, checkpoint_freq: int, tv_margin: float = 1.0,
                 selection: str = "tracking",
                 on_row: Callable[[list[dict[str, Any]]], None] | None = None,
                 checkpoint: Callable[[Any, int], None] | None = None) -> None:
        super().__init__()
        self.env_id = env_id
        self.env_kwargs = env_kwargs
        self.seeds = seeds
        self.baseline = baseline
        self.rms_ref = baseline.overall("rms_error")
        self.tv_ref = baseline.overall("tv_rate")
        self.out = out
        self.save = save
        self.eval_freq = eval_freq
        self.checkpoint_freq = checkpoint_freq
        self.tv_margin = tv_margin
        self.selection = selection
        self.on_row = on_row
        self.checkpoint = checkpoint or (lambda model, n: save(
            model, out / "checkpoints" / f"step_{n}", {"timesteps": n}))
        self.resumed = False
        self._wall_before = 0.0
        self.rows: list[dict[str, Any]] = []
        self.best_key: tuple[int, float] | None = None
        self.best_row: dict[str, Any] | None = None
        self._last_eval = -1
        self._last_ckpt = 0
        self._t0 = 0.0
        self.eval_seconds = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter() - self._wall_before
        if not self.resumed:  # a resumed run validated step N before its checkpoint
            self._validate()

    def _on_step(self) -> bool:
        n = self.num_timesteps
        if self.eval_freq and n - self._last_eval >= self.eval_freq:
            self._validate()
        if self.checkpoint_freq and n - self._last_ckpt >= self.checkpoint_freq:
            self._last_ckpt = n
            self.checkpoint(self.model, n)
        return True

    def wall(self) -> float:
        """Seconds of training so far (over all segments of a resumed run)."""
        return time.perf_counter() - self._t0

    def state(self) -> dict[str, Any]:
        """The bookkeeping to carry across a resume (plain data)."""
        return {"rows": [dict(r) for r in self.rows], "best_row": self.best_row,
                "best_key": None if self.best_key is None else list(self.best_key),
                "last_eval": self._last_eval, "last_checkpoint": self._last_ckpt,
                "eval_seconds": self.eval_seconds, "wall_s": self.wall()}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state` (call before ``learn``)."""
        self.rows = [dict(r) for r in state["rows"]]
        self.best_row = state["best_row"]
        key = state["best_key"]
        self.best_key = None if key is None else (int(key[0]), float(key[1]))
        self._last_eval = int(state["last_eval"])
        self._last_ckpt = int(state["last_checkpoint"])
        self.eval_seconds = float(state["eval_seconds"])
        self._wall_before = float(state["wall_s"])
        self.resumed = True

    def _on_training_end(self) -> None:
        if self._last_eval != self.num_timesteps:
            self._validate()

    def _validate(self) -> None:
        t = time.perf_counter()
        self._last_eval = n = self.num_timesteps
        r = run_episodes(self.model, self.env_id, self.env_kwargs, self.seeds)
        rms, tv = r.overall("rms_error"), r.overall("tv_rate")
        div = bool(r.diverged.any())
        key = selection_key(rms, tv, self.rms_ref, self.tv_ref, self.tv_margin, div,
                            rule=self.selection)
        kept = self.best_key is None or key < self.best_key
        buf = getattr(self.model, "ep_info_buffer", None)
        train_ret = float(np.mean([e["r"] for e in buf])) if buf else None
        row = {
            "timesteps": n, "wall_s": time.perf_counter() - self._t0,
            "val_rms_error": rms, "val_tv_rate": tv,
            "val_rms_error_j1": float(r.mean("rms_error")[0]),
            "val_rms_error_j2": float(r.mean("rms_error")[1]),
            "val_tv_rate_j1": float(r.mean("tv_rate")[0]),
            "val_tv_rate_j2": float(r.mean("tv_rate")[1]),
            "val_return": float(r.returns.mean()), "val_diverged": int(r.diverged.sum()),
            "train_ep_return": train_ret,
            "admissible": int(key[0] == 0),
            "kept": int(kept),
        }
        self.rows.append(row)
        for k in ("val_rms_error", "val_tv_rate", "val_return"):
            self.logger.record(f"val/{k[4:]}", row[k])
        self.logger.record("val/rms_vs_baseline", rms / self.rms_ref)
        self.logger.record("val/tv_vs_baseline", tv / self.tv_ref)
        if kept:
            self.best_key = key
            self.best_row = row
            self.save(self.model, self.out / "best_model",
                      {"timesteps": n, "validation": {k: row[k] for k in row if k != "kept"}})
        if self.on_row is not None:
            self.on_row(self.rows)
        self.eval_seconds += time.perf_counter() - t
