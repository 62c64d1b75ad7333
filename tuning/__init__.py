"""Controller-in-the-loop gain tuning for twolink-gym with Optuna.

From Python, :func:`tune` runs (or resumes) a study and returns a :class:`TuneResult`; from
the shell, ``twolink tune`` does the same. ``tuning`` is a generic top-level name that other
distributions also install, so prefer the command (or ``from tuning import tune`` in a
project that has twolink-gym installed). The modules, one job each:

- :mod:`tuning.api`: :func:`tune` and :class:`TuneResult`, the library entry of a study;
- :mod:`tuning.space`: search spaces as data (``tuning/spaces/<controller>.toml``);
- :mod:`tuning.objective`: the world ensemble and the normalised costs (mean or CVaR; the
  multi-objective tracking / chattering pair; divergence as a penalised trial);
- :mod:`tuning.storage`: the default SQLite file, database URLs, journal files;
- :mod:`tuning.heartbeat`: heartbeats for a batch of trials, failing and retrying dead ones;
- :mod:`tuning.mirror`: the sampler's in-memory copy of a study, each trial written once;
- :mod:`tuning.study`: create or resume a study, the batched ask/tell worker loop;
- :mod:`tuning.workers`: N worker processes on one study;
- :mod:`tuning.report`: tables, figures, held-out re-scoring, gains files;
- :mod:`tuning.compare`: every controller tuned, then compared tuned against tuned
  (:func:`compare_controllers`; the function is not called ``compare``, which is
  the modules name);
- :mod:`tuning.cli`: ``twolink tune``.

It imports :mod:`twolink_gym` and nothing else of this project. The names below are loaded
on first use (PEP 562), so that ``import tuning.cli`` (which ``twolink --help`` does) does not
import optuna.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .api import TuneResult, tune
    from .compare import CompareResult, compare_controllers
    from .objective import Ensemble, Objective, ObjectiveConfig, Score, World
    from .space import BUILTIN_SPACES, GainSpec, SearchSpace, builtin_space, load_space
    from .study import StudySettings, TrialsFailing, open_study, run_worker

_WHERE = {
    "tune": "api", "TuneResult": "api",
    "compare_controllers": "compare", "CompareResult": "compare",
    "Ensemble": "objective", "Objective": "objective", "ObjectiveConfig": "objective",
    "Score": "objective", "World": "objective",
    "BUILTIN_SPACES": "space", "GainSpec": "space", "SearchSpace": "space",
    "builtin_space": "space", "load_space": "space",
    "StudySettings": "study", "TrialsFailing": "study", "open_study": "study",
    "run_worker": "study",
}

__all__ = ["BUILTIN_SPACES", "CompareResult", "Ensemble", "GainSpec", "Objective",
           "ObjectiveConfig", "Score", "SearchSpace", "StudySettings", "TrialsFailing",
           "TuneResult", "World", "builtin_space", "compare_controllers", "load_space",
           "open_study", "run_worker", "tune"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
