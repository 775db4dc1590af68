"""Which simulator functions an environment runs: the paper's text or MATT-Diff v1's, per switch.

The one place where `world.variant` (params/world.py) chooses between the described simulator
(`robot.py`, `sensor.py`, `observation.py`) and MATT-Diff v1's (`mattdiff_v1.py`) [MD-v1]. `TrackingEnv`
builds its `WorldRules` once at construction and calls only its functions, so neither the environment nor
the described modules test a switch. The table, described | v1:

    switch                      field          described                  MATT-Diff v1
    rejected_move_keeps_pose    step_robot     robot.step_robot           mattdiff_v1.step_robot_v1
    sensor_v1                   in_fov         sensor.in_fov              mattdiff_v1.in_fov_v1
    sensor_v1                   visible_cells  sensor.visible_cells       mattdiff_v1.visible_cells_v1
    sensor_v1                   crop_geometry  observation.crop_geometry  mattdiff_v1.crop_geometry_v1

`sensor_v1`'s 50 rays and `exact_measurements` (z = y, R = 0.25 I) are sensor params, which
`WorldParams` sets from the switches at load.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from components.world import mattdiff_v1
from components.world import observation as observation_mod
from components.world import robot as robot_mod
from components.world import sensor as sensor_mod
from params.world import ObservationParams, RobotParams, SensorParams, WorldVariantParams

__all__ = ["DESCRIBED", "WorldRules", "world_rules"]


@dataclass(frozen=True)
class WorldRules:
    """The simulator functions that have a MATT-Diff v1 version (signatures of the described ones)."""

    step_robot: Callable[[np.ndarray, np.ndarray, np.ndarray, RobotParams], tuple[np.ndarray, bool]]
    """(footprint_ok, pose, action, p) -> (pose, moved): one control period with collision handling."""
    in_fov: Callable[[np.ndarray, np.ndarray, np.ndarray, SensorParams], np.ndarray]
    """(points, pose, ray_lengths, p) -> (J,) bool: the detection test p(y) in F(x_t) of eq. (1)."""
    visible_cells: Callable[[np.ndarray, np.ndarray, SensorParams, sensor_mod.SensorTables], np.ndarray]
    """(pose, ray_lengths, p, tables) -> flat padded-grid cells of F(x_t), for `seen` and `fov`."""
    crop_geometry: Callable[[ObservationParams, SensorParams], observation_mod.CropGeometry]
    """(p, sensor) -> the observation's crop geometry, whose fov_dist draws the FoV channel."""


DESCRIBED = WorldRules(
    step_robot=robot_mod.step_robot,
    in_fov=sensor_mod.in_fov,
    visible_cells=sensor_mod.visible_cells,
    crop_geometry=observation_mod.crop_geometry,
)
"""The world of the paper's text (DESIGN.md section 3)."""


def world_rules(variant: WorldVariantParams) -> WorldRules:
    """The simulator functions of a world variant, one switch at a time (the table in the module docstring).

    Args:
        variant: `world.variant`, its switches resolved at load.

    Returns:
        The rules; `DESCRIBED` itself when no simulator switch is on.

    Raises:
        TypeError: if ``variant`` is not a WorldVariantParams.
    """
    if not isinstance(variant, WorldVariantParams):
        raise TypeError(f"variant must be a WorldVariantParams (world.variant), got {type(variant).__name__}")
    if not (variant.rejected_move_keeps_pose or variant.sensor_v1):
        return DESCRIBED
    v1_sensor = bool(variant.sensor_v1)
    return WorldRules(
        step_robot=mattdiff_v1.step_robot_v1 if variant.rejected_move_keeps_pose else robot_mod.step_robot,
        in_fov=mattdiff_v1.in_fov_v1 if v1_sensor else sensor_mod.in_fov,
        visible_cells=mattdiff_v1.visible_cells_v1 if v1_sensor else sensor_mod.visible_cells,
        crop_geometry=mattdiff_v1.crop_geometry_v1 if v1_sensor else observation_mod.crop_geometry,
    )
