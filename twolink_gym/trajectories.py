r"""Desired joint trajectories with analytic :math:`q_d`, :math:`\dot q_d`, :math:`\ddot q_d`.

The paper does not give the trajectory of its experiments (docs/design.md §4), so the project
provides five smooth-enough references, all in joint space, in rad, rad/s and rad/s^2:

- :class:`Sinusoid` -- an independent sine per joint (the default reference);
- :class:`CartesianCircle` -- the end point runs round a circle, mapped to joint space by
  analytic inverse kinematics ("Cartesian trajectory tracking", paper section 5.3);
- :class:`MinimumJerk` -- a point-to-point move with the quintic minimum-jerk profile;
- :class:`Step` -- a jump between two postures (:math:`\dot q_d = \ddot q_d = 0`);
- :class:`FourierSeries` -- a periodic sum of three harmonics per joint, the excitation
  ``twolink_gym.identify.design`` designs for identifying a rig (it also reads back the
  ``.csv`` tables written there: :func:`load_fourier_table`).

Conventions (docs/design.md §1, :func:`twolink_gym.dynamics.forward_kinematics`): angles are
measured from the **upward** vertical, and the end point of the arm is
:math:`x = L_1\sin q_1 + L_2\sin(q_1+q_2)`, :math:`y = L_1\cos q_1 + L_2\cos(q_1+q_2)` [m]
(y up, origin at the shoulder). Per-joint values have shape (2,).

One copy of the math
--------------------
:func:`traj_terms` holds every formula exactly once. It is plain scalar Python that numba
compiles in nopython mode: the rollout kernel calls its compiled form (:data:`traj_terms_jit`)
per step, and the public numpy API (:meth:`Trajectory.evaluate`) runs the same compiled
function through :func:`_eval_many`. A trajectory enters the kernel as an integer
``kind`` (``KIND_*``) and a float64 vector of :data:`N_TRAJ_PARAMS` packed parameters
(:meth:`Trajectory.params`); unused slots are zero:

==============  ===========================================================================
kind            ``p[0:16]``
==============  ===========================================================================
``SINUSOID``    offset1, offset2, amplitude1, amplitude2, frequency1, frequency2 [Hz],
                phase1, phase2
``CIRCLE``      center_x, center_y, radius, omega = 2*pi/period [rad/s], phase, elbow (+-1),
                L1, L2
``MIN_JERK``    q_start1, q_start2, q_end1, q_end2, t_start, duration
``STEP``        q_start1, q_start2, q_end1, q_end2, t_step
``FOURIER``     omega = 2*pi/period [rad/s], then per joint j = 1, 2 (slots 1-7 and 8-14):
                offset c_j, a_j1, b_j1, a_j2, b_j2, a_j3, b_j3 [rad]
==============  ===========================================================================
"""

from __future__ import annotations

import abc
import dataclasses
import io
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .errors import InputError
from .files import input_file
from .jit import njit
from .params import ArmParams, PerJoint
from .trig import sincos
from .validation import check_choice, check_finite_array, check_per_joint, check_real

__all__ = [
    "KIND_SINUSOID",
    "KIND_CIRCLE",
    "KIND_MIN_JERK",
    "KIND_STEP",
    "KIND_FOURIER",
    "N_TRAJ_PARAMS",
    "N_HARMONICS",
    "MIN_SIN_Q2",
    "traj_terms",
    "traj_terms_jit",
    "Trajectory",
    "Sinusoid",
    "CartesianCircle",
    "MinimumJerk",
    "Step",
    "FourierSeries",
    "FOURIER_TABLE_TAG",
    "FOURIER_TABLE_COLUMNS",
    "FOURIER_TABLE_TOLERANCE",
    "load_fourier_table",
    "TRAJECTORIES",
    "make_trajectory",
    "trajectory_from_dict",
]

KIND_SINUSOID = 0
KIND_CIRCLE = 1
KIND_MIN_JERK = 2
KIND_STEP = 3
KIND_FOURIER = 4
N_TRAJ_PARAMS = 16
"""Length of the packed parameter vector passed to :func:`traj_terms`."""
N_HARMONICS = 3
"""Harmonics per joint of a :class:`FourierSeries` (k = 1, 2, 3)."""

MIN_SIN_Q2 = 0.05
"""A circle must keep ``|sin q2|`` above this everywhere (``det J = -L1 L2 sin q2``)."""

_TWO_PI = 2.0 * math.pi


# --- one copy of the math (scalar; compiled by numba) ----------------------------------------


