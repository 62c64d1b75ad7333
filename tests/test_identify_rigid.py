"""The rigid-arm calibration (``twolink identify --model rigid``): the base-parameter model, the
consistent link parameters, and the round trip on arms simulated by the project.

Worlds: ten arms with distributed links (centres of mass part-way along the links, link
inertias) and other masses and lengths than the paper's, payloads, rotor inertias and per-joint
friction. Each rig runs its own controller (PD + gravity on its arm, tuned to its inertia) along
the excitation ``twolink identify --design`` writes for the rigid model about its posture (the
upright, q1 = pi/2, or hanging, q1 = pi), logged with Hall-quantised angles as a rig logs them,
10 s each. The fit (least squares, refinement at the default torque weight) must give every base
parameter within 2 %.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.controllers import PDGains
from twolink_gym.dynamics import inverse_dynamics
from twolink_gym.identify.baseparams import (
    INERTIAL,
    LINK_NAMES,
    LinkParams,
    base_of_links,
    base_of_scenario,
    base_torque,
    consistent_links,
    identifiability,
    links_of_scenario,
    mass_matrix_pd,
    scenario_with_links,
)
from twolink_gym.identify.design import design_excitation
from twolink_gym.identify.regressor import smooth_sign
from twolink_gym.identify.rigid import fit_base
from twolink_gym.identify.rigid_run import fit_rigid, read_logs
from twolink_gym.riglog import RigLog, log_from_rollout
from twolink_gym.trajectories import FourierSeries

PAPER = tg.get_scenario("paper")


def _random_arm(rng, coriolis: str = "lagrange") -> tg.ArmParams:
    L1, L2 = rng.uniform(0.2, 0.5, 2)
    m1, m2 = rng.uniform(0.2, 2, 2)
    return PAPER.arm.replace(L1=L1, L2=L2, m1=m1, m2=m2, lc1=L1 * rng.uniform(0.2, 1.2),
                             lc2=L2 * rng.uniform(0.2, 1.4), I1=m1 * rng.uniform(0, 0.01),
                             I2=m2 * rng.uniform(0, 0.01), coriolis=coriolis)


def test_calibration_regressor_is_the_simulators_inverse_dynamics():
    """tau = Y theta equals the project's inverse dynamics (Eq. 1) plus rotor inertia and
    friction, for distributed arms with payloads and rotors, either Coriolis vector."""
    rng = np.random.default_rng(1)
    for k in range(6):
        arm = _random_arm(rng, "appendix" if k == 5 else "lagrange")
        payload = rng.uniform(0, 0.5)
        j, b, fc = rng.uniform(0, 0.3, 2), rng.uniform(0, 0.3, 2), rng.uniform(0, 2, 2)
        scen = PAPER.replace(arm=arm, payload=payload,
                             actuator=dict(rotor_inertia=tuple(j), viscous=tuple(b),
                                           coulomb=tuple(fc)))
        q, dq, ddq = rng.normal(size=(3, 40, 2)) * 2
        vc = scen.actuator.coulomb_velocity
        truth = (inverse_dynamics(q, dq, ddq, arm.with_payload(payload)) + j * ddq
                 + b * dq + fc * smooth_sign(dq, vc))
        got = base_torque(base_of_scenario(scen), q, dq, ddq, arm, vc)
        np.testing.assert_allclose(got, truth, rtol=1e-11, atol=1e-11)


def test_link_parameters_give_the_arms_own_base_parameters():
    """base_of_links (the map the consistent-links search inverts) agrees with
    ArmParams.base_parameters plus the rotor inertias, payload folded in; and the scenario
    written from link parameters has exactly them."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        arm = _random_arm(rng)
        scen = PAPER.replace(arm=arm, payload=rng.uniform(0, 0.3),
                             actuator=dict(rotor_inertia=tuple(rng.uniform(0, 0.2, 2))))
        links = links_of_scenario(scen)
        np.testing.assert_allclose(base_of_links(links, arm.L1),
                                   base_of_scenario(scen)[INERTIAL], rtol=1e-12)
        lengths = PAPER.replace(arm=PAPER.arm.replace(L1=arm.L1, L2=arm.L2))
        again = scenario_with_links(lengths, links, (0.1, 0.2), (0.3, 0.4))
        np.testing.assert_allclose(base_of_scenario(again)[INERTIAL],
                                   base_of_scenario(scen)[INERTIAL], rtol=1e-12)


