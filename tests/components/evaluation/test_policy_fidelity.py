"""Conditioning fidelity of the diffusion policy (components/evaluation/policy_fidelity.py).

Cases: the probed rows are every n-th sample row of the held-out episodes only; err(s, j) against hand
computation with a policy whose actions per condition are known (the first T_act actions, the [-1, 1]
scaling, one column per condition, one for the unconditioned policy); the separation of a policy that
follows its condition is positive with an interval above 0 and a hit share of 1; one that ignores it scores
exactly 0; the row scores by hand; the bootstrap is reproducible; bad inputs are refused.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from components.data.dataset import Demonstrations
from components.evaluation.policy_fidelity import (
    ActionErrors,
    action_errors,
    counterfactual_errors,
    counterfactual_matrix,
    counterfactual_probe_rows,
    counterfactual_separation,
    diagonal_rows,
    exact_imitator_errors,
    probe_rows,
    separation,
)
from components.models.policy import normalize_actions
from params.world import RobotParams

ROBOT = RobotParams()
T_ACT, T_PRED = 2, 4


def _demos(episodes_per_expert: int = 3, T: int = 10) -> Demonstrations:
    """Expert i's episodes record v = 10 (i + 1) px/s, omega = 0.1 i, on one plan; episode e of every
    expert is world e."""
    rows = []
    e = 0
    for i in range(3):
        for w in range(episodes_per_expert):
            for t in range(T):
                rows.append(
                    {"episode": e, "plan": "p", "expert": i, "world": w, "t": t, "x": 0.0, "y": 0.0}
                    | {"theta": 0.0, "v": 10.0 * (i + 1) + t, "omega": 0.1 * i, "mode": "explore"}
                    | {"n_targets": 1, "nll": 1.0, "rmse": 1.0, "entropy": 1.0, "reward": -1.0}
                )
            e += 1
    steps = pd.DataFrame(rows)
    N = len(steps)
    arrays = {
        "frames": np.zeros((N, 4, 2, 2), np.uint8),
        "targets": np.zeros((N, 1, 1), np.float32),
        "target_mask": np.zeros((N, 1), bool),
        "x_true": np.zeros((N, 1, 2)),
        "mu": np.zeros((N, 1, 2)),
        "Sigma": np.zeros((N, 1, 2, 2)),
        "exist": np.zeros((N, 1), bool),
        "detected": np.zeros((N, 1), bool),
    }
    meta = {"experts": ["explore", "reacquire", "track"], "T_act": T_ACT, "T_pred": T_PRED, "T_obs": 1}
    return Demonstrations(steps, arrays, meta)


class ConstantPolicy:
    """Acts v = speeds[k], omega = 0 at every step, whatever it observes (noise ignored)."""

    robot = ROBOT
    device = torch.device("cpu")

    def __init__(self, speeds: list[float], conditioned: bool = True) -> None:
        self.speeds, self.conditioned = speeds, conditioned
        self.calls: list[object] = []

    def features(self, obs):
        return torch.zeros(obs["map"].shape[0], 3)

    def sample_from_features(self, phi, k, generator, sampler, ddim_steps):
        self.calls.append(None if k is None else int(k[0]))
        v = self.speeds[0 if k is None else int(k[0])]
        a = torch.zeros(phi.shape[0], T_PRED, 2)
        a[:, :, 0] = v
        return a


def test_probe_rows_are_every_nth_sample_row_of_the_heldout_episodes():
    demos = _demos()  # 3 episodes per expert, 10 steps; sample rows t <= 10 - max(T_pred, T_act + 1) = 6
    rows = probe_rows(demos, heldout=1, every=3)
    s = demos.steps.iloc[rows]
    assert sorted(set(s["episode"])) == [2, 5, 8]  # the last episode of each expert
    assert s.groupby("episode")["t"].apply(list).tolist() == [[0, 3, 6]] * 3
    assert len(probe_rows(demos, heldout=2, every=1)) == 2 * 3 * 7
    with pytest.raises(ValueError, match="every >= 1"):
        probe_rows(demos, heldout=1, every=0)
    with pytest.raises(ValueError, match="heldout >= 1"):
        probe_rows(demos, heldout=0, every=1)
    # episodes shorter than T_pred steps hold no complete sample; of T_pred steps, one each
    with pytest.raises(ValueError, match="the held-out demonstration episodes have no complete sample row"):
        probe_rows(_demos(T=T_PRED - 1), heldout=1, every=1)
    assert len(probe_rows(_demos(T=T_PRED), heldout=1, every=1)) == 3


def test_errors_match_a_hand_computation():
    demos = _demos()
    rows = probe_rows(demos, heldout=1, every=3)
    policy = ConstantPolicy([10.0, 20.0, 30.0])
    got = action_errors(policy, demos, rows, samples=2, seed=0, sampler="ddim", ddim_steps=3, batch_size=4)
    assert got.conditioned and got.errors.shape == (len(rows), 3)
    s = demos.steps
    for n, r in enumerate(rows):
        recorded = torch.tensor(s[["v", "omega"]].to_numpy(np.float32)[r : r + T_ACT])
        for j, v in enumerate(policy.speeds):
            acted = torch.tensor([[v, 0.0]] * T_ACT)
            want = ((normalize_actions(acted, ROBOT) - normalize_actions(recorded, ROBOT)) ** 2).mean()
            assert got.errors[n, j] == pytest.approx(float(want), rel=1e-6)
    assert got.expert.tolist() == s["expert"].to_numpy()[rows].tolist()
    assert got.episode.tolist() == s["episode"].to_numpy()[rows].tolist()
    M = got.matrix(3)
    assert np.argmin(M, axis=1).tolist() == [0, 1, 2]  # each expert's own speed is the nearest
    plain = action_errors(ConstantPolicy([20.0], conditioned=False), demos, rows, 1, 0, "ddim", 3)
    assert plain.errors.shape == (len(rows), 1) and not plain.conditioned
    np.testing.assert_allclose(plain.errors[:, 0], got.errors[:, 1], rtol=1e-6)


class NoisyPolicy(ConstantPolicy):
    """ConstantPolicy plus noise drawn from the generator it is handed, recording what each call was given."""

    def sample_from_features(self, phi, k, generator, sampler, ddim_steps, **extra):
        self.calls.append((None if k is None else int(k[0]), sampler, ddim_steps, extra.get("guidance")))
        a = torch.zeros(phi.shape[0], T_PRED, 2)
        a[:, :, 0] = self.speeds[0 if k is None else int(k[0])]
        return a + torch.randn(a.shape, generator=generator)


def test_the_seeded_noise_sampler_steps_and_guidance_reach_the_policy():
    """The sampler, its steps and the guidance weight are passed as given (guidance only to the conditioned
    policy, and only when it guides), and the noise comes from the seeded generator: the same seed gives the
    same errors, another seed others."""
    demos = _demos()
    rows = probe_rows(demos, heldout=1, every=3)

    def errors(seed: int, guidance: float, conditioned: bool = True) -> tuple[np.ndarray, list]:
        policy = NoisyPolicy([10.0, 20.0, 30.0], conditioned)
        got = action_errors(policy, demos, rows, 2, seed, "ddim", 3, batch_size=4, guidance=guidance)
        return got.errors, policy.calls

    first, calls = errors(0, 2.0)
    assert {c[1:] for c in calls} == {("ddim", 3, 2.0)} and {c[0] for c in calls} == {0, 1, 2}
    np.testing.assert_array_equal(errors(0, 2.0)[0], first)
    assert not np.array_equal(errors(1, 2.0)[0], first)
    assert {c[1:] for c in errors(0, 1.0)[1]} == {("ddim", 3, None)}  # w = 1: the plain conditioned policy
    assert {c for c in errors(0, 2.0, conditioned=False)[1]} == {(None, "ddim", 3, None)}


def _errors(diag: float, off: float, per_episode: int = 5, episodes: int = 4, seed: int = 0) -> ActionErrors:
    rng = np.random.default_rng(seed)
    K = 3
    expert = np.repeat(np.arange(K), episodes * per_episode)
    episode = np.repeat(np.arange(K * episodes), per_episode)
    e = rng.uniform(0.0, 0.1, size=(len(expert), K)) + off
    e[np.arange(len(expert)), expert] = rng.uniform(0.0, 0.1, size=len(expert)) + diag
    return ActionErrors(e, expert, episode, True)


def test_a_policy_that_follows_its_condition_separates():
    out = separation(_errors(diag=0.1, off=0.6), 3, 300, 0)
    assert out["separation"] > 0.4 and out["separation_lo"] > 0.3
    assert out["hit_share"] == 1.0 and out["chance"] == pytest.approx(1 / 3)
    assert out["states"] == 60 and out["episodes"] == 12
    assert separation(_errors(diag=0.1, off=0.6), 3, 300, 0) == out  # reproducible


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), level=st.floats(0.0, 3.0))
def test_a_policy_that_ignores_its_condition_scores_zero(seed, level):
    base = _errors(diag=level, off=level, seed=seed)
    same = np.repeat(base.errors[:, :1], 3, axis=1)
    out = separation(ActionErrors(same, base.expert, base.episode, True), 3, 50, seed)
    assert out["separation"] == pytest.approx(0.0, abs=1e-12)
    assert out["separation_lo"] == pytest.approx(0.0, abs=1e-12)
    assert out["separation_hi"] == pytest.approx(0.0, abs=1e-12)


def test_row_scores_by_hand():
    M = np.array([[1.0, 3.0, 5.0], [2.0, 2.0, 2.0], [0.0, 1.0, 4.0]])
    np.testing.assert_allclose(diagonal_rows(M), [3.0, 0.0, -3.5])
    with pytest.raises(ValueError, match="square"):
        diagonal_rows(np.ones((3, 2)))


def test_bad_inputs_are_refused():
    e = _errors(0.1, 0.5)
    with pytest.raises(ValueError, match="expert-conditioned"):
        separation(ActionErrors(e.errors[:, :1], e.expert, e.episode, False), 3, 10, 0)
    with pytest.raises(ValueError, match="every expert"):
        keep = e.expert < 2
        separation(ActionErrors(e.errors[keep], e.expert[keep], e.episode[keep], True), 3, 10, 0)
    with pytest.raises(ValueError, match="finite"):
        ActionErrors(np.full((2, 3), np.nan), np.zeros(2, np.int64), np.zeros(2, np.int64), True)
    with pytest.raises(ValueError, match="samples"):
        action_errors(ConstantPolicy([1.0, 2.0, 3.0]), _demos(), np.array([0]), 0, 0, "ddim", 3)


def _plain_bootstrap(e: ActionErrors, K: int, n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A second implementation of the episode bootstrap: redraw each expert's episodes (sorted by index)
    with the same generator calls, pool the drawn episodes' states, take means (no weights)."""
    rng = np.random.default_rng(seed)
    episodes = [np.unique(e.episode[e.expert == i]) for i in range(K)]
    seps, hits = [], []
    for _ in range(n_boot):
        M = np.empty((K, K))
        hit_sum = hit_n = 0.0
        for i, eps in enumerate(episodes):
            drawn = eps[rng.integers(0, len(eps), len(eps))]
            rows = np.concatenate([np.flatnonzero(e.episode == ep) for ep in drawn])
            M[i] = e.errors[rows].mean(axis=0)
            hit_sum += float((e.errors[rows].argmin(axis=1) == i).sum())
            hit_n += len(rows)
        seps.append(float(np.mean([(M[i].sum() - M[i, i]) / (K - 1) - M[i, i] for i in range(K)])))
        hits.append(hit_sum / hit_n)
    return np.percentile(seps, [2.5, 97.5]), np.percentile(hits, [2.5, 97.5])


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_the_bootstrap_matches_a_plain_reimplementation(seed):
    rng = np.random.default_rng(seed)
    K = 3
    # uneven episodes per expert and per episode, rows shuffled: the grouping must not lean on order
    expert = np.concatenate([np.full(n, i) for i, n in enumerate((9, 14, 11))])
    episode = np.concatenate([10 * i + rng.integers(0, 3 + i, n) for i, n in enumerate((9, 14, 11))])
    errors = rng.uniform(0.0, 1.0, size=(len(expert), K))
    errors[np.arange(len(expert)), expert] -= rng.uniform(0.0, 0.4, len(expert))
    order = rng.permutation(len(expert))
    e = ActionErrors(errors[order] + 1.0, expert[order], episode[order], True)
    out = separation(e, K, 200, seed)
    sep_ci, hit_ci = _plain_bootstrap(e, K, 200, seed)
    assert out["separation"] == pytest.approx(float(diagonal_rows(e.matrix(K)).mean()), rel=1e-12)
    assert out["hit_share"] == pytest.approx(float((e.errors.argmin(axis=1) == e.expert).mean()), rel=1e-12)
    assert (out["separation_lo"], out["separation_hi"]) == pytest.approx(tuple(sep_ci), rel=1e-9)
    assert (out["hit_share_lo"], out["hit_share_hi"]) == pytest.approx(tuple(hit_ci), rel=1e-9)
    assert out["episodes"] == len(set(zip(e.expert.tolist(), e.episode.tolist(), strict=True)))


