"""MATT-Diff v1's simulator (components/world/mattdiff_v1.py) and its selection (components/world/rules.py).

Cases, each run through `TrackingEnv` so the selection is tested with the mechanism: a rejected move keeps
the old heading in v1 and turns in ours; v1's measurements are the true positions, the filter equals a
filterpy filter with R = 0.25 I, and the sensor stream draws as many normals as in the described world;
a target 5 px straight ahead is in v1's inner cut (not detected, not in `seen`, `fov` or the FoV channel)
but visible in ours, one 50 px ahead is visible in both; the far side of v1's sector is the chord; v1's
cell mask equals its detection test at every cell centre; v1 casts 50 rays everywhere they are read; a
clone of a v1 env steps exactly as the original; no switch on gives the described functions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from components.world import mattdiff_v1, rules
from components.world.env import TrackingEnv, stack_snapshots
from components.world.grid import FloorPlan
from components.world.sensor import measure, measurement_cov, visible_region
from params.horizons import HorizonParams
from params.world import ObservationParams, SensorParams, WorldParams, WorldVariantParams

OBS = ObservationParams(map_px=64)
DESCRIBED = WorldParams(observation=OBS)
SENSOR_V1 = WorldParams(observation=OBS, variant=WorldVariantParams(sensor_v1=True))
V1 = WorldParams(observation=OBS, variant=WorldVariantParams(preset="mattdiff_v1"))


def _plan(wall: bool = True) -> FloorPlan:
    free = np.ones((240, 400), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    if wall:
        free[:, 300:310] = False
    return FloorPlan("v1-room", free, 100.0, "procedural")


def _actions(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 13, n), rng.uniform(-1.2, 1.2, n)], axis=1)


@pytest.mark.parametrize(("variant", "turns"), [(WorldVariantParams(), True), (V1.variant, False)])
def test_rejected_move_keeps_the_old_heading_in_v1_and_turns_in_ours(variant, turns):
    world = WorldParams(observation=OBS, variant=variant)
    env = TrackingEnv(_plan(), world, HorizonParams(), seed=0)
    env.pose = np.array([294.5, 120.5, 0.0])  # footprint x 292..296, one step ends in the wall at x = 300
    env.step(np.array([13.0, 1.0]))
    np.testing.assert_array_equal(env.pose[:2], [294.5, 120.5])
    assert env.pose[2] == (pytest.approx(1.0 * world.robot.tau) if turns else 0.0)


@pytest.mark.parametrize(("variant", "crosses"), [(WorldVariantParams(), False), (V1.variant, True)])
def test_v1_tests_only_the_end_pose_so_a_move_crosses_a_thin_wall(variant, crosses):
    """envs/env_gym.py:502-520 tests the end pose's corners only: a 10.4 px step over a 2 px wall whose end
    pose is free is accepted in v1; ours sweeps the move and rejects it."""
    free = np.ones((240, 400), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    free[:, 200:202] = False
    plan = FloorPlan("thin-wall", free, 100.0, "procedural")
    world = WorldParams(observation=OBS, variant=variant)
    env = TrackingEnv(plan, world, HorizonParams(), seed=0)
    env.pose = np.array([194.5, 120.5, 0.0])  # footprint 192..196; 10.4 px on: 204.9, footprint 202..206
    env.step(np.array([13.0, 0.0]))
    assert env.pose[0] == (pytest.approx(194.5 + 13.0 * world.robot.tau) if crosses else 194.5)


def test_v1_move_is_the_described_move_when_accepted():
    env = TrackingEnv(_plan(), V1, HorizonParams(), seed=0)
    env.pose = np.array([100.5, 120.5, 0.0])
    env.step(np.array([13.0, 0.0]))
    np.testing.assert_allclose(env.pose, [100.5 + 13.0 * V1.robot.tau, 120.5, 0.0])


def test_exact_measurements_params():
    world = WorldParams(variant=WorldVariantParams(exact_measurements=True))
    assert world.sensor.meas_std_px == (0.0, 0.0)
    np.testing.assert_array_equal(measurement_cov(world.sensor), 0.25 * np.eye(2))
    y = np.array([[10.25, 20.5], [np.nan, np.nan], [-3.0, 7.125]])
    rng, described_rng = np.random.default_rng(3), np.random.default_rng(3)
    np.testing.assert_array_equal(measure(y, world.sensor, rng), y)
    measure(y, DESCRIBED.sensor, described_rng)
    assert rng.bit_generator.state == described_rng.bit_generator.state  # same draws as the described world


def test_exact_measurements_update_equals_filterpy_with_r_quarter_identity():
    world = WorldParams(
        observation=OBS, sensor=SensorParams(fov_rad=2.0), variant=WorldVariantParams(exact_measurements=True)
    )
    env = TrackingEnv(_plan(wall=False), world, HorizonParams(), seed=7)
    described = TrackingEnv(
        _plan(wall=False), WorldParams(observation=OBS, sensor=SensorParams(fov_rad=2.0)), HorizonParams(), 7
    )
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.x, kf.P = env.mu[0].copy(), env.Sigma[0].copy()
    kf.F = kf.H = np.eye(2)
    kf.Q, kf.R = np.diag(world.beliefs.Q_diag), 0.25 * np.eye(2)
    updates = 0
    for a in _actions(250, 3):
        env.step(a)
        described.step(a)
        kf.predict()
        if env.detected[0]:
            kf.update(env.x_true[0].copy())  # z is the true position
            updates += 1
        np.testing.assert_allclose(env.mu[0], kf.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(env.Sigma[0], kf.P, rtol=1e-9, atol=1e-9)
    assert updates > 5
    # the paired protocol: the same target motion and the same position in the sensor stream
    np.testing.assert_array_equal(env.x_true, described.x_true)
    assert env._rng_sensor.bit_generator.state == described._rng_sensor.bit_generator.state


def _place(env: TrackingEnv, pose: np.ndarray, ahead_px: tuple[float, ...]) -> None:
    """Put the robot at pose and target slot k ahead_px[k] straight ahead; other slots behind the robot."""
    env.pose = pose
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    x = np.tile(pose[:2] - 100.0 * heading, (env.J, 1))
    for k, d in enumerate(ahead_px):
        x[k] = pose[:2] + d * heading
    env.x_true = np.where(env.exist[:, None], x, np.nan)


@pytest.mark.parametrize(("world", "near_visible"), [(DESCRIBED, True), (SENSOR_V1, False), (V1, False)])
def test_a_target_5px_ahead_is_cut_away_in_v1_one_50px_ahead_is_seen_in_both(world, near_visible):
    env = TrackingEnv(_plan(wall=False), world, HorizonParams(), seed=1)
    assert env.n_targets >= 2
    _place(env, np.array([100.5, 120.5, 0.0]), (5.0, 50.0))
    env.step(np.zeros(2))  # the robot stays; the targets' walk moves them about 1 px
    ahead = env.x_true[:2] - env.pose[:2]
    assert abs(ahead[0, 0] - 5.0) < 3.0 and abs(ahead[1, 0] - 50.0) < 3.0
    assert bool(env.detected[0]) is near_visible
    assert bool(env.detected[1])
    # seen and fov take the same cut: the cells 5 and 50 px ahead of the robot
    for grid in (env.fov, env.seen):
        assert bool(grid[120, 105]) is near_visible and bool(grid[120, 150])
    # the observation's FoV channel too: the pixel nearest (u, v) = (6, 2) px, and one 50 px ahead
    geom, fov = env._geom, env.observation().map[-1, 3].ravel()
    near = np.argmin(np.hypot(geom.u - 6.0, geom.v - 2.0))
    far = np.argmin(np.hypot(geom.u - 50.0, geom.v - 2.0))
    assert bool(fov[near]) is near_visible and bool(fov[far])


@pytest.mark.parametrize(("world", "visible"), [(DESCRIBED, True), (SENSOR_V1, False)])
def test_the_far_side_of_the_v1_sector_is_the_chord(world, visible):
    """A point 190 px ahead lies inside the arc (200 px) but beyond v1's chord (200 cos 0.5 = 175.5 px)."""
    free = np.ones((240, 400), dtype=bool)
    pose = np.array([100.5, 120.5, 0.0])
    lengths, _ = visible_region(free, pose, world.sensor)
    got = rules.world_rules(world.variant).in_fov(
        np.array([[290.5, 120.5], [270.5, 120.5]]), pose, lengths, world.sensor
    )
    assert bool(got[0]) is visible and bool(got[1])


