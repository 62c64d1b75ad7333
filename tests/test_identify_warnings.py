"""Every warning ``twolink identify`` gives, both ways: it fires where the data show what it
names, and stays quiet where they do not.

The least squares' warnings (both models) are checked on synthetic logs whose motion is
analytic and whose torque is the model's own (so a warning can only come from what the motion
does or does not excite): a clean log gives none, and each one is made to fire by changing one
thing -- a joint that moves one way or not at all, a negative parameter, torque noise, a motion
whose columns are collinear. The warnings about the whole fit (the consistent arm, the mass
matrix, the held-out prediction, a segment too short, effects the model lacks) go through
:func:`twolink_gym.identify.identify`. "Effects the model lacks (e.g. Stribeck friction)": quiet
on a log the simulator wrote (whose friction is the model's), firing on the rig of
tests/independent_rig.py with a Stribeck breakaway peak (tests/test_identify.py has the
point-mass half on the same rig).
"""

from __future__ import annotations

import dataclasses
import math

import independent_rig as rig
import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.identify import identify
from twolink_gym.identify.baseparams import base_of_scenario, base_torque
from twolink_gym.identify.design import design_excitation
from twolink_gym.identify.fit import fit_linear
from twolink_gym.identify.rigid import fit_base
from twolink_gym.identify.rigid_run import LACKS
from twolink_gym.riglog import RigLog, log_from_rollout

DT = 2e-3
BASE = tg.get_scenario("paper").replace(sensing={"mode": "exact"},
                                        timing={"control_period_us": 2000})
"""The paper's arm, read exactly, at 500 Hz: what the synthetic logs are made of."""
RIG = BASE.replace(arm=BASE.arm.replace(lc1=0.2, I1=4e-3, lc2=0.25, I2=3e-3), payload=0.1,
                   actuator=dict(rotor_inertia=(0.25, 0.2), viscous=(0.3, 0.2),
                                 coulomb=(1.0, 0.8)))
"""A distributed arm (for the rigid fit's logs)."""
PM_RIG = BASE.replace(payload=0.1, actuator=dict(rotor_inertia=(0.25, 0.2), viscous=(0.3, 0.2),
                                                  coulomb=(1.0, 0.8)))
"""The paper's point-mass arm with actuators and payload (for the point-mass fit's logs)."""


