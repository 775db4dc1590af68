"""Demonstration collection on a real plan: reproducible, every expert recorded, rewards follow eq. (8),
paired worlds (episode i of every expert starts in the same world and sees the same target trajectories;
other worlds differ). The per-step metrics are tied to the observed state (before the action) by replaying
the recorded actions."""

import numpy as np
import pandas as pd
import pytest

from components.data.collect import collect_demonstrations, episode_specs, summarize
from components.data.dataset import ARRAYS, PolicySamples
from components.evaluation.executors import DaskExecutor
from components.tracking.metrics import step_metrics
from components.tracking.rewards import reward_labels
from components.world.env import TrackingEnv
from components.world.floorplan import load_houseexpo
from params.data import DataParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import ObservationParams, WorldParams

WORLD = WorldParams(observation=ObservationParams(crop_px=256, map_px=32))
HORIZONS = HorizonParams()
DATA = DataParams(episodes_per_expert=2, steps_per_episode=40, seed=3)


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0016652bf7b3ec278d54e0ef94476eb8.json", 100)


@pytest.fixture(scope="module")
def demos(plan):
    return collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), DATA)


def test_every_expert_recorded_in_order(demos):
    steps = demos.steps
    assert len(steps) == 6 * 40
    assert steps.groupby("episode")["expert"].first().tolist() == [0, 0, 1, 1, 2, 2]
    assert steps.groupby("episode")["world"].first().tolist() == [0, 1, 0, 1, 0, 1]
    assert (steps.groupby("episode")["t"].apply(lambda t: (t.diff().dropna() == 1).all())).all()
    assert demos.arrays["frames"].shape == (240, 4, 32, 32) and demos.arrays["frames"].dtype == np.uint8


def _episode_rows(demos, expert: int, world: int) -> np.ndarray:
    s = demos.steps
    return np.flatnonzero(((s["expert"] == expert) & (s["world"] == world)).to_numpy())


@pytest.mark.parametrize("world", [0, 1])
def test_every_expert_starts_in_the_same_world(demos, world):
    rows = [_episode_rows(demos, k, world) for k in range(3)]
    first = [r[0] for r in rows]
    for name in ("frames", "targets", "target_mask", "x_true", "exist", "mu", "Sigma"):
        for k in (1, 2):
            np.testing.assert_array_equal(demos.arrays[name][first[k]], demos.arrays[name][first[0]])
    pose = demos.steps[["x", "y", "theta"]].to_numpy()
    np.testing.assert_array_equal(pose[first[1]], pose[first[0]])
    np.testing.assert_array_equal(pose[first[2]], pose[first[0]])
    # the targets do not react to the robot: the whole trajectory is the world's
    x_true = [demos.arrays["x_true"][r] for r in rows]
    np.testing.assert_array_equal(x_true[1], x_true[0])
    np.testing.assert_array_equal(x_true[2], x_true[0])
    assert np.isfinite(x_true[0][:, demos.arrays["exist"][rows[0][0]]]).all()


def test_other_worlds_differ(demos):
    for k in range(3):
        a, b = _episode_rows(demos, k, 0), _episode_rows(demos, k, 1)
        pose = demos.steps[["x", "y"]].to_numpy()
        assert not np.array_equal(pose[a[0]], pose[b[0]])
        xa, xb = demos.arrays["x_true"][a[0]], demos.arrays["x_true"][b[0]]
        assert xa.shape == xb.shape and not np.array_equal(xa, xb, equal_nan=True)


def test_rewards_are_eq8_of_the_recorded_nll(demos):
    for _, ep in demos.steps.groupby("episode"):
        np.testing.assert_allclose(
            ep["reward"].to_numpy(), reward_labels(ep["nll"].to_numpy(), HORIZONS.T_act), equal_nan=True
        )


def test_nll_column_describes_the_observed_state_before_the_action(plan, demos):
    """Replay each episode's recorded actions in a fresh environment of the same seed: row t's `nll`,
    `rmse` and `entropy` are step_metrics of the state the expert observed (before its action), which is
    also the state of the stored belief arrays; the state after the action gives other numbers."""
    arrays = demos.arrays
    for spec in episode_specs((plan,), DATA):
        env = TrackingEnv(plan, WORLD, HORIZONS, spec.env_seed)
        rows = np.flatnonzero(demos.steps["episode"].to_numpy() == spec.episode)
        after_differs = 0
        for i in rows:
            row = demos.steps.iloc[i]
            before = step_metrics(env.mu, env.Sigma, env.x_true, env.exist, p=WORLD.metrics)
            stored = step_metrics(
                arrays["mu"][i].astype(np.float64),
                arrays["Sigma"][i].astype(np.float64),
                arrays["x_true"][i].astype(np.float64),
                arrays["exist"][i],
                p=WORLD.metrics,
            )
            assert row["t"] == env.t
            np.testing.assert_array_equal(row[["x", "y", "theta"]].to_numpy(float), env.pose)
            for key in ("nll", "rmse", "entropy"):
                assert row[key] == before[key], (spec.episode, int(row["t"]), key)
            assert row["nll"] == pytest.approx(stored["nll"], rel=1e-4, abs=1e-4)  # float32 storage
            env.step(np.array([row["v"], row["omega"]]))
            after = step_metrics(env.mu, env.Sigma, env.x_true, env.exist, p=WORLD.metrics)
            after_differs += after["nll"] != row["nll"]
        assert after_differs > 0.9 * len(rows)


def test_same_seed_same_dataset(plan, demos):
    again = collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), DATA)
    pd.testing.assert_frame_equal(again.steps, demos.steps)
    for name in ARRAYS:
        np.testing.assert_array_equal(again.arrays[name], demos.arrays[name])


def test_dask_workers_give_the_same_dataset(plan, demos):
    """The evaluation's episode executor, with 2 worker processes, records exactly the local loop's data."""
    with DaskExecutor(None, n_workers=2, threads_per_worker=1) as executor:
        parallel = collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), DATA, executor=executor)
    pd.testing.assert_frame_equal(parallel.steps, demos.steps)
    for name in ARRAYS:
        np.testing.assert_array_equal(parallel.arrays[name], demos.arrays[name])


def test_other_seed_other_dataset(plan, demos):
    other = collect_demonstrations(
        (plan,), WORLD, HORIZONS, ExpertParams(), DATA.model_copy(update={"seed": 4})
    )
    assert not np.allclose(other.steps[["x", "y"]].to_numpy(), demos.steps[["x", "y"]].to_numpy())


def test_samples_and_summary(demos):
    ds = PolicySamples(demos)
    assert len(ds) == 6 * (40 - HORIZONS.T_pred + 1)
    summary = summarize(demos)
    assert summary["expert"].tolist() == ["explore", "reacquire", "track"]
    assert summary["samples"].sum() == len(ds)


def test_episode_specs_pair_worlds_and_split_expert_seeds(plan):
    specs = episode_specs((plan, plan), DataParams(episodes_per_expert=2))
    assert len(specs) == 12 and [s.episode for s in specs] == list(range(12))
    # one environment stream per (plan, world), shared by the three experts; one expert stream per episode
    assert len({tuple(s.env_seed.spawn_key) for s in specs}) == 4
    for s in specs:
        twins = [o for o in specs if o.env_seed.spawn_key == s.env_seed.spawn_key]
        assert sorted(o.expert for o in twins) == [0, 1, 2] and {o.world for o in twins} == {s.world}
    keys = {tuple(s.expert_seed.spawn_key) for s in specs} | {tuple(s.env_seed.spawn_key) for s in specs}
    assert len(keys) == 16
