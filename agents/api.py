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

import glob
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym.controllers import CONTROLLERS
from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, ensure_dir
from twolink_gym.scenarios import Scenario, get_scenario
from twolink_gym.shifts import SHIFT_NAMES, SHIFTS, shifted
from twolink_gym.validation import check_int

from . import training
from .aggregate import Interval, interval_table, policy_intervals
from .config import AgentConfig, parse_seeds, progress_overrides, resolve_config, with_overrides
from .episodes import (
    COMMON_ENV_KEYS,
    EpisodeResults,
    PolicyEntry,
    baseline_entry,
    evaluate_policies,
    make_env,
)
from .formats import load_agent, load_settings
from .model_io import shipped_model
from .portable import is_portable, portable_label, shipped_portable
from .report import summary_json as summary_data
from .report import summary_table, write_intervals, write_report
from .seeds import seed_models
from .training import TrainRun

__all__ = ["DEFAULT_TEST_SEEDS", "EvaluationReport", "ShiftReport", "TrainRun", "evaluate",
           "evaluate_shifts", "expand_models", "train"]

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
    check_int("verbose", verbose, low=0, high=2)
    if resume:
        given = [name for name, v in (("config", config), ("algo", algo), ("env", env),
                                      ("steps", steps), ("seed", seed), ("n_envs", n_envs))
                 if v is not None] + (["overrides"] if overrides else [])
        if given:
            raise InputError(f"resume continues the run in out with its own config.toml; it "
                             f"does not take {', '.join(given)}")
        if out is None:
            raise InputError("resume needs out, the folder of the run to continue")
        cfg = with_overrides(training.resume_config(out), progress_overrides(progress))
        return training.train(cfg, out, command=command, verbose=verbose, resume=True)
    cfg = resolve_config(config, algo=algo, env=env, steps=steps, seed=seed, n_envs=n_envs,
                         overrides=overrides, progress=progress)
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
      ``results.json``, ``intervals.md``, ``intervals.csv``, ``episode.png`` and
      ``intervals.png`` unless ``figure=False``, and ``json`` for ``summary_json``);
    - ``groups``: per policy the names of its runs in ``results`` (a model given as a
      multi-seed folder or a glob is one policy over its seeds; a baseline is one run);
    - ``intervals``: ``{metric: {policy: Interval}}``, the IQM of ``rms_error`` and
      ``tv_rate`` over runs x worlds with its 95 % stratified bootstrap interval
      (:mod:`agents.aggregate`); ``interval_table``: the same as Markdown.
    """

    results: Mapping[str, EpisodeResults]
    reference: str
    entries: tuple[PolicyEntry, ...]
    table: str
    notes: tuple[str, ...]
    paths: Mapping[str, Path]
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    intervals: Mapping[str, Mapping[str, Interval]] = field(default_factory=dict)
    interval_table: str = ""

    @property
    def diverged(self) -> bool:
        """Whether any episode of any policy diverged (``twolink evaluate`` exits 1)."""
        return any(bool(r.diverged.any()) for r in self.results.values())


def model_path(text: str | Path) -> Path:
    """The agent a ``--model`` value names: a path, ``shipped`` / ``shipped:NAME`` for an
    agent shipped in ``agents/models/`` (the SB3 zip, which can also resume training), or
    ``shipped-portable`` / ``shipped-portable:NAME`` for the same agent in the portable format
    (``agents/models/NAME/``: JSON and safetensors, loaded without unpickling anything)."""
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
    if gains is not None and len(baselines) != 1:
        raise InputError("--gains needs exactly one --baseline (the controller the gains are "
                         "for); with several, write --baseline NAME=FILE")
    texts = [spec if isinstance(spec, str) else
             f"{spec[0]}={'' if spec[1] is None else spec[1]}" for spec in baselines]
    out: list[tuple[str, str | None]] = []
    for text in texts:
        name, _, file = text.partition("=")
        name = name.strip().lower()
        if name not in CONTROLLERS or CONTROLLERS[name].gains_type is None:
            raise InputError(f"--baseline must be a controller with gains, one of "
                             f"{sorted(c for c, k in CONTROLLERS.items() if k.gains_type)}, "
                             f"optionally =GAINS_FILE; got {text!r}")
        out.append((name, file or (None if gains is None else str(gains)) or None))
    if len(set(out)) != len(out):
        raise InputError(f"--baseline: the same baseline twice in {texts}")
    return out


def check_layout(settings: Any, kwargs: dict[str, Any], path: Path) -> None:
    """The env rebuilt from an agent's saved settings (``kwargs``: with ``--scenario`` and
    ``--duration`` applied) must observe and act as the model was trained to."""
    try:
        env = make_env(settings.env_id, kwargs)
    except ValueError as exc:
        raise InputError(f"--model {path}: its settings (with --scenario, --duration "
                         f"applied) do not make a {settings.env_id} env ({exc})") from None
    try:
        now = env.observation_layout.to_dict()
        act = int(env.action_space.shape[0])
    finally:
        env.close()
    saved = settings.observation_layout
    if now["names"] != saved.get("names") or now["scales"] != saved.get("scales"):
        raise InputError(f"--model {path}: the env rebuilt from its settings observes "
                         f"{now['names']} with scales {now['scales']}, but the model was "
                         f"trained on {saved.get('names')} / {saved.get('scales')}")
    if act != settings.action_dim:
        raise InputError(f"--model {path}: action dimension {act} != the model's "
                         f"{settings.action_dim}")


def expand_models(text: str | Path) -> tuple[str | None, list[Path]]:
    """The agents one ``--model`` value names: ``(policy label, paths)``. A folder written by
    ``twolink train --seeds`` (with ``seeds.json``) is one policy over its seeds' kept models;
    a glob (``runs/x/seed_*/best_model``: matching the models' files or their names without
    ``.zip``) one policy over its matches, in sorted order; any
    other value (a path, ``shipped`` ...) a single agent (label None)."""
    raw = str(text)
    if any(c in raw for c in "*?["):
        found = sorted(glob.glob(raw)) or sorted(glob.glob(raw + ".zip"))
        if not found:
            raise InputError(f"--model: no file or folder matches {raw!r}")
        paths: list[Path] = []
        for f in found:
            stem = f.removesuffix(".zip").removesuffix(".json")
            paths += seed_models(f) or [Path(stem)]
        return raw, list(dict.fromkeys(paths))
    seeded = seed_models(raw) if Path(raw).is_dir() else None
    if seeded is not None:
        return raw.rstrip("/"), seeded
    return None, [model_path(raw)]


def evaluate(models: Sequence[str | Path] = (),
             baselines: Sequence[str | tuple[str, str | Path | None]] = (), *,
             gains: str | Path | None = None, scenario: str | Scenario | None = None,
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
        A folder of ``twolink train --seeds`` or a glob is one policy over several seeds
        (:func:`expand_models`).
        Or portable agents (:func:`agents.portable.export_agent`): a folder with
        ``agent.json`` and ``agent.safetensors``, ``NAME.safetensors`` (with ``NAME.json``),
        or ``"shipped-portable"``: plain data, nothing is unpickled.
    baselines
        Controllers with gains: ``"pd"``, ``"smc"`` ... (default gains), ``"pd=FILE"`` or
        ``("pd", FILE)`` for a gains file; ``gains``: the gains file of a single baseline.
    scenario
        Scenario of the worlds: a name, or a :class:`~twolink_gym.scenarios.Scenario` (e.g.
        :func:`twolink_gym.shifts.shifted`) (default: the first model's; without a model:
        ``paper``).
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

    Examples

    The shipped SAC residual agent beside the reference on two 2 s worlds (a few seconds, most
    of them importing torch):

    >>> import tempfile
    >>> import agents
    >>> report = agents.evaluate(models=["shipped"], seeds="100-101", duration=2.0,
    ...                          out=tempfile.mkdtemp(), figure=False)
    >>> for name, res in report.results.items():    # means over the worlds, per joint
    ...     print(f"{name}: rms_error {res.mean('rms_error').round(4).tolist()} rad, "
    ...           f"tv_rate {res.mean('tv_rate').round(1).tolist()} N m/s")
    NCSMC (paper gains): rms_error [0.0345, 0.1072] rad, tv_rate [703.3, 338.1] N m/s
    SAC residual (residual_sac): rms_error [0.0285, 0.0975] rad, tv_rate [268.4, 145.4] N m/s
    >>> report.diverged
    False
    >>> sorted(report.paths)                          # the files written into out
    ['episodes.csv', 'intervals.csv', 'intervals.md', 'results.json', 'table.csv', 'table.md']
    """
    if isinstance(models, (str, Path)) or isinstance(baselines, str):
        raise InputError("models and baselines must be sequences (of paths, of names), not "
                         "one value")
    models, baselines = list(models), list(baselines)
    if not models and not baselines:
        raise InputError("give --model PATH and/or --baseline NAME")
    if gains is not None and len(baselines) != 1:
        raise InputError("--gains needs exactly one --baseline (the controller the gains are "
                         "for); with several, write --baseline NAME=FILE")
    seed_list = parse_seeds(seeds if isinstance(seeds, (str, int)) else list(seeds), "--seeds")
    specs = parse_baselines(baselines, gains)
    ensure_dir(out, "--out")
    if summary_json is not None:
        ensure_dir(Path(summary_json).parent, "--json")
    record_seed = seed_list[0] if figure_seed is None else figure_seed
    if record_seed not in seed_list:
        raise InputError(f"--figure-seed must be one of --seeds, got {record_seed}")
    if duration is not None and not (isinstance(duration, (int, float))
                                     and 0 < duration < math.inf):
        raise InputError(f"--duration must be a finite number > 0 s, got {duration}")

    agent_entries: list[PolicyEntry] = []
    notes: list[str] = []
    common: dict[str, Any] | None = None
    groups: dict[str, tuple[str, ...]] = {}
    expanded = [(label, path) for text in models
                for label, paths in [expand_models(text)] for path in paths]
    scen_spec: Any = scenario.to_dict() if isinstance(scenario, Scenario) else scenario
    scen_name = scenario.name if isinstance(scenario, Scenario) else scenario
    for label_of_group, path in expanded:
        settings = load_settings(path)  # checks the JSON before any pickle is loaded
        kwargs = dict(settings.env_kwargs)
        trained_on = kwargs.get("scenario")
        trained_on = trained_on if isinstance(trained_on, str) else (trained_on or {}).get(
            "name", "custom")
        if scenario and scen_name != trained_on:
            notes.append(f"{path.name}: trained on scenario {trained_on!r}, evaluated on "
                         f"{scen_name!r}")
            kwargs["scenario"] = scen_spec
        if duration is not None:
            kwargs["duration"] = duration
        seen = set(settings.train.get("training_worlds", [])) | set(
            settings.train.get("validation_seeds", []))
        clash = sorted(seen & set(seed_list))
        if clash and not allow_training_worlds:
            raise InputError(f"--seeds: worlds {clash} were used in training or validation of "
                             f"{path}; choose others (or --allow-training-worlds)")
        check_layout(settings, kwargs, path)
        model, _ = load_agent(path)  # a portable agent: JSON and safetensors, no pickle
        label = portable_label(path) if is_portable(path) else path.name
        name = f"{settings.algo.upper()} {settings.env} ({label})"
        if label_of_group is not None:
            name = (f"{settings.algo.upper()} {settings.env} ({label_of_group}, seed "
                    f"{settings.train.get('seed')})")
            group = f"{settings.algo.upper()} {settings.env} ({label_of_group})"
        else:
            group = name
        groups[group] = (*groups.get(group, ()), name)
        agent_entries.append(PolicyEntry(name=name, policy=model, env_id=settings.env_id,
                                         env_kwargs=kwargs, kind="agent",
                                         source=str(path)))
        if common is None:
            common = {k: v for k, v in kwargs.items() if k in COMMON_ENV_KEYS}
    if common is None:
        common = {"scenario": scen_spec or "paper", "decision_period": decision_period}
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
        header += "\n\n" + "\n".join(f"- {n}" for n in dict.fromkeys(notes))
    all_groups = {e.name: (e.name,) for e in (ref, *base)} | groups
    intervals = policy_intervals(results, all_groups)
    meta = {"scenario": scen_text, "policies_source": {e.name: e.source for e in entries},
            "command": command, "groups": {g: list(m) for g, m in all_groups.items()},
            "intervals": {k: {g: iv.to_dict() for g, iv in v.items()}
                          for k, v in intervals.items()}}
    paths = write_report(results, ref.name, out, header=header,
                         duration=float(common.get("duration", 10.0)), meta=meta,
                         figure=figure)
    paths.update(write_intervals(intervals, out, figure=figure, title=scen_text,
                                 highlight=list(groups)))
    if summary_json is not None:
        paths["json"] = atomic_write_text(
            summary_json, json.dumps(summary_data(results), indent=1) + "\n", "--json")
    return EvaluationReport(results=results, reference=ref.name, entries=entries,
                            table=summary_table(results, ref.name), notes=tuple(notes),
                            paths=paths, groups=all_groups, intervals=intervals,
                            interval_table=interval_table(intervals))