def test_shapes_columns_and_one_resample():
    e = _errors(0.1, 0.5)
    with pytest.raises(ValueError, match="one column per expert"):
        separation(ActionErrors(e.errors[:, :2], e.expert, e.episode, True), 3, 10, 0)
    with pytest.raises(ValueError, match="n_boot"):
        separation(e, 3, 0, 0)
    assert np.isfinite(separation(e, 3, 1, 0)["separation_lo"])  # one resample is allowed
    for expert, episode in ((e.expert[:-1], e.episode), (e.expert, e.episode[:-1])):
        with pytest.raises(ValueError, match="need errors"):
            ActionErrors(e.errors, expert, episode, True)
    with pytest.raises(ValueError, match="need errors"):
        ActionErrors(e.errors[:, 0], e.expert, e.episode, True)
    M = e.matrix(4)  # a fourth expert without states: a NaN row
    assert M.dtype == np.float64 and np.isnan(M[3]).all() and np.isfinite(M[:3]).all()


def _cf_demos(T: int = 10, every: int = 2) -> Demonstrations:
    """_demos with every `every`-th step branched: expert k's counterfactual actions are v = 10 (k + 1)
    px/s, omega = 0, whoever demonstrated (the recorded ones are kept for the demonstrator)."""
    d = _demos(T=T)
    steps = d.steps.copy()
    steps["cf"] = steps["t"].to_numpy() % every == 0
    rows = np.flatnonzero(steps["cf"].to_numpy())
    for name in ("explore", "reacquire", "track"):
        steps[f"cf_reward_{name}"] = np.where(steps["cf"], -1.0, np.nan)
        steps[f"cf_reward_h_{name}"] = np.where(steps["cf"], -1.0, np.nan)
    cf = np.zeros((len(rows), 3, T_PRED, 2), np.float32)
    for k in range(3):
        cf[:, k, :, 0] = 10.0 * (k + 1)
    return Demonstrations(steps, dict(d.arrays, cf_actions=cf), d.meta)