def traj_terms(
    kind: int, p: np.ndarray, t: float
) -> tuple[float, float, float, float, float, float]:
    """Desired ``(qd1, qd2, dqd1, dqd2, ddqd1, ddqd2)`` at time ``t`` [s] (rad, rad/s, rad/s^2).

    ``kind`` is one of the ``KIND_*`` constants and ``p`` the float64 vector of
    :data:`N_TRAJ_PARAMS` parameters packed as in the module docstring. Scalar code only, so
    numba compiles it in nopython mode; it never raises -- an unknown ``kind`` returns NaNs.
    """
    if kind == KIND_SINUSOID:
        # q = o + A sin(w t + phi),  dq = A w cos(.),  ddq = -A w^2 sin(.),  w = 2 pi f
        w1 = _TWO_PI * p[4]
        w2 = _TWO_PI * p[5]
        s1, c1 = sincos(w1 * t + p[6])
        s2, c2 = sincos(w2 * t + p[7])
        return (
            p[0] + p[2] * s1,
            p[1] + p[3] * s2,
            p[2] * w1 * c1,
            p[3] * w2 * c2,
            -p[2] * w1 * w1 * s1,
            -p[3] * w2 * w2 * s2,
        )
    elif kind == KIND_CIRCLE:
        cx = p[0]
        cy = p[1]
        rad = p[2]
        om = p[3]
        ph = p[4]
        elbow = p[5]
        l1 = p[6]
        l2 = p[7]
        # end point p(t) = c + R (cos th, sin th) and its derivatives, th = om t + phase
        th = om * t + ph
        ct = math.cos(th)
        st = math.sin(th)
        x = cx + rad * ct
        y = cy + rad * st
        vx = -rad * om * st
        vy = rad * om * ct
        ax = -rad * om * om * ct
        ay = -rad * om * om * st
        # inverse kinematics: |p|^2 = L1^2 + L2^2 + 2 L1 L2 cos q2, sign(q2) = elbow
        cq2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        cq2 = min(1.0, max(-1.0, cq2))
        sq2 = elbow * math.sqrt(1.0 - cq2 * cq2)
        q2 = math.atan2(sq2, cq2)
        # y + i x = exp(i q1) (L1 + L2 exp(i q2)), so q1 = arg(y + i x) - arg(L1 + L2 exp(i q2)).
        # arg(y + i x) is taken on a continuous branch: relative to the centre's direction when
        # the circle leaves the shoulder outside, else unwrapped (it then turns once per period).
        if cx * cx + cy * cy > rad * rad:
            alpha = math.atan2(cx, cy) + math.atan2(x * cy - y * cx, x * cx + y * cy)
        else:
            ph_w = math.atan2(math.sin(ph), math.cos(ph))
            alpha = (math.atan2(cy * st + cx * ct + rad, cy * ct - cx * st)
                     - ph_w - om * t)
        q1 = alpha - math.atan2(l2 * sq2, l1 + l2 * cq2)
        # Jacobian J = d(x, y)/dq;  det J = -L1 L2 sin q2
        s1 = math.sin(q1)
        c1 = math.cos(q1)
        s12 = math.sin(q1 + q2)
        c12 = math.cos(q1 + q2)
        ja = l1 * c1 + l2 * c12
        jb = l2 * c12
        jc = -l1 * s1 - l2 * s12
        jd = -l2 * s12
        inv_det = 1.0 / (ja * jd - jb * jc)
        # dq = J^-1 dp
        dq1 = (jd * vx - jb * vy) * inv_det
        dq2 = (ja * vy - jc * vx) * inv_det
        # ddq = J^-1 (ddp - dJ dq), dJ dq = -(L1 s1 w1^2 + L2 s12 w12^2, L1 c1 w1^2 + L2 c12 w12^2)
        w1s = dq1 * dq1
        w12s = (dq1 + dq2) * (dq1 + dq2)
        rx = ax + l1 * s1 * w1s + l2 * s12 * w12s
        ry = ay + l1 * c1 * w1s + l2 * c12 * w12s
        ddq1 = (jd * rx - jb * ry) * inv_det
        ddq2 = (ja * ry - jc * rx) * inv_det
        return q1, q2, dq1, dq2, ddq1, ddq2
    elif kind == KIND_MIN_JERK:
        # s = clip((t - t0)/D, 0, 1), sigma = 10 s^3 - 15 s^4 + 6 s^5; the polynomial's first and
        # second derivatives vanish at s = 0 and s = 1, so clipping gives the rest phases exactly.
        dur = p[5]
        s = min(1.0, max(0.0, (t - p[4]) / dur))
        u = 1.0 - s
        sig = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        dsig = 30.0 * s * s * u * u / dur
        ddsig = 60.0 * s * u * (1.0 - 2.0 * s) / (dur * dur)
        d1 = p[2] - p[0]
        d2 = p[3] - p[1]
        return (
            p[0] * (1.0 - sig) + p[2] * sig,
            p[1] * (1.0 - sig) + p[3] * sig,
            d1 * dsig,
            d2 * dsig,
            d1 * ddsig,
            d2 * ddsig,
        )
    elif kind == KIND_STEP:
        if t < p[4]:
            return p[0], p[1], 0.0, 0.0, 0.0, 0.0
        return p[2], p[3], 0.0, 0.0, 0.0, 0.0
    elif kind == KIND_FOURIER:
        # q_j = c_j + sum_k a_jk sin(k w t) + b_jk cos(k w t), k = 1..3; w = p[0]
        w = p[0]
        q1 = p[1]
        q2 = p[8]
        dq1 = 0.0
        dq2 = 0.0
        ddq1 = 0.0
        ddq2 = 0.0
        for k in range(1, 4):
            wk = k * w
            sk, ck = sincos(wk * t)
            a1 = p[2 * k]
            b1 = p[2 * k + 1]
            a2 = p[2 * k + 7]
            b2 = p[2 * k + 8]
            q1 += a1 * sk + b1 * ck
            q2 += a2 * sk + b2 * ck
            dq1 += wk * (a1 * ck - b1 * sk)
            dq2 += wk * (a2 * ck - b2 * sk)
            ddq1 -= wk * wk * (a1 * sk + b1 * ck)
            ddq2 -= wk * wk * (a2 * sk + b2 * ck)
        return q1, q2, dq1, dq2, ddq1, ddq2
    nan = math.nan
    return nan, nan, nan, nan, nan, nan


