"""Resumable checkpoints of ``twolink train`` (``twolink train --resume OUT``).

Every ``train.checkpoint_freq`` env steps the run writes, in ``OUT/checkpoints/``, each file
atomically (temporary file, fsync, rename) and in this order:

1. ``step_<N>.zip`` + ``step_<N>.json``: the agent (SB3's zip: policy, optimizers, SAC's
   entropy coefficient, ``num_timesteps``, learning-rate schedule; and its settings), loadable
   by ``twolink evaluate --model`` like any saved agent;
2. ``step_<N>.replay.pkl``: the replay buffer (SAC, TD3; SB3's ``save_replay_buffer``);
3. ``step_<N>.best.zip`` + ``.json``: the kept model as of step N (hard links to
   ``best_model.*``, no copy);
4. ``step_<N>.resume.json``: the rest of the state (below), written LAST: a checkpoint is
   *complete* when this file exists. A kill while a checkpoint is written leaves it incomplete,
   and ``--resume`` takes the newest complete one.

When checkpoint N is complete, the resume files (2-4) of older checkpoints are deleted (a
replay buffer is large); their agents (1) stay.

What a resume restores, beyond the SB3 zip and the replay buffer:

- the random generators: Python's ``random``, numpy's global generator, torch's CPU generator,
  the action space's (SAC/TD3's random actions before ``learning_starts``), and each training
  arm's world generator, so the worlds after the checkpoint are those the uninterrupted run
  would have drawn next;
- the bookkeeping: the validation rows (``curve.csv`` is rewritten to the rows up to N), the
  kept model and its selection key (``best_model.*`` is put back to the one kept at step N),
  the list of training worlds, the steps of the last validation and checkpoint, and the wall
  time spent so far.

What it does not restore (so a resumed run is deterministic, the same checkpoint giving the
same result, but not bit for bit the uninterrupted run): the episodes in progress at step N
(the arms' simulator, sensor and actuator states: each arm starts its next world, the
abandoned episodes are simply cut short); PPO's partly collected rollout; the position inside
SAC/TD3's ``train_freq`` cycle; TensorBoard events logged after step N by the killed process
(they stay in ``OUT/tb``).
"""

from __future__ import annotations

import base64
import json
import math
import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np

from twolink_gym.errors import InputError
from twolink_gym.files import atomic_output, atomic_write_text

__all__ = ["FORMAT", "checkpoint_paths", "env_generators", "get_rng_state",
           "newest_complete", "prune", "read_state", "restore_best", "restore_env_generators",
           "restore_rng_state", "write_checkpoint_extras"]

FORMAT = "twolink-checkpoint/1"
_STEP = re.compile(r"^step_(\d+)\.resume\.json$")


def checkpoint_paths(folder: Path, n: int) -> dict[str, Path]:
    """The files of checkpoint ``n`` in ``folder`` (``OUT/checkpoints``)."""
    b = f"step_{n}"
    return {"zip": folder / f"{b}.zip", "json": folder / f"{b}.json",
            "replay": folder / f"{b}.replay.pkl", "best_zip": folder / f"{b}.best.zip",
            "best_json": folder / f"{b}.best.json", "state": folder / f"{b}.resume.json"}


# --- random generators ------------------------------------------------------------------------


