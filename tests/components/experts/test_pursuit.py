"""Pure pursuit (`components/experts/pursuit.py`): limits, turning in place, stopping, following a path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.experts.pursuit import guard_action, pure_pursuit, steer_to, turn_towards
from components.world import robot as robot_mod
from params.experts import PlannerParams
from params.world import RobotParams

P = PlannerParams()
R = RobotParams()


def test_straight_ahead_full_speed() -> None:
    path = np.array([[10.0, 10.0], [200.0, 10.0]])
    a, seg = pure_pursuit(np.array([10.0, 10.0, 0.0]), path, 0, P, R)
    assert a[0] == pytest.approx(R.v_max)
    assert a[1] == pytest.approx(0.0, abs=1e-12)
    assert seg == 0


@pytest.mark.parametrize(
    "theta, sign", [(math.pi - 0.2, -1.0), (math.pi / 2 + 0.5, -1.0), (-math.pi / 2 - 0.5, 1.0)]
)
def test_goal_behind_turns_in_place(theta: float, sign: float) -> None:
    path = np.array([[50.0, 50.0], [150.0, 50.0]])
    a, _ = pure_pursuit(np.array([50.0, 50.0, theta]), path, 0, P, R)
    assert a[0] == 0.0
    assert np.sign(a[1]) == sign
    assert abs(a[1]) == pytest.approx(R.omega_max)


def test_stops_at_the_goal() -> None:
    path = np.array([[0.0, 0.0], [100.0, 100.0]])
    a, _ = pure_pursuit(np.array([100.0 - 3.0, 100.0, 1.0]), path, 0, P, R)
    np.testing.assert_array_equal(a, [0.0, 0.0])


def test_actions_within_limits() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        pose = np.array([*rng.uniform(0, 300, 2), rng.uniform(-math.pi, math.pi)])
        path = rng.uniform(0, 300, size=(4, 2))
        a, seg = pure_pursuit(pose, path, int(rng.integers(3)), P, R)
        assert 0.0 <= a[0] <= R.v_max
        assert abs(a[1]) <= R.omega_max + 1e-12
        assert 0 <= seg <= 2


def test_does_not_overshoot_the_goal() -> None:
    a = steer_to(np.array([0.0, 0.0, 0.0]), np.array([4.0, 0.0]), 4.0 / R.tau, P, R)
    assert a[0] * R.tau == pytest.approx(4.0)


def test_turn_towards_reaches_small_angles_exactly() -> None:
    a = turn_towards(np.array([0.0, 0.0, 0.0]), np.array([10.0, 3.0]), R)
    assert a[0] == 0.0
    assert a[1] * R.tau == pytest.approx(math.atan2(3.0, 10.0))


def test_follows_an_l_shaped_path_closely() -> None:
    path = np.array([[20.0, 20.0], [200.0, 20.0], [200.0, 150.0]])
    pose = np.array([20.0, 20.0, math.pi / 2])
    seg = 0
    dev = 0.0
    for _ in range(200):
        a, seg = pure_pursuit(pose, path, seg, P, R)
        pose = robot_mod.integrate(pose, a, R.tau)
        q = pose[:2]
        dev = max(
            dev, min(abs(q[1] - 20.0) if q[0] <= 200.5 else 1e9, abs(q[0] - 200.0) if q[1] >= 19.5 else 1e9)
        )
        if not a.any():
            break
    assert np.hypot(*(pose[:2] - path[-1])) < P.goal_tolerance_px
    assert dev < 4.0


def test_guard_stops_before_a_wall() -> None:
    free = np.ones((40, 40), dtype=bool)
    free[:, 25:] = False
    ok = robot_mod.footprint_free_cells(free, R.footprint_px)
    pose = np.array([18.5, 20.5, 0.0])
    a = guard_action(ok, pose, np.array([R.v_max, 0.1]), R)
    assert a[0] < R.v_max
    assert a[1] == 0.1
    moved, accepted = robot_mod.step_robot(ok, pose, a, R)
    assert accepted
    free_a = guard_action(ok, np.array([10.5, 20.5, math.pi]), np.array([5.0, 0.0]), R)
    np.testing.assert_array_equal(free_a, [5.0, 0.0])
