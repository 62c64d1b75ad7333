"""Studies: create or resume one, and run a worker on it with batched ask/tell.

A worker repeats: read the study (failing stale trials, a dead worker's, when some are
running), ask a batch of trials, simulate the whole batch (:class:`tuning.objective.Objective`:
one ``evaluate`` call per scenario, on all cores) while beating for it
(:class:`tuning.heartbeat.Heartbeat`), tell the batch. Any number of workers, on one machine or
many, can run on one storage.

**Asking and telling** go through a :class:`tuning.mirror.Mirror`: the sampler asks on an
in-memory copy of the study (no storage read per trial), each new trial is written once
(RUNNING, with all its parameters), and the study is read once per batch. Every write is
committed before the worker goes on: a trial's tell (its ``tuning:score`` attribute, then its
state and values) is in the storage before the next trial is told, so a worker killed at any
moment (SIGKILL included) loses no told trial; its unfinished ones stay RUNNING until the
stale rules of :mod:`tuning.heartbeat` fail and retry them. With one worker the study is the
one ``study.ask`` / ``study.tell`` on the storage would give, bit for bit.

**The trial count.** ``n_trials`` is the number of *finished* trials of the study in all:
COMPLETE ones, penalised diverged trials included. A rerun of a finished study adds none; a
rerun after a crash tops it up. Exactly ``n_trials`` trials complete however many workers
race: a trial *holds a slot* when it is WAITING, RUNNING or COMPLETE; workers ask only for free
slots, and a trial whose rank (by trial number) among the slot holders is ``>= n_trials`` once
its batch is asked is a surplus trial of a race between workers and is failed before it is
simulated (user attribute ``tuning:surplus``). One check suffices: the study numbers its trials
in the order they are created, so when a trial exists every trial below it exists too, and
those only ever leave the slot holders (a slot holder can fail; a FAIL trial stays FAIL; a
retry is a new trial, numbered above): a trial's rank never rises, and a trial ranked below
``n_trials`` when it is checked stays so until it is told. FAIL trials (surplus, or stale
ones that were retried) hold no slot.

**Faults.** A trial whose simulation raises (or whose score is not finite: a NaN never
reaches the sampler) is failed with its reason in the user attribute ``tuning:fail_reason``
and the worker goes on: when a batch raises, its trials are scored one by one, so only the
faulty ones fail. Failed trials hold no slot, so the study still ends with ``n_trials``
finished trials. ``max_errors`` such failures in a row (a systematic error, not one bad
trial) stop the worker with :class:`TrialsFailing`.

**What the study records.** Its user attributes ``tuning:settings`` (controller, search
space, ensemble, objective: a rerun with other settings is refused) and
``tuning:references``; each trial's ``tuning:score`` (cost, tracking, chattering, per-scenario
means, divergence reasons, the worker that ran it).
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import optuna
from optuna.trial import TrialState

from twolink_gym import CONTROLLERS
from twolink_gym.commands import CommandFailed
from twolink_gym.errors import InputError
from twolink_gym.validation import check_int

from .heartbeat import Heartbeat
from .mirror import HOLDS_SLOT, Asked, Mirror
from .objective import Ensemble, Objective, ObjectiveConfig, Score
from .space import SearchSpace, load_space

__all__ = ["StudySettings", "Timing", "TimedSampler", "open_study", "run_worker",
           "study_counts", "make_sampler", "finished_trials", "SAMPLERS", "SETTINGS_ATTR",
           "REFERENCES_ATTR", "SCORE_ATTR", "SURPLUS_ATTR", "FAIL_REASON_ATTR", "TrialsFailing",
           "MAX_ERRORS"]

SETTINGS_ATTR = "tuning:settings"
REFERENCES_ATTR = "tuning:references"
SCORE_ATTR = "tuning:score"
SURPLUS_ATTR = "tuning:surplus"
FAIL_REASON_ATTR = "tuning:fail_reason"
MAX_ERRORS = 10
"""Default of ``run_worker(max_errors=...)``: failed trials in a row that stop a worker."""
_log = logging.getLogger("tuning")


class TrialsFailing(RuntimeError, CommandFailed):
    """Raised by :func:`run_worker` when ``max_errors`` trials in a row failed (raised in the
    simulation, or scored NaN): the error is systematic, retrying more trials would not help.

    A :class:`twolink_gym.commands.CommandFailed`: ``twolink tune`` prints its one line and
    exits with 1."""


SAMPLERS = ("tpe", "random", "cmaes", "nsga2")


@dataclass(frozen=True)
class StudySettings:
    """What defines a study's objective values; stored in the study and checked on resume."""

    space: SearchSpace
    ensemble: Ensemble = field(default_factory=Ensemble)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)

    @property
    def controller(self) -> str:
        """The tuned controller's name, from the search space."""
        return self.space.controller

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data (JSON/TOML), as the study stores and compares them."""
        return {"space": self.space.to_dict(), "ensemble": self.ensemble.to_dict(),
                "objective": self.objective.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StudySettings:
        """The settings of :meth:`to_dict` (``ValueError`` for missing or unknown keys)."""
        try:
            ens = dict(data["ensemble"])
            ens["scenarios"] = tuple(ens["scenarios"])
            return cls(space=load_space(data["space"]), ensemble=Ensemble(**ens),
                       objective=ObjectiveConfig(**data["objective"]))
        except (KeyError, TypeError) as exc:
            raise InputError(f"study settings: not the settings of a tuning study ({exc})"
                             ) from None


@dataclass
class Timing:
    """Where a worker's wall time went [s]: simulation (``evaluate``), sampler (inside the
    sampler's methods), storage (the rest: reads and writes of the study, its in-memory copy,
    heartbeats), waiting (for other workers' running trials)."""

    simulation: float = 0.0
    sampler: float = 0.0
    storage: float = 0.0
    waiting: float = 0.0
    batches: int = 0
    told: int = 0

    @property
    def total(self) -> float:
        return self.simulation + self.sampler + self.storage + self.waiting

    def as_dict(self) -> dict[str, float]:
        return {"simulation_s": self.simulation, "sampler_s": self.sampler,
                "storage_s": self.storage, "waiting_s": self.waiting, "total_s": self.total,
                "batches": self.batches, "trials_told": self.told}


def make_sampler(name: str, seed: int, objective: ObjectiveConfig, batch: int
                 ) -> TimedSampler:
    """An Optuna sampler (in a :class:`TimedSampler`): ``tpe`` (default; multivariate, constant
    liar for the batch, multi-objective TPE for two objectives), ``random``, ``cmaes``
    (single-objective; population = batch), ``nsga2`` (population = batch)."""
    return TimedSampler(_sampler(name, seed, objective, batch))


def _sampler(name: str, seed: int, objective: ObjectiveConfig, batch: int) -> Any:
    if name not in SAMPLERS:
        raise InputError(f"sampler must be one of {list(SAMPLERS)}, got {name!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if name == "tpe":
            return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                              n_startup_trials=max(10, batch))
        if name == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if name == "cmaes":
            if objective.kind != "single":
                raise InputError("sampler 'cmaes' is single-objective; use 'tpe' or 'nsga2' "
                                 "with --objective multi")
            return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(batch, 4),
                                                warn_independent_sampling=False)
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(batch, 4))


