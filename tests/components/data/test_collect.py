"""Demonstration collection on a real plan: reproducible, every expert recorded, rewards follow eq. (8),
paired worlds (episode i of every expert starts in the same world and sees the same target trajectories;
other worlds differ). The per-step metrics are tied to the observed state (before the action) by replaying
the recorded actions."""

import numpy as np
import pandas as pd
import pytest

from components.branching.branching import belief_future_rewards, takeover_experts
from components.data.collect import (
    collect_demonstrations,
    counterfactual_steps,
    episode_specs,
    frame_to_uint8,
    label_futures_stream,
    record_episode,
    summarize,
)
from components.data.dataset import ARRAYS, STEP_COLUMNS, Demonstrations, PolicySamples, cf_columns
from components.executors import DaskExecutor
from components.experts.experts import EXPERT_NAMES, make_expert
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
DATA = DataParams(episodes_per_expert=2, steps_per_episode=40, seed=3, counterfactual_every=0)
DETECTING = DATA.model_copy(update={"seed": 1})
"""Seed 1 on this plan: in world 0 a target enters the field of view at t = 4, so within 12 steps the stored
slots change and the T_obs history entries differ (seed 3, DATA's, never puts a target in a slot)."""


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


CF_DATA = DATA.model_copy(update={"counterfactual_every": 8, "counterfactual_horizon": 10})


@pytest.fixture(scope="module")
def cf_demos(plan):
    return collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), CF_DATA)


def test_counterfactual_labels_leave_the_demonstrations_unchanged(demos, cf_demos):
    pd.testing.assert_frame_equal(cf_demos.steps[list(STEP_COLUMNS)], demos.steps[list(STEP_COLUMNS)])
    for name in ARRAYS:
        np.testing.assert_array_equal(cf_demos.arrays[name], demos.arrays[name])
    assert "cf" not in demos.steps.columns
    assert cf_demos.meta["counterfactual_horizon"] == 10


def test_counterfactual_rows_and_the_demonstrators_own_label(cf_demos):
    rows = cf_demos.counterfactual_rows()
    steps = cf_demos.steps
    assert sorted(set(steps["t"].to_numpy()[rows])) == [0, 8, 16, 24]  # 40 steps, T_pred 16
    assert len(rows) == 6 * 4  # 2 worlds x 3 experts
    short, long = cf_demos.counterfactual_rewards(rows, False), cf_demos.counterfactual_rewards(rows, True)
    own = steps["expert"].to_numpy()[rows]
    # The demonstrator's branch continues the demonstration: its labels are the recorded eq. (8) windows.
    np.testing.assert_array_equal(short[np.arange(len(rows)), own], steps["reward"].to_numpy()[rows])
    nll = steps["nll"].to_numpy()
    expected_long = np.array([-nll[r + 1 : r + 11].mean() for r in rows])
    np.testing.assert_allclose(long[np.arange(len(rows)), own], expected_long, rtol=0, atol=1e-12)
    assert np.isnan(steps.loc[~steps["cf"], "cf_reward_track"]).all()


def test_counterfactual_labels_are_reproducible(plan, cf_demos):
    """Collected again in the same process (branches ran before): the same labels, bit for bit."""
    again = collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), CF_DATA)
    pd.testing.assert_frame_equal(again.steps, cf_demos.steps)


def test_frames_are_stored_as_rounded_clipped_bytes():
    frame = np.array([-0.2, 0.0, 0.3, 0.5, 1.0, 1.7]).reshape(1, 1, 6)
    out = frame_to_uint8(frame)
    assert out.dtype == np.uint8
    assert out.ravel().tolist() == [0, 0, 76, 128, 255, 255]  # rint(76.5) = 76, rint(127.5) = 128


