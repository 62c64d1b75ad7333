r"""Shared core of the Gymnasium environments: settings, observation, reward, batched engine.

Every env of :mod:`twolink_gym.envs` -- single or vector, gains, residual or torque action --
runs through one :class:`Engine`: N arms in one :class:`~twolink_gym.BatchSimulator`, stepped
one decision period (K control steps) per call of the compiled kernel, followed by one compiled
helper (:func:`_post_chunk`) that turns the chunk's record into the reward terms and the next
observation, in place. A single env is the engine with N = 1, so a vector env and N single
envs are equal by construction (and by test).

Observation (:func:`observation_layout`)
----------------------------------------
Only what the controller could know: the *measured* joint state (Hall-quantised angle and the
filtered backward-difference velocity, exactly what the control law reads next), the errors on
the measured state, the reference with a short preview, and the last applied torque. Each entry
is divided by a fixed scale so that it is of order one; float32; clipped to ``[-OBS_CLIP,
OBS_CLIP]`` (a NaN, which the kernel never hands out, would become 0). The order is that of
``ObservationLayout.names``.

Reward (per decision step of m control steps k, joints j = 1, 2, control period dt)
-----------------------------------------------------------------------------------
.. math::

    r = -\bigl(w_e\,\tfrac{1}{2m}\textstyle\sum_{k,j} e_j[k]^2/e_{ref}^2
        + w_c\,\tfrac{1}{2m\,dt}\sum_{k,j} |\tau_j[k]-\tau_j[k-1]|/TV_{ref}
        + w_u\,\tfrac{1}{2m}\sum_{k,j} \tau_j[k]^2/\tau_{ref}^2\bigr)

with e = q_d - q on the **true** angles (the metrics' convention, DESIGN.md section 5) and tau
the applied torque after the actuator limit. The chattering term's sum over an episode, divided
by its duration, is exactly the metric ``tv_rate`` (the torque's total variation per second);
``chatter_norm="l2"`` replaces ``|dtau|/dt/TV_ref`` by ``dtau^2/dtau2_ref``. The references
(:data:`REWARD_REFS`) are NCSMC with the paper's gains on the scenario, so over a baseline
episode every term averages to 1 and the default weights (1, 1, 0.25) give shares of about
44 / 44 / 11 % (tested). The first control step of an episode has no torque change.

On divergence (the kernel's status, :attr:`BatchSimulator.status`) the episode terminates and
the reward also carries ``- P * n_left / K``, n_left the control steps the episode had left:
``P`` defaults to ``w_e * (min(max_error, pi) / e_ref)^2``, the tracking cost of an arm held at
the scenario's error bound, so that ending an episode early by diverging never pays.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import _layout as L
from .._numba import njit, njit_parallel, prange
from ..validation import check_choice, check_finite_array, check_int, check_real
from ..controllers import CONTROLLERS, KernelController, make_controller
from ..metrics import min_samples
from ..params import GainSet
from ..rollout import BatchSimulator, _metrics_or_inf
from ..scenarios import Scenario, get_scenario
from ..trajectories import (
    RandomSinusoid,
    Trajectory,
    _traj_terms_jit,
    make_trajectory,
    trajectory_from_dict,
)

__all__ = [
    "RewardWeights",
    "RewardRefs",
    "REWARD_REFS",
    "measure_reward_refs",
    "ObservationLayout",
    "observation_layout",
    "EnvConfig",
    "Engine",
    "OBS_CLIP",
    "TORQUE_SCALE_UNLIMITED",
    "trajectory_for_seed",
]

OBS_CLIP = 100.0
"""Observations are clipped to [-OBS_CLIP, OBS_CLIP] (the observation space's bounds)."""

TORQUE_SCALE_UNLIMITED = 40.0
"""Torque scale [N m] where the scenario has no torque limit (``ideal``): the paper's limit."""

_TRAJ_STREAM = 0x7472616A  # "traj": the random trajectory's stream, next to the scenario seed


# --- reward -----------------------------------------------------------------------------------


MAX_WEIGHT = 1e6
"""Largest reward weight w_e, w_c, w_u accepted."""
MAX_PENALTY = 1e12
"""Largest divergence penalty P per decision step left accepted."""
MIN_REF = 1e-9
"""Smallest normalising reference accepted (and 1 / MIN_REF the largest)."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward's terms (module docstring) and the divergence penalty.

    ``track`` (w_e), ``chatter`` (w_c), ``effort`` (w_u) in [0, 1e6]; ``chatter_norm``
    ``"l1"`` (|dtau|, whose episode sum per second is ``tv_rate``) or ``"l2"`` (dtau squared);
    ``divergence_penalty`` P in [0, 1e12] per decision step left, or None for the default rule.
    The upper bounds keep every reward finite in float64 (with :class:`RewardRefs`' lower
    bound and the kernel's state guards; tests/test_properties.py).
    """

    track: float = 1.0
    chatter: float = 1.0
    effort: float = 0.25
    chatter_norm: str = "l1"
    divergence_penalty: float | None = None

    def __post_init__(self) -> None:
        for n in ("track", "chatter", "effort"):
            object.__setattr__(self, n, check_real(f"reward_weights.{n}", getattr(self, n),
                                                   low=0.0, high=MAX_WEIGHT))
        check_choice("reward_weights.chatter_norm", self.chatter_norm, ("l1", "l2"))
        if self.divergence_penalty is not None:
            object.__setattr__(self, "divergence_penalty", check_real(
                "reward_weights.divergence_penalty", self.divergence_penalty, low=0.0,
                high=MAX_PENALTY))


@dataclass(frozen=True)
class RewardRefs:
    """Normalising references of the reward, measured at the baseline (:func:`measure_reward_refs`).

    ``error`` e_ref [rad] = sqrt(mean_j rms_error_j^2); ``tv_rate`` TV_ref [N m/s] =
    mean_j tv_rate_j; ``dtau_sq`` [N^2 m^2] = mean over joints and control steps of the squared
    torque change; ``torque`` tau_ref [N m] = sqrt(mean_j rms_torque_j^2). Means are also over
    the seeds the references were measured on. Each in [1e-9, 1e9] (the lower bound keeps a
    normalised term finite: 1e-200 would overflow).
    """

    error: float
    tv_rate: float
    dtau_sq: float
    torque: float

    def __post_init__(self) -> None:
        for n in ("error", "tv_rate", "dtau_sq", "torque"):
            object.__setattr__(self, n, check_real(f"reward_refs.{n}", getattr(self, n),
                                                   low=MIN_REF, high=1.0 / MIN_REF))


REWARD_REFS: dict[str, RewardRefs] = {
    # NCSMC, paper gains, default sinusoid, 10 s, whole window; `uncertain`: seeds 0-7.
    # Re-measured by tests/test_envs.py::test_reward_refs_are_the_measured_baseline, and by
    # python -c "from twolink_gym.envs import measure_reward_refs as m; print(m('paper'))"
    "paper": RewardRefs(error=0.04414354, tv_rate=414.0201, dtau_sq=7.140953,
                        torque=10.37925),
    "ideal": RewardRefs(error=0.001710886, tv_rate=1042.285, dtau_sq=19.53499,
                        torque=10.47233),
    "uncertain": RewardRefs(error=0.09318410, tv_rate=359.3126, dtau_sq=6.286353,
                            torque=8.802378),
}
"""The references per built-in scenario; other scenarios use ``"paper"``'s unless given."""


def measure_reward_refs(scenario: str | Scenario = "paper", seeds: Sequence[int] | None = None,
                        trajectory: Any = None, duration: float = 10.0) -> RewardRefs:
    """Measure :class:`RewardRefs` on NCSMC with the paper's gains (``simulate``).

    ``seeds`` default: ``range(8)`` if the scenario draws a world from its seed, else ``[0]``.
    """
    from ..rollout import simulate

    scen = get_scenario(scenario)
    if seeds is None:
        seeds = [0] if scen.uncertainty.is_zero else list(range(8))
    e2, tv, dt2, t2 = [], [], [], []
    for s in seeds:
        run = simulate("ncsmc", scenario=scen, seed=s, trajectory=trajectory, duration=duration)
        if run.diverged:
            raise ValueError(f"scenario: the NCSMC baseline diverges with seed {s}; give "
                             "reward_refs explicitly")
        m = run.metrics
        e2.append(m["rms_error"] ** 2)
        tv.append(m["tv_rate"])
        t2.append(m["rms_torque"] ** 2)
        dt2.append(np.mean(np.diff(run.tau, axis=0) ** 2, axis=0))
    return RewardRefs(error=float(np.sqrt(np.mean(e2))), tv_rate=float(np.mean(tv)),
                      dtau_sq=float(np.mean(dt2)), torque=float(np.sqrt(np.mean(t2))))


# --- observation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObservationLayout:
    """Names, scales [units], units and meanings of the observation's entries, in order.

    ``obs[i] = clip(value_i / scales[i], -OBS_CLIP, OBS_CLIP)`` as float32.
    """

    names: tuple[str, ...]
    scales: tuple[float, ...]
    units: tuple[str, ...]
    descriptions: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (to save next to a trained agent)."""
        return {"names": list(self.names), "scales": list(self.scales),
                "units": list(self.units), "descriptions": list(self.descriptions),
                "clip": OBS_CLIP}

    def table(self) -> str:
        """A Markdown table of the layout."""
        rows = ["| index | name | scale | description |", "|---:|---|---|---|"]
        for i, (n, s, u, d) in enumerate(zip(self.names, self.scales, self.units,
                                             self.descriptions, strict=True)):
            rows.append(f"| {i} | `{n}` | {s:g} {u} | {d} |")
        return "\n".join(rows)


SCALE_ANGLE = math.pi  # rad
SCALE_SPEED = 2.0  # rad/s
SCALE_ERROR = 0.1  # rad
SCALE_SPEED_ERROR = 1.0  # rad/s
SCALE_ACCEL = 5.0  # rad/s^2
SCALE_PREVIEW = 0.1  # rad


def observation_layout(preview: Sequence[float], torque_scale: np.ndarray) -> ObservationLayout:
    """The layout for preview times ``preview`` [s] and per-joint torque scales [N m]."""
    rows: list[tuple[str, float, str, str]] = []
    for j in (1, 2):
        rows.append((f"q{j}_meas", SCALE_ANGLE, "rad", f"measured angle of joint {j} (Hall, "
                     "what the controller reads), from the upward vertical"))
    for j in (1, 2):
        rows.append((f"dq{j}_meas", SCALE_SPEED, "rad/s", f"measured velocity of joint {j} "
                     "(filtered backward difference)"))
    for j in (1, 2):
        rows.append((f"e{j}_meas", SCALE_ERROR, "rad", f"q{j}_d - q{j}_meas"))
    for j in (1, 2):
        rows.append((f"de{j}_meas", SCALE_SPEED_ERROR, "rad/s", f"dq{j}_d - dq{j}_meas"))
    for j in (1, 2):
        rows.append((f"q{j}_d", SCALE_ANGLE, "rad", f"desired angle of joint {j}"))
    for j in (1, 2):
        rows.append((f"dq{j}_d", SCALE_SPEED, "rad/s", f"desired velocity of joint {j}"))
    for j in (1, 2):
        rows.append((f"ddq{j}_d", SCALE_ACCEL, "rad/s^2", f"desired acceleration of joint {j}"))
    for p in preview:
        for j in (1, 2):
            rows.append((f"q{j}_d_plus_{p * 1e3:g}ms", SCALE_PREVIEW, "rad",
                         f"q{j}_d(t + {p * 1e3:g} ms) - q{j}_d(t): the reference ahead"))
    for j in (1, 2):
        rows.append((f"tau{j}", float(torque_scale[j - 1]), "N m",
                     f"torque applied on joint {j} over the last control step (after the "
                     "limit; 0 at reset)"))
    names, scales, units, desc = zip(*rows, strict=True)
    return ObservationLayout(names=names, scales=scales, units=units, descriptions=desc)


# --- settings ---------------------------------------------------------------------------------


_COMMON = ("scenario", "trajectory", "duration", "decision_period", "q0", "dq0",
           "reward_weights", "reward_refs", "preview", "episode_metrics")
_KIND_OPTIONS = {
    "gains": ("controller", "shared_gains", "gain_ranges"),
    "residual": ("controller", "gains", "residual_scale", "action_filter_hz"),
    "torque": ("torque_scale",),
}
_DEFAULT_PERIOD = {"gains": 16, "residual": 8, "torque": 8}


@dataclass(frozen=True)
class EnvConfig:
    """The validated settings of one environment (the keyword arguments of ``gym.make``).

    See the env classes for the meaning of each field; :meth:`to_dict` gives plain data that
    the same env accepts back as keyword arguments (to store next to a trained agent).
    """

    kind: str
    scenario: Scenario
    scenario_spec: Any
    trajectory: Trajectory | RandomSinusoid
    duration: float
    decision_period: int | None
    q0: np.ndarray | None
    dq0: np.ndarray | None
    reward_weights: RewardWeights
    reward_refs: RewardRefs
    preview: tuple[float, ...]
    episode_metrics: bool
    controller: str
    gains: GainSet | None
    shared_gains: bool = False
    gain_ranges: Mapping[str, tuple[float, float]] | None = None
    residual_scale: float = 5.0
    action_filter_hz: float | None = None
    torque_scale: float | tuple[float, float] | None = None
    explicit: tuple[str, ...] = ()

    @classmethod
    def build(cls, kind: str, options: Mapping[str, Any]) -> EnvConfig:
        """Validate ``options`` for env ``kind`` (``"gains"``, ``"residual"``, ``"torque"``)."""
        allowed = _COMMON + _KIND_OPTIONS[kind]
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ValueError(f"unknown keyword argument(s) {unknown} for the {kind} env; "
                             f"allowed: {sorted(allowed)}")
        o = dict(options)
        spec = o.get("scenario", "paper")
        if isinstance(spec, Mapping):
            scen = Scenario.from_dict(dict(spec))
        else:
            if not isinstance(spec, (str, Path, Scenario)):
                raise ValueError(f"scenario must be a name, a .toml path, a Scenario or a "
                                 f"table, got {type(spec).__name__}")
            scen = get_scenario(spec)
        traj = _trajectory_option("trajectory", o.get("trajectory"))
        duration = check_real("duration", o.get("duration", 10.0), low=0.0, low_open=True)
        period = scen.control_period
        n_min = min_samples(period)
        if int(round(duration / period)) < n_min:
            raise ValueError(f"duration must cover at least {n_min} control periods "
                             f"({n_min * period:g} s) for the metrics, got {duration!r}")
        dp = o.get("decision_period", _DEFAULT_PERIOD[kind])
        dp = None if dp is None else check_int("decision_period", dp, low=1)
        q0 = None if o.get("q0") is None else check_finite_array("q0", o["q0"], (2,))
        dq0 = None if o.get("dq0") is None else check_finite_array("dq0", o["dq0"], (2,))
        for nm, v in (("q0", q0), ("dq0", dq0)):
            if v is not None and v.shape != (2,):
                raise ValueError(f"{nm} must have shape (2,), got {v.shape}")
        rw = o.get("reward_weights", RewardWeights())
        if isinstance(rw, Mapping):
            rw = _from_mapping(RewardWeights, "reward_weights", rw)
        if not isinstance(rw, RewardWeights):
            raise ValueError(f"reward_weights must be a RewardWeights or a dict, got "
                             f"{type(rw).__name__}")
        refs = o.get("reward_refs")
        if refs is None:
            refs = REWARD_REFS.get(scen.name, REWARD_REFS["paper"])
        elif isinstance(refs, Mapping):
            refs = _from_mapping(RewardRefs, "reward_refs", refs)
        if not isinstance(refs, RewardRefs):
            raise ValueError(f"reward_refs must be a RewardRefs or a dict, got "
                             f"{type(refs).__name__}")
        preview = o.get("preview", (0.05, 0.1))
        if isinstance(preview, (str, bytes)) or not isinstance(preview, (Sequence, np.ndarray)):
            raise ValueError(f"preview must be a sequence of times in (0, 1] s, got {preview!r}")
        preview = tuple(check_real(f"preview[{i}]", p, low=0.0, high=1.0, low_open=True)
                        for i, p in enumerate(preview))
        em = o.get("episode_metrics", True)
        if not isinstance(em, (bool, np.bool_)):
            raise ValueError(f"episode_metrics must be True or False, got {em!r}")
        ctrl = o.get("controller", "passive" if kind == "torque" else "ncsmc")
        if kind != "torque":
            ctrl = check_choice("controller", ctrl, tuple(CONTROLLERS))
        gains = None
        if kind == "residual":
            gains = _gains_option(ctrl, o.get("gains"))
        elif kind == "gains" and CONTROLLERS[ctrl].gains_type is None:
            raise ValueError(f"controller must be one with gains for the gains env, one of "
                             f"{sorted(c for c, k in CONTROLLERS.items() if k.gains_type)}, "
                             f"got {ctrl!r}")
        shared = o.get("shared_gains", False)
        if not isinstance(shared, (bool, np.bool_)):
            raise ValueError(f"shared_gains must be True or False, got {shared!r}")
        scale = check_real("residual_scale", o.get("residual_scale", 5.0), low=0.0,
                           low_open=True)
        fhz = o.get("action_filter_hz")
        if fhz is not None:
            fhz = check_real("action_filter_hz", fhz, low=0.0, low_open=True)
        tsc = o.get("torque_scale")
        if tsc is not None:
            from ..validation import check_per_joint

            pair = check_per_joint("torque_scale", tsc, low=0.0, low_open=True)
            tsc = pair if np.ndim(tsc) else pair[0]
        gr = o.get("gain_ranges")
        if gr is not None and not isinstance(gr, Mapping):
            raise ValueError(f"gain_ranges must be a dict {{gain name: (low, high)}}, got "
                             f"{type(gr).__name__}")
        return cls(kind=kind, scenario=scen, scenario_spec=spec, trajectory=traj,
                   duration=duration, decision_period=dp, q0=q0, dq0=dq0,
                   reward_weights=rw, reward_refs=refs, preview=preview,
                   episode_metrics=bool(em), controller=ctrl, gains=gains,
                   shared_gains=bool(shared), gain_ranges=None if gr is None else dict(gr),
                   residual_scale=scale, action_filter_hz=fhz, torque_scale=tsc,
                   explicit=tuple(sorted(o)))

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data; ``EnvClass(**config.to_dict())`` rebuilds the env."""
        spec = self.scenario_spec
        out: dict[str, Any] = {
            "scenario": spec if isinstance(spec, str) else self.scenario.to_dict(),
            "trajectory": self.trajectory.to_dict(),
            "duration": self.duration,
            "decision_period": self.decision_period,
            "reward_weights": dataclasses.asdict(self.reward_weights),
            "reward_refs": dataclasses.asdict(self.reward_refs),
            "preview": list(self.preview),
            "episode_metrics": self.episode_metrics,
        }
        if self.q0 is not None:
            out["q0"] = self.q0.tolist()
        if self.dq0 is not None:
            out["dq0"] = self.dq0.tolist()
        if self.kind == "gains":
            out.update(controller=self.controller, shared_gains=self.shared_gains)
            if self.gain_ranges is not None:
                out["gain_ranges"] = {k: list(v) for k, v in self.gain_ranges.items()}
        elif self.kind == "residual":
            out.update(controller=self.controller, residual_scale=self.residual_scale,
                       action_filter_hz=self.action_filter_hz,
                       gains=None if self.gains is None else self.gains.to_dict())
        else:
            ts = self.torque_scale
            out["torque_scale"] = list(ts) if isinstance(ts, tuple) else ts
        return out


def _from_mapping(cls: type, name: str, data: Mapping[str, Any]) -> Any:
    allowed = [f.name for f in dataclasses.fields(cls)]
    bad = sorted(set(data) - set(allowed))
    if bad:
        raise ValueError(f"{name}: unknown key(s) {bad}; allowed: {allowed}")
    return cls(**data)


def _trajectory_option(name: str, spec: Any) -> Trajectory | RandomSinusoid:
    """A trajectory option: None (the default sinusoid), a name, ``"random"`` (the default
    :class:`RandomSinusoid` family), a Trajectory, a RandomSinusoid, or a table (``to_dict``)."""
    if isinstance(spec, RandomSinusoid):
        return spec
    if spec == RandomSinusoid.name:
        return RandomSinusoid()
    if isinstance(spec, Mapping):
        d = dict(spec)
        try:
            if d.get("kind") == RandomSinusoid.name:
                d.pop("kind")
                return _from_mapping(RandomSinusoid, name, {
                    k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in d.items()})
            return trajectory_from_dict(d)
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(name) else f"{name}: {msg}") from None
    if spec is None or isinstance(spec, (str, Trajectory)):
        try:
            return make_trajectory(spec)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc} (or {RandomSinusoid.name!r} for the random "
                             "family)") from None
    raise ValueError(f"{name} must be a name, a Trajectory, a RandomSinusoid or a table, got "
                     f"{type(spec).__name__}")


