"""The sampler's in-memory copy of a study: a batch is asked in memory, each trial written once.

``study.ask`` on a database storage costs a dozen round trips per trial: the sampler reads the
study's trials two or three times per trial (on Optuna's cached RDB storage every read reloads
the unfinished trials: with a batch being asked, its own trials again and again), and every
parameter is a transaction of its own (``set_trial_param``). A worker instead keeps a
:class:`Mirror`: an Optuna study on an :class:`~optuna.storages.InMemoryStorage` holding a
copy of the study's trials, brought up to date by one read of the study per batch
(:meth:`Mirror.read`). The study's own sampler object asks on the copy, and each new trial is
then written to the study in ONE transaction, RUNNING with all its parameters and the
sampler's system attributes (``storage.create_new_trial`` with a template trial, as
``study.add_trial`` does). Every write is made at once, in the worker's thread: when a method
of :class:`Mirror` returns, what it wrote is committed. A trial is told to the study (its user
attributes, then its state and values) before it is told to the copy (the sampler's
``after_trial``).

**Same trials, same numbers.** With one worker the copy holds the study's trials under the
same numbers, with the same parameters, values and states, so the sampler sees what it would
see on the study and the same seed gives the same study as ``study.ask`` / ``study.tell`` on
the database, bit for bit (``tests/test_tuning_writes.py``). With several workers the copy is
up to a batch behind the others' trials, and its numbers may differ from the study's (another
worker's trial created between two of ours); the samplers use neither.

**Numbers.** ``create_new_trial`` returns the storage id of a trial, not its number. The study
numbers its trials 0, 1, ... in the order they are created, so a new trial's number is at
least the one after the last trial the worker knows of; :meth:`Mirror.ask` looks that number
up (answered from the storage's cache when it is the new trial's) and asks the storage for the
number only when another worker's trial took it.

**Queued trials** (WAITING: the default gains, the retries of stale trials) are popped in the
study as ``study.ask`` pops them (``set_trial_state_values(RUNNING)``: the first taker wins; a
trial another worker took is marked RUNNING in the copy too), then asked on the copy, which
pops its own copy of the same trial; the parameters asking adds (the ``fixed_params`` of an
enqueued trial) are then written one by one, as ``study.ask`` writes them.

**Not copied to the study:** TPE's ``tpe:relative_params`` system attributes (with the
constant liar, a JSON copy of a running trial's sampled parameters, for the workers that read
the trial before its parameters are written: a trial written here has all its parameters from
the start), and whatever a sampler writes in ``after_trial`` or to the study's own system
attributes (none of the samplers used here writes a trial there; NSGA-II caches its parent
population in the study's attributes, which each worker then computes for itself).

**What it relies on.** It calls public API only (``optuna.create_study``, ``Study.ask`` /
``tell`` / ``get_trials``, ``optuna.trial.create_trial`` and the methods of
:class:`~optuna.storages.BaseStorage`), and relies on Optuna's
:class:`~optuna.storages.InMemoryStorage` handing out ids and numbers in order:

- study ids 0, 1, 2, ... in the order the studies are created, a deleted study's id never
  given again (Optuna 5 does so; its documentation does not say): that is how the copy gets
  the study's id, :class:`Mirror` creating and deleting that many studies first. ``Mirror``
  checks the id it got and raises ``RuntimeError`` otherwise;
- a study's trials numbered 0, 1, ... in the order they are created (``Trial.number``
  promises it of every storage), so that with one worker the copy's trials have the study's
  numbers (*Same trials, same numbers* above).

``tests/test_tuning_writes.py`` checks both on the installed Optuna.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import optuna
from optuna.storages import InMemoryStorage
from optuna.trial import FrozenTrial, TrialState

__all__ = ["Asked", "Mirror", "HOLDS_SLOT"]

HOLDS_SLOT = (TrialState.WAITING, TrialState.RUNNING, TrialState.COMPLETE)
"""The states of the trials that hold a slot of the study's trial count (tuning.study)."""
_NOT_COPIED = "tpe:relative_params"  # the prefix of the attributes not copied (module doc)
_MISSING = object()


@dataclass
class Asked:
    """A trial asked by :meth:`Mirror.ask`: its ``number`` and storage ``trial_id`` in the
    study, its ``params``, and the copy's :class:`optuna.Trial` (``trial``)."""

    number: int
    trial_id: int
    params: dict[str, Any]
    trial: optuna.Trial


