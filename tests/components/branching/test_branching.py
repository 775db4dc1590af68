"""Counterfactual branching (components/branching/branching.py) on a real HouseExpo plan.

Cases: a clone shares the static plan arrays and copies the episode state; clones stepped with different
actions draw the same target motion and sensor noise; branching the same expert twice from one state gives
identical trajectories and rewards; a branch leaves the simulator and the expert bitwise untouched; the
branch of expert k equals continuing the original with expert k; the windows of one branch equal shorter
branches; the taken-over experts start fresh on copies of the driver's stream; bad horizons are refused.
The Oracle-rule decider built on these branches is tested in tests/components/evaluation/test_oracle.py.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections import deque

import numpy as np
import pytest

from components.branching.branching import (
    BELIEF_DRAWS,
    belief_future_rewards,
    belief_targets,
    branch,
    branch_experts,
    counterfactual_labels,
    counterfactual_rewards,
    horizon_reward,
    takeover_experts,
)
from components.experts.experts import EXPERT_NAMES, make_expert
from components.tracking.metrics import step_nll
from components.world.env import TrackingEnv
from components.world.floorplan import load_houseexpo
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import ObservationParams, WorldParams

WORLD = WorldParams(observation=ObservationParams(map_px=64))
HORIZONS = HorizonParams()
EXPERTS = ExpertParams()
K = len(EXPERT_NAMES)


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


def state_at(plan, k: int, steps: int, seed: int = 5):
    """An env driven `steps` steps by expert k (observed every T_act steps, as the rollout does)."""
    env = TrackingEnv(plan, WORLD, HORIZONS, seed)
    expert = make_expert(k, EXPERTS, WORLD, np.random.default_rng(seed + 100))
    expert.reset(env)
    for t in range(steps):
        if t % HORIZONS.T_act == 0:
            env.observation()
        env.step(expert.act(env))
    env.observation()
    return env, expert


def assert_same(a, b, path: str = "") -> None:
    """Bitwise equality of two object graphs: arrays (NaN = NaN, same dtype), generators by state."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, np.random.Generator):
        assert a.bit_generator.state == b.bit_generator.state, path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_same(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, list | tuple | deque):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif dataclasses.is_dataclass(a) or type(a).__module__.startswith("components."):
        assert_same(vars(a), vars(b), path)
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _episode_state(env: TrackingEnv) -> dict:
    """Every non-static attribute of the env, deep-copied independently of `clone`."""
    return copy.deepcopy({k: v for k, v in vars(env).items() if k not in TrackingEnv.STATIC})


def _expert_state(expert) -> dict:
    return copy.deepcopy({k: v for k, v in vars(expert).items() if k not in ("_maps", "p", "world")})


def _explorer_state(expert) -> dict:
    return {
        "nav": copy.deepcopy(vars(expert.nav)),
        "explorer": copy.deepcopy(vars(expert.explorer)),
    }


def test_clone_shares_static_arrays_and_copies_state(plan):
    env, _ = state_at(plan, 0, 12)
    twin = env.clone()
    for name in TrackingEnv.STATIC:
        assert getattr(twin, name) is getattr(env, name), name
    for name in ("_visits_pad", "_seen_pad", "_rng_motion", "_rng_sensor", "_history", "_frames"):
        assert getattr(twin, name) is not getattr(env, name), name
    assert_same(_episode_state(twin), _episode_state(env))
    np.testing.assert_array_equal(twin.observation().map, env.observation().map)


def test_clones_draw_the_same_target_motion_and_noise(plan):
    env, _ = state_at(plan, 2, 8)
    a, b = env.clone(), env.clone()
    for t in range(15):
        a.step(np.array([10.0, 0.5]))
        b.step(np.array([0.0, -1.0 if t % 2 else 1.0]))
    assert not np.allclose(a.pose, b.pose)
    np.testing.assert_array_equal(a.x_true, b.x_true)
    assert a._rng_sensor.bit_generator.state == b._rng_sensor.bit_generator.state
    assert a._rng_motion.bit_generator.state == b._rng_motion.bit_generator.state