def test_counterfactual_probe_rows_are_the_branched_sample_rows_of_the_heldout_episodes():
    d = _cf_demos()
    rows = counterfactual_probe_rows(d, heldout=1)
    s = d.steps.iloc[rows]
    assert sorted(set(s["episode"])) == [2, 5, 8]
    assert s.groupby("episode")["t"].apply(list).tolist() == [[0, 2, 4, 6]] * 3  # sample rows t <= 6
    with pytest.raises(ValueError, match="no counterfactual actions"):
        counterfactual_probe_rows(_demos(), heldout=1)
    with pytest.raises(ValueError, match="heldout >= 1"):
        counterfactual_probe_rows(d, heldout=0)


def test_counterfactual_errors_match_a_hand_computation_and_a_follower_separates():
    d = _cf_demos()
    rows = counterfactual_probe_rows(d, heldout=1)
    speeds = [10.0, 20.0, 35.0]
    got = counterfactual_errors(ConstantPolicy(speeds), d, rows, 2, 0, "ddim", 3, batch_size=5)
    assert got.shape == (len(rows), 3, 3)
    for j, v in enumerate(speeds):
        for i in range(3):
            acted = normalize_actions(torch.tensor([[v, 0.0]]), ROBOT)
            ref = normalize_actions(torch.tensor([[10.0 * (i + 1), 0.0]]), ROBOT)
            assert got[:, j, i] == pytest.approx(float(((acted - ref) ** 2).mean()), rel=1e-6)
    episode = d.steps["episode"].to_numpy()[rows]
    out = counterfactual_separation(got, episode, 200, 0)
    assert out["hit_share"] == 1.0 and out["separation"] > 0 and out["separation_lo"] > 0
    assert out["states"] == len(rows) and out["episodes"] == 3
    assert counterfactual_separation(got, episode, 200, 0) == out  # reproducible
    with pytest.raises(ValueError, match="expert-conditioned"):
        counterfactual_errors(ConstantPolicy([10.0], conditioned=False), d, rows, 1, 0, "ddim", 3)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 5))