class Mirror:
    """An in-memory copy of ``study`` (a study on ``storage``, the storage object the study was
    opened with) that its sampler asks on. See the module doc."""

    def __init__(self, study: optuna.Study, storage: Any) -> None:
        self.study = study
        self.storage = storage
        self.study_id = storage.get_study_id_from_name(study.study_name)
        self.memory = InMemoryStorage()
        # The copy gets the study's id: a sampler that keeps the id of the study it samples
        # (TPE's intersection search space) then serves both, the study included once the
        # worker is done (``study.ask`` on a tuned study). Optuna's "new study created in
        # memory" lines are kept quiet: the copy is no study of the user's.
        verbosity = optuna.logging.get_verbosity()
        optuna.logging.set_verbosity(max(verbosity, optuna.logging.WARNING))
        try:
            for _ in range(self.study_id):
                self.memory.delete_study(self.memory.create_new_study(study.directions))
            self.copy = optuna.create_study(storage=self.memory, sampler=study.sampler,
                                            directions=study.directions)
        finally:
            optuna.logging.set_verbosity(verbosity)
        self._copy_study = self.memory.get_study_id_from_name(self.copy.study_name)
        if self._copy_study != self.study_id:
            raise RuntimeError(f"tuning: the in-memory copy of study {study.study_name!r} got "
                               f"the id {self._copy_study}, not {self.study_id}")
        self.trials: list[FrozenTrial] = []  # the last read of the study
        self._copy_id: dict[int, int] = {}  # the study's trial number -> the copy's trial id
        self._number: dict[int, int] = {}  # the other way round
        self._open: set[int] = set()  # numbers of the trials unfinished in the copy
        self.failed: set[int] = set()  # numbers of the trials known to have failed

    # -- reading -----------------------------------------------------------------------------

    def read(self) -> list[FrozenTrial]:
        """Read the study (``study.get_trials``, in number order), bring the copy up to date
        with it (new trials added, unfinished ones given their new parameters, system
        attributes and state) and return the trials (also kept as ``trials``)."""
        self.trials = self.study.get_trials(deepcopy=False)
        for t in self.trials:
            cid = self._copy_id.get(t.number)
            if cid is None:
                self._map(t.number, self.memory.create_new_trial(self._copy_study,
                                                                 template_trial=t))
                if not t.state.is_finished():
                    self._open.add(t.number)
            elif t.number in self._open:
                self._update(t, cid)
            if t.state == TrialState.FAIL:
                self.failed.add(t.number)
        return self.trials

    def _map(self, number: int, cid: int) -> None:
        self._copy_id[number] = cid
        self._number[cid] = number

    def _update(self, t: FrozenTrial, cid: int) -> None:
        mem = self.memory
        c = mem.get_trial(cid)
        if c.state.is_finished():  # told here, or another worker's: nothing more to copy
            self._open.discard(t.number)
            return
        for name, value in t.params.items():
            if name not in c.params:
                dist = t.distributions[name]
                mem.set_trial_param(cid, name, dist.to_internal_repr(value), dist)
        for key, value in t.system_attrs.items():
            if c.system_attrs.get(key, _MISSING) != value:
                mem.set_trial_system_attr(cid, key, value)
        if t.state.is_finished():
            mem.set_trial_state_values(cid, t.state, t.values)
            self._open.discard(t.number)
        elif t.state == TrialState.RUNNING and c.state == TrialState.WAITING:
            mem.set_trial_state_values(cid, TrialState.RUNNING)

    # -- asking ------------------------------------------------------------------------------

    def ask(self, k: int, distributions: dict[str, Any], into: list[Asked]) -> None:
        """Ask ``k`` trials with ``distributions``, queued ones first, each written to the
        study and appended to ``into`` at once (so that a caller unwinding from an error can
        fail them). The copy is as the last :meth:`read` left it."""
        queue = [t for t in self.trials if t.state == TrialState.WAITING]
        guess = len(self.trials)  # the number the next new trial gets if it is the next one
        for _ in range(k):
            popped = self._pop(queue)
            trial = self.copy.ask(distributions)
            try:
                cid = self.memory.get_trial_id_from_study_id_trial_number(self._copy_study,
                                                                          trial.number)
                c = self.memory.get_trial(cid)
                if self._number.get(cid) != (popped[0].number if popped else None):
                    raise RuntimeError("tuning: the in-memory copy popped another queued "
                                       "trial than the study")
                if popped is not None:
                    w, tid = popped
                    number = w.number
                    self._write_popped(w, tid, c)
                else:
                    tid = self.storage.create_new_trial(self.study_id,
                                                        template_trial=self._template(c))
                    number = self._number_of(tid, guess)
                    self._map(number, cid)
                    guess = number + 1
            except BaseException:
                self.copy.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
                raise
            self._open.add(number)
            into.append(Asked(number, tid, dict(c.params), trial))

    @staticmethod
    def _template(c: FrozenTrial) -> FrozenTrial:
        """The trial to write for the copy's new trial ``c``: RUNNING, with everything."""
        attrs = {k: v for k, v in c.system_attrs.items() if not k.startswith(_NOT_COPIED)}
        return optuna.trial.create_trial(state=TrialState.RUNNING, params=c.params,
                                         distributions=c.distributions,
                                         user_attrs=c.user_attrs, system_attrs=attrs)

    def _number_of(self, tid: int, guess: int) -> int:
        """The study's number of its new trial ``tid``, probably ``guess`` (module doc)."""
        try:
            if self.storage.get_trial_id_from_study_id_trial_number(self.study_id,
                                                                    guess) == tid:
                return guess
        except KeyError:
            pass
        return int(self.storage.get_trial_number_from_id(tid))

    def _pop(self, queue: list[FrozenTrial]) -> tuple[FrozenTrial, int] | None:
        """Take the first queued trial that no other worker takes first (with its id)."""
        while queue:
            w = queue.pop(0)
            tid = self.storage.get_trial_id_from_study_id_trial_number(self.study_id,
                                                                       w.number)
            try:
                if self.storage.set_trial_state_values(tid, state=TrialState.RUNNING):
                    return w, tid
            except optuna.exceptions.UpdateFinishedTrialError:
                pass
            cid = self._copy_id[w.number]  # another worker's: not queued in the copy either
            if self.memory.get_trial(cid).state == TrialState.WAITING:
                self.memory.set_trial_state_values(cid, TrialState.RUNNING)
        return None

    def _write_popped(self, w: FrozenTrial, tid: int, c: FrozenTrial) -> None:
        """Write what asking the queued trial ``w`` added in the copy (``c``) to the study."""
        for name, value in c.params.items():
            if name not in w.params:
                dist = c.distributions[name]
                self.storage.set_trial_param(tid, name, dist.to_internal_repr(value), dist)
        for key, value in c.system_attrs.items():
            if not key.startswith(_NOT_COPIED) and w.system_attrs.get(key, _MISSING) != value:
                self.storage.set_trial_system_attr(tid, key, value)

    # -- telling -----------------------------------------------------------------------------

    def tell(self, a: Asked, values: Sequence[float] | None = None,
             state: TrialState = TrialState.COMPLETE,
             user_attrs: dict[str, Any] | None = None) -> None:
        """Write ``user_attrs`` and the trial's end (``state``, ``values``) to the study, then
        tell the copy (the sampler). Raises
        :class:`optuna.exceptions.UpdateFinishedTrialError`, the copy untouched, when the
        study's trial is finished already (another worker failed it as stale); the next
        :meth:`read` copies its end."""
        for key, value in (user_attrs or {}).items():
            self.storage.set_trial_user_attr(a.trial_id, key, value)
        vals = None if values is None else [float(v) for v in values]
        self.storage.set_trial_state_values(a.trial_id, state, vals)
        if state == TrialState.FAIL:
            self.failed.add(a.number)
        self.copy.tell(a.trial, vals, state=state, skip_if_finished=True)
        self._open.discard(a.number)

    def fail(self, a: Asked) -> None:
        """Fail the trial in the study and in the copy, if not finished (best effort: for a
        worker unwinding from an error)."""
        for fail in (lambda: self.storage.set_trial_state_values(a.trial_id, TrialState.FAIL),
                     lambda: self.copy.tell(a.trial, state=TrialState.FAIL,
                                            skip_if_finished=True)):
            try:
                fail()
            except Exception:  # noqa: BLE001 - finished already, or the storage is gone
                pass
