"""Tests of the closed-form VBLL solver (components/selectors/vbll.py: `closed_form_head`, and
`fit_vbll_heads` with ``solver="closed_form"``).

Cases:

* the oracle is the objective itself: at the closed-form result the gradient of the full-data eq. (12)
  (``vbll_loss`` through torch autograd, float64) in every head's mu, L and log sigma_eta^2 vanishes; one
  iteration short of convergence it does not, which shows the check can fail;
* every coordinate-ascent iteration raises (never lowers) the eq. (11) bound, on random problems
  (hypothesis), including N <= D where the bound grows as sigma_eta^2 -> 0;
* the mini-batch Adam solver, run long on small data, lands on the same heads, and its bound is not above
  the closed form's;
* without a learned noise the result is exactly ``conjugate_posterior`` at sigma_eta2_init;
* ``fit_vbll_heads`` fits each head on its own expert's samples in the shared standardized units, ignores
  the seed and does not mutate its inputs; a head whose noise variance collapses to 0 is refused by name;
* bad solver params fail at construction naming the field (tests/params/test_profile.py checks the YAML).
"""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from components.selectors import vbll
from components.selectors.base import Standardizer
from components.selectors.vbll import (
    closed_form_head,
    conjugate_posterior,
    elbo,
    fit_vbll_heads,
    vbll_loss,
)
from params.selectors import StandardizationParams, VBLLParams

SHARED = StandardizationParams()
RAW = StandardizationParams(rewards="none", features=False)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/components/selectors/conftest.py