def test_counterfactual_steps_start_full_training_samples():
    assert counterfactual_steps(40, 8, HORIZONS) == {0, 8, 16, 24}  # the last sample starts at 40 - T_pred
    assert counterfactual_steps(40, 0, HORIZONS) == set()
    assert counterfactual_steps(40, 7, HORIZONS) == {0, 7, 14, 21}
    # With T_pred = T_act the reward window (t + 1 ... t + T_act) decides where the last sample starts.
    equal = HorizonParams(T_pred=4, T_act=4)
    assert counterfactual_steps(20, 5, equal) == {0, 5, 10, 15}
    assert counterfactual_steps(19, 5, equal) == {0, 5, 10}
    # Every such step is one that `sample_rows` keeps.
    assert max(counterfactual_steps(40, 1, HORIZONS)) == 40 - max(HORIZONS.T_pred, HORIZONS.T_act + 1)


def test_collection_without_a_plan_is_refused():
    with pytest.raises(ValueError, match=r"^collect_demonstrations: no floor plan given$"):
        collect_demonstrations((), WORLD, HORIZONS, ExpertParams(), DATA)


def test_metadata_describes_the_dataset(plan, demos):
    assert demos.meta == {
        "T_obs": HORIZONS.T_obs,
        "T_pred": HORIZONS.T_pred,
        "T_act": HORIZONS.T_act,
        "S": WORLD.observation.map_px,
        "J": WORLD.targets.n_max,
        "F": demos.arrays["targets"].shape[-1],
        "v_max": WORLD.robot.v_max,
        "omega_max": WORLD.robot.omega_max,
        "experts": ["explore", "reacquire", "track"],
        "plans": [plan.name],
        "counterfactual_every": 0,
        "counterfactual_horizon": DATA.counterfactual_horizon,
    }
    n = 6 * 40
    assert {name: demos.arrays[name].shape[0] for name in ARRAYS} == dict.fromkeys(ARRAYS, n)
    assert demos.arrays["frames"].dtype == np.uint8 and demos.arrays["frames"].shape[1:] == (4, 32, 32)
    for name in ("x_true", "mu", "Sigma"):
        assert demos.arrays[name].dtype == np.float32, name


def test_each_row_records_the_expert_world_and_action(plan, demos):
    steps = demos.steps
    assert steps["t"].tolist() == list(range(40)) * 6
    assert steps.index.equals(pd.RangeIndex(6 * 40))  # one row number per step of the dataset
    assert steps["plan"].eq(plan.name).all()
    assert steps["world"].tolist() == ([0] * 40 + [1] * 40) * 3
    assert steps["expert"].tolist() == [0] * 80 + [1] * 80 + [2] * 80
    # n_targets counts the targets in the world, the same for the three experts of a world.
    per_world = steps.groupby(["world", "expert"])["n_targets"].first().unstack()
    assert (per_world.nunique(axis=1) == 1).all()
    assert steps["n_targets"].between(WORLD.targets.n_min, WORLD.targets.n_max).all()
    assert set(steps.loc[steps["expert"] == 0, "mode"]) == {"explore"}


def test_summary_statistics_by_hand(demos):
    summary = summarize(demos)
    s = demos.steps.iloc[demos.sample_rows()]
    for k, row in summary.iterrows():
        r = s.loc[s["expert"] == k, "reward"]
        assert row["samples"] == len(r) and row["episodes"] == 2
        assert row["reward_mean"] == pytest.approx(r.mean(), rel=1e-12)
        assert row["reward_std"] == pytest.approx(r.std(), rel=1e-12)
        assert row["reward_p10"] == pytest.approx(r.quantile(0.1), rel=1e-12)
        assert row["reward_p90"] == pytest.approx(r.quantile(0.9), rel=1e-12)
    assert list(summary.columns) == [
        "expert",
        "samples",
        "episodes",
        "reward_mean",
        "reward_std",
        "reward_p10",
        "reward_p90",
    ]


