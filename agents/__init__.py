"""agents: stable-baselines3 agents on the twolink-gym envs (residual RL on top of NCSMC,
gain-picking agents), and ONE evaluation for agents and baseline controllers.

The library API (:mod:`agents.api`)::

    import agents

    run = agents.train(algo="sac", env="residual", steps=2_000, seed=3, out="runs/demo")
    report = agents.evaluate(models=[run.best], baselines=["pd"], seeds="100-103")
    print(report.table)

:func:`train` returns a :class:`TrainRun`, :func:`evaluate` an :class:`EvaluationReport`; the
``twolink train`` and ``twolink evaluate`` commands are these two calls. ``agents`` is a
generic top-level name that other distributions also install. Modules:

- :mod:`agents.config`: settings as TOML (``agents/configs/<algo>_<env>.toml``) + overrides;
- :mod:`agents.algorithms`, :mod:`agents.policy_init`: the SB3 model, started at zero output;
- :mod:`agents.vec_env`: the SB3 ``VecEnv`` adapter over a Gymnasium vector env;
- :mod:`agents.training`, :mod:`agents.callbacks`, :mod:`agents.selection`,
  :mod:`agents.curves`: training with validation and model selection;
- :mod:`agents.checkpoints`: resumable checkpoints (``twolink train --resume OUT``);
- :mod:`agents.episodes`, :mod:`agents.report`: the evaluation function and its outputs;
- :mod:`agents.seeds`: one run per training seed (``twolink train --seeds``), the median seed;
- :mod:`agents.aggregate`: the IQM and stratified bootstrap intervals over seeds x worlds;
- :mod:`agents.model_io`: a model saved with its env settings (loading runs pickled code:
  trusted files only); :mod:`agents.portable`: the same agent as plain data (safetensors,
  JSON, ONNX); :mod:`agents.formats`: either format loaded, the path telling which;
- :mod:`agents.cli`: the commands ``TRAIN`` and ``EVALUATE``, ``train_main(argv)``,
  ``evaluate_main(argv)``.

Importing ``agents`` imports neither torch nor stable-baselines3: :mod:`agents.api` and the
modules it loads import them inside the functions that build, train or export a model.
``agents`` imports ``twolink_gym`` and never ``tuning``.
"""

from __future__ import annotations

from .api import EvaluationReport, TrainRun, evaluate, train

__all__ = ["EvaluationReport", "TrainRun", "evaluate", "train"]
