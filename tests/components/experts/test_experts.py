"""The three experts on real HouseExpo plans (`components/experts/experts.py`).

Behaviour claims are stated over PAIRS, six (plan, seed) pairs fixed in advance (the first three plans of the
shared folder in name order, seeds 0 and 1), as means or majorities; each threshold comes from the spread
measured over 24 pairs (the first eight plans, seeds 0-2, same step counts; numbers in docs/TESTING.md):

- pi1 (frontier) sees more of the plan in 200 steps than pi2 and pi3, on average and on most pairs;
- pi3 (time hybrid) keeps its tracked target detected during its track intervals;
- pi2 (uncertainty hybrid) starts a chase only on a qualifying target and closes in on it;
- switching experts every 4 steps keeps the robot moving;
- pi3 taking over from pi1 once a target is in view tracks it, and pi1 taking over again leaves.

Plus: indices and names, and the same seed giving the same actions.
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
PLANS = (
    "0004d52d1aeeb8ae6de39d6bd993e992",
    "0016652bf7b3ec278d54e0ef94476eb8",
    "0099c392987b98355e984f7d06837dbc",
)
PAIRS = tuple((name, seed) for name in PLANS for seed in (0, 1))
SOLO_STEPS = 200


@pytest.fixture(scope="module")
def plans(shared_data):
    return {name: load_houseexpo(shared_data / "houseexpo" / f"{name}.json", 100) for name in PLANS}


@pytest.fixture(scope="module")
def plan(plans):
    return plans[PLANS[0]]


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


class FirstChase:
    """pi2's first contiguous reacquire interval on one target: did it qualify, and the distances to it."""

    def __init__(self) -> None:
        self.target: int | None = None
        self.open = True
        self.qualified: bool | None = None
        self.distances: list[float] = []

    def __call__(self, env, ex) -> None:
        if not self.open:
            return
        if ex.mode != "reacquire" or (self.target is not None and ex.target != self.target):
            self.open = self.target is None
            return
        j = ex.target
        if self.target is None:
            self.target = j
            std = np.sqrt(np.linalg.eigvalsh(env.Sigma[j])[-1])
            stale = env.t - env.last_detect_t[j] > P.uncertainty.stale_steps
            self.qualified = bool((std > P.uncertainty.sigma_max_px or stale) and env.last_detect_t[j] >= 0)
        self.distances.append(float(np.hypot(*(env.mu[j] - env.pose[:2]))))


@pytest.fixture(scope="module")
def solo(plans) -> list[dict]:
    """Each expert alone for SOLO_STEPS steps on every pair: seen area, pi3's track log, pi2's first chase."""
    out = []
    for name, seed in PAIRS:
        plan = plans[name]
        row: dict = {"pair": (name[:8], seed), "seen": []}
        tracked: list[bool] = []
        chase = FirstChase()

        def log(env, ex, tracked=tracked, chase=chase):
            if isinstance(ex, TimeHybridExpert) and ex.mode == "track":
                tracked.append(bool(env.detected[ex.target]))
            if isinstance(ex, UncertaintyHybridExpert):
                chase(env, ex)

        for k in range(3):
            env = _env(plan, seed)
            _run(env, make_expert(k, P, WORLD, np.random.default_rng(seed)), SOLO_STEPS, log)
            row["seen"].append(int((env.seen & plan.free).sum()))
        row["tracked"], row["chase"] = tracked, chase
        out.append(row)
    return out


def test_make_expert_indices_and_names() -> None:
    rng = np.random.default_rng(0)
    kinds = [type(make_expert(k, P, WORLD, rng)) for k in range(3)]
    assert kinds == [FrontierExpert, UncertaintyHybridExpert, TimeHybridExpert]
    assert tuple(make_expert(k, P, WORLD, rng).name for k in range(3)) == EXPERT_NAMES
    for bad in (-1, 3, 1.0, True):
        with pytest.raises(ValueError):
            make_expert(bad, P, WORLD, rng)


@pytest.mark.slow
def test_explorer_covers_more_than_the_hybrids(solo) -> None:
    """Measured over 24 pairs: seen(pi1) / seen(pi2) mean 1.11 (sd 0.16, >= 1 on 23), seen(pi1) / seen(pi3)
    mean 1.72 (sd 0.72, >= 1 on all). A hybrid equals pi1 exactly while it never leaves explore mode."""
    r_pi2 = np.array([r["seen"][0] / r["seen"][1] for r in solo])
    r_pi3 = np.array([r["seen"][0] / r["seen"][2] for r in solo])
    assert r_pi2.mean() > 1.0, r_pi2
    assert r_pi3.mean() > 1.2, r_pi3
    assert (r_pi2 >= 1.0).sum() >= 5 and (r_pi3 >= 1.0).sum() >= 5, (r_pi2, r_pi3)