def test_one_log_line_per_episode_and_a_progress_bar(plan, capsys):
    """30 steps on the detecting world: the track expert switches modes, so its mode shares have more
    than two decimals and the line shows them rounded to two."""
    lines: list[str] = []
    data = DETECTING.model_copy(update={"episodes_per_expert": 1, "steps_per_episode": 30})
    demos = collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), data, log=lines.append)
    assert len(lines) == 3
    unrounded = False
    for episode, name in enumerate(("explore", "reacquire", "track")):
        steps = demos.steps[demos.steps["episode"] == episode]
        shares = steps["mode"].value_counts(normalize=True)
        unrounded |= bool((shares.round(2) != shares.round(3)).any())
        assert lines[episode] == (
            f"episode {episode}: plan {plan.name}, expert {name}, 30 steps, "
            f"mean NLL {steps['nll'].mean():.2f}, modes {shares.round(2).to_dict()}"
        )
    assert unrounded, "some mode share must need rounding"
    # tqdm's bar on stderr: named, counting episodes to the total.
    bar = capsys.readouterr().err
    assert "demonstrations: 100%" in bar and " 3/3 " in bar and "episode/s" in bar


def test_one_episode_stores_the_current_slots_and_frame_and_uses_the_worlds_metric_params(plan):
    """`record_episode` on its own: the stored target slots and map frame are the observation's current
    ones (not an older history entry); no counterfactual columns by default; the metrics use the world's
    own metric params (a covariance cap below the default changes the NLL)."""
    from params.world import MetricParams

    world = WORLD.model_copy(update={"metrics": MetricParams(eig_max=20.0**2)})
    spec = episode_specs((plan,), DETECTING)[0]
    table, arrays = record_episode(spec, world, HORIZONS, ExpertParams(), 12)
    assert "cf" not in table.columns and not any(c.startswith("cf_") for c in table.columns)
    env = TrackingEnv(plan, world, HORIZONS, spec.env_seed)
    differs = history_differs = False
    for t in range(12):
        obs = env.observation()
        np.testing.assert_array_equal(arrays["targets"][t], obs.targets[-1])
        np.testing.assert_array_equal(arrays["target_mask"][t], obs.target_mask[-1])
        np.testing.assert_array_equal(arrays["frames"][t], frame_to_uint8(obs.map[-1]))
        history_differs |= not np.array_equal(obs.target_mask[-1], obs.target_mask[-2])
        history_differs |= not np.array_equal(obs.target_mask[-1], obs.target_mask[0])
        mine = step_metrics(env.mu, env.Sigma, env.x_true, env.exist, p=world.metrics)
        default = step_metrics(env.mu, env.Sigma, env.x_true, env.exist)
        assert table["nll"].iloc[t] == mine["nll"]
        differs |= mine["nll"] != default["nll"]
        env.step(table[["v", "omega"]].iloc[t].to_numpy(float))
    assert differs
    assert history_differs and arrays["target_mask"].any(), "the episode must put a target in a slot"
    assert arrays["target_mask"].dtype == bool


def test_an_episode_too_short_for_a_label_still_has_float_counterfactual_columns(plan):
    """12 steps < T_pred: no step starts a training sample, so none is labelled, yet the columns exist as
    float64 NaN (the dataset's schema; an object column of None would not concatenate with other episodes
    as floats), and every other column is the same as without labels."""
    spec = episode_specs((plan,), DATA)[0]
    plain, _ = record_episode(spec, WORLD, HORIZONS, ExpertParams(), 12)
    table, _ = record_episode(spec, WORLD, HORIZONS, ExpertParams(), 12, cf_every=8, cf_horizon=10)
    labels = [c for c in table.columns if c.startswith("cf_")]
    assert len(labels) == 6
    assert table["cf"].dtype == bool and not table["cf"].any()
    for c in labels:
        assert table[c].dtype == np.float64 and table[c].isna().all(), c
    pd.testing.assert_frame_equal(table[list(plain.columns)], plain)


def test_labels_without_a_long_window_are_refused(plan):
    spec = episode_specs((plan,), DATA)[0]
    message = r"^record_episode: cf_every = 8 needs cf_horizon \(the long window H, steps\)$"
    with pytest.raises(ValueError, match=message):
        record_episode(spec, WORLD, HORIZONS, ExpertParams(), 12, cf_every=8)