def _settings_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _settings_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} in the study, {vb!r} now")
    return out


def open_study(storage: Any, study_name: str, settings: StudySettings, *, sampler: Any = None,
               create: bool = True, enqueue_default: bool = True,
               setup_wait: float = 30.0) -> tuple[Any, Objective]:
    """Create (or load) the study ``study_name`` and the objective its workers use.

    The process that creates the study (the storage makes that atomic: one creator however
    many machines start at once) records the references (the paper's NCSMC on the study's
    worlds) and ``settings``, and queues the controller's default gains (the paper's for NSMC /
    NCSMC) as the first trial when they lie in the search space. A process that loads it
    checks that the stored settings equal ``settings`` (``ValueError`` listing the
    differences otherwise), waiting up to ``setup_wait`` seconds for a creator that is still
    setting it up (and setting it up itself after that, if the study is still empty).
    ``create=False`` only loads (the workers of ``--workers N``).
    """
    if not isinstance(study_name, str) or not study_name:
        raise InputError(f"study_name must be a non-empty string, got {study_name!r}")
    want = json.loads(json.dumps(settings.to_dict()))
    created = False
    if create:
        try:
            study = optuna.create_study(storage=storage, study_name=study_name,
                                        sampler=sampler,
                                        directions=settings.objective.directions)
            created = True
        except optuna.exceptions.DuplicatedStudyError:
            study = optuna.load_study(storage=storage, study_name=study_name, sampler=sampler)
    else:
        study = optuna.load_study(storage=storage, study_name=study_name, sampler=sampler)
    if len(study.directions) != settings.objective.n_objectives:
        raise InputError(f"study {study_name!r} has {len(study.directions)} objective(s); "
                         f"objective {settings.objective.kind!r} needs "
                         f"{settings.objective.n_objectives} (use another --study-name)")
    deadline = time.monotonic() + (0.0 if created else setup_wait)
    while SETTINGS_ATTR not in study.user_attrs:
        if study.get_trials(deepcopy=False):
            raise InputError(f"study {study_name!r} has trials but no tuning settings: it was "
                             "not made by twolink tune (use another --study-name)")
        if time.monotonic() >= deadline:
            if not create:
                raise InputError(f"study {study_name!r} has no tuning settings: it was not "
                                 "made by twolink tune, or its creator is still setting it up")
            return _set_up(study, settings, want, enqueue_default)  # its creator died
        time.sleep(0.2)
    diff = _settings_diff(study.user_attrs[SETTINGS_ATTR], want)
    if diff:
        raise InputError(f"study {study_name!r} was made with other settings ("
                         + "; ".join(diff) + "): rerun with the same options, or give "
                         "another --study-name / --out")
    refs = study.user_attrs.get(REFERENCES_ATTR)
    return study, Objective(settings.controller, settings.ensemble, settings.objective,
                            references=refs)


