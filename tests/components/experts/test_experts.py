"""The three experts on a real HouseExpo plan (`components/experts/experts.py`).

Cases: pi1 covers more area than the hybrids in a fixed episode; pi3 keeps the tracked target in view for
most of its interval; pi2 closes in on the target whose belief crossed the threshold; switching experts
every 4 steps works from any state and keeps moving; the same seed gives the same actions.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.experts import EXPERT_NAMES, make_expert
from components.experts.experts import FrontierExpert, TimeHybridExpert, UncertaintyHybridExpert
from components.world.env import TrackingEnv
from components.world.floorplan import load_houseexpo
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import WorldParams

WORLD = WorldParams()
P = ExpertParams()


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0aeb502469942cef9a7503c2c5fb4b0d.json", 100)


def _env(plan, seed: int) -> TrackingEnv:
    return TrackingEnv(plan, WORLD, HorizonParams(), seed)


def _run(env, expert, steps: int, log=None) -> list[np.ndarray]:
    actions = []
    for _ in range(steps):
        a = expert.act(env)
        assert 0.0 <= a[0] <= WORLD.robot.v_max and abs(a[1]) <= WORLD.robot.omega_max
        actions.append(a)
        if log is not None:
            log(env, expert)
        env.step(a)
    return actions


def test_make_expert_indices_and_names() -> None:
    rng = np.random.default_rng(0)
    kinds = [type(make_expert(k, P, WORLD, rng)) for k in range(3)]
    assert kinds == [FrontierExpert, UncertaintyHybridExpert, TimeHybridExpert]
    assert tuple(make_expert(k, P, WORLD, rng).name for k in range(3)) == EXPERT_NAMES
    for bad in (-1, 3, 1.0, True):
        with pytest.raises(ValueError):
            make_expert(bad, P, WORLD, rng)


@pytest.mark.slow
def test_explorer_covers_more_than_the_hybrids(plan) -> None:
    seen = []
    for k in range(3):
        env = _env(plan, 0)
        _run(env, make_expert(k, P, WORLD, np.random.default_rng(0)), 300)
        seen.append(int((env.seen & plan.free).sum()))
    assert seen[0] > 1.3 * seen[1]
    assert seen[0] > 1.3 * seen[2]


@pytest.mark.slow
def test_time_hybrid_keeps_the_target_in_view(plan) -> None:
    env = _env(plan, 0)
    expert = make_expert(2, P, WORLD, np.random.default_rng(0))
    tracked: list[bool] = []

    def log(env, ex):
        if ex.mode == "track":
            tracked.append(bool(env.detected[ex.target]))

    _run(env, expert, 300, log)
    assert len(tracked) >= P.time.track_steps
    assert np.mean(tracked) > 0.7


@pytest.mark.slow
def test_uncertainty_hybrid_heads_for_the_uncertain_target(plan) -> None:
    env = _env(plan, 0)
    expert = make_expert(1, P, WORLD, np.random.default_rng(0))
    chase: list[tuple[int, float]] = []
    started: list[bool] = []

    def log(env, ex):
        if ex.mode == "reacquire" and (not chase or chase[-1][0] == ex.target):
            j = ex.target
            if not chase:
                std = np.sqrt(np.linalg.eigvalsh(env.Sigma[j])[-1])
                qualifies = (
                    std > P.uncertainty.sigma_max_px
                    or env.t - env.last_detect_t[j] > P.uncertainty.stale_steps
                )
                started.append(bool(qualifies and env.last_detect_t[j] >= 0))
            chase.append((j, float(np.hypot(*(env.mu[j] - env.pose[:2])))))

    _run(env, expert, 300, log)
    assert started == [True]
    d = np.array([c[1] for c in chase])
    assert len(d) >= 10
    assert d[-1] < 0.7 * d[0]


def test_switching_every_four_steps_keeps_moving(plan) -> None:
    env = _env(plan, 1)
    experts = [make_expert(k, P, WORLD, np.random.default_rng(10 + k)) for k in range(3)]
    start = env.pose[:2].copy()
    travelled = 0.0
    modes = set()
    for t in range(200):
        ex = experts[(t // 4) % 3]
        a = ex.act(env)
        modes.add(ex.mode)
        prev = env.pose[:2].copy()
        env.step(a)
        travelled += float(np.hypot(*(env.pose[:2] - prev)))
    assert travelled > 400.0
    assert np.hypot(*(env.pose[:2] - start)) > 20.0
    assert "explore" in modes


def test_takeover_mid_episode(plan) -> None:
    env = _env(plan, 2)
    _run(env, make_expert(0, P, WORLD, np.random.default_rng(0)), 60)
    assert env.detected.any()
    late = make_expert(2, P, WORLD, np.random.default_rng(1))
    seen_target = []
    _run(
        env,
        late,
        40,
        lambda env, ex: seen_target.append(ex.mode == "track" and bool(env.detected[ex.target])),
    )
    assert np.mean(seen_target) > 0.9
    explorer = make_expert(0, P, WORLD, np.random.default_rng(2))
    before = env.pose[:2].copy()
    _run(env, explorer, 40)
    assert np.hypot(*(env.pose[:2] - before)) > 50.0


def test_same_seed_same_actions(plan) -> None:
    runs = []
    for _ in range(2):
        env = _env(plan, 3)
        runs.append(np.array(_run(env, make_expert(1, P, WORLD, np.random.default_rng(5)), 120)))
    np.testing.assert_array_equal(runs[0], runs[1])
