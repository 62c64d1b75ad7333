"""``twolink_gym/Gains-v0``: the action picks the controller's gains (NCSMC by default)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from ..controllers import CONTROLLERS
from ..errors import InputError
from ..jit import njit
from ..params import GainSet
from ._base import ActionMap, TwoLinkEnv
from .config import EnvConfig
from .engine import Engine
from .gain_ranges import GainRange, gain_ranges

__all__ = ["GainsAction", "GainsEnv", "GainsMethods"]


@njit
def _gain_values(a, center, factor, shared):
    """``c * r**a`` for actions ``a`` (n, d): entry (2 k + j) per joint, k shared. (n, d)."""
    out = np.empty(a.shape)
    for i in range(a.shape[0]):
        for m in range(a.shape[1]):
            k = m if shared else m // 2
            out[i, m] = center[k] * factor[k] ** a[i, m]
    return out


@njit
def _apply_gains(a, center, factor, slots, shared, cparams):
    """``cparams[i, 2 s + j]`` = the gain of arm i, tuned gain k (kernel slot s), joint j."""
    g = _gain_values(a, center, factor, shared)
    for i in range(a.shape[0]):
        for k in range(slots.shape[0]):
            s2 = 2 * slots[k]
            if shared:
                cparams[i, s2] = g[i, k]
                cparams[i, s2 + 1] = g[i, k]
            else:
                cparams[i, s2] = g[i, 2 * k]
                cparams[i, s2 + 1] = g[i, 2 * k + 1]


class GainsAction(ActionMap):
    """Gains from [-1, 1]^d: ``g = c * r**a`` per tuned gain (:mod:`.gain_ranges`).

    Per joint (``shared=False``) the action is ``[g1_j1, g1_j2, g2_j1, g2_j2, ...]`` in the
    order of :data:`~twolink_gym.envs.gain_ranges.TUNED_GAINS`; shared, one entry per gain.
    """

    def __init__(self, controller: str, shared: bool, overrides: Any = None) -> None:
        self.controller = controller
        self.shared = shared
        self.ranges: tuple[GainRange, ...] = gain_ranges(controller, overrides)
        gt = CONTROLLERS[controller].gains_type
        if gt is None:  # EnvConfig.build refuses those for the gains env
            raise InputError(f"controller {controller!r} has no gains to tune")
        self.gains_type: type[GainSet] = gt
        names = self.gains_type.names()
        slots = np.array([names.index(r.name) for r in self.ranges], dtype=np.int64)
        ng = len(self.ranges)
        super().__init__(ng if shared else 2 * ng)
        self._center = np.array([r.center for r in self.ranges])
        self._factor = np.array([r.factor for r in self.ranges])
        self._slots = slots  # kernel slot s of joint j is cparams[2 s + j]
        rep = 1 if shared else 2
        self._c, self._r = np.repeat(self._center, rep), np.repeat(self._factor, rep)
        self.default = self.gains_type()

    def values(self, a: np.ndarray) -> np.ndarray:
        """Gain values of actions ``a`` (n, d): ``c * r**a``, shape (n, d) (the same compiled
        code as :meth:`apply`, so a gain set and the kernel agree to the bit)."""
        return _gain_values(np.atleast_2d(a), self._center, self._factor, self.shared)

    def apply(self, engine: Engine, a: np.ndarray) -> None:
        _apply_gains(a, self._center, self._factor, self._slots, self.shared,
                     engine.sim.cparams)

    def to_gains(self, a: np.ndarray) -> GainSet:
        """The gain set of one checked action (d,)."""
        g = self.values(a)[0]
        out: dict[str, Any] = {}
        for k, r in enumerate(self.ranges):
            if self.shared or g[2 * k] == g[2 * k + 1]:  # one value: a scalar gain
                out[r.name] = float(g[k] if self.shared else g[2 * k])
            else:
                out[r.name] = (float(g[2 * k]), float(g[2 * k + 1]))
        return self.default.replace(**out)

    def from_gains(self, gains: GainSet) -> np.ndarray:
        """The action (d,) float64 of ``gains``; ValueError outside the ranges."""
        if not isinstance(gains, self.gains_type):
            raise InputError(f"gains must be a {self.gains_type.__name__} for controller "
                             f"{self.controller!r}, got {type(gains).__name__}")
        vals: list[float] = []
        for r in self.ranges:
            v = gains.per_joint(r.name)
            if self.shared:
                if v[0] != v[1]:
                    raise InputError(f"gains.{r.name}: shared_gains=True needs the same value on "
                                     f"both joints, got {tuple(v)}")
                v = v[:1]
            lo, hi = r.low, r.high
            for x in v:
                if not (lo * (1 - 1e-12) <= x <= hi * (1 + 1e-12)):
                    raise InputError(f"gains.{r.name} must lie in this env's range "
                                     f"[{lo:g}, {hi:g}], got {x:g}")
            vals.extend(v)
        arr = np.array(vals)
        c = self._c
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(self._r > 1.0, np.log(arr / c) / np.log(self._r), 0.0)
        return np.clip(a, -1.0, 1.0)


class GainsMethods:
    """Gains-v0's conversions, shared by the single and the vector env."""

    _amap: ActionMap

    @property
    def _gains_map(self) -> GainsAction:
        return cast(GainsAction, self._amap)  # the gains envs' action map is a GainsAction

    @property
    def gain_ranges(self) -> tuple[GainRange, ...]:
        """The tuned gains' ranges, in action order."""
        return self._gains_map.ranges

    def gains_from_action(self, action: Any) -> GainSet:
        """The gain set one action (in the single action space) selects."""
        amap = self._gains_map
        return amap.to_gains(amap.check(action)[0])

    def action_from_gains(self, gains: GainSet) -> np.ndarray:
        """The action (float64, shape of the single action space) selecting ``gains``."""
        return self._gains_map.from_gains(gains)

    @property
    def base_gains(self) -> GainSet:
        """The gains of action zero: the centres of the ranges (the paper's gains unless
        ``gain_ranges`` moves them)."""
        return self.gains_from_action(np.zeros(self._gains_map.dim))


