"""Selector training sets (components/selectors/training.py): the held-out split and counterfactual sets.

Cases: the mask drops exactly the held-out episodes; a counterfactual set has every expert at every labelled
training state, state-major, with the labels of the chosen window; VBLL heads fitted on such a set, where one
expert is better by a constant at every state, choose that expert everywhere.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from components.data.dataset import Demonstrations
from components.models.checkpoint import FrozenFeatures
from components.selectors.registry import choose_expert
from components.selectors.training import (
    counterfactual_standardization,
    counterfactual_training_set,
    training_mask,
)
from components.selectors.vbll import fit_vbll_heads
from params.selectors import SelectorParams, StandardizationParams, VBLLParams

NAMES = ("explore", "reacquire", "track")


def _demos(episodes: int = 4, T: int = 30, every: int = 5, gap: float = 0.0, seed: int = 0):
    """Two experts' episodes on one plan, labelled every `every` steps; expert 1 better by `gap`."""
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(episodes):
        for t in range(T):
            cf = t % every == 0
            base = rng.normal(-10.0, 1.0)
            row = {
                "episode": e,
                "plan": "p",
                "world": e // 2,
                "expert": e % 2,
                "t": t,
                "reward": base,
                "cf": cf,
            }
            for k, n in enumerate(NAMES):
                row[f"cf_reward_{n}"] = base + gap * (k == 1) if cf else np.nan
                row[f"cf_reward_h_{n}"] = 2 * base + gap * (k == 1) if cf else np.nan
            rows.append(row)
    steps = pd.DataFrame(rows)
    for c in ("x", "y", "theta", "v", "omega", "nll", "rmse", "entropy"):
        steps[c] = 0.0
    steps["mode"], steps["n_targets"] = "explore", 1
    N = len(steps)
    arrays = {n: np.zeros((N, 1)) for n in ("frames", "targets", "target_mask", "x_true", "mu", "Sigma")}
    arrays |= {"exist": np.zeros((N, 1), bool), "detected": np.zeros((N, 1), bool)}
    demos = Demonstrations(steps, arrays, {"experts": list(NAMES), "T_act": 4, "counterfactual_horizon": 20})
    phi = rng.normal(size=(N, 4)).astype(np.float32)
    feats = FrozenFeatures(
        phi, steps["reward"].to_numpy(), steps["expert"].to_numpy(), steps["episode"].to_numpy(), np.arange(N)
    )
    return demos, feats


def test_training_mask_drops_the_heldout_episodes():
    demos, feats = _demos()
    mask = training_mask(feats, demos, 1)  # episodes 0, 2 (expert 0) and 1, 3 (expert 1): 2 and 3 held out
    assert set(feats.episode[mask]) == {0, 1} and set(feats.episode[~mask]) == {2, 3}
    assert training_mask(feats, demos, 0).all()


@pytest.mark.parametrize("long", [False, True])
def test_counterfactual_set_has_every_expert_at_every_training_state(long):
    demos, feats = _demos()
    phi, r, k = counterfactual_training_set(feats, demos, 1, long)
    rows = np.flatnonzero(demos.steps["cf"] & demos.steps["episode"].isin([0, 1]))
    assert len(rows) == 2 * 6 and phi.shape == (3 * len(rows), 4)
    np.testing.assert_array_equal(k, np.tile([0, 1, 2], len(rows)))
    np.testing.assert_array_equal(phi[3:6], np.repeat(feats.phi[rows[1:2]], 3, axis=0))
    col = "cf_reward_h_track" if long else "cf_reward_track"
    np.testing.assert_array_equal(r[2::3], demos.steps[col].to_numpy()[rows])


def test_vbll_on_counterfactual_labels_finds_the_better_expert_everywhere():
    demos, feats = _demos(gap=1.0)
    phi, r, k = counterfactual_training_set(feats, demos, 1, False)
    std = StandardizationParams(rewards="per_head")
    heads = fit_vbll_heads(phi, r, k, VBLLParams(epochs=60), seed=0, standardization=std)
    held = feats.phi[~training_mask(feats, demos, 1)]
    assert (choose_expert(heads, "lcb", 1.0, held) == 1).all()


def test_counterfactual_standardization_replaces_only_the_reward_standardization():
    p = SelectorParams(vbll=VBLLParams(epochs=7), standardization=StandardizationParams(features=False))
    cf = counterfactual_standardization(p.model_copy(update={"counterfactual_standardization": "none"}))
    assert cf.rewards == "none" and not cf.features and p.standardization.rewards == "shared"
    assert counterfactual_standardization(p).rewards == "per_head"


def test_a_counterfactual_set_without_training_labels_is_refused():
    demos, feats = _demos()
    demos.steps.loc[demos.steps["episode"].isin([0, 1]), "cf"] = False  # labels only in held-out episodes
    message = r"^no counterfactual labels in the training episodes \(data.counterfactual_every\)$"
    with pytest.raises(ValueError, match=message):
        counterfactual_training_set(feats, demos, 1, False)
    phi, r, k = counterfactual_training_set(feats, demos, 0, False)
    assert len(r) == 3 * 2 * 6 and r.dtype == np.float64 and k.dtype == np.int64  # episodes 2 and 3


def test_counterfactual_rows_are_found_among_a_subset_of_feature_rows():
    """Features are extracted for the training samples only; a labelled row is looked up by its row index,
    not by its position in the feature table."""
    demos, feats = _demos()
    keep = np.flatnonzero(demos.steps["cf"].to_numpy() | (np.arange(len(feats.phi)) % 3 == 0))
    sub = FrozenFeatures(feats.phi[keep], feats.reward[keep], feats.expert[keep], feats.episode[keep], keep)
    phi, r, k = counterfactual_training_set(sub, demos, 1, False)
    rows = np.flatnonzero(demos.steps["cf"] & demos.steps["episode"].isin([0, 1]))
    np.testing.assert_array_equal(phi[::3], feats.phi[rows])
