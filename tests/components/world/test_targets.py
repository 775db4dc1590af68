"""Random-walk targets (components/world/targets.py).

Cases: the count is uniform over {n_min..n_max}; spawn constraints (clearance, pairwise, robot distance)
hold for every seed (property test); the clearance map against a brute-force distance; the walk never
enters an obstacle, rejects such steps by staying, has the configured per-step std, and draws its noise
independently of the state (paired protocol).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.world.targets import clearance_map, random_walk_step, sample_count, spawn_targets
from params.world import TargetParams


def _plan() -> np.ndarray:
    """200 x 300 room with an internal wall, a pillar and an obstacle border row."""
    free = np.ones((200, 300), dtype=bool)
    free[:, 140:152] = False
    free[60:90, 140:152] = True  # a door
    free[120:140, 40:70] = False
    free[0, :] = False
    return free


def test_clearance_map_matches_brute_force():
    free = np.ones((12, 15), dtype=bool)
    free[4:6, 7] = False
    got = clearance_map(free)
    obs = [
        (r, c)
        for r in range(-1, 13)
        for c in range(-1, 16)
        if not (0 <= r < 12 and 0 <= c < 15) or not free[r, c]
    ]
    obs = np.array(obs, dtype=float)
    for r in range(12):
        for c in range(15):
            want = np.hypot(obs[:, 0] - r, obs[:, 1] - c).min()
            assert got[r, c] == pytest.approx(want)


def test_count_is_uniform_over_the_range():
    p = TargetParams(n_min=3, n_max=6)
    rng = np.random.default_rng(0)
    counts = np.bincount([sample_count(p, rng) for _ in range(4000)], minlength=8)
    assert counts[:3].sum() == 0 and counts[7:].sum() == 0
    np.testing.assert_allclose(counts[3:7] / 4000, 0.25, atol=0.03)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6))
def test_spawn_constraints_hold(seed, n):
    p = TargetParams()
    free = _plan()
    clear = clearance_map(free)
    robot = np.array([75.5, 100.5])
    y = spawn_targets(clear, n, robot, p, np.random.default_rng(seed))
    assert y.shape == (n, 2)
    r, c = np.floor(y[:, 1]).astype(int), np.floor(y[:, 0]).astype(int)
    assert (clear[r, c] >= p.clearance_px).all()
    assert (np.hypot(*(y - robot).T) >= p.robot_px).all()
    d = np.hypot(y[:, None, 0] - y[None, :, 0], y[:, None, 1] - y[None, :, 1])
    assert (d[~np.eye(n, dtype=bool)] >= p.pairwise_px).all()


def test_impossible_spawn_raises():
    free = np.ones((30, 30), dtype=bool)
    with pytest.raises(ValueError, match="could not place target"):
        spawn_targets(
            clearance_map(free), 3, np.array([15.0, 15.0]), TargetParams(), np.random.default_rng(0)
        )


def test_walk_never_enters_obstacles_and_rejected_steps_stay():
    free = _plan()
    p = TargetParams(step_std_px=(3.0, 3.0))
    rng = np.random.default_rng(1)
    y = spawn_targets(clearance_map(free), 6, np.array([75.5, 100.5]), TargetParams(), rng)
    stayed = 0
    for _ in range(3000):
        new = random_walk_step(free, y, p, rng)
        r, c = np.floor(new[:, 1]).astype(int), np.floor(new[:, 0]).astype(int)
        assert free[r, c].all()
        stayed += int((new == y).all(axis=1).sum())
        y = new
    assert stayed > 0  # some steps were rejected, and those targets stayed exactly in place


def test_walk_step_std_and_noise_independent_of_state():
    free = np.ones((2000, 2000), dtype=bool)
    p = TargetParams()
    y = np.full((50_000, 2), 1000.0)
    d = random_walk_step(free, y, p, np.random.default_rng(3)) - y
    np.testing.assert_allclose(d.std(axis=0), p.step_std_px, rtol=0.02)
    # a blocked walk consumes the same noise: the next draw of both streams agrees
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    blocked = np.zeros_like(free)
    blocked[1000, 1000] = True
    random_walk_step(free, y[:6], p, r1)
    random_walk_step(blocked, y[:6] + 0.5, p, r2)
    assert r1.standard_normal() == r2.standard_normal()


def test_walk_leaves_nonexistent_rows_and_inputs_alone():
    free = np.ones((50, 50), dtype=bool)
    y = np.array([[10.0, 10.0], [np.nan, np.nan]])
    new = random_walk_step(free, y, TargetParams(), np.random.default_rng(0), exist=np.array([True, False]))
    assert np.isnan(new[1]).all() and not np.array_equal(new[0], y[0])
    np.testing.assert_array_equal(y[0], [10.0, 10.0])
