"""``twolink identify`` on MuJoCo arms: rigs the project did not simulate.

Each arm is an MJCF model (tests/mujoco_arm.py): links with distributed mass (centre of mass
part-way along the link, an inertia about it), a tip payload on some, viscous ``damping``, dry
friction as MuJoCo's ``frictionloss`` *constraint* (it holds a slow joint -- stiction -- and
is not the simulator's smooth Coulomb term), rotor ``armature`` on each joint's diagonal of M;
MuJoCo's RK4 at steps of at most 0.25 ms. A 500 Hz controller tracks the excitation of
:func:`~twolink_gym.identify.design.design_excitation` (designed for the user's guess of the
arm, not the truth) with PD + the guess's gravity. Now and then an update is late: the step to
it is 1.5-2.5 periods (the loop returns to its schedule after, skipping a slot it overran).
The torque it commands is held until the next update. The log is what such a rig writes: ``t``
the controller's clock (drifting by tens of ppm on some), the angle it read (Hall-quantised to
the paper's 1.31 mrad, or not), the commanded torque and its reference; angles from the
upward vertical, or ``q1`` from the hanging position read with ``--zero down``.

The truth is each MJCF's values in the base-parameter form (:func:`base_truth`), derived
here from the link values and checked against MuJoCo's compiled model (its M(q), with the
armature on the diagonal, its gravity, and its friction constraint's force at speed), and
against ``ArmParams.base_parameters``. The fit (``identify``, the default rigid model with its
refinement) must give the inertial base parameters within 5 % and each joint's viscous and
Coulomb friction within 25 %; several logs fitted together must beat each alone.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import dynamics as dyn
from twolink_gym.cli import main
from twolink_gym.identify import identify
from twolink_gym.identify.design import DEFAULT_PERIODS, design_excitation
from twolink_gym.trajectories import Trajectory

if os.environ.get("CI"):  # the dev extra has mujoco: on CI its absence is a failure
    import mujoco
else:
    mujoco = pytest.importorskip("mujoco")

from mujoco_arm import build_arm, to_project  # noqa: E402  after the check

PAPER = tg.get_scenario("paper")
HALL = PAPER.hall_resolution
"""The paper's Hall quantum at the joint [rad] (1.31 mrad)."""
PERIOD = 2e-3
"""The controller's period [s] (500 Hz)."""
SUBSTEP = 2.5e-4
"""Largest MuJoCo RK4 step [s]; an update interval is cut into equal steps no longer."""
DURATION = 6.0
"""Seconds of each arm's log."""
EXCITATION_PERIOD = 2.0
"""Base period of the designed excitation [s]: three repeats in a log, harmonics 0.5-1.5 Hz."""
LATE = 5
"""Late updates per log."""
T0 = 1000.0
"""The controller's clock at the first row [s]."""
KP, KD, LIMIT = np.array([120.0, 60.0]), np.array([10.0, 5.0]), 30.0
"""PD gains [N m/rad, N m s/rad] and the controller's torque limit [N m]."""
INERTIAL = ("inertia_11", "inertia_12", "inertia_22", "moment_1", "moment_2")
FRICTION = ("viscous_1", "viscous_2", "coulomb_1", "coulomb_2")
INERTIAL_TOL, FRICTION_TOL = 0.05, 0.25


