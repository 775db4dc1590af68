"""Pure-pursuit path tracking: a waypoint path to one unicycle action (v, omega) per control step.

Pure pursuit (Coulter 1992, CMU-RI-TR-92-01): steer on the circle through the robot and a lookahead
point on the path, curvature kappa = 2 sin(alpha) / L_d for a heading error alpha to a point L_d away.
Our variant [R]: the lookahead point never passes the end of the current path segment, so corners of the
path (which RRT* places around obstacles) are not cut; a heading error above `turn_in_place_rad` (the
point is beside or behind the robot) is removed by turning in place; speed falls with the heading error,
near the final waypoint and before a sharp vertex (so one step never overshoots it); and an action whose
swept footprint would collide is slowed down or turned in place (the simulator rejects colliding moves,
see `components/world/robot.py`).

Poses are (x px, y px, theta rad) in the image frame; actions (v px/s, omega rad/s).
"""

from __future__ import annotations

import math

import numpy as np

from components.world import robot as robot_mod
from params.experts import PlannerParams
from params.world import RobotParams


def _wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi), rad."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def turn_towards(pose: np.ndarray, target_xy: np.ndarray, robot: RobotParams) -> np.ndarray:
    """Turn in place towards a point, as far as one control period allows.

    Args:
        pose: (3,) (x px, y px, theta rad).
        target_xy: (2,) px point (x, y) to face.
        robot: robot limits (omega_max rad/s, tau s).

    Returns:
        (2,) action (0, omega) with |omega| <= omega_max and omega * tau the heading error when reachable.
    """
    alpha = _wrap(math.atan2(target_xy[1] - pose[1], target_xy[0] - pose[0]) - pose[2])
    return np.array([0.0, float(np.clip(alpha / robot.tau, -robot.omega_max, robot.omega_max))])


def steer_to(pose: np.ndarray, point_xy: np.ndarray, speed_cap: float, p: PlannerParams, robot: RobotParams):
    """One pure-pursuit action towards a point: the arc through it, slowed for heading error.

    Args:
        pose: (3,) (x px, y px, theta rad).
        point_xy: (2,) px lookahead point (x, y).
        speed_cap: largest forward speed allowed for this step, px/s (e.g. to stop at the goal).
        p: planner parameters (turn_in_place_rad).
        robot: robot limits (v_max px/s, omega_max rad/s, tau s).

    Returns:
        (2,) action (v px/s, omega rad/s) within the robot's limits.
    """
    dx, dy = point_xy[0] - pose[0], point_xy[1] - pose[1]
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return np.zeros(2)
    alpha = _wrap(math.atan2(dy, dx) - pose[2])
    if abs(alpha) > p.turn_in_place_rad:
        return turn_towards(pose, point_xy, robot)
    kappa = 2.0 * math.sin(alpha) / dist
    v = robot.v_max * (1.0 - abs(alpha) / p.turn_in_place_rad)
    v = min(v, max(speed_cap, 0.0))
    omega = v * kappa
    if abs(omega) > robot.omega_max:
        omega = math.copysign(robot.omega_max, omega)
        v = robot.omega_max / abs(kappa)
    return np.array([v, omega])