traj_terms_jit = njit(traj_terms)
""":func:`traj_terms` compiled by numba, for compiled callers (the rollout kernel, the envs'
observation builder): the same ``(qd1, qd2, dqd1, dqd2, ddqd1, ddqd2)`` [rad, rad/s,
rad/s^2] at ``t`` [s] for ``kind`` and packed parameters ``p``, bit for bit."""


@njit
def _eval_many(kind, p, t_flat):
    """:func:`traj_terms` at every time of the 1-D ``t_flat``: array of shape (n, 6)."""
    n = t_flat.shape[0]
    out = np.empty((n, 6))
    for i in range(n):
        r = traj_terms_jit(kind, p, t_flat[i])
        out[i, 0] = r[0]
        out[i, 1] = r[1]
        out[i, 2] = r[2]
        out[i, 3] = r[3]
        out[i, 4] = r[4]
        out[i, 5] = r[5]
    return out


# --- public classes --------------------------------------------------------------------------


def _pair(v: PerJoint) -> tuple[float, float]:
    return (v, v) if np.ndim(v) == 0 else (v[0], v[1])  # type: ignore[index,return-value]  # float or pair


def _set_per_joint(obj: Any, name: str, **bounds: Any) -> None:
    """Validate per-joint field ``name``; a scalar stays a scalar, a pair becomes a tuple."""
    v = getattr(obj, name)
    pair = check_per_joint(name, v, **bounds)
    object.__setattr__(obj, name, pair if np.ndim(v) else pair[0])


def _set_real(obj: Any, name: str, **bounds: Any) -> None:
    object.__setattr__(obj, name, check_real(name, getattr(obj, name), **bounds))


@dataclass(frozen=True)
class Trajectory(abc.ABC):
    """Base class: a desired joint trajectory evaluated by the shared kernel :func:`traj_terms`.

    Subclasses set the class attributes ``kind`` (a ``KIND_*`` constant) and ``name`` (their key
    in :data:`TRAJECTORIES`) and implement :meth:`params`.
    """

    kind: ClassVar[int] = -1
    name: ClassVar[str] = ""

    @abc.abstractmethod
    def params(self) -> np.ndarray:
        """The packed parameters for :func:`traj_terms`, shape (16,), float64."""

    def evaluate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, dq_d, ddq_d)`` at times ``t`` [s], each of shape ``np.shape(t) + (2,)``.

        Units rad, rad/s, rad/s^2; ``t`` may be a scalar or any array of finite times.
        """
        tt = check_finite_array("t", t)
        flat = np.ascontiguousarray(tt.reshape(-1))
        out = _eval_many(int(self.kind), self.params(), flat).reshape(tt.shape + (6,))
        return out[..., 0:2].copy(), out[..., 2:4].copy(), out[..., 4:6].copy()

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON/TOML: ``{"kind": name, field: value, ...}``; pairs become lists."""
        out: dict[str, Any] = {"kind": self.name}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes: Any) -> Trajectory:
        """A copy with some fields changed (validated again)."""
        return _build(type(self), {**{f.name: getattr(self, f.name)
                                      for f in dataclasses.fields(self)}, **changes})


@dataclass(frozen=True)
class Sinusoid(Trajectory):
    r"""Independent sines: :math:`q_{d,j}(t) = o_j + A_j\sin(2\pi f_j t + \varphi_j)`.

    Hence :math:`\dot q_{d,j} = A_j\omega_j\cos(\omega_j t + \varphi_j)` and
    :math:`\ddot q_{d,j} = -A_j\omega_j^2\sin(\omega_j t + \varphi_j)`, :math:`\omega_j = 2\pi
    f_j`. Fields (each a scalar for both joints or a per-joint pair): ``offset`` [rad],
    ``amplitude`` [rad] >= 0, ``frequency`` [Hz] > 0, ``phase`` [rad].

    The defaults are the project's choice, since the paper gives no trajectory: joint 1 swings
    +-0.5 rad about the horizontal (``q1 = pi/2`` from the upward vertical, so gravity loads the
    shoulder most) and the elbow +-0.5 rad about straight, both at 0.25 Hz.
    """

    kind: ClassVar[int] = KIND_SINUSOID
    name: ClassVar[str] = "sinusoid"

    offset: PerJoint = (math.pi / 2, 0.0)
    amplitude: PerJoint = (0.5, 0.5)
    frequency: PerJoint = 0.25
    phase: PerJoint = 0.0

    def __post_init__(self) -> None:
        _set_per_joint(self, "offset")
        _set_per_joint(self, "amplitude", low=0.0)
        _set_per_joint(self, "frequency", low=0.0, low_open=True)
        _set_per_joint(self, "phase")

    def params(self) -> np.ndarray:
        p = np.zeros(N_TRAJ_PARAMS)
        p[0:2] = _pair(self.offset)
        p[2:4] = _pair(self.amplitude)
        p[4:6] = _pair(self.frequency)
        p[6:8] = _pair(self.phase)
        return p