def _gains_option(controller: str, gains: Any) -> GainSet | None:
    gt = CONTROLLERS[controller].gains_type
    if gains is None:
        return None if gt is None else gt()
    if gt is None:
        raise ValueError(f"gains: controller {controller!r} takes no gains")
    if isinstance(gains, (str, Path)):
        return gt.load(gains)
    if isinstance(gains, Mapping):
        return gt.from_dict(dict(gains))
    if not isinstance(gains, gt):
        raise ValueError(f"gains for controller {controller!r} must be a {gt.__name__}, a dict "
                         f"or a gains file path, got {type(gains).__name__}")
    return gains


def trajectory_for_seed(family: RandomSinusoid, scenario_seed: int) -> Trajectory:
    """The random family's draw for an episode: a function of its scenario seed alone."""
    return family.sample(np.random.default_rng([_TRAJ_STREAM, int(scenario_seed)]))


# --- the compiled per-chunk helper ------------------------------------------------------------


@njit
def _clean(v, clip):
    if not (v == v):  # NaN
        return 0.0
    return min(clip, max(-clip, v))


@njit
def _observe(i, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs):
    """Write arm ``i``'s observation (the layout of :func:`observation_layout`) into obs[i]."""
    t = tick[i] * dt
    tp = tparams[i]
    qd1, qd2, dqd1, dqd2, ddqd1, ddqd2 = _traj_terms_jit(tkind[i], tp, t)
    qm1, qm2 = sens[i, L.S_QOUT], sens[i, L.S_QOUT + 1]
    dqm1, dqm2 = sens[i, L.S_DQOUT], sens[i, L.S_DQOUT + 1]
    o = obs[i]
    o[0] = _clean(qm1 / scales[0], clip)
    o[1] = _clean(qm2 / scales[1], clip)
    o[2] = _clean(dqm1 / scales[2], clip)
    o[3] = _clean(dqm2 / scales[3], clip)
    o[4] = _clean((qd1 - qm1) / scales[4], clip)
    o[5] = _clean((qd2 - qm2) / scales[5], clip)
    o[6] = _clean((dqd1 - dqm1) / scales[6], clip)
    o[7] = _clean((dqd2 - dqm2) / scales[7], clip)
    o[8] = _clean(qd1 / scales[8], clip)
    o[9] = _clean(qd2 / scales[9], clip)
    o[10] = _clean(dqd1 / scales[10], clip)
    o[11] = _clean(dqd2 / scales[11], clip)
    o[12] = _clean(ddqd1 / scales[12], clip)
    o[13] = _clean(ddqd2 / scales[13], clip)
    c = 14
    for p in range(preview.shape[0]):
        r = _traj_terms_jit(tkind[i], tp, t + preview[p])
        o[c] = _clean((r[0] - qd1) / scales[c], clip)
        o[c + 1] = _clean((r[1] - qd2) / scales[c + 1], clip)
        c += 2
    o[c] = _clean(last_tau[i, 0] / scales[c], clip)
    o[c + 1] = _clean(last_tau[i, 1] / scales[c + 1], clip)


