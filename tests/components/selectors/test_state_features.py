"""Tracking features (components/selectors/state_features.py) against the environment that made the
observations: the slots seen at a step are the env's detections, the steps since the freshest update are the
env's own count, the nearest belief and the sector agree with the beliefs and the pose; empty histories take
the documented values; bad shapes are refused."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from components.data.dataset import Demonstrations
from components.selectors.state_features import (
    TRACKING_FEATURE_NAMES,
    demonstration_tracking_features,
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
    """(observation, env state) at every step of a random-action episode that sees targets and loses them.
    Each test computes the features itself (mutation testing runs a test only if it calls the function)."""
    env = TrackingEnv(_plan(), WORLD, HorizonParams(), seed=3)
    rng = np.random.default_rng(1)
    out = []
    for _ in range(160):
        env.step(np.array([rng.uniform(0, 13), rng.uniform(-1.2, 1.2)]))
        state = (env.detected.copy(), env.t, env.last_detect_t.copy(), env.mu.copy(), env.pose.copy())
        out.append((env.observation(), *state))
    return out


def _features(episode) -> list:
    """(features, observation, detected, t, last_detect_t, mu, pose) per step, one observation at a time."""
    return [(observation_tracking_features([e[0]], WORLD.sensor, WORLD.beliefs)[0], *e) for e in episode]


def test_seen_now_and_steps_since_are_the_envs(episode):
    J = WORLD.targets.n_max
    lost_steps = WORLD.beliefs.lost_std_px**2 / WORLD.beliefs.Q_diag[0]
    assert any(e[1].any() for e in episode) and any(not e[1].any() for e in episode)
    for f, obs, detected, t, last, _, _ in _features(episode):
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
    rows = _features(episode)
    for i in range(T_obs, len(rows)):
        window = np.stack([rows[j][2] for j in range(i - T_obs + 1, i + 1)])
        assert rows[i][0][2] == pytest.approx(window.any(axis=0).sum() / J)


def test_nearest_belief_and_sector_follow_the_pose(episode):
    R, half = WORLD.sensor.radius_px, 0.5 * WORLD.sensor.fov_rad
    for f, obs, _, _, _, mu, pose in _features(episode):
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
    rows = _features(episode)
    for f, obs, *_ in rows:
        seen_free, unseen_free = obs.map[-1, 0].sum(), obs.map[-1, 1].sum()
        assert f[7] == pytest.approx(unseen_free / (seen_free + unseen_free), rel=1e-5)
    assert 0.0 <= rows[-1][0][7] < rows[0][0][7] <= 1.0


def test_a_batch_is_its_rows_and_a_demonstrations_histories_its_observations(episode):
    """Features of all steps at once equal each step's alone; stored as a demonstration (each step's newest
    frame, maps as uint8), the histories `demonstration_tracking_features` reads give the same features."""
    obs = [e[0] for e in episode]
    batch = observation_tracking_features(obs, WORLD.sensor, WORLD.beliefs)
    one = np.stack([f for f, *_ in _features(episode)])
    np.testing.assert_array_equal(batch, one)
    assert len({tuple(row) for row in batch.round(6)}) > 20

    class Stored:
        meta = {"T_obs": HorizonParams().T_obs}
        steps = pd.DataFrame({"t": np.arange(len(obs))})
        arrays = {
            "frames": np.stack([np.round(o.map[-1] * 255).astype(np.uint8) for o in obs]),
            "targets": np.stack([o.targets[-1] for o in obs]),
            "target_mask": np.stack([o.target_mask[-1] for o in obs]),
        }
        history_rows = Demonstrations.history_rows

    rows = np.arange(HorizonParams().T_obs, len(obs))  # full histories inside the recorded steps
    stored = demonstration_tracking_features(Stored(), rows, WORLD.sensor, WORLD.beliefs)
    np.testing.assert_allclose(stored, batch[rows], rtol=1e-6, atol=1e-7)


def test_one_belief_and_a_half_seen_crop_by_hand():
    """One valid slot, 10 steps after its update, half a sensing radius ahead and 0.2 rad to the side, its
    y std unlike its x std; a crop whose free space is a quarter unseen."""
    beliefs = WORLD.beliefs.model_copy(update={"Q_diag": (90.0, 20.0)})
    J, T_obs, lost_steps = 6, 4, beliefs.lost_std_px**2 / 90.0
    targets, mask = np.zeros((1, T_obs, J, 7), np.float32), np.zeros((1, T_obs, J), bool)
    mask[0, :, 2] = True
    b = 0.2
    std_x, std_y = math.sqrt(10 * 90.0) / beliefs.P0_std_px[0], math.sqrt(30 * 20.0) / beliefs.P0_std_px[1]
    targets[0, :, 2] = [0.5 * math.cos(b), 0.5 * math.sin(b), 0.5, math.sin(b), math.cos(b), std_x, std_y]
    frames = np.zeros((1, 4, 8, 8), np.float32)  # the newest frame's map
    frames[0, 0, :6] = 1.0  # 48 seen free pixels
    frames[0, 1, 6:] = 1.0  # 16 unseen free pixels
    f = tracking_features(targets, mask, frames, WORLD.sensor, beliefs)[0]
    want = [0, 1 / J, 0, 10 / lost_steps, 10 / lost_steps, 0.5, 1 / J, 0.25]
    np.testing.assert_allclose(f, want, rtol=1e-5, atol=1e-7)
    # the sector's edge: half the opening angle (of a sensor wider than the default 1 rad), one radius
    sensor = WORLD.sensor.model_copy(update={"fov_rad": 1.6})
    for bearing, dist, inside in ((0.8 - 1e-3, 1.0, 1), (0.8 + 1e-3, 0.9, 0), (0.1, 1.001, 0)):
        t = targets.copy()
        t[0, -1, 2, 2:5] = [dist, math.sin(bearing), math.cos(bearing)]
        assert tracking_features(t, mask, frames, sensor, beliefs)[0, 6] == inside / J
    # seen at this step, and seen two frames ago only
    t = targets.copy()
    t[0, -1, 2, 5] = 0.05 / beliefs.P0_std_px[0]
    t[0, -3, 2, 5] = 0.05 / beliefs.P0_std_px[0]
    g = tracking_features(t, mask, frames, WORLD.sensor, beliefs)[0]
    assert (g[0], g[2]) == (1 / J, 1 / J)
    t[0, -1, 2, 5] = std_x
    g = tracking_features(t, mask, frames, WORLD.sensor, beliefs)[0]
    assert (g[0], g[2]) == (0, 1 / J)


def test_shapes_are_checked():
    targets, mask = np.zeros((2, 6, 6, 7), np.float32), np.zeros((2, 6, 6), bool)
    frames = np.zeros((2, 4, 8, 8), np.float32)
    out = tracking_features(targets, mask, frames, WORLD.sensor, WORLD.beliefs)
    assert out.shape == (2, D) and out.dtype == np.float32
    # nothing valid, nothing free: the documented empty values
    np.testing.assert_array_equal(out[0], [0, 0, 0, 1, 1, 4, 0, 0])
    with pytest.raises(ValueError, match="must agree"):
        tracking_features(targets, mask[:, :, :3], frames, WORLD.sensor, WORLD.beliefs)
    with pytest.raises(ValueError, match="must agree"):  # every frame's map, not the newest one's
        tracking_features(targets, mask, np.zeros((2, 6, 4, 8, 8), np.float32), WORLD.sensor, WORLD.beliefs)
    with pytest.raises(ValueError, match="differ"):
        tracking_features(targets, mask, frames[:1], WORLD.sensor, WORLD.beliefs)