def _random_links(rng) -> LinkParams:
    m1, m2 = rng.uniform(0.3, 2.0, 2)
    return LinkParams(m1=m1, lc1=rng.uniform(0.05, 0.3), I1=m1 * rng.uniform(0, 0.01),
                      rotor_inertia_1=rng.uniform(0, 0.05), m2=m2, lc2=rng.uniform(0.05, 0.4),
                      I2=m2 * rng.uniform(0, 0.01), rotor_inertia_2=rng.uniform(0, 0.05))


def test_consistent_links_give_the_base_parameters_and_are_physical():
    rng = np.random.default_rng(2)
    for _ in range(8):
        truth = _random_links(rng)
        th = base_of_links(truth, PAPER.arm.L1)
        links, achieved, note = consistent_links(th, PAPER)
        assert note == ""
        np.testing.assert_allclose(achieved, th, rtol=1e-7)
        x = links.as_array()
        assert x[0] > 0 and x[4] > 0 and np.all(x[[2, 3, 6, 7]] >= 0)
        assert mass_matrix_pd(np.concatenate([achieved, np.zeros(4)]), PAPER.arm.L1)
        # the rotor inertia of joint 2 is Z3 - Z2: the one link parameter fixed by the data
        assert links.rotor_inertia_2 == pytest.approx(truth.rotor_inertia_2, abs=1e-7)


def test_consistent_links_keep_the_base_where_the_data_cannot_tell():
    """With the base scenario's own base parameters, the answer is the base's link set."""
    scen = PAPER.replace(payload=0.1)
    links, _, _ = consistent_links(base_of_scenario(scen)[INERTIAL], scen)
    np.testing.assert_allclose(links.as_array(), links_of_scenario(scen).as_array(),
                               rtol=1e-5, atol=1e-7)


def test_inconsistent_base_parameters_are_projected_with_a_note():
    th = base_of_scenario(PAPER)[INERTIAL].copy()
    th[2] = 0.5 * th[1]  # Z3 < Z2: a negative rotor inertia on joint 2
    links, achieved, note = consistent_links(th, PAPER)
    assert "no physically consistent arm" in note
    assert links.rotor_inertia_2 >= 0 and np.all(links.as_array() >= 0)


def test_only_the_second_rotor_inertia_is_separately_identifiable():
    ident = identifiability(links_of_scenario(PAPER), PAPER)
    assert ident == {n: n == "rotor_inertia_2" for n in LINK_NAMES}


# --- the round trip on the project's worlds ------------------------------------------------------