def _baseline(name: str, gains_file: str | None, common: dict[str, Any]) -> PolicyEntry:
    """Baseline ``name`` with its default gains or those of ``gains_file``, on ``common``."""
    gains = None
    if gains_file is not None:
        gt = CONTROLLERS[name].gains_type
        if gt is None:
            raise InputError(f"--baseline {name}: controller {name!r} takes no gains")
        if not Path(gains_file).is_file():
            raise InputError(f"--baseline/--gains {gains_file}: no such file")
        gains = gt.load(gains_file)
    label = f"{name.upper()} ({gains_file or 'default gains'})"
    return baseline_entry(name, common, gains=gains, label=label,
                          source=gains_file or "default gains")


@dataclass(frozen=True)
class ShiftReport:
    """What :func:`evaluate_shifts` measured: one :class:`EvaluationReport` per world family
    (``"in distribution"`` first, then each shift), the combined table and its files."""

    reports: Mapping[str, EvaluationReport]
    table: str
    paths: Mapping[str, Path]

    @property
    def diverged(self) -> bool:
        return any(r.diverged for r in self.reports.values())


IN_DISTRIBUTION = "in distribution"


def evaluate_shifts(models: Sequence[str | Path] = (),
                    baselines: Sequence[str | tuple[str, str | Path | None]] = (), *,
                    shifts: Sequence[str] | None = None, base: str = "uncertain",
                    out: str | Path = "evaluation", figure: bool = True,
                    **kwargs: Any) -> ShiftReport:
    """:func:`evaluate` on the base scenario and on each of its shifts
    (:mod:`twolink_gym.shifts`, all by default: ``twolink evaluate --shift``), the same
    policies and worlds on each, into ``out/in_distribution/`` and ``out/<shift>/``; then
    ``out/shifts.md`` and ``out/shifts.csv``: per policy and world family, the IQM of
    rms_error and tv_rate with its 95 % interval. ``kwargs`` go to :func:`evaluate`
    (``seeds``, ``duration``, ``gains`` ...; not ``scenario``, which the shifts set)."""
    if "scenario" in kwargs:
        raise InputError("--scenario does not go with --shift (the shifts set the scenario; "
                         "--shift-base names the one they shift)")
    names = list(SHIFT_NAMES if shifts is None else shifts)
    for n in names:
        if n not in SHIFT_NAMES:
            raise InputError(f"--shift must name shifts among {list(SHIFT_NAMES)}, got {n!r}")
    root = ensure_dir(out, "--out")
    families: list[tuple[str, Any]] = [(IN_DISTRIBUTION, get_scenario(base))]
    families += [(n, shifted(n, base)) for n in names]
    reports = {}
    for label, scen in families:
        folder = root / ("in_distribution" if label == IN_DISTRIBUTION else label)
        reports[label] = evaluate(models, baselines, scenario=scen, out=folder,
                                  figure=figure, **kwargs)
    table = shift_table(reports)
    md = [f"# Off-distribution evaluation: `{base}` and its shifts", "",
          "IQM over runs x worlds (95 % stratified bootstrap interval); lower is better. "
          "Shifts (twolink_gym.shifts): " + "; ".join(
              f"`{n}`: {SHIFTS[n].summary}" for n in names) + ".", "", table]
    paths = {"shifts.md": atomic_write_text(root / "shifts.md", "\n".join(md), "--out"),
             "shifts.csv": atomic_write_text(root / "shifts.csv", shift_csv(reports), "--out")}
    return ShiftReport(reports=reports, table=table, paths=paths)


