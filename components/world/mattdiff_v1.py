"""The simulator of MATT-Diff's first version where it differs from the paper's text [MD-v1].

MATT-Diff's first public version (CINAPSLab/MATT-Diff, commit fbff6f7) is the world in which the paper's
numbers were measured (DESIGN.md section 5b). This module holds the v1 version of each simulator function
that differs, beside the described one it replaces; `components/world/rules.py` picks one or the other per
switch of `world.variant` (params/world.py), once, when an environment is built. File:line references are
to that commit.

- `rejected_move_keeps_pose` -> `step_robot_v1` (described: `robot.step_robot`). v1 integrates the move
  and keeps it only if the end pose is collision-free, so a rejected move keeps the old pose, heading
  included (`envs/env_gym.py:373-375`), and the way between the two poses is never tested
  (`envs/env_gym.py:502-520`); ours tests the whole sweep and keeps the heading change of a rejected move.
- `sensor_v1` -> `in_fov_v1`, `visible_cells_v1`, `crop_geometry_v1` (described: `sensor.in_fov`,
  `sensor.visible_cells`, `observation.crop_geometry`), and 50 rays (`WorldParams` sets
  `world.sensor.n_rays`, `envs/env_gym.py:479`). v1's visible region is the polygon of `SDF_RT`
  (`utilities/utils.py:54-62`): the point INNER_CUT_PX out on the left edge, the ends of the rays, the point
  INNER_CUT_PX out on the right edge. The rays are aimed at points evenly spaced on the straight chord
  between the two edge rays' ends at the sensing radius, not on the arc (`raytracing`,
  `utilities/utils.py:66-73`). So v1 sees, within the occluded sector, only what lies between two chords:
  the inner one through the two INNER_CUT_PX edge points (the triangle robot / inner-left / inner-right is
  cut away, the robot's own cell with it) and the outer one through the two radius edge points. In the
  robot frame (u along the heading) that is the slab INNER_CUT_PX cos(fov/2) < u <= radius cos(fov/2)
  (`_in_chord_slab`), which needs fov < pi (checked at load). We keep our occlusion (rays evenly spread in
  angle, a point tested against its nearest ray) and intersect it with the slab. v1 fills the same
  polygon into its known map and the FoV channel (`envs/env_gym.py:93-105,137-142`) and hands it to the
  planners' maps (`planner.step(..., env.get_visible_region(), ...)`, `evals/eval_track.py:78`;
  `pursuer/mm_planner.py:657-667`), so detection, `seen`, `fov` and the observation's FoV channel all take
  the cut. Not reproduced: v1's DDA stepping and rounding, the straight polygon edges between ray ends,
  its vertex filter.
- `exact_measurements` is params only (`params/world.py` `V1_MEASUREMENTS`): meas_std_px = (0, 0) and the
  filters' R = 0.25 I (`envs/env_gym.py:397`, `utilities/KalmanFilter.py:44`). `sensor.measure` still
  draws its (J, 2) normals and scales them by zero, so z = y exactly and the sensor stream draws the same
  count as in the described world (the paired protocol, and `clone()`, are unchanged).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from components.world import observation as observation_mod
from components.world import robot as robot_mod
from components.world import sensor as sensor_mod
from params.world import ObservationParams, RobotParams, SensorParams

__all__ = ["INNER_CUT_PX", "crop_geometry_v1", "in_fov_v1", "step_robot_v1", "visible_cells_v1"]

INNER_CUT_PX = 10.0
"""Distance of the sector polygon's two inner points from the robot along the edge rays, px
(`SDF_RT(..., inner_r=10)`, `utilities/utils.py:54`) [MD-v1]."""


def step_robot_v1(
    footprint_ok: np.ndarray, pose: np.ndarray, action: np.ndarray, p: RobotParams
) -> tuple[np.ndarray, bool]:
    """One control period with v1's collision rule: only the end pose is tested, and a rejected move keeps
    the whole pose [MD-v1].

    v1 integrates the move (`SE2_kinematics`) and keeps the new pose only if its footprint's four corners lie
    on free cells (`check_collision`, `envs/env_gym.py:373-375,502-520`): the path between the two poses is
    never tested, so a move may cut a corner or cross a wall thinner than one step (up to 10.4 px), and a
    rejected move does not turn either. Ours tests every swept position and keeps the heading change. The end
    pose is tested here with the footprint grid (the 5 x 5 px square around the end cell free), v1's four
    corners of the same 5 x 5 px square up to rotation.

    Args:
        footprint_ok: (H, W) bool, `robot.footprint_free_cells(free, p.footprint_px)` of the plan.
        pose: (3,) (x px, y px, theta rad), current pose (not mutated).
        action: (2,) (v px/s, omega rad/s), clipped to the robot's bounds.
        p: robot parameters.

    Returns:
        (pose, moved): the new (3,) pose and whether the move was accepted; on a rejected move a copy of
        the old pose.

    Raises:
        ValueError: on a malformed pose or action.
    """
    new = robot_mod.integrate(pose, robot_mod.clip_action(action, p), p.tau)
    H, W = footprint_ok.shape
    c, r = math.floor(new[0]), math.floor(new[1])
    if 0 <= c < W and 0 <= r < H and footprint_ok[r, c]:
        return new, True
    return np.array(pose, dtype=np.float64), False


def _in_chord_slab(u: np.ndarray, p: SensorParams) -> np.ndarray:
    """Whether robot-frame forward offsets u (px) lie between v1's inner and outer chords [MD-v1].

    Both chords join two points at equal distance on the two edge rays, so each is a line u = r cos(fov/2)
    in the robot frame: r = INNER_CUT_PX for the inner cut (`utilities/utils.py:57-61`), r = radius_px for
    the far side (`utilities/utils.py:68-73`).
    """
    c = math.cos(0.5 * p.fov_rad)
    return (u > INNER_CUT_PX * c) & (u <= p.radius_px * c)


def _forward(dx: np.ndarray, dy: np.ndarray, theta: float) -> np.ndarray:
    """Offsets (dx, dy) px from the sensor origin projected on the heading theta rad, px."""
    return dx * math.cos(theta) + dy * math.sin(theta)


def in_fov_v1(points: np.ndarray, pose: np.ndarray, ray_lengths: np.ndarray, p: SensorParams) -> np.ndarray:
    """v1's detection test: inside our occluded sector and between v1's two chords [MD-v1].

    `envs/env_gym.py:387-392` detects a target iff it lies inside the `SDF_RT` polygon; offsets are taken
    from the sensor origin of `sensor.in_fov` (the centre of the robot's cell), so a cell is in
    `visible_cells_v1` iff this holds at its centre.

    Args:
        points: (J, 2) px positions (x, y); NaN rows are not visible.
        pose: (3,) (x px, y px, theta rad) robot pose.
        ray_lengths: (n_rays,) px from `sensor.cast_rays` at this pose.
        p: sensor parameters.

    Returns:
        (J,) bool.

    Raises:
        ValueError: on a malformed ``points`` or ``ray_lengths``.
    """
    visible = sensor_mod.in_fov(points, pose, ray_lengths, p)
    pts = np.where(visible[:, None], np.asarray(points, dtype=np.float64), 0.0)
    dx = pts[:, 0] - (math.floor(pose[0]) + 0.5)
    dy = pts[:, 1] - (math.floor(pose[1]) + 0.5)
    return visible & _in_chord_slab(_forward(dx, dy, float(pose[2])), p)


def visible_cells_v1(
    pose: np.ndarray, ray_lengths: np.ndarray, p: SensorParams, tables: sensor_mod.SensorTables
) -> np.ndarray:
    """The cells of v1's visible region: `sensor.visible_cells` between v1's two chords [MD-v1].

    v1 fills the same polygon into the known map, the FoV channel and the planners' maps
    (`envs/env_gym.py:93-105,137-142`, `pursuer/mm_planner.py:657-667`), so this feeds `seen` and `fov`.
    The robot's own cell lies in the inner cut and is not included.

    Args:
        pose: (3,) (x px, y px, theta rad), the robot inside the unpadded map.
        ray_lengths: (n_rays,) px from `sensor.cast_rays`.
        p: sensor parameters.
        tables: tables of the padded grid.

    Returns:
        (n,) int64 flat indices into the padded grid, without repeats (n may be 0).

    Raises:
        ValueError: if a ray length is not one that `sensor.cast_rays` returns.
    """
    cells = sensor_mod.visible_cells(pose, ray_lengths, p, tables)
    r, c = np.divmod(cells, tables.width)
    # cell centre minus the origin (the robot's cell centre): exact small integers, as in `in_fov_v1`
    dx = (c - (math.floor(pose[0]) + tables.pad)).astype(np.float64)
    dy = (r - (math.floor(pose[1]) + tables.pad)).astype(np.float64)
    return cells[_in_chord_slab(_forward(dx, dy, float(pose[2])), p)]


def crop_geometry_v1(p: ObservationParams, sensor: SensorParams) -> observation_mod.CropGeometry:
    """`observation.crop_geometry` with v1's FoV channel: pixels outside the chord slab are not in view.

    v1's FoV channel is the filled `SDF_RT` polygon (`envs/env_gym.py:137-142`) [MD-v1].

    Args:
        p: observation parameters (crop_px, map_px).
        sensor: sensor parameters (radius_px, fov_rad, n_rays).

    Returns:
        The crop geometry, fov_dist = +inf outside the slab.
    """
    geom = observation_mod.crop_geometry(p, sensor)
    fov_dist = np.where(_in_chord_slab(geom.u, sensor), geom.fov_dist, np.inf)  # u runs along the heading
    fov_dist.setflags(write=False)
    return dataclasses.replace(geom, fov_dist=fov_dist)