def _closest_on_segment(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """(fraction along a -> b, distance px) of the point of segment ab closest to q."""
    d = b - a
    L2 = float(d @ d)
    s = 0.0 if L2 == 0.0 else min(max(float((q - a) @ d) / L2, 0.0), 1.0)
    return s, float(np.hypot(*(a + s * d - q)))


def advance_segment(pose: np.ndarray, path: np.ndarray, seg: int, p: PlannerParams) -> int:
    """Progress along the path: the segment the robot is on, never moving backwards.

    Args:
        pose: (3,) (x px, y px, theta rad).
        path: (P, 2) px waypoints, P >= 2.
        seg: current segment index, 0 <= seg <= P - 2.
        p: planner parameters (waypoint_reach_px).

    Returns:
        The new segment index: past every segment whose end vertex is within waypoint_reach_px, and onto a
        later segment (up to three ahead) when the robot is closer to it.
    """
    q = pose[:2]
    last = len(path) - 2
    seg = min(max(seg, 0), last)
    while seg < last and np.hypot(*(path[seg + 1] - q)) < p.waypoint_reach_px:
        seg += 1
    best, best_d = seg, _closest_on_segment(path[seg], path[seg + 1], q)[1]
    for k in range(seg + 1, min(seg + 4, last + 1)):
        d = _closest_on_segment(path[k], path[k + 1], q)[1]
        if d < best_d:
            best, best_d = k, d
    return best


def pure_pursuit(
    pose: np.ndarray, path: np.ndarray, seg: int, p: PlannerParams, robot: RobotParams
) -> tuple[np.ndarray, int]:
    """One pure-pursuit action along a waypoint path.

    Args:
        pose: (3,) (x px, y px, theta rad).
        path: (P, 2) px waypoints (x, y), P >= 2; the last one is the goal.
        seg: segment index reached so far (0 for a new path).
        p: planner parameters (lookahead_px, waypoint_reach_px, turn_in_place_rad, sharp_turn_rad,
            goal_tolerance_px).
        robot: robot limits (v_max px/s, omega_max rad/s, tau s).

    Returns:
        ((2,) action (v px/s, omega rad/s) within the limits, new segment index). The action is (0, 0)
        once the robot is within goal_tolerance_px of the goal.

    Raises:
        ValueError: for a path that is not (P, 2) with P >= 2.
    """
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
        raise ValueError(f"path must be (P, 2) px with P >= 2, got {path.shape}")
    q = np.asarray(pose[:2], dtype=np.float64)
    to_goal = float(np.hypot(*(path[-1] - q)))
    if to_goal < p.goal_tolerance_px:
        return np.zeros(2), len(path) - 2
    seg = advance_segment(pose, path, seg, p)
    a, b = path[seg], path[seg + 1]
    s, _ = _closest_on_segment(a, b, q)
    L = float(np.hypot(*(b - a)))
    along = min(s * L + p.lookahead_px, L)
    point = b if L == 0.0 else a + (b - a) * (along / L)
    if np.hypot(*(point - q)) < 1e-6:
        point = b
    cap = to_goal / robot.tau
    if seg < len(path) - 2:
        d_in, d_out = b - a, path[seg + 2] - b
        turn = abs(_wrap(math.atan2(d_out[1], d_out[0]) - math.atan2(d_in[1], d_in[0])))
        if turn > p.sharp_turn_rad:
            cap = min(cap, float(np.hypot(*(b - q))) / robot.tau)
    return steer_to(pose, point, cap, p, robot), seg


def guard_action(
    footprint_ok: np.ndarray, pose: np.ndarray, action: np.ndarray, robot: RobotParams
) -> np.ndarray:
    """Slow an action down until its swept footprint stays free (the simulator's collision rule).

    Args:
        footprint_ok: (H, W) bool, `robot.footprint_free_cells(free, footprint_px)` of the plan.
        pose: (3,) (x px, y px, theta rad).
        action: (2,) (v px/s, omega rad/s) within the limits.
        robot: robot parameters (tau s).

    Returns:
        (2,) the action itself, or with v halved (twice), or with v = 0 (turning never collides).
    """
    v, omega = float(action[0]), float(action[1])
    H, W = footprint_ok.shape
    for scale in (1.0, 0.5, 0.25):
        if v * scale <= 0.0:
            break
        sweep = robot_mod.swept_positions(pose, np.array([v * scale, omega]), robot.tau)
        c = np.floor(sweep[:, 0]).astype(np.int64)
        r = np.floor(sweep[:, 1]).astype(np.int64)
        if c.min() >= 0 and r.min() >= 0 and c.max() < W and r.max() < H and footprint_ok[r, c].all():
            return np.array([v * scale, omega])
    return np.array([0.0, omega])