class GainsEnv(GainsMethods, TwoLinkEnv):
    r"""## Description

    The 2-DoF arm of Rahmani & Swapnil (Appendix A) with its actuators and filtered Hall sensing
    (the ``paper`` scenario by default) tracks a reference under NCSMC (Eq. 21-22). The action
    picks the controller's gains, held for one decision period: an optimiser or an agent tunes
    k1, k2, Kr, mu1, mu2 to reduce tracking error and torque chattering. The physics, sensing
    and timing are the simulator's one compiled kernel (``BatchSimulator``).

    ## Action Space

    ``Box(-1, 1, (10,), float32)`` (``shared_gains=True``: ``(5,)``), mapped log-uniformly onto
    ranges centred on the paper's gains, ``g = c * r**a`` (:mod:`twolink_gym.envs.gain_ranges`
    says why each range):

    | Num (per joint) | Num (shared) | gain | range (c / r .. c * r) | unit |
    |---|---|---|---|---|
    | 0, 1 | 0 | k1 (Eq. 6), joint 1, 2 | 58 .. 5800 (c = 580) | 1/s^2 |
    | 2, 3 | 1 | k2 (Eq. 6) | 5 .. 500 (c = 50) | 1/s |
    | 4, 5 | 2 | Kr (Eq. 11) | 5 .. 180 (c = 30) | rad/s^2 |
    | 6, 7 | 3 | mu1 (Eq. 22) | 4 .. 400 (c = 40) | 1/s^2 |
    | 8, 9 | 4 | mu2 (Eq. 22) | 13.3 .. 120 (c = 40) | 1/s |

    Action 0 is the paper's gains exactly. ``controller="nsmc"`` (k1, k2, Kr), ``"smc"``,
    ``"blsmc"``, ``"sta"`` or ``"pd"`` tunes that controller's gains on their own ranges
    (``GAIN_RANGE_FACTORS``). ``env.unwrapped.gains_from_action(a)`` and
    ``action_from_gains(gains)`` convert, exact inverses inside the ranges.

    ## Observation Space

    ``Box(-100, 100, (20,), float32)``; value / scale, clipped (``env.unwrapped.
    observation_layout`` gives names and scales; the preview adds 2 entries per time):

    | Num | Observation | Scale |
    |---|---|---|
    | 0-1 | measured angles q1, q2 (Hall; what the controller reads) | pi rad |
    | 2-3 | measured velocities (filtered backward difference) | 2 rad/s |
    | 4-5 | errors on the measured angles, q_d - q_meas | 0.1 rad |
    | 6-7 | velocity errors, dq_d - dq_meas | 1 rad/s |
    | 8-9 | desired angles q_d(t) | pi rad |
    | 10-11 | desired velocities | 2 rad/s |
    | 12-13 | desired accelerations | 5 rad/s^2 |
    | 14-17 | preview q_d(t + 50 ms) - q_d(t), q_d(t + 100 ms) - q_d(t) | 0.1 rad |
    | 18-19 | torque applied over the last control step (0 at reset) | torque limit (40 N m) |

    The true state is never observed.

    ## Rewards

    ``r = -(w_e E + w_c C + w_u U)`` over the decision period's control steps, with E the mean
    squared true tracking error / e_ref^2, C the torque's total variation per second / TV_ref
    (its episode sum per second is the ``tv_rate`` metric; ``chatter_norm="l2"``: squared
    changes), U the mean squared torque / tau_ref^2. The references are NCSMC with the paper's
    gains on the scenario (``REWARD_REFS``; on ``paper``: e_ref = 0.0441 rad, TV_ref = 414
    N m/s, tau_ref = 10.4 N m), so at that baseline each term averages 1; default weights
    (1, 1, 0.25). ``info`` has the parts ``r_track``, ``r_chatter``, ``r_effort``, ``r_penalty``
    (they sum to the reward) at every step.

    ## Starting State

    On the reference: q = q_d(0), dq = dq_d(0) (``simulate``'s default; ``q0``/``dq0`` options),
    controller integrators at zero. ``reset`` draws an integer scenario seed from ``np_random``
    and realises the scenario with it (``info["scenario_seed"]``; on ``uncertain`` that draws
    the mismatch, payload and disturbance); ``options={"scenario_seed": k}`` gives exactly the
    world of ``simulate(..., seed=k)``. A random trajectory family is drawn from the same seed.

    ## Episode End

    1. Termination: the simulator loses the arm (tracking error beyond ``Scenario.limits.
       max_error`` = pi rad, a joint faster than ``max_speed`` = 10.5 rad/s, or a non-finite
       state); the reward then also carries ``-P * (control steps left) / K``, P the tracking
       cost at the error bound, so diverging never pays; ``info["diverged_reason"]``.
    2. Truncation: ``duration`` (10 s) is over: 500 steps at the default decision period.

    The last step's ``info["metrics"]`` is the episode's ``Rollout.metrics`` (same keys and
    values as ``simulate``).

    ## Arguments

    ``gym.make("twolink_gym/Gains-v0", **kwargs)``:

    | argument | default | meaning |
    |---|---|---|
    | ``controller`` | ``"ncsmc"`` | compiled controller whose gains the action sets |
    | ``shared_gains`` | False | one value per gain for both joints (5 entries for NCSMC) |
    | ``gain_ranges`` | None | ``{gain: (low, high)}`` replacing a default range |
    | ``decision_period`` | 16 | control steps per action (20 ms); None: one action per episode |
    | ``scenario`` | ``"paper"`` | name, ``.toml`` path, ``Scenario`` or table |
    | ``trajectory`` | None (sinusoid) | name, ``Trajectory``, ``"random"``, ``RandomSinusoid`` |
    | ``duration`` | 10.0 | episode length [s] (rounded up to whole decision periods) |
    | ``q0``, ``dq0`` | None | initial state [rad, rad/s] (default: on the reference) |
    | ``reward_weights`` | ``RewardWeights()`` | weights, ``chatter_norm``, ``divergence_penalty`` |
    | ``reward_refs`` | by scenario name | ``RewardRefs`` normalising the terms |
    | ``preview`` | (0.05, 0.1) | reference preview times [s] |
    | ``episode_metrics`` | True | keep the episode record for ``info["metrics"]`` |
    | ``render_mode`` | None | ``"rgb_array"`` or ``"human"`` |

    An unknown argument or a bad value raises ``ValueError`` naming it; so does an action that
    is NaN or outside the space. ``decision_period=None`` makes a one-step episode, the form a
    black-box optimiser uses::

        env = gym.make("twolink_gym/Gains-v0", decision_period=None)
        env.reset(seed=0)
        a = env.unwrapped.action_from_gains(twolink_gym.Gains(mu2=60.0))
        _, reward, _, _, info = env.step(a)     # info["metrics"]: simulate()'s metrics

    ## Example

    Make the env, set NCSMC's gains for the first 20 ms, read the reward:

        >>> import gymnasium as gym
        >>> import twolink_gym
        >>> env = gym.make("twolink_gym/Gains-v0", duration=2.0)
        >>> obs, info = env.reset(seed=0)
        >>> env.action_space.shape, obs.shape
        ((10,), (20,))
        >>> a = env.unwrapped.action_from_gains(twolink_gym.Gains(mu2=60.0))
        >>> a.round(3).tolist()                      # mu2 = 40 * 3**a on both joints
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.369, 0.369]
        >>> obs, reward, terminated, truncated, info = env.step(a)
        >>> round(float(reward), 2), terminated, truncated, round(info["t"], 3)
        (-23.83, False, False, 0.02)
        >>> round(info["r_chatter"], 2)              # chattering dominates the first 20 ms
        -23.46

    ## Version History

    - v0: initial version.
    """

    kind = "gains"

    @classmethod
    def make_action_map(cls, cfg: EnvConfig, engine: Engine) -> ActionMap:
        return GainsAction(cfg.controller, cfg.shared_gains, cfg.gain_ranges)
