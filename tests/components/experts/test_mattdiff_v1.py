"""MATT-Diff v1's experts (`components/experts/mattdiff_v1.py`), one test per mechanism [MD-v1].

Each test switches on only the mechanism it checks (the world side stays as described), so it fails when
that mechanism is removed:

- outside the planning band the hybrids send (0, 0) (`deadlock_on_failed_plan`) while the frontier expert
  drives back into the band (its entry mode); without the deadlock the hybrids move;
- TRACK is never entered (`track_never_entered`) though targets are detected; ours tracks;
- a timed-out reacquire drops its target for good (`reacquire_dropped`); ours rests it and chases it again;
- the stalest candidate is locked (`expert_profiles_v1`); ours locks the most uncertain;
- `clone()` of a v1 expert acts like the original, through the deadlock and its recovery;
- `make_expert` returns today's classes when no expert-side switch is on.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

from components.experts import make_expert
from components.experts import mattdiff_v1 as v1
from components.experts.experts import FrontierExpert, TimeHybridExpert, UncertaintyHybridExpert, plan_maps
from components.world.env import TrackingEnv
from components.world.floorplan import load_floorplans
from components.world.grid import FloorPlan
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import FloorplanParams, WorldParams, WorldVariantParams

P = ExpertParams()
DESCRIBED = WorldParams()


def _world(**switches: bool) -> WorldParams:
    return WorldParams(variant=WorldVariantParams(**switches))


ALL_EXPERT_SIDE = _world(**{name: True for name in v1.EXPERT_SWITCHES})


def _room() -> FloorPlan:
    """A 240 x 320 px room with 3 px walls and a short wall stub (hand-made, builds in milliseconds)."""
    free = np.ones((240, 320), dtype=bool)
    free[:, :3] = free[:, -3:] = free[:3, :] = free[-3:, :] = False
    free[120:240, 200:206] = False
    return FloorPlan("v1-room", free, 100.0, "procedural")


@pytest.fixture(scope="module")
def room() -> FloorPlan:
    return _room()


@pytest.fixture(scope="module")
def procedural() -> FloorPlan:
    return load_floorplans(FloorplanParams())[0]


def _near_wall_env(plan: FloorPlan, world: WorldParams) -> TrackingEnv:
    """An episode whose robot stands 7 px from the left wall (clearance 7 < 8: outside both bands), facing
    into the room."""
    env = TrackingEnv(plan, world, HorizonParams(), 3)
    env.pose = np.array([9.5, 60.5, 0.0])
    return env


def _moves(env: TrackingEnv, expert, steps: int) -> tuple[list[np.ndarray], np.ndarray]:
    actions = []
    for _ in range(steps):
        a = expert.act(env)
        actions.append(a)
        env.step(a)
    return actions, env.pose[:2].copy()


@pytest.mark.parametrize("k", [1, 2])
def test_outside_the_band_the_hybrids_stand_still(room, k) -> None:
    world = _world(planning_band=True, deadlock_on_failed_plan=True)
    env = _near_wall_env(room, world)
    expert = make_expert(k, P, world, np.random.default_rng(0))
    assert not expert.nav.in_band(plan_maps(room.free, P, world), env.pose[:2])
    actions, end = _moves(env, expert, 30)
    assert all(not a.any() for a in actions)
    assert np.allclose(end, [9.5, 60.5])


@pytest.mark.parametrize("k", [1, 2])
def test_without_the_deadlock_the_hybrids_leave(room, k) -> None:
    world = _world(planning_band=True)
    env = _near_wall_env(room, world)
    _, end = _moves(env, make_expert(k, P, world, np.random.default_rng(0)), 30)
    assert float(np.hypot(*(end - [9.5, 60.5]))) > 20.0


def test_outside_the_band_the_frontier_expert_escapes(room) -> None:
    world = _world(planning_band=True, deadlock_on_failed_plan=True)
    env = _near_wall_env(room, world)
    expert = make_expert(0, P, world, np.random.default_rng(0))
    maps = plan_maps(room.free, P, world)
    assert not expert.nav.in_band(maps, env.pose[:2])
    actions, end = _moves(env, expert, 5)
    assert all(a[0] >= v1.PP_V_MIN for a in actions)
    assert expert.nav.in_band(maps, end)
    assert float(np.hypot(*(end - [9.5, 60.5]))) > 15.0


def _modes(plan: FloorPlan, world: WorldParams, steps: int) -> tuple[set[str], int]:
    env = TrackingEnv(plan, world, HorizonParams(), 0)
    expert = make_expert(2, P, world, np.random.default_rng(0))
    modes, detections = set(), 0
    for _ in range(steps):
        a = expert.act(env)
        modes.add(expert.mode)
        env.step(a)
        detections += int(env.detected.sum())
    return modes, detections


def test_track_is_never_entered_in_v1(room) -> None:
    modes, detections = _modes(room, _world(track_never_entered=True), 200)
    assert detections > 0
    assert modes == {"explore"}


def test_track_is_entered_in_ours(room) -> None:
    modes, detections = _modes(room, DESCRIBED, 200)
    assert detections > 0
    assert "track" in modes


def _chases_of_target(world: WorldParams, plan: FloorPlan, steps: int) -> tuple[int, list[tuple[int, int]]]:
    """Chase intervals (start step, length) on one target kept uncertain and unseen by hand.

    Target j is marked detected once at step 0 and its belief std is held at 120 px (above both reacquire
    thresholds), so it qualifies for a chase at every step unless it rests or was dropped.
    """
    env = TrackingEnv(plan, world, HorizonParams(), 0)
    expert = make_expert(1, P, world, np.random.default_rng(0))
    j = 0
    chased = []
    for _ in range(steps):
        Sigma = env.Sigma.copy()
        Sigma[j] = np.diag([120.0**2, 60.0**2])
        env.Sigma = Sigma
        env.mu = env.mu.copy()
        env.mu[j] = env.x_true[j]
        last = env.last_detect_t.copy()
        last[j] = 0
        env.last_detect_t = last
        a = expert.act(env)
        chased.append(expert.mode == "reacquire" and expert.target == j)
        env.step(a)
    intervals, start = [], None
    for t, c in enumerate([*chased, False]):
        if c and start is None:
            start = t
        elif not c and start is not None:
            intervals.append((start, t - start))
            start = None
    return j, intervals


def test_timed_out_reacquire_drops_the_target_for_good(room) -> None:
    world = _world(reacquire_dropped=True)
    _, intervals = _chases_of_target(world, room, 300)
    assert intervals == [(intervals[0][0], v1.REACQ_MAX_STEPS)]


def test_timed_out_reacquire_rests_the_target_in_ours(room) -> None:
    _, intervals = _chases_of_target(DESCRIBED, room, 300)
    assert len(intervals) >= 2
    assert intervals[0][1] == P.uncertainty.give_up_steps
    assert intervals[1][0] - (intervals[0][0] + intervals[0][1]) == pytest.approx(
        P.uncertainty.give_up_steps, abs=1
    )


def _lock_env() -> types.SimpleNamespace:
    """Two candidates: target 0 most uncertain but seen at step 90, target 1 less uncertain and stalest."""
    Sigma = np.stack([np.diag([300.0**2, 10.0]), np.diag([160.0**2, 10.0]), np.eye(2)])
    return types.SimpleNamespace(t=100, Sigma=Sigma, last_detect_t=np.array([90, 5, 99]))


def test_v1_locks_the_stalest_candidate() -> None:
    expert = make_expert(1, P, _world(expert_profiles_v1=True), np.random.default_rng(0))
    assert expert._lock(_lock_env(), np.array([True, True, False])) == 1


def test_ours_locks_the_most_uncertain_candidate() -> None:
    expert = make_expert(1, P, DESCRIBED, np.random.default_rng(0))
    assert expert._lock(_lock_env(), np.array([True, True, False])) == 0


@pytest.mark.parametrize("k", [0, 1, 2])
def test_clone_of_a_v1_expert_acts_identically(procedural, k) -> None:
    env = TrackingEnv(procedural, ALL_EXPERT_SIDE, HorizonParams(), 0)
    expert = make_expert(k, P, ALL_EXPERT_SIDE, np.random.default_rng(7))
    for _ in range(100):
        env.step(expert.act(env))
    env2 = env.clone()
    twin = expert.clone(env, env2)
    a1, a2 = [], []
    for _ in range(140):
        a1.append(expert.act(env))
        env.step(a1[-1])
        a2.append(twin.act(env2))
        env2.step(a2[-1])
    assert np.array_equal(np.array(a1), np.array(a2))
    assert np.array_equal(env.pose, env2.pose)


@pytest.mark.parametrize(
    ("k", "cls"), [(0, FrontierExpert), (1, UncertaintyHybridExpert), (2, TimeHybridExpert)]
)
@pytest.mark.parametrize(
    "world", [DESCRIBED, _world(sensor_v1=True, exact_measurements=True, rejected_move_keeps_pose=True)]
)
def test_make_expert_without_expert_switches_returns_todays_classes(k, cls, world) -> None:
    assert type(make_expert(k, P, world, np.random.default_rng(0))) is cls


@pytest.mark.parametrize(
    ("k", "cls"), [(0, v1.V1FrontierExpert), (1, v1.V1UncertaintyHybridExpert), (2, v1.V1TimeHybridExpert)]
)
@pytest.mark.parametrize("switch", v1.EXPERT_SWITCHES)
def test_make_expert_with_an_expert_switch_returns_the_v1_class(k, cls, switch) -> None:
    needs = {"deadlock_on_failed_plan": {"planning_band": True}}.get(switch, {})
    expert = make_expert(k, P, _world(**{switch: True}, **needs), np.random.default_rng(0))
    assert type(expert) is cls and expert.k == k
