"""``twolink train`` and ``twolink evaluate`` (forwarded here by ``twolink_gym.cli``).

Both return an exit code: 0 on success, 2 on bad flags, values or files (one line on stderr
naming the flag, after argparse's usage line for argparse's own errors; no traceback), 1 when
an evaluated policy diverged. ``twolink train --resume OUT`` continues the killed run in OUT
from its newest complete checkpoint (:mod:`agents.checkpoints`).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_write_text, ensure_dir

from .config import ALGOS, ENV_IDS, load_config, parse_seeds

__all__ = ["evaluate_main", "train_main", "build_train_parser", "build_evaluate_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of exiting, so the mains can return 2 themselves."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(f"{self.format_usage()}{self.prog}: error: {message}")


class _UsageError(Exception):
    pass


def _int_at_least(low: int) -> Any:
    """argparse type: an integer >= ``low`` (argparse names the flag in its error)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") \
                from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {v}")
        return v
    parse.__name__ = f"integer >= {low}"
    return parse


def build_train_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="twolink train", description=(
        "Train a stable-baselines3 agent on a twolink env (native vector env through the SB3 "
        "adapter), with validation on held-out worlds and model selection."))
    p.add_argument("--env", choices=sorted(ENV_IDS),
                   help="residual (torque added to NCSMC), gains (NCSMC's gains), torque "
                        "(default: the --config's, else residual)")
    p.add_argument("--algo", choices=ALGOS, help="default: the --config's, else sac")
    p.add_argument("--config", help="a config TOML (default: agents/configs/<algo>_<env>.toml)")
    p.add_argument("--steps", type=_int_at_least(1),
                   help="env steps in all (default: the config's)")
    p.add_argument("--seed", type=_int_at_least(0),
                   help="the one seed of the run (default: the config's)")
    p.add_argument("--n-envs", type=_int_at_least(1),
                   help="arms of the vector env (default: the config's)")
    p.add_argument("--out", help="output folder (default: runs/<algo>_<env>_seed<S>)")
    p.add_argument("--resume", metavar="OUT",
                   help="continue the run in folder OUT (its --out) from its newest complete "
                        "checkpoint to its train.steps, with its config.toml; only "
                        "--no-progress and --verbose go with it")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="TABLE.KEY=VALUE",
                   help="override a config entry, the value in TOML syntax (repeatable), e.g. "
                        "--set model.gamma=0.98 --set env_kwargs.residual_scale=3.0")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", type=int, default=0, choices=(0, 1, 2), help="SB3 verbosity")
    return p


def train_main(argv: list[str] | None = None) -> int:
    """``twolink train ...``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_train_parser().parse_args(argv)
        command = "twolink train " + shlex.join(argv)
        if args.resume is not None:
            return _resume(args, command)
        overrides = list(args.overrides)
        for flag, key in (("steps", "train.steps"), ("seed", "train.seed"),
                          ("n_envs", "train.n_envs")):
            v = getattr(args, flag)
            if v is not None:
                overrides.append(f"{key}={v}")
        if args.no_progress:
            overrides.append("train.progress_bar=false")
        if args.config is None:
            args.algo, args.env = args.algo or "sac", args.env or "residual"
        cfg = load_config(args.algo, args.env, args.config, overrides)
        out = Path(args.out or f"runs/{cfg.algo}_{cfg.env}_seed{cfg.train.seed}")
        from .train import train

        res = train(cfg, out, command=command, verbose=args.verbose)
    except _UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"twolink train: error: {exc}", file=sys.stderr)
        return 2
    return _report(cfg, res, out)


def _resume(args: argparse.Namespace, command: str) -> int:
    """``twolink train --resume OUT`` (called inside :func:`train_main`'s error handling)."""
    import dataclasses

    given = [f"--{k.replace('_', '-')}" for k in ("env", "algo", "config", "steps", "seed",
                                                  "n_envs", "out")
             if getattr(args, k) is not None] + (["--set"] if args.overrides else [])
    if given:  # errors go to train_main's handler (one line, exit 2)
        raise _UsageError(f"{build_train_parser().format_usage()}twolink train: error: "
                          f"--resume continues a run with its own config.toml; it does not "
                          f"take {', '.join(given)}")
    from .train import resume_config, train

    cfg = resume_config(args.resume)
    if args.no_progress:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, progress_bar=False))
    res = train(cfg, args.resume, command=command, verbose=args.verbose, resume=True)
    return _report(cfg, res, Path(args.resume))


