"""How a worker asks and writes its trials (tuning.mirror, the deferred first heartbeat).

- with one worker, the worker loop (``run_worker``: the sampler asking on an in-memory copy,
  each trial written once) gives the study of Optuna's plain ``study.ask`` / ``study.tell``
  loop on the storage, bit for bit, queued default gains and failed trials included;
- a tell is committed when it returns: another connection sees it at once;
- two workers asking at once: each trial gets its own number (the look-up of the next number,
  or the storage's answer when another worker's trial took it);
- a queued trial is popped by one worker only; the other asks a new one;
- surplus trials of a race are failed before simulation, and a worker alone settles the check
  without reading the study;
- a tell of a trial that another worker failed meanwhile raises, and the next read copies the
  failure;
- a batch shorter than the heartbeat interval costs no heartbeat; a longer one beats.
"""

from __future__ import annotations

import json
import math
import time

import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.storages import InMemoryStorage
from optuna.trial import TrialState

from tuning import Ensemble, StudySettings, builtin_space
from tuning.heartbeat import HEARTBEAT_ATTR, Heartbeat
from tuning.mirror import HOLDS_SLOT, Asked, Mirror
from tuning.objective import ObjectiveConfig
from tuning.storage import open_storage, resolve_storage
from tuning.study import (
    SCORE_ATTR,
    SURPLUS_ATTR,
    _drop_surplus,
    make_sampler,
    open_study,
    run_worker,
)

pytestmark = pytest.mark.filterwarnings(
    "ignore::optuna.exceptions.ExperimentalWarning",
    "ignore:Heartbeat of storage is supposed to be used with Study.optimize")

DISTS = {"x": FloatDistribution(1.0, 100.0, log=True), "y": FloatDistribution(0.0, 1.0)}


def _bits(study: optuna.Study) -> list[tuple]:
    """Every trial's number, state, parameters and values (floats as their exact bits) and
    score attribute (without the worker's name)."""
    return [(t.number, t.state.name, {k: float(v).hex() for k, v in t.params.items()},
             [float(v).hex() for v in t.values or []],
             json.dumps(t.user_attrs.get(SCORE_ATTR, {}) | {"worker": None}, sort_keys=True))
            for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)]


def _storage(tmp_path, name="s.db"):
    return open_storage(resolve_storage(f"sqlite:///{tmp_path / name}", tmp_path))


def _plain_loop(study, objective, space, n_trials: int, batch: int) -> None:
    """The worker loop as it was before tuning.mirror: Optuna's own ask and tell on the
    storage, the same batches."""
    dists = space.distributions()
    while True:
        trials = study.get_trials(deepcopy=False)
        holders = [t for t in trials if t.state in HOLDS_SLOT]
        done = sum(t.state == TrialState.COMPLETE for t in holders)
        if done >= n_trials:
            return
        waiting = sum(t.state == TrialState.WAITING for t in holders)
        k = min(batch, max(0, n_trials - len(holders)) + waiting)
        asked = [study.ask(dists) for _ in range(k)]
        for t, s in zip(asked, objective.score([space.gains(t.params) for t in asked]),
                        strict=True):
            t.set_user_attr(SCORE_ATTR, {**s.summary(), "worker": "plain"})
            study.tell(t, list(s.values))


def test_run_worker_gives_the_study_of_optunas_own_ask_and_tell(tmp_path):
    """The default gains queued as trial 0, 10 random start-up trials, then TPE's model:
    the same seed gives the same trials, values and scores, bit for bit."""
    settings = StudySettings(space=builtin_space("ncsmc"),
                             ensemble=Ensemble(n_seeds=1, holdout_seeds=1, duration=0.5),
                             objective=ObjectiveConfig())
    runs = []
    for name in ("worker", "plain"):
        storage = _storage(tmp_path, f"{name}.db")
        study, objective = open_study(storage, "s", settings)
        study.sampler = make_sampler("tpe", 11, settings.objective, 4)
        if name == "worker":
            timing = run_worker(study, objective, settings.space, 14, batch=4,
                                heartbeat=Heartbeat(storage, 10))
            assert timing.told == 14 and timing.batches == 4
            # the sampler goes on with the study itself (its copy had the study's id)
            more = study.ask(settings.space.distributions())
            study.tell(more, state=TrialState.FAIL)
        else:
            _plain_loop(study, objective, settings.space, 14, 4)
        runs.append(_bits(study)[:14])
    assert [r[1] for r in runs[0]] == ["COMPLETE"] * 14
    assert runs[0] == runs[1]