@pytest.mark.slow
def test_time_hybrid_keeps_the_target_in_view(solo) -> None:
    """Measured over 24 pairs: 22 had a track interval and every one kept its target detected throughout."""
    with_track = [r["tracked"] for r in solo if r["tracked"]]
    assert len(with_track) >= 4
    assert all(len(t) >= P.time.track_steps for t in with_track)
    assert np.mean([np.mean(t) for t in with_track]) > 0.9


@pytest.mark.slow
def test_uncertainty_hybrid_heads_for_the_uncertain_target(solo) -> None:
    """Measured over 24 pairs: 18 chases, every one on a qualifying target; distance at the end of the first
    chase over the distance at its start: mean 0.73, sd 0.20, below 1 on 16 of 18 (1.0 on the two 2-step
    chases). Threshold: 0.9, two standard errors of a six-pair mean above 0.73."""
    chases = [r["chase"] for r in solo if r["chase"].target is not None]
    assert len(chases) >= 4
    assert all(c.qualified for c in chases)
    ratios = np.array([c.distances[-1] / c.distances[0] for c in chases])
    assert ratios.mean() < 0.9, ratios
    assert (ratios < 1.0).sum() > len(ratios) / 2, ratios


@pytest.mark.slow
def test_switching_every_four_steps_keeps_moving(plans) -> None:
    """Measured over 24 pairs (150 steps): travelled 480-1069 px (mean 756), net displacement 102-729 px."""
    travelled_all, displaced_all, explored = [], [], []
    for name, seed in PAIRS:
        env = _env(plans[name], 100 + seed)
        experts = [make_expert(k, P, WORLD, np.random.default_rng(10 + k + seed)) for k in range(3)]
        start = env.pose[:2].copy()
        travelled = 0.0
        modes = set()
        for t in range(150):
            ex = experts[(t // 4) % 3]
            a = ex.act(env)
            modes.add(ex.mode)
            prev = env.pose[:2].copy()
            env.step(a)
            travelled += float(np.hypot(*(env.pose[:2] - prev)))
        travelled_all.append(travelled)
        displaced_all.append(float(np.hypot(*(env.pose[:2] - start))))
        explored.append("explore" in modes)
    assert min(travelled_all) > 400.0, travelled_all
    assert min(displaced_all) > 50.0, displaced_all
    assert all(explored)


@pytest.mark.slow
def test_takeover_mid_episode(plans) -> None:
    """pi1 runs until a target is in view (at least 20, at most 150 steps), pi3 takes over for 40 steps,
    then a fresh pi1 for 40. Measured over 24 pairs: 19 had a target in view at the hand-over; pi3 kept it
    detected for all 40 steps on each of them; pi1 then moved 45-358 px away (mean 198, sd 85)."""
    fractions, away = [], []
    for name, seed in PAIRS:
        env = _env(plans[name], seed)
        first = make_expert(0, P, WORLD, np.random.default_rng(seed))
        while env.t < 150 and not (env.t >= 20 and env.detected.any()):
            env.step(first.act(env))
        if not env.detected.any():
            continue
        late = make_expert(2, P, WORLD, np.random.default_rng(seed + 1))
        seen_target: list[bool] = []
        _run(
            env,
            late,
            40,
            lambda env, ex, out=seen_target: out.append(ex.mode == "track" and bool(env.detected[ex.target])),
        )
        fractions.append(np.mean(seen_target))
        before = env.pose[:2].copy()
        _run(env, make_expert(0, P, WORLD, np.random.default_rng(seed + 2)), 40)
        away.append(float(np.hypot(*(env.pose[:2] - before))))
    assert len(fractions) >= 4
    assert np.mean(fractions) > 0.9, fractions
    assert np.mean(away) > 100.0, away


def test_same_seed_same_actions(plan) -> None:
    runs = []
    for _ in range(2):
        env = _env(plan, 3)
        runs.append(np.array(_run(env, make_expert(1, P, WORLD, np.random.default_rng(5)), 120)))
    np.testing.assert_array_equal(runs[0], runs[1])