def _report(cfg: Any, res: Any, out: Path) -> int:
    best = res.rows and [r for r in res.rows if r["kept"]][-1]
    ref = res.baseline
    print(f"trained {cfg.algo.upper()} on {cfg.env_id} for {res.rows[-1]['timesteps']} env "
          f"steps in {res.wall_s / 60:.1f} min (validation {res.eval_s:.0f} s)")
    print(f"validation baseline ({ref['name']}): mean rms_error {ref['rms_error']:.4g} rad, "
          f"mean tv_rate {ref['tv_rate']:.4g} N m/s")
    if best:
        print(f"kept model (step {best['timesteps']}): mean rms_error {best['val_rms_error']:.4g}"
              f" rad ({100 * (best['val_rms_error'] / ref['rms_error'] - 1):+.1f} %), mean "
              f"tv_rate {best['val_tv_rate']:.4g} N m/s "
              f"({100 * (best['val_tv_rate'] / ref['tv_rate'] - 1):+.1f} %)")
    print(f"wrote {res.best}.zip (+ .json), {res.final}.zip, {res.curve}, {res.figure}, "
          f"{out / 'tb'}")
    return 0


def build_evaluate_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="twolink evaluate", description=(
        "Evaluate trained agents and baseline controllers on held-out worlds, beside NCSMC "
        "with the paper's gains: tables (Markdown, CSV, JSON) and a figure."))
    p.add_argument("--model", action="append", default=[], metavar="PATH",
                   help="a trained agent (NAME.zip with NAME.json beside it, or its folder); "
                        "'shipped' is the residual agent shipped with the package. Repeatable. "
                        "Loading runs pickled code: trusted files only")
    p.add_argument("--baseline", action="append", default=[], metavar="NAME[=GAINS]",
                   help="a baseline controller: ncsmc, nsmc, smc, pd (or blsmc, sta), with its "
                        "default gains or NAME=FILE for a gains file. Repeatable")
    p.add_argument("--gains", help="a gains file (JSON/TOML, e.g. written by twolink tune) for "
                                   "a single --baseline")
    p.add_argument("--scenario", help="scenario of the worlds (default: the model's; without "
                                      "a model: paper)")
    p.add_argument("--seeds", default="100-109",
                   help="held-out worlds: a range '100-109' or a list '1,5,9'; each is one "
                        "episode's scenario_seed (default: 100-109)")
    p.add_argument("--decision-period", type=int, default=8,
                   help="without --model: control steps per env step of the baseline's env "
                        "(sets the env return's scale; default 8)")
    p.add_argument("--duration", type=float, help="episode length [s] (default: the model's, "
                                                  "else 10)")
    p.add_argument("--out", default="evaluation", help="output folder (default: evaluation)")
    p.add_argument("--json", help="also write the summary JSON (name, mean rms_error and "
                                  "tv_rate per joint of each policy) here")
    p.add_argument("--figure-seed", type=int, help="the episode in the figure (default: the "
                                                   "first seed)")
    p.add_argument("--no-figure", action="store_true", help="no figure")
    p.add_argument("--allow-training-worlds", action="store_true",
                   help="evaluate even on worlds the agent was trained or validated on")
    return p


def _model_path(text: str) -> Path:
    from .model_io import shipped_model

    if text == "shipped" or text.startswith("shipped:"):
        return shipped_model(text.split(":", 1)[1] if ":" in text else "residual_sac")
    return Path(text)


