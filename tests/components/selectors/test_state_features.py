"""Tracking features (components/selectors/state_features.py) against the environment that made the
observations: the slots seen at a step are the env's detections, the steps since the freshest update are the
env's own count, the nearest belief and the sector agree with the beliefs and the pose; empty histories take
the documented values; bad shapes are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.selectors.state_features import (
    TRACKING_FEATURE_NAMES,
    observation_tracking_features,
    tracking_features,
)
from components.world.env import TrackingEnv
from components.world.grid import FloorPlan
from params.horizons import HorizonParams
from params.world import ObservationParams, WorldParams

WORLD = WorldParams(observation=ObservationParams(map_px=64))
D = len(TRACKING_FEATURE_NAMES)


def _plan() -> FloorPlan:
    free = np.ones((320, 460), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    free[:200, 220:232] = False
    return FloorPlan("test-house", free, 100.0, "procedural")


@pytest.fixture(scope="module")
def episode():
    """(features, env state) at every step of a random-action episode that sees targets and loses them."""
    env = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=3)
    rng = np.random.default_rng(1)
    out = []
    for _ in range(160):
        env.step(np.array([rng.uniform(0, 13), rng.uniform(-1.2, 1.2)]))
        obs = env.observation()
        f = observation_tracking_features([obs], WORLD.sensor, WORLD.beliefs)[0]
        out.append(
            (f, obs, env.detected.copy(), env.t, env.last_detect_t.copy(), env.mu.copy(), env.pose.copy())
        )
    return out


def test_seen_now_and_steps_since_are_the_envs(episode):
    J = WORLD.targets.n_max
    lost_steps = WORLD.beliefs.lost_std_px**2 / WORLD.beliefs.Q_diag[0]
    assert any(d.any() for _, _, d, *_ in episode) and any(not d.any() for _, _, d, *_ in episode)
    for f, obs, detected, t, last, _, _ in episode:
        valid = obs.target_mask[-1]
        assert f[0] == pytest.approx(detected.sum() / J)  # every detected slot is valid
        assert f[1] == pytest.approx(valid.sum() / J)
        if valid.any():
            freshest = (t - last[valid]).min()
            assert f[3] * lost_steps == pytest.approx(freshest, abs=0.05)
            mean_since = np.minimum(t - last[valid], lost_steps).mean()
            assert f[4] * lost_steps == pytest.approx(mean_since, abs=0.05)
        else:
            assert f[3] == 1.0 and f[4] == 1.0 and f[5] == 4.0


def test_seen_in_the_frames_counts_every_slot_detected_in_the_history(episode):
    J, T_obs = WORLD.targets.n_max, HorizonParams().T_obs
    for i in range(T_obs, len(episode)):
        window = np.stack([episode[j][2] for j in range(i - T_obs + 1, i + 1)])
        assert episode[i][0][2] == pytest.approx(window.any(axis=0).sum() / J)


def test_nearest_belief_and_sector_follow_the_pose(episode):
    R, half = WORLD.sensor.radius_px, 0.5 * WORLD.sensor.fov_rad
    for f, obs, _, _, _, mu, pose in episode:
        valid = obs.target_mask[-1]
        if not valid.any():
            continue
        d = np.hypot(mu[valid, 0] - pose[0], mu[valid, 1] - pose[1])
        assert f[5] == pytest.approx(min(d.min() / R, 4.0), rel=1e-4)
        bearing = np.arctan2(mu[valid, 1] - pose[1], mu[valid, 0] - pose[0]) - pose[2]
        bearing = np.abs((bearing + math.pi) % (2 * math.pi) - math.pi)
        inside = ((d <= R) & (bearing <= half)).sum()
        assert f[6] * WORLD.targets.n_max == pytest.approx(inside, abs=1e-6)


def test_unseen_share_falls_as_the_robot_sees_more(episode):
    first, last = episode[0][0][7], episode[-1][0][7]
    assert 0.0 <= last < first <= 1.0


def test_shapes_are_checked():
    targets, mask = np.zeros((2, 6, 6, 7), np.float32), np.zeros((2, 6, 6), bool)
    frames = np.zeros((2, 6, 4, 8, 8), np.float32)
    out = tracking_features(targets, mask, frames, WORLD.sensor, WORLD.beliefs)
    assert out.shape == (2, D) and out.dtype == np.float32
    # nothing valid, nothing free: the documented empty values
    np.testing.assert_array_equal(out[0], [0, 0, 0, 1, 1, 4, 0, 0])
    with pytest.raises(ValueError, match="must agree"):
        tracking_features(targets, mask[:, :, :3], frames, WORLD.sensor, WORLD.beliefs)
    with pytest.raises(ValueError, match="differ"):
        tracking_features(targets, mask, frames[:1], WORLD.sensor, WORLD.beliefs)