@pytest.mark.parametrize("pose", [np.array([150.3, 120.8, 0.4]), np.array([250.6, 60.2, 2.9])])
def test_v1_cells_are_its_detection_test_at_every_cell_centre(pose):
    free = _plan().free.copy()
    free[100:110, 180:200] = False  # an occluder in view
    env = TrackingEnv(FloorPlan("occluded", free, 100.0, "procedural"), SENSOR_V1, HorizonParams(), seed=0)
    env.pose = pose
    env.step(np.zeros(2))
    H, W = free.shape
    r, c = np.mgrid[0:H, 0:W]
    centres = np.stack([c.ravel() + 0.5, r.ravel() + 0.5], axis=1)
    want = mattdiff_v1.in_fov_v1(centres, env.pose, env.ray_lengths, SENSOR_V1.sensor).reshape(H, W)
    np.testing.assert_array_equal(env.fov, want)
    assert want.sum() > 1000
    cut = rules.DESCRIBED.in_fov(centres, env.pose, env.ray_lengths, SENSOR_V1.sensor).reshape(H, W) & ~want
    assert cut.any() and not want[int(pose[1]), int(pose[0])]  # the inner cut takes the robot's own cell


@pytest.mark.parametrize(("world", "rays"), [(DESCRIBED, 64), (SENSOR_V1, 50), (V1, 50)])
def test_v1_casts_50_rays_wherever_they_are_read(world, rays):
    env = TrackingEnv(_plan(), world, HorizonParams(), seed=0)
    assert world.sensor.n_rays == rays
    assert env.ray_lengths.shape == (rays,) and env._tables.rel_angles.shape == (rays,)
    assert env._geom.fov_ray.max() == rays - 1