@dataclass(frozen=True)
class CartesianCircle(Trajectory):
    r"""End point on a circle, mapped to the joints by analytic inverse kinematics.

    :math:`p(t) = c + R(\cos\theta, \sin\theta)`, :math:`\theta = \omega t + \varphi`,
    :math:`\omega = 2\pi/T` [m, rad/s]. With the project's convention
    (:func:`~twolink_gym.dynamics.forward_kinematics`),

    - :math:`\cos q_2 = (|p|^2 - L_1^2 - L_2^2)/(2L_1L_2)`, :math:`\sin q_2 = e\sqrt{1 -
      \cos^2 q_2}` with ``elbow`` :math:`e = \pm 1` the sign of :math:`q_2`;
    - :math:`q_1 = \operatorname{atan2}(x, y) - \operatorname{atan2}(L_2\sin q_2, L_1 + L_2\cos
      q_2)`, on a continuous branch (if the circle goes round the shoulder, :math:`q_1` keeps
      decreasing by :math:`2\pi` per period instead of wrapping);
    - :math:`\dot q_d = J^{-1}\dot p`, :math:`\ddot q_d = J^{-1}(\ddot p - \dot J\dot q_d)`,
      :math:`J = \partial(x, y)/\partial q`, :math:`\det J = -L_1L_2\sin q_2`.

    Fields: ``center`` (x, y) [m], ``radius`` [m] > 0, ``period`` [s] > 0, ``phase`` [rad],
    ``elbow`` (+1 or -1), link lengths ``L1``, ``L2`` [m] > 0 (defaults: :class:`ArmParams`'
    defaults; use :meth:`for_arm` to take them from an arm). The whole circle must be reachable
    with margin: its distances from the shoulder, ``[| |c| - R |, |c| + R]``, must lie strictly
    inside the annulus :math:`|L_1 - L_2| < r < L_1 + L_2` and keep :math:`|\sin q_2| >`
    :data:`MIN_SIN_Q2`, otherwise ``ValueError``.

    Default: a 10 cm circle, once every 4 s, centred 0.40 m in front of and 0.20 m above the
    shoulder -- the arm points forward, a little above horizontal, and :math:`|\sin q_2|` stays
    above 0.87 for the default arm (distances 0.35 m to 0.55 m from the shoulder, against the
    allowed (0.04, 0.68) m). With ``elbow=+1`` the upper arm is near upright (:math:`q_1` in
    about [-0.13, 0.49] rad) and the forearm reaches forward (:math:`q_2` in about [1.3, 2.0]);
    ``elbow=-1`` gives the mirrored posture through the same end points.
    """

    kind: ClassVar[int] = KIND_CIRCLE
    name: ClassVar[str] = "circle"

    center: tuple[float, float] = (0.40, 0.20)
    radius: float = 0.10
    period: float = 4.0
    phase: float = 0.0
    elbow: int = 1
    L1: float = 0.320
    L2: float = 0.360

    def __post_init__(self) -> None:
        c = self.center
        if isinstance(c, str) or np.ndim(c) != 1 or np.size(c) != 2:
            raise InputError(f"center must be a point (x, y) in metres, got {c!r}")
        object.__setattr__(self, "center", check_per_joint("center", c))
        _set_real(self, "radius", low=0.0, low_open=True)
        _set_real(self, "period", low=0.0, low_open=True)
        _set_real(self, "phase")
        e = self.elbow
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or e not in (1, -1):
            raise InputError(f"elbow must be +1 or -1 (the sign of q2), got {e!r}")
        object.__setattr__(self, "elbow", int(e))
        _set_real(self, "L1", low=0.0, low_open=True)
        _set_real(self, "L2", low=0.0, low_open=True)
        lo, hi = self.reachable_distances()
        d_c = math.hypot(*self.center)
        d_min, d_max = abs(d_c - self.radius), d_c + self.radius
        if not (lo < d_min and d_max < hi):
            raise InputError(
                f"center/radius: the circle (center={self.center} m, radius={self.radius:g} m) "
                f"spans distances [{d_min:.4g}, {d_max:.4g}] m from the shoulder; for "
                f"L1={self.L1:g} m, L2={self.L2:g} m they must lie in ({lo:.4g}, {hi:.4g}) m "
                f"(inside the annulus |L1-L2| < r < L1+L2 with |sin q2| > {MIN_SIN_Q2:g})"
            )

    def reachable_distances(self) -> tuple[float, float]:
        """Open interval of shoulder-to-end-point distances [m] with ``|sin q2| > MIN_SIN_Q2``."""
        cmax = math.sqrt(1.0 - MIN_SIN_Q2 * MIN_SIN_Q2)
        s = self.L1 * self.L1 + self.L2 * self.L2
        h = 2.0 * self.L1 * self.L2 * cmax
        return math.sqrt(max(s - h, 0.0)), math.sqrt(s + h)

    @classmethod
    def for_arm(cls, arm: ArmParams, **kwargs: Any) -> CartesianCircle:
        """A circle for ``arm``'s link lengths; ``kwargs`` set the other fields."""
        if not isinstance(arm, ArmParams):
            raise InputError(f"arm must be an ArmParams, got {type(arm).__name__}")
        if "L1" in kwargs or "L2" in kwargs:
            raise InputError("L1/L2 are taken from arm; do not pass them to for_arm")
        return _build(cls, {**kwargs, "L1": arm.L1, "L2": arm.L2})  # type: ignore[return-value]  # a cls

    @property
    def omega(self) -> float:
        """Angular rate 2 pi / period [rad/s]."""
        return _TWO_PI / self.period

    def cartesian(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """End point ``(p, dp, ddp)`` at times ``t`` [m, m/s, m/s^2], shapes ``shape(t) + (2,)``."""
        tt = check_finite_array("t", t)
        w = self.omega
        th = w * tt + self.phase
        u = np.stack([np.cos(th), np.sin(th)], -1)
        du = np.stack([-np.sin(th), np.cos(th)], -1)
        p = np.asarray(self.center) + self.radius * u
        return p, self.radius * w * du, -self.radius * w * w * u

    def params(self) -> np.ndarray:
        p = np.zeros(N_TRAJ_PARAMS)
        p[0:2] = self.center
        p[2] = self.radius
        p[3] = self.omega
        p[4] = self.phase
        p[5] = self.elbow
        p[6] = self.L1
        p[7] = self.L2
        return p


@dataclass(frozen=True)
class MinimumJerk(Trajectory):
    r"""Minimum-jerk move from ``q_start`` to ``q_end`` [rad] over ``duration`` [s].

    With :math:`s = \operatorname{clip}((t - t_0)/D, 0, 1)` and :math:`\Delta = q_{end} -
    q_{start}`: :math:`q_d = q_{start} + \Delta(10s^3 - 15s^4 + 6s^5)`,
    :math:`\dot q_d = 30\Delta s^2(1-s)^2/D`, :math:`\ddot q_d = 60\Delta s(1-s)(1-2s)/D^2`;
    at rest (zero velocity and acceleration) before ``t_start`` and after ``t_start +
    duration``. Fields: ``q_start``, ``q_end`` (scalar or per-joint pair), ``t_start`` [s] >= 0,
    ``duration`` [s] > 0. Default: from the horizontal posture, +0.5 rad on both joints.
    """

    kind: ClassVar[int] = KIND_MIN_JERK
    name: ClassVar[str] = "min_jerk"

    q_start: PerJoint = (math.pi / 2, 0.0)
    q_end: PerJoint = (math.pi / 2 + 0.5, 0.5)
    t_start: float = 0.5
    duration: float = 2.0

    def __post_init__(self) -> None:
        _set_per_joint(self, "q_start")
        _set_per_joint(self, "q_end")
        _set_real(self, "t_start", low=0.0)
        _set_real(self, "duration", low=0.0, low_open=True)

    def params(self) -> np.ndarray:
        p = np.zeros(N_TRAJ_PARAMS)
        p[0:2] = _pair(self.q_start)
        p[2:4] = _pair(self.q_end)
        p[4] = self.t_start
        p[5] = self.duration
        return p


@dataclass(frozen=True)
class Step(Trajectory):
    r"""A posture step: :math:`q_d = q_{start}` for :math:`t < t_{step}`, :math:`q_{end}` after.

    :math:`\dot q_d = \ddot q_d = 0` everywhere (the jump itself is not differentiated).
    Fields: ``q_start``, ``q_end`` [rad] (scalar or per-joint pair), ``t_step`` [s] >= 0.
    Default: from the horizontal posture, +0.2 rad on both joints at 0.5 s.
    """

    kind: ClassVar[int] = KIND_STEP
    name: ClassVar[str] = "step"

    q_start: PerJoint = (math.pi / 2, 0.0)
    q_end: PerJoint = (math.pi / 2 + 0.2, 0.2)
    t_step: float = 0.5

    def __post_init__(self) -> None:
        _set_per_joint(self, "q_start")
        _set_per_joint(self, "q_end")
        _set_real(self, "t_step", low=0.0)

    def params(self) -> np.ndarray:
        p = np.zeros(N_TRAJ_PARAMS)
        p[0:2] = _pair(self.q_start)
        p[2:4] = _pair(self.q_end)
        p[4] = self.t_step
        return p


def _set_harmonics(obj: Any, name: str) -> None:
    """Validate field ``name``: :data:`N_HARMONICS` finite reals, stored as a tuple."""
    v = getattr(obj, name)
    if isinstance(v, (str, bytes)) or np.ndim(v) != 1 or np.size(v) != N_HARMONICS:
        raise InputError(f"{name} must be a list of {N_HARMONICS} numbers (harmonics k = 1..."
                         f"{N_HARMONICS}) [rad], got {v!r}")
    object.__setattr__(obj, name, tuple(check_real(f"{name}[{k}]", x)
                                        for k, x in enumerate(np.asarray(v, dtype=object))))


@dataclass(frozen=True)
class FourierSeries(Trajectory):
    r"""A periodic excitation: three harmonics per joint (docs/design.md §4).

    :math:`q_{d,j}(t) = c_j + \sum_{k=1}^{3} a_{jk}\sin(k\omega t) + b_{jk}\cos(k\omega t)`,
    :math:`\omega = 2\pi/T`, hence :math:`\dot q_{d,j} = \sum_k k\omega(a_{jk}\cos(k\omega t) -
    b_{jk}\sin(k\omega t))` and :math:`\ddot q_{d,j} = -\sum_k (k\omega)^2(a_{jk}\sin(k\omega t)
    + b_{jk}\cos(k\omega t))`. The mean of :math:`q_{d,j}` over a period is :math:`c_j`.

    Fields: ``period`` T [s] > 0; ``offset`` :math:`c_j` [rad] (scalar or per-joint pair);
    ``a1``, ``b1`` -- joint 1's sine and cosine coefficients :math:`(a_{11}, a_{12}, a_{13})`,
    :math:`(b_{11}, b_{12}, b_{13})` [rad]; ``a2``, ``b2`` the same for joint 2. Each is a list
    of three numbers, for k = 1, 2, 3.

    ``twolink_gym.identify.design.design_excitation`` chooses the coefficients for identifying
    a rig and writes them as a table that :func:`load_fourier_table` (and so
    :func:`make_trajectory` with a ``.csv`` path) reads back. The default is a gentle example
    about the default reference's posture (q1 = pi/2 from the upward vertical, the elbow
    straight), period 10 s, excursions below 0.6 rad and speeds below 0.5 rad/s.
    """

    kind: ClassVar[int] = KIND_FOURIER
    name: ClassVar[str] = "fourier"

    period: float = 10.0
    offset: PerJoint = (math.pi / 2, 0.0)
    a1: tuple[float, float, float] = (0.4, 0.1, 0.0)
    b1: tuple[float, float, float] = (0.0, 0.0, 0.05)
    a2: tuple[float, float, float] = (0.3, 0.0, 0.1)
    b2: tuple[float, float, float] = (0.0, 0.15, 0.0)

    def __post_init__(self) -> None:
        _set_real(self, "period", low=0.0, low_open=True)
        _set_per_joint(self, "offset")
        for nm in ("a1", "b1", "a2", "b2"):
            _set_harmonics(self, nm)

    @property
    def omega(self) -> float:
        """Base angular frequency 2 pi / period [rad/s]."""
        return _TWO_PI / self.period

    def params(self) -> np.ndarray:
        p = np.zeros(N_TRAJ_PARAMS)
        p[0] = self.omega
        c1, c2 = _pair(self.offset)
        p[1] = c1
        p[2:8:2] = self.a1
        p[3:8:2] = self.b1
        p[8] = c2
        p[9:15:2] = self.a2
        p[10:15:2] = self.b2
        return p


TRAJECTORIES: dict[str, type[Trajectory]] = {
    "sinusoid": Sinusoid,
    "circle": CartesianCircle,
    "min_jerk": MinimumJerk,
    "step": Step,
    "fourier": FourierSeries,
}
"""Trajectory classes by name (the ``"kind"`` key of :meth:`Trajectory.to_dict`)."""


def _build(cls: type[Trajectory], kwargs: Mapping[str, Any]) -> Trajectory:
    """``cls(**kwargs)`` with unknown names reported as ``ValueError``; lists become tuples."""
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise InputError(f"unknown argument(s) {unknown} for {cls.__name__}; allowed: {allowed}")
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in kwargs.items()})