def _set_up(study: Any, settings: StudySettings, want: dict[str, Any],
            enqueue_default: bool) -> tuple[Any, Objective]:
    """Record the references, then the settings (loaders wait for them), then queue the
    default gains."""
    objective = Objective(settings.controller, settings.ensemble, settings.objective)
    study.set_user_attr(REFERENCES_ATTR, {k: v.tolist() for k, v in
                                          objective.references.items()})
    study.set_user_attr(SETTINGS_ATTR, want)
    if enqueue_default and not study.get_trials(deepcopy=False):
        gtype = CONTROLLERS[settings.controller].gains_type
        assert gtype is not None
        params = settings.space.params(gtype())
        if params is not None:
            study.enqueue_trial(params, user_attrs={"tuning:enqueued": "default gains"})
    return study, objective


def finished_trials(study: Any) -> list[Any]:
    """The finished trials that count towards ``n_trials`` (COMPLETE), in number order."""
    return sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)),
                  key=lambda t: t.number)


def study_counts(study: Any) -> dict[str, int]:
    """Trials by state: complete, running, waiting, failed (surplus counted apart; ``errors``:
    the failed ones whose simulation raised or scored NaN, a part of ``failed``)."""
    c = {"complete": 0, "running": 0, "waiting": 0, "failed": 0, "surplus": 0, "errors": 0}
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.COMPLETE:
            c["complete"] += 1
        elif t.state == TrialState.RUNNING:
            c["running"] += 1
        elif t.state == TrialState.WAITING:
            c["waiting"] += 1
        elif t.state == TrialState.FAIL:
            c["surplus" if t.user_attrs.get(SURPLUS_ATTR) else "failed"] += 1
            c["errors"] += FAIL_REASON_ATTR in t.user_attrs
    return c