def shift_table(reports: Mapping[str, EvaluationReport]) -> str:
    """Markdown: one row per policy, per world family the IQM [95 % CI] of rms_error [rad]
    and of tv_rate [N m/s]."""
    fams = list(reports)
    policies = list(next(iter(reports.values())).intervals["rms_error"])
    lines = []
    for metric, unit in (("rms_error", "rad"), ("tv_rate", "N·m/s")):
        lines += [f"{metric} [{unit}], IQM [95 % CI]:", "",
                  "| policy | " + " | ".join(fams) + " |", "|---|" + "---:|" * len(fams)]
        for p in policies:
            cells = [reports[f].intervals[metric][p].text(".3g") for f in fams]
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def shift_csv(reports: Mapping[str, EvaluationReport]) -> str:
    """CSV: family, policy, metric, iqm, ci_low, ci_high, runs, worlds, diverged."""
    rows = ["family,policy,metric,iqm,ci_low,ci_high,runs,worlds,diverged"]
    for fam, rep in reports.items():
        for metric, ivs in rep.intervals.items():
            for p, iv in ivs.items():
                rows.append(",".join([fam, f'"{p}"', metric, repr(iv.iqm), repr(iv.low),
                                      repr(iv.high), str(iv.runs), str(iv.worlds),
                                      str(iv.diverged)]))
    return "\n".join(rows) + "\n"