@dataclass(frozen=True)
class MjArm:
    """A MuJoCo arm and how its rig runs and logs.

    Links: ``L`` [m], ``m`` [kg], ``lc`` [m] (centre of mass from the joint along the link),
    ``I`` [kg m^2] (about the centre of mass), per link 1 and 2; ``payload`` [kg] at the tip;
    per joint ``damping`` [N m s/rad], ``frictionloss`` [N m], ``armature`` [kg m^2].
    ``mj_zero``: MuJoCo's ``qpos = 0`` (``"upright"`` or ``"hanging"``), which is also the
    zero the rig's sensor logs (``--zero up`` / ``down``); ``swing``: q1 [rad, from the upward
    vertical] the excitation swings about (pi/2 horizontal, pi hanging); ``hall``: angles
    quantised to :data:`HALL` (else exact, and the user's base scenario says so);
    ``clock_ppm``: the controller clock's drift; ``guess``: the user's masses (m1, m2) [kg]
    and rotor inertia [kg m^2] (centres of mass guessed at mid-link, no link inertia)."""

    name: str
    L: tuple[float, float]
    m: tuple[float, float]
    lc: tuple[float, float]
    I: tuple[float, float]  # noqa: E741  the inertia, as in the docs
    payload: float
    damping: tuple[float, float]
    frictionloss: tuple[float, float]
    armature: tuple[float, float]
    mj_zero: str
    swing: float
    hall: bool
    clock_ppm: float
    guess: tuple[float, float, float]
    seed: int = 0

    @property
    def log_zero(self) -> str:
        """The ``--zero`` its logs need."""
        return "up" if self.mj_zero == "upright" else "down"

    @property
    def arm_values(self) -> dict[str, float]:
        """The link values as tests/mujoco_arm.py takes them."""
        return {"L1": self.L[0], "L2": self.L[1], "m1": self.m[0], "m2": self.m[1],
                "lc1": self.lc[0], "lc2": self.lc[1], "I1": self.I[0], "I2": self.I[1],
                "g": PAPER.arm.g}

    def build(self):
        """The compiled MuJoCo arm (tests/mujoco_arm.py's ArmModel)."""
        return build_arm(self.arm_values, payload=self.payload, damping=self.damping,
                         frictionloss=self.frictionloss, armature=self.armature,
                         zero=self.mj_zero, timestep=SUBSTEP, integrator="RK4")

    def base_scenario(self) -> tg.Scenario:
        """The user's base scenario: the right lengths, guessed masses, centres of mass at
        mid-link, no link inertia, a guessed actuator, the rig's sensing."""
        m1, m2, rotor = self.guess
        arm = PAPER.arm.replace(L1=self.L[0], L2=self.L[1], m1=m1, m2=m2,
                                lc1=self.L[0] / 2, lc2=self.L[1] / 2, I1=0.0, I2=0.0)
        scen = PAPER.replace(name=f"guess-{self.name}", arm=arm, payload=0.0,
                             actuator={"rotor_inertia": rotor, "viscous": 0.1,
                                       "coulomb": 0.3})
        return scen if self.hall else scen.replace(sensing={"mode": "exact"})


ARMS = (
    MjArm("upright-hall", L=(0.30, 0.25), m=(1.2, 0.6), lc=(0.13, 0.11), I=(0.012, 0.004),
          payload=0.0, damping=(0.15, 0.08), frictionloss=(0.5, 0.3), armature=(0.05, 0.02),
          mj_zero="upright", swing=math.pi / 2, hall=True, clock_ppm=0.0,
          guess=(1.0, 0.5, 0.03)),
    MjArm("hanging-swing-motor", L=(0.35, 0.30), m=(1.5, 0.45), lc=(0.24, 0.14),
          I=(0.02, 0.003), payload=0.2, damping=(0.3, 0.1), frictionloss=(1.0, 0.4),
          armature=(0.1, 0.03), mj_zero="hanging", swing=math.pi, hall=False, clock_ppm=30.0,
          guess=(1.2, 0.6, 0.05)),
    MjArm("hanging-hall-light", L=(0.40, 0.35), m=(0.5, 0.35), lc=(0.18, 0.20),
          I=(0.008, 0.005), payload=0.1, damping=(0.1, 0.06), frictionloss=(0.3, 0.2),
          armature=(0.03, 0.015), mj_zero="hanging", swing=math.pi / 2, hall=True,
          clock_ppm=-20.0, guess=(0.6, 0.3, 0.02)),
    MjArm("upright-geared-sticky", L=(0.32, 0.36), m=(0.9, 0.7), lc=(0.20, 0.15),
          I=(0.01, 0.008), payload=0.05, damping=(0.25, 0.2), frictionloss=(1.5, 1.0),
          armature=(0.2, 0.15), mj_zero="upright", swing=math.pi / 2, hall=True,
          clock_ppm=45.0, guess=(0.7, 0.9, 0.15)),
)
"""The MuJoCo arms: upright and hanging zeros, exact and Hall-quantised angles, light and
geared, a motor's mass at the elbow (link 1's centre of mass far out), payloads."""