def _slots(trials: list[Any]) -> tuple[list[int], int, int]:
    """(numbers of the slot holders in order, how many are complete, how many waiting) in a
    read of the study (its trials in number order)."""
    holders, done, waiting = [], 0, 0
    for t in trials:
        if t.state in HOLDS_SLOT:
            holders.append(t.number)
            done += t.state == TrialState.COMPLETE
            waiting += t.state == TrialState.WAITING
    return holders, done, waiting


def _drop_surplus(mirror: Mirror, asked: list[Asked], n_trials: int) -> list[Asked]:
    """Fail the trials ranked beyond ``n_trials`` among the slot holders; return the others.

    A trial's rank is at most its number less the trials below it known to have failed (every
    trial below it exists: module doc), which settles it without a read when all the batch
    ranks below ``n_trials`` by that bound (always, for a worker alone); else the study is
    read again for the exact ranks."""
    if all(a.number - sum(m < a.number for m in mirror.failed) < n_trials for a in asked):
        return asked
    holders, _, _ = _slots(mirror.read())
    rank = {n: i for i, n in enumerate(holders)}
    keep = []
    for a in asked:
        if rank.get(a.number, n_trials) < n_trials:
            keep.append(a)
            continue
        try:
            mirror.tell(a, state=TrialState.FAIL, user_attrs={
                SURPLUS_ATTR: "asked in a race between workers beyond n_trials"})
        except optuna.exceptions.UpdateFinishedTrialError:
            pass
    return keep


def _fail_reason(score: Score | str) -> str | None:
    """Why a trial must be failed rather than told (None: tell it)."""
    if isinstance(score, str):
        return score
    if score.error is not None:
        return score.error
    if not all(math.isfinite(v) for v in score.values):
        return f"non-finite objective value(s) {list(score.values)}"
    return None


def _tell(mirror: Mirror, a: Asked, score: Score | str, worker: str) -> bool | None:
    """Record a trial's score and tell it (True), or fail it with its reason (None) when its
    simulation raised or its score is not finite; False if it was finished meanwhile."""
    why = _fail_reason(score)
    try:
        if why is not None:
            mirror.tell(a, state=TrialState.FAIL, user_attrs={
                FAIL_REASON_ATTR: why, SCORE_ATTR: {"worker": worker, "error": why}})
            return None
        assert not isinstance(score, str)
        mirror.tell(a, list(score.values),
                    user_attrs={SCORE_ATTR: {**score.summary(), "worker": worker}})
    except optuna.exceptions.UpdateFinishedTrialError:
        return False  # another worker found it stale and failed it (a retry is queued)
    return True