def evaluate_main(argv: list[str] | None = None) -> int:
    """``twolink evaluate ...``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_evaluate_parser().parse_args(argv)
        args.command_line = "twolink evaluate " + shlex.join(argv)
        return _evaluate(args)
    except _UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"twolink evaluate: error: {exc}", file=sys.stderr)
        return 2


def _evaluate(args: argparse.Namespace) -> int:
    from .evaluate import COMMON_ENV_KEYS, PolicyEntry, baseline_entry, evaluate_policies
    from .model_io import load_agent, load_settings
    from .report import summary_json, summary_table, write_report

    if not args.model and not args.baseline:
        raise _UsageError("twolink evaluate: error: give --model PATH and/or --baseline NAME")
    if args.gains and len(args.baseline) != 1:
        raise ValueError("--gains needs exactly one --baseline (the controller the gains are "
                         "for); with several, write --baseline NAME=FILE")
    seeds = parse_seeds(args.seeds, "--seeds")
    baselines = _baselines(args)
    ensure_dir(args.out, "--out")
    if args.json:
        ensure_dir(Path(args.json).parent, "--json")
    record_seed = seeds[0] if args.figure_seed is None else args.figure_seed
    if record_seed not in seeds:
        raise ValueError(f"--figure-seed must be one of --seeds, got {record_seed}")
    if args.duration is not None and not 0 < args.duration < float("inf"):
        raise ValueError(f"--duration must be a finite number > 0 s, got {args.duration}")

    entries: list[PolicyEntry] = []
    notes: list[str] = []
    common: dict[str, Any] | None = None
    for text in args.model:
        path = _model_path(text)
        settings = load_settings(path)  # checks the JSON before any pickle is loaded
        kwargs = dict(settings.env_kwargs)
        if args.scenario and args.scenario != kwargs.get("scenario"):
            notes.append(f"{path.name}: trained on scenario {kwargs.get('scenario')!r}, "
                         f"evaluated on {args.scenario!r}")
            kwargs["scenario"] = args.scenario
        if args.duration is not None:
            kwargs["duration"] = args.duration
        seen = set(settings.train.get("training_worlds", [])) | set(
            settings.train.get("validation_seeds", []))
        clash = sorted(seen & set(seeds))
        if clash and not args.allow_training_worlds:
            raise ValueError(f"--seeds: worlds {clash} were used in training or validation of "
                             f"{path}; choose others (or --allow-training-worlds)")
        _check_layout(settings, kwargs, path)
        model, _ = load_agent(path)
        name = f"{settings.algo.upper()} {settings.env} ({path.name})"
        entries.append(PolicyEntry(name=name, policy=model, env_id=settings.env_id,
                                   env_kwargs=kwargs, kind="agent", source=str(path)))
        if common is None:
            common = {k: v for k, v in kwargs.items() if k in COMMON_ENV_KEYS}
    if common is None:
        common = {"scenario": args.scenario or "paper", "decision_period": args.decision_period}
        if args.duration is not None:
            common["duration"] = args.duration
    ref = baseline_entry("ncsmc", common, label="NCSMC (paper gains)", source="paper gains")
    base: list[PolicyEntry] = []
    for name, gains_file in baselines:
        if name == "ncsmc" and gains_file is None:
            continue  # the reference row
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
        base.append(baseline_entry(name, common, gains=gains, label=label,
                                   source=gains_file or "default gains"))
    all_entries = [ref, *base, *entries]
    results = evaluate_policies(all_entries, seeds, record_seed=record_seed)
    scen = common.get("scenario")
    scen_text = scen if isinstance(scen, str) else (scen or {}).get("name", "custom")
    header = f"# Evaluation on the `{scen_text}` scenario"
    if notes:
        header += "\n\n" + "\n".join(f"- {n}" for n in notes)
    meta = {"scenario": scen_text, "policies_source": {e.name: e.source for e in all_entries},
            "command": args.command_line}
    paths = write_report(results, ref.name, args.out, header=header,
                         duration=float(common.get("duration", 10.0)), meta=meta,
                         figure=not args.no_figure)
    print(summary_table(results, ref.name))
    if args.json:
        atomic_write_text(args.json, json.dumps(summary_json(results), indent=1) + "\n",
                          "--json")
    print("wrote " + ", ".join(str(p) for p in paths.values())
          + (f", {args.json}" if args.json else ""))
    return 1 if any(r.diverged.any() for r in results.values()) else 0


def _baselines(args: argparse.Namespace) -> list[tuple[str, str | None]]:
    """(controller name, gains file or None) of every --baseline, --gains applied."""
    from twolink_gym.controllers import CONTROLLERS

    out = []
    for text in args.baseline:
        name, _, file = text.partition("=")
        name = name.strip().lower()
        if name not in CONTROLLERS or CONTROLLERS[name].gains_type is None:
            raise ValueError(f"--baseline must be a controller with gains, one of "
                             f"{sorted(c for c, k in CONTROLLERS.items() if k.gains_type)}, "
                             f"optionally =GAINS_FILE; got {text!r}")
        out.append((name, file or args.gains or None))
    if len(set(out)) != len(out):
        raise ValueError(f"--baseline: the same baseline twice in {args.baseline}")
    return out


def _check_layout(settings: Any, kwargs: dict[str, Any], path: Path) -> None:
    """The env rebuilt from the saved settings must observe what the model was trained on."""
    from .evaluate import make_env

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
