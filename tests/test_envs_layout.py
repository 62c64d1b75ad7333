"""Each named entry of the observation holds the quantity its name says.

The observation's layout (:func:`twolink_gym.envs.observation_layout`) and its compiled builder
take their positions from the same offsets (``OBS_*`` of :mod:`twolink_gym.envs.observation`);
these tests rebuild every entry by name from the simulator's public state and compare.
"""

from __future__ import annotations

import numpy as np
import pytest

from twolink_gym import Sinusoid
from twolink_gym.envs import OBS_CLIP, ObservationLayout, TorqueEnv, TorqueVectorEnv
from twolink_gym.envs import observation as O

PREVIEW = (0.02, 0.05, 0.2)
# different on the two joints, so that every entry differs from every other
TRAJ = Sinusoid(offset=(1.4, -0.3), amplitude=(0.5, 0.3), frequency=(0.25, 0.4),
                phase=(0.3, 1.1))


def _expected(layout: ObservationLayout, sim, arm: int, tau: np.ndarray) -> np.ndarray:
    """The observation of arm ``arm`` rebuilt entry by entry from the entry's NAME."""
    t = float(sim.time[arm])
    traj = sim.trajectories[arm]
    qd, dqd, ddqd = (np.asarray(x).reshape(2) for x in traj.evaluate(t))
    qm, dqm = sim.q_meas[arm], sim.dq_meas[arm]
    value: dict[str, float] = {}
    for j in (0, 1):
        n = j + 1
        value[f"q{n}_meas"] = qm[j]
        value[f"dq{n}_meas"] = dqm[j]
        value[f"e{n}_meas"] = qd[j] - qm[j]
        value[f"de{n}_meas"] = dqd[j] - dqm[j]
        value[f"q{n}_d"] = qd[j]
        value[f"dq{n}_d"] = dqd[j]
        value[f"ddq{n}_d"] = ddqd[j]
        for p in PREVIEW:
            ahead = np.asarray(traj.evaluate(t + p)[0]).reshape(2)
            value[f"q{n}_d_plus_{p * 1e3:g}ms"] = ahead[j] - qd[j]
        value[f"tau{n}"] = tau[j]
    assert sorted(value) == sorted(layout.names)
    out = np.empty(layout.size)
    for name, v in value.items():
        i = layout.index(name)
        out[i] = np.clip(v / layout.scales[i], -OBS_CLIP, OBS_CLIP)
    return out.astype(np.float32)


ACTION = np.array([0.3, -0.2], dtype=np.float32)  # distinct torques on the two joints


def test_every_named_entry_holds_its_quantity_single_env():
    env = TorqueEnv(preview=PREVIEW, decision_period=4, trajectory=TRAJ)
    obs, _ = env.reset(seed=0, options={"q0": [0.3, -0.4], "dq0": [0.5, -0.7]})
    layout, sim = env.observation_layout, env.simulator
    np.testing.assert_allclose(obs, _expected(layout, sim, 0, np.zeros(2)), rtol=1e-6,
                               atol=1e-9)
    for _ in range(5):
        obs, *_ = env.step(ACTION)
    tau = env.episode_record()["tau"][-1]
    assert np.all(tau != 0.0) and tau[0] != tau[1]
    expected = _expected(layout, sim, 0, tau)
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-9)
    # the entries differ from one another, so a swap of two names would show above
    assert len(np.unique(expected)) == layout.size


def test_every_named_entry_holds_its_quantity_vector_env():
    env = TorqueVectorEnv(3, preview=PREVIEW, decision_period=4, trajectory=TRAJ)
    env.reset(seed=1, options={"q0": [[0.1, 0.2], [-0.3, 0.4], [0.5, -0.6]]})
    actions = np.stack([ACTION, -ACTION, 0.5 * ACTION])
    for _ in range(3):
        obs, *_ = env.step(actions)
    layout, sim = env.observation_layout, env.simulator
    for arm in range(3):
        tau = env.episode_record(arm)["tau"][-1]
        np.testing.assert_allclose(obs[arm], _expected(layout, sim, arm, tau), rtol=1e-6,
                                   atol=1e-9)


@pytest.mark.parametrize("preview", [(), (0.05, 0.1), PREVIEW])
def test_layout_names_sit_at_the_builders_offsets(preview):
    layout = O.observation_layout(preview, np.array([40.0, 30.0]))
    offsets = {"q{}_meas": O.OBS_Q_MEAS, "dq{}_meas": O.OBS_DQ_MEAS, "e{}_meas": O.OBS_E_MEAS,
               "de{}_meas": O.OBS_DE_MEAS, "q{}_d": O.OBS_Q_D, "dq{}_d": O.OBS_DQ_D,
               "ddq{}_d": O.OBS_DDQ_D, "tau{}": O.obs_torque_offset(len(preview))}
    for name, off in offsets.items():
        for j in (1, 2):
            assert layout.index(name.format(j)) == off + j - 1
    for k, p in enumerate(preview):
        for j in (1, 2):
            assert layout.index(f"q{j}_d_plus_{p * 1e3:g}ms") == O.OBS_PREVIEW + 2 * k + j - 1
    assert layout.size == O.obs_torque_offset(len(preview)) + 2 == len(set(layout.names))
    assert layout.scales[layout.index("tau2")] == 30.0


def test_layout_index_names_the_names_of_an_unknown_entry():
    layout = O.observation_layout((0.05,), np.array([40.0, 40.0]))
    with pytest.raises(ValueError, match="q1_meas"):
        layout.index("q3_meas")
