"""Controller-in-the-loop gain tuning for twolink-gym with Optuna (public entry: ``twolink tune``).

``tuning`` is a generic top-level name that other distributions also install, so use it
through the ``twolink tune`` command; the modules are, one job each:

- :mod:`tuning.space`: search spaces as data (``tuning/spaces/<controller>.toml``);
- :mod:`tuning.objective`: the world ensemble and the normalised costs (mean or CVaR; the
  multi-objective tracking / chattering pair; divergence as a penalised trial);
- :mod:`tuning.storage`: the default SQLite file, database URLs, journal files;
- :mod:`tuning.heartbeat`: heartbeats for a batch of trials, failing and retrying dead ones;
- :mod:`tuning.study`: create or resume a study, the batched ask/tell worker loop;
- :mod:`tuning.workers`: N worker processes on one study;
- :mod:`tuning.report`: tables, figures, held-out re-scoring, gains files;
- :mod:`tuning.compare`: every controller tuned, then compared tuned against tuned;
- :mod:`tuning.cli`: ``twolink tune``.

It imports :mod:`twolink_gym` and nothing else of this project.
"""

from .objective import Ensemble, Objective, ObjectiveConfig, Score, World
from .space import BUILTIN_SPACES, GainRange, SearchSpace, builtin_space, load_space
from .study import StudySettings, open_study, run_worker

__all__ = ["BUILTIN_SPACES", "Ensemble", "GainRange", "Objective", "ObjectiveConfig", "Score",
           "SearchSpace", "StudySettings", "World", "builtin_space", "load_space", "open_study",
           "run_worker"]