def test_counterfactual_separation_of_a_policy_that_ignores_its_condition_is_zero(seed, K):
    """Errors equal across conditions j (a policy whose actions do not depend on j): separation exactly 0,
    in every bootstrap resample too; adding c to the told-right errors lowers the separation by c."""
    rng = np.random.default_rng(seed)
    N = 12
    per_ref = rng.uniform(0, 1, size=(N, 1, K))
    errors = np.repeat(per_ref, K, axis=1)  # (N, K conditions, K refs), the same for every condition
    episode = rng.integers(0, 4, N)
    out = counterfactual_separation(errors, episode, 50, seed)
    assert out["separation"] == pytest.approx(0.0, abs=1e-12)
    assert out["separation_lo"] == pytest.approx(0.0, abs=1e-12)
    assert out["separation_hi"] == pytest.approx(0.0, abs=1e-12)
    shifted = errors.copy()
    shifted[:, np.arange(K), np.arange(K)] += 0.25
    assert counterfactual_separation(shifted, episode, 5, 0)["separation"] == pytest.approx(-0.25)


def test_counterfactual_separation_refuses_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, K, K\)"):
        counterfactual_separation(np.zeros((4, 3, 2)), np.zeros(4), 10, 0)
    with pytest.raises(ValueError, match="n_boot"):
        counterfactual_separation(np.zeros((4, 3, 3)), np.zeros(4), 0, 0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4), st.integers(2, 6))