def base_truth(arm: MjArm) -> dict[str, float]:
    r"""The MJCF's values as the nine base parameters (docs/identify.md), derived from the link
    values: with the payload :math:`m_p` a point at the tip and the armature :math:`a_j` on
    M's diagonal,

    :math:`Z_2 = I_2 + m_2 l_{c2}^2 + m_p L_2^2`, :math:`Z_1 = I_1 + m_1 l_{c1}^2 + (m_2 + m_p)
    L_1^2 + Z_2 + a_1`, :math:`Z_3 = Z_2 + a_2` [kg m^2]; :math:`P_1 = m_1 l_{c1} + (m_2 + m_p)
    L_1`, :math:`P_2 = m_2 l_{c2} + m_p L_2` [kg m]; viscous = ``damping`` [N m s/rad],
    Coulomb = ``frictionloss`` [N m] (the constraint's force on a sliding joint)."""
    (L1, L2), (m1, m2), (l1, l2), (i1, i2) = arm.L, arm.m, arm.lc, arm.I
    mp = arm.payload
    z2 = i2 + m2 * l2 * l2 + mp * L2 * L2
    z1 = i1 + m1 * l1 * l1 + (m2 + mp) * L1 * L1 + z2 + arm.armature[0]
    values = (z1, z2, z2 + arm.armature[1], m1 * l1 + (m2 + mp) * L1, m2 * l2 + mp * L2,
              *arm.damping, *arm.frictionloss)
    return dict(zip(INERTIAL + FRICTION, (float(v) for v in values), strict=True))


# --- the rig -------------------------------------------------------------------------------------

def update_instants(duration: float, late: int, rng: np.random.Generator) -> np.ndarray:
    """True instants [s] of the controller's updates: every :data:`PERIOD` on a timer, ``late``
    of them (away from the ends and from each other) 0.5-1.5 periods after their slot -- the
    step to them 1.5-2.5 periods -- and a slot the loop overran skipped."""
    n = int(round(duration / PERIOD))
    late_slots = set(rng.choice(np.arange(20, n - 20, 7), size=late, replace=False).tolist())
    times: list[float] = []
    for k in range(n):
        s = k * PERIOD
        if times and times[-1] >= s - 0.05 * PERIOD:
            continue
        times.append(s + (rng.uniform(0.5, 1.5) * PERIOD if k in late_slots else 0.0))
    return np.array(times)


def run_rig(arm: MjArm, traj: Trajectory, duration: float, seed: int,
            late: int = LATE) -> np.ndarray:
    """Run the MuJoCo arm under the rig's controller; the log's rows (n, 7): ``t`` (the
    controller's clock), the measured ``q1, q2`` (in the rig's zero), the commanded ``tau1,
    tau2`` and the reference ``q1_des, q2_des`` (same zero)."""
    model = arm.build()
    m, d = model.model, model.data
    rng = np.random.default_rng(seed)
    times = update_instants(duration, late, rng)
    clock = (1.0 + arm.clock_ppm * 1e-6) * times
    q_des, dq_des, _ = traj.evaluate(clock)
    guess = arm.base_scenario().arm
    model.set_state(q_des[0], dq_des[0])
    shift = np.array([math.pi, 0.0]) if arm.mj_zero == "hanging" else np.zeros(2)
    rows = np.empty((times.size, 7))
    for i, s in enumerate(times):
        read = d.qpos.copy()
        if arm.hall:
            read = HALL * np.floor(read / HALL)
        q = to_project(read, arm.mj_zero)
        tau = np.clip(KP * (q_des[i] - q) + KD * (dq_des[i] - d.qvel) + dyn.gravity(q, guess),
                      -LIMIT, LIMIT)
        d.ctrl[:] = tau  # held until the next update
        rows[i] = (T0 + clock[i], *read, *tau, *(q_des[i] - shift))
        end = times[i + 1] if i + 1 < times.size else s + PERIOD
        steps = max(1, math.ceil((end - s) / SUBSTEP - 1e-9))
        m.opt.timestep = (end - s) / steps
        mujoco.mj_step(m, d, steps)
    return rows