def test_the_copy_asks_what_optuna_asks_on_the_storage_and_every_tell_is_committed(tmp_path):
    """A stand-in objective, a queued trial, a failed trial in every batch: the in-memory copy
    asks what Optuna's own ask on the database would; when ``tell`` returns, another
    connection to the database sees the trial finished."""

    def f(p: dict) -> float:
        return (math.log(p["x"]) - 2.0) ** 2 + (p["y"] - 0.3) ** 2

    def sampler() -> optuna.samplers.BaseSampler:
        return optuna.samplers.TPESampler(seed=5, multivariate=True, constant_liar=True,
                                          n_startup_trials=4)

    def fails(number: int) -> bool:
        return number % 3 == 1

    ref = optuna.create_study(storage=_storage(tmp_path, "ref.db"), sampler=sampler())
    ref.enqueue_trial({"x": 10.0, "y": 0.5})
    for _ in range(5):
        batch = [ref.ask(DISTS) for _ in range(3)]
        for t in batch:
            ref.tell(t, None if fails(t.number) else f(t.params),
                     state=TrialState.FAIL if fails(t.number) else TrialState.COMPLETE)
    storage = _storage(tmp_path, "mirror.db")
    study = optuna.create_study(storage=storage, study_name="m", sampler=sampler())
    study.enqueue_trial({"x": 10.0, "y": 0.5})
    other = optuna.load_study(study_name="m", storage=f"sqlite:///{tmp_path / 'mirror.db'}")
    m = Mirror(study, storage)
    for _ in range(5):
        m.read()
        asked: list[Asked] = []
        m.ask(3, DISTS, asked)
        for a in asked:
            if fails(a.number):
                m.tell(a, state=TrialState.FAIL)
            else:
                m.tell(a, [f(a.params)])
            seen = other.get_trials(deepcopy=False)[a.number]
            assert seen.state == (TrialState.FAIL if fails(a.number) else TrialState.COMPLETE)
    got = [(t.number, t.state, t.params, t.values) for t in study.get_trials()]
    assert got == [(t.number, t.state, t.params, t.values) for t in ref.get_trials()]
    assert got[0][2] == {"x": 10.0, "y": 0.5}
    # the copy's constant-liar attributes stay in the copy (module doc)
    assert not [k for t in study.get_trials() for k in t.system_attrs
                if k.startswith("tpe:relative_params")]


def test_the_in_memory_storage_hands_out_ids_and_numbers_as_the_mirror_relies_on(tmp_path):
    """tuning.mirror's module doc: InMemoryStorage gives study ids in creation order, never a
    deleted one's again, and numbers trials in creation order. A study that is the third of
    its database (id 3) gets a copy of id 3, holding its trials under their numbers."""
    memory = InMemoryStorage()
    ids = []
    for _ in range(3):
        ids.append(memory.create_new_study([optuna.study.StudyDirection.MINIMIZE]))
        memory.delete_study(ids[-1])
    assert ids == [0, 1, 2]
    assert memory.create_new_study([optuna.study.StudyDirection.MINIMIZE]) == 3

    storage = _storage(tmp_path)
    for name in ("a", "b"):
        optuna.create_study(storage=storage, study_name=name)
    study = optuna.create_study(storage=storage, study_name="c",
                                sampler=optuna.samplers.RandomSampler(seed=1))
    for x in (2.0, 3.0):
        study.enqueue_trial({"x": x, "y": 0.5})
    study.optimize(lambda t: t.suggest_float("x", 1.0, 100.0, log=True)
                   + t.suggest_float("y", 0.0, 1.0), n_trials=3)
    m = Mirror(study, storage)
    assert m.study_id == storage.get_study_id_from_name("c") == 3
    assert m.memory.get_study_id_from_name(m.copy.study_name) == 3
    m.read()
    copied = m.copy.get_trials(deepcopy=False)
    assert [(t.number, t.params) for t in copied] == \
        [(t.number, t.params) for t in study.get_trials(deepcopy=False)]
    asked: list[Asked] = []
    m.ask(2, DISTS, asked)
    assert [a.number for a in asked] == [a.trial.number for a in asked] == [3, 4]


def test_two_workers_asking_at_once_get_their_own_trial_numbers(tmp_path):
    storage = _storage(tmp_path)
    study = optuna.create_study(storage=storage, study_name="s")
    a = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=1)), storage)
    b = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=2)), storage)
    assert a.read() == b.read() == []  # both read before any trial
    asked_a: list[Asked] = []
    asked_b: list[Asked] = []
    a.ask(2, DISTS, asked_a)
    b.ask(2, DISTS, asked_b)  # created after a's: numbers 2, 3, not 0, 1
    a.ask(1, DISTS, asked_a)  # created after b's: 4
    assert [x.number for x in asked_a] == [0, 1, 4]
    assert [x.number for x in asked_b] == [2, 3]
    db = {t.number: t for t in study.get_trials()}
    sid = storage.get_study_id_from_name("s")
    for x in asked_a + asked_b:
        assert db[x.number].params == x.params and db[x.number].state == TrialState.RUNNING
        assert storage.get_trial_id_from_study_id_trial_number(sid, x.number) == x.trial_id
    for m, asked in ((a, asked_a), (b, asked_b)):
        for x in asked:
            m.tell(x, [math.fsum(x.params.values())])
    for m in (a, b):  # each copy gets the other's trials at its next read
        m.read()
        assert [t.state for t in m.copy.get_trials()] == [TrialState.COMPLETE] * 5
        assert sorted(t.params["x"] for t in m.copy.get_trials()) == \
            sorted(t.params["x"] for t in study.get_trials())
    assert all(t.state == TrialState.COMPLETE for t in study.get_trials())