def test_counterfactual_separation_matches_a_plain_episode_bootstrap(seed, K, n_episodes):
    """Cross-check: the observed scores by the module docstring's formula state by state, and the interval
    from resampling whole episodes (every state of a drawn episode, as often as it is drawn), written as a
    plain loop over the same draws; episodes of uneven size, shuffled rows."""
    rng = np.random.default_rng(seed)
    N = int(rng.integers(n_episodes, 4 * n_episodes + 1))
    errors = rng.uniform(0, 1, size=(N, K, K))
    episode = rng.permutation(np.r_[np.arange(n_episodes), rng.integers(0, n_episodes, N - n_episodes)])
    out = counterfactual_separation(errors, episode, 40, seed)

    def gap_and_hit(i: int) -> tuple[float, float]:
        gaps, hits = [], []
        for ref in range(K):
            told_right = errors[i, ref, ref]
            told_other = np.mean([errors[i, j, ref] for j in range(K) if j != ref])
            gaps.append(told_other - told_right)
            hits.append(float(np.argmin(errors[i, :, ref]) == ref))
        return float(np.mean(gaps)), float(np.mean(hits))

    per_state = np.array([gap_and_hit(i) for i in range(N)])
    assert out["separation"] == pytest.approx(per_state[:, 0].mean(), abs=1e-12)
    assert out["hit_share"] == pytest.approx(per_state[:, 1].mean(), abs=1e-12)
    labels = np.unique(episode)
    draws = np.random.default_rng(seed)
    boot = []
    for _ in range(40):
        picked = labels[draws.integers(0, len(labels), len(labels))]
        rows = np.concatenate([np.flatnonzero(episode == e) for e in picked])
        boot.append(per_state[rows].mean(axis=0))
    lo, hi = np.percentile(np.array(boot), [2.5, 97.5], axis=0)
    assert (out["separation_lo"], out["separation_hi"]) == pytest.approx((lo[0], hi[0]), abs=1e-12)
    assert (out["hit_share_lo"], out["hit_share_hi"]) == pytest.approx((lo[1], hi[1]), abs=1e-12)
    assert out["episodes"] == len(labels) and out["states"] == N


