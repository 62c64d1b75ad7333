"""Drawing of the arm for the envs' ``render()``: pure-numpy rasterisation, pygame for "human".

:class:`ArmRenderer` draws one frame from the TRUE joint angles ``q``, the reference ``q_des``
and the applied torque ``tau``:

- the arm: two dark links from the shoulder (a grey base block) through the elbow to the tip,
  with angles from the UPWARD vertical (docs/design.md §1), so the tip is at
  ``x = L1 sin q1 + L2 sin(q1 + q2)``, ``y = L1 cos q1 + L2 cos(q1 + q2)``
  (:func:`twolink_gym.dynamics.forward_kinematics`; y up, origin at the shoulder);
- the reference: the arm at ``q_des`` as thin light-grey links and a red ring at its tip
  (the desired tip point);
- the two torques as horizontal bars under the arm (joint 1 blue, joint 2 green), growing from
  a centre tick to the right for positive torque, full length at ``|tau| = scale``. ``scale``
  is the actuator's torque limit per joint; where the limit is infinite (the ``ideal``
  scenario) it is :data:`DEFAULT_TORQUE_SCALE` = 40 N m, the ``paper`` scenario's limit (the
  EC 45 flat + CSF-17-100 actuator). A bar at or beyond its scale is drawn full length in red.

``"rgb_array"`` returns a new (H, W, 3) uint8 array per call (400 x 400 by default; the time
per frame is measured by ``python benchmarks/bench_envs.py``, recorded in
``benchmarks/ENVS.md``). ``"human"`` shows the same frames in a pygame window paced at
``render_fps``; pygame comes with the ``render`` extra (``pip install "twolink-gym[render]"``),
and Gymnasium's ``RecordVideo`` needs moviepy, in the same extra.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

from ..dynamics import forward_kinematics
from ..errors import InputError
from ..params import ArmParams
from ..validation import check_choice, check_finite_array, check_int

__all__ = ["ArmRenderer", "DEFAULT_TORQUE_SCALE", "RENDER_MODES"]

RENDER_MODES = ("human", "rgb_array")
DEFAULT_TORQUE_SCALE = 40.0
"""Full bar length [N m] on a joint whose torque limit is infinite (the ``paper`` limit)."""

BACKGROUND = (255, 255, 255)
BASE = (150, 150, 150)
LINK = (40, 40, 40)
JOINT = (90, 90, 200)
REFERENCE = (200, 200, 200)
TARGET = (220, 30, 30)
TRACK = (232, 232, 232)
BAR = ((31, 119, 180), (44, 160, 44))
SATURATED = (214, 39, 40)

_INSTALL_HINT = 'render_mode="human" needs pygame: pip install "twolink-gym[render]"'


class ArmRenderer:
    """Frames of the two-link arm, its reference tip and its torques.

    Parameters
    ----------
    arm
        The arm whose links are drawn (link lengths ``L1``, ``L2`` [m]); the envs pass the
        plant's realised arm.
    torque_limit
        Actuator torque limit per joint [N m], shape (2,), positive; ``inf`` (no limit) is drawn
        with :data:`DEFAULT_TORQUE_SCALE` instead.
    render_mode
        ``"rgb_array"`` (frames returned) or ``"human"`` (a pygame window).
    render_fps
        Frames per second of the human window (frames are paced to it); recorded videos use
        the env's ``metadata["render_fps"]``.
    size
        Frame width and height in pixels (square), at least 64.

    Layout: the shoulder is at column ``size/2``, row ``0.44 size``; the arm's full reach
    ``L1 + L2`` spans ``0.40 size`` pixels (:attr:`origin`, :attr:`pixels_per_metre`); the
    torque bars sit in the bottom eighth of the frame.
    """

    def __init__(self, arm: ArmParams, torque_limit: Any, render_mode: str, render_fps: int,
                 *, size: int = 400) -> None:
        if not isinstance(arm, ArmParams):
            raise InputError(f"arm must be an ArmParams, got {type(arm).__name__}")
        self.render_mode = check_choice("render_mode", render_mode, RENDER_MODES)
        self.render_fps = check_int("render_fps", render_fps, low=1)
        self.size = check_int("size", size, low=64)
        lim = np.asarray(torque_limit, dtype=np.float64)
        if lim.shape != (2,) or np.isnan(lim).any() or (lim <= 0).any():
            raise InputError(f"torque_limit must be 2 positive values (inf allowed) [N m], got "
                             f"{torque_limit!r}")
        self.arm = arm
        self.torque_limit = lim
        self.torque_scale = np.where(np.isfinite(lim), lim, DEFAULT_TORQUE_SCALE)
        s = self.size
        self.origin = (0.44 * s, 0.5 * s)  # (row, col) of the shoulder
        self.pixels_per_metre = 0.40 * s / (arm.L1 + arm.L2)
        self._link_w = max(2.0, 0.02 * s)
        self._ref_w = max(1.0, 0.006 * s)
        self._joint_r = max(2.0, 0.018 * s)
        self._ring = (max(3.0, 0.022 * s), max(4.5, 0.032 * s))
        bar_h = max(3, round(0.03 * s))
        self._bar_rows = [(round(0.89 * s), round(0.89 * s) + bar_h),
                          (round(0.94 * s), round(0.94 * s) + bar_h)]
        self._bar_cols = (round(0.1 * s), round(0.9 * s))
        self._static = self._static_layer()
        self._window: Any = None
        self._clock: Any = None
        self._pygame: Any = None
        if self.render_mode == "human":
            self._pygame = _import_pygame()

    # --- geometry --------------------------------------------------------------------------

    def joint_pixels(self, q: Any) -> np.ndarray:
        """(row, col) pixel coordinates of the shoulder, elbow and tip for angles ``q``, (3, 2).

        Uses :func:`twolink_gym.dynamics.forward_kinematics` for the tip; the elbow is the
        first link alone (``x = L1 sin q1``, ``y = L1 cos q1``)."""
        q = np.asarray(q, dtype=np.float64)
        tip = forward_kinematics(q, self.arm)
        elbow = np.array([self.arm.L1 * math.sin(q[0]), self.arm.L1 * math.cos(q[0])])
        xy = np.stack([np.zeros(2), elbow, tip])
        r0, c0 = self.origin
        return np.stack([r0 - self.pixels_per_metre * xy[:, 1],
                         c0 + self.pixels_per_metre * xy[:, 0]], axis=1)

    # --- drawing ---------------------------------------------------------------------------

    def frame(self, q: Any, q_des: Any, tau: Any) -> np.ndarray:
        """A new (size, size, 3) uint8 frame of the arm at ``q`` (true angles [rad]), the
        reference at ``q_des`` [rad] and the torque ``tau`` [N m], each shape (2,)."""
        q = check_finite_array("q", q, (2,))
        q_des = check_finite_array("q_des", q_des, (2,))
        tau = check_finite_array("tau", tau, (2,))
        if q.shape != (2,) or q_des.shape != (2,) or tau.shape != (2,):
            raise InputError(f"q, q_des and tau must have shape (2,), got {q.shape}, "
                             f"{q_des.shape}, {tau.shape}")
        img = self._static.copy()
        ref = self.joint_pixels(q_des)
        _segment(img, ref[0], ref[1], self._ref_w, REFERENCE)
        _segment(img, ref[1], ref[2], self._ref_w, REFERENCE)
        _disc(img, ref[2], self._ring[1], TARGET, inner=self._ring[0])
        arm = self.joint_pixels(q)
        _segment(img, arm[0], arm[1], self._link_w, LINK)
        _segment(img, arm[1], arm[2], self._link_w, LINK)
        _disc(img, arm[0], self._joint_r, JOINT)
        _disc(img, arm[1], self._joint_r, JOINT)
        _disc(img, arm[2], 0.75 * self._joint_r, LINK)
        lo, hi = self._bar_cols
        mid = 0.5 * (lo + hi)
        for j in range(2):
            top, bottom = self._bar_rows[j]
            frac = float(tau[j] / self.torque_scale[j])
            colour = SATURATED if abs(frac) >= 1.0 else BAR[j]
            end = mid + 0.5 * (hi - lo) * max(-1.0, min(1.0, frac))
            _rect(img, top, bottom, min(mid, end - 1), max(mid + 1, end), colour)
        return img

    def _static_layer(self) -> np.ndarray:
        """What every frame shares: background, the shoulder's base, the bars' tracks."""
        s = self.size
        img = np.empty((s, s, 3), dtype=np.uint8)
        img[..., 0], img[..., 1], img[..., 2] = BACKGROUND
        r0, c0 = self.origin
        _rect(img, r0 - 0.02 * s, r0 + 0.035 * s, c0 - 0.06 * s, c0 + 0.06 * s, BASE)
        lo, hi = self._bar_cols
        mid = 0.5 * (lo + hi)
        for top, bottom in self._bar_rows:
            _rect(img, top, bottom, lo, hi, TRACK)
            _rect(img, top - 2, bottom + 2, mid - 1, mid + 1, LINK)
        return img

    def render(self, q: Any, q_des: Any, tau: Any, t: float) -> np.ndarray | None:
        """Draw the arm at time ``t`` [s]: returns the frame in ``"rgb_array"`` mode; in
        ``"human"`` mode shows it (window caption gives ``t``) and returns None."""
        img = self.frame(q, q_des, tau)
        if self.render_mode == "rgb_array":
            return img
        pg = self._pygame
        if self._window is None:
            pg.init()
            pg.display.init()
            self._window = pg.display.set_mode((self.size, self.size))
            self._clock = pg.time.Clock()
        pg.display.set_caption(f"twolink-gym  t = {float(t):.3f} s")
        pg.surfarray.blit_array(self._window, np.ascontiguousarray(img.transpose(1, 0, 2)))
        pg.event.pump()
        pg.display.flip()
        self._clock.tick(self.render_fps)
        return None

    def close(self) -> None:
        """Close the human window (if one was opened); safe to call more than once."""
        if self._window is not None:
            self._pygame.display.quit()
            self._pygame.quit()
            self._window = None
            self._clock = None


def _import_pygame() -> Any:
    try:
        import pygame  # noqa: PLC0415  optional (the render extra), only for render_mode="human"
    except ImportError as exc:
        raise DependencyNotInstalled(_INSTALL_HINT) from exc
    return pygame


# --- raster primitives (in place on an (H, W, 3) uint8 image) --------------------------------


def _window(img: np.ndarray, r_lo: float, r_hi: float, c_lo: float, c_hi: float
            ) -> tuple[int, int, int, int] | None:
    h, w = img.shape[:2]
    a, b = max(0, math.floor(r_lo)), min(h, math.ceil(r_hi) + 1)
    c, d = max(0, math.floor(c_lo)), min(w, math.ceil(c_hi) + 1)
    return None if a >= b or c >= d else (a, b, c, d)


def _rect(img: np.ndarray, r_lo: float, r_hi: float, c_lo: float, c_hi: float,
          colour: tuple[int, int, int]) -> None:
    h, w = img.shape[:2]
    a, b = max(0, round(r_lo)), min(h, round(r_hi))
    c, d = max(0, round(c_lo)), min(w, round(c_hi))
    if a < b and c < d:
        img[a:b, c:d] = colour


def _segment(img: np.ndarray, p: np.ndarray, q: np.ndarray, width: float,
             colour: tuple[int, int, int]) -> None:
    """Pixels whose centre lies within width/2 of the segment p-q ((row, col) coordinates)."""
    r = 0.5 * width
    win = _window(img, min(p[0], q[0]) - r, max(p[0], q[0]) + r,
                  min(p[1], q[1]) - r, max(p[1], q[1]) + r)
    if win is None:
        return
    a, b, c, d = win
    rows = np.arange(a, b, dtype=np.float64)[:, None] - p[0]
    cols = np.arange(c, d, dtype=np.float64)[None, :] - p[1]
    dr, dc = q[0] - p[0], q[1] - p[1]
    n2 = dr * dr + dc * dc
    if n2 > 0.0:
        u = np.clip((rows * dr + cols * dc) / n2, 0.0, 1.0)
        er, ec = rows - u * dr, cols - u * dc
    else:
        er, ec = rows, cols
    img[a:b, c:d][er * er + ec * ec <= r * r] = colour


def _disc(img: np.ndarray, centre: np.ndarray, radius: float, colour: tuple[int, int, int],
          inner: float = 0.0) -> None:
    """A filled disc, or a ring between ``inner`` and ``radius`` [px]."""
    win = _window(img, centre[0] - radius, centre[0] + radius, centre[1] - radius,
                  centre[1] + radius)
    if win is None:
        return
    a, b, c, d = win
    d2 = ((np.arange(a, b, dtype=np.float64)[:, None] - centre[0]) ** 2
          + (np.arange(c, d, dtype=np.float64)[None, :] - centre[1]) ** 2)
    mask = d2 <= radius * radius
    if inner > 0.0:
        mask &= d2 >= inner * inner
    img[a:b, c:d][mask] = colour
