"""Rollouts: ``simulate`` for one arm, :class:`BatchSimulator` for many, ``evaluate`` for tuners.

All three drive the one compiled kernel (:mod:`twolink_gym._kernel`), so every caller --
the paper comparison, a Gymnasium env, an Optuna sweep -- sees the same physics, sensing and
timing. :class:`BatchSimulator` is the layer the envs and tuners build on: N arms, each with
its own realised scenario, controller gains, trajectory and injected residual torque, stepped
in chunks of K control steps from a saved state.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _kernel as K
from . import layout as L
from .controllers import Controller, KernelController, PythonController, make_controller
from .effects import stream_key
from .errors import InputError
from .metrics import METRIC_KEYS, compute_metrics, min_samples
from .params import GainSet
from .scenarios import Scenario, get_scenario
from .trajectories import Trajectory, make_trajectory
from .validation import check_finite_array, check_int, check_real, check_seed

__all__ = ["BatchSimulator", "Rollout", "simulate", "evaluate", "EvaluationResult",
           "STATUS_REASONS", "metrics_or_inf", "n_control_steps", "check_t_start"]

STATUS_REASONS: dict[int, str] = {
    L.STATUS_DIVERGED: "the state, or the controller's torque command or state, became "
                       "non-finite, or the state blew up (|q| >= 1e4 rad or |dq| >= 1e3 rad/s)",
    L.STATUS_LOST_TRACKING: "tracking error beyond the scenario's limits.max_error",
    L.STATUS_OVERSPEED: "joint speed beyond the scenario's limits.max_speed",
}
"""Why an arm stopped, by its status code (``BatchSimulator.status``; 0 means running)."""


def per_arm(name: str, value: Any, n: int) -> list[Any]:
    """``value`` for each of ``n`` arms: a list or tuple of ``n`` items as it is, anything else
    repeated (``ValueError`` naming ``name`` for a list of another length)."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise InputError(f"{name} must be one item or a list of n_arms={n}, got "
                             f"{len(value)}")
        return list(value)
    return [value] * n


def _seed_list(seeds: Any, n: int) -> list[int | None]:
    """One checked seed per arm (``check_seed``: integers in [0, 2**63) or None)."""
    if isinstance(seeds, np.ndarray):
        seeds = seeds.tolist()
    if isinstance(seeds, (list, tuple)):
        return [check_seed(f"seeds[{i}]", s) for i, s in enumerate(per_arm("seeds", seeds, n))]
    return [check_seed("seeds", seeds)] * n


World = tuple[Scenario, np.ndarray, tuple[np.ndarray, np.ndarray]]
"""A realised scenario, its kernel row and its kernel configuration ``(fcfg, icfg)``."""


def _realized(scenario: Scenario, seed: Any) -> World:
    world = scenario.realize(seed)
    row = world.plant_row()
    fcfg, icfg = world.kernel_config()
    for a in (row, fcfg, icfg):
        a.flags.writeable = False
    return world, row, (fcfg, icfg)


@functools.lru_cache(maxsize=16384)
def _cached_world(scenario: Scenario, seed: int) -> World:
    return _realized(scenario, seed)


def _world(scenario: Scenario, seed: Any) -> World:
    """``scenario.realize(seed)``, its kernel row and configuration (read-only arrays);
    worlds of integer seeds are kept.

    A realised world is a pure function of (scenario, seed) and scenarios are frozen, so the
    tuners' ensembles -- the same worlds in every batch -- are drawn once per process instead
    of once per ``evaluate`` call (about 0.6 ms a world). Fresh-entropy seeds (None) and
    unhashable scenarios are not kept.
    """
    if isinstance(seed, (int, np.integer)):
        try:
            return _cached_world(scenario, int(seed))
        except TypeError:  # an unhashable field
            pass
    return _realized(scenario, seed)


def _fx_width(rows: Sequence[np.ndarray], icfg: np.ndarray) -> int:
    """Columns of the kernel's per-arm effects array for plant rows ``rows``: the key, the
    lag and response states, and a ring of (delay // control ticks + 2) commands."""
    d = max(int(r[L.P_DELAY]) for r in rows) // int(icfg[L.I_CTRL_TICKS])
    return L.FX_RING + 2 * (d + 2)


def _set_keys(fx: np.ndarray, idx: Sequence[int] | np.ndarray,
              seeds: Sequence[int | None]) -> None:
    """Each arm's noise stream key from its world's seed (fresh entropy for None)."""
    for i, sd in zip(idx, seeds, strict=True):
        k = int(np.random.SeedSequence().generate_state(1, np.uint64)[0]) if sd is None else sd
        fx[i, L.FX_KEY:L.FX_KEY + 2] = stream_key(k)


