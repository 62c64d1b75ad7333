"""The batched engine under every env: N arms, one kernel call per decision step.

Every env of :mod:`twolink_gym.envs` -- single or vector, gains, residual or torque action --
runs through one :class:`Engine`: N arms in one :class:`~twolink_gym.BatchSimulator`, stepped
one decision period (K control steps) per call of the compiled kernel, followed by one compiled
pass (:meth:`Engine.post_chunk`) that turns the chunk's record into the reward terms
(:mod:`twolink_gym.envs.reward`) and the next observation
(:mod:`twolink_gym.envs.observation`), in place. A single env is the engine with N = 1, so a
vector env and N single envs are equal by construction (and by test).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import layout as L
from ..controllers import KernelController, make_controller
from ..errors import InputError
from ..jit import njit, njit_parallel, prange
from ..rollout import BatchSimulator, metrics_or_inf
from ..trajectories import RandomSinusoid, Trajectory
from ..validation import check_int
from .config import EnvConfig, trajectory_for_seed
from .observation import (
    OBS_CLIP,
    TORQUE_SCALE_UNLIMITED,
    observation_layout,
    observe_arm,
    observe_arms,
)
from .reward import TERM_CAP, divergence_penalty, reward_coefficients

__all__ = ["Engine", "MAX_RECORD_BYTES"]

MAX_RECORD_BYTES = 4 * 2**30
"""The largest episode record (``episode_metrics=True``) an engine allocates: 4 GiB."""


# --- the compiled per-chunk pass --------------------------------------------------------------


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
    """:func:`_post_chunk` for arm ``i`` (it writes only row ``i`` of every output): the sums
    of the reward (:mod:`twolink_gym.envs.reward`'s equation) over its ``done[i]`` rows."""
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
    observe_arm(i, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs)


# --- the engine -------------------------------------------------------------------------------


class Engine:
    """N arms of one env configuration in one :class:`~twolink_gym.BatchSimulator`.

    Holds the per-arm episode state (control steps done ``pos``, last torque ``last_tau``
    [N m], the episode's compact record ``ep`` for the metrics) and the outputs of the last
    chunk (``obs`` float32 (N, n_obs), ``reward`` (N,), ``terms`` (N, 3): the weighted track /
    chatter / effort parts of the reward; ``done`` (N,): the control steps each arm took in
    it). ``dt`` is the plant step [s] (an arm's time is ``sim.tick * dt``), ``control_period``
    the control step [s], ``K`` the control steps per decision. The env classes own the
    random generators, the action mapping and the API.
    """

    def __init__(self, cfg: EnvConfig, n_arms: int, parallel: bool | None = None) -> None:
        self.cfg = cfg
        self.n_arms = n = check_int("num_envs", n_arms, low=1)
        ctrl = make_controller(cfg.controller, cfg.gains)
        if not isinstance(ctrl, KernelController):  # make_controller of a name never fails it
            raise TypeError(f"controller {cfg.controller!r} is not a compiled controller")
        self.base_controller: KernelController = ctrl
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
        self.done = np.zeros(n, dtype=np.int64)
        keep = cfg.episode_metrics
        need = n * self.n_total * L.N_REC_COMPACT * 8
        if keep and need > MAX_RECORD_BYTES:
            raise InputError(f"episode_metrics: the episode records of {n} arm(s) x "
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
        self._coef, self._l2, self._weights = reward_coefficients(rw, refs, dt_c)
        self.dt = float(sim.fcfg[L.F_DT])
        self.penalty = divergence_penalty(rw, refs, cfg.scenario)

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
        observe_arms(np.asarray(idx, dtype=np.int64), sim.sens, sim.tick, self.dt, sim.tkind,
                     sim.tparams, self.last_tau, self._preview, self._scales, OBS_CLIP,
                     self.obs)

    def step(self) -> None:
        """One decision period (K control steps) for every arm; outputs for the active ones."""
        _, self.done = self.sim.step(self.K, record="compact", out=self.rec)
        self.post_chunk()

    def post_chunk(self) -> None:
        """The compiled pass after a chunk (:meth:`step` runs it): for every active arm, the
        reward terms of the ``done`` rows of the chunk's record (advancing ``pos``,
        ``last_tau`` and the episode record) and the observation of the simulator's state.

        Public for profiling (``benchmarks/bench_envs.py --breakdown``); called again
        without a new chunk, it counts the chunk's rows a second time.
        """
        sim = self.sim
        post = _post_chunk_parallel if sim.parallel else _post_chunk
        post(self.active, self.rec, self.done, self._keep, self.ep, self.pos, self.last_tau,
             self.has_prev, self._coef, self._l2, self._weights, self.terms, self.reward,
             sim.sens, sim.tick, self.dt, sim.tkind, sim.tparams, self._preview, self._scales,
             OBS_CLIP, self.obs)

    def penalty_for(self, i: int) -> float:
        """The divergence penalty of arm ``i`` now: P * (control steps left) / K."""
        return self.penalty * (self.n_total - int(self.pos[i])) / self.K

    def metrics(self, i: int) -> dict[str, Any]:
        """Arm ``i``'s episode metrics, as ``Rollout.metrics`` of the same run."""
        if not self.cfg.episode_metrics:
            raise InputError("episode_metrics is False: the episode record is not kept")
        n = int(self.pos[i])
        r = self.ep[i, :n]
        sim = self.sim
        return metrics_or_inf(self._t_grid[:n], r[:, L.RC_Q:L.RC_Q + 2],
                              r[:, L.RC_QD:L.RC_QD + 2], r[:, L.RC_TAU:L.RC_TAU + 2],
                              sim.torque_limit[i], 0.0, bool(sim.status[i] != L.STATUS_OK))

    def record(self, i: int) -> dict[str, np.ndarray]:
        """Arm ``i``'s episode so far: ``t``, true ``q``, ``q_des``, applied ``tau`` ((n, 2))."""
        if not self.cfg.episode_metrics:
            raise InputError("episode_metrics is False: the episode record is not kept")
        n = int(self.pos[i])
        r = self.ep[i, :n]
        return {"t": self._t_grid[:n].copy(), "q": r[:, L.RC_Q:L.RC_Q + 2].copy(),
                "q_des": r[:, L.RC_QD:L.RC_QD + 2].copy(),
                "tau": r[:, L.RC_TAU:L.RC_TAU + 2].copy()}
