"""Unicycle robot (components/world/robot.py): exact integration, clipping and footprint collision.

Cases: the closed form against a fine Euler oracle; a full turn returns to the start; the omega -> 0 limit
is continuous; clipping to the action box; the summed-area erosion against the per-cell footprint test;
a move into a wall is rejected (position kept, heading turned), including a fast move across a wall
thinner than one step (the sweep test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.world.robot import (
    clip_action,
    footprint_free,
    footprint_free_cells,
    integrate,
    step_robot,
    swept_positions,
)
from params.world import RobotParams


def _euler(pose: np.ndarray, v: float, omega: float, tau: float, n: int = 200_000) -> np.ndarray:
    x, y, th = pose
    dt = tau / n
    for_th = th + omega * dt * (np.arange(n) + 0.5)  # midpoint headings
    x += v * dt * np.cos(for_th).sum()
    y += v * dt * np.sin(for_th).sum()
    return np.array([x, y, th + omega * tau])


@pytest.mark.parametrize(
    ("pose", "action", "tau"),
    [
        ((10.0, 20.0, 0.0), (13.0, 1.2), 0.8),
        ((0.0, 0.0, 2.5), (5.0, -0.7), 0.8),
        ((3.0, -4.0, -3.0), (13.0, 0.0), 0.8),
        ((1.0, 1.0, 1.0), (7.0, 1e-9), 2.0),
        ((50.0, 5.0, -1.2), (2.0, 1.2), 5.0),
    ],
)
def test_integrate_matches_fine_euler(pose, action, tau):
    got = integrate(np.array(pose), np.array(action), tau)
    want = _euler(np.array(pose), *action, tau)
    np.testing.assert_allclose(got[:2], want[:2], atol=1e-6)
    assert math.isclose(math.remainder(got[2] - want[2], 2 * math.pi), 0.0, abs_tol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1.0, -2.0, 3.1])
@pytest.mark.parametrize("v", [1.0, 13.0])
def test_full_circle_returns_to_start(theta, v):
    omega = 1.2
    pose = np.array([100.0, 50.0, theta])
    end = integrate(pose, np.array([v, omega]), 2 * math.pi / omega)
    np.testing.assert_allclose(end[:2], pose[:2], atol=1e-9)
    assert math.isclose(math.remainder(end[2] - theta, 2 * math.pi), 0.0, abs_tol=1e-12)
    # and a half circle lands on the diameter 2 v / omega away, perpendicular to the heading
    half = integrate(pose, np.array([v, omega]), math.pi / omega)
    d = 2 * v / omega
    np.testing.assert_allclose(
        half[:2], pose[:2] + d * np.array([-math.sin(theta), math.cos(theta)]), atol=1e-9
    )


@pytest.mark.parametrize("omega", [1e-14, -1e-10, 1e-7])
def test_small_omega_is_the_straight_line_limit(omega):
    pose = np.array([5.0, 5.0, 0.3])
    straight = pose[:2] + 13.0 * 0.8 * np.array([math.cos(0.3), math.sin(0.3)])
    np.testing.assert_allclose(integrate(pose, np.array([13.0, omega]), 0.8)[:2], straight, atol=1e-5)


def test_integrate_does_not_mutate_inputs():
    pose, action = np.array([1.0, 2.0, 0.5]), np.array([3.0, 0.4])
    integrate(pose, action, 0.8)
    np.testing.assert_array_equal(pose, [1.0, 2.0, 0.5])
    np.testing.assert_array_equal(action, [3.0, 0.4])


def test_swept_positions_end_at_integrate_and_are_dense():
    pose, action = np.array([10.0, 10.0, 0.2]), np.array([13.0, -1.2])
    sweep = swept_positions(pose, action, 0.8)
    np.testing.assert_allclose(sweep[-1], integrate(pose, action, 0.8)[:2], atol=1e-12)
    gaps = np.hypot(*np.diff(np.vstack([pose[:2], sweep]), axis=0).T)
    assert gaps.max() <= 1.0 + 1e-12


@pytest.mark.parametrize(
    ("action", "want"),
    [((20.0, 3.0), (13.0, 1.2)), ((-1.0, -5.0), (0.0, -1.2)), ((4.0, 0.5), (4.0, 0.5))],
)
def test_clip_action(action, want):
    np.testing.assert_array_equal(clip_action(np.array(action), RobotParams()), want)


@pytest.mark.parametrize("bad", [np.array([1.0]), np.array([np.nan, 0.0]), np.zeros((2, 1))])
def test_malformed_action_is_rejected(bad):
    with pytest.raises(ValueError, match="action"):
        clip_action(bad, RobotParams())


@pytest.mark.parametrize("size", [1, 4, 5])
def test_footprint_free_cells_matches_per_cell_test(size):
    rng = np.random.default_rng(size)
    free = rng.random((23, 31)) > 0.08
    got = footprint_free_cells(free, size)
    want = np.array([[footprint_free(free, c + 0.5, r + 0.5, size) for c in range(31)] for r in range(23)])
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()


def _walled(wall_cols: slice) -> np.ndarray:
    free = np.ones((60, 100), dtype=bool)
    free[:, wall_cols] = False
    return free


@pytest.mark.parametrize("omega", [0.0, 1.0])
def test_move_into_wall_is_rejected_heading_still_turns(omega):
    p = RobotParams()
    ok = footprint_free_cells(_walled(slice(50, 60)), p.footprint_px)
    pose = np.array([44.5, 30.5, 0.0])
    new, moved = step_robot(ok, pose, np.array([13.0, omega]), p)
    assert not moved
    np.testing.assert_array_equal(new[:2], pose[:2])
    assert math.isclose(new[2], omega * p.tau)


def test_fast_move_cannot_tunnel_through_a_thin_wall():
    p = RobotParams(footprint_px=1)
    free = _walled(slice(50, 51))
    ok = footprint_free_cells(free, p.footprint_px)
    pose = np.array([45.5, 30.5, 0.0])  # one step of 10.4 px would end at x = 55.9, free
    assert footprint_free(free, 55.9, 30.5, 1)
    new, moved = step_robot(ok, pose, np.array([13.0, 0.0]), p)
    assert not moved and new[0] == 45.5


def test_free_move_is_accepted():
    p = RobotParams()
    ok = footprint_free_cells(_walled(slice(80, 90)), p.footprint_px)
    pose = np.array([20.5, 30.5, 0.0])
    new, moved = step_robot(ok, pose, np.array([13.0, 0.0]), p)
    assert moved
    np.testing.assert_allclose(new, [20.5 + 10.4, 30.5, 0.0])


def test_footprint_off_map_is_a_collision():
    free = np.ones((10, 10), dtype=bool)
    assert footprint_free(free, 2.5, 2.5, 5)
    assert not footprint_free(free, 1.5, 5.0, 5)
    assert not footprint_free(free, 8.5, 5.0, 5)
