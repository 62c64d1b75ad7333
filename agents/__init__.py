"""agents: stable-baselines3 agents on the twolink-gym envs (residual RL on top of NCSMC,
gain-picking agents), and ONE evaluation for agents and baseline controllers.

The public entry is the ``twolink`` command (``twolink train``, ``twolink evaluate``):
``agents`` is a generic top-level name that other distributions also install. Modules:

- :mod:`agents.config`: settings as TOML (``agents/configs/<algo>_<env>.toml``) + overrides;
- :mod:`agents.algorithms`, :mod:`agents.policy_init`: the SB3 model, started at zero output;
- :mod:`agents.train`, :mod:`agents.callbacks`, :mod:`agents.selection`,
  :mod:`agents.curves`: training with validation and model selection;
- :mod:`agents.checkpoints`: resumable checkpoints (``twolink train --resume OUT``);
- :mod:`agents.evaluate`, :mod:`agents.report`: the evaluation function and its outputs;
- :mod:`agents.model_io`: a model saved with its env settings (loading runs pickled code:
  trusted files only);
- :mod:`agents.cli`: ``train_main(argv)``, ``evaluate_main(argv)``.

Importing ``agents`` imports neither torch nor stable-baselines3; the modules that need them
do. ``agents`` imports ``twolink_gym`` and never ``tuning``.
"""

__all__: list[str] = []
