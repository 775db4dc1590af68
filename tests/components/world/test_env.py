"""TrackingEnv (components/world/env.py): reset state, determinism, the paired protocol, beliefs.

Cases: the state after reset (prior beliefs, existing slots, robot on a free footprint); the same seed and
actions give identical states and observations, `reset()` replays the episode; the same seed with other
actions gives the same target trajectories; the robot never collides; the Kalman beliefs stay symmetric PSD
and a continuously detected target's belief converges to the truth; the env's belief equals a filterpy
filter fed the same measurements; seen contains every view; malformed inputs are rejected.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from components.world.env import TrackingEnv, stack_snapshots
from components.world.grid import FloorPlan
from components.world.robot import footprint_free
from components.world.sensor import measure
from params.horizons import HorizonParams
from params.world import ObservationParams, SensorParams, TargetParams, WorldParams

WORLD = WorldParams(observation=ObservationParams(map_px=64))


def _plan() -> FloorPlan:
    free = np.ones((320, 460), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    free[:200, 220:232] = False  # a wall with a gap below it
    free[240:260, 80:120] = False
    return FloorPlan("test-house", free, 100.0, "procedural")


def _actions(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 13, n), rng.uniform(-1.2, 1.2, n)], axis=1)


def _run(env: TrackingEnv, actions: np.ndarray) -> list:
    out = [env.snapshot()]
    for a in actions:
        env.step(a)
        out.append(env.snapshot())
    return out


def test_state_after_reset():
    plan = _plan()
    env = TrackingEnv(plan, WORLD, HorizonParams(), seed=0)
    H, W = plan.shape
    assert env.t == 0 and env.J == WORLD.targets.n_max
    assert WORLD.targets.n_min <= env.n_targets <= WORLD.targets.n_max
    np.testing.assert_array_equal(env.exist, np.arange(env.J) < env.n_targets)
    assert np.isfinite(env.x_true[env.exist]).all() and np.isnan(env.x_true[~env.exist]).all()
    np.testing.assert_array_equal(env.mu, np.tile([W / 2, H / 2], (env.J, 1)))
    np.testing.assert_array_equal(env.Sigma, np.tile(np.diag([300.0**2, 200.0**2]), (env.J, 1, 1)))
    assert not env.detected.any() and (env.last_detect_t == -1).all()
    assert footprint_free(plan.free, env.pose[0], env.pose[1], WORLD.robot.footprint_px)
    assert env.visits.sum() == WORLD.robot.footprint_px**2 and env.visits.dtype == np.float32
    assert env.seen.shape == (H, W) and env.seen[int(env.pose[1]), int(env.pose[0])]
    assert env.fov.shape == (H, W) and (env.seen >= env.fov).all()


def test_same_seed_same_actions_identical():
    acts = _actions(150, 1)
    a, b = (
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=5),
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=5),
    )
    ta, tb = stack_snapshots(_run(a, acts)), stack_snapshots(_run(b, acts))
    for name in ("pose", "x_true", "exist", "mu", "Sigma", "detected"):
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name))
    np.testing.assert_array_equal(a.seen, b.seen)
    np.testing.assert_array_equal(a.observation().map, b.observation().map)
    a.reset()
    tr = stack_snapshots(_run(a, acts))
    np.testing.assert_array_equal(tr.mu, ta.mu)
    np.testing.assert_array_equal(tr.pose, ta.pose)


def test_seed_sequence_is_accepted_and_not_mutated():
    ss = np.random.SeedSequence(42)
    a = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=ss)
    b = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=ss)
    assert ss.n_children_spawned == 0
    np.testing.assert_array_equal(a.x_true, b.x_true)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_different_seeds_differ():
    a, b = (
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=1),
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=2),
    )
    assert not np.array_equal(a.pose, b.pose)


def test_target_trajectories_depend_only_on_the_seed():
    a, b = (
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=11),
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=11),
    )
    ta = stack_snapshots(_run(a, _actions(200, 1)))
    tb = stack_snapshots(_run(b, np.zeros((200, 2)) + [0.0, 1.2]))  # spin in place
    np.testing.assert_array_equal(ta.x_true, tb.x_true)
    assert not np.array_equal(ta.pose, tb.pose)
    assert not np.array_equal(ta.detected, tb.detected) or not np.array_equal(ta.mu, tb.mu)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_robot_never_collides_and_targets_stay_free(seed):
    plan = _plan()
    env = TrackingEnv(plan, WORLD, HorizonParams(), seed=seed)
    tr = stack_snapshots(_run(env, _actions(300, seed)))
    for pose in tr.pose:
        assert footprint_free(plan.free, pose[0], pose[1], WORLD.robot.footprint_px)
    y = tr.x_true[:, env.exist]
    assert plan.free[np.floor(y[..., 1]).astype(int), np.floor(y[..., 0]).astype(int)].all()
    assert (np.abs(np.diff(tr.pose[:, :2], axis=0)).max()) <= 13.0 * 0.8 + 1e-9


@pytest.mark.parametrize("seed", [3, 4])
def test_beliefs_symmetric_psd(seed):
    world = WorldParams(observation=ObservationParams(map_px=64), sensor=SensorParams(fov_rad=2.0))
    env = TrackingEnv(_plan(), world, HorizonParams(), seed=seed)
    tr = stack_snapshots(_run(env, _actions(300, seed + 10)))
    np.testing.assert_array_equal(tr.Sigma, np.swapaxes(tr.Sigma, -1, -2))
    assert (np.linalg.eigvalsh(tr.Sigma) > 0).all()
    assert tr.detected.any()


def test_continuously_detected_target_converges():
    world = WorldParams(
        observation=ObservationParams(map_px=64),
        sensor=SensorParams(fov_rad=2 * math.pi, radius_px=600.0),
        targets=TargetParams(n_min=2, n_max=2),
    )
    free = np.ones((200, 200), dtype=bool)
    env = TrackingEnv(FloorPlan("open", free, 100.0, "procedural"), world, HorizonParams(), seed=0)
    for _ in range(30):
        env.step(np.array([0.0, 0.0]))
    assert env.detected.all() and (env.last_detect_t == 30).all()
    err = np.hypot(*(env.mu - env.x_true).T)
    assert err.max() < 0.5
    assert np.sqrt(env.Sigma[:, [0, 1], [0, 1]]).max() < 0.1


def test_belief_matches_filterpy_oracle():
    world = WorldParams(observation=ObservationParams(map_px=64), sensor=SensorParams(fov_rad=2.0))
    env = TrackingEnv(_plan(), world, HorizonParams(), seed=7)
    # replay the sensor stream: the env draws one (J, 2) block per step, independent of detections
    sensor_rng = np.random.default_rng(env._seeds["sensor"])
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.x, kf.P = env.mu[0].copy(), env.Sigma[0].copy()
    kf.F = kf.H = np.eye(2)
    kf.Q, kf.R = np.diag(world.beliefs.Q_diag), np.diag(np.square(world.sensor.meas_std_px))
    updates = 0
    for a in _actions(250, 3):
        env.step(a)
        z = measure(env.x_true, world.sensor, sensor_rng)
        kf.predict()
        if env.detected[0]:
            kf.update(z[0])
            updates += 1
        np.testing.assert_allclose(env.mu[0], kf.x, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(env.Sigma[0], kf.P, rtol=1e-6, atol=1e-8)
    assert updates > 0


def test_seen_accumulates_every_view():
    env = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=2)
    union = env.fov.copy()
    for a in _actions(60, 5):
        env.step(a)
        if env.t % 3 == 0:
            union |= env.fov
    seen = env.seen
    assert (seen >= union).all() and seen.sum() > union.sum() * 0.5
    with pytest.raises(ValueError):
        seen[0, 0] = True


def _inside(box, mask) -> bool:
    r, c = np.nonzero(mask)
    return bool(((r >= box[0]) & (r < box[1]) & (c >= box[2]) & (c < box[3])).all())


@pytest.mark.parametrize("seed", [0, 3])
def test_seen_count_and_boxes_follow_the_grids(seed):
    """The counts and boxes the experts read instead of scanning the plan (frontier.nonzero_window)."""
    env = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=seed)
    assert env.visits_box[1] > env.visits_box[0]  # the start footprint is counted
    for k, a in enumerate(_actions(80, seed + 7)):
        env.step(a)
        if k % 9 == 0:
            env.observation()  # renders past frames: removes footprints for a moment, then restores them
        if k % 4 == 0:
            seen, visits = env.seen, env.visits
            assert env.seen_count == int(np.count_nonzero(seen))
            assert _inside(env.seen_box, seen) and _inside(env.visits_box, visits > 0)
    clone = env.clone()
    clone.step(np.array([10.0, 0.3]))
    assert env.seen_count == int(np.count_nonzero(env.seen))  # the clone's views are its own
    assert clone.seen_count == int(np.count_nonzero(clone.seen)) >= env.seen_count
    before = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=seed)
    assert before.seen_count == int(np.count_nonzero(before.seen)) > 0


@pytest.mark.parametrize("bad", [np.array([1.0]), np.array([np.inf, 0.0]), np.zeros((1, 2))])
def test_malformed_action_rejected(bad):
    env = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True])
def test_bad_seed_rejected(seed):
    with pytest.raises(TypeError, match="seed"):
        TrackingEnv(_plan(), WORLD, HorizonParams(), seed=seed)