@njit
def _observe_arms(idx, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs):
    for r in range(idx.shape[0]):
        _observe(idx[r], sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs)


MAX_RECORD_BYTES = 4 * 2**30
"""The largest episode record (``episode_metrics=True``) an engine allocates: 4 GiB."""

TERM_CAP = 1e12
"""Each normalised reward term is capped here (far beyond any run inside the limits)."""


@njit
def _post_chunk(active, rec, done, keep, ep, pos, last_tau, has_prev, coef, chatter_l2,
                weights, terms, reward, sens, tick, dt, tkind, tparams, preview, scales, clip,
                obs):
    """After a kernel chunk: reward terms, episode record and observation of active arms.

    ``coef`` = (1/e_ref^2, 1/(TV_ref dt) or 1/dtau2_ref, 1/tau_ref^2); ``weights`` = (w_e,
    w_c, w_u). Arm i's rows ``rec[i, :done[i]]`` are copied to ``ep[i, pos[i]:]`` if ``keep``.
    """
    for i in range(active.shape[0]):
        if active[i]:
            _post_arm(i, rec, done, keep, ep, pos, last_tau, has_prev, coef, chatter_l2,
                      weights, terms, reward, sens, tick, dt, tkind, tparams, preview, scales,
                      clip, obs)


@njit_parallel
def _post_chunk_parallel(active, rec, done, keep, ep, pos, last_tau, has_prev, coef,
                         chatter_l2, weights, terms, reward, sens, tick, dt, tkind, tparams,
                         preview, scales, clip, obs):
    """As :func:`_post_chunk`, arms spread over numba's threads (arms are independent, so the
    results are the same bit for bit); used when the simulator runs in parallel."""
    for i in prange(active.shape[0]):
        if active[i]:
            _post_arm(i, rec, done, keep, ep, pos, last_tau, has_prev, coef, chatter_l2,
                      weights, terms, reward, sens, tick, dt, tkind, tparams, preview, scales,
                      clip, obs)