def test_a_future_seed_gives_the_same_state_another_shared_future(plan):
    """clone(future_seed): the state is copied exactly; clones with one seed draw one future whatever they
    do, another seed or the episode's own streams another; the original's streams are untouched."""
    env, _ = state_at(plan, 2, 8)
    streams = (env._rng_motion.bit_generator.state, env._rng_sensor.bit_generator.state)
    a, b, c, own = env.clone(11), env.clone(11), env.clone(12), env.clone()
    assert_same(
        {n: v for n, v in _episode_state(a).items() if not n.startswith("_rng")},
        {n: v for n, v in _episode_state(env).items() if not n.startswith("_rng")},
    )
    for t in range(15):
        a.step(np.array([10.0, 0.5]))
        b.step(np.array([0.0, -1.0 if t % 2 else 1.0]))
        c.step(np.array([10.0, 0.5]))
        own.step(np.array([10.0, 0.5]))
    np.testing.assert_array_equal(a.x_true, b.x_true)
    assert a._rng_sensor.bit_generator.state == b._rng_sensor.bit_generator.state
    live = env.exist
    assert not np.allclose(a.x_true[live], c.x_true[live]) and not np.allclose(
        a.x_true[live], own.x_true[live]
    )
    assert (env._rng_motion.bit_generator.state, env._rng_sensor.bit_generator.state) == streams
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(
            ValueError, match=re.escape(f"future_seed must be None or an int >= 0, got {bad!r}")
        ):
            env.clone(bad)


def test_branches_with_one_future_seed_share_it_and_differ_from_the_episodes(plan):
    env, expert = state_at(plan, 0, 30)
    planners = takeover_experts(env, expert, EXPERTS, WORLD)
    seeded, again, own = (branch_experts(env, planners, 20, s) for s in (5, 5, None))
    for x, y in zip(seeded, again, strict=True):
        np.testing.assert_array_equal(x.nll_t, y.nll_t)
    for x in seeded[1:]:
        np.testing.assert_array_equal(x.trace.x_true, seeded[0].trace.x_true)
    assert not np.allclose(seeded[0].trace.x_true[:, env.exist], own[0].trace.x_true[:, env.exist])
    np.testing.assert_array_equal(branch(env, planners[1], 20, 5).nll_t, seeded[1].nll_t)


def test_a_clone_with_other_targets_keeps_everything_the_robot_recorded(plan):
    env, _ = state_at(plan, 2, 30)
    x = np.full((env.J, 2), np.nan)
    x[:2] = [[40.5, 50.5], [60.5, 70.5]]
    exist = np.arange(env.J) < 2
    twin = env.clone(targets=(x, exist))
    np.testing.assert_array_equal(twin.x_true, x)
    assert list(twin.exist) == list(exist) and twin.n_targets == 2
    np.testing.assert_array_equal(twin.mu, env.mu)
    np.testing.assert_array_equal(twin.seen, env.seen)
    assert env.n_targets == int(env.exist.sum()) and not np.array_equal(
        env.x_true, twin.x_true, equal_nan=True
    )
    x[0] = 0.0  # the clone holds its own copy
    assert twin.x_true[0, 0] == 40.5
    bad = [
        ((x[:3], exist), "targets must be"),
        ((x, exist.astype(int)), "targets must be"),
        ((np.where(exist[:, None], x, 1.0), exist), "NaN elsewhere"),
        ((np.full((env.J, 2), np.nan), exist), "finite where a target exists"),
    ]
    for targets, message in bad:
        with pytest.raises(ValueError, match=message):
            env.clone(targets=targets)


def _knowing_only(env: TrackingEnv) -> TrackingEnv:
    """The same recorded state with other true targets: what belief_targets may not read."""
    x = np.full((env.J, 2), np.nan)
    x[: env.J] = [[30.5 + 7 * j, 40.5 + 3 * j] for j in range(env.J)]
    return env.clone(targets=(x, np.ones(env.J, dtype=bool)))