def test_a_clone_of_a_v1_env_steps_exactly_as_the_original():
    env = TrackingEnv(_plan(), V1, HorizonParams(), seed=4)
    for a in _actions(40, 1):
        env.step(a)
    twin = env.clone()
    assert twin._rules is env._rules
    acts = _actions(80, 2)
    runs = []
    for e in (env, twin):
        snaps = []
        for a in acts:
            e.step(a)
            snaps.append(e.snapshot())
        runs.append(stack_snapshots(snaps))
    for name in ("pose", "x_true", "mu", "Sigma", "detected"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))
    np.testing.assert_array_equal(env.seen, twin.seen)
    np.testing.assert_array_equal(env.observation().map, twin.observation().map)


def test_rules_follow_the_switches():
    assert rules.world_rules(WorldVariantParams()) is rules.DESCRIBED
    v1 = rules.world_rules(WorldVariantParams(preset="mattdiff_v1"))
    assert v1.step_robot is mattdiff_v1.step_robot_v1 and v1.in_fov is mattdiff_v1.in_fov_v1
    assert (
        v1.visible_cells is mattdiff_v1.visible_cells_v1 and v1.crop_geometry is mattdiff_v1.crop_geometry_v1
    )
    move_only = rules.world_rules(WorldVariantParams(rejected_move_keeps_pose=True))
    assert move_only.step_robot is mattdiff_v1.step_robot_v1 and move_only.in_fov is rules.DESCRIBED.in_fov
    with pytest.raises(TypeError, match="WorldVariantParams"):
        rules.world_rules(V1)