def test_counterfactual_actions_are_each_experts_branch_and_the_demonstrators_own_actions(cf_demos, tmp_path):
    rows = cf_demos.counterfactual_rows()
    cf = cf_demos.counterfactual_actions(rows)
    assert cf.shape == (len(rows), 3, HORIZONS.T_pred, 2) and cf.dtype == np.float32
    assert np.isfinite(cf).all()
    steps = cf_demos.steps
    own = steps["expert"].to_numpy()[rows]
    recorded = steps[["v", "omega"]].to_numpy(np.float32)
    for n, r in enumerate(rows):
        # the demonstrator's branch continues the demonstration: its T_pred actions are the recorded ones
        np.testing.assert_array_equal(cf[n, own[n]], recorded[r : r + HORIZONS.T_pred])
    others = cf[np.arange(3)[None, :] != own[:, None]].reshape(len(rows), 2, -1)
    mine = cf[np.arange(len(rows)), own].reshape(len(rows), 1, -1)
    assert (np.abs(others - mine).max(axis=2) > 0).mean() > 0.5  # taking over changes what the robot does
    cf_demos.save(tmp_path)
    np.testing.assert_array_equal(np.asarray(Demonstrations.load(tmp_path).counterfactual_actions(rows)), cf)


def test_demonstrations_without_counterfactual_labels_hold_no_counterfactual_actions(demos):
    assert "cf_actions" not in demos.arrays
    with pytest.raises(ValueError, match="no counterfactual actions"):
        demos.counterfactual_actions(np.zeros(0, dtype=np.int64))


def test_long_labels_over_imagined_futures_change_nothing_else_and_are_the_selectors_score(plan):
    """counterfactual_futures = 2: every column and array but the long labels is the one-future dataset's;
    the first labelled state's long labels are `belief_future_rewards` at the episode's start with the first
    two seeds of its label stream (recomputed here from fresh seed sequences: spawning advances them)."""
    spec_of = lambda: episode_specs((plan,), DATA)[0]  # noqa: E731
    args = (WORLD, HORIZONS, ExpertParams(), 24)
    own, own_arrays = record_episode(spec_of(), *args, cf_every=8, cf_horizon=10)
    table, arrays = record_episode(spec_of(), *args, cf_every=8, cf_horizon=10, cf_futures=2)
    long = cf_columns(EXPERT_NAMES, True)
    assert len(long) == 3
    rest = [c for c in table.columns if c not in long]
    pd.testing.assert_frame_equal(table[rest], own[rest])
    for name, a in own_arrays.items():
        np.testing.assert_array_equal(arrays[name], a)
    labelled = table["cf"].to_numpy()
    assert labelled.sum() == 2 and not np.array_equal(table[long][labelled], own[long][labelled])
    spec = spec_of()
    env = TrackingEnv(spec.plan, WORLD, HORIZONS, spec.env_seed)
    driver = make_expert(spec.expert, ExpertParams(), WORLD, np.random.default_rng(spec.expert_seed))
    driver.reset(env)
    seeds = label_futures_stream(spec).integers(0, 2**63 - 1, size=2)
    expected = belief_future_rewards(
        env, takeover_experts(env, driver, ExpertParams(), WORLD), 10, [int(s) for s in seeds]
    )
    np.testing.assert_array_equal(table.loc[0, long].to_numpy(np.float64), expected)


def test_the_label_stream_is_the_episodes_own_and_spawns_nothing(plan):
    a, b = episode_specs((plan,), DATA)[:2]
    before = a.expert_seed.n_children_spawned
    first = label_futures_stream(a).integers(0, 2**63 - 1, size=4)
    assert a.expert_seed.n_children_spawned == before
    np.testing.assert_array_equal(label_futures_stream(a).integers(0, 2**63 - 1, size=4), first)
    assert not np.array_equal(label_futures_stream(b).integers(0, 2**63 - 1, size=4), first)
    # not the expert's own planner stream
    assert not np.array_equal(np.random.default_rng(a.expert_seed).integers(0, 2**63 - 1, size=4), first)


def test_the_dataset_records_how_many_futures_its_long_labels_average(plan):
    data = CF_DATA.model_copy(
        update={"episodes_per_expert": 1, "steps_per_episode": 24, "counterfactual_futures": 1}
    )
    d = collect_demonstrations((plan,), WORLD, HORIZONS, ExpertParams(), data)
    assert d.meta["counterfactual_futures"] == 1
