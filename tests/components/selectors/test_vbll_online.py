"""Tests of the closed-form posterior updates online VBLL uses (components/selectors/vbll.py:
`gaussian_posterior`, `rank_one_update`, `VBLLHeads.updated`): against the conjugate posterior of eq. (9),
against the Gaussian-conditioning (Woodbury) form written independently here, and their invariants (the
order and grouping of the data never matter)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.selectors.base import Standardizer
from components.selectors.vbll import (
    VBLLHeads,
    conjugate_posterior,
    gaussian_posterior,
    rank_one_update,
)


def _prior(rng: np.random.Generator, D: int) -> tuple[np.ndarray, np.ndarray]:
    A = rng.standard_normal((D, D))
    return rng.standard_normal(D), A @ A.T / D + 0.5 * np.eye(D)


def _conditioning(m0, S0, phi, r, s2):
    """beta ~ N(m0, S0), r = Phi beta + N(0, s2 I): the posterior by conditioning the joint Gaussian,
    m0 + S0 Phi^T (Phi S0 Phi^T + s2 I)^-1 (r - Phi m0), S0 - S0 Phi^T (...)^-1 Phi S0 (no precision)."""
    G = phi @ S0 @ phi.T + s2 * np.eye(len(r))
    K = np.linalg.solve(G, phi @ S0).T
    return m0 + K @ (r - phi @ m0), S0 - K @ phi @ S0


@settings(max_examples=40, deadline=None)
@given(
    D=st.integers(1, 6),
    N=st.integers(0, 12),
    s2=st.floats(0.05, 4.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_gaussian_posterior_is_gaussian_conditioning(D, N, s2, seed):
    rng = np.random.default_rng(seed)
    m0, S0 = _prior(rng, D)
    phi, r = rng.standard_normal((N, D)), rng.standard_normal(N)
    mu, Sigma = gaussian_posterior(m0, np.linalg.inv(S0), phi, r, s2)
    mu_ref, Sigma_ref = _conditioning(m0, S0, phi, r, s2)
    np.testing.assert_allclose(mu, mu_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(Sigma, Sigma_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(Sigma, Sigma.T)


@settings(max_examples=40, deadline=None)
@given(N=st.integers(2, 14), cut=st.integers(0, 14), seed=st.integers(0, 2**31 - 1))
def test_updates_in_any_grouping_or_order_give_one_posterior(N, cut, seed):
    """Two batches in turn, the rows one at a time (rank one), or reversed: the same posterior."""
    rng = np.random.default_rng(seed)
    D, s2 = 4, 0.7
    m0, S0 = _prior(rng, D)
    phi, r = rng.standard_normal((N, D)), rng.standard_normal(N)
    cut = min(cut, N)
    once = gaussian_posterior(m0, np.linalg.inv(S0), phi, r, s2)
    m1, S1 = gaussian_posterior(m0, np.linalg.inv(S0), phi[:cut], r[:cut], s2)
    twice = gaussian_posterior(m1, np.linalg.inv(S1), phi[cut:], r[cut:], s2)
    m, S = m0, S0
    for i in rng.permutation(N):
        m, S = rank_one_update(m, S, phi[i], r[i], s2)
    for got in (twice, (m, S)):
        np.testing.assert_allclose(got[0], once[0], rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(got[1], once[1], rtol=1e-6, atol=1e-8)


def test_from_the_eq_9_prior_it_is_the_conjugate_posterior_bit_for_bit():
    rng = np.random.default_rng(3)
    phi, r = rng.standard_normal((30, 5)), rng.standard_normal(30)
    mu, Sigma = gaussian_posterior(np.zeros(5), np.eye(5) / 2.0, phi, r, 0.3)
    mu_c, Sigma_c = conjugate_posterior(phi, r, 2.0, 0.3)
    np.testing.assert_array_equal(mu, mu_c)
    np.testing.assert_array_equal(Sigma, Sigma_c)


def test_one_observation_moves_the_mean_towards_it_and_narrows_the_head_there():
    rng = np.random.default_rng(0)
    m0, S0 = _prior(rng, 3)
    phi = np.array([1.0, -0.5, 0.25])
    r = float(phi @ m0) + 2.0
    m, S = rank_one_update(m0, S0, phi, r, 0.5)
    before, after = abs(r - phi @ m0), abs(r - phi @ m)
    assert after < before
    assert phi @ S @ phi < phi @ S0 @ phi
    # shrinkage by exactly s2 / (s2 + phi' S0 phi), the scalar Kalman gain's complement
    np.testing.assert_allclose(after / before, 0.5 / (0.5 + phi @ S0 @ phi))


def test_bad_shapes_and_noise_are_refused():
    with pytest.raises(ValueError, match="need prior mean"):
        gaussian_posterior(np.zeros(3), np.eye(3), np.zeros((2, 4)), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="sigma_eta2 must be > 0"):
        gaussian_posterior(np.zeros(3), np.eye(3), np.zeros((2, 3)), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="need mu"):
        rank_one_update(np.zeros(3), np.eye(3), np.zeros(2), 0.0, 1.0)


def _heads(rng: np.random.Generator, K: int = 3, D: int = 4) -> VBLLHeads:
    Sigma = np.stack([_prior(rng, D)[1] for _ in range(K)]).astype(np.float32)
    std = Standardizer(
        rng.standard_normal(D).astype(np.float32),
        (1.0 + rng.random(D)).astype(np.float32),
        np.full(K, -12.0),
        np.full(K, 2.0),
    )
    return VBLLHeads(rng.standard_normal((K, D)).astype(np.float32), Sigma, np.full(K, 0.4, np.float32), std)


def test_heads_update_each_observed_head_in_standardized_units_and_leave_the_others():
    rng = np.random.default_rng(5)
    heads = _heads(rng)
    phi = rng.standard_normal((7, 4)).astype(np.float32)
    r = rng.normal(-12.0, 2.0, 7)
    k = np.array([0, 2, 0, 0, 2, 2, 0])
    new = heads.updated(phi, r, k)
    np.testing.assert_array_equal(new.mu[1], heads.mu[1])
    np.testing.assert_array_equal(new.Sigma[1], heads.Sigma[1])
    std = heads.standardizer
    for j in (0, 2):
        mine = k == j
        ref = _conditioning(
            heads.mu[j].astype(np.float64),
            heads.Sigma[j].astype(np.float64),
            std.features(phi[mine]).astype(np.float64),
            std.rewards(r[mine], k[mine]),
            float(heads.sigma_eta2[j]),
        )
        np.testing.assert_allclose(new.mu[j], ref[0], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(new.Sigma[j], ref[1], rtol=1e-5, atol=1e-6)
    assert new.standardizer is heads.standardizer and new.sigma_eta2 is heads.sigma_eta2
    # nothing observed: the same posterior; two rounds in turn: one round with both
    nothing = heads.updated(np.zeros((0, 4), np.float32), np.zeros(0), np.zeros(0, np.int64))
    np.testing.assert_array_equal(nothing.mu, heads.mu)
    both = heads.updated(phi[:3], r[:3], k[:3]).updated(phi[3:], r[3:], k[3:])
    np.testing.assert_allclose(both.mu, new.mu, rtol=1e-5, atol=1e-6)


def test_heads_update_refuses_bad_inputs():
    heads = _heads(np.random.default_rng(1))
    phi = np.zeros((2, 4), np.float32)
    with pytest.raises(ValueError, match="need r"):
        heads.updated(phi, np.zeros(2), np.array([0, 3]))
    with pytest.raises(ValueError, match="finite"):
        heads.updated(phi, np.array([0.0, np.nan]), np.array([0, 1]))
    with pytest.raises(ValueError, match="phi must be"):
        heads.updated(np.zeros((2, 5), np.float32), np.zeros(2), np.array([0, 1]))


def test_each_bad_shape_is_refused_on_its_own_and_named():
    """Every shape check stands alone (a right prior does not excuse a wrong r), and the messages say what
    was got and what the expert indices may be."""
    with pytest.raises(ValueError, match=r"got \(3,\), \(3, 3\), \(2, 3\), \(3,\)$"):
        gaussian_posterior(np.zeros(3), np.eye(3), np.zeros((2, 3)), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match=r"need phi \(N, D\) and r \(N,\), got \(4, 3\) and \(5,\)"):
        conjugate_posterior(np.zeros((4, 3)), np.zeros(5), 1.0, 1.0)
    heads = _heads(np.random.default_rng(1))
    phi = np.zeros((2, 4), np.float32)
    with pytest.raises(ValueError, match=r"need r \(N,\), k \(N,\) in 0\.\.2 for phi \(N, D\) = \(2, 4\)"):
        heads.updated(phi, np.zeros(3), np.array([0, 1]))  # r wrong, k right
    with pytest.raises(ValueError, match=r"^phi and r must be finite$"):
        heads.updated(phi, np.array([0.0, np.inf]), np.array([0, 1]))


def test_updated_heads_keep_the_fitted_heads_dtype():
    heads = _heads(np.random.default_rng(2))
    rng = np.random.default_rng(3)
    new = heads.updated(
        rng.standard_normal((5, 4)).astype(np.float32), rng.normal(-12, 2, 5), np.zeros(5, int)
    )
    assert new.mu.dtype == heads.mu.dtype == np.float32 and new.Sigma.dtype == np.float32


def test_the_posteriors_compute_in_float64_from_float32_features():
    """The heads' features arrive as float32 (Standardizer.features); Phi^T Phi must still be summed in
    float64, so float32 features and their exact float64 copies give the same posterior bit for bit."""
    rng = np.random.default_rng(6)
    phi = (rng.standard_normal((200, 5)) * 30.0).astype(np.float32)
    r = rng.standard_normal(200)
    m0, P0 = rng.standard_normal(5), np.eye(5) * 2.0
    for a, b in zip(
        gaussian_posterior(m0, P0, phi, r, 0.3),
        gaussian_posterior(m0, P0, phi.astype(np.float64), r, 0.3),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(
        conjugate_posterior(phi, r, 1.0, 0.3),
        conjugate_posterior(phi.astype(np.float64), r, 1.0, 0.3),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