def test_belief_targets_follow_the_robots_knowledge_not_the_truth(plan):
    env, _ = state_at(plan, 2, 150)
    known = env.last_detect_t >= 0
    assert known.any() and not known.all(), "the state must hold both detected and undetected slots"
    p = WORLD.targets
    lowest = max(p.n_min, int(np.flatnonzero(known).max()) + 1)
    counts, spawnable = set(), env._clearance >= p.clearance_px
    for seed in range(40):
        x, exist = belief_targets(env, np.random.default_rng(seed))
        n = int(exist.sum())
        counts.add(n)
        assert list(exist) == [j < n for j in range(env.J)] and lowest <= n <= p.n_max
        assert np.isnan(x[~exist]).all() and np.isfinite(x[exist]).all()
        cells = np.floor(x[exist]).astype(int)
        assert env._free[cells[:, 1], cells[:, 0]].all()
        fresh = exist & ~known  # never detected: on an unseen cell centre with the spawn clearance
        c = cells[fresh[exist]]
        assert (spawnable[c[:, 1], c[:, 0]] & ~env.seen[c[:, 1], c[:, 0]]).all()
        np.testing.assert_array_equal(x[fresh] % 1.0, 0.5)
        # the same draws whatever the true targets are
        x2, exist2 = belief_targets(_knowing_only(env), np.random.default_rng(seed))
        np.testing.assert_array_equal(x2, x)
        assert list(exist2) == list(exist)
    assert counts == set(range(lowest, p.n_max + 1))


def _fake_env(free, *, mu, Sigma=None, last_detect_t, seen=None, fov=None, clearance=None, n=(3, 3)):
    """The fields `belief_targets` reads, on a hand-made grid (rows, cols): every rule can be pinned."""
    from types import SimpleNamespace

    free = np.asarray(free, dtype=bool)
    J = len(last_detect_t)
    targets = WORLD.targets.model_copy(update={"n_min": n[0], "n_max": n[1], "clearance_px": 2.0})
    return SimpleNamespace(
        world=SimpleNamespace(targets=targets),
        last_detect_t=np.asarray(last_detect_t),
        J=J,
        plan=SimpleNamespace(free=free),
        clearance=np.where(free, 2.0, 0.0) if clearance is None else np.asarray(clearance, dtype=float),
        seen=np.zeros_like(free) if seen is None else np.asarray(seen, dtype=bool),
        fov=np.zeros_like(free) if fov is None else np.asarray(fov, dtype=bool),
        mu=np.asarray(mu, dtype=float),
        Sigma=np.tile(np.eye(2) * 1e-6, (J, 1, 1)) if Sigma is None else np.asarray(Sigma, dtype=float),
    )


def _ring_grid(n: int = 8) -> np.ndarray:
    """Free everywhere but the second and second-to-last rows and columns: a clipped index that is off by
    one reads a blocked cell."""
    free = np.ones((n, n), dtype=bool)
    free[[1, n - 2], :] = False
    free[:, [1, n - 2]] = False
    return free


@pytest.mark.parametrize(
    "xy, expected",
    [
        ((0.9, 3.9), (0.9, 3.9)),  # column 0 and row 3: inside, free, kept
        ((3.9, 0.9), (3.9, 0.9)),  # row 0
        ((7.9, 3.9), (7.9, 3.9)),  # the last column
        ((3.9, 7.9), (3.9, 7.9)),  # the last row
        ((-0.5, 3.5), (0.5, 3.5)),  # left of the grid: the nearest free centre
        ((3.5, -0.5), (3.5, 0.5)),  # above it
        ((8.5, 3.5), (7.5, 3.5)),  # right of it (a clip to W would index past the edge)
        ((3.5, 8.5), (3.5, 7.5)),  # below it
    ],
)
def test_a_belief_draw_is_kept_only_on_a_free_cell_inside_the_plan(xy, expected):
    env = _fake_env(_ring_grid(), mu=[xy, (3.5, 3.5), (4.5, 4.5)], last_detect_t=[0, 5, 9])
    x, exist = belief_targets(env, np.random.default_rng(0))
    assert exist.all()  # slot 2 was detected, so n = 3
    # a slot last detected at t = 0 counts as detected: drawn from its belief, not placed on a cell centre
    np.testing.assert_allclose(x[0], expected, atol=0.01)