def make_trajectory(spec: str | os.PathLike[str] | Trajectory | None = None,
                    **kwargs: Any) -> Trajectory:
    """A trajectory from a name in :data:`TRAJECTORIES` and its fields, or passed through.

    ``None`` gives :class:`Sinusoid` (built with ``kwargs``, so ``make_trajectory()`` is the
    default sinusoid); a :class:`Trajectory` instance is returned unchanged (``kwargs`` are then
    not allowed); a path ending in ``.csv`` is a Fourier-series table written by ``twolink
    identify --design`` (:func:`load_fourier_table`; no ``kwargs``); any other value raises
    ``ValueError`` listing the allowed names.
    """
    if spec is None:
        return _build(Sinusoid, kwargs)
    if isinstance(spec, Trajectory):
        if kwargs:
            raise InputError(
                f"keyword arguments {sorted(kwargs)} are not allowed with a Trajectory "
                "instance; use its .replace(...) instead"
            )
        return spec
    if isinstance(spec, (str, os.PathLike)) and os.fspath(spec).lower().endswith(".csv"):
        if kwargs:
            raise InputError(f"keyword arguments {sorted(kwargs)} are not allowed with a "
                             "trajectory table (.csv)")
        return load_fourier_table(spec)
    if isinstance(spec, os.PathLike):
        raise InputError(f"trajectory: a file must be a .csv table of twolink identify "
                         f"--design, got {os.fspath(spec)!r}")
    check_choice("trajectory", spec, tuple(TRAJECTORIES))
    return _build(TRAJECTORIES[spec], kwargs)