def get_rng_state() -> dict[str, Any]:
    """Python's, numpy's global and torch's CPU generator states, as JSON-ready data."""
    import torch  # noqa: PLC0415  optional: the rl extra (agents.training loads this module)

    # SB3 samples replay batches and TD3 noise from the legacy global generator
    name, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    version, internal, gauss = random.getstate()
    return {"python": [version, list(internal), gauss],
            "numpy": [name, np.asarray(keys).tolist(), int(pos), int(has_gauss), float(cached)],
            "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode()}


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`get_rng_state`."""
    import torch  # noqa: PLC0415  optional: the rl extra (agents.training loads this module)

    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.array(keys, dtype=np.uint32), pos, has_gauss,  # noqa: NPY002
                         cached))
    raw = np.frombuffer(base64.b64decode(state["torch"]), dtype=np.uint8).copy()
    torch.set_rng_state(torch.from_numpy(raw))


def _arms(venv: Any) -> Any:
    """The twolink native vector env under SB3's wrappers (VecMonitor -> SB3VecEnv -> it)."""
    env = venv
    while hasattr(env, "venv"):
        env = env.venv
    env = getattr(env, "unwrapped", env)
    if not hasattr(env, "arm_rng_states"):
        raise ValueError(f"{type(env).__name__} does not keep one generator per arm: a resumed "
                         "run could not continue its world stream")
    return env


def env_generators(venv: Any) -> list[dict[str, Any] | None]:
    """Each training arm's world generator state (None before its first reset)."""
    return _arms(venv).arm_rng_states()


def restore_env_generators(venv: Any, states: list[dict[str, Any] | None]) -> None:
    """Give each arm the generator of :func:`env_generators`; its next reset (without a seed)
    draws the world the saved run would have drawn next."""
    env = _arms(venv)
    if len(states) != env.num_envs:
        raise InputError(f"the checkpoint has {len(states)} arms' generators, the env "
                         f"{env.num_envs} arms")
    env.set_arm_rng_states(list(states))


# --- state file (JSON; non-finite floats kept as {"nonfinite": "inf"}) -------------------------


def _encode(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return {"nonfinite": repr(x)}
    if isinstance(x, dict):
        return {k: _encode(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_encode(v) for v in x]
    return x


def _decode(d: dict[str, Any]) -> Any:
    if set(d) == {"nonfinite"}:
        return float(d["nonfinite"])
    return d


def read_state(path: Path) -> dict[str, Any]:
    """The resume state of a checkpoint (``ValueError`` if it is not one)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"), object_hook=_decode)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"--resume: cannot read checkpoint state {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"--resume: {path} is not a twolink checkpoint state (format "
                         f"{FORMAT!r})")
    return data


def _link_atomic(src: Path, dst: Path) -> None:
    """``dst`` becomes the content of ``src`` (a hard link where possible), atomically."""
    with atomic_output(dst, "checkpoint") as tmp:
        try:
            os.link(src, tmp)
        except OSError:  # another file system, or no hard links
            tmp.write_bytes(src.read_bytes())


def write_checkpoint_extras(folder: Path, n: int, model: Any, best: Path | None,
                            state: dict[str, Any]) -> Path:
    """After the agent ``step_<n>.zip``/``.json`` is written: the replay buffer (off-policy
    models), the kept model's links and, last, the state file. Returns the state file."""
    p = checkpoint_paths(folder, n)
    if getattr(model, "replay_buffer", None) is not None:
        with atomic_output(p["replay"], "checkpoint") as tmp:
            model.save_replay_buffer(tmp)
    if best is not None:
        _link_atomic(best.with_suffix(".zip"), p["best_zip"])
        _link_atomic(best.with_suffix(".json"), p["best_json"])
    full = {"format": FORMAT, "timesteps": n, **state}
    return atomic_write_text(p["state"], json.dumps(_encode(full), indent=1,
                                                    allow_nan=False) + "\n", "checkpoint")


def newest_complete(folder: Path, off_policy: bool) -> tuple[int, dict[str, Any]]:
    """(N, state) of the newest complete checkpoint in ``folder``: its state file, agent
    (zip + json), kept-model links and (``off_policy``) replay buffer all present."""
    found = []
    for f in folder.glob("step_*.resume.json") if folder.is_dir() else []:
        m = _STEP.match(f.name)
        if m:
            found.append(int(m.group(1)))
    for n in sorted(found, reverse=True):
        p = checkpoint_paths(folder, n)
        need = ["zip", "json", "state"] + (["replay"] if off_policy else [])
        if all(p[k].is_file() for k in need):
            state = read_state(p["state"])
            if state.get("best_row") is None or (p["best_zip"].is_file()
                                                 and p["best_json"].is_file()):
                return n, state
    raise InputError(f"--resume: no complete checkpoint in {folder} (a run writes one every "
                     f"train.checkpoint_freq env steps; train.checkpoint_freq = 0 writes none)")


def prune(folder: Path, keep: int | None) -> None:
    """Delete the resume files of the checkpoints older than ``keep`` (their agents stay);
    ``keep=None``: of all checkpoints (a new run in the folder: the old one cannot resume)."""
    for f in folder.glob("step_*.resume.json") if folder.is_dir() else []:
        m = _STEP.match(f.name)
        if m and (keep is None or int(m.group(1)) < keep):
            p = checkpoint_paths(folder, int(m.group(1)))
            for k in ("state", "replay", "best_zip", "best_json"):  # state first: incomplete
                p[k].unlink(missing_ok=True)


def restore_best(folder: Path, n: int, out: Path) -> None:
    """Put ``OUT/best_model.*`` back to the kept model of checkpoint ``n`` (a model kept after
    step N by the killed run belongs to the discarded branch)."""
    p = checkpoint_paths(folder, n)
    if p["best_zip"].is_file() and p["best_json"].is_file():
        _link_atomic(p["best_zip"], out / "best_model.zip")
        _link_atomic(p["best_json"], out / "best_model.json")
