"""Unicycle robot: the dynamics x_{t+1} = f(x_t, u_t) of paper section III-A, with a square footprint.

State (x px, y px, theta rad) in the image frame of `components/world/grid.py`; action u = (v px/s,
omega rad/s), clipped to [0, v_max] x [-omega_max, omega_max] [MD]. Over one control period tau the
action is held constant and the motion is integrated exactly on SE(2):

    theta' = theta + omega tau
    x'     = x + v tau cos(theta + omega tau / 2) sinc(omega tau / 2)
    y'     = y + v tau sin(theta + omega tau / 2) sinc(omega tau / 2)

with sinc(a) = sin(a) / a. This is the usual (v / omega)(sin(theta') - sin(theta)) form rewritten with
the half-angle identity, so it has no 1 / omega singularity and becomes the straight line v tau
(cos theta, sin theta) as omega -> 0 without a branch.

Grid convention: cell (row r, column c) covers [c, c + 1) x [r, r + 1) px, so a point (x, y) lies in cell
(floor(y), floor(x)) and the cell centre is (c + 0.5, r + 0.5). The footprint of side s at (x, y) is the
s x s block of cells with columns floor(x) - (s - 1) // 2 .. floor(x) + s // 2 (rows likewise).

Collision [MD]: a move whose footprint would overlap an obstacle cell or leave the map is rejected.
Two choices of ours [R]:
- The sweep is checked, not only the end pose: the footprint is tested at points along the arc at most
  1 px apart, so a fast move cannot tunnel through a wall thinner than the step (PNG maps have 1-3 px
  walls, one step is up to v_max tau = 10.4 px).
- On a rejected move the position stays but the heading still turns to theta + omega tau. A robot facing
  a wall can then turn away with any action, instead of being stuck until it is given v = 0.
"""

from __future__ import annotations

import math

import numpy as np

from params.world import RobotParams

__all__ = [
    "clip_action",
    "footprint_free",
    "footprint_free_cells",
    "integrate",
    "step_robot",
    "swept_positions",
    "wrap_angle",
]