WORLDS = [  # name, arm (distributed links), payload, rotor inertia, viscous, coulomb, hanging
    ("light-upright", dict(m1=0.3, m2=0.5, lc1=0.16, lc2=0.2, I1=2e-3, I2=4e-3), 0.0,
     (0.2, 0.1), (0.2, 0.1), (1.0, 0.5), False),
    ("heavy-upright", dict(m1=1.2, m2=0.9, lc1=0.2, lc2=0.25, I1=8e-3, I2=6e-3), 0.2,
     (0.3, 0.25), (0.3, 0.3), (2.0, 1.5), False),
    ("long-upright", dict(L1=0.45, L2=0.4, lc1=0.3, lc2=0.3, I1=5e-3, I2=5e-3), 0.1,
     (0.15, 0.15), (0.1, 0.2), (0.5, 1.0), False),
    ("short-hanging", dict(L1=0.25, L2=0.2, lc1=0.12, lc2=0.12, I1=1e-3, I2=1e-3), 0.05,
     (0.1, 0.2), (0.15, 0.1), (0.8, 0.6), True),
    ("paper-hanging", {}, 0.0, (0.214, 0.214), (0.3, 0.3), (1.0, 1.0), True),
    ("payload-hanging", dict(m2=0.4, lc2=0.18, I2=3e-3), 0.4, (0.2, 0.1), (0.2, 0.05),
     (1.5, 0.3), True),
    ("sticky-upright", dict(lc1=0.2, I1=5e-3), 0.1, (0.25, 0.2), (0.15, 0.1), (3.0, 2.5),
     False),
    ("viscous-hanging", dict(m1=0.8, lc1=0.1, lc2=0.3, I1=4e-3, I2=2e-3), 0.1, (0.2, 0.3),
     (0.5, 0.4), (0.3, 0.3), True),
    ("odd-upright", dict(L1=0.3, L2=0.5, m1=0.5, m2=0.3, lc1=0.15, lc2=0.6, I1=3e-3,
                         I2=6e-3), 0.0, (0.1, 0.3), (0.2, 0.1), (1.2, 0.4), False),
    ("mixed-hanging", dict(L1=0.4, m2=1.0, lc1=0.25, lc2=0.15, I1=6e-3, I2=8e-3), 0.15,
     (0.3, 0.1), (0.15, 0.25), (0.6, 1.8), True),
]


def _world(arm, payload, j, b, fc) -> tg.Scenario:
    return PAPER.replace(arm=PAPER.arm.replace(**arm), payload=payload,
                         actuator=dict(rotor_inertia=j, viscous=b, coulomb=fc))


def _lengths_only(truth: tg.Scenario) -> tg.Scenario:
    """What the user knows: the paper's arm with the rig's link lengths."""
    return PAPER.replace(arm=PAPER.arm.replace(L1=truth.arm.L1, L2=truth.arm.L2))


@functools.cache
def _design(hanging: bool, L1: float, L2: float, duration: float = 10.0) -> FourierSeries:
    """The excitation ``twolink identify --design`` would write for the rigid model, about the
    rig's posture, for an arm of these lengths (the paper's masses: the truth is unknown)."""
    base = PAPER.replace(arm=PAPER.arm.replace(L1=L1, L2=L2))
    return design_excitation(duration, scenario=base, seed=0, model="rigid",
                             center=(math.pi if hanging else math.pi / 2, 0.0))


def _rig_controller(truth: tg.Scenario, omega: float = 9.0) -> tg.KernelController:
    """The rig's own controller: PD + gravity on its arm, each joint tuned to ``omega`` [rad/s]
    and damping 0.7 on its inertia (M11 at the straight elbow plus the rotor; M22 plus its)."""
    th = base_of_scenario(truth)
    inertia = np.array([th[0] + 2 * truth.arm.L1 * th[4], th[2]])
    gains = PDGains(Kp=tuple(inertia * omega ** 2), Kd=tuple(2 * 0.7 * omega * inertia))
    return tg.make_controller("pd", gains=gains, model=truth.arm.with_payload(truth.payload))


def _rig_log(truth: tg.Scenario, hanging: bool, duration: float = 10.0):
    """10 s of the designed excitation on the rig, logged as a rig logs (Hall-quantised
    angles, the applied torque)."""
    traj = _design(hanging, truth.arm.L1, truth.arm.L2, duration)
    run = tg.simulate(_rig_controller(truth), scenario=truth, trajectory=traj,
                      duration=duration, seed=0)
    return log_from_rollout(run)


