"""The dataset format: history windows stay inside episodes, samples are complete, save/load round-trips."""

import numpy as np
import pandas as pd
import pytest
import torch

from components.data.dataset import ARRAYS, Demonstrations, PolicySamples, training_samples


def _demos(lengths=(10, 7), T_obs=3, T_pred=4, T_act=2, S=8, J=2, F=7) -> Demonstrations:
    rows = []
    for e, n in enumerate(lengths):
        for t in range(n):
            rows.append(
                {
                    "episode": e,
                    "plan": "p",
                    "expert": e % 3,
                    "world": e // 3,
                    "t": t,
                    "x": 1.0 * t,
                    "y": 0.0,
                    "theta": 0.0,
                    "v": float(100 * e + t),
                    "omega": 0.0,
                    "mode": "explore",
                    "n_targets": 2,
                    "nll": 10.0 + t,
                    "rmse": 1.0,
                    "entropy": 1.0,
                    "reward": -(10.0 + t) if t + T_act < n else np.nan,
                }
            )
    steps = pd.DataFrame(rows)
    N = len(steps)
    rng = np.random.default_rng(0)
    arrays = {
        "frames": rng.integers(0, 256, (N, 4, S, S), dtype=np.uint8),
        "targets": rng.normal(size=(N, J, F)).astype(np.float32),
        "target_mask": rng.random((N, J)) > 0.5,
        "x_true": np.zeros((N, J, 2), np.float32),
        "mu": np.zeros((N, J, 2), np.float32),
        "Sigma": np.zeros((N, J, 2, 2), np.float32),
        "exist": np.ones((N, J), bool),
        "detected": np.zeros((N, J), bool),
    }
    meta = {"T_obs": T_obs, "T_pred": T_pred, "T_act": T_act, "S": S, "J": J, "F": F}
    return Demonstrations(steps, arrays, meta)


def test_history_repeats_first_frame_and_never_crosses_episodes():
    d = _demos()
    hist = d.history_rows(np.array([0, 1, 5, 10, 11]))
    assert hist.tolist() == [[0, 0, 0], [0, 0, 1], [3, 4, 5], [10, 10, 10], [10, 10, 11]]


def test_sample_rows_have_full_action_window_and_reward():
    d = _demos()
    rows = d.sample_rows()
    t = d.steps["t"].to_numpy()[rows]
    ep = d.steps["episode"].to_numpy()[rows]
    lengths = np.array([10, 7])[ep]
    assert (t + 4 <= lengths).all() and np.isfinite(d.steps["reward"].to_numpy()[rows]).all()
    assert len(rows) == (10 - 4 + 1) + (7 - 4 + 1)


def test_items_match_arrays():
    d = _demos()
    ds = PolicySamples(d)
    item = ds[len(ds) - 1]
    row = ds.rows[-1]
    np.testing.assert_allclose(item["map"][-1].numpy(), d.arrays["frames"][row] / 255.0, rtol=1e-6)
    assert item["actions"][:, 0].tolist() == [float(100 + t) for t in range(3, 7)]
    assert item["map"].shape == (3, 4, 8, 8) and item["targets"].shape == (3, 2, 7)
    assert int(item["expert"]) == 1


def test_round_trip(tmp_path):
    d = _demos()
    d.save(tmp_path)
    back = Demonstrations.load(tmp_path)
    pd.testing.assert_frame_equal(back.steps, d.steps)
    for name in ARRAYS:
        np.testing.assert_array_equal(np.asarray(back.arrays[name]), d.arrays[name])


def test_mismatched_arrays_are_refused():
    d = _demos()
    bad = dict(d.arrays, frames=d.arrays["frames"][:-1])
    with pytest.raises(ValueError, match="frames"):
        Demonstrations(d.steps, bad, d.meta)


