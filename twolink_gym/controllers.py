r"""Controllers: the paper's NSMC and NCSMC, conventional SMC, and stronger baselines.

All sliding-mode laws work in acceleration space and map to torque through the controller's
*model* of the arm (docs/design.md §3), evaluated on the *measured* state:

.. math::  \tau = \hat M(q)\,U + \hat c(q, \dot q) + \hat G(q)

With :math:`e = q_d - q`, :math:`\dot e = \dot q_d - \dot q` (Eq. 6) and
:math:`\mathrm{sig}_\alpha(x) = |x|^\alpha \mathrm{sign}(x)` (:math:`\alpha = 1`, the paper as
printed, where it reduces to ``x``), per joint:

- **NSMC** (Eq. 6, 10-12): surface :math:`f = \dot e + \int (k_1 \mathrm{sig}(e) +
  k_2 \mathrm{sig}(\dot e))\,dt`, the integral accumulated at the control rate by the rectangle
  rule; :math:`U = \ddot q_d + k_1\mathrm{sig}(e) + k_2\mathrm{sig}(\dot e) + K_r\,
  \mathrm{sign}(e)`. The disturbance estimate of Eq. (10) is :math:`\hat d = 0`. The paper
  switches on :math:`\mathrm{sign}(e)` (Eq. 11); ``switch_on="surface"`` uses
  :math:`\mathrm{sign}(f)`, the textbook choice.
- **NCSMC** (Eq. 21-22): :math:`U = U_{NSMC} + u_N`, :math:`u_N = -\mu_1 e - \mu_2 \dot e`
  exactly as printed. With :math:`\alpha = 1` that *lowers* the effective gains to
  :math:`k_1 - \mu_1`, :math:`k_2 - \mu_2` (paper gains: 540 and 10): the compound term works as
  a reduction of the linear feedback, which is why it chatters less behind the velocity filter.
- **SMC** (the paper's unnamed comparison): :math:`s = \dot e + \lambda e`,
  :math:`U = \ddot q_d + \lambda\dot e + K\,\mathrm{sign}(s)`.
- **Boundary-layer SMC**: as SMC with :math:`\mathrm{sat}(s/\phi)` in place of the sign.
- **Super-twisting** (Levant 1993): :math:`U = \ddot q_d + \lambda\dot e + \alpha|s|^{1/2}
  \mathrm{sign}(s) + v`, :math:`\dot v = \beta\,\mathrm{sign}(s)`.
- **PD with gravity compensation**: :math:`\tau = K_p e + K_d \dot e + \hat G(q)` (torque space).
- **Passive**: :math:`\tau = 0`.

The law itself, :func:`control_law`, is one elementwise function compiled into the rollout
kernel; :meth:`KernelController.torque` runs the same compiled code from Python, batched over
arms. A controller of your own is any :class:`PythonController`; it runs through the same loop
in a slower mode (:func:`twolink_gym.simulate`).
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from . import layout as L
from .dynamics import gravity_terms_trig, inverse_terms_trig
from .errors import InputError
from .jit import jitable, njit
from .params import ArmParams, Gains, GainSet, PerJoint
from .trig import sincos
from .validation import check_choice, check_finite_array, check_real

__all__ = [
    "Controller",
    "KernelController",
    "PythonController",
    "NSMC",
    "NCSMC",
    "SMC",
    "BoundaryLayerSMC",
    "SuperTwisting",
    "PDGravity",
    "Passive",
    "SMCGains",
    "BoundaryLayerGains",
    "SuperTwistingGains",
    "PDGains",
    "CONTROLLERS",
    "CONTROLLER_LABELS",
    "make_controller",
    "sig",
]

CTRL_PASSIVE, CTRL_SMC, CTRL_NSMC, CTRL_NCSMC, CTRL_BLSMC, CTRL_STA, CTRL_PDG = range(7)


# --- the control laws (one copy; compiled into the kernel) -----------------------------------


@jitable
def sig(x, alpha):
    """sig_alpha(x) = |x|^alpha sign(x) (Eq. 6); alpha = 1 gives x exactly. Elementwise."""
    return np.sign(x) * np.abs(x) ** alpha


@jitable
def _joint_accel(cid, g0, g1, g2, g3, g4, alpha, on_surface, e, de, ddqd, integ, v, dt,
                 linear):
    """Acceleration command U_j of one joint and its updated integrators (see module doc).

    ``g0 .. g4`` are the joint's gains in the order of the controller's gain set (k1, k2, Kr,
    mu1, mu2; lam, K, phi or beta; Kp, Kd), ``alpha`` and ``on_surface`` NSMC's options.
    ``linear`` says alpha = 1, where sig_1(x) = x needs no ``pow``. Returns
    ``(U_j, integ', v', sliding variable)``.
    """
    if cid == CTRL_NSMC or cid == CTRL_NCSMC:
        if linear:
            lin = g0 * e + g1 * de  # Eq. (6)-(10) with alpha = 1
        else:
            lin = g0 * sig(e, alpha) + g1 * sig(de, alpha)  # Eq. (6)-(10)
        f = de + integ  # Eq. (6), integral up to the previous sample
        sw = np.sign(f) if on_surface > 0.5 else np.sign(e)  # Eq. (11), or sign of the surface
        u = ddqd + lin + g2 * sw  # Eq. (10)-(12), d_hat = 0
        if cid == CTRL_NCSMC:
            u += -g3 * e - g4 * de  # Eq. (21)-(22)
        return u, integ + dt * lin, v, f
    if cid == CTRL_SMC or cid == CTRL_BLSMC or cid == CTRL_STA:
        s = de + g0 * e
        u = ddqd + g0 * de
        if cid == CTRL_SMC:
            u += g1 * np.sign(s)
        elif cid == CTRL_BLSMC:
            u += g1 * np.minimum(1.0, np.maximum(-1.0, s / g2))
        else:
            u += g1 * np.sqrt(np.abs(s)) * np.sign(s) + v
            v = v + dt * g2 * np.sign(s)
        return u, integ, v, s
    return 0.0 * e, integ, v, 0.0 * e


@jitable
def model_trig(qm1, qm2):
    """(sin qm1, sin(qm1 + qm2), sin qm2, cos qm2) of the measured angles, for the model terms.

    From :func:`twolink_gym.trig.sincos` and the angle-addition formula, the arithmetic the
    exported C controller repeats operation for operation.
    """
    s1, c1 = sincos(qm1)
    s2, c2 = sincos(qm2)
    return s1, s1 * c2 + c1 * s2, s2, c2


@jitable
def control_law_lane(cid, cp, model, trig, meas, ref, state, dt, linear):
    """:func:`control_law` on tuples of scalars: the form the rollout kernel runs on SIMD lanes.

    ``cp`` = the 12 packed gains, ``model`` = (a1, a2, a3, g b1, g b2, coriolis mode) of the
    controller's arm model (:meth:`KernelController.model_params`), ``trig`` =
    (sin qm1, sin(qm1 + qm2), sin qm2, cos qm2) of the measured angles, ``meas`` = (qm1, qm2,
    dqm1, dqm2), ``ref`` = (qd1, qd2, dqd1, dqd2, ddqd1, ddqd2), ``state`` = (i1, i2, v1, v2);
    ``linear`` is True when alpha = 1 (NSMC, NCSMC) so that no ``pow`` is needed.
    """
    e1, e2 = ref[0] - meas[0], ref[1] - meas[1]
    de1, de2 = ref[2] - meas[2], ref[3] - meas[3]
    i1, i2, v1, v2 = state
    a1, a2, a3, gb1, gb2, mode = model
    if cid == CTRL_PASSIVE:
        return 0.0, 0.0, i1, i2, v1, v2, 0.0, 0.0
    if cid == CTRL_PDG:
        gr1, gr2 = gravity_terms_trig(trig[0], trig[1], gb1, gb2)
        t1 = cp[0] * e1 + cp[2] * de1 + gr1
        t2 = cp[1] * e2 + cp[3] * de2 + gr2
        return t1, t2, i1, i2, v1, v2, 0.0, 0.0
    u1, i1n, v1n, f1 = _joint_accel(cid, cp[0], cp[2], cp[4], cp[6], cp[8], cp[10], cp[11], e1,
                                    de1, ref[4], i1, v1, dt, linear)
    u2, i2n, v2n, f2 = _joint_accel(cid, cp[1], cp[3], cp[5], cp[7], cp[9], cp[10], cp[11], e2,
                                    de2, ref[5], i2, v2, dt, linear)
    t1, t2 = inverse_terms_trig(trig[0], trig[1], trig[2], trig[3], meas[2], meas[3], u1, u2,
                                a1, a2, a3, gb1, gb2, mode)
    return t1, t2, i1n, i2n, v1n, v2n, f1, f2


@jitable
def control_law(cid, cp, model, qm1, qm2, dqm1, dqm2, qd1, qd2, dqd1, dqd2, ddqd1, ddqd2,
                i1, i2, v1, v2, dt):
    """Torque command of controller ``cid`` on the measured state (before saturation).

    ``cp`` holds the gains, slot s of joint j at ``cp[2*s + j]`` (then alpha and the switch of
    NSMC); ``model`` = (a1, a2, a3, g b1, g b2, coriolis mode) of the controller's arm model
    (:meth:`KernelController.model_params`). Returns
    ``(tau1, tau2, i1', i2', v1', v2', f1, f2)``: torques [N m], updated integrators, and the
    sliding variables for the record.
    """
    gains = (cp[0], cp[1], cp[2], cp[3], cp[4], cp[5], cp[6], cp[7], cp[8], cp[9], cp[10],
             cp[11])
    arm = (model[0], model[1], model[2], model[3], model[4], model[5])
    return control_law_lane(cid, gains, arm, model_trig(qm1, qm2), (qm1, qm2, dqm1, dqm2),
                            (qd1, qd2, dqd1, dqd2, ddqd1, ddqd2), (i1, i2, v1, v2), dt,
                            cp[10] == 1.0)


_control_law_nb = njit(control_law)


# --- gain sets of the baselines -------------------------------------------------------------


@dataclass(frozen=True)
class SMCGains(GainSet):
    r"""Conventional SMC: ``lam`` [1/s] (surface :math:`s = \dot e + \lambda e`) and switching
    gain ``K`` [rad/s^2]. Defaults: ``lam = 20`` (close to the slow pole, 18.3 rad/s, of the
    paper's NSMC surface :math:`s^2 + 50 s + 580`) and ``K = 30`` (the paper's ``Kr``). The
    paper gives neither."""

    _strict: ClassVar[tuple[str, ...]] = ("lam", "K")
    lam: PerJoint = 20.0
    K: PerJoint = 30.0


@dataclass(frozen=True)
class BoundaryLayerGains(GainSet):
    """Boundary-layer SMC: as :class:`SMCGains` plus the layer width ``phi`` [rad/s]. Default
    ``phi = 0.5`` rad/s, a little under the Hall velocity quantum (1.31 rad/s) the filter
    smooths."""

    _strict: ClassVar[tuple[str, ...]] = ("lam", "K", "phi")
    lam: PerJoint = 20.0
    K: PerJoint = 30.0
    phi: PerJoint = 0.5


@dataclass(frozen=True)
class SuperTwistingGains(GainSet):
    r"""Super-twisting: ``lam`` [1/s], ``alpha`` [:math:`\sqrt{\mathrm{rad/s}}/\mathrm{s}`],
    ``beta`` [rad/s^3].
    Defaults follow Levant's rule :math:`\alpha = 1.5 \sqrt{C}`, :math:`\beta = 1.1\, C` for an
    assumed bound :math:`C` = 20 rad/s^3 on the derivative of the unmodelled acceleration:
    alpha = 6.7, beta = 22."""

    _strict: ClassVar[tuple[str, ...]] = ("lam", "alpha", "beta")
    lam: PerJoint = 20.0
    alpha: PerJoint = 6.7
    beta: PerJoint = 22.0


@dataclass(frozen=True)
class PDGains(GainSet):
    """PD with gravity compensation: ``Kp`` [N m/rad], ``Kd`` [N m s/rad]. Defaults give about
    14 rad/s and damping 0.7 on a joint of 0.5 kg m^2 (the links plus the reflected rotor)."""

    _strict: ClassVar[tuple[str, ...]] = ("Kp",)
    Kp: PerJoint = 100.0
    Kd: PerJoint = 10.0


# --- controller objects -----------------------------------------------------------------------


class Controller:
    """Base of all controllers. ``name`` is the registry name used by :func:`make_controller`."""

    name: ClassVar[str] = ""


class PythonController(Controller, abc.ABC):
    """A controller written in Python, run by the rollout loop once per control step.

    Override :meth:`reset` and :meth:`__call__`. Inputs have shape (n_arms, 2): the measured
    angle and velocity, and the desired angle, velocity and acceleration, at time ``t`` [s];
    return the torque command (n_arms, 2) [N m], before the actuator limit. The loop is the
    compiled kernel stepped one control period at a time, so timing, sensing and actuators are
    exactly those of the built-in controllers, only slower.
    """

    name: ClassVar[str] = "python"

    def reset(self, n_arms: int) -> None:
        """Called once before a rollout of ``n_arms`` arms."""

    @abc.abstractmethod
    def __call__(self, t: float, q: np.ndarray, dq: np.ndarray, q_d: np.ndarray,
                 dq_d: np.ndarray, ddq_d: np.ndarray) -> np.ndarray:
        """The torque command (n_arms, 2) [N m] at time ``t`` from the measured state."""


@dataclass(frozen=True)
class KernelController(Controller):
    """A controller whose law runs inside the compiled kernel.

    ``model`` is the controller's model of the arm (it never sees the plant's true parameters);
    None (the default): the model of the scenario it runs in,
    :attr:`~twolink_gym.scenarios.Scenario.controller_model` (the paper's nominal arm unless
    the scenario has a ``[model]`` section).
    """

    kernel_id: ClassVar[int] = CTRL_PASSIVE
    gains_type: ClassVar[type[GainSet] | None] = None
    model: ArmParams | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        if self.model is not None and not isinstance(self.model, ArmParams):
            raise InputError(f"model must be an ArmParams or None, got "
                             f"{type(self.model).__name__}")
        gt = self.gains_type
        if gt is not None:
            g = getattr(self, "gains")  # noqa: B009 (declared by subclasses)
            if g is None:
                object.__setattr__(self, "gains", gt())
            elif isinstance(g, dict):
                object.__setattr__(self, "gains", gt.from_dict(g))
            elif not isinstance(g, gt):
                raise InputError(
                    f"gains for controller {self.name!r} must be a {gt.__name__} (fields "
                    f"{list(gt.names())}), got {type(g).__name__}"
                )

    def kernel_params(self) -> np.ndarray:
        """Gains packed for the kernel, shape (16,): slot s of joint j at ``2*s + j``."""
        cp = np.zeros(L.N_CPARAMS)
        gains = getattr(self, "gains", None)
        if gains is not None:
            arr = gains.as_array()
            cp[: arr.size] = arr.ravel()
        return cp

    def arm_model(self, default: ArmParams | None = None) -> ArmParams:
        """The arm this controller's model-based terms assume: its own ``model``, else
        ``default`` (the scenario's :attr:`~twolink_gym.scenarios.Scenario.controller_model`),
        else the paper's nominal arm."""
        if self.model is not None:
            return self.model
        return default if default is not None else ArmParams()

    def model_params(self, default: ArmParams | None = None) -> np.ndarray:
        """The controller's arm model (:meth:`arm_model` of ``default``) packed for the
        kernel, shape (6,): ``(a1, a2, a3, g b1, g b2, coriolis mode)``, its
        :meth:`ArmParams.dynamics_constants` (computed once here, not at every control step;
        for point masses the same numbers the point-mass terms formed) and
        :attr:`ArmParams.coriolis_mode`."""
        m = self.arm_model(default)
        return np.array([*m.dynamics_constants(), m.coriolis_mode], dtype=np.float64)

    def with_gains(self, gains: Any) -> KernelController:
        """A copy with other gains (a gain set of this controller's type, or a dict)."""
        return dataclasses.replace(self, gains=gains)  # type: ignore[call-arg]  # subclasses' field

    def torque(self, q: ArrayLike, dq: ArrayLike, q_d: ArrayLike, dq_d: ArrayLike,
               ddq_d: ArrayLike, state: np.ndarray | None = None,
               dt: float = 1.25e-3) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate the law on measured ``q``, ``dq`` and the reference, shape (n, 2).

        ``state`` (n, 4) holds the integrators (surface integral, super-twisting v); it is
        updated in place when given, else zeros are used. Returns ``(tau, sliding)``, both
        (n, 2). This calls the same compiled function as the kernel.
        """
        arrays = [check_finite_array(nm, a, (2,)) for nm, a in
                  (("q", q), ("dq", dq), ("q_d", q_d), ("dq_d", dq_d), ("ddq_d", ddq_d))]
        arrays = list(np.broadcast_arrays(*arrays))
        flat = [a.reshape(-1, 2) for a in arrays]
        n = flat[0].shape[0]
        dt = check_real("dt", dt, low=0.0, low_open=True)
        if state is None:
            state = np.zeros((n, L.N_CSTATE))
        elif not (isinstance(state, np.ndarray) and state.dtype == np.float64
                  and state.shape == (n, L.N_CSTATE)):
            raise InputError(f"state must be a float64 array of shape ({n}, {L.N_CSTATE}) "
                             f"(updated in place), got {getattr(state, 'shape', type(state))}")
        elif not np.all(np.isfinite(state)):
            raise InputError("state must contain only finite values (no NaN or inf)")
        cp, mp = self.kernel_params(), self.model_params()
        tau = np.empty((n, 2))
        slide = np.empty((n, 2))
        for k in range(n):
            out = _control_law_nb(
                self.kernel_id, cp, mp, flat[0][k, 0], flat[0][k, 1], flat[1][k, 0],
                flat[1][k, 1], flat[2][k, 0], flat[2][k, 1], flat[3][k, 0], flat[3][k, 1],
                flat[4][k, 0], flat[4][k, 1], state[k, 0], state[k, 1], state[k, 2],
                state[k, 3], dt,
            )
            tau[k] = out[0:2]
            state[k] = out[2:6]
            slide[k] = out[6:8]
        shape = arrays[0].shape
        return tau.reshape(shape), slide.reshape(shape)


@dataclass(frozen=True)
class NSMC(KernelController):
    """The paper's new sliding-mode controller, Eq. (6)-(12). ``gains.mu1``/``mu2`` are unused.

    ``alpha`` in (0, 1] is the power of sig (1: the paper as printed); ``switch_on`` is
    ``"error"`` (Eq. 11, sign(e)) or ``"surface"`` (sign(f)).
    """

    name: ClassVar[str] = "nsmc"
    kernel_id: ClassVar[int] = CTRL_NSMC
    gains_type: ClassVar[type[GainSet]] = Gains
    gains: Gains | None = None
    alpha: float = 1.0
    switch_on: str = "error"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "alpha", check_real("alpha", self.alpha, low=0.0, high=1.0,
                                                      low_open=True))
        check_choice("switch_on", self.switch_on, ("error", "surface"))

    def kernel_params(self) -> np.ndarray:
        cp = super().kernel_params()
        cp[10] = self.alpha
        cp[11] = 1.0 if self.switch_on == "surface" else 0.0
        return cp


@dataclass(frozen=True)
class NCSMC(NSMC):
    """The paper's new compound controller, Eq. (21)-(22): NSMC plus ``-mu1 e - mu2 de``."""

    name: ClassVar[str] = "ncsmc"
    kernel_id: ClassVar[int] = CTRL_NCSMC


@dataclass(frozen=True)
class SMC(KernelController):
    """Conventional SMC: s = de + lam e, U = ddq_d + lam de + K sign(s)."""

    name: ClassVar[str] = "smc"
    kernel_id: ClassVar[int] = CTRL_SMC
    gains_type: ClassVar[type[GainSet]] = SMCGains
    gains: SMCGains | None = None


@dataclass(frozen=True)
class BoundaryLayerSMC(KernelController):
    """SMC with the sign replaced by sat(s / phi) (a boundary layer of width phi)."""

    name: ClassVar[str] = "blsmc"
    kernel_id: ClassVar[int] = CTRL_BLSMC
    gains_type: ClassVar[type[GainSet]] = BoundaryLayerGains
    gains: BoundaryLayerGains | None = None


@dataclass(frozen=True)
class SuperTwisting(KernelController):
    """Super-twisting algorithm on s = de + lam e (a continuous second-order sliding mode)."""

    name: ClassVar[str] = "sta"
    kernel_id: ClassVar[int] = CTRL_STA
    gains_type: ClassVar[type[GainSet]] = SuperTwistingGains
    gains: SuperTwistingGains | None = None


@dataclass(frozen=True)
class PDGravity(KernelController):
    """PD control with gravity compensation, tau = Kp e + Kd de + G_hat(q)."""

    name: ClassVar[str] = "pd"
    kernel_id: ClassVar[int] = CTRL_PDG
    gains_type: ClassVar[type[GainSet]] = PDGains
    gains: PDGains | None = None


@dataclass(frozen=True)
class Passive(KernelController):
    """Zero torque: the arm moves under gravity, friction and disturbances alone."""

    name: ClassVar[str] = "passive"
    kernel_id: ClassVar[int] = CTRL_PASSIVE


CONTROLLERS: dict[str, type[KernelController]] = {
    c.name: c for c in (SMC, NSMC, NCSMC, BoundaryLayerSMC, SuperTwisting, PDGravity, Passive)
}

CONTROLLER_LABELS: dict[str, str] = {
    "smc": "SMC",
    "nsmc": "NSMC",
    "ncsmc": "NCSMC",
    "blsmc": "BL-SMC",
    "sta": "Super-twisting",
    "pd": "PD + gravity",
    "passive": "Passive",
}
"""Display label of each controller of :data:`CONTROLLERS` (by its name), for tables,
legends and reports: the one spelling everywhere."""


def make_controller(spec: str | Controller, gains: Any = None, **options: Any) -> Controller:
    """A controller from a registry name (see ``CONTROLLERS``) or an instance.

    ``gains`` (a gain set or dict) and ``options`` (e.g. ``alpha``, ``switch_on``, ``model``)
    configure a named controller; given an instance, ``gains`` replaces its gains.
    """
    if isinstance(spec, PythonController):
        if gains is not None or options:
            raise InputError("gains and options cannot be given with a PythonController")
        return spec
    if isinstance(spec, KernelController):
        if options:
            raise InputError("options cannot be given with a controller instance")
        return spec if gains is None else spec.with_gains(gains)
    if isinstance(spec, str):
        cls = CONTROLLERS.get(spec.lower())
        if cls is None:
            raise InputError(f"controller must be one of {sorted(CONTROLLERS)} or a Controller, "
                             f"got {spec!r}")
        if cls.gains_type is None and gains is not None:
            raise InputError(f"controller {spec!r} takes no gains")
        allowed = {f.name for f in dataclasses.fields(cls)} - {"gains"}
        bad = set(options) - allowed
        if bad:
            raise InputError(f"unknown option(s) {sorted(bad)} for controller {spec!r}; "
                             f"allowed: {sorted(allowed)}")
        if cls.gains_type is None:
            return cls(**options)
        return cls(gains=gains, **options)  # type: ignore[call-arg]  # cls has gains_type: a gains field
    raise InputError(f"controller must be a name in {sorted(CONTROLLERS)} or a Controller, got "
                     f"{type(spec).__name__}")