def test_a_belief_keeps_its_first_draw_on_a_free_cell():
    free = np.zeros((6, 6), dtype=bool)
    free[:, 3:] = True
    env = _fake_env(free, mu=[(3.0, 3.0)], Sigma=[np.eye(2) * 0.5], last_detect_t=[2], n=(1, 1))
    draws = np.random.default_rng(4).multivariate_normal(env.mu[0], env.Sigma[0], size=BELIEF_DRAWS)
    ok = free[np.floor(draws[:, 1]).astype(int), np.floor(draws[:, 0]).astype(int)]
    assert not ok[0] and ok.any(), "the first draw must be blocked and a later one free"
    x, _ = belief_targets(env, np.random.default_rng(4))
    np.testing.assert_array_equal(x[0], draws[np.argmax(ok)])


def test_a_never_detected_slot_lands_on_the_centre_of_an_unseen_spawnable_cell_or_the_fallbacks():
    free = np.ones((5, 5), dtype=bool)
    clearance = np.full((5, 5), 1.0)
    clearance[3, 1] = 2.0  # the only spawnable cell: exactly the spawn clearance
    clearance[1, 4] = 2.0
    seen = np.zeros((5, 5), dtype=bool)
    seen[1, 4] = True  # seen: not a candidate while an unseen one remains
    env = _fake_env(free, mu=[(0.0, 0.0)], last_detect_t=[-1], clearance=clearance, seen=seen, n=(1, 1))
    for seed in range(5):
        x, exist = belief_targets(env, np.random.default_rng(seed))
        assert exist.all()
        np.testing.assert_array_equal(x[0], (1.5, 3.5))
    # every spawnable cell seen: those outside the current view; then any spawnable cell
    seen[:] = True
    fov = np.zeros((5, 5), dtype=bool)
    fov[3, 1] = True
    env = _fake_env(
        free, mu=[(0.0, 0.0)], last_detect_t=[-1], clearance=clearance, seen=seen, fov=fov, n=(1, 1)
    )
    for seed in range(10):
        np.testing.assert_array_equal(belief_targets(env, np.random.default_rng(seed))[0][0], (4.5, 1.5))
    fov[1, 4] = True
    env = _fake_env(
        free, mu=[(0.0, 0.0)], last_detect_t=[-1], clearance=clearance, seen=seen, fov=fov, n=(1, 1)
    )
    got = {tuple(belief_targets(env, np.random.default_rng(s))[0][0]) for s in range(20)}
    assert got == {(1.5, 3.5), (4.5, 1.5)}


def test_with_nothing_detected_the_count_is_drawn_from_n_min_up():
    env = _fake_env(np.ones((6, 6), dtype=bool), mu=np.zeros((4, 2)), last_detect_t=[-1] * 4, n=(2, 4))
    counts = {int(belief_targets(env, np.random.default_rng(s))[1].sum()) for s in range(40)}
    assert counts == {2, 3, 4}


@pytest.mark.parametrize("xy, expected", [((3.4, 2.5), (2.5, 2.5)), ((3.6, 2.5), (4.5, 2.5))])
def test_the_nearest_free_cell_centre_is_measured_from_cell_centres(xy, expected):
    free = np.zeros((5, 6), dtype=bool)
    free[2, [2, 4]] = True
    env = _fake_env(free, mu=[xy], last_detect_t=[1], n=(1, 1))
    # the belief's draws sit between the two free cells, on a blocked one: the nearest centre stands in
    np.testing.assert_array_equal(belief_targets(env, np.random.default_rng(0))[0][0], expected)


