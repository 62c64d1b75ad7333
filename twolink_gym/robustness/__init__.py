"""Robustness of controllers and agents: a versioned protocol of criteria, each a sweep of
levels of one thing of the world, and a score per criterion and overall.

- :mod:`.protocol`: the protocol TOML (built-ins ``standard`` and ``quick`` in
  ``twolink_gym/robustness/protocols/``), parsed and checked;
- :mod:`.run`: policies (:class:`ControllerPolicy`, or any object with the
  :class:`RobustnessPolicy` interface, such as the agents of ``twolink robustness --model``)
  through the protocol, and the scoring;
- :mod:`.report`: ``robustness.json``, ``leaderboard.md`` and a figure per criterion.

``twolink robustness`` (the command, in ``agents``, which also loads trained agents) puts the
three together; docs/robustness.md shows the leaderboard of the built-in controllers and the
shipped agent.

>>> from twolink_gym.robustness import ControllerPolicy, get_protocol, run_robustness
>>> quick = get_protocol("quick")
>>> len(quick.criteria), quick.criteria[4].name, quick.bounds.rms_error   # rms bound [rad]
(10, 'delay', 0.1)
>>> res = run_robustness(quick, [ControllerPolicy("pd")])
>>> 0.0 <= res.policies[0].overall <= 1.0
True
"""

from .protocol import (
    FORMAT,
    PROTOCOL_NAMES,
    Bounds,
    Criterion,
    Point,
    RobustnessProtocol,
    Sweep,
    field_value,
    get_protocol,
    load_protocol,
    parse_protocol,
)
from .report import criterion_figure, leaderboard, result_data, write_report
from .run import (
    ControllerPolicy,
    LevelResult,
    Outcome,
    PolicyResult,
    RobustnessPolicy,
    RobustnessResult,
    criterion_scores,
    passes,
    run_robustness,
    summarize,
)

__all__ = ["FORMAT", "PROTOCOL_NAMES", "Bounds", "ControllerPolicy", "Criterion",
           "LevelResult", "Outcome", "Point", "PolicyResult", "RobustnessPolicy",
           "RobustnessProtocol", "RobustnessResult", "Sweep", "criterion_figure",
           "criterion_scores", "field_value", "get_protocol", "leaderboard", "load_protocol",
           "parse_protocol", "passes", "result_data", "run_robustness", "summarize",
           "write_report"]
