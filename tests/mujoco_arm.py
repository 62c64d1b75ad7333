"""A MuJoCo model of the planar two-link arm, built from ArmParams-like values (a test helper).

MuJoCo is an independent rigid-body engine: its joint-space inertia (``mj_fullM``), bias forces
(``qfrc_bias`` = Coriolis/centrifugal + gravity) and integrators share no code with
:mod:`twolink_gym.dynamics`, so they check it; and a MuJoCo run with dry friction
(``frictionloss``, a constraint, not the smooth Coulomb term of the simulator), damping and
armature makes logs of a "real" arm for calibration tests.

The arm moves in MuJoCo's x-z plane (gravity along -z), both hinges about +y, each link along
its body's z axis:

- ``zero="upright"`` (the project's convention, docs/design.md §1): at ``qpos = 0`` the arm
  points straight up, and ``qpos`` *is* the project's ``q``: a positive angle moves the tip
  towards +x, ``x = L1 sin q1 + L2 sin(q1+q2)``, ``z = L1 cos q1 + L2 cos(q1+q2)``;
- ``zero="hanging"`` (how many rigs log): at ``qpos = 0`` the arm hangs straight down; the
  project's angles are ``q1 = qpos1 + pi``, ``q2 = qpos2`` (:func:`to_project`), the torques
  the same.

Each link's mass sits at its centre of mass ``lc`` [m] along the link from its joint, with the
inertia ``I`` [kg m^2] about that centre (MuJoCo's ``<inertial pos diaginertia>``; the axes
other than y play no part in planar motion). MuJoCo takes no zero inertia: ``I = 0`` (a point
mass) becomes 1e-14 kg m^2, 1e-13 of the paper arm's smallest inertia entry. A ``payload``
[kg] is a point mass at the tip. Only the inertials count (``inertiafromgeom="false"``); the
capsules are massless pictures and take part in no contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

__all__ = ["ArmModel", "arm_xml", "build_arm", "to_project", "from_project"]

_TINY = 1e-14  # [kg m^2] the inertia a point mass gets (MuJoCo wants every inertia > 1e-15)


def _pair(v: Any) -> tuple[float, float]:
    a = np.broadcast_to(np.asarray(v, dtype=np.float64), (2,))
    return float(a[0]), float(a[1])


def _get(arm: Any, name: str, default: float | None = None) -> float | None:
    v = arm.get(name, default) if isinstance(arm, dict) else getattr(arm, name, default)
    return None if v is None else float(v)


def arm_xml(arm: Any, *, payload: float = 0.0, damping: Any = 0.0, frictionloss: Any = 0.0,
            armature: Any = 0.0, zero: str = "upright", timestep: float = 2.5e-4,
            integrator: str = "RK4") -> str:
    """The MJCF text of the arm.

    ``arm``: an object or dict with ``L1``, ``L2``, ``m1``, ``m2`` [m, kg], optionally ``lc1``,
    ``lc2`` [m] (centre of mass along the link; None or absent: at the link's end) and ``I1``,
    ``I2`` [kg m^2] (inertia about the centre of mass; absent: 0), and ``g`` [m/s^2] (absent:
    9.81) -- a :class:`twolink_gym.ArmParams` works. Per joint (a number or a pair):
    ``damping`` [N m s/rad] (viscous), ``frictionloss`` [N m] (dry friction, MuJoCo's
    constraint), ``armature`` [kg m^2] (rotor inertia on the joint's diagonal). ``zero``:
    ``"upright"`` or ``"hanging"`` (see the module doc). ``timestep`` [s], ``integrator``: one
    of MuJoCo's (``"RK4"``, ``"Euler"``, ``"implicit"``, ``"implicitfast"``).
    """
    if zero not in ("upright", "hanging"):
        raise ValueError(f"zero must be 'upright' or 'hanging', got {zero!r}")
    s = 1.0 if zero == "upright" else -1.0
    L1, L2 = _get(arm, "L1"), _get(arm, "L2")
    m1, m2 = _get(arm, "m1"), _get(arm, "m2")
    assert L1 is not None and L2 is not None and m1 is not None and m2 is not None
    lc1 = _get(arm, "lc1") if _get(arm, "lc1") is not None else L1
    lc2 = _get(arm, "lc2") if _get(arm, "lc2") is not None else L2
    I1, I2 = _get(arm, "I1", 0.0) or 0.0, _get(arm, "I2", 0.0) or 0.0
    g = _get(arm, "g", 9.81)
    damp, fric, arma = _pair(damping), _pair(frictionloss), _pair(armature)

    def joint(name: str, j: int) -> str:
        return (f'<joint name="{name}" type="hinge" axis="0 1 0" damping="{damp[j]!r}" '
                f'frictionloss="{fric[j]!r}" armature="{arma[j]!r}"/>')

    def inertial(lc: float, m: float, inertia: float) -> str:
        i = max(inertia, _TINY)
        return (f'<inertial pos="0 0 {s * lc!r}" mass="{m!r}" '
                f'diaginertia="{i!r} {i!r} {i!r}"/>')

    def geom(length: float) -> str:
        return (f'<geom type="capsule" fromto="0 0 0 0 0 {s * length!r}" size="0.01" '
                f'contype="0" conaffinity="0" mass="0"/>')

    tip = ""
    if payload > 0:
        tip = (f'<body name="payload" pos="0 0 {s * L2!r}"><inertial pos="0 0 0" '
               f'mass="{float(payload)!r}" diaginertia="{_TINY!r} {_TINY!r} {_TINY!r}"/></body>')
    return f"""\
<mujoco model="twolink">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{float(timestep)!r}" gravity="0 0 {-g!r}" integrator="{integrator}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="link1" pos="0 0 0">
      {joint("shoulder", 0)}
      {inertial(lc1, m1, I1)}
      {geom(L1)}
      <body name="link2" pos="0 0 {s * L1!r}">
        {joint("elbow", 1)}
        {inertial(lc2, m2, I2)}
        {geom(L2)}
        <site name="tip" pos="0 0 {s * L2!r}"/>
        {tip}
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" gear="1"/>
    <motor name="elbow" joint="elbow" gear="1"/>
  </actuator>
</mujoco>
"""


def to_project(qpos: Any, zero: str = "upright") -> np.ndarray:
    """MuJoCo's joint angles (..., 2) as the project's (from the upward vertical) [rad]."""
    q = np.array(qpos, dtype=np.float64)
    if zero == "hanging":
        q[..., 0] = q[..., 0] + math.pi
    return q


def from_project(q: Any, zero: str = "upright") -> np.ndarray:
    """The project's joint angles (..., 2) as MuJoCo's ``qpos`` for ``zero`` [rad]."""
    qpos = np.array(q, dtype=np.float64)
    if zero == "hanging":
        qpos[..., 0] = qpos[..., 0] - math.pi
    return qpos


@dataclass
class ArmModel:
    """A compiled arm: ``model``, ``data`` and the angle convention ``zero``.

    The methods take and give the project's angles (from the upward vertical) and torques.
    """

    model: Any
    data: Any
    zero: str

    def set_state(self, q: Any, dq: Any) -> None:
        """Put the arm at angles ``q`` [rad] and velocities ``dq`` [rad/s] (project's)."""
        self.data.qpos[:] = from_project(q, self.zero)
        self.data.qvel[:] = _pair(dq)
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def mass_matrix(self, q: Any) -> np.ndarray:
        """MuJoCo's joint-space inertia (2, 2) at ``q`` [kg m^2] (armature included)."""
        self.set_state(q, (0.0, 0.0))
        M = np.zeros((2, 2))
        if hasattr(self.data, "qM"):  # MuJoCo 3: the sparse inertia is d.qM
            mujoco.mj_fullM(self.model, M, self.data.qM)
        else:  # MuJoCo 4 takes the data
            mujoco.mj_fullM(self.model, self.data, M)
        return M

    def bias(self, q: Any, dq: Any) -> np.ndarray:
        """``qfrc_bias`` = c(q, dq) + G(q) (2,) [N m]: Coriolis/centrifugal plus gravity."""
        self.set_state(q, dq)
        return self.data.qfrc_bias.copy()

    def rollout(self, q0: Any, dq0: Any, n: int, tau: Any = (0.0, 0.0)) -> np.ndarray:
        """``n`` steps from (q0, dq0) under the constant torque ``tau`` [N m]; returns the
        states (n + 1, 4): q1, q2 [rad] (project's), dq1, dq2 [rad/s]."""
        self.set_state(q0, dq0)
        self.data.ctrl[:] = _pair(tau)
        out = np.empty((n + 1, 4))
        for k in range(n + 1):
            if k:
                mujoco.mj_step(self.model, self.data)
            out[k, :2] = to_project(self.data.qpos, self.zero)
            out[k, 2:] = self.data.qvel
        return out


def build_arm(arm: Any, **options: Any) -> ArmModel:
    """:func:`arm_xml` compiled: an :class:`ArmModel` (options as :func:`arm_xml`'s)."""
    model = mujoco.MjModel.from_xml_string(arm_xml(arm, **options))
    return ArmModel(model, mujoco.MjData(model), options.get("zero", "upright"))