def _describe(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= 500 else text[:497] + "..."


def _score_batch(objective: Objective, gains: list[Any]) -> list[Score | str]:
    """Score a batch; if it raises, score its gain sets one by one, so that only the faulty
    ones fail (their entry is the error's description)."""
    try:
        return list(objective.score(gains))
    except Exception as exc:  # noqa: BLE001 - any error of a trial is recorded, not fatal
        if len(gains) == 1:
            return [_describe(exc)]
    out: list[Score | str] = []
    for g in gains:
        try:
            out.append(objective.score([g])[0])
        except Exception as exc:  # noqa: BLE001
            out.append(_describe(exc))
    return out


def run_worker(study: Any, objective: Objective, space: SearchSpace, n_trials: int, *,
               heartbeat: Heartbeat, batch: int = 10, poll: float = 0.5,
               on_batch: Callable[[int], None] | None = None,
               worker: str | None = None, max_errors: int = MAX_ERRORS) -> Timing:
    """Run batches on ``study`` until it has ``n_trials`` finished trials (see module doc).

    ``on_batch(n_finished)`` is called after every batch (for a progress bar). ``poll`` [s]:
    the pause while all free slots are held by other workers' running trials. ``worker``
    labels the trials this worker tells (default ``host:pid``). A trial whose simulation raises
    or scores NaN is failed with its reason and the worker goes on; ``max_errors`` of them in a
    row raise :class:`TrialsFailing` (module doc). ``heartbeat.storage`` is the storage the
    trials are written to (the object ``study`` was opened with). Returns where the time went
    (the sampler's share is measured when the study's sampler is a :class:`TimedSampler`;
    storage is the rest: reads and writes of the study, the in-memory copy, heartbeats).
    """
    n_trials = check_int("n_trials", n_trials, low=1)
    batch = check_int("batch", batch, low=1)
    max_errors = check_int("max_errors", max_errors, low=1)
    timing = Timing()
    errors_in_row, last_error = 0, ""
    worker = worker or f"{socket.gethostname()}:{os.getpid()}"
    dists = space.distributions()
    sampler = study.sampler if isinstance(study.sampler, TimedSampler) else None
    sim0, samp0 = objective.sim_seconds, sampler.seconds if sampler else 0.0
    mirror = Mirror(study, heartbeat.storage)
    t_start = time.perf_counter()
    batched = False
    while True:
        trials = mirror.read()
        if any(t.state == TrialState.RUNNING for t in trials) and heartbeat.fail_stale(study):
            trials = mirror.read()
        holders, done, waiting = _slots(trials)
        if batched and on_batch is not None:
            on_batch(done)
        batched = False
        if done >= n_trials:
            break
        k = min(batch, max(0, n_trials - len(holders)) + waiting)
        if k == 0:  # the free slots are all running elsewhere: wait for them (or their death)
            t1 = time.perf_counter()
            time.sleep(poll)
            timing.waiting += time.perf_counter() - t1
            continue
        asked: list[Asked] = []
        try:
            mirror.ask(k, dists, asked)
            asked = _drop_surplus(mirror, asked, n_trials)
            with heartbeat.beating(study, trial_ids=[a.trial_id for a in asked], now=False):
                scores = _score_batch(objective, [space.gains(a.params) for a in asked])
                for a, s in zip(asked, scores, strict=True):
                    told = _tell(mirror, a, s, worker)
                    if told:
                        timing.told += 1
                        errors_in_row = 0
                    elif told is None:
                        errors_in_row += 1
                        last_error = f"trial {a.number}: {_fail_reason(s)}"
                        _log.warning("tuning: %s (failed; no value told to the sampler)",
                                     last_error)
        except BaseException:
            for a in asked:  # leave no RUNNING trial behind (Ctrl-C, a bug); told ones stay
                mirror.fail(a)
            raise
        timing.batches += 1
        batched = True
        if errors_in_row >= max_errors:
            raise TrialsFailing(f"{errors_in_row} trials in a row failed (max_errors = "
                                f"{max_errors}); the last, {last_error}")
    timing.simulation = objective.sim_seconds - sim0
    timing.sampler = (sampler.seconds - samp0) if sampler else 0.0
    timing.storage = (time.perf_counter() - t_start - timing.simulation - timing.sampler
                      - timing.waiting)
    return timing


class TimedSampler(optuna.samplers.BaseSampler):
    """Wraps an Optuna sampler and adds up the time spent in it (``seconds``), so that a
    study's wall time can be split into simulation, sampler and storage."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.seconds = 0.0

    def __str__(self) -> str:
        return f"TimedSampler({self.inner})"

    def _timed(self, name: str, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return getattr(self.inner, name)(*args)
        finally:
            self.seconds += time.perf_counter() - t0

    def infer_relative_search_space(self, study: Any, trial: Any) -> Any:
        return self._timed("infer_relative_search_space", study, trial)

    def sample_relative(self, study: Any, trial: Any, search_space: Any) -> Any:
        return self._timed("sample_relative", study, trial, search_space)

    def sample_independent(self, study: Any, trial: Any, name: str, dist: Any) -> Any:
        return self._timed("sample_independent", study, trial, name, dist)

    def before_trial(self, study: Any, trial: Any) -> None:
        self._timed("before_trial", study, trial)

    def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
        self._timed("after_trial", study, trial, state, values)

    def reseed_rng(self) -> None:
        self.inner.reseed_rng()
