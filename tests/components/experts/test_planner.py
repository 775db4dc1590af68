"""RRT* planner, inflation and grid segment checks (`components/experts/planner.py`).

Cases: inflation and the segment checker against plain loops; RRT* paths on a real HouseExpo plan never
touch an inflated obstacle (dense check); unreachable goals are refused without launching RRT*; a start
inside an inflated obstacle is snapped; a goal deep in a wall is refused; the same seed gives the same path.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from components.experts import planner
from components.experts.planner import (
    build_planning_map,
    inflate_obstacles,
    path_free,
    plan_path,
    segment_free,
    segments_free,
)
from components.world.floorplan import load_houseexpo
from params.experts import PlannerParams


@pytest.fixture(scope="module")
def real_map(shared_data):
    plan = load_houseexpo(shared_data / "houseexpo" / "0b9a23c76b61b23527e41156b65a9db1.json", 100)
    p = PlannerParams()
    return plan, build_planning_map(plan.free, p.inflate_px, p.check_margin_px), p


def _two_rooms() -> np.ndarray:
    free = np.zeros((60, 120), dtype=bool)
    free[5:55, 5:55] = True
    free[5:55, 65:115] = True
    return free


@pytest.mark.parametrize("r", [0.0, 1.0, 2.5, 4.0])
def test_inflation_matches_a_plain_loop(r: float) -> None:
    rng = np.random.default_rng(3)
    free = rng.random((14, 17)) > 0.2
    got = inflate_obstacles(free, r)
    H, W = free.shape
    obst = [
        (y, x)
        for y in range(-1, H + 1)
        for x in range(-1, W + 1)
        if not (0 <= y < H and 0 <= x < W) or not free[y, x]
    ]
    want = np.zeros_like(free)
    for y in range(H):
        for x in range(W):
            want[y, x] = min(np.hypot(y - oy, x - ox) for oy, ox in obst) > r
    np.testing.assert_array_equal(got, want)


def test_segments_free_matches_a_plain_loop() -> None:
    rng = np.random.default_rng(0)
    grid = rng.random((30, 40)) > 0.1
    A = rng.uniform([0, 0], [40, 30], size=(50, 2))
    B = rng.uniform([0, 0], [40, 30], size=(50, 2))
    got = segments_free(grid, A, B)
    for i in range(50):
        n = int(np.ceil(np.hypot(*(B[i] - A[i])) / 0.5)) + 1
        ok = True
        for t in np.linspace(0.0, 1.0, n):
            x, y = A[i] + t * (B[i] - A[i])
            ok &= bool(grid[int(np.floor(y)), int(np.floor(x))])
        assert got[i] == ok
    assert 0 < got.sum() < 50


def test_validity_callback_returns_python_bool(real_map) -> None:
    _, pmap, _ = real_map
    space, si = pmap.space_information()
    s = space.allocState()
    s[0], s[1] = 1.0, 1.0
    assert si.isValid(s) is False
    ys, xs = np.nonzero(pmap.safe)
    s[0], s[1] = xs[0] + 0.5, ys[0] + 0.5
    assert si.isValid(s) is True
    assert type(planner._validity_callback(pmap.safe)(s)) is bool


def _random_pairs(pmap, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(pmap.safe)
    out = []
    while len(out) < n:
        i, j = rng.integers(len(xs), size=2)
        a, b = np.array([xs[i] + 0.5, ys[i] + 0.5]), np.array([xs[j] + 0.5, ys[j] + 0.5])
        if not segment_free(pmap.safe, a, b):
            out.append((a, b))
    return out


@pytest.mark.slow
def test_rrt_paths_never_cross_the_inflated_map(real_map) -> None:
    _, pmap, p = real_map
    rng = np.random.default_rng(1)
    found = 0
    for a, b in _random_pairs(pmap, 12, seed=2):
        P = plan_path(pmap, a, b, p, rng)
        if P is None:
            continue
        found += 1
        assert len(P) >= 3
        np.testing.assert_allclose(P[0], a)
        np.testing.assert_allclose(P[-1], b)
        assert segments_free(pmap.free, P[:-1], P[1:], step_px=0.05).all()
    assert found >= 10


def test_line_of_sight_goal_skips_rrt(real_map, monkeypatch) -> None:
    _, pmap, p = real_map
    monkeypatch.setattr(planner, "_rrt_star", lambda *a, **k: pytest.fail("RRT* launched"))
    ys, xs = np.nonzero(pmap.safe)
    a = np.array([xs[0] + 0.5, ys[0] + 0.5])
    P = plan_path(pmap, a, a + [0.0, 0.0], p, np.random.default_rng(0))
    assert P.shape == (2, 2)


def test_unreachable_goal_returns_none_without_rrt(monkeypatch) -> None:
    p = PlannerParams()
    pmap = build_planning_map(_two_rooms(), p.inflate_px, p.check_margin_px)
    calls = []
    monkeypatch.setattr(planner, "_rrt_star", lambda *a, **k: calls.append(1))
    t0 = time.perf_counter()
    P = plan_path(pmap, np.array([20.5, 30.5]), np.array([90.5, 30.5]), p, np.random.default_rng(0))
    assert P is None
    assert calls == []
    assert time.perf_counter() - t0 < 0.05


def test_start_inside_an_obstacle_is_snapped() -> None:
    p = PlannerParams()
    free = np.zeros((80, 80), dtype=bool)
    free[5:75, 5:75] = True
    free[20:60, 38:42] = False
    pmap = build_planning_map(free, p.inflate_px, p.check_margin_px)
    start = np.array([36.5, 40.5])
    assert not pmap.free[40, 36]
    P = plan_path(pmap, start, np.array([60.5, 40.5]), p, np.random.default_rng(0))
    assert P is not None
    assert pmap.safe[int(P[0, 1]), int(P[0, 0])]
    assert np.hypot(*(P[0] - start)) <= p.inflate_px + p.check_margin_px + 1.5
    assert path_free(pmap.free, P)
    assert segments_free(pmap.free, P[:-1], P[1:], step_px=0.05).all()


def test_goal_deep_in_an_obstacle_returns_none() -> None:
    p = PlannerParams()
    free = np.zeros((100, 100), dtype=bool)
    free[5:40, 5:95] = True
    pmap = build_planning_map(free, p.inflate_px, p.check_margin_px)
    assert (
        plan_path(pmap, np.array([20.5, 20.5]), np.array([50.5, 80.5]), p, np.random.default_rng(0)) is None
    )


@pytest.mark.slow
def test_same_seed_same_path(real_map) -> None:
    _, pmap, p = real_map
    a, b = _random_pairs(pmap, 1, seed=5)[0]
    P1 = plan_path(pmap, a, b, p, np.random.default_rng(7))
    plan_path(pmap, b, a, p, np.random.default_rng(8))
    P2 = plan_path(pmap, a, b, p, np.random.default_rng(7))
    assert P1 is not None
    np.testing.assert_array_equal(P1, P2)


def test_inputs_are_not_mutated() -> None:
    free = _two_rooms()
    before = free.copy()
    p = PlannerParams()
    pmap = build_planning_map(free, p.inflate_px, p.check_margin_px)
    a, b = np.array([20.5, 30.5]), np.array([40.5, 20.5])
    plan_path(pmap, a, b, p, np.random.default_rng(0))
    np.testing.assert_array_equal(free, before)
    np.testing.assert_array_equal(a, [20.5, 30.5])


@pytest.mark.parametrize("bad", [np.array([np.nan, 1.0]), np.array([1.0, 2.0, 3.0]), np.array([-1.0, 5.0])])
def test_bad_positions_raise(bad) -> None:
    p = PlannerParams()
    pmap = build_planning_map(_two_rooms(), p.inflate_px, p.check_margin_px)
    with pytest.raises(ValueError):
        plan_path(pmap, bad, np.array([20.5, 20.5]), p, np.random.default_rng(0))