@pytest.mark.parametrize("world", WORLDS, ids=[w[0] for w in WORLDS])
def test_round_trip_base_parameters_within_2_percent(world):
    """Every base parameter of a distributed arm, hanging or upright, with payload, rotors and
    friction, within 2 % from one 10 s log (least squares, refinement, default weight)."""
    name, arm, payload, j, b, fc, hanging = world
    truth = _world(arm, payload, j, b, fc)
    fit = fit_rigid([_rig_log(truth, hanging)], _lengths_only(truth))
    want = base_of_scenario(truth)
    err = np.abs(fit.theta - want) / want
    assert np.all(err < 0.02), dict(zip(fit.linear.names, np.round(100 * err, 2), strict=True))


def test_several_logs_fit_better_than_each_alone():
    """Two short logs of different motions (about the upright and hanging): fitted together
    they give the base parameters better than either does alone (RMS relative error)."""
    truth = _world(dict(m1=0.6, lc1=0.2, I1=3e-3, lc2=0.25, I2=2e-3), 0.1, (0.2, 0.15),
                   (0.2, 0.1), (1.0, 0.8))
    logs = [_rig_log(truth, h, duration=4.0) for h in (False, True)]
    want = base_of_scenario(truth)
    base = _lengths_only(truth)

    def error(logs_) -> float:
        fit = fit_rigid(logs_, base, max_nfev=10)
        return float(np.sqrt(np.mean(((fit.theta - want) / want) ** 2)))

    both = error(logs)
    alone = [error([lg]) for lg in logs]
    assert both < min(alone), (both, alone)


def test_every_segment_is_its_own_stretch():
    """A log cut by a gap is fitted on both segments, each filtered alone: the least squares
    equals that of the two segments given as two logs, bit for bit, and differs from the rows
    laid end to end as one log (a derivative across the gap)."""
    truth = _world(dict(lc1=0.2, I1=5e-3), 0.1, (0.2, 0.2), (0.2, 0.2), (1.0, 1.0))
    lg = _rig_log(truth, False, duration=8.0)
    n = len(lg)
    first, second = lg.window(0, n // 2), lg.window(n // 2 + 40, n)  # 40 rows lost: a gap
    cut = dataclasses.replace(first, parts=(first, second))
    stretches = [st.log for st in read_logs([cut], [lg])[0]]
    assert len(stretches) == 2
    base = _lengths_only(truth)
    got = fit_base(stretches, base, cutoff_hz=8.0)
    alone = fit_base([first, second], base, cutoff_hz=8.0)
    np.testing.assert_array_equal(got.theta, alone.theta)
    glued = RigLog(t=np.arange(len(first) + len(second)) * lg.dt,
                             q=np.concatenate([first.q, second.q]),
                             tau=np.concatenate([first.tau, second.tau]))
    assert not np.allclose(fit_base([glued], base, cutoff_hz=8.0).theta, got.theta)


def test_a_log_with_a_joint_held_still_is_refused_in_one_line_naming_it():
    """Joint 2 locked (its angle reads one value) while joint 1 swings: no sample of joint 2 is
    fast enough to fit (its dry friction is unknown at rest), so the rigid fit says which joint
    and what to log instead, once (not once per filter cutoff)."""
    name, arm, payload, j, b, fc, hanging = WORLDS[0]
    truth = _world(arm, payload, j, b, fc)
    traj = _design(hanging, truth.arm.L1, truth.arm.L2, 10.0)
    c1 = float(np.broadcast_to(traj.offset, (2,))[0])
    held = dataclasses.replace(traj, a2=(0.0, 0.0, 0.0), b2=(0.0, 0.0, 0.0), offset=(c1, 0.4))
    run = tg.simulate(_rig_controller(truth), scenario=truth, trajectory=held, duration=10.0)
    lg = log_from_rollout(run)
    q = np.array(lg.q, dtype=float)
    q[:, 1] = q[0, 1]  # the locked joint
    with pytest.raises(ValueError) as exc:
        fit_rigid([dataclasses.replace(lg, q=q)], _lengths_only(truth))
    msg = str(exc.value)
    assert msg.startswith("logs: joint 2 barely moves: 0 of its samples are usable"), msg
    assert "\n" not in msg and msg.count("barely moves") == 1 and "--design" in msg