def wrap_angle(theta: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle to [-pi, pi).

    Args:
        theta: angle(s), rad, any shape.

    Returns:
        The same angle(s) in [-pi, pi), rad.
    """
    return (np.asarray(theta) + math.pi) % (2.0 * math.pi) - math.pi


def _check_pose(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise ValueError(f"pose must be a finite (3,) array (x px, y px, theta rad), got {pose!r}")
    return pose


def _check_action(action: np.ndarray) -> np.ndarray:
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (2,) or not np.isfinite(action).all():
        raise ValueError(f"action must be a finite (2,) array (v px/s, omega rad/s), got {action!r}")
    return action


def clip_action(action: np.ndarray, p: RobotParams) -> np.ndarray:
    """Clip an action to the admissible box [0, v_max] x [-omega_max, omega_max] [MD].

    Args:
        action: (2,) (v px/s, omega rad/s), finite.
        p: robot parameters (v_max, omega_max).

    Returns:
        (2,) float64, the clipped action (a new array).

    Raises:
        ValueError: if ``action`` is not a finite (2,) array.
    """
    action = _check_action(action)
    return np.array([min(max(action[0], 0.0), p.v_max), min(max(action[1], -p.omega_max), p.omega_max)])


def _check_tau(tau: float) -> None:
    if not (math.isfinite(tau) and tau >= 0.0):
        raise ValueError(f"tau must be finite and >= 0 s, got {tau}")


def _arc(pose: np.ndarray, v: float, omega: float, s: np.ndarray) -> np.ndarray:
    """Positions (n, 2) px after times s (n,) s > 0 on the arc of the module docstring (no checks)."""
    half = 0.5 * omega * s
    sinc = np.ones_like(half)
    np.divide(np.sin(half), half, out=sinc, where=half != 0.0)
    arc = v * s * sinc
    mid = pose[2] + half
    return np.stack([pose[0] + arc * np.cos(mid), pose[1] + arc * np.sin(mid)], axis=1)


def integrate(pose: np.ndarray, action: np.ndarray, tau: float) -> np.ndarray:
    """Exact SE(2) unicycle integration of a constant action over tau (robot dynamics f of section III-A).

    The action is used as given (clip it first with `clip_action`); negative v drives backwards.

    Args:
        pose: (3,) (x px, y px, theta rad).
        action: (2,) (v px/s, omega rad/s).
        tau: integration time, s, >= 0.

    Returns:
        (3,) float64 new pose, theta wrapped to [-pi, pi).

    Raises:
        ValueError: on a malformed pose or action, or a negative or non-finite tau.
    """
    pose = _check_pose(pose)
    v, omega = _check_action(action)
    _check_tau(tau)
    xy = _arc(pose, v, omega, np.array([tau]))[0]
    return np.array([xy[0], xy[1], float(wrap_angle(pose[2] + omega * tau))])


def swept_positions(pose: np.ndarray, action: np.ndarray, tau: float, spacing_px: float = 1.0) -> np.ndarray:
    """Positions along the exact arc of `integrate`, at most ``spacing_px`` apart, end point included.

    Args:
        pose: (3,) (x px, y px, theta rad).
        action: (2,) (v px/s, omega rad/s).
        tau: integration time, s, >= 0.
        spacing_px: largest arc length between consecutive positions, px, > 0.

    Returns:
        (n, 2) float64 positions (x px, y px), n >= 1; row -1 equals the position of `integrate` exactly.

    Raises:
        ValueError: on malformed inputs or a non-positive spacing.
    """
    pose = _check_pose(pose)
    v, omega = _check_action(action)
    _check_tau(tau)
    if not spacing_px > 0.0:
        raise ValueError(f"spacing_px must be > 0 px, got {spacing_px}")
    n = max(1, math.ceil(abs(v) * tau / spacing_px))
    return _arc(pose, v, omega, tau * (np.arange(1, n + 1) / n))  # the last time is tau exactly


def footprint_free(free: np.ndarray, x: float | np.ndarray, y: float | np.ndarray, size: int) -> bool:
    """True iff the size x size footprint at every given position lies on free cells inside the map.

    Args:
        free: (H, W) bool occupancy grid, True = free.
        x: position(s), px, a scalar or an array (the same shape as ``y``).
        y: position(s), px.
        size: footprint side, cells, >= 1.

    Returns:
        True iff no footprint touches an obstacle cell or leaves the grid.

    Raises:
        ValueError: on a non-2-D grid, mismatched positions, non-finite positions or size < 1.
    """
    if free.ndim != 2 or free.dtype != np.bool_:
        raise ValueError(f"free must be an (H, W) bool grid, got {free.dtype} {free.shape}")
    if size < 1:
        raise ValueError(f"footprint size must be >= 1 cell, got {size}")
    xs = np.atleast_1d(np.asarray(x, dtype=np.float64))
    ys = np.atleast_1d(np.asarray(y, dtype=np.float64))
    if xs.shape != ys.shape or not (np.isfinite(xs).all() and np.isfinite(ys).all()):
        raise ValueError(f"x and y must be finite and of one shape, got {xs.shape} and {ys.shape}")
    H, W = free.shape
    c0 = np.floor(xs.ravel()).astype(np.int64) - (size - 1) // 2
    r0 = np.floor(ys.ravel()).astype(np.int64) - (size - 1) // 2
    if c0.min() < 0 or r0.min() < 0 or c0.max() + size > W or r0.max() + size > H:
        return False
    k = np.arange(size)
    rows = r0[:, None, None] + k[None, :, None]
    cols = c0[:, None, None] + k[None, None, :]
    return bool(free[rows, cols].all())


def footprint_free_cells(free: np.ndarray, size: int) -> np.ndarray:
    """Cells (r, c) whose centre is a collision-free footprint position (a summed-area-table erosion).

    Args:
        free: (H, W) bool occupancy grid, True = free.
        size: footprint side, cells, >= 1.

    Returns:
        (H, W) bool, True iff `footprint_free(free, c + 0.5, r + 0.5, size)`.

    Raises:
        ValueError: on a non-2-D grid or size < 1.
    """
    if free.ndim != 2 or free.dtype != np.bool_:
        raise ValueError(f"free must be an (H, W) bool grid, got {free.dtype} {free.shape}")
    if size < 1:
        raise ValueError(f"footprint size must be >= 1 cell, got {size}")
    H, W = free.shape
    lo, hi = (size - 1) // 2, size // 2
    blocked = np.pad(~free, ((lo, hi), (lo, hi)), constant_values=True).astype(np.int32)
    sat = np.zeros((blocked.shape[0] + 1, blocked.shape[1] + 1), dtype=np.int32)
    sat[1:, 1:] = blocked.cumsum(0).cumsum(1)
    window = sat[size:, size:] - sat[:-size, size:] - sat[size:, :-size] + sat[:-size, :-size]
    assert window.shape == (H, W)
    return window == 0


def step_robot(
    footprint_ok: np.ndarray, pose: np.ndarray, action: np.ndarray, p: RobotParams
) -> tuple[np.ndarray, bool]:
    """One control period: clip the action, integrate exactly over tau, reject a colliding sweep.

    Args:
        footprint_ok: (H, W) bool, `footprint_free_cells(free, p.footprint_px)` of the plan (precomputed
            once, so the sweep test is one lookup per swept position).
        pose: (3,) (x px, y px, theta rad), current pose.
        action: (2,) (v px/s, omega rad/s), clipped here to the robot's bounds.
        p: robot parameters (v_max, omega_max, tau, footprint_px).

    Returns:
        (pose, moved): the new (3,) pose and whether the translation was accepted. On a rejected move the
        position is unchanged and the heading is the integrated one (see the module docstring).
    """
    v, omega = clip_action(action, p)
    pose = _check_pose(pose)
    theta = float(wrap_angle(pose[2] + omega * p.tau))
    if v == 0.0:
        return np.array([pose[0], pose[1], theta]), True
    n = math.ceil(v * p.tau)  # sweep points at most 1 px apart
    sweep = _arc(pose, v, omega, p.tau * (np.arange(1, n + 1) / n))
    H, W = footprint_ok.shape
    c = np.floor(sweep[:, 0]).astype(np.int64)
    r = np.floor(sweep[:, 1]).astype(np.int64)
    inside = c.min() >= 0 and r.min() >= 0 and c.max() < W and r.max() < H
    if inside and footprint_ok[r, c].all():
        return np.array([sweep[-1, 0], sweep[-1, 1], theta]), True
    return np.array([pose[0], pose[1], theta]), False