def test_belief_future_rewards_average_each_experts_branches_from_imagined_targets(plan):
    """Seed by seed: targets from `belief_targets` on the seed's third child, one future shared by the K
    experts, the mean over seeds in order; the true targets are never read; no seed is refused."""
    env, expert = state_at(plan, 2, 150)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    seeds = [11, 2**40 + 3, 7]
    by_hand = []
    for sd in seeds:
        targets = belief_targets(env, np.random.default_rng(np.random.SeedSequence(sd).spawn(3)[2]))
        by_hand.append([branch(env, x, 8, sd, targets).reward() for x in experts])
    got = belief_future_rewards(env, experts, 8, seeds)
    assert got.shape == (K,)
    np.testing.assert_array_equal(got, np.mean(by_hand, axis=0))
    assert not np.array_equal(got, np.mean(by_hand[:2], axis=0)), "the third future did not count"
    other = _knowing_only(env)
    twins = [x.clone(env, other) for x in experts]
    np.testing.assert_array_equal(belief_future_rewards(other, twins, 8, seeds), got)
    with pytest.raises(ValueError, match="^belief_future_rewards needs at least one future seed$"):
        belief_future_rewards(env, experts, 8, [])


def test_a_remembered_target_is_drawn_from_its_belief_or_placed_at_the_nearest_free_cell(plan):
    env, _ = state_at(plan, 2, 150)
    j = int(np.flatnonzero(env.last_detect_t >= 0)[0])
    twin = env.clone()
    free = np.argwhere(env._free)[len(np.argwhere(env._free)) // 2]  # (row, col) of a free cell
    twin.mu = env.mu.copy()
    twin.Sigma = env.Sigma.copy()
    twin.mu[j] = [free[1] + 0.3, free[0] + 0.6]
    twin.Sigma[j] = np.eye(2) * 1e-6
    x, _ = belief_targets(twin, np.random.default_rng(0))
    np.testing.assert_allclose(x[j], twin.mu[j], atol=0.01)
    wall = np.argwhere(~env._free)
    inner = wall[(wall[:, 0] > 5) & (wall[:, 1] > 5)][0]
    twin.mu[j] = [inner[1] + 0.5, inner[0] + 0.5]  # inside an obstacle, no spread: the nearest free centre
    x, _ = belief_targets(twin, np.random.default_rng(0))
    rows, cols = np.nonzero(env._free)
    d = np.hypot(cols + 0.5 - twin.mu[j, 0], rows + 0.5 - twin.mu[j, 1])
    assert np.hypot(*(x[j] - twin.mu[j])) == pytest.approx(d.min())
    assert env._free[int(x[j, 1]), int(x[j, 0])]


@pytest.mark.parametrize("k", range(K))
def test_branching_the_same_expert_twice_is_identical(plan, k):
    env, expert = state_at(plan, k, 30)
    one, two = branch(env, expert, 24), branch(env, expert, 24)
    np.testing.assert_array_equal(one.actions, two.actions)
    np.testing.assert_array_equal(one.trace.pose, two.trace.pose)
    np.testing.assert_array_equal(one.trace.mu, two.trace.mu)
    np.testing.assert_array_equal(one.trace.Sigma, two.trace.Sigma)
    np.testing.assert_array_equal(one.nll_t, two.nll_t)
    assert one.reward() == two.reward()
    assert one.k == k and one.H == 24 and np.ptp(one.trace.pose[:, :2], axis=0).max() > 1.0


@pytest.mark.parametrize("k", range(K))
def test_a_branch_leaves_simulator_and_expert_untouched(plan, k):
    env, expert = state_at(plan, k, 30)
    others = [make_expert(j, EXPERTS, WORLD, np.random.default_rng(j)) for j in range(K)]
    for x in others:
        x.reset(env)
    env.step(expert.act(env))  # leave a view queued for `seen`: the branches must not apply it here
    before_env, before_x, before_parts = _episode_state(env), _expert_state(expert), _explorer_state(expert)
    before_others = [_explorer_state(x) for x in others]
    branch(env, expert, 30)
    branch_experts(env, others, 10)
    assert_same(_episode_state(env), before_env)
    assert_same(_expert_state(expert), before_x)
    assert_same(_explorer_state(expert), before_parts)
    assert_same([_explorer_state(x) for x in others], before_others)
    assert env._pending


@pytest.mark.parametrize("k", range(K))
def test_branch_of_expert_k_equals_continuing_with_expert_k(plan, k):
    env, expert = state_at(plan, 0, 30)
    driver = expert if k == 0 else make_expert(k, EXPERTS, WORLD, np.random.default_rng(77))
    if k != 0:
        driver.reset(env)
    b = branch(env, driver, 40)
    poses, nll, actions = [], [], []
    for _ in range(40):
        a = driver.act(env)
        env.step(a)
        actions.append(a)
        poses.append(env.pose.copy())
        nll.append(step_nll(env.mu, env.Sigma, env.x_true, env.exist, p=WORLD.metrics))
    np.testing.assert_array_equal(b.actions, np.stack(actions))
    np.testing.assert_array_equal(b.nll_t, np.array(nll))
    np.testing.assert_array_equal(b.trace.pose, np.stack(poses))
    np.testing.assert_array_equal(b.trace.mu[-1], env.mu)
    np.testing.assert_array_equal(b.trace.Sigma[-1], env.Sigma)


def test_windows_of_one_branch_equal_shorter_branches(plan):
    env, expert = state_at(plan, 1, 20)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    both = counterfactual_rewards(env, experts, (HORIZONS.T_act, 20))
    assert both.shape == (K, 2)
    for k, x in enumerate(experts):
        assert both[k, 0] == branch(env, x, HORIZONS.T_act).reward()
        short = branch(env, x, 20)
        assert both[k, 1] == short.reward() == pytest.approx(-short.nll_t.mean(), abs=1e-12)


def test_takeover_experts_keep_the_driver_and_start_the_others_fresh(plan):
    env, expert = state_at(plan, 2, 20)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    assert [x.k for x in experts] == list(range(K)) and experts[2] is expert
    for x in (experts[0], experts[1]):
        assert x.rng is not expert.rng and x.rng.bit_generator.state == expert.rng.bit_generator.state
        assert x.nav.path is None


def test_horizon_reward_is_the_mean_of_the_window():
    nll = np.array([3.0, 5.0, 10.0])
    assert (
        horizon_reward(nll, 1) == -3.0 and horizon_reward(nll, 2) == -4.0 and horizon_reward(nll, 3) == -6.0
    )
    with pytest.raises(ValueError, match="1 <= h <= H"):
        horizon_reward(nll, 4)


def test_bad_horizons_are_refused(plan):
    env, expert = state_at(plan, 0, 2)
    with pytest.raises(ValueError, match="positive int"):
        branch(env, expert, 0)


def test_an_expert_clone_keeps_one_random_stream_and_shares_the_maps(plan):
    env, expert = state_at(plan, 1, 12)
    twin_env = env.clone()
    twin = expert.clone(env, twin_env)
    assert twin.rng is not expert.rng and twin.nav.rng is twin.rng and twin.explorer.rng is twin.rng
    assert twin.rng.bit_generator.state == expert.rng.bit_generator.state
    assert twin._maps is expert._maps and twin.p is expert.p
    assert twin._env_id == id(twin_env) and expert._env_id == id(env)
    other = make_expert(0, EXPERTS, WORLD, np.random.default_rng(0))  # never bound: the copy is not bound
    assert other.clone(env, twin_env)._env_id is None


def test_branch_nll_uses_the_worlds_metric_params(plan):
    """A world with its own covariance clip scores branches with it, not with the defaults."""
    from params.world import MetricParams

    world = WORLD.model_copy(update={"metrics": MetricParams(eig_min=1e-6, eig_max=30.0**2)})
    env = TrackingEnv(plan, world, HORIZONS, 5)
    expert = make_expert(2, EXPERTS, world, np.random.default_rng(105))
    expert.reset(env)
    b = branch(env, expert, 12)
    t = b.trace
    own = [step_nll(t.mu[i], t.Sigma[i], t.x_true[i], t.exist[i], p=world.metrics) for i in range(b.H)]
    default = [step_nll(t.mu[i], t.Sigma[i], t.x_true[i], t.exist[i]) for i in range(b.H)]
    np.testing.assert_array_equal(b.nll_t, own)
    assert not np.allclose(own, default)


def test_horizons_of_one_step_are_valid_and_others_are_refused(plan):
    env, expert = state_at(plan, 0, 2)
    assert branch(env, expert, 1).H == 1
    assert counterfactual_rewards(env, takeover_experts(env, expert, EXPERTS, WORLD), (1,)).shape == (K, 1)
    for bad in (True, 2.0, -1):
        with pytest.raises(ValueError, match="positive int"):
            branch(env, expert, bad)
    for bad in ((), (0, 4)):
        with pytest.raises(ValueError, match="horizons must be positive ints"):
            counterfactual_rewards(env, [expert], bad)
    with pytest.raises(ValueError, match="^branch_experts needs at least one expert$"):
        branch_experts(env, [], 4)


def test_horizon_reward_refuses_a_non_vector_and_a_bool_window_and_sums_in_float64():
    with pytest.raises(ValueError, match="1 <= h <= H"):
        horizon_reward(np.ones((2, 2)), 1)
    with pytest.raises(ValueError, match="1 <= h <= H"):
        horizon_reward(np.ones(3), True)
    # float32 would round 2^24 + 1 + 1 to 2^24; the reward is taken in float64.
    nll = np.array([2.0**24, 1.0, 1.0], dtype=np.float32)
    assert horizon_reward(nll, 3) == -(2.0**24 + 2.0) / 3


def test_takeover_experts_leave_the_drivers_stream_alone(plan):
    """The taken-over experts draw from copies: labelling a state must not advance the demonstrator's
    stream, or the demonstration would depend on whether it is labelled."""
    env, expert = state_at(plan, 2, 20)
    before = copy.deepcopy(expert.rng.bit_generator.state)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    for x in experts[:2]:
        x.rng.random(8)
        assert x.rng.bit_generator is not expert.rng.bit_generator
    assert expert.rng.bit_generator.state == before


@pytest.mark.parametrize("n_actions", [0, 3, 25])
def test_counterfactual_labels_are_the_rewards_and_first_actions_of_one_branch_per_expert(plan, n_actions):
    env, expert = state_at(plan, 1, 20)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    windows = (HORIZONS.T_act, 20)
    rewards, actions = counterfactual_labels(env, experts, windows, n_actions)
    # The rewards do not depend on how many actions are kept (25 > 20 branches longer, the same windows).
    np.testing.assert_array_equal(rewards, counterfactual_rewards(env, experts, windows))
    assert actions.shape == (K, n_actions, 2) and actions.dtype == np.float64
    for k, x in enumerate(experts):
        np.testing.assert_array_equal(actions[k], branch(env, x, max(n_actions, 1)).actions[:n_actions])


@pytest.mark.parametrize("n_actions", [-1, 2.0, True, "3"])
def test_counterfactual_labels_refuse_a_bad_action_count(plan, n_actions):
    env, expert = state_at(plan, 0, 2)
    experts = takeover_experts(env, expert, EXPERTS, WORLD)
    with pytest.raises(ValueError, match=rf"n_actions must be an int >= 0, got {re.escape(repr(n_actions))}"):
        counterfactual_labels(env, experts, (HORIZONS.T_act,), n_actions)
