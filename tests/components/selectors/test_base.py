"""Tests of components/selectors/base.py: the training-set and context checks and the Standardizer every
reward head is fitted in (statistics by hand, the round trip, and the order-preservation the module
docstring relies on)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from components.selectors.base import (
    REWARD_STANDARDIZATIONS,
    Standardizer,
    check_features,
    check_training_data,
)
from params.selectors import StandardizationParams


def _data(seed: int = 0, N: int = 90, D: int = 4, K: int = 3):
    rng = np.random.default_rng(seed)
    phi = rng.normal(2.0, 3.0, size=(N, D))
    k = np.arange(N) % K
    r = rng.normal(size=N) * (1.0 + k) - 2.0 * k
    return phi, r, k


def test_check_training_data_converts_and_copies() -> None:
    phi, r, k = _data()
    phi_c, r_c, k_c = check_training_data(phi, r.astype(np.float32), k.astype(np.int16), 3)
    assert (phi_c.dtype, r_c.dtype, k_c.dtype) == (np.float32, np.float64, np.int64)
    np.testing.assert_array_equal(phi_c, phi.astype(np.float32))
    np.testing.assert_array_equal(k_c, k)
    phi32 = phi.astype(np.float32)
    out = check_training_data(phi32, r, k, 3)
    out[0][0, 0] = 99.0
    out[1][0] = 99.0
    assert phi32[0, 0] != 99.0 and r[0] != 99.0  # copies, never views of the caller's arrays
    torch_out = check_training_data(torch.from_numpy(phi32), torch.from_numpy(r), torch.from_numpy(k), 3)
    np.testing.assert_array_equal(torch_out[0], phi32)


RANGE = r"^k must lie in \{0, \.\.\., 2\} and N must be > 0$"
FINITE = r"^phi and r must be finite$"


@pytest.mark.parametrize(
    "change, error, message",
    [
        (lambda phi, r, k: (phi[0], r, k), ValueError, r"^phi must be \(N, D\), got shape \(4,\)$"),
        (lambda phi, r, k: (phi, r[:-1], k), ValueError, r"^r must be \(N,\) = \(90,\), got shape \(89,\)$"),
        (
            lambda phi, r, k: (phi, r, k[:, None]),
            ValueError,
            r"^k must be \(N,\) = \(90,\), got shape \(90, 1\)$",
        ),
        (
            lambda phi, r, k: (phi, r, k.astype(float)),
            TypeError,
            r"^k must hold integers, got dtype float64$",
        ),
        (lambda phi, r, k: (phi, np.where(k == 2, np.inf, r), k), ValueError, FINITE),
        (lambda phi, r, k: (np.where(k[:, None] == 0, np.nan, phi), r, k), ValueError, FINITE),
        (lambda phi, r, k: (phi, r, k - 1), ValueError, RANGE),
        (lambda phi, r, k: (phi, r, k + 1), ValueError, RANGE),
        (lambda phi, r, k: (phi[:0], r[:0], k[:0]), ValueError, RANGE),
        (
            lambda phi, r, k: (phi, r, np.where(k == 1, 2, k)),
            ValueError,
            r"^every expert needs at least one sample, counts per expert: \[30, 0, 60\]$",
        ),
    ],
)
def test_check_training_data_names_what_is_wrong(change, error, message) -> None:
    with pytest.raises(error, match=message):
        check_training_data(*change(*_data()), 3)


def test_check_training_data_accepts_the_last_expert_and_a_single_sample_per_expert() -> None:
    phi, r, k = check_training_data(np.ones((3, 2)), np.arange(3.0), np.array([2, 0, 1]), 3)
    assert k.tolist() == [2, 0, 1]


def test_check_features() -> None:
    phi = np.arange(6, dtype=np.float64).reshape(2, 3)
    out = check_features(phi, 3)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, phi)
    np.testing.assert_array_equal(check_features(torch.from_numpy(phi).requires_grad_(True), 3), phi)
    for bad in (phi[0], phi[:, :2]):
        message = "^" + re.escape(f"phi must be (B, 3), got shape {bad.shape}") + "$"
        with pytest.raises(ValueError, match=message):
            check_features(bad, 3)


def test_shared_standardization_by_hand() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.fit(phi, r, k, 3, "shared", True)
    np.testing.assert_array_equal(std.r_mean, np.full(3, r.mean()))
    np.testing.assert_array_equal(std.r_scale, np.full(3, r.std()))
    np.testing.assert_allclose(std.phi_mean, phi.astype(np.float64).mean(0), rtol=1e-6)
    np.testing.assert_allclose(std.phi_scale, phi.astype(np.float64).std(0), rtol=1e-6)
    assert (std.phi_mean.dtype, std.phi_scale.dtype, std.r_mean.dtype, std.r_scale.dtype) == (
        np.float32,
        np.float32,
        np.float64,
        np.float64,
    )
    assert std.shared
    z = std.features(phi)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-5)
    r_s = std.rewards(r, k)
    np.testing.assert_allclose(r_s, (r - r.mean()) / r.std(), rtol=1e-12)
    assert r_s.mean() == pytest.approx(0.0, abs=1e-12) and r_s.std() == pytest.approx(1.0)


def test_per_head_standardization_by_hand() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.fit(phi, r, k, 3, "per_head", False)
    np.testing.assert_allclose(std.r_mean, [r[k == j].mean() for j in range(3)], rtol=1e-12)
    np.testing.assert_allclose(std.r_scale, [r[k == j].std() for j in range(3)], rtol=1e-12)
    assert not std.shared
    np.testing.assert_array_equal(std.phi_mean, np.zeros(4))
    np.testing.assert_array_equal(std.phi_scale, np.ones(4))
    r_s = std.rewards(r, k)
    for j in range(3):
        assert r_s[k == j].mean() == pytest.approx(0.0, abs=1e-12)
        assert r_s[k == j].std() == pytest.approx(1.0)


def test_no_standardization_is_the_identity() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.fit(phi, r, k, 3, "none", False)
    np.testing.assert_array_equal(std.rewards(r, k), r)
    np.testing.assert_array_equal(std.features(phi), phi)
    mean, sd = std.to_reward_units(np.ones((2, 3)), np.full((2, 3), 0.5))
    np.testing.assert_array_equal(mean, np.ones((2, 3)))
    np.testing.assert_array_equal(sd, np.full((2, 3), 0.5))
    assert std.shared


def test_constant_features_and_rewards_keep_scale_one() -> None:
    phi = np.ones((6, 2), np.float32)
    phi[:, 1] = np.arange(6)
    r = np.full(6, 3.0)
    k = np.arange(6) % 3
    shared = Standardizer.fit(phi, r, k, 3, "shared", True)
    np.testing.assert_array_equal(shared.phi_scale[0], 1.0)
    np.testing.assert_allclose(shared.phi_scale[1], np.arange(6).std(), rtol=1e-6)
    np.testing.assert_array_equal(shared.r_scale, np.ones(3))
    np.testing.assert_array_equal(shared.rewards(r, k), np.zeros(6))
    per_head = Standardizer.fit(phi, np.array([1.0, 5, 5, 3, 5, 5]), k, 3, "per_head", True)
    np.testing.assert_allclose(per_head.r_scale, [1.0, 1.0, 1.0])  # experts 1 and 2 are constant
    np.testing.assert_allclose(per_head.r_mean, [2.0, 5.0, 5.0])
    # Just above the cut the data's own scale is kept.
    tiny = Standardizer.fit(phi, np.array([0.0, 0, 0, 4e-8, 4e-8, 4e-8]), k, 3, "shared", False)
    np.testing.assert_allclose(tiny.r_scale, 2e-8)


def test_an_unknown_reward_standardization_is_refused() -> None:
    phi, r, k = _data()
    message = r"^rewards must be one of \('shared', 'per_head', 'none'\), got 'z'$"
    with pytest.raises(ValueError, match=message):
        Standardizer.fit(phi, r, k, 3, "z", True)
    assert REWARD_STANDARDIZATIONS == ("shared", "per_head", "none")


def test_from_params_reads_both_fields() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.from_params(phi, r, k, 3, StandardizationParams(rewards="per_head", features=False))
    direct = Standardizer.fit(phi, r, k, 3, "per_head", False)
    for name in ("phi_mean", "phi_scale", "r_mean", "r_scale"):
        np.testing.assert_array_equal(getattr(std, name), getattr(direct, name))


@pytest.mark.parametrize("rewards", ["shared", "per_head"])
def test_reward_units_invert_the_standardization(rewards: str) -> None:
    phi, r, k = check_training_data(*_data(1), 3)
    std = Standardizer.fit(phi, r, k, 3, rewards, True)
    r_s = std.rewards(r, k)
    # Every sample's standardized reward, put in its own expert's column, maps back to nats.
    table = np.zeros((len(r), 3))
    table[np.arange(len(r)), k] = r_s
    mean, sd = std.to_reward_units(table, np.ones((len(r), 3)))
    np.testing.assert_allclose(mean[np.arange(len(r)), k], r, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sd, np.broadcast_to(std.r_scale, sd.shape))


def test_shared_units_keep_every_rule_choice() -> None:
    """With one mean and scale for all heads, nats = a + b * units with b > 0 for every expert, so
    argmax_k(mean - lam * std) is the same in both units (module docstring)."""
    phi, r, k = check_training_data(*_data(2), 3)
    std = Standardizer.fit(phi, r, k, 3, "shared", True)
    rng = np.random.default_rng(5)
    mean_s, std_s = rng.normal(size=(500, 3)), rng.uniform(0.1, 2.0, size=(500, 3))
    mean, sd = std.to_reward_units(mean_s, std_s)
    for lam in (0.0, 1.0, 3.0):
        np.testing.assert_array_equal((mean - lam * sd).argmax(1), (mean_s - lam * std_s).argmax(1))


@pytest.mark.parametrize("prefix", ["", "std."])
def test_state_dict_round_trip_is_exact(prefix: str) -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.fit(phi, r, k, 3, "per_head", True)
    state = std.state_dict(prefix)
    assert sorted(state) == sorted(prefix + n for n in ("phi_mean", "phi_scale", "r_mean", "r_scale"))
    back = Standardizer.from_state_dict(state, prefix)
    for name in ("phi_mean", "phi_scale", "r_mean", "r_scale"):
        np.testing.assert_array_equal(getattr(back, name), getattr(std, name))
        assert getattr(back, name).dtype == getattr(std, name).dtype
    state[prefix + "r_mean"][0] = 123.0
    assert back.r_mean[0] != 123.0 and std.r_mean[0] != 123.0  # no shared memory either way


def test_tensors_are_converted_without_numpys_array_protocol() -> None:
    """A tensor that requires grad cannot go through np.array; a plain one would warn under numpy 2."""
    import warnings

    phi, r, k = _data()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = check_training_data(
            torch.tensor(phi, requires_grad=True), torch.from_numpy(r), torch.from_numpy(k), 3
        )
    np.testing.assert_array_equal(out[0], phi.astype(np.float32))
    np.testing.assert_array_equal(out[2], k)


def test_a_missing_last_expert_is_refused() -> None:
    phi, r, k = _data()
    message = r"^every expert needs at least one sample, counts per expert: \[60, 30, 0\]$"
    with pytest.raises(ValueError, match=message):
        check_training_data(phi, r, np.where(k == 2, 0, k), 3)


def test_feature_statistics_are_accumulated_in_float64() -> None:
    """Large offset, small spread: float32 accumulation would lose most of the std's digits."""
    rng = np.random.default_rng(0)
    phi = (1e4 + rng.normal(size=(3000, 2))).astype(np.float32)
    r, k = rng.normal(size=3000), np.arange(3000) % 3
    std = Standardizer.fit(phi, r, k, 3, "shared", True)
    wide = phi.astype(np.float64)
    np.testing.assert_array_equal(std.phi_mean, wide.mean(0).astype(np.float32))
    np.testing.assert_array_equal(std.phi_scale, wide.std(0).astype(np.float32))


