"""Egocentric observation (components/world/observation.py, rendered through TrackingEnv).

Cases: the histogram percentile equals numpy's; rotation (an obstacle straight ahead appears along +u,
for several headings, and the channels are right); target features of a known geometry; masks for never
detected and lost beliefs; shapes and dtypes at map_px 64 and 128; the first frame repeats at episode
start; lazily rendered history equals frames rendered at every step (the visit-count rewind and the
first-seen steps are exact); the seen / unseen free channels equal a plain-loop sampling of the env's
seen mask of each frame's step (at t = 0 only the first view is seen; later seen grows and unseen shrinks,
their sum is the plan's free space in the crop, obstacles are 0 in both).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.world.env import TrackingEnv
from components.world.grid import FloorPlan
from components.world.observation import (
    TARGET_FEATURES,
    crop_geometry,
    crop_pad,
    first_seen_grid,
    render_map,
    target_features,
    visit_scale,
)
from components.world.sensor import build_sensor_tables, cast_rays, pad_grid, sensor_pad, visible_cells
from params.horizons import HorizonParams
from params.world import BeliefParams, ObservationParams, SensorParams, WorldParams


@pytest.mark.parametrize("q", [50.0, 90.0, 99.0, 100.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_visit_scale_is_numpy_percentile_of_nonzero_counts(q, seed):
    counts = np.random.default_rng(seed).geometric(0.05, size=777)
    hist = np.bincount(counts)
    assert visit_scale(hist, q) == pytest.approx(np.percentile(counts, q))


def test_visit_scale_without_visits_is_one():
    assert visit_scale(np.zeros(5, dtype=np.int64), 99.0) == 1.0


def _render(free: np.ndarray, pose: np.ndarray, obs: ObservationParams, sensor: SensorParams) -> np.ndarray:
    pad = max(crop_pad(obs), sensor_pad(sensor))
    free_pad = pad_grid(free, pad)
    tables = build_sensor_tables(sensor, free_pad.shape[1], pad)
    lengths = cast_rays(free_pad, pose, sensor, tables)
    visits = np.zeros(free_pad.shape, dtype=np.float32)
    first_seen = first_seen_grid(free_pad)
    cells = visible_cells(pose, lengths, sensor, tables)
    first_seen.reshape(-1)[cells[free_pad.reshape(-1)[cells]]] = 0  # the current view's free cells, at step 0
    return render_map(first_seen, 0, visits, pad, pose, lengths, 1.0, crop_geometry(obs, sensor))


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7, -2.3])
def test_obstacle_ahead_appears_along_plus_u(theta):
    obs, sensor = ObservationParams(crop_px=128, map_px=64), SensorParams()
    free = np.ones((400, 400), dtype=bool)
    x, y = 200.5, 200.5
    ax, ay = x + 40 * math.cos(theta), y + 40 * math.sin(theta)  # a 9 x 9 block 40 px ahead
    free[int(ay) - 4 : int(ay) + 5, int(ax) - 4 : int(ax) + 5] = False
    frame = _render(free, np.array([x, y, theta]), obs, sensor)
    S, f = obs.map_px, obs.crop_px / obs.map_px
    mid = S // 2
    ahead = int((40 + obs.crop_px / 2) / f)  # column of u = 40 px
    behind = int((-40 + obs.crop_px / 2) / f)
    # the block is in neither free channel; the open cells before it are seen, the ones behind are not
    assert frame[0, mid, ahead] == 0.0 and frame[1, mid, ahead] == 0.0
    assert frame[0, mid, mid + 5] == 1.0 and frame[1, mid, mid + 5] == 0.0
    assert frame[0, mid, behind] == 0.0 and frame[1, mid, behind] == 1.0
    # the only non-free pixels of the crop are the block's, all near the middle row
    blocked = 1.0 - frame[0] - frame[1]
    assert blocked.sum() > 0 and blocked[mid - 10 : mid + 10, :].sum() == blocked.sum()
    # the FoV channel: the open sector before the block is visible, the block's shadow and the back are not
    assert frame[3, mid, mid + 5] == 1.0
    assert frame[3, mid, ahead + 5] == 0.0 and frame[3, mid, behind] == 0.0


def test_off_map_is_zero_in_both_free_channels():
    obs, sensor = ObservationParams(crop_px=128, map_px=64), SensorParams()
    free = np.ones((100, 100), dtype=bool)
    frame = _render(free, np.array([5.5, 50.5, 0.0]), obs, sensor)
    assert frame.dtype == np.float32 and frame.shape == (4, 64, 64)
    assert set(np.unique(frame[:2])) == {0.0, 1.0} and (frame[0] + frame[1] <= 1.0).all()
    # columns 0..28 sample x < 0 (off the map): neither seen nor unseen free
    assert not frame[:2, :, :29].any()
    # rows 7..56 and columns 29.. sample the map, all free: exactly one free channel is set
    np.testing.assert_array_equal(frame[0, 7:57, 29:] + frame[1, 7:57, 29:], 1.0)
    assert not frame[:2, :7].any() and not frame[:2, 57:].any()
    assert frame[0, 32, 40] == 1.0 and frame[1, 10, 40] == 1.0  # ahead in view; off to the side, unseen


def test_target_features_known_geometry():
    sensor, beliefs = SensorParams(), BeliefParams()
    pose = np.array([100.0, 100.0, math.pi / 2])  # facing +y
    mu = np.array([[100.0, 200.0], [50.0, 100.0], [0.0, 0.0], [100.0, 110.0]])
    Sigma = np.tile(np.diag([30.0**2, 20.0**2]), (4, 1, 1))
    Sigma[2] = np.diag([260.0**2, 10.0])  # lost
    ever = np.array([True, True, True, False])
    feat, mask = target_features(mu, Sigma, pose, ever, sensor, beliefs)
    assert feat.shape == (4, TARGET_FEATURES) and feat.dtype == np.float32
    np.testing.assert_array_equal(mask, [True, True, False, False])
    np.testing.assert_allclose(feat[0], [0.5, 0.0, 0.5, 0.0, 1.0, 0.1, 0.1], atol=1e-6)
    # 50 px in -x, i.e. to the robot's +v side (theta + pi / 2 = pi): dy = +50
    np.testing.assert_allclose(feat[1], [0.0, 0.25, 0.25, 1.0, 0.0, 0.1, 0.1], atol=1e-6)
    np.testing.assert_array_equal(feat[2:], 0.0)


def _plan() -> FloorPlan:
    free = np.ones((300, 420), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    free[100:200, 200:215] = False
    return FloorPlan("test-room", free, 100.0, "procedural")


@pytest.mark.parametrize("map_px", [64, 128])
def test_observation_shapes_dtypes_masks(map_px):
    world = WorldParams(observation=ObservationParams(crop_px=256, map_px=map_px))
    env = TrackingEnv(_plan(), world, HorizonParams(), seed=3)
    o = env.observation()
    assert o.map.shape == (6, 4, map_px, map_px) and o.map.dtype == np.float32
    assert o.targets.shape == (6, env.J, TARGET_FEATURES) and o.targets.dtype == np.float32
    assert o.target_mask.shape == (6, env.J) and o.target_mask.dtype == np.bool_
    assert not o.target_mask.any()  # nothing detected yet
    assert 0.0 <= o.map.min() and o.map.max() <= 1.0


def test_first_frame_is_repeated_at_episode_start():
    env = TrackingEnv(_plan(), WorldParams(observation=ObservationParams(map_px=64)), HorizonParams(), seed=1)
    o0 = env.observation()
    assert all(np.array_equal(o0.map[0], o0.map[k]) for k in range(6))
    env.step(np.array([13.0, 0.3]))
    env.step(np.array([13.0, 0.3]))
    o2 = env.observation()
    for k in range(4):
        np.testing.assert_array_equal(o2.map[k], o0.map[0])
    assert not np.array_equal(o2.map[5], o0.map[0])


def test_lazy_history_equals_eager_rendering():
    world = WorldParams(observation=ObservationParams(map_px=64), sensor=SensorParams(fov_rad=2 * math.pi))
    lazy = TrackingEnv(_plan(), world, HorizonParams(), seed=9)
    eager = TrackingEnv(_plan(), world, HorizonParams(), seed=9)
    rng = np.random.default_rng(0)
    eager_frames = [eager.observation().map[-1]]
    for k in range(40):
        a = np.array([rng.uniform(0, 13), rng.uniform(-1.2, 1.2)]) if k % 7 else np.array([0.0, 0.0])
        lazy.step(a)
        eager.step(a)
        eager_frames.append(eager.observation().map[-1])
        if k == 20:
            lazy.observation()  # a partial cache must not break later frames
    got = lazy.observation()
    np.testing.assert_array_equal(got.map, np.stack(eager_frames[-6:]))
    np.testing.assert_array_equal(got.targets, eager.observation().targets)
    assert got.target_mask.any()  # with a full circle of view the targets were detected
    # rendering left the visit counts untouched
    np.testing.assert_array_equal(lazy.visits, eager.visits)
    assert lazy.visits.sum() == 41 * 25


def _sample_loop(grid: np.ndarray, pose: np.ndarray, obs: ObservationParams, pad: int) -> np.ndarray:
    """Plain-loop oracle of the crop sampling: grid (H, W) bool at each output pixel, 0 off the map."""
    H, W = grid.shape
    S, f = obs.map_px, obs.crop_px / obs.map_px
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.zeros((S, S), dtype=np.float32)
    for i in range(S):
        for j in range(S):
            u = (j + 0.5) * f - 0.5 * obs.crop_px
            v = (i + 0.5) * f - 0.5 * obs.crop_px
            col = math.floor(pose[0] + pad + c * u - s * v) - pad
            row = math.floor(pose[1] + pad + s * u + c * v) - pad
            if 0 <= row < H and 0 <= col < W:
                out[i, j] = grid[row, col]
    return out


def test_seen_and_unseen_free_channels_follow_the_seen_mask():
    plan = _plan()
    world = WorldParams(observation=ObservationParams(crop_px=256, map_px=64))
    pad = max(crop_pad(world.observation), sensor_pad(world.sensor))
    env = TrackingEnv(plan, world, HorizonParams(), seed=4)
    free = plan.free
    # t = 0: only the first view is seen
    np.testing.assert_array_equal(env.seen, env.fov)
    frame = env.observation().map[-1]
    free_crop = _sample_loop(free, env.pose, world.observation, pad)
    np.testing.assert_array_equal(frame[0], _sample_loop(free & env.fov, env.pose, world.observation, pad))
    np.testing.assert_array_equal(frame[1], _sample_loop(free & ~env.fov, env.pose, world.observation, pad))
    np.testing.assert_array_equal(frame[0] + frame[1], free_crop)
    assert frame[0].sum() > 0 and frame[1].sum() > frame[0].sum() and (free_crop == 0).any()
    # turning and driving: seen grows, unseen free shrinks; each frame shows the seen mask of its own step.
    # `eager` reads its seen mask every step; `env` marks it only when the observation is rendered.
    eager = TrackingEnv(plan, world, HorizonParams(), seed=4)
    rng = np.random.default_rng(2)
    seen_at, poses = [eager.seen.copy()], [eager.pose.copy()]
    for _ in range(12):
        a = np.array([rng.uniform(0.0, 13.0), 1.2])
        env.step(a)
        eager.step(a)
        seen_at.append(eager.seen.copy())
        poses.append(eager.pose.copy())
    o = env.observation()
    np.testing.assert_array_equal(env.seen, seen_at[-1])
    for a, b in zip(seen_at[:-1], seen_at[1:], strict=True):
        assert (b >= a).all()  # seen only grows
    assert (seen_at[-1] & free).sum() > (seen_at[0] & free).sum()
    T_obs = HorizonParams().T_obs
    for k in range(T_obs):
        seen_k, pose_k = seen_at[k - T_obs], poses[k - T_obs]
        unseen = _sample_loop(free & ~seen_k, pose_k, world.observation, pad)
        np.testing.assert_array_equal(
            o.map[k, 0], _sample_loop(free & seen_k, pose_k, world.observation, pad)
        )
        np.testing.assert_array_equal(o.map[k, 1], unseen)
        np.testing.assert_array_equal(
            o.map[k, 0] + o.map[k, 1], _sample_loop(free, pose_k, world.observation, pad)
        )
    # at the last frame's pose, more of the crop is seen than the first view showed there
    last = poses[-1]
    first_view = _sample_loop(free & seen_at[0], last, world.observation, pad)
    assert o.map[-1, 0].sum() > first_view.sum()
    assert o.map[-1, 1].sum() < _sample_loop(free & ~seen_at[0], last, world.observation, pad).sum()
