"""Comparable reward heads (issue 9; DESIGN.md section 6 "Reward scale"; components/selectors/base.py).

Cases:

* the 'shared' standardization is one affine map for every head, and the same one in every selector
  fitted on the same data (only 'per_head' gives each head its own);
* with 'shared', a common affine change of all rewards (r -> a r + b, a > 0) changes no choice and maps
  every prediction by the same affine function; 'none' (raw nats) is not invariant, which shows the test
  can tell;
* the null test: every expert's labels come from one distribution, because demonstration episodes are
  dealt to the experts at random (labels shuffled across experts, episode by episode, like unpaired
  demonstration worlds). The expert whose demonstrations happened to score best must not be preferred by
  more than chance; 'per_head' standardization must be (it turns that luck into an intercept).
"""

from __future__ import annotations

import numpy as np
import pytest

from components.selectors import rules
from components.selectors.registry import SELECTORS, fit_selector
from params.selectors import MLPSelectorParams, SelectorParams, StandardizationParams, VBLLParams

K = 3
REWARD_SELECTORS = ("vbll", "mlp", "mc_dropout", "neuralcb")
FAST = SelectorParams(
    vbll=VBLLParams(epochs=40, batch_size=128),
    mlp=MLPSelectorParams(hidden=16, epochs=80, batch_size=64, lr=3e-3, mc_passes=10),
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/components/selectors/conftest.py


def _with(rewards: str) -> SelectorParams:
    return FAST.model_copy(update={"standardization": StandardizationParams(rewards=rewards)})


def _episodes(
    rng: np.random.Generator, episodes: int, steps: int, D: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """``phi (episodes * steps, D)``: feature 0 is the episode's difficulty (visible), the rest noise."""
    u = rng.normal(size=episodes)
    ep = np.repeat(np.arange(episodes), steps)
    phi = rng.normal(size=(len(ep), D))
    phi[:, 0] = u[ep] + 0.3 * rng.normal(size=len(ep))
    return phi.astype(np.float32), ep


def _null_world(seed: int, episodes: int = 18, steps: int = 20):
    """One reward function for every expert, episodes dealt to experts at random, fresh test states.

    Returns ``phi (N, D)``, ``r (N,)`` nats, ``k (N,)``, ``test (M, D)`` and the expert whose training
    labels have the highest mean (the luckiest deal).
    """
    rng = np.random.default_rng(seed)
    phi, ep = _episodes(rng, episodes, steps)
    w = np.array([2.0, 0.5, -0.5, 0.3, 0.0, 0.0, 0.2, -0.2])
    r = -12.0 + phi @ w + 0.5 * rng.normal(size=len(ep))
    k = rng.permutation(np.arange(episodes) % K)[ep]
    lucky = int(np.argmax([r[k == j].mean() for j in range(K)]))
    test, _ = _episodes(rng, 60, 5)
    return phi, r, k, test, lucky


R = 12
"""Independent deals of the null test."""
CHANCE_BOUND = 1 / K + 3.0 * np.sqrt((1 / K) * (1 - 1 / K) / R)
"""Binomial bound on the mean over R deals of the luckiest expert's choice share (z = 3). Each deal's
share lies in [0, 1] with mean 1/K under the null, so its variance is at most (1/K)(1 - 1/K), the
variance of a deal that picks one expert at every state: the bound holds however the choices within a
deal are correlated."""

COMBOS = [
    ("vbll", "greedy"),
    ("vbll", "lcb"),
    ("vbll", "ucb"),
    ("vbll", "ts"),
    ("mlp", "greedy"),
    ("mc_dropout", "lcb"),
    ("neuralcb", "lcb"),
    ("moe", "greedy"),
]


@pytest.fixture(scope="module")
def null_shares() -> dict[tuple[str, str, str], np.ndarray]:
    """(standardization, selector, rule) -> (R,) share of test states choosing the luckiest expert."""
    shares: dict[tuple[str, str, str], list[float]] = {}
    for seed in range(R):
        phi, r, k, test, lucky = _null_world(seed)
        runs = [("shared", name, rule) for name, rule in COMBOS] + [("per_head", "vbll", "greedy")]
        fitted = {}
        for rewards, name, rule in runs:
            if (rewards, name) not in fitted:
                fitted[rewards, name] = fit_selector(name, phi, r, k, _with(rewards))
            mean, std = fitted[rewards, name].scores(test)
            choice = rules.select(rule, mean, std, 1.0, np.random.default_rng(seed))
            shares.setdefault((rewards, name, rule), []).append(float(np.mean(choice == lucky)))
    return {key: np.array(v) for key, v in shares.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name, rule", COMBOS)
def test_no_selector_prefers_the_luckiest_expert_beyond_chance(null_shares, name: str, rule: str) -> None:
    shares = null_shares["shared", name, rule]
    assert shares.mean() < CHANCE_BOUND, (name, rule, shares.round(2))


@pytest.mark.slow
def test_per_head_standardization_turns_the_luckiest_deal_into_a_preference(null_shares) -> None:
    """The DEVIATION option 'per_head' fails the null test: its intercept is each expert's mean label."""
    shares = null_shares["per_head", "vbll", "greedy"]
    assert shares.mean() > CHANCE_BOUND, shares.round(2)


def _data(seed: int, N: int = 300, D: int = 6):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(N, D)).astype(np.float32)
    k = np.arange(N) % K
    W = rng.normal(size=(K, D))
    r = -14.0 + np.array([0.0, 1.0, -1.0])[k] + (phi * W[k]).sum(1) + 0.3 * rng.normal(size=N)
    return phi, r, k


def test_shared_standardization_is_one_map_for_every_head_and_every_selector() -> None:
    phi, r, k = _data(0)
    fitted = {name: fit_selector(name, phi, r, k, FAST) for name in sorted(SELECTORS)}
    first = fitted["vbll"].standardizer
    assert first.shared
    np.testing.assert_array_equal(first.r_mean, np.full(K, r.mean()))
    np.testing.assert_array_equal(first.r_scale, np.full(K, r.std()))
    for name in REWARD_SELECTORS:
        std = fitted[name].standardizer
        for field in ("r_mean", "r_scale", "phi_mean", "phi_scale"):
            np.testing.assert_array_equal(
                getattr(std, field), getattr(first, field), err_msg=f"{name}.{field}"
            )
    # The MoE gate has no reward head but z-scores features the same way.
    np.testing.assert_array_equal(fitted["moe"].standardizer.phi_mean, first.phi_mean)
    np.testing.assert_array_equal(fitted["moe"].standardizer.phi_scale, first.phi_scale)


@pytest.mark.parametrize("name", REWARD_SELECTORS)
def test_per_head_standardization_gives_each_head_its_own_map(name: str) -> None:
    phi, r, k = _data(0)
    std = fit_selector(name, phi, r, k, _with("per_head")).standardizer
    assert not std.shared
    np.testing.assert_allclose(std.r_mean, [r[k == j].mean() for j in range(K)], rtol=1e-12)


@pytest.mark.parametrize("name", REWARD_SELECTORS)
def test_shared_fit_is_invariant_to_a_common_affine_change_of_rewards(name: str) -> None:
    phi, r, k = _data(1)
    a, b = 2.5, 7.0
    base = fit_selector(name, phi, r, k, FAST)
    moved = fit_selector(name, phi, a * r + b, k, FAST)
    probe = np.random.default_rng(2).normal(size=(200, phi.shape[1])).astype(np.float32)
    (m0, s0), (m1, s1) = base.scores(probe), moved.scores(probe)
    np.testing.assert_allclose(m1, a * m0 + b, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(s1, a * s0, rtol=1e-5, atol=1e-5)
    rule = "greedy" if name == "mlp" else "lcb"
    np.testing.assert_array_equal(
        rules.select(rule, m1, s1, 1.0), rules.select(rule, m0, s0, 1.0), err_msg=f"{name} {rule}"
    )


def test_raw_nats_are_not_invariant_to_a_common_shift() -> None:
    """With 'none' the zero-mean prior of eq. (9) pulls every head towards 0 nats, so a common shift of all
    rewards changes the fit beyond the shift: the invariance above is a property of the standardization."""
    phi, r, k = _data(1)
    raw = _with("none")
    base = fit_selector("vbll", phi, r, k, raw)
    moved = fit_selector("vbll", phi, r + 7.0, k, raw)
    probe = np.random.default_rng(2).normal(size=(200, phi.shape[1])).astype(np.float32)
    assert np.abs(moved.scores(probe)[0] - (base.scores(probe)[0] + 7.0)).max() > 0.5
