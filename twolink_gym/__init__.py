"""twolink-gym: sliding-mode control of a 2-DoF arm with filtered Hall sensing, simulated.

The simulator of Rahmani & Swapnil's 2-DoF arm experiment (NSMC, Eq. 6-12; NCSMC, Eq. 21-22):
the Appendix A arm, EC 45 flat + harmonic-drive actuators, Hall sensing at 1 kHz through the
paper's 2nd-order filter, control at 800 Hz, and the chattering metrics. Start with::

    import twolink_gym as tg
    run = tg.simulate("ncsmc", scenario="paper", duration=10.0)
    run.metrics["tv_rate"]          # torque total variation per second, per joint [N m/s]

Public API (docs/design.md §6): :class:`ArmParams`, :class:`Gains`, :mod:`dynamics`,
:func:`simulate`, :func:`evaluate` (many gain sets at once), :class:`BatchSimulator` (N arms in
chunks, for envs and tuners), the scenarios, controllers, trajectories and metrics.
"""

from importlib.metadata import PackageNotFoundError, version

from . import dynamics
from .controllers import (
    CONTROLLERS,
    NCSMC,
    NSMC,
    SMC,
    BoundaryLayerGains,
    BoundaryLayerSMC,
    KernelController,
    Passive,
    PDGains,
    PDGravity,
    PythonController,
    SMCGains,
    SuperTwisting,
    SuperTwistingGains,
    make_controller,
)
from .envs import (  # registers the Gymnasium ids twolink_gym/Gains-v0, Residual-v0, Torque-v0
    GainsEnv,
    GainsVectorEnv,
    ResidualEnv,
    ResidualVectorEnv,
    TorqueEnv,
    TorqueVectorEnv,
)
from .metrics import METRIC_KEYS, compute_metrics, metrics_table
from .params import ArmParams, BaseParameters, Gains, GainSet
from .rollout import (
    STATUS_REASONS,
    BatchSimulator,
    EvaluationResult,
    Rollout,
    evaluate,
    simulate,
)
from .scenarios import (
    SCENARIO_NAMES,
    ActuatorParams,
    Disturbance,
    Limits,
    Scenario,
    SensingParams,
    Timing,
    Uncertainty,
    get_scenario,
)
from .trajectories import (
    TRAJECTORIES,
    CartesianCircle,
    MinimumJerk,
    RandomSinusoid,
    Sinusoid,
    Step,
    Trajectory,
    make_trajectory,
)

try:  # pyproject.toml is the one place the version is written; the installed metadata has it
    __version__ = version("twolink-gym")
except PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "0+unknown"
del PackageNotFoundError, version  # not part of the package's namespace

__all__ = [
    "ActuatorParams", "ArmParams", "BaseParameters", "BatchSimulator", "BoundaryLayerGains",
    "BoundaryLayerSMC",
    "CONTROLLERS", "CartesianCircle", "Disturbance", "EvaluationResult", "GainSet", "Gains",
    "KernelController", "Limits", "METRIC_KEYS", "MinimumJerk", "NCSMC", "NSMC", "PDGains",
    "PDGravity", "Passive", "PythonController", "Rollout", "SCENARIO_NAMES", "SMC", "SMCGains",
    "STATUS_REASONS", "Scenario", "SensingParams", "Sinusoid", "Step", "SuperTwisting",
    "SuperTwistingGains", "TRAJECTORIES", "Timing", "Trajectory", "Uncertainty", "__version__",
    "compute_metrics", "dynamics", "evaluate", "get_scenario", "make_controller",
    "make_trajectory", "metrics_table", "simulate",
    "envs", "GainsEnv", "ResidualEnv", "TorqueEnv", "GainsVectorEnv", "ResidualVectorEnv",
    "TorqueVectorEnv", "RandomSinusoid",
]