@njit
def _post_arm(i, rec, done, keep, ep, pos, last_tau, has_prev, coef, chatter_l2, weights,
              terms, reward, sens, tick, dt, tkind, tparams, preview, scales, clip, obs):
    """:func:`_post_chunk` for arm ``i`` (it writes only row ``i`` of every output)."""
    m = done[i]
    s_e = 0.0
    s_c = 0.0
    s_u = 0.0
    p = pos[i]
    t1 = last_tau[i, 0]
    t2 = last_tau[i, 1]
    hp = has_prev[i]
    for k in range(m):
        row = rec[i, k]
        e1 = row[L.RC_QD] - row[L.RC_Q]
        e2 = row[L.RC_QD + 1] - row[L.RC_Q + 1]
        s_e += e1 * e1 + e2 * e2
        u1 = row[L.RC_TAU]
        u2 = row[L.RC_TAU + 1]
        s_u += u1 * u1 + u2 * u2
        if hp:
            d1 = u1 - t1
            d2 = u2 - t2
            if chatter_l2:
                s_c += d1 * d1 + d2 * d2
            else:
                s_c += abs(d1) + abs(d2)
        hp = True
        t1 = u1
        t2 = u2
        if keep and p + k < ep.shape[1]:  # never past the record (the API ends first)
            dst = ep[i, p + k]
            for c in range(L.N_REC_COMPACT):
                dst[c] = row[c]
    pos[i] = p + m
    last_tau[i, 0] = t1
    last_tau[i, 1] = t2
    has_prev[i] = hp
    if m > 0:
        inv = 0.5 / m
        tr = min(TERM_CAP, s_e * inv * coef[0])
        ch = min(TERM_CAP, s_c * inv * coef[1])
        ef = min(TERM_CAP, s_u * inv * coef[2])
    else:
        tr = 0.0
        ch = 0.0
        ef = 0.0
    terms[i, 0] = -weights[0] * tr
    terms[i, 1] = -weights[1] * ch
    terms[i, 2] = -weights[2] * ef
    reward[i] = terms[i, 0] + terms[i, 1] + terms[i, 2]
    _observe(i, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs)