def write_rig_log(path: Path, rows: np.ndarray) -> Path:
    """The rows as the rig's CSV (17 significant digits)."""
    np.savetxt(path, rows, delimiter=",", header="t,q1,q2,tau1,tau2,q1_des,q2_des",
               comments="", fmt="%.17g")
    return path


def excitation(arm: MjArm, duration: float, seed: int, scale: tuple[float, float] = (1.0, 1.0)
               ) -> Trajectory:
    """The designed excitation for the user's guess, swung about ``arm.swing``, each joint's
    harmonics scaled by ``scale``."""
    traj = design_excitation(duration, scenario=arm.base_scenario(), seed=seed,
                             period=EXCITATION_PERIOD)
    return traj.replace(offset=(arm.swing, 0.0),
                        a1=tuple(scale[0] * v for v in traj.a1),
                        b1=tuple(scale[0] * v for v in traj.b1),
                        a2=tuple(scale[1] * v for v in traj.a2),
                        b2=tuple(scale[1] * v for v in traj.b2))


def relative_errors(values: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    return {n: values[n] / truth[n] - 1.0 for n in truth}


def _fmt(err: dict[str, float]) -> str:
    return ", ".join(f"{n} {100 * e:+.1f} %" for n, e in err.items())


# --- the truth is MuJoCo's -----------------------------------------------------------------------

@pytest.mark.parametrize("arm", ARMS, ids=[a.name for a in ARMS])
def test_truth_is_mujocos_model(arm):
    """The base parameters of :func:`base_truth` are the compiled MuJoCo model's: its M(q)
    (armature included) and gravity at random angles, its friction constraint's force on a
    sliding joint (-frictionloss sign(q')), its damping; and ArmParams' base parameters of the
    same links (payload folded into link 2) agree."""
    th = base_truth(arm)
    z1, z2, z3, p1, p2 = (th[n] for n in INERTIAL)
    a, g = arm.L[0] * p2, PAPER.arm.g
    model = arm.build()
    rng = np.random.default_rng(3)
    for q in rng.uniform(-math.pi, math.pi, (6, 2)):
        c2 = math.cos(q[1])
        want = np.array([[z1 + 2 * a * c2, z2 + a * c2], [z2 + a * c2, z3]])
        np.testing.assert_allclose(model.mass_matrix(q), want, rtol=1e-12, atol=1e-12)
        s1, s12 = math.sin(q[0]), math.sin(q[0] + q[1])
        np.testing.assert_allclose(model.bias(q, (0.0, 0.0)),
                                   [-g * (p1 * s1 + p2 * s12), -g * p2 * s12],
                                   rtol=1e-12, atol=1e-12)
    for dq in ((2.0, -1.5), (-0.6, 0.8)):
        model.set_state((0.4, -0.3), dq)
        np.testing.assert_allclose(model.data.qfrc_constraint,
                                   -np.array(arm.frictionloss) * np.sign(dq), rtol=1e-9)
        np.testing.assert_allclose(model.data.qfrc_passive, -np.array(arm.damping) * dq,
                                   rtol=1e-12)
    mp, (L1, L2), (m1, m2), (l1, l2), (i1, i2) = arm.payload, arm.L, arm.m, arm.lc, arm.I
    m2f = m2 + mp
    l2f = (m2 * l2 + mp * L2) / m2f
    i2f = i2 + m2 * (l2 - l2f) ** 2 + mp * (L2 - l2f) ** 2
    a1, a2, a3, b1, b2 = tg.ArmParams(L1=L1, L2=L2, m1=m1, m2=m2f, lc1=l1, lc2=l2f, I1=i1,
                                      I2=i2f).base_parameters()
    np.testing.assert_allclose([a1 + arm.armature[0], a3, a3 + arm.armature[1], b1, b2, a2],
                               [z1, z2, z3, p1, p2, a], rtol=1e-12)


# --- one log per arm ----------------------------------------------------------------------------

@dataclass
class Fitted:
    arm: MjArm
    rows: np.ndarray
    result: object
    fit_json: dict
    truth: dict[str, float]
    errors: dict[str, float]


@pytest.fixture(scope="module", params=ARMS, ids=[a.name for a in ARMS])
def fitted(request, tmp_path_factory) -> Fitted:
    arm = request.param
    folder = tmp_path_factory.mktemp(arm.name)
    rows = run_rig(arm, excitation(arm, DURATION, arm.seed), DURATION, seed=arm.seed)
    log = write_rig_log(folder / "rig.csv", rows)
    res = identify(log, folder / "fit", scenario=arm.base_scenario(), zero=arm.log_zero,
                   verdict=False, figures=False)
    truth = base_truth(arm)
    errors = relative_errors(res.parameters, truth)
    print(f"\n{arm.name}: {_fmt(errors)}; fit {res.seconds.get('fit', math.nan):.1f} s")
    return Fitted(arm, rows, res, json.loads(res.files["fit_json"].read_text()), truth, errors)


def test_the_logs_are_a_late_drifting_rig_s(fitted):
    """What the rig wrote is what this file says it writes, and what the reader saw: LATE
    steps of 1.5-2.5 periods, the clock's drift, the angles in the rig's zero."""
    f = fitted
    t = f.rows[:, 0]
    log_period = PERIOD * (1.0 + f.arm.clock_ppm * 1e-6)
    steps = np.diff(t) / log_period
    assert np.sum((steps > 1.45) & (steps < 2.55)) == LATE
    cond = f.fit_json["logs"][0]["conditioning"]
    assert len(cond["late_rows"]) == LATE and cond["resampled"] == [True]
    assert cond["zero"] == f.arm.log_zero
    assert abs(cond["drift_ppm"] - f.arm.clock_ppm) < 0.5
    if f.arm.hall:  # the angles sit on the Hall grid
        k = f.rows[:, 1:3] / HALL
        np.testing.assert_allclose(k, np.round(k), atol=1e-6)


def test_inertial_base_parameters_within_5_percent(fitted):
    bad = {n: e for n, e in fitted.errors.items() if n in INERTIAL and abs(e) > INERTIAL_TOL}
    assert not bad, f"{fitted.arm.name}: {_fmt(fitted.errors)}"


def test_friction_within_25_percent(fitted):
    bad = {n: e for n, e in fitted.errors.items() if n in FRICTION and abs(e) > FRICTION_TOL}
    assert not bad, f"{fitted.arm.name}: {_fmt(fitted.errors)}"


def test_fit_predicts_the_held_out_part_better_than_the_guess(fitted):
    res = fitted.result
    assert np.all(res.rms_fitted < 0.25 * res.rms_base), (res.rms_fitted, res.rms_base)


# --- several logs -------------------------------------------------------------------------------

SHORT = 4.0
"""Seconds of each log of the several-logs test."""
MULTI = ARMS[1]
"""The arm of the several-logs test (hanging, exact angles, drifting clock, payload)."""
STILL = 0.05
"""The harmonics' scale of the joint that barely moves in a one-joint log (0 would leave it
too slow for the fit: identify refuses a log with no usable row on a joint)."""


@pytest.fixture(scope="module")
def several(tmp_path_factory) -> dict[str, Path]:
    """Four logs of one arm: ``shoulder`` (the elbow barely moves), ``elbow`` (the shoulder
    barely moves), and two of the full excitation (other seeds) to validate on."""
    folder = tmp_path_factory.mktemp("several")
    plan = {"shoulder": (1, (1.0, STILL)), "elbow": (2, (STILL, 1.0)),
            "check-a": (3, (1.0, 1.0)), "check-b": (4, (0.8, 0.8))}
    return {name: write_rig_log(folder / f"{name}.csv",
                                run_rig(MULTI, excitation(MULTI, SHORT, seed, scale), SHORT,
                                        seed=seed, late=3))
            for name, (seed, scale) in plan.items()}


def _rms_error(values: dict[str, float]) -> float:
    err = relative_errors(values, base_truth(MULTI))
    return float(np.sqrt(np.mean(np.square(list(err.values())))))


def test_validate_several_logs_gives_each_logs_residuals_and_together_beats_alone(
        several, tmp_path):
    """``twolink identify SHOULDER ELBOW --validate A B``: fit.json has the torque and
    simulation residuals of every log (both fitted, both validated); the two logs fitted
    together give the base parameters better, and predict the validation logs better, than
    either log alone (each moves one joint: alone, the other joint's friction and the
    coupling are hardly seen)."""
    base = MULTI.base_scenario()
    base_toml = tmp_path / "base.toml"
    base.save(base_toml)
    out = tmp_path / "both"
    fit_logs = [several["shoulder"], several["elbow"]]
    held = [several["check-a"], several["check-b"]]
    rc = main(["identify", *map(str, fit_logs), "--validate", *map(str, held), "--out",
               str(out), "--scenario", str(base_toml), "--zero", MULTI.log_zero,
               "--no-figures"])
    assert rc == 0
    data = json.loads((out / "fit.json").read_text())
    per_log = {(Path(c["source"]).name, c["role"]): c for c in data["per_log"]}
    assert set(per_log) == {("shoulder.csv", "fit"), ("elbow.csv", "fit"),
                            ("check-a.csv", "validation"), ("check-b.csv", "validation")}
    for c in per_log.values():
        for key in ("torque_rms_n_m", "sim_rms_rad", "sim_rms_base_rad"):
            v = np.asarray(c[key], dtype=float)
            assert v.shape == (2,) and np.all(np.isfinite(v) & (v > 0)), (c["source"], key)
    for name in ("check-a.csv", "check-b.csv"):  # the fit predicts each held-out log
        c = per_log[(name, "validation")]
        assert np.all(np.asarray(c["sim_rms_rad"]) < np.asarray(c["sim_rms_base_rad"]))
    together = {p["name"]: p["value"] for p in data["base_parameters"]}
    together_sim = float(np.mean(data["validation"]["rms_fitted_rad"]))

    alone_err, alone_sim = [], []
    for lg in fit_logs:
        res = identify(lg, tmp_path / lg.stem, scenario=base, validate=held,
                       zero=MULTI.log_zero, verdict=False, figures=False)
        alone_err.append(_rms_error(res.parameters))
        alone_sim.append(float(np.mean(res.rms_fitted)))
    both_err = _rms_error(together)
    print(f"\nbase-parameter RMS relative error: together {100 * both_err:.1f} %, alone "
          f"{[round(100 * e, 1) for e in alone_err]} %; validation angle RMS: together "
          f"{1e3 * together_sim:.2f} mrad, alone {[round(1e3 * s, 2) for s in alone_sim]}")
    assert both_err < min(alone_err), (both_err, alone_err)
    assert together_sim < min(alone_sim), (together_sim, alone_sim)


# --- the design's default period ----------------------------------------------------------------

SLOW = 10.0
"""Seconds of a log run on the design's default excitation."""


@pytest.mark.parametrize("arm", ARMS, ids=[a.name for a in ARMS])
def test_default_design_inertial_within_5_percent(arm, tmp_path):
    """The excitation ``twolink identify --design`` writes by default (the rigid model's,
    period 5 s), 10 s on every rig: the inertial base parameters within 5 %, the friction
    within 25 %. The point-mass model's 10 s
    period missed this on the upright arms (inertia_12 +5.5 % and +18 %: too little
    acceleration to tell the inertias from gravity and friction)."""
    traj = design_excitation(SLOW, scenario=arm.base_scenario(), seed=0, model="rigid")
    assert traj.period == DEFAULT_PERIODS["rigid"]
    rows = run_rig(arm, traj.replace(offset=(arm.swing, 0.0)), SLOW, seed=0, late=10)
    res = identify(write_rig_log(tmp_path / "rig.csv", rows), tmp_path / "fit",
                   scenario=arm.base_scenario(), zero=arm.log_zero, verdict=False,
                   figures=False)
    errors = relative_errors(res.parameters, base_truth(arm))
    print(f"\n{arm.name}, default design: {_fmt(errors)}")
    assert all(abs(errors[n]) <= INERTIAL_TOL for n in INERTIAL), _fmt(errors)
    assert all(abs(errors[n]) <= FRICTION_TOL for n in FRICTION), _fmt(errors)