def test_the_exact_imitator_is_a_constant_policy_that_acts_each_experts_own_actions():
    """With every expert's counterfactual actions constant (v = 10 (k + 1)), the exact imitator's errors are
    those of ConstantPolicy([10, 20, 30]) (told j it acts like j), symmetric with a zero diagonal."""
    d = _cf_demos()
    rows = counterfactual_probe_rows(d, heldout=1)
    exact = exact_imitator_errors(d, rows, ROBOT)
    follower = counterfactual_errors(ConstantPolicy([10.0, 20.0, 30.0]), d, rows, 1, 0, "ddim", 3)
    np.testing.assert_allclose(exact, follower, rtol=1e-6, atol=1e-12)
    assert np.allclose(exact, exact.transpose(0, 2, 1)) and np.allclose(np.einsum("nii->ni", exact), 0)


def test_exact_imitator_errors_compare_the_first_t_act_actions_by_hand():
    """Time-varying counterfactual actions (v = 10 (k + 1) + 7 k s at step s): the errors are over the first
    T_act steps only, in the [-1, 1] scaling, mean over steps and (v, omega)."""
    d = _cf_demos()
    cf = np.array(d.arrays["cf_actions"])
    for k in range(3):
        cf[:, k, :, 0] = 10.0 * (k + 1) + 7.0 * k * np.arange(T_PRED)[None, :]
        cf[:, k, :, 1] = 0.05 * k
    d = Demonstrations(d.steps, dict(d.arrays, cf_actions=cf), d.meta)
    rows = counterfactual_probe_rows(d, heldout=1)
    got = exact_imitator_errors(d, rows, ROBOT)
    a = normalize_actions(torch.from_numpy(cf[0, :, :T_ACT]), ROBOT).double().numpy()  # (K, T_act, 2)
    for j in range(3):
        for i in range(3):
            assert got[0, j, i] == pytest.approx(float(((a[j] - a[i]) ** 2).mean()), rel=1e-9)
    assert got.shape == (len(rows), 3, 3)


def test_counterfactual_matrix_is_the_state_mean_with_references_as_rows():
    errors = np.arange(2 * 3 * 3, dtype=np.float64).reshape(2, 3, 3)  # (state, condition j, reference i)
    M = counterfactual_matrix(errors)
    assert M.shape == (3, 3)
    for i in range(3):
        for j in range(3):
            assert M[i, j] == pytest.approx(errors[:, j, i].mean())
    with pytest.raises(ValueError, match=r"\(N, K, K\)"):
        counterfactual_matrix(np.zeros((2, 3, 2)))


def test_counterfactual_scores_name_chance_and_take_one_resample():
    errors = np.random.default_rng(0).uniform(size=(6, 4, 4))
    out = counterfactual_separation(errors, np.array([0, 0, 1, 1, 2, 2]), 1, 0)
    assert out["chance"] == pytest.approx(0.25)
    assert np.isfinite([out["separation_lo"], out["separation_hi"]]).all()


def test_heldout_episodes_without_a_branched_full_sample_are_refused():
    d = _cf_demos(every=7)  # branched at t = 0 and 7; T = 10 leaves full samples at t <= 6
    steps = d.steps.copy()
    held = d.heldout_episodes(1)
    keep = ~(steps["episode"].isin(held) & (steps["t"] == 0))
    steps.loc[~keep, "cf"] = False  # the held-out episodes keep only t = 7, which starts no full sample
    branched = np.flatnonzero(d.steps["cf"].to_numpy())
    cf = np.asarray(d.arrays["cf_actions"])[np.isin(branched, np.flatnonzero(steps["cf"].to_numpy()))]
    d = Demonstrations(steps, dict(d.arrays, cf_actions=cf), d.meta)
    with pytest.raises(ValueError, match="no branched row that starts a full sample"):
        counterfactual_probe_rows(d, heldout=1)