def trajectory_from_dict(data: Mapping[str, Any]) -> Trajectory:
    """Inverse of :meth:`Trajectory.to_dict`: ``data["kind"]`` names the class, the rest are
    its fields (lists become pairs)."""
    if not isinstance(data, Mapping):
        raise InputError(f"trajectory data must be a table/dict, got {type(data).__name__}")
    if "kind" not in data:
        raise InputError(f"trajectory data needs a 'kind' key, one of {sorted(TRAJECTORIES)}")
    rest = dict(data)
    name = check_choice("kind", rest.pop("kind"), tuple(TRAJECTORIES))
    return _build(TRAJECTORIES[name], rest)


# --- Fourier-series tables (the excitation files of twolink identify --design) ----------------

FOURIER_TABLE_TAG = "# twolink-fourier:"
"""First line of a Fourier-series table: this tag, then the JSON of
:meth:`FourierSeries.to_dict` (the exact coefficients)."""

FOURIER_TABLE_COLUMNS = ("t", "q1_des", "q2_des", "dq1_des", "dq2_des", "ddq1_des", "ddq2_des")
"""Header of a Fourier-series table: time [s], then ``q_d`` [rad], ``dq_d`` [rad/s] and
``ddq_d`` [rad/s^2] per joint."""

FOURIER_TABLE_TOLERANCE = 1e-9
"""How far a table's rows may be from its series (rad, rad/s, rad/s^2)."""


