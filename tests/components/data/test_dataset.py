"""The dataset format: history windows stay inside episodes, samples are complete, save/load round-trips."""

import numpy as np
import pandas as pd
import pytest

from components.data.dataset import ARRAYS, Demonstrations, PolicySamples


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