def test_the_scale_cut_is_strict_and_a_small_spread_is_kept() -> None:
    """A std of exactly 1e-8 counts as constant (scale 1); a feature std below 1 is kept as it is."""
    k = np.array([0, 0, 1, 1, 2, 2])
    edge = np.array([0.0, 2e-8] * 3)
    assert edge.std() == 1e-8 and edge[:2].std() == 1e-8
    phi = np.stack([np.array([0.0, 1.0] * 3), np.zeros(6)], axis=1).astype(np.float32)
    shared = Standardizer.fit(phi, edge, k, 3, "shared", True)
    np.testing.assert_array_equal(shared.r_scale, np.ones(3))
    np.testing.assert_array_equal(shared.phi_scale, np.array([0.5, 1.0], np.float32))
    per_head = Standardizer.fit(phi, edge, k, 3, "per_head", True)
    np.testing.assert_array_equal(per_head.r_scale, np.ones(3))


def test_from_params_passes_the_features_flag() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.from_params(phi, r, k, 3, StandardizationParams(rewards="shared", features=True))
    assert (std.phi_mean != 0).all() and (std.phi_scale != 1).all()


def test_state_dict_keys_default_to_the_field_names() -> None:
    phi, r, k = check_training_data(*_data(), 3)
    std = Standardizer.fit(phi, r, k, 3, "shared", True)
    assert sorted(std.state_dict()) == ["phi_mean", "phi_scale", "r_mean", "r_scale"]
    back = Standardizer.from_state_dict(std.state_dict())
    np.testing.assert_array_equal(back.phi_scale, std.phi_scale)