def _data(seed: int, N: int = 900, D: int = 4, noise: float = 0.5, offset: float = -12.0):
    """Correlated features (rotated, scales 0.5..2), linear rewards per expert with unequal noise."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(D, D)))[0]
    phi = (rng.normal(size=(N, D)) * np.logspace(-0.3, 0.3, D) @ Q).astype(np.float32)
    k = rng.integers(0, 3, N)
    W = rng.normal(size=(3, D))
    r = offset + (phi * W[k]).sum(1) + noise * np.array([1.0, 0.5, 2.0])[k] * rng.normal(size=N)
    return phi, r, k


def _standardized(phi, r, k, standardization=SHARED):
    """The units ``fit_vbll_heads`` fits in: ``phi_s (N, D)`` float64, ``r_s (N,)``."""
    std = Standardizer.from_params(phi, r, k, 3, standardization)
    return std.features(phi).astype(np.float64), std.rewards(r, k)


def _head_elbo(phi, r, mu, Sigma, sigma_eta2, sigma_beta2) -> float:
    """Full-data eq. (11) per sample (``elbo`` with n_k = N_k), float64."""
    return elbo(
        torch.tensor(phi, dtype=torch.float64),
        torch.tensor(r, dtype=torch.float64),
        torch.tensor(mu, dtype=torch.float64),
        torch.tensor(np.linalg.cholesky(np.asarray(Sigma, np.float64))),
        torch.tensor(math.log(sigma_eta2), dtype=torch.float64),
        sigma_beta2,
    ).item()


def _eq12_gradients(phi_s, r_s, k, fits, sigma_beta2):
    """Gradients of the full-data eq. (12) loss in mu (K, D), tril(L) (K, D, D), log sigma_eta2 (K,)."""
    mu = torch.tensor(np.stack([f[0] for f in fits]), requires_grad=True)
    L = torch.tensor(np.stack([np.linalg.cholesky(f[1]) for f in fits]), requires_grad=True)
    log_s2 = torch.tensor(np.log([f[2] for f in fits]), requires_grad=True)
    loss = vbll_loss(
        torch.tensor(phi_s),
        torch.tensor(r_s),
        torch.tensor(k),
        mu,
        L,
        log_s2,
        sigma_beta2,
        np.bincount(k, minlength=3),
    )
    loss.backward()
    return mu.grad, torch.tril(L.grad), log_s2.grad


@pytest.mark.parametrize(("N", "D", "sigma_beta2"), [(900, 4, 1.0), (600, 7, 0.3), (3000, 3, 4.0)])
def test_closed_form_is_a_stationary_point_of_the_full_data_eq_12(N: int, D: int, sigma_beta2: float) -> None:
    phi, r, k = _data(N, N=N, D=D)
    phi_s, r_s = _standardized(phi, r, k)
    p = VBLLParams(sigma_beta2=sigma_beta2)
    fits = [closed_form_head(phi_s[k == j], r_s[k == j], p) for j in range(3)]
    assert all(f[3] < p.closed_form_iterations for f in fits), [f[3] for f in fits]
    for grad in _eq12_gradients(phi_s, r_s, k, fits, sigma_beta2):
        assert grad.abs().max().item() < 1e-9
    # One iteration short, q is still the conjugate posterior (its gradients vanish) but the noise
    # variance is not yet stationary.
    short = [
        closed_form_head(phi_s[k == j], r_s[k == j], p.model_copy(update={"closed_form_iterations": 1}))
        for j in range(3)
    ]
    g_mu, g_L, g_s2 = _eq12_gradients(phi_s, r_s, k, short, sigma_beta2)
    assert g_mu.abs().max().item() < 1e-9 and g_L.abs().max().item() < 1e-9
    assert g_s2.abs().min().item() > 1e-4


@settings(max_examples=40, deadline=None)
@given(
    D=st.integers(1, 6),
    N=st.integers(2, 40),
    sigma_beta2=st.floats(0.1, 10.0),
    sigma_eta2_init=st.floats(0.01, 10.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_no_coordinate_ascent_iteration_lowers_the_bound(
    D: int, N: int, sigma_beta2: float, sigma_eta2_init: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(N, D)) * rng.uniform(0.3, 3.0, D)
    r = phi @ rng.normal(size=D) + rng.uniform(0.05, 2.0) * rng.normal(size=N)
    p = VBLLParams(sigma_beta2=sigma_beta2, sigma_eta2_init=sigma_eta2_init, closed_form_tol=1e-300)
    mu0, Sigma0 = conjugate_posterior(phi, r, sigma_beta2, sigma_eta2_init)
    bounds = [_head_elbo(phi, r, mu0, Sigma0, sigma_eta2_init, sigma_beta2)]
    noises = [sigma_eta2_init]
    for j in range(1, 7):
        mu, Sigma, sigma_eta2, iterations = closed_form_head(
            phi, r, p.model_copy(update={"closed_form_iterations": j})
        )
        assert iterations == j
        bounds.append(_head_elbo(phi, r, mu, Sigma, sigma_eta2, sigma_beta2))
        noises.append(sigma_eta2)
    steps = np.diff(bounds)
    assert (steps >= -1e-12 * (1.0 + np.abs(bounds[1:]))).all(), (bounds, noises)
    assert noises[1] != noises[0]


@pytest.fixture(scope="module")
def adam_and_closed_form():
    """Both solvers on the same small data set; Adam full-batch and long, so it reaches the optimum."""
    phi, r, k = _data(1, N=900, D=4)
    adam = VBLLParams(solver="adam", epochs=1500, batch_size=900, lr=3e-2)
    heads_adam = fit_vbll_heads(phi, r, k, adam, seed=0, standardization=SHARED)
    heads_cf = fit_vbll_heads(phi, r, k, VBLLParams(), seed=0, standardization=SHARED)
    return phi, r, k, heads_adam, heads_cf


def test_adam_reaches_the_closed_form(adam_and_closed_form) -> None:
    _, _, _, adam, cf = adam_and_closed_form
    np.testing.assert_allclose(adam.mu, cf.mu, atol=2e-3)
    np.testing.assert_allclose(adam.Sigma, cf.Sigma, atol=2e-2 * np.abs(cf.Sigma).max())
    np.testing.assert_allclose(adam.sigma_eta2, cf.sigma_eta2, rtol=5e-3)
    # Not trivial: the three heads' noise variances differ (noise std 0.5, 0.25, 1 nats).
    assert cf.sigma_eta2.max() / cf.sigma_eta2.min() > 5


def test_adams_bound_is_not_above_the_closed_forms(adam_and_closed_form) -> None:
    phi, r, k, adam, cf = adam_and_closed_form
    phi_s, r_s = _standardized(phi, r, k)
    for j in range(3):
        rows = k == j
        at_cf = _head_elbo(phi_s[rows], r_s[rows], cf.mu[j], cf.Sigma[j], float(cf.sigma_eta2[j]), 1.0)
        at_adam = _head_elbo(
            phi_s[rows], r_s[rows], adam.mu[j], adam.Sigma[j], float(adam.sigma_eta2[j]), 1.0
        )
        assert at_adam <= at_cf + 1e-6 * abs(at_cf), (j, at_adam, at_cf)


@pytest.mark.parametrize("standardization", [SHARED, StandardizationParams(rewards="per_head"), RAW])
def test_fit_returns_each_heads_closed_form_in_the_shared_units_as_float32(standardization) -> None:
    phi, r, k = _data(2)
    copies = (phi.copy(), r.copy(), k.copy())
    p = VBLLParams(sigma_beta2=0.5)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=standardization)
    other_seed = fit_vbll_heads(phi, r, k, p, seed=7, standardization=standardization)
    phi_s, r_s = _standardized(phi, r, k, standardization)
    for j in range(3):
        mu, Sigma, sigma_eta2, _ = closed_form_head(phi_s[k == j], r_s[k == j], p)
        np.testing.assert_array_equal(heads.mu[j], mu.astype(np.float32))
        np.testing.assert_array_equal(heads.Sigma[j], Sigma.astype(np.float32))
        assert heads.sigma_eta2[j] == np.float32(sigma_eta2)
    assert heads.mu.dtype == heads.Sigma.dtype == heads.sigma_eta2.dtype == np.float32
    for name in ("mu", "Sigma", "sigma_eta2"):
        np.testing.assert_array_equal(getattr(heads, name), getattr(other_seed, name))
    for original, copy in zip((phi, r, k), copies, strict=True):
        np.testing.assert_array_equal(original, copy)


@pytest.mark.parametrize("sigma_eta2_init", [0.09, 2.0])
def test_fixed_noise_is_exactly_the_conjugate_posterior_at_the_initial_noise(sigma_eta2_init: float) -> None:
    phi, r, k = _data(3)
    p = VBLLParams(learn_noise=False, sigma_eta2_init=sigma_eta2_init, sigma_beta2=2.0)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=SHARED)
    phi_s, r_s = _standardized(phi, r, k)
    for j in range(3):
        mu, Sigma = conjugate_posterior(phi_s[k == j], r_s[k == j], 2.0, sigma_eta2_init)
        np.testing.assert_array_equal(heads.mu[j], mu.astype(np.float32))
        np.testing.assert_array_equal(heads.Sigma[j], Sigma.astype(np.float32))
        assert closed_form_head(phi_s[k == j], r_s[k == j], p)[3] == 0
    np.testing.assert_array_equal(heads.sigma_eta2, np.full(3, sigma_eta2_init, np.float32))


def test_a_head_whose_noise_variance_collapses_is_refused_by_name() -> None:
    """Head 1's features and rewards are all 0 (raw units): its residual and trace terms are 0."""
    phi, r, k = _data(4, N=90)
    phi[k == 1] = 0.0
    r[k == 1] = 0.0
    with pytest.raises(ValueError, match=r"^VBLL head 1: closed-form sigma_eta\^2 became 0\.0 after 1 "):
        fit_vbll_heads(phi, r, k, VBLLParams(), seed=0, standardization=RAW)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("solver", "lbfgs"),
        ("closed_form_iterations", 0),
        ("closed_form_tol", 0.0),
        ("closed_form_tol", -1e-3),
    ],
)
def test_bad_solver_params_are_refused_naming_the_field(field: str, value) -> None:
    with pytest.raises(pydantic.ValidationError, match=field):
        VBLLParams(**{field: value})