def load_fourier_table(path: str | os.PathLike[str], name: str = "trajectory") -> FourierSeries:
    """The :class:`FourierSeries` of a table written by ``twolink identify --design``.

    The file is CSV: a first line ``# twolink-fourier: {...}`` (:data:`FOURIER_TABLE_TAG`, then
    the JSON of :meth:`FourierSeries.to_dict`), a header :data:`FOURIER_TABLE_COLUMNS` and rows
    of ``t`` [s], ``q_d`` [rad], ``dq_d`` [rad/s], ``ddq_d`` [rad/s^2]. The series on the first
    line is the reference, exactly; the rows are checked to agree with it within
    :data:`FOURIER_TABLE_TOLERANCE` (so an edited table is refused rather than half-used).

    A documented limit: the kernel evaluates references analytically (it needs ``dq_d`` and
    ``ddq_d`` at any time), so an arbitrary table of samples -- a CSV without that first line
    -- is refused; only these Fourier-series tables are accepted. ``ValueError`` naming
    ``name`` for that, a missing or unreadable file, a wrong header, a non-numeric or
    non-finite cell, or rows that disagree with the series.
    """
    p = input_file(path, name)
    where = f"{name}: {str(p)!r}"
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            first = f.readline().strip()
            header = f.readline().strip()
            body = f.read()
    except UnicodeDecodeError:
        raise InputError(f"{where} is not UTF-8 text") from None
    except OSError as exc:
        raise InputError(f"{where}: cannot read: {exc.strerror or exc}") from None
    if not first.startswith(FOURIER_TABLE_TAG):
        raise InputError(
            f"{where} has no first line '{FOURIER_TABLE_TAG} {{...}}': only tables written by "
            "twolink identify --design (Fourier series) are accepted as references, since the "
            "kernel needs the reference's analytic derivatives (a table of samples is not "
            "enough)")
    try:
        spec = json.loads(first[len(FOURIER_TABLE_TAG):])
    except json.JSONDecodeError as exc:
        raise InputError(f"{where}: the first line's series is not valid JSON: {exc}") from None
    if not isinstance(spec, Mapping) or spec.get("kind") != FourierSeries.name:
        raise InputError(f"{where}: the first line must hold a table with kind "
                         f"{FourierSeries.name!r}, got {spec!r}"[:300])
    try:
        traj = trajectory_from_dict(spec)
    except ValueError as exc:
        raise InputError(f"{where}: the first line's series: {exc}") from None
    if not isinstance(traj, FourierSeries):  # the kind was checked above
        raise InputError(f"{where}: the first line must hold a Fourier series")
    cols = tuple(c.strip() for c in header.split(","))
    if cols != FOURIER_TABLE_COLUMNS:
        raise InputError(f"{where}: the second line must be the header "
                         f"{','.join(FOURIER_TABLE_COLUMNS)!r}, got {header[:200]!r}")
    try:
        table = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise InputError(f"{where}: a row is not {len(cols)} numbers: {exc}") from None
    if table.shape[0] == 0 or table.shape[1] != len(cols):
        raise InputError(f"{where}: needs rows of {len(cols)} numbers, got shape {table.shape}")
    bad = ~np.all(np.isfinite(table), axis=1)
    if bad.any():
        raise InputError(f"{where}: data row {int(np.argmax(bad)) + 1} is not finite")
    q, dq, ddq = traj.evaluate(table[:, 0])
    dev = np.abs(np.concatenate([q, dq, ddq], axis=1) - table[:, 1:])
    if dev.max() > FOURIER_TABLE_TOLERANCE:
        row, col = np.unravel_index(int(np.argmax(dev)), dev.shape)
        raise InputError(
            f"{where}: data row {row + 1}, column {cols[col + 1]!r} is {dev[row, col]:.3g} "
            f"from the series of the first line (allowed {FOURIER_TABLE_TOLERANCE:g}); the "
            "table must not be edited -- design a new one instead")
    return traj