def test_heldout_episodes_are_the_last_of_each_plan_and_expert():
    demos = _demos(lengths=(5,) * 6)
    steps = demos.steps.assign(expert=demos.steps["episode"] // 3 % 2, plan="p")
    steps.loc[steps["episode"] >= 3, "plan"] = "q"
    d = Demonstrations(steps, demos.arrays, demos.meta)
    # plan p: expert 0 episodes 0, 1, 2; plan q: expert 1 episodes 3, 4, 5.
    assert d.heldout_episodes(0).tolist() == []
    assert d.heldout_episodes(1).tolist() == [2, 5]
    assert d.heldout_episodes(2).tolist() == [1, 2, 4, 5]
    with pytest.raises(ValueError, match="leaves none to train on"):
        d.heldout_episodes(3)


def test_counterfactual_accessors_refuse_a_dataset_without_labels():
    with pytest.raises(ValueError, match="no counterfactual labels"):
        _demos().counterfactual_rows()


def _cf_demos(lengths=(10, 7, 9, 8, 10, 6), every=3) -> Demonstrations:
    """_demos with every `every`-th step branched: expert k's counterfactual actions there are
    v = 1000 k + 10 row + s (s = 0..T_pred-1), omega = k, and its short reward -(k + 1)."""
    d = _demos(lengths=lengths)
    steps = d.steps.copy()
    steps["cf"] = steps["t"].to_numpy() % every == 0
    rows = np.flatnonzero(steps["cf"].to_numpy())
    for k, name in enumerate(("explore", "reacquire", "track")):
        for col, value in ((f"cf_reward_{name}", -(k + 1.0)), (f"cf_reward_h_{name}", -(k + 2.0))):
            steps[col] = np.where(steps["cf"], value, np.nan)
    T_pred = d.meta["T_pred"]
    cf = np.zeros((len(rows), 3, T_pred, 2), np.float32)
    for k in range(3):
        cf[:, k, :, 0] = 1000 * k + 10 * rows[:, None] + np.arange(T_pred)[None, :]
        cf[:, k, :, 1] = k
    return Demonstrations(
        steps, dict(d.arrays, cf_actions=cf), d.meta | {"experts": ["explore", "reacquire", "track"]}
    )


def test_counterfactual_samples_are_the_other_experts_actions_at_the_same_state():
    d = _cf_demos()
    base = PolicySamples(d)
    cf_rows = np.intersect1d(d.counterfactual_rows(), d.sample_rows())
    ds = PolicySamples(d, counterfactual=cf_rows, repeats=2)
    assert ds.n_demonstration == len(base) and len(ds) == len(base) + 2 * 2 * len(cf_rows)
    assert ds.rows.tolist() == base.rows.tolist()  # the demonstration rows, as before
    own = d.steps["expert"].to_numpy()
    seen = []
    for i in range(ds.n_demonstration, len(ds)):
        item, row = ds[i], ds.item_rows[i]
        k = int(item["expert"])
        assert k != own[row]  # never the demonstrator (its branch is its recorded sample)
        assert item["actions"][:, 0].tolist() == [1000 * k + 10 * row + s for s in range(4)]
        assert item["actions"][:, 1].tolist() == [float(k)] * 4
        assert float(item["reward"]) == -(k + 1.0)
        # the same observation history as the demonstration sample of that row
        same = base[int(np.flatnonzero(base.rows == row)[0])]
        assert torch.equal(item["map"], same["map"]) and torch.equal(item["targets"], same["targets"])
        seen.append((int(row), k))
    assert len(set(seen)) == 2 * len(cf_rows) and len(seen) == 2 * len(set(seen))  # each twice
    for i in range(ds.n_demonstration):  # the demonstration items are unchanged
        if i % 7 == 0:
            assert torch.equal(ds[i]["actions"], base[i]["actions"])


def test_counterfactual_samples_refuse_bad_rows_and_repeats():
    d = _cf_demos()
    cf_rows = d.counterfactual_rows()
    not_full = cf_rows[~np.isin(cf_rows, d.sample_rows())]
    assert len(not_full)
    with pytest.raises(ValueError, match="start no full sample"):
        PolicySamples(d, counterfactual=not_full)
    with pytest.raises(ValueError, match="repeats must be an int >= 1"):
        PolicySamples(d, counterfactual=cf_rows[:1], repeats=0)
    with pytest.raises(ValueError, match="not branched"):
        d.counterfactual_actions(np.array([1]))
    with pytest.raises(ValueError, match="no counterfactual actions"):
        PolicySamples(_demos(), counterfactual=np.array([0]))


def test_training_samples_leave_the_heldout_episodes_and_the_unconditioned_policy_without_counterfactuals():
    d = _cf_demos()
    assert len(training_samples(d, True, 0, 1)) == len(PolicySamples(d))
    assert len(training_samples(d, False, 3, 1)) == len(PolicySamples(d))
    ds = training_samples(d, True, 1, 1)
    held = d.heldout_episodes(1)
    assert len(held) and len(ds) > ds.n_demonstration
    episodes = d.steps["episode"].to_numpy()[ds.item_rows[ds.n_demonstration :]]
    assert not np.isin(episodes, held).any()
    expected = [
        r for r in d.counterfactual_rows() if r in set(d.sample_rows()) and d.steps["episode"][r] not in held
    ]
    assert sorted(set(ds.item_rows[ds.n_demonstration :].tolist())) == expected


def test_counterfactual_actions_must_match_the_branched_rows():
    d = _cf_demos()
    with pytest.raises(ValueError, match="cf_actions"):
        Demonstrations(d.steps, dict(d.arrays, cf_actions=d.arrays["cf_actions"][:-1]), d.meta)


def test_round_trip_keeps_the_counterfactual_actions(tmp_path):
    d = _cf_demos()
    d.save(tmp_path)
    back = Demonstrations.load(tmp_path)
    np.testing.assert_array_equal(np.asarray(back.arrays["cf_actions"]), d.arrays["cf_actions"])


def test_branched_sample_rows_split_the_full_branched_rows_by_heldout_episode():
    d = _cf_demos()
    full = np.intersect1d(d.counterfactual_rows(), d.sample_rows())
    held, rest = d.branched_sample_rows(1, held_out=True), d.branched_sample_rows(1, held_out=False)
    assert sorted([*held, *rest]) == full.tolist() and not set(held) & set(rest)
    episodes = d.steps["episode"].to_numpy()
    assert np.isin(episodes[held], d.heldout_episodes(1)).all() and len(held) and len(rest)