# --- the engine -------------------------------------------------------------------------------


class Engine:
    """N arms of one env configuration in one :class:`~twolink_gym.BatchSimulator`.

    Holds the per-arm episode state (control steps done, last torque, the episode's compact
    record for the metrics) and the outputs of the last chunk (``obs`` float32 (N, n_obs),
    ``reward`` (N,), ``terms`` (N, 3): the weighted track / chatter / effort parts of the
    reward). The env classes own the random generators, the action mapping and the API.
    """

    def __init__(self, cfg: EnvConfig, n_arms: int, parallel: bool | None = None) -> None:
        self.cfg = cfg
        self.n_arms = n = check_int("num_envs", n_arms, low=1)
        ctrl: KernelController = make_controller(cfg.controller, cfg.gains)  # type: ignore
        self.base_controller = ctrl
        traj0 = cfg.trajectory
        if isinstance(traj0, RandomSinusoid):
            traj0 = trajectory_for_seed(traj0, 0)  # replaced at every reset
        self.sim = sim = BatchSimulator(ctrl, cfg.scenario, traj0, n_arms=n, seeds=0,
                                        parallel=parallel)
        self.control_period = dt_c = sim.control_period
        n_ctrl = int(round(cfg.duration / dt_c))
        self.K = K = n_ctrl if cfg.decision_period is None else cfg.decision_period
        self.n_decisions = -(-n_ctrl // K)
        self.n_total = self.n_decisions * K  # the episode, rounded up to whole decisions
        limit = sim.torque_limit[0]
        if cfg.torque_scale is not None:
            tscale = np.broadcast_to(np.asarray(cfg.torque_scale, dtype=np.float64), (2,))
        else:
            tscale = np.where(np.isfinite(limit), limit, TORQUE_SCALE_UNLIMITED)
        self.torque_scale = np.array(tscale, dtype=np.float64)
        self.layout = observation_layout(cfg.preview, self.torque_scale)
        self._scales = np.array(self.layout.scales, dtype=np.float64)
        self._preview = np.array(cfg.preview, dtype=np.float64)
        self.obs = np.zeros((n, self.layout.size), dtype=np.float32)
        self.reward = np.zeros(n)
        self.terms = np.zeros((n, 3))
        self.pos = np.zeros(n, dtype=np.int64)
        self.last_tau = np.zeros((n, 2))
        self.has_prev = np.zeros(n, dtype=np.bool_)
        self.active = np.ones(n, dtype=np.bool_)
        keep = cfg.episode_metrics
        need = n * self.n_total * L.N_REC_COMPACT * 8
        if keep and need > MAX_RECORD_BYTES:
            raise ValueError(f"episode_metrics: the episode records of {n} arm(s) x "
                             f"{self.n_total} control steps would take {need / 2**30:.1f} GiB "
                             f"(more than {MAX_RECORD_BYTES / 2**30:g}); pass "
                             "episode_metrics=False, fewer arms or a shorter duration")
        self._keep = keep
        if keep and K == self.n_total:  # one chunk per episode: the kernel writes the record
            self.ep = np.empty((n, self.n_total, L.N_REC_COMPACT))
            self.rec = self.ep
            self._keep = False  # nothing to copy
        else:
            self.ep = (np.empty((n, self.n_total, L.N_REC_COMPACT)) if keep
                       else np.empty((1, 1, L.N_REC_COMPACT)))
            self.rec = np.empty((n, K, L.N_REC_COMPACT))
        self._t_grid = (np.arange(self.n_total) * sim.icfg[L.I_CTRL_TICKS]) * sim.fcfg[L.F_DT]
        rw, refs = cfg.reward_weights, cfg.reward_refs
        l2 = rw.chatter_norm == "l2"
        self._coef = np.array([1.0 / refs.error ** 2,
                               1.0 / refs.dtau_sq if l2 else 1.0 / (refs.tv_rate * dt_c),
                               1.0 / refs.torque ** 2])
        self._l2 = l2
        self._weights = np.array([rw.track, rw.chatter, rw.effort])
        self._dt = float(sim.fcfg[L.F_DT])
        if rw.divergence_penalty is not None:
            self.penalty = float(rw.divergence_penalty)
        else:
            bound = min(float(getattr(getattr(cfg.scenario, "limits", None), "max_error",
                                      math.pi)), math.pi)
            self.penalty = rw.track * (bound / refs.error) ** 2

    # --- episodes ------------------------------------------------------------------------------

    def reset_arms(self, idx: np.ndarray, seeds: Sequence[int],
                   trajectories: Sequence[Trajectory] | None, q0: Any = None,
                   dq0: Any = None) -> None:
        """New worlds for arms ``idx`` (scenario realised with ``seeds``), at rest at t = 0."""
        sim = self.sim
        arms = [int(i) for i in idx]
        sim.set_world(arms, seeds=[int(s) for s in seeds],
                      trajectories=None if trajectories is None else list(trajectories))
        sim.reset(q0, dq0, arms=arms)
        self.pos[idx] = 0
        self.last_tau[idx] = 0.0
        self.has_prev[idx] = False
        self.reward[idx] = 0.0
        self.terms[idx] = 0.0
        _observe_arms(np.asarray(idx, dtype=np.int64), sim.sens, sim.tick, self._dt, sim.tkind,
                      sim.tparams, self.last_tau, self._preview, self._scales, OBS_CLIP,
                      self.obs)

    def step(self) -> None:
        """One decision period (K control steps) for every arm; outputs for the active ones."""
        sim = self.sim
        _, done = sim.step(self.K, record="compact", out=self.rec)
        post = _post_chunk_parallel if sim.parallel else _post_chunk
        post(self.active, self.rec, done, self._keep, self.ep, self.pos, self.last_tau,
             self.has_prev, self._coef, self._l2, self._weights, self.terms, self.reward,
             sim.sens, sim.tick, self._dt, sim.tkind, sim.tparams, self._preview, self._scales,
             OBS_CLIP, self.obs)

    def penalty_for(self, i: int) -> float:
        """The divergence penalty of arm ``i`` now: P * (control steps left) / K."""
        return self.penalty * (self.n_total - int(self.pos[i])) / self.K

    def metrics(self, i: int) -> dict[str, Any]:
        """Arm ``i``'s episode metrics, as ``Rollout.metrics`` of the same run."""
        if not self.cfg.episode_metrics:
            raise ValueError("episode_metrics is False: the episode record is not kept")
        n = int(self.pos[i])
        r = self.ep[i, :n]
        sim = self.sim
        return _metrics_or_inf(self._t_grid[:n], r[:, L.RC_Q:L.RC_Q + 2],
                               r[:, L.RC_QD:L.RC_QD + 2], r[:, L.RC_TAU:L.RC_TAU + 2],
                               sim.torque_limit[i], 0.0, bool(sim.status[i] != L.STATUS_OK))

    def record(self, i: int) -> dict[str, np.ndarray]:
        """Arm ``i``'s episode so far: ``t``, true ``q``, ``q_des``, applied ``tau`` ((n, 2))."""
        if not self.cfg.episode_metrics:
            raise ValueError("episode_metrics is False: the episode record is not kept")
        n = int(self.pos[i])
        r = self.ep[i, :n]
        return {"t": self._t_grid[:n].copy(), "q": r[:, L.RC_Q:L.RC_Q + 2].copy(),
                "q_des": r[:, L.RC_QD:L.RC_QD + 2].copy(),
                "tau": r[:, L.RC_TAU:L.RC_TAU + 2].copy()}