# --- a seeded random family (the Gymnasium envs draw one per episode) ---------------------------


@dataclass(frozen=True)
class RandomSinusoid:
    r"""A family of :class:`Sinusoid` references, one drawn per call of :meth:`sample`.

    Each joint gets, independently:

    - ``offset``: uniform on ``offset_center +- offset_halfwidth`` (default: q1 in pi/2 +- 0.5
      rad, q2 in 0 +- 0.5 rad);
    - ``amplitude``: uniform on the range ``amplitude`` (default [0.1, 0.8] rad);
    - ``frequency``: log-uniform on the range ``frequency`` (default [0.1, 0.5] Hz);
    - ``phase``: uniform on [0, 2 pi) rad.

    The draws come in a fixed order, ``rng.uniform(low, high, 2)`` four times (offsets,
    amplitudes, log-frequencies, phases; joint 1 then joint 2), so the same generator state
    gives the same trajectory, bit for bit. The default family keeps the motion of the default
    reference (joint 1 about the horizontal, where gravity loads it most) and widens it: peak
    speeds up to ``0.8 * 2 pi * 0.5 = 2.5`` rad/s (3.2x the default's) and accelerations up to
    7.9 rad/s^2. On the ``paper`` scenario NCSMC with the paper's gains tracks all of 40 draws
    (``rng = np.random.default_rng(0)``, 10 s each) without diverging or saturating, worst rms
    error 0.24 rad (``tests/test_envs.py::test_random_sinusoid_family_is_tracked_by_ncsmc``
    re-checks the first 8).
    """

    offset_center: tuple[float, float] = (math.pi / 2, 0.0)
    offset_halfwidth: tuple[float, float] = (0.5, 0.5)
    amplitude: tuple[float, float] = (0.1, 0.8)
    frequency: tuple[float, float] = (0.1, 0.5)

    name: ClassVar[str] = "random"

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset_center",
                           check_per_joint("offset_center", self.offset_center))
        object.__setattr__(self, "offset_halfwidth",
                           check_per_joint("offset_halfwidth", self.offset_halfwidth, low=0.0))
        for nm, low, low_open in (("amplitude", 0.0, False), ("frequency", 0.0, True)):
            v = getattr(self, nm)
            if isinstance(v, str) or np.ndim(v) != 1 or np.size(v) != 2:
                raise InputError(f"{nm} must be a range (low, high), got {v!r}")
            lo, hi = check_per_joint(nm, v, low=low, low_open=low_open)
            if hi < lo:
                raise InputError(f"{nm} must be a range (low, high) with low <= high, got {v!r}")
            object.__setattr__(self, nm, (lo, hi))

    def sample(self, rng: np.random.Generator) -> Sinusoid:
        """Draw one :class:`Sinusoid` from ``rng`` (a ``numpy.random.Generator``)."""
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        c = np.asarray(self.offset_center)
        w = np.asarray(self.offset_halfwidth)
        off = rng.uniform(c - w, c + w, 2)
        amp = rng.uniform(self.amplitude[0], self.amplitude[1], 2)
        lf = rng.uniform(math.log(self.frequency[0]), math.log(self.frequency[1]), 2)
        ph = rng.uniform(0.0, _TWO_PI, 2)
        return Sinusoid(offset=(float(off[0]), float(off[1])),
                        amplitude=(float(amp[0]), float(amp[1])),
                        frequency=(float(math.exp(lf[0])), float(math.exp(lf[1]))),
                        phase=(float(ph[0]), float(ph[1])))

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON/TOML: ``{"kind": "random", field: [low, high], ...}``."""
        out: dict[str, Any] = {"kind": self.name}
        for f in dataclasses.fields(self):
            out[f.name] = list(getattr(self, f.name))
        return out


__all__ += ["RandomSinusoid"]