def _motion(kind: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic (q, dq, ddq) (n, 2) at times ``t``: ``"rich"`` two harmonics per joint about
    the horizontal; ``"one-way"`` joint 2 turning at 0.3 rad/s; ``"still"`` joint 2 held;
    ``"crawl"`` joint 2 always slower than 0.05 rad/s; ``"collinear"`` one harmonic, joint 2
    proportional to joint 1's swing (the inertia columns then are linearly dependent);
    ``"lockstep-up"`` the same, 0.03 rad at 3 Hz about the upright (there a tip mass's gravity
    torque is proportional to the acceleration too, so the payload's column is a mix of the
    rotor inertias')."""
    w1, w2 = 2 * math.pi * 0.4, 2 * math.pi * 0.7

    def harm(a, w, ph):
        return (sum(ak * np.sin(k * w * t + ph) for k, ak in enumerate(a, 1)),
                sum(ak * k * w * np.cos(k * w * t + ph) for k, ak in enumerate(a, 1)),
                sum(-ak * (k * w) ** 2 * np.sin(k * w * t + ph) for k, ak in enumerate(a, 1)))

    q1, d1, a1 = harm((0.5, 0.2), w1, 0.0)
    q1 = q1 + math.pi / 2
    if kind == "rich":
        q2, d2, a2 = harm((0.6, 0.15), w2, 1.0)
    elif kind == "one-way":
        q2, d2, a2 = 0.3 * t - 1.0, 0.3 + 0 * t, 0 * t
    elif kind == "still":
        q2, d2, a2 = 0.2 + 0 * t, 0 * t, 0 * t
    elif kind == "crawl":
        q2, d2, a2 = harm((0.01,), w2, 1.0)
    elif kind in ("collinear", "lockstep-up"):
        amp, w, centre = (0.6, w1, math.pi / 2) if kind == "collinear" else (0.03, 6 * math.pi,
                                                                            0.0)
        s1, c1, a = harm((amp,), w, 0.0)
        q1, d1, a1 = centre + s1, c1, a
        q2, d2, a2 = 0.5 * s1, 0.5 * c1, 0.5 * a
    else:
        raise ValueError(kind)
    return (np.stack([q1, q2], -1), np.stack([d1, d2], -1), np.stack([a1, a2], -1))


def _synthetic(kind: str = "rich", theta: np.ndarray | None = None, noise: float = 0.0,
               duration: float = 12.0, seed: int = 0) -> RigLog:
    """A log of ``_motion(kind)`` with the torque of the base parameters ``theta`` (default
    :data:`RIG`'s) at the hold's midpoint t + dt/2, plus white noise of ``noise`` [N m]."""
    theta = base_of_scenario(RIG) if theta is None else theta
    t = np.arange(int(round(duration / DT))) * DT
    q, _, _ = _motion(kind, t)
    tau = base_torque(theta, *_motion(kind, t + DT / 2), BASE.arm,
                      BASE.actuator.coulomb_velocity)
    tau = tau + noise * np.random.default_rng(seed).normal(size=tau.shape)
    return RigLog(t=t, q=q, tau=tau)


def _has(warnings, *words: str) -> bool:
    return any(all(w in x for w in words) for x in warnings)


# --- the least squares' warnings, both models ----------------------------------------------------

LS_CASES = [  # (id, the log, the words of the warning: rigid fit, point-mass fit)
    ("one-way", dict(kind="one-way"), ("coulomb_2", "does not move both ways"),
     ("coulomb_2", "does not move both ways")),
    ("not-excited", dict(kind="one-way"), ("inertia_22 not excited",),
     ("rotor_inertia_2 not excited",)),
    ("bound", dict(theta_change=(5, -0.05)), ("viscous_1", "at its bound 0"),
     ("viscous_1", "at its bound 0")),
    ("poorly", dict(noise=6.0), ("poorly determined",), ("poorly excited",)),
    ("ill-conditioned", dict(kind="collinear", pm_kind="lockstep-up"), ("ill-conditioned",),
     ("ill-conditioned",)),
]


def _case_log(spec: dict, rigid: bool) -> RigLog:
    theta = base_of_scenario(RIG if rigid else PM_RIG).copy()
    if "theta_change" in spec:  # a base parameter set off its physical range
        k, v = spec["theta_change"]
        theta[k] = v
    kind = spec.get("kind", "rich") if rigid else spec.get("pm_kind", spec.get("kind", "rich"))
    return _synthetic(kind, theta, spec.get("noise", 0.0))


def _ls(log: RigLog, rigid: bool):
    return fit_base([log], BASE, cutoff_hz=8.0) if rigid else fit_linear(log, BASE)


@pytest.mark.parametrize("rigid", [True, False], ids=["rigid", "point-mass"])
def test_a_clean_log_gives_no_least_squares_warning(rigid):
    """The quiet half of every case below: rich motion, the model's own torque."""
    fit = _ls(_synthetic("rich", base_of_scenario(RIG if rigid else PM_RIG)), rigid)
    assert not fit.warnings, fit.warnings


@pytest.mark.parametrize("rigid", [True, False], ids=["rigid", "point-mass"])
@pytest.mark.parametrize("case", LS_CASES, ids=[c[0] for c in LS_CASES])
def test_each_least_squares_warning_fires_where_the_log_shows_it(case, rigid):
    _, spec, words_rigid, words_pm = case
    fit = _ls(_case_log(spec, rigid), rigid)
    assert _has(fit.warnings, *(words_rigid if rigid else words_pm)), fit.warnings


def test_a_joint_that_hardly_moves_is_named_by_the_point_mass_fit():
    """fires: joint 2 never faster than 0.05 rad/s; quiet: the clean log (above)."""
    fit = fit_linear(_synthetic("crawl", base_of_scenario(PM_RIG)), BASE)
    assert _has(fit.warnings, "joint 2: only", "usable samples"), fit.warnings


# --- the whole fit's warnings --------------------------------------------------------------------

def _identify(logs, tmp_path, **kw):
    return identify(logs, tmp_path, scenario=BASE, verdict=False, figures=False, **kw)


def test_an_arm_no_consistent_link_set_has_is_said_and_its_mass_matrix_checked(tmp_path):
    """fires: base parameters with inertia_22 < inertia_12 (a negative rotor inertia on joint
    2) and inertia_12^2 > inertia_11 inertia_22 (no positive definite mass matrix): the note
    that the links are the closest consistent arm, and the mass-matrix warning; quiet: the
    consistent rig."""
    bad = base_of_scenario(RIG).copy()
    bad[1], bad[2] = 0.8 * bad[0], 0.5 * bad[0]
    res = _identify([_synthetic("rich", bad)], tmp_path / "bad", refine=False)
    assert _has(res.warnings, "no physically consistent arm"), res.warnings
    assert _has(res.warnings, "not positive definite"), res.warnings
    ok = _identify([_synthetic("rich")], tmp_path / "ok", refine=False)
    assert not ok.warnings, ok.warnings


@pytest.mark.parametrize("model", ["rigid", "point-mass"])
def test_a_fit_that_does_not_beat_the_base_on_held_out_data_is_said(tmp_path, model):
    """fires: the held-out log is of another arm -- the base scenario's own -- so the base
    predicts it better than the fit; quiet: the held-out log of the fitted rig."""
    rig = base_of_scenario(RIG if model == "rigid" else PM_RIG)
    other = _synthetic("rich", base_of_scenario(BASE))
    res = _identify(_synthetic("rich", rig), tmp_path / "a", model=model, refine=False,
                    validate=other)
    assert _has(res.warnings, "does not predict the held-out", "better than the base")
    same = _identify(_synthetic("rich", rig), tmp_path / "b", model=model, refine=False,
                     validate=_synthetic("rich", rig, duration=6.0))
    assert not same.warnings, same.warnings


def test_a_segment_too_short_to_fit_is_left_out_with_a_note(tmp_path):
    """fires: a log cut by a gap into 10 s and 0.5 s; quiet: into 10 s and 5 s (both fitted)."""
    log = _synthetic("rich", duration=16.0)
    n = len(log)

    def cut(second: int) -> RigLog:
        a, b = log.window(0, 5000), log.window(n - second, n)
        return dataclasses.replace(a, parts=(a, b), source="cut.csv")

    res = _identify([cut(313)], tmp_path / "short", refine=False)
    assert _has(res.warnings, "segment 2/2", "left out of the fit"), res.warnings
    res = _identify([cut(3000)], tmp_path / "long", refine=False)
    assert not res.warnings, res.warnings
    assert sum(c.role == "fit" for c in res.per_log) == 2


@pytest.fixture(scope="module")
def rig_logs(tmp_path_factory):
    """15 s of the point-mass excitation (``twolink identify --design``) on the known world of
    tests/test_identify.py logged by the simulator, and on tests/independent_rig.py with a
    Stribeck breakaway peak: (simulator log, Stribeck rig csv)."""
    exc = design_excitation(15.0)
    world = tg.get_scenario("paper").replace(
        payload=0.2, actuator=dict(rotor_inertia=0.3, viscous=0.2, coulomb=2.0))
    sim = log_from_rollout(tg.simulate("ncsmc", scenario=world, trajectory=exc, duration=15.0,
                                       seed=0))
    truth = rig.RigTruth(rotor_inertia=(0.3, 0.25), viscous=(0.2, 0.25), coulomb=(1.0, 1.0),
                         static=(1.3, 1.3), payload=0.15)
    path = tmp_path_factory.mktemp("stribeck") / "rig.csv"
    rig.write_csv(path, rig.run_rig(truth, exc, duration=15.0))
    return sim, path


@pytest.mark.parametrize("model", ["rigid", "point-mass"])
def test_effects_the_model_lacks_quiet_on_the_simulators_log(rig_logs, tmp_path, model):
    sim, _ = rig_logs
    res = identify(sim, tmp_path, model=model, verdict=False, figures=False)
    assert not any(w.startswith("the rig may have effects the model lacks")
                   for w in res.warnings), res.warnings
    assert not res.warnings, res.warnings  # and nothing else either


def test_effects_the_model_lacks_fires_on_the_stribeck_rig(rig_logs, tmp_path):
    """The rigid fit's half (the point-mass one: tests/test_identify.py): the refinement moves
    the friction far outside the least squares' uncertainty."""
    _, path = rig_logs
    res = identify(path, tmp_path, verdict=False, figures=False)
    hits = [w for w in res.warnings if w.startswith(LACKS)]
    assert hits and "the refinement moved" in hits[0] and "viscous_1" in hits[0], res.warnings