def test_the_noise_variance_stops_at_its_floor(monkeypatch) -> None:
    """Where the update would take sigma_eta^2 below NOISE_FLOOR x mean r_s^2 (heads that interpolate their
    samples: the smoke graph's VBLL-CF heads once went below 0 by rounding) it stops at the floor. Here the
    floor is raised above the optimum (about 0.09-0.15 for these heads), so every head must end on it."""
    phi, r, k = _data(5, N=30, D=40)
    monkeypatch.setattr(vbll, "NOISE_FLOOR", 0.5)
    heads = fit_vbll_heads(phi, r, k, VBLLParams(), seed=0, standardization=SHARED)
    _, r_s = _standardized(phi, r, k)
    floors = [0.5 * float(np.mean(r_s[k == j] ** 2)) for j in range(3)]
    np.testing.assert_allclose(heads.sigma_eta2, floors, rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(heads.Sigma.astype(np.float64)) > 0)
    monkeypatch.setattr(vbll, "NOISE_FLOOR", 1e-6)
    free = fit_vbll_heads(phi, r, k, VBLLParams(), seed=0, standardization=SHARED)
    assert np.all(free.sigma_eta2 < 0.3 * np.array(floors))  # the optimum itself lies well below that floor


def test_one_head_refuses_each_bad_shape_and_solves_a_single_sample() -> None:
    """Each shape check stands alone and names what it got; one sample is a valid head."""
    p = VBLLParams()
    message = r"need phi \(N, D\) and r \(N,\) with N >= 1, got \(4, 3\) and \(5,\)"
    with pytest.raises(ValueError, match=message):
        closed_form_head(np.zeros((4, 3)), np.zeros(5), p)  # r of another length, N > 0
    with pytest.raises(ValueError, match=r"got \(4,\) and \(4,\)"):
        closed_form_head(np.zeros(4), np.zeros(4), p)  # phi one-dimensional, r matching its length
    with pytest.raises(ValueError, match=r"got \(0, 3\) and \(0,\)"):
        closed_form_head(np.zeros((0, 3)), np.zeros(0), p)
    mu, Sigma, sigma_eta2, iterations = closed_form_head(np.array([[1.0, 0.5, -0.2]]), np.array([0.8]), p)
    assert mu.shape == (3,) and Sigma.shape == (3, 3) and iterations >= 1
    assert np.isfinite(mu).all() and sigma_eta2 >= vbll.NOISE_FLOOR * 0.8**2


def test_the_noise_floor_is_computed_in_float64_from_float32_rewards(monkeypatch) -> None:
    """A head held at its floor NOISE_FLOOR x mean r^2 (raised here above the optimum, as in the test
    above): float32 rewards and their exact float64 copies give the same floor and head bit for bit."""
    monkeypatch.setattr(vbll, "NOISE_FLOOR", 0.5)
    rng = np.random.default_rng(7)
    phi = rng.standard_normal((6, 12))
    r = (rng.standard_normal(6) * 3.0 + 0.1).astype(np.float32)
    got = closed_form_head(phi, r, VBLLParams())
    want = closed_form_head(phi, r.astype(np.float64), VBLLParams())
    assert got[2] == want[2] == 0.5 * float(np.mean(r.astype(np.float64) ** 2))
    np.testing.assert_array_equal(got[0], want[0])