def test_a_queued_trial_is_popped_by_one_worker_only(tmp_path):
    storage = _storage(tmp_path)
    study = optuna.create_study(storage=storage, study_name="s")
    study.enqueue_trial({"x": 3.0})
    a = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=1)), storage)
    b = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=2)), storage)
    a.read()
    b.read()
    asked_a: list[Asked] = []
    asked_b: list[Asked] = []
    a.ask(1, DISTS, asked_a)
    b.ask(1, DISTS, asked_b)  # b found trial 0 taken: a new trial, and its copy knows
    assert [(x.number, x.params["x"]) for x in asked_a] == [(0, 3.0)]
    assert [x.number for x in asked_b] == [1] and asked_b[0].params["x"] != 3.0
    assert b.copy.get_trials()[0].state == TrialState.RUNNING
    db = study.get_trials()
    assert db[0].params == asked_a[0].params and db[1].params == asked_b[0].params
    assert [t.state for t in db] == [TrialState.RUNNING] * 2


def test_surplus_trials_of_a_race_are_failed_before_simulation(tmp_path):
    storage = _storage(tmp_path)
    study = optuna.create_study(storage=storage, study_name="s")
    a = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=1)), storage)
    b = Mirror(optuna.load_study(study_name="s", storage=storage,
                                 sampler=optuna.samplers.RandomSampler(seed=2)), storage)
    a.read()
    b.read()
    asked_a: list[Asked] = []
    asked_b: list[Asked] = []
    b.ask(2, DISTS, asked_b)
    b.tell(asked_b[0], state=TrialState.FAIL)  # a failed trial holds no slot
    a.ask(3, DISTS, asked_a)  # 2, 3, 4: a's reads showed no trial, 3 free slots
    reads = []
    get = a.study.get_trials
    a.study.get_trials = lambda *args, **kw: reads.append(1) or get(*args, **kw)
    # with 5 slots the bound settles it without a read: 4 - 0 known failures < 5
    assert _drop_surplus(a, list(asked_a), 5) == asked_a and reads == []
    # with 3 slots it does not: the study is read; b's trial 1 holds a slot, trial 0 none
    kept = _drop_surplus(a, list(asked_a), 3)
    assert [x.number for x in kept] == [2, 3] and reads == [1]
    t4 = study.get_trials()[4]
    assert t4.state == TrialState.FAIL and SURPLUS_ATTR in t4.user_attrs
    # now a knows trial 0 failed: the bound settles 4 slots without a read
    assert _drop_surplus(a, kept, 4) == kept and reads == [1]


def test_a_tell_of_a_trial_failed_meanwhile_raises_and_the_next_read_copies_it(tmp_path):
    storage = _storage(tmp_path)
    study = optuna.create_study(storage=storage, study_name="s")
    m = Mirror(study, storage)
    m.read()
    asked: list[Asked] = []
    m.ask(2, DISTS, asked)
    storage.set_trial_state_values(asked[0].trial_id, TrialState.FAIL)  # another worker
    with pytest.raises(optuna.exceptions.UpdateFinishedTrialError):
        m.tell(asked[0], [1.0])
    m.tell(asked[1], [2.0])
    assert [t.state for t in m.copy.get_trials()] == [TrialState.RUNNING, TrialState.COMPLETE]
    m.read()
    assert [t.state for t in m.copy.get_trials()] == [TrialState.FAIL, TrialState.COMPLETE]
    assert m.failed == {0}


def test_a_short_batch_costs_no_heartbeat_and_a_long_one_beats(tmp_path):
    storage = _storage(tmp_path)
    study = optuna.create_study(storage=storage, study_name="s")
    hb = Heartbeat(storage, 1)
    ids = [storage.create_new_trial(storage.get_study_id_from_name("s")) for _ in range(3)]
    with hb.beating(study, trial_ids=ids[:1], now=False):
        time.sleep(0.2)
    storage.set_trial_state_values(ids[1], TrialState.FAIL)  # a finished trial is skipped
    with hb.beating(study, trial_ids=ids[1:], now=False):
        time.sleep(1.5)
    short, told, long = (storage.get_trial(i) for i in ids)
    assert HEARTBEAT_ATTR not in short.system_attrs and HEARTBEAT_ATTR not in told.system_attrs
    assert HEARTBEAT_ATTR in long.system_attrs
