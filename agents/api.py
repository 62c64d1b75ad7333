"""The library API of ``agents``: :func:`train` a run, :func:`evaluate` policies into tables.

``twolink train`` and ``twolink evaluate`` (:mod:`agents.cli`) only parse their flags and call
these two functions, so a script gets the same runs, files and printed tables::

    import agents

    run = agents.train(algo="sac", env="residual", steps=2_000, seed=3, out="runs/demo")
    report = agents.evaluate(models=[run.best], baselines=["pd"], seeds="100-103",
                             out="runs/demo/evaluation", figure=False)
    print(report.table)

Bad input is a ``ValueError`` before any episode; its message names the ``twolink`` flag of
the argument (``--seeds``, ``--model`` ...), as the command prints it. Loading a model runs
pickled code (SB3's ``load``): trusted files only; an agent in the portable format
(:mod:`agents.portable`) loads from JSON and safetensors without unpickling anything.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_write_text, ensure_dir
from twolink_gym.validation import check_int

from .config import AgentConfig, load_config, parse_seeds, with_overrides
from .episodes import EpisodeResults, PolicyEntry
from .training import TrainRun

__all__ = ["DEFAULT_TEST_SEEDS", "EvaluationReport", "TrainRun", "evaluate", "train"]

DEFAULT_TEST_SEEDS = "100-109"
"""The held-out worlds of :func:`evaluate` (``twolink evaluate --seeds``) by default."""


# --- training ---------------------------------------------------------------------------------


def train(config: AgentConfig | str | Path | None = None, *, algo: str | None = None,
          env: str | None = None, steps: int | None = None, seed: int | None = None,
          n_envs: int | None = None, out: str | Path | None = None,
          overrides: Sequence[str] = (), resume: bool = False, progress: bool | None = False,
          verbose: int = 0, command: str | None = None) -> TrainRun:
    """Train an SB3 agent (``twolink train``) and return the finished run.

    Parameters
    ----------
    config
        The settings: an :class:`~agents.config.AgentConfig`, a config TOML file, or None for
        the shipped ``agents/configs/<algo>_<env>.toml``.
    algo, env
        ``"sac"`` | ``"td3"`` | ``"ppo"`` and ``"residual"`` | ``"gains"`` | ``"torque"``
        (default: the config's, else SAC on residual); given with ``config`` they must agree.
    steps, seed, n_envs
        Env steps in all (summed over the arms), the one seed of the run, and the arms of the
        vector env: ``train.steps``, ``train.seed``, ``train.n_envs`` (default: the config's).
    out
        The run folder (default ``runs/<algo>_<env>_seed<S>``); with ``resume``, the folder of
        the run to continue (required).
    overrides
        ``"table.key=value"`` entries, the value in TOML syntax (``twolink train --set``),
        applied before ``steps``, ``seed``, ``n_envs``.
    resume
        Continue the run in ``out`` from its newest complete checkpoint, with its own
        ``config.toml``: no ``config``, ``algo``, ``env``, ``steps``, ``seed``, ``n_envs`` or
        ``overrides`` then.
    progress
        SB3's progress bar (``train.progress_bar``); None: the config's.
    verbose
        SB3's verbosity: 0, 1 or 2.
    command
        Recorded in the saved agents and ``summary.json`` (the command line of a CLI run).

    Returns
    -------
    TrainRun
        The model at the end, the validation rows, the summary, the baseline and the paths of
        ``best_model``, ``final_model``, ``curve.csv``, ``training_curve.png``,
        ``summary.json``.

    Example (a few seconds; the numbers depend on the machine only through its float maths)::

        run = agents.train(steps=300, seed=3, n_envs=2, out="runs/tiny", overrides=[
            "env_kwargs.duration=1.0", "train.eval_seeds=[1000,1001]",
            "train.eval_freq=200", "model.learning_starts=100", "policy.net_arch=[16,16]"])
        action, _ = run.model.predict(obs, deterministic=True)
    """
    from . import training

    check_int("verbose", verbose, low=0, high=2)
    if progress is not None and not isinstance(progress, bool):
        raise ValueError(f"progress must be True, False or None, got {progress!r}")
    if isinstance(overrides, str):
        raise ValueError(f"overrides must be a sequence of 'table.key=value' strings, got "
                         f"the string {overrides!r}")
    extra = [] if progress is None else [f"train.progress_bar={str(progress).lower()}"]
    if resume:
        given = [name for name, v in (("config", config), ("algo", algo), ("env", env),
                                      ("steps", steps), ("seed", seed), ("n_envs", n_envs))
                 if v is not None] + (["overrides"] if overrides else [])
        if given:
            raise ValueError(f"resume continues the run in out with its own config.toml; it "
                             f"does not take {', '.join(given)}")
        if out is None:
            raise ValueError("resume needs out, the folder of the run to continue")
        cfg = with_overrides(training.resume_config(out), extra)
        return training.train(cfg, out, command=command, verbose=verbose, resume=True)
    for name, value, low in (("steps", steps, 1), ("seed", seed, 0), ("n_envs", n_envs, 1)):
        if value is not None:
            check_int(name, value, low=low)
    flags = [f"train.{key}={value}" for key, value in (("steps", steps), ("seed", seed),
                                                       ("n_envs", n_envs))
             if value is not None]
    changes = [*overrides, *flags, *extra]
    if isinstance(config, AgentConfig):
        for key, want in (("algo", algo), ("env", env)):
            if want is not None and getattr(config, key) != want:
                raise ValueError(f"{key} {want!r} disagrees with the config's "
                                 f"{getattr(config, key)!r}")
        cfg = with_overrides(config, changes)
    else:
        if config is None:
            algo, env = algo or "sac", env or "residual"
        cfg = load_config(algo, env, config, changes)
    run_dir = Path(out) if out is not None else Path(
        f"runs/{cfg.algo}_{cfg.env}_seed{cfg.train.seed}")
    return training.train(cfg, run_dir, command=command, verbose=verbose)


# --- evaluation -------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvaluationReport:
    """What :func:`evaluate` measured and wrote.

    - ``results``: per policy name its :class:`~agents.episodes.EpisodeResults` (metrics per
      episode and joint: ``rms_error`` [rad], ``tv_rate`` [N m/s] ...; env returns), the
      reference first, then the baselines, then the agents;
    - ``reference``: the name of the reference row (NCSMC with the paper's gains);
    - ``entries``: the evaluated policies (:class:`~agents.episodes.PolicyEntry`);
    - ``table``: the summary table (Markdown) that ``twolink evaluate`` prints;
    - ``notes``: remarks in the report's header (an agent evaluated on another scenario);
    - ``paths``: the files written (``table.md``, ``table.csv``, ``episodes.csv``,
      ``results.json``, ``episode.png`` unless ``figure=False``, and ``json`` for
      ``summary_json``).
    """

    results: Mapping[str, EpisodeResults]
    reference: str
    entries: tuple[PolicyEntry, ...]
    table: str
    notes: tuple[str, ...]
    paths: Mapping[str, Path]

    @property
    def diverged(self) -> bool:
        """Whether any episode of any policy diverged (``twolink evaluate`` exits 1)."""
        return any(bool(r.diverged.any()) for r in self.results.values())


def model_path(text: str | Path) -> Path:
    """The agent a ``--model`` value names: a path, ``shipped`` / ``shipped:NAME`` for an
    agent shipped in ``agents/models/`` (the SB3 zip, which can also resume training), or
    ``shipped-portable`` / ``shipped-portable:NAME`` for the same agent in the portable format
    (``agents/models/NAME/``: JSON and safetensors, loaded without unpickling anything)."""
    from .model_io import shipped_model
    from .portable import shipped_portable

    text = str(text)
    if text == "shipped-portable" or text.startswith("shipped-portable:"):
        return shipped_portable(text.split(":", 1)[1] if ":" in text else "residual_sac")
    if text == "shipped" or text.startswith("shipped:"):
        return shipped_model(text.split(":", 1)[1] if ":" in text else "residual_sac")
    return Path(text)


def parse_baselines(baselines: Sequence[str | tuple[str, str | Path | None]],
                    gains: str | Path | None = None) -> list[tuple[str, str | None]]:
    """(controller name, gains file or None) of every ``--baseline NAME[=FILE]`` (or a pair),
    ``gains`` (``--gains``: needs exactly one baseline) applied to one without a file."""
    from twolink_gym.controllers import CONTROLLERS

    if gains is not None and len(baselines) != 1:
        raise ValueError("--gains needs exactly one --baseline (the controller the gains are "
                         "for); with several, write --baseline NAME=FILE")
    texts = [spec if isinstance(spec, str) else
             f"{spec[0]}={'' if spec[1] is None else spec[1]}" for spec in baselines]
    out: list[tuple[str, str | None]] = []
    for text in texts:
        name, _, file = text.partition("=")
        name = name.strip().lower()
        if name not in CONTROLLERS or CONTROLLERS[name].gains_type is None:
            raise ValueError(f"--baseline must be a controller with gains, one of "
                             f"{sorted(c for c, k in CONTROLLERS.items() if k.gains_type)}, "
                             f"optionally =GAINS_FILE; got {text!r}")
        out.append((name, file or (None if gains is None else str(gains)) or None))
    if len(set(out)) != len(out):
        raise ValueError(f"--baseline: the same baseline twice in {texts}")
    return out


def check_layout(settings: Any, kwargs: dict[str, Any], path: Path) -> None:
    """The env rebuilt from an agent's saved settings (``kwargs``: with ``--scenario`` and
    ``--duration`` applied) must observe and act as the model was trained to."""
    from .episodes import make_env

    try:
        env = make_env(settings.env_id, kwargs)
    except ValueError as exc:
        raise ValueError(f"--model {path}: its settings (with --scenario, --duration "
                         f"applied) do not make a {settings.env_id} env ({exc})") from None
    try:
        now = env.observation_layout.to_dict()
        act = int(env.action_space.shape[0])
    finally:
        env.close()
    saved = settings.observation_layout
    if now["names"] != saved.get("names") or now["scales"] != saved.get("scales"):
        raise ValueError(f"--model {path}: the env rebuilt from its settings observes "
                         f"{now['names']} with scales {now['scales']}, but the model was "
                         f"trained on {saved.get('names')} / {saved.get('scales')}")
    if act != settings.action_dim:
        raise ValueError(f"--model {path}: action dimension {act} != the model's "
                         f"{settings.action_dim}")


def evaluate(models: Sequence[str | Path] = (),
             baselines: Sequence[str | tuple[str, str | Path | None]] = (), *,
             gains: str | Path | None = None, scenario: str | None = None,
             seeds: str | Sequence[int] = DEFAULT_TEST_SEEDS, duration: float | None = None,
             decision_period: int = 8, out: str | Path = "evaluation",
             summary_json: str | Path | None = None, figure: bool = True,
             figure_seed: int | None = None, allow_training_worlds: bool = False,
             command: str | None = None) -> EvaluationReport:
    """Evaluate trained agents and baseline controllers on held-out worlds, beside NCSMC with
    the paper's gains (``twolink evaluate``): writes the tables and the figure into ``out``.

    Parameters
    ----------
    models
        Trained agents: ``NAME.zip`` (with ``NAME.json`` beside it), its folder, or
        ``"shipped"`` / ``"shipped:NAME"``: loading runs pickled code, trusted files only.
        Or portable agents (:func:`agents.portable.export_agent`): a folder with
        ``agent.json`` and ``agent.safetensors``, ``NAME.safetensors`` (with ``NAME.json``),
        or ``"shipped-portable"``: plain data, nothing is unpickled.
    baselines
        Controllers with gains: ``"pd"``, ``"smc"`` ... (default gains), ``"pd=FILE"`` or
        ``("pd", FILE)`` for a gains file; ``gains``: the gains file of a single baseline.
    scenario
        Scenario of the worlds (default: the first model's; without a model: ``paper``).
    seeds
        The worlds, each one episode's ``scenario_seed``: ``"100-109"``, ``"1,5,9"`` or a
        sequence of integers >= 0; agents refuse worlds they were trained or validated on
        unless ``allow_training_worlds``.
    duration
        Episode length [s] (default: the first model's, else 10 s).
    decision_period
        Without a model: control steps per env step of the baselines' env (the return's scale).
    out, summary_json, figure, figure_seed
        The output folder; also the summary JSON at ``summary_json`` (name, mean rms_error
        [rad] and tv_rate [N m/s] per joint of each policy); ``episode.png`` of the episode
        ``figure_seed`` (default: the first seed).
    command
        Recorded in ``results.json`` (the command line of a CLI run).

    Example::

        report = agents.evaluate(models=["shipped"], baselines=["pd"], seeds=[100, 101],
                                 duration=2.0, out="evaluation", figure=False)
        print(report.table)        # the table twolink evaluate prints
        report.results["NCSMC (paper gains)"].mean("rms_error")   # per joint [rad]
    """
    from .episodes import COMMON_ENV_KEYS, baseline_entry, evaluate_policies
    from .model_io import load_agent, load_settings
    from .portable import is_portable, portable_label
    from .report import summary_json as summary_data
    from .report import summary_table, write_report

    if isinstance(models, (str, Path)) or isinstance(baselines, str):
        raise ValueError("models and baselines must be sequences (of paths, of names), not "
                         "one value")
    models, baselines = list(models), list(baselines)
    if not models and not baselines:
        raise ValueError("give --model PATH and/or --baseline NAME")
    if gains is not None and len(baselines) != 1:
        raise ValueError("--gains needs exactly one --baseline (the controller the gains are "
                         "for); with several, write --baseline NAME=FILE")
    seed_list = parse_seeds(seeds if isinstance(seeds, (str, int)) else list(seeds), "--seeds")
    specs = parse_baselines(baselines, gains)
    ensure_dir(out, "--out")
    if summary_json is not None:
        ensure_dir(Path(summary_json).parent, "--json")
    record_seed = seed_list[0] if figure_seed is None else figure_seed
    if record_seed not in seed_list:
        raise ValueError(f"--figure-seed must be one of --seeds, got {record_seed}")
    if duration is not None and not (isinstance(duration, (int, float))
                                     and 0 < duration < math.inf):
        raise ValueError(f"--duration must be a finite number > 0 s, got {duration}")

    agent_entries: list[PolicyEntry] = []
    notes: list[str] = []
    common: dict[str, Any] | None = None
    for text in models:
        path = model_path(text)
        settings = load_settings(path)  # checks the JSON before any pickle is loaded
        kwargs = dict(settings.env_kwargs)
        if scenario and scenario != kwargs.get("scenario"):
            notes.append(f"{path.name}: trained on scenario {kwargs.get('scenario')!r}, "
                         f"evaluated on {scenario!r}")
            kwargs["scenario"] = scenario
        if duration is not None:
            kwargs["duration"] = duration
        seen = set(settings.train.get("training_worlds", [])) | set(
            settings.train.get("validation_seeds", []))
        clash = sorted(seen & set(seed_list))
        if clash and not allow_training_worlds:
            raise ValueError(f"--seeds: worlds {clash} were used in training or validation of "
                             f"{path}; choose others (or --allow-training-worlds)")
        check_layout(settings, kwargs, path)
        model, _ = load_agent(path)  # a portable agent: JSON and safetensors, no pickle
        label = portable_label(path) if is_portable(path) else path.name
        name = f"{settings.algo.upper()} {settings.env} ({label})"
        agent_entries.append(PolicyEntry(name=name, policy=model, env_id=settings.env_id,
                                         env_kwargs=kwargs, kind="agent",
                                         source=str(path)))
        if common is None:
            common = {k: v for k, v in kwargs.items() if k in COMMON_ENV_KEYS}
    if common is None:
        common = {"scenario": scenario or "paper", "decision_period": decision_period}
        if duration is not None:
            common["duration"] = duration
    ref = baseline_entry("ncsmc", common, label="NCSMC (paper gains)", source="paper gains")
    base = [_baseline(name, file, common) for name, file in specs
            if not (name == "ncsmc" and file is None)]  # that one is the reference row
    entries = (ref, *base, *agent_entries)
    results = evaluate_policies(entries, seed_list, record_seed=record_seed)
    scen = common.get("scenario")
    scen_text = scen if isinstance(scen, str) else (scen or {}).get("name", "custom")
    header = f"# Evaluation on the `{scen_text}` scenario"
    if notes:
        header += "\n\n" + "\n".join(f"- {n}" for n in notes)
    meta = {"scenario": scen_text, "policies_source": {e.name: e.source for e in entries},
            "command": command}
    paths = write_report(results, ref.name, out, header=header,
                         duration=float(common.get("duration", 10.0)), meta=meta,
                         figure=figure)
    if summary_json is not None:
        paths["json"] = atomic_write_text(
            summary_json, json.dumps(summary_data(results), indent=1) + "\n", "--json")
    return EvaluationReport(results=results, reference=ref.name, entries=entries,
                            table=summary_table(results, ref.name), notes=tuple(notes),
                            paths=paths)


def _baseline(name: str, gains_file: str | None, common: dict[str, Any]) -> PolicyEntry:
    """Baseline ``name`` with its default gains or those of ``gains_file``, on ``common``."""
    from .episodes import baseline_entry

    gains = None
    if gains_file is not None:
        from twolink_gym.controllers import CONTROLLERS

        gt = CONTROLLERS[name].gains_type
        if gt is None:
            raise ValueError(f"--baseline {name}: controller {name!r} takes no gains")
        if not Path(gains_file).is_file():
            raise ValueError(f"--baseline/--gains {gains_file}: no such file")
        gains = gt.load(gains_file)
    label = f"{name.upper()} ({gains_file or 'default gains'})"
    return baseline_entry(name, common, gains=gains, label=label,
                          source=gains_file or "default gains")
