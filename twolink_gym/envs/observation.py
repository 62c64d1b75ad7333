"""The envs' observation: its layout (names, scales, units) and the compiled builder.

Only what the controller could know: the *measured* joint state (Hall-quantised angle and the
filtered backward-difference velocity, exactly what the control law reads next), the errors on
the measured state, the reference with a short preview, and the last applied torque. Each entry
is divided by a fixed scale so that it is of order one; float32; clipped to ``[-OBS_CLIP,
OBS_CLIP]`` (a NaN, which the kernel never hands out, would become 0). The order is that of
``ObservationLayout.names``.

Where each quantity sits is defined once, by the offsets ``OBS_*`` below (joint 1 at the
offset, joint 2 after it): :func:`observation_layout` names the entries from them and the
compiled builder :func:`observe_arm` writes the entries at them, so the two cannot disagree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import layout as L
from ..errors import InputError
from ..jit import njit
from ..trajectories import traj_terms_jit

__all__ = [
    "ObservationLayout",
    "observation_layout",
    "observe_arm",
    "observe_arms",
    "OBS_CLIP",
    "TORQUE_SCALE_UNLIMITED",
    "SCALE_ANGLE",
    "SCALE_SPEED",
    "SCALE_ERROR",
    "SCALE_SPEED_ERROR",
    "SCALE_ACCEL",
    "SCALE_PREVIEW",
    "OBS_Q_MEAS",
    "OBS_DQ_MEAS",
    "OBS_E_MEAS",
    "OBS_DE_MEAS",
    "OBS_Q_D",
    "OBS_DQ_D",
    "OBS_DDQ_D",
    "OBS_PREVIEW",
    "obs_torque_offset",
]

OBS_CLIP = 100.0
"""Observations are clipped to [-OBS_CLIP, OBS_CLIP] (the observation space's bounds)."""

TORQUE_SCALE_UNLIMITED = 40.0
"""Torque scale [N m] where the scenario has no torque limit (``ideal``): the paper's limit."""

SCALE_ANGLE = math.pi  # rad
SCALE_SPEED = 2.0  # rad/s
SCALE_ERROR = 0.1  # rad
SCALE_SPEED_ERROR = 1.0  # rad/s
SCALE_ACCEL = 5.0  # rad/s^2
SCALE_PREVIEW = 0.1  # rad

# --- offsets of the entries (joint 1 at the offset, joint 2 at offset + 1) --------------------
OBS_Q_MEAS = 0  # measured angle [rad]
OBS_DQ_MEAS = 2  # measured velocity [rad/s]
OBS_E_MEAS = 4  # q_d - q_meas [rad]
OBS_DE_MEAS = 6  # dq_d - dq_meas [rad/s]
OBS_Q_D = 8  # desired angle [rad]
OBS_DQ_D = 10  # desired velocity [rad/s]
OBS_DDQ_D = 12  # desired acceleration [rad/s^2]
OBS_PREVIEW = 14  # q_d(t + p) - q_d(t) [rad], 2 entries per preview time p, in order


def obs_torque_offset(n_preview: int) -> int:
    """Offset of the last applied torque [N m] (2 entries, the last ones) with ``n_preview``
    preview times: the observation has ``obs_torque_offset(n_preview) + 2`` entries."""
    return OBS_PREVIEW + 2 * n_preview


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
        """The number of entries."""
        return len(self.names)

    def index(self, name: str) -> int:
        """The position of the entry ``name`` (``ValueError`` naming the names if unknown)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"name must be one of {list(self.names)}, got {name!r}") from None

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


def observation_layout(preview: Sequence[float], torque_scale: np.ndarray) -> ObservationLayout:
    """The layout for preview times ``preview`` [s] and per-joint torque scales [N m]."""
    rows: dict[int, tuple[str, float, str, str]] = {}

    def put(offset: int, row: tuple[str, float, str, str]) -> None:
        if offset in rows:
            raise AssertionError(f"two observation entries at offset {offset}")
        rows[offset] = row

    for j in (1, 2):
        put(OBS_Q_MEAS + j - 1, (f"q{j}_meas", SCALE_ANGLE, "rad", f"measured angle of joint "
                                 f"{j} (Hall, what the controller reads), from the upward "
                                 "vertical"))
        put(OBS_DQ_MEAS + j - 1, (f"dq{j}_meas", SCALE_SPEED, "rad/s", f"measured velocity of "
                                  f"joint {j} (filtered backward difference)"))
        put(OBS_E_MEAS + j - 1, (f"e{j}_meas", SCALE_ERROR, "rad", f"q{j}_d - q{j}_meas"))
        put(OBS_DE_MEAS + j - 1, (f"de{j}_meas", SCALE_SPEED_ERROR, "rad/s",
                                  f"dq{j}_d - dq{j}_meas"))
        put(OBS_Q_D + j - 1, (f"q{j}_d", SCALE_ANGLE, "rad", f"desired angle of joint {j}"))
        put(OBS_DQ_D + j - 1, (f"dq{j}_d", SCALE_SPEED, "rad/s",
                               f"desired velocity of joint {j}"))
        put(OBS_DDQ_D + j - 1, (f"ddq{j}_d", SCALE_ACCEL, "rad/s^2",
                                f"desired acceleration of joint {j}"))
        for k, p in enumerate(preview):
            put(OBS_PREVIEW + 2 * k + j - 1, (
                f"q{j}_d_plus_{p * 1e3:g}ms", SCALE_PREVIEW, "rad",
                f"q{j}_d(t + {p * 1e3:g} ms) - q{j}_d(t): the reference ahead"))
        put(obs_torque_offset(len(preview)) + j - 1, (
            f"tau{j}", float(torque_scale[j - 1]), "N m",
            f"torque applied on joint {j} over the last control step (after the limit; 0 at "
            "reset)"))
    if sorted(rows) != list(range(len(rows))):
        raise AssertionError(f"observation offsets leave gaps: {sorted(rows)}")
    names, scales, units, desc = zip(*(rows[i] for i in range(len(rows))), strict=True)
    return ObservationLayout(names=names, scales=scales, units=units, descriptions=desc)


# --- the compiled builder ---------------------------------------------------------------------


@njit
def _clean(v, clip):
    if not (v == v):  # NaN
        return 0.0
    return min(clip, max(-clip, v))


@njit
def observe_arm(i, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs):
    """Write arm ``i``'s observation (the layout of :func:`observation_layout`) into obs[i].

    Reads the arm's sensed state ``sens[i]`` (the kernel's sensor rows), its time ``tick[i] *
    dt`` [s] (``dt`` the plant step), its trajectory ``tkind[i]``, ``tparams[i]`` (evaluated
    at t and at t + ``preview`` [s]) and ``last_tau[i]`` [N m]; each value is divided by its
    ``scales`` entry and clipped to [-clip, clip] (NaN: 0). Compiled (numba).
    """
    t = tick[i] * dt
    tp = tparams[i]
    qd1, qd2, dqd1, dqd2, ddqd1, ddqd2 = traj_terms_jit(tkind[i], tp, t)
    qm1, qm2 = sens[i, L.S_QOUT], sens[i, L.S_QOUT + 1]
    dqm1, dqm2 = sens[i, L.S_DQOUT], sens[i, L.S_DQOUT + 1]
    o = obs[i]
    o[OBS_Q_MEAS] = _clean(qm1 / scales[OBS_Q_MEAS], clip)
    o[OBS_Q_MEAS + 1] = _clean(qm2 / scales[OBS_Q_MEAS + 1], clip)
    o[OBS_DQ_MEAS] = _clean(dqm1 / scales[OBS_DQ_MEAS], clip)
    o[OBS_DQ_MEAS + 1] = _clean(dqm2 / scales[OBS_DQ_MEAS + 1], clip)
    o[OBS_E_MEAS] = _clean((qd1 - qm1) / scales[OBS_E_MEAS], clip)
    o[OBS_E_MEAS + 1] = _clean((qd2 - qm2) / scales[OBS_E_MEAS + 1], clip)
    o[OBS_DE_MEAS] = _clean((dqd1 - dqm1) / scales[OBS_DE_MEAS], clip)
    o[OBS_DE_MEAS + 1] = _clean((dqd2 - dqm2) / scales[OBS_DE_MEAS + 1], clip)
    o[OBS_Q_D] = _clean(qd1 / scales[OBS_Q_D], clip)
    o[OBS_Q_D + 1] = _clean(qd2 / scales[OBS_Q_D + 1], clip)
    o[OBS_DQ_D] = _clean(dqd1 / scales[OBS_DQ_D], clip)
    o[OBS_DQ_D + 1] = _clean(dqd2 / scales[OBS_DQ_D + 1], clip)
    o[OBS_DDQ_D] = _clean(ddqd1 / scales[OBS_DDQ_D], clip)
    o[OBS_DDQ_D + 1] = _clean(ddqd2 / scales[OBS_DDQ_D + 1], clip)
    c = OBS_PREVIEW
    for p in range(preview.shape[0]):
        r = traj_terms_jit(tkind[i], tp, t + preview[p])
        o[c] = _clean((r[0] - qd1) / scales[c], clip)
        o[c + 1] = _clean((r[1] - qd2) / scales[c + 1], clip)
        c += 2
    # c is now obs_torque_offset(preview.shape[0])
    o[c] = _clean(last_tau[i, 0] / scales[c], clip)
    o[c + 1] = _clean(last_tau[i, 1] / scales[c + 1], clip)


@njit
def observe_arms(idx, sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip, obs):
    """:func:`observe_arm` for every arm in the int64 array ``idx``."""
    for r in range(idx.shape[0]):
        observe_arm(idx[r], sens, tick, dt, tkind, tparams, last_tau, preview, scales, clip,
                    obs)
