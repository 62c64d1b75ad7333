"""Heartbeats of running trials, and the failure and retry of trials whose worker died.

``study.optimize`` beats for one trial at a time; with batched ask/tell a worker runs a whole
batch at once, so :class:`Heartbeat` beats for every trial of the batch from one thread while
the batch is simulated (the compiled kernel releases the GIL). :meth:`Heartbeat.fail_stale`
marks the running trials whose heartbeat is older than the grace period as FAIL and queues a
retry of each (a WAITING copy of its parameters, up to ``max_retry`` times per trial).

- Database storages (SQLite, PostgreSQL, MySQL): Optuna's own mechanism,
  ``RDBStorage.record_heartbeat`` and :func:`optuna.storages.fail_stale_trials` with the
  storage's :class:`~optuna.storages.RetryHeartbeatStaleTrialCallback` (the database clock).
  The first beat also sets the trial system attribute ``tuning:heartbeat``.
- Journal files (no heartbeat in Optuna 5.1): the beat is that attribute, the writer's wall
  clock, updated at every beat; the same callback does the retry.
- A worker can die after a trial was created and before its first beat (asking a batch takes
  a while). Optuna's mechanism never fails a trial without a beat, so a running trial that
  has no ``tuning:heartbeat`` and started more than the grace period ago is stale too. (Both
  rules that read wall clocks need the workers' clocks to agree within the grace period, and
  they assume the study's running trials come from ``twolink tune`` workers.)
- The worker's batches (:func:`tuning.study.run_worker`) beat for the first time one
  ``interval`` after the batch was asked, not at once (``beating(..., now=False)``): a batch
  that ends sooner costs no heartbeat write at all, and until its first beat a trial is
  covered by the rule above (its start, on the asking worker's clock; grace = 3 x interval
  by default leaves two intervals for the clocks to disagree).

Only Optuna's public API is used: ``RDBStorage.record_heartbeat`` and
``get_heartbeat_interval``, :func:`optuna.storages.fail_stale_trials`,
:class:`~optuna.storages.RetryHeartbeatStaleTrialCallback`, and the storage methods of
:class:`~optuna.storages.BaseStorage` (``get_study_id_from_name``,
``get_trial_id_from_study_id_trial_number``, ``set_trial_state_values``,
``set_trial_system_attr``, ``get_trial``) on the storage object this module is given. A trial
is named by its number: Optuna's storage id of a trial (``Trial._trial_id``) is private, and
the storage maps (study, number) to it publicly. What has no public API: the list of a
storage's stale trials (``BaseHeartbeat._get_stale_trial_ids``, which
:func:`~optuna.storages.fail_stale_trials` calls for us) and a heartbeat for journal storages
(none exists), hence the ``tuning:heartbeat`` attribute above.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import datetime
from typing import Any

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

__all__ = ["Heartbeat", "HEARTBEAT_ATTR"]

HEARTBEAT_ATTR = "tuning:heartbeat"


class Heartbeat:
    """Beats for a batch of running trials; fails and retries trials whose beats stopped.

    ``storage`` is the object of :func:`tuning.storage.open_storage` (the one the study was
    created or loaded with); ``interval`` [s] between beats; a trial is stale after ``grace``
    [s] without one (default 3 x interval); a stale trial is retried up to ``max_retry`` times.
    """

    def __init__(self, storage: Any, interval: int, grace: int | None = None,
                 max_retry: int = 3) -> None:
        self.storage = storage
        self.interval = float(interval)
        self.grace = float(3 * interval if grace is None else grace)
        # Optuna's heartbeat: database storages opened with a heartbeat interval
        self.native = isinstance(storage, RDBStorage) and \
            storage.get_heartbeat_interval() is not None
        self._retry = RetryHeartbeatStaleTrialCallback(max_retry=max_retry)
        self._study_ids: dict[str, int] = {}

    def trial_ids(self, study: Any, numbers: Sequence[int]) -> list[int]:
        """The storage's ids of the trials ``numbers`` of ``study``."""
        name = study.study_name
        if name not in self._study_ids:
            self._study_ids[name] = self.storage.get_study_id_from_name(name)
        sid = self._study_ids[name]
        return [self.storage.get_trial_id_from_study_id_trial_number(sid, n) for n in numbers]

    def beat(self, trial_ids: Sequence[int], first: bool = False) -> None:
        """Record one heartbeat for each trial, by storage id (``first``: also mark it as
        beating). A trial finished meanwhile (told while its batch mates run) is skipped."""
        for tid in trial_ids:
            try:
                if self.native:
                    self.storage.record_heartbeat(tid)
                if first or not self.native:
                    self.storage.set_trial_system_attr(tid, HEARTBEAT_ATTR, time.time())
            except optuna.exceptions.UpdateFinishedTrialError:
                continue

    @contextmanager
    def beating(self, study: Any, numbers: Sequence[int] = (), *,
                trial_ids: Sequence[int] | None = None, now: bool = True) -> Iterator[None]:
        """Beat for the trials ``numbers`` of ``study`` (or the trials of storage ids
        ``trial_ids``) every ``interval`` seconds until the block ends, the first time at
        once if ``now``, else after one interval (see the module doc)."""
        ids = list(trial_ids) if trial_ids is not None else self.trial_ids(study, numbers)
        if now:
            self.beat(ids, first=True)
        stop = threading.Event()
        errors: list[BaseException] = []

        def loop() -> None:
            first = not now
            while not stop.wait(self.interval):
                try:
                    self.beat(ids, first=first)
                    first = False
                except Exception as exc:  # noqa: BLE001 - a missed beat must not kill the batch
                    errors.append(exc)

        th = threading.Thread(target=loop, name="tuning-heartbeat", daemon=True)
        th.start()
        try:
            yield
        finally:
            stop.set()
            th.join()

    def fail_stale(self, study: Any) -> list[int]:
        """Fail the study's stale running trials and queue their retries; their numbers."""
        running = {t.number for t in study.get_trials(deepcopy=False,
                                                      states=(TrialState.RUNNING,))}
        if not running:
            return []
        failed = []
        if self.native:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)
        now, wall = time.time(), datetime.now()
        for t in study.get_trials(deepcopy=True, states=(TrialState.RUNNING,)):
            beat = t.system_attrs.get(HEARTBEAT_ATTR)
            if beat is None:  # never beat: its worker died while asking
                started = t.datetime_start
                if started is None or (wall - started).total_seconds() <= self.grace:
                    continue
            elif self.native or now - float(beat) <= self.grace:
                continue
            [tid] = self.trial_ids(study, [t.number])
            try:
                if not self.storage.set_trial_state_values(tid, state=TrialState.FAIL):
                    continue
            except optuna.exceptions.UpdateFinishedTrialError:
                continue  # another worker failed it first
            failed.append(t.number)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                self._retry(study, self.storage.get_trial(tid))
        now_running = {t.number for t in study.get_trials(deepcopy=False,
                                                          states=(TrialState.RUNNING,))}
        return sorted((running - now_running) | set(failed))