def _each_once(items: list[Any], build: Callable[[Any], Any]) -> list[Any]:
    """``[build(x) for x in items]``, calling ``build`` once per distinct object (by
    identity): a batch of N arms usually repeats one controller, scenario or trajectory."""
    done: dict[int, Any] = {}
    out = []
    for x in items:
        key = id(x)
        if key not in done:
            done[key] = build(x)
        out.append(done[key])
    return out


class BatchSimulator:
    """N independent arms stepped together through the compiled kernel.

    Parameters
    ----------
    controllers
        One :class:`~twolink_gym.controllers.KernelController` (or name) for every arm, or a
        list of N (types may be mixed: the kernel dispatches per arm).
    scenarios
        One scenario (name, path or :class:`Scenario`) or a list of N. Each is realised with
        its seed (``seeds``). Timing and sensing must agree across arms (they are shared).
    trajectories
        One trajectory (name, object or None for the default sinusoid) or a list of N.
    n_arms
        Number of arms when every argument above is a single item.
    seeds
        The seed each arm's scenario is realised with: one for all arms, or a list of N; each an
        integer in [0, 2**63) (or None: fresh entropy, not reproducible).
    parallel
        Spread arms over numba's threads (default: when there are more than 4 arms).

    Examples

    >>> import numpy as np
    >>> import twolink_gym as tg
    >>> sim = tg.BatchSimulator("ncsmc", "uncertain", n_arms=4, seeds=[0, 1, 2, 3])
    >>> rec, done = sim.step(16)                 # a chunk of 16 control steps (20 ms)
    >>> rec.shape, done.tolist()                 # (arms, steps, fields R_* of layout)
    ((4, 16, 19), [16, 16, 16, 16])
    >>> sim.set_residual(np.full((4, 2), 0.5))   # 0.5 N m more on every joint from now on
    >>> rec, done = sim.step(16, record="compact")
    >>> rec.shape, sim.time.round(3).tolist(), sim.diverged.tolist()
    ((4, 16, 6), [0.04, 0.04, 0.04, 0.04], [False, False, False, False])
    """

    def __init__(
        self,
        controllers: Any = "ncsmc",
        scenarios: Any = "paper",
        trajectories: Any = None,
        *,
        n_arms: int | None = None,
        seeds: int | Sequence[int] | None = 0,
        parallel: bool | None = None,
    ) -> None:
        lens = [len(v) for v in (controllers, scenarios, trajectories, seeds)
                if isinstance(v, (list, tuple))]
        n = n_arms if n_arms is not None else (lens[0] if lens else 1)
        n = check_int("n_arms", n, low=1)
        self.n_arms = n
        made = _each_once(per_arm("controllers", controllers, n), make_controller)
        ctrl = [c for c in made if isinstance(c, KernelController)]
        if len(ctrl) != len(made):
            raise InputError("BatchSimulator runs compiled controllers only; use simulate() "
                             "for a PythonController")
        seed_list = _seed_list(seeds, n)
        self.base_scenarios: list[Scenario] = _each_once(per_arm("scenarios", scenarios, n),
                                                         get_scenario)
        worlds = [_world(s, sd) for s, sd in zip(self.base_scenarios, seed_list, strict=True)]
        scen = [w for w, _, _ in worlds]
        traj = _each_once(per_arm("trajectories", trajectories, n), make_trajectory)
        self.controllers: list[KernelController] = ctrl
        self.scenarios: list[Scenario] = scen
        self.trajectories: list[Trajectory] = traj
        first = worlds[0][2]
        self.fcfg, self.icfg = first[0].copy(), first[1].copy()
        for _, _, cfg in worlds[1:]:
            if cfg is not first and not (np.array_equal(cfg[0], self.fcfg)
                                         and np.array_equal(cfg[1], self.icfg)):
                raise InputError("scenarios: all arms of one batch must share timing and "
                                 "sensing settings")
        self.plant = np.stack([row for _, row, _ in worlds])
        # each arm's controller model: its controller's own, else its world's [model] (or the
        # paper's nominal arm), packed once per distinct (controller, world) pair
        packed: dict[tuple[int, int], np.ndarray] = {}
        for c, w in zip(ctrl, scen, strict=True):
            if (id(c), id(w)) not in packed:
                packed[id(c), id(w)] = c.model_params(w.controller_model)
        self.model = np.stack([packed[id(c), id(w)] for c, w in zip(ctrl, scen, strict=True)])
        self.cid = np.array([c.kernel_id for c in ctrl], dtype=np.int64)
        self.cparams = np.stack(_each_once(ctrl, lambda c: c.kernel_params()))
        self.tkind = np.array([t.kind for t in traj], dtype=np.int64)
        self.tparams = np.stack(_each_once(traj, lambda t: t.params()))
        self.x = np.zeros((n, L.N_X))
        self.sens = np.zeros((n, L.N_SENS))
        self.cstate = np.zeros((n, L.N_CSTATE))
        self.tick = np.zeros(n, dtype=np.int64)
        self.status = np.zeros(n, dtype=np.int64)
        self.residual = np.zeros((n, 2))
        # the loop's effects: each arm's noise key and its lag, response and delay states
        self.fx = np.zeros((n, _fx_width(list(self.plant), self.icfg)))
        _set_keys(self.fx, range(n), seed_list)
        self._done = np.zeros(n, dtype=np.int64)
        self._empty_rec = np.zeros((n, 1, L.N_REC))
        self.parallel = (n > 4) if parallel is None else bool(parallel)
        self.control_period = scen[0].control_period
        self.torque_limit = np.stack([s.torque_limit for s in scen])
        self.reset()

    # --- state -----------------------------------------------------------------------------

    def reset(self, q0: Any = None, dq0: Any = None, arms: Any = None) -> None:
        """Put arms (default: all) at rest state (q0, dq0) at t = 0.

        ``q0`` defaults to each arm's reference ``q_d(0)``, ``dq0`` to ``dq_d(0)`` (the arm
        starts on its trajectory). Shapes: (2,) for all, or (len(arms), 2).
        """
        idx = self._arm_indices(arms)
        ref = np.array(_each_once([self.trajectories[i] for i in idx],
                                  lambda t: t.evaluate(0.0))).reshape(-1, 3, 2)
        q = ref[:, 0] if q0 is None else self._initial("q0", q0, idx.size)
        dq = ref[:, 1] if dq0 is None else self._initial("dq0", dq0, idx.size)
        K.init_arms(idx, np.ascontiguousarray(q, dtype=np.float64),
                    np.ascontiguousarray(dq, dtype=np.float64), self.plant, self.fcfg,
                    self.icfg, self.x, self.sens, self.cstate, self.tick, self.status, self.fx)
        self.residual[idx] = 0.0

    @staticmethod
    def _initial(name: str, value: Any, n: int) -> np.ndarray:
        arr = check_finite_array(name, value, (2,))
        if arr.shape not in ((2,), (n, 2)):
            raise InputError(f"{name} must have shape (2,) or ({n}, 2), got {arr.shape}")
        return np.broadcast_to(arr, (n, 2))

    @property
    def time(self) -> np.ndarray:
        """Current time of each arm [s], shape (N,)."""
        return self.tick * self.fcfg[L.F_DT]

    @property
    def diverged(self) -> np.ndarray:
        """Boolean (N,): the arm was lost (see ``status``) and no longer steps."""
        return self.status != L.STATUS_OK

    def divergence_reason(self, arm: int) -> str | None:
        """Why arm ``arm`` stopped (``STATUS_REASONS``), or None while it runs."""
        return STATUS_REASONS.get(int(self.status[arm]))

    def set_world(self, arms: Any = None, *, seeds: Any = None, scenarios: Any = None,
                  trajectories: Any = None) -> None:
        """Give arms (default: all) a new world without rebuilding the simulator.

        ``scenarios`` (one spec or one per arm; default: each arm's entry of
        ``base_scenarios``) become the arms' base scenarios and are realised with ``seeds``
        (one seed or one per arm; with ``scenarios`` alone the seed is 0, the default of the
        constructor and of :func:`simulate`): exactly ``get_scenario(spec).realize(seed)``, as
        :func:`simulate` does with its ``seed``. ``trajectories`` (one or one per arm) replace
        the arms' references. Timing, sensing and limits must stay those of the batch. The arms'
        state is kept: call :meth:`reset` with the same ``arms`` to start them afresh (without
        it the new world takes over mid-run).
        """
        idx = self._arm_indices(arms)
        k = idx.size
        if scenarios is not None or seeds is not None:
            specs = [self.base_scenarios[i] for i in idx] if scenarios is None else [
                get_scenario(s) for s in per_arm("scenarios", scenarios, k)]
            seed_list = _seed_list(0 if seeds is None else seeds, k)
            new = [_world(s, sd) for s, sd in zip(specs, seed_list, strict=True)]
            for _, _, (f, i) in new:
                if not (np.array_equal(f, self.fcfg) and np.array_equal(i, self.icfg)):
                    raise InputError("scenarios: the new world must share the batch's timing, "
                                     "sensing and limits")
            width = _fx_width([row for _, row, _ in new], self.icfg)
            if width > self.fx.shape[1]:  # a longer delay: a longer ring
                self.fx = np.pad(self.fx, ((0, 0), (0, width - self.fx.shape[1])))
            _set_keys(self.fx, idx, seed_list)
            for r, i in enumerate(idx):
                world, row, _ = new[r]
                self.base_scenarios[i] = specs[r]
                self.scenarios[i] = world
                self.plant[i] = row
                self.model[i] = self.controllers[i].model_params(world.controller_model)
                self.torque_limit[i] = world.torque_limit
        if trajectories is not None:
            for r, t in enumerate(per_arm("trajectories", trajectories, k)):
                i = idx[r]
                traj = make_trajectory(t)
                self.trajectories[i] = traj
                self.tkind[i] = traj.kind
                self.tparams[i] = traj.params()

    def _arm_indices(self, arms: Any) -> np.ndarray:
        idx = np.arange(self.n_arms) if arms is None else np.atleast_1d(
            np.asarray(arms, dtype=np.int64))
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= self.n_arms)):
            raise InputError(f"arms must be indices in [0, {self.n_arms - 1}]")
        return idx

    @property
    def q(self) -> np.ndarray:
        """True joint angles (N, 2) [rad] (a copy)."""
        return self.x[:, 0:2].copy()

    @property
    def dq(self) -> np.ndarray:
        """True joint velocities (N, 2) [rad/s] (a copy)."""
        return self.x[:, 2:4].copy()

    @property
    def q_meas(self) -> np.ndarray:
        """Sensed joint angles the controller will use next (N, 2) [rad] (a copy)."""
        return self.sens[:, L.S_QOUT:L.S_QOUT + 2].copy()

    @property
    def dq_meas(self) -> np.ndarray:
        """Sensed (filtered) joint velocities (N, 2) [rad/s] (a copy)."""
        return self.sens[:, L.S_DQOUT:L.S_DQOUT + 2].copy()

    def set_gains(self, gains: Any, arms: Any = None) -> None:
        """Change controller gains between steps: a gain set, or an array (len(arms), n, 2)."""
        idx = self._arm_indices(arms)
        if isinstance(gains, GainSet):
            for i in idx:
                self.controllers[i] = self.controllers[i].with_gains(gains)
                self.cparams[i] = self.controllers[i].kernel_params()
            return
        g = np.asarray(gains, dtype=np.float64)
        if g.ndim != 3 or g.shape[0] != idx.size or g.shape[2] != 2:
            raise InputError(f"gains must be a GainSet or an array of shape ({idx.size}, "
                             f"n_gains, 2), got {g.shape}")
        for r, i in enumerate(idx):
            gt = self.controllers[i].gains_type
            if gt is None:
                raise InputError(f"gains: controller {self.controllers[i].name!r} of arm {i} "
                                 "takes no gains")
            names = gt.names()
            if g.shape[1] != len(names):
                raise InputError(f"gains: controller {self.controllers[i].name!r} takes "
                                 f"{len(names)} gains {list(names)}, got {g.shape[1]}")
            new = gt(**{nm: (float(g[r, k, 0]), float(g[r, k, 1]))
                        for k, nm in enumerate(names)})
            self.controllers[i] = self.controllers[i].with_gains(new)
            self.cparams[i] = self.controllers[i].kernel_params()

    def set_residual(self, residual: Any) -> None:
        """Torque added to every arm's controller output before the limit, (N, 2) [N m]."""
        self.residual[:] = check_finite_array("residual", residual, (2,))

    # --- stepping ----------------------------------------------------------------------------

    def step(self, n_steps: int, record: bool | str = True,
             out: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """Advance every arm by ``n_steps`` control steps (held residual, current gains).

        Returns ``(rec, steps_done)``. ``steps_done`` (N,) counts the steps each arm really took
        (fewer once it has diverged). ``rec`` depends on ``record``:

        - ``True`` / ``"full"``: shape (N, n_steps, N_REC), the fields ``R_*`` of
          :mod:`twolink_gym.layout` (time, true and sensed state, reference, torque, sliding);
        - ``"compact"``: shape (N, n_steps, 6) holding q, q_d and tau (``RC_*``), what the
          metrics need, at a third of the memory traffic;
        - ``False``: None.

        Rows past an arm's ``steps_done`` are NaN. ``out``, a C-contiguous float64 array of the
        record's shape, is written instead of a new one (saves allocating large records again).
        """
        n_steps = check_int("n_steps", n_steps, low=1)
        modes = {True: L.REC_FULL, "full": L.REC_FULL, "compact": L.REC_COMPACT,
                 False: L.REC_NONE}
        mode = modes.get(record) if isinstance(record, (bool, str)) else None
        if mode is None:
            raise InputError(f"record must be True, False, 'full' or 'compact', got {record!r}")
        width = L.N_REC_COMPACT if mode == L.REC_COMPACT else L.N_REC
        shape = (self.n_arms, n_steps, width)
        if mode == L.REC_NONE:
            rec = self._empty_rec
        elif out is None:
            rec = _record_buffer(shape, "n_steps", n_steps)
        elif (isinstance(out, np.ndarray) and out.shape == shape and out.dtype == np.float64
              and out.flags.c_contiguous and out.flags.writeable):
            rec = out
        else:
            raise InputError(f"out must be a writeable C-contiguous float64 array of shape "
                             f"{shape}")
        run = K.run_parallel if self.parallel else K.run_serial
        run(n_steps, self.plant, self.model, self.cid, self.cparams, self.tkind, self.tparams,
            self.fcfg, self.icfg, self.x, self.sens, self.cstate, self.tick, self.status,
            self.residual, self.fx, rec, mode, self._done)
        if mode == L.REC_NONE:
            return None, self._done.copy()
        for i in np.flatnonzero(self._done < n_steps):  # rows an arm did not reach
            rec[i, self._done[i]:] = np.nan
        return rec, self._done.copy()


# --- single rollouts ---------------------------------------------------------------------------


@dataclass
class Rollout:
    """One simulated run. Arrays are per controller sample k = 0..n-1 (800 Hz by default).

    ``t`` (n,) [s]; ``q``, ``dq`` true state; ``q_des``, ``dq_des`` reference; ``tau`` torque
    command after saturation (held for one control period); ``q_meas``, ``dq_meas`` what the
    controller saw; ``sliding`` the sliding variable (Eq. 6's f, or s) -- all (n, 2).
    ``tau_applied`` (n, 2) the torque the plant got over each step's first plant tick: ``tau``
    after the loop delay and the actuator's response, plus ripple, torque noise and pulses
    (docs/model.md, "The loop's effects"; equal to ``tau`` with them off).
    ``diverged`` flags a run that lost the arm (the scenario's ``limits``: tracking error or
    joint speed) or blew up, at ``diverged_at`` [s], for ``diverged_reason`` (a text of
    ``STATUS_REASONS``); its arrays stop there and its error and chattering metrics are ``inf``.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_des: np.ndarray
    dq_des: np.ndarray
    tau: np.ndarray
    q_meas: np.ndarray
    dq_meas: np.ndarray
    sliding: np.ndarray
    metrics: dict[str, Any]
    diverged: bool
    diverged_at: float | None
    controller: Controller
    scenario: Scenario
    trajectory: Trajectory
    seed: int | None = None
    diverged_reason: str | None = None
    tau_applied: np.ndarray | None = None

    @property
    def error(self) -> np.ndarray:
        """Tracking error e = q_des - q (n, 2) [rad]."""
        return self.q_des - self.q


def _finite_limit(tau_limit: np.ndarray) -> np.ndarray:
    """Torque limits for the metrics: no limit (inf) becomes the largest float (never hit)."""
    return np.where(np.isfinite(tau_limit), tau_limit, np.finfo(np.float64).max)


def metrics_or_inf(t: np.ndarray, q: np.ndarray, q_des: np.ndarray, tau: np.ndarray,
                   tau_limit: np.ndarray, t_start: float, diverged: bool) -> dict[str, Any]:
    """A run's metrics as :attr:`Rollout.metrics` has them (docs/design.md §5).

    ``t`` [s] (n,), true angle ``q`` and reference ``q_des`` [rad] and applied torque ``tau``
    [N m] (n, 2), the torque limit ``tau_limit`` [N m] (2,; inf: none), metrics window
    ``t >= t_start`` [s]. A run that ``diverged`` gets inf for every metric (with its
    ``t_start`` and ``duration``: n control periods [s]) instead; ``"diverged"`` says which.
    """
    if not diverged:
        m = compute_metrics(t, q, q_des, tau, tau_limit=_finite_limit(tau_limit),
                            t_start=t_start)
    else:
        m = {k: np.full(np.shape(q)[:-2] + (2,), np.inf) for k in METRIC_KEYS}
        m["t_start"] = float(t_start)
        m["duration"] = float(np.shape(q)[-2] * (t[1] - t[0])) if len(t) > 1 else 0.0
    m["diverged"] = bool(diverged)
    return m


def _physical_memory() -> int | None:
    """This machine's memory [bytes], or None where the OS does not say."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _record_buffer(shape: tuple[int, ...], name: str, value: Any) -> np.ndarray:
    """``np.empty(shape)`` for a record, or a ``ValueError`` naming ``name`` (the argument that
    asked for it) when it is larger than this machine's memory or cannot be allocated -- rather
    than numpy's MemoryError from deep inside, or the OOM killer later."""
    need = 8 * int(np.prod(shape, dtype=np.float64))
    phys = _physical_memory()
    hint = ("a shorter run, fewer arms, or BatchSimulator.step in chunks with record='compact' "
            "or False")
    what = (f"{name} = {value!r}: the record of {shape[0]} arm(s) x {shape[1]} control steps x "
            f"{shape[2]} values needs {need / 2**30:.3g} GiB")
    if phys is not None and need > phys:
        raise InputError(f"{what}, more than this machine's {phys / 2**30:.3g} GiB; use {hint}")
    try:
        return np.empty(shape)
    except MemoryError:
        raise InputError(f"{what}, which cannot be allocated; use {hint}") from None


def n_control_steps(duration: float, period: float) -> int:
    """Control steps in ``duration`` [s] at control period ``period`` [s]: round(duration /
    period), checked to be at least as many as the metrics need (``ValueError`` naming
    ``duration`` otherwise)."""
    duration = check_real("duration", duration, low=0.0, low_open=True)
    n = int(round(duration / period))
    n_min = min_samples(period)
    if n < n_min:
        raise InputError(f"duration must cover at least {n_min} control periods "
                         f"({n_min * period:g} s) for the metrics, got {duration!r}")
    return n


def check_t_start(t_start: float, n: int, period: float) -> float:
    """``t_start`` [s] checked against a run of ``n`` control steps of ``period`` [s]: it must
    leave enough samples for the metrics (``ValueError`` naming ``t_start`` otherwise); call it
    before simulating."""
    n_min = min_samples(period)
    latest = (n - n_min) * period
    return check_real("t_start", t_start, low=0.0, high=latest)


def simulate(
    controller: str | Controller = "ncsmc",
    gains: GainSet | dict | None = None,
    scenario: str | Scenario = "paper",
    duration: float = 10.0,
    seed: int | None = 0,
    q0: Any = None,
    dq0: Any = None,
    trajectory: str | Trajectory | None = None,
    *,
    t_start: float = 0.0,
    **controller_options: Any,
) -> Rollout:
    """Simulate one closed-loop run and compute its metrics (docs/design.md §5-6).

    ``controller`` is a name (``"smc"``, ``"nsmc"``, ``"ncsmc"``, ``"blsmc"``, ``"sta"``,
    ``"pd"``, ``"passive"``) or a controller object (a
    :class:`~twolink_gym.controllers.PythonController` runs the same loop, one control step at a
    time). ``gains`` replace the controller's (a gain set of its type, or a dict);
    ``controller_options`` go to a named controller (``alpha``, ``switch_on``, ``model``).
    ``scenario`` is realised with ``seed``, an integer in [0, 2**63) (None: fresh entropy, a
    different world each call; checked even when the scenario draws nothing). Every argument
    is checked before anything runs (``ValueError`` naming it). The plant starts at
    ``q0``/``dq0`` (default: on the
    reference, ``q_d(0)``, ``dq_d(0)``). ``t_start`` leaves a transient out of the metrics.

    Examples

    >>> import twolink_gym as tg
    >>> run = tg.simulate("ncsmc", scenario="paper", duration=2.0)
    >>> run.t.shape, run.tau.shape, run.diverged          # 800 Hz samples, 2 joints
    ((1600,), (1600, 2), False)
    >>> run.metrics["rms_error"].round(4).tolist()        # per joint [rad]
    [0.011, 0.0465]
    >>> run.metrics["tv_rate"].round(1).tolist()          # per joint [N m/s]
    [1073.4, 511.7]
    """
    seed = check_seed("seed", seed)
    ctrl = make_controller(controller, gains, **controller_options)
    scen = get_scenario(scenario)
    traj = make_trajectory(trajectory)
    n = n_control_steps(duration, scen.control_period)
    t_start = check_t_start(t_start, n, scen.control_period)
    python_ctrl = isinstance(ctrl, PythonController)
    buffer = _record_buffer((1, n, L.N_REC), "duration", duration)
    sim = BatchSimulator("passive" if python_ctrl else ctrl, scen, traj, n_arms=1, seeds=seed,
                         parallel=False)
    sim.reset(q0, dq0)
    if isinstance(ctrl, PythonController):
        rec = _run_python_controller(sim, ctrl, n)
    else:
        full, done = sim.step(n, out=buffer)
        assert full is not None  # record=True returns the record
        rec = full[0, : done[0]]
    diverged = bool(sim.diverged[0])
    f = lambda i: rec[:, i:i + 2]  # noqa: E731
    t = rec[:, L.R_T]
    m = metrics_or_inf(t, f(L.R_Q), f(L.R_QD), f(L.R_TAU), sim.torque_limit[0], t_start,
                        diverged)
    return Rollout(
        t=t, q=f(L.R_Q), dq=f(L.R_DQ), q_des=f(L.R_QD), dq_des=f(L.R_DQD), tau=f(L.R_TAU),
        q_meas=f(L.R_QM), dq_meas=f(L.R_DQM), sliding=f(L.R_F), metrics=m, diverged=diverged,
        diverged_at=float(sim.time[0]) if diverged else None, controller=ctrl,
        scenario=sim.scenarios[0], trajectory=traj, seed=seed,
        diverged_reason=sim.divergence_reason(0), tau_applied=f(L.R_TAUA),
    )


def _run_python_controller(sim: BatchSimulator, ctrl: PythonController, n: int) -> np.ndarray:
    ctrl.reset(1)
    rows = []
    for _ in range(n):
        t = float(sim.time[0])
        qd, dqd, ddqd = sim.trajectories[0].evaluate(t)
        tau = np.asarray(ctrl(t, sim.q_meas, sim.dq_meas, qd[None], dqd[None], ddqd[None]),
                         dtype=np.float64)
        if tau.shape != (1, 2) or not np.all(np.isfinite(tau)):
            raise InputError(f"the controller returned {tau!r}; it must return finite torques "
                             "of shape (n_arms, 2) = (1, 2)")
        sim.set_residual(tau)
        rec, done = sim.step(1)
        assert rec is not None  # record=True returns the record
        if done[0] == 0:
            break
        rows.append(rec[0, 0])
        if sim.diverged[0]:
            break
    return np.array(rows).reshape(-1, L.N_REC)


# --- the batched evaluator --------------------------------------------------------------------


@dataclass
class EvaluationResult:
    """Metrics of B gain sets x S scenario seeds: each metric (B, S, 2); ``diverged`` (B, S).

    ``status`` (B, S) holds each run's status code (0: ran to the end; else a key of
    ``STATUS_REASONS``, why it was stopped); :meth:`reason` gives the text.
    """

    metrics: dict[str, np.ndarray]
    diverged: np.ndarray
    gains: list[GainSet | None]  # None for a controller without gains (passive)
    seeds: list[int]
    status: np.ndarray

    def reason(self, b: int, s: int) -> str | None:
        """Why run (gain set ``b``, seed index ``s``) was stopped, or None if it ran through."""
        return STATUS_REASONS.get(int(self.status[b, s]))

    def mean(self, key: str) -> np.ndarray:
        """Metric ``key`` averaged over seeds and joints, shape (B,) (inf if any diverged)."""
        return self.metrics[key].mean(axis=(1, 2))


def evaluate(
    controller: str | KernelController,
    gains: Sequence[GainSet | dict] | None = None,
    scenario: str | Scenario = "paper",
    seeds: Sequence[int] = (0,),
    duration: float = 10.0,
    trajectory: str | Trajectory | None = None,
    *,
    t_start: float = 0.0,
    q0: Any = None,
    dq0: Any = None,
    block: int = 128,
    parallel: bool = True,
) -> EvaluationResult:
    """Score many gain sets over a scenario ensemble in one call (the tuners' entry point).

    Every (gain set, seed) pair is one arm; arms run in blocks of ``block`` through the
    compiled kernel on all cores, and each block's records are reduced to the metrics of
    :func:`twolink_gym.metrics.compute_metrics` at once, so memory stays bounded. Results are
    identical to calling :func:`simulate` on each pair.

    Examples

    >>> import twolink_gym as tg
    >>> res = tg.evaluate("ncsmc", gains=[tg.Gains(), tg.Gains(mu2=60.0)],
    ...                   scenario="uncertain", seeds=[0, 1], duration=2.0)
    >>> res.metrics["rms_error"].shape, res.diverged.shape   # (gain sets, seeds, joints)
    ((2, 2, 2), (2, 2))
    >>> res.mean("rms_error").round(4).tolist()              # per gain set [rad]
    [0.0749, 0.0839]
    """
    base = make_controller(controller)
    if not isinstance(base, KernelController):
        raise InputError("evaluate runs compiled controllers only")
    gain_list = [getattr(base, "gains", None)] if gains is None else list(gains)
    if not gain_list:
        raise InputError("gains must hold at least one gain set")
    ctrls = [base.with_gains(g) if g is not None else base for g in gain_list]
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, (Sequence, np.ndarray, range)):
        raise InputError(f"seeds must be a sequence of integers in [0, 2**63), got "
                         f"{type(seeds).__name__}")
    checked = [check_seed(f"seeds[{i}]", s, allow_none=False) for i, s in enumerate(seeds)]
    seeds = [s for s in checked if s is not None]  # allow_none=False: never None
    if not seeds:
        raise InputError("seeds must hold at least one seed")
    block = check_int("block", block, low=1)
    scen = get_scenario(scenario)
    n = n_control_steps(duration, scen.control_period)
    t_start = check_t_start(t_start, n, scen.control_period)
    pairs = [(b, s) for b in range(len(ctrls)) for s in range(len(seeds))]
    # reused across blocks
    buffer = _record_buffer((min(block, len(pairs)), n, L.N_REC_COMPACT), "duration", duration)
    out = {k: np.empty((len(ctrls), len(seeds), 2)) for k in METRIC_KEYS}
    div = np.zeros((len(ctrls), len(seeds)), dtype=bool)
    status = np.zeros((len(ctrls), len(seeds)), dtype=np.int64)
    fcfg, icfg = scen.kernel_config()  # timing is not part of what realize() draws
    t = (np.arange(n) * icfg[L.I_CTRL_TICKS]) * fcfg[L.F_DT]  # as the kernel computes it: tick*h
    def reduce(rec: np.ndarray, ok: np.ndarray, limit: np.ndarray, bi: np.ndarray,
               si: np.ndarray) -> None:
        r = rec if ok.all() else rec[ok]
        m = compute_metrics(t, r[:, :, L.RC_Q:L.RC_Q + 2], r[:, :, L.RC_QD:L.RC_QD + 2],
                            r[:, :, L.RC_TAU:L.RC_TAU + 2],
                            tau_limit=_finite_limit(limit[ok]), t_start=t_start)
        for key in METRIC_KEYS:
            out[key][bi[ok], si[ok]] = m[key]

    # A block's metrics (numpy and scipy, which release the GIL) are computed on a second
    # thread while the kernel (which releases it too) runs the next block: two record
    # buffers, taken in turn. Each block's numbers are the same as in a serial loop.
    buffers = [buffer, np.empty_like(buffer) if len(pairs) > block else buffer]
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = None
        for k, lo in enumerate(range(0, len(pairs), block)):
            chunk = pairs[lo:lo + block]
            sim = BatchSimulator([ctrls[b] for b, _ in chunk], scen, trajectory,
                                 seeds=[seeds[s] for _, s in chunk], parallel=parallel)
            sim.reset(q0, dq0)
            # buffers[k % 2] was last read by block k - 2's reduction, finished before block
            # k - 1's was submitted: only block k - 1's (the other buffer) can be running
            rec, done = sim.step(n, record="compact", out=buffers[k % 2][: len(chunk)])
            assert rec is not None  # record="compact" returns the record
            ok = ~sim.diverged
            bi = np.array([b for b, _ in chunk])
            si = np.array([s for _, s in chunk])
            div[bi, si] = ~ok
            status[bi, si] = sim.status
            for key in METRIC_KEYS:
                out[key][bi[~ok], si[~ok]] = np.inf
            if pending is not None:
                pending.result()
                pending = None
            if ok.any():
                pending = pool.submit(reduce, rec, ok, sim.torque_limit, bi, si)
        if pending is not None:
            pending.result()
    return EvaluationResult(metrics=out, diverged=div, gains=[getattr(c, "gains", None)
                                                              for c in ctrls], seeds=seeds,
                            status=status)
