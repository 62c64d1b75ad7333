"""The envs' settings: :class:`EnvConfig`, the validated keyword arguments of ``gym.make``.

Every env class builds one with :meth:`EnvConfig.build` (unknown keywords and bad values raise
``ValueError`` naming them) and gives it to its :class:`~twolink_gym.envs.engine.Engine`;
:meth:`EnvConfig.to_dict` turns it back into keyword arguments the same env accepts (stored
next to a trained agent). The random trajectory family's draw for an episode is
:func:`trajectory_for_seed`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import CONTROLLERS
from ..errors import InputError
from ..metrics import min_samples
from ..params import GainSet
from ..scenarios import Scenario, get_scenario
from ..trajectories import RandomSinusoid, Trajectory, make_trajectory, trajectory_from_dict
from ..validation import check_choice, check_finite_array, check_int, check_per_joint, check_real
from .reward import REWARD_REFS, RewardRefs, RewardWeights

__all__ = ["EnvConfig", "trajectory_option", "trajectory_for_seed"]

_TRAJ_STREAM = 0x7472616A  # "traj": the random trajectory's stream, next to the scenario seed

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
            raise InputError(f"unknown keyword argument(s) {unknown} for the {kind} env; "
                             f"allowed: {sorted(allowed)}")
        o = dict(options)
        spec = o.get("scenario", "paper")
        if isinstance(spec, Mapping):
            scen = Scenario.from_dict(dict(spec))
        else:
            if not isinstance(spec, (str, Path, Scenario)):
                raise InputError(f"scenario must be a name, a .toml path, a Scenario or a "
                                 f"table, got {type(spec).__name__}")
            scen = get_scenario(spec)
        traj = trajectory_option("trajectory", o.get("trajectory"))
        duration = check_real("duration", o.get("duration", 10.0), low=0.0, low_open=True)
        period = scen.control_period
        n_min = min_samples(period)
        if int(round(duration / period)) < n_min:
            raise InputError(f"duration must cover at least {n_min} control periods "
                             f"({n_min * period:g} s) for the metrics, got {duration!r}")
        dp = o.get("decision_period", _DEFAULT_PERIOD[kind])
        dp = None if dp is None else check_int("decision_period", dp, low=1)
        q0 = None if o.get("q0") is None else check_finite_array("q0", o["q0"], (2,))
        dq0 = None if o.get("dq0") is None else check_finite_array("dq0", o["dq0"], (2,))
        for nm, v in (("q0", q0), ("dq0", dq0)):
            if v is not None and v.shape != (2,):
                raise InputError(f"{nm} must have shape (2,), got {v.shape}")
        rw = o.get("reward_weights", RewardWeights())
        if isinstance(rw, Mapping):
            rw = _from_mapping(RewardWeights, "reward_weights", rw)
        if not isinstance(rw, RewardWeights):
            raise InputError(f"reward_weights must be a RewardWeights or a dict, got "
                             f"{type(rw).__name__}")
        refs = o.get("reward_refs")
        if refs is None:
            refs = REWARD_REFS.get(scen.name, REWARD_REFS["paper"])
        elif isinstance(refs, Mapping):
            refs = _from_mapping(RewardRefs, "reward_refs", refs)
        if not isinstance(refs, RewardRefs):
            raise InputError(f"reward_refs must be a RewardRefs or a dict, got "
                             f"{type(refs).__name__}")
        preview = o.get("preview", (0.05, 0.1))
        if isinstance(preview, (str, bytes)) or not isinstance(preview, (Sequence, np.ndarray)):
            raise InputError(f"preview must be a sequence of times in (0, 1] s, got {preview!r}")
        preview = tuple(check_real(f"preview[{i}]", p, low=0.0, high=1.0, low_open=True)
                        for i, p in enumerate(preview))
        em = o.get("episode_metrics", True)
        if not isinstance(em, (bool, np.bool_)):
            raise InputError(f"episode_metrics must be True or False, got {em!r}")
        ctrl = o.get("controller", "passive" if kind == "torque" else "ncsmc")
        if kind != "torque":
            ctrl = check_choice("controller", ctrl, tuple(CONTROLLERS))
        gains = None
        if kind == "residual":
            gains = _gains_option(ctrl, o.get("gains"))
        elif kind == "gains" and CONTROLLERS[ctrl].gains_type is None:
            raise InputError(f"controller must be one with gains for the gains env, one of "
                             f"{sorted(c for c, k in CONTROLLERS.items() if k.gains_type)}, "
                             f"got {ctrl!r}")
        shared = o.get("shared_gains", False)
        if not isinstance(shared, (bool, np.bool_)):
            raise InputError(f"shared_gains must be True or False, got {shared!r}")
        scale = check_real("residual_scale", o.get("residual_scale", 5.0), low=0.0,
                           low_open=True)
        fhz = o.get("action_filter_hz")
        if fhz is not None:
            fhz = check_real("action_filter_hz", fhz, low=0.0, low_open=True)
        tsc = o.get("torque_scale")
        if tsc is not None:
            pair = check_per_joint("torque_scale", tsc, low=0.0, low_open=True)
            tsc = pair if np.ndim(tsc) else pair[0]
        gr = o.get("gain_ranges")
        if gr is not None and not isinstance(gr, Mapping):
            raise InputError(f"gain_ranges must be a dict {{gain name: (low, high)}}, got "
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
        raise InputError(f"{name}: unknown key(s) {bad}; allowed: {allowed}")
    return cls(**data)


def trajectory_option(name: str, spec: Any) -> Trajectory | RandomSinusoid:
    """A trajectory option: None (the default sinusoid), a name, ``"random"`` (the default
    :class:`RandomSinusoid` family), a Trajectory, a RandomSinusoid, or a table (``to_dict``).

    A bad one raises ``ValueError`` naming the option ``name`` (e.g. ``"trajectory"``).
    """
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
            raise InputError(msg if msg.startswith(name) else f"{name}: {msg}") from None
    if spec is None or isinstance(spec, (str, Trajectory)):
        try:
            return make_trajectory(spec)
        except ValueError as exc:
            raise InputError(f"{name}: {exc} (or {RandomSinusoid.name!r} for the random "
                             "family)") from None
    raise InputError(f"{name} must be a name, a Trajectory, a RandomSinusoid or a table, got "
                     f"{type(spec).__name__}")


def _gains_option(controller: str, gains: Any) -> GainSet | None:
    gt = CONTROLLERS[controller].gains_type
    if gains is None:
        return None if gt is None else gt()
    if gt is None:
        raise InputError(f"gains: controller {controller!r} takes no gains")
    if isinstance(gains, (str, Path)):
        return gt.load(gains)
    if isinstance(gains, Mapping):
        return gt.from_dict(dict(gains))
    if not isinstance(gains, gt):
        raise InputError(f"gains for controller {controller!r} must be a {gt.__name__}, a dict "
                         f"or a gains file path, got {type(gains).__name__}")
    return gains


def trajectory_for_seed(family: RandomSinusoid, scenario_seed: int) -> Trajectory:
    """The random family's draw for an episode: a function of its scenario seed alone."""
    return family.sample(np.random.default_rng([_TRAJ_STREAM, int(scenario_seed)]))
