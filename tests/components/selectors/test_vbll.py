"""Tests of components/selectors/vbll.py: eq. (11) against closed forms, eq. (12) training against the
conjugate posterior and the `vbll` package, eq. (13)-(15) behaviour, round trips and the golden file.

The training tests are about the Adam solver and name ``solver="adam"``; tests of properties every solver
must have are parametrized over both. test_vbll_closed_form.py tests the closed-form solver."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import vbll

from components.selectors.base import Standardizer
from components.selectors.vbll import (
    VBLLHeads,
    cholesky_factor,
    conjugate_posterior,
    elbo,
    fit_vbll_heads,
    predict,
    vbll_loss,
)
from params.selectors import StandardizationParams, VBLLParams

GOLDEN_DIR = Path(__file__).resolve().parents[2] / "golden"
SOLVERS = ("closed_form", "adam")
SHARED = StandardizationParams()
RAW = StandardizationParams(rewards="none", features=False)
"""Raw nats and features: eq. (9) exactly as printed, for comparisons with closed forms."""


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """These fits are thousands of tiny steps: with several intra-op threads on shared cores they run 10x
    slower, not faster. Restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _golden_module():
    spec = importlib.util.spec_from_file_location("regenerate_vbll", GOLDEN_DIR / "regenerate_vbll.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _linear_data(seed: int, N: int = 500, D: int = 6, noise: float = 0.3, offset: float = 0.0):
    """Correlated, well-conditioned features (rotated, scales 0.5..2) and linear rewards per expert."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(D, D)))[0]
    phi = (rng.normal(size=(N, D)) * np.logspace(-0.3, 0.3, D) @ Q).astype(np.float32)
    k = rng.integers(0, 3, N)
    W = rng.normal(size=(3, D))
    r = offset + (phi * W[k]).sum(1) + noise * rng.normal(size=N)
    return phi, r, k, W


def _random_head(D: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    mu = torch.randn(D, generator=gen, dtype=torch.float64)
    L = torch.tril(0.3 * torch.randn(D, D, generator=gen, dtype=torch.float64), -1)
    L = L + torch.diag(torch.exp(0.2 * torch.randn(D, generator=gen, dtype=torch.float64) - 1.0))
    return mu, L


def _numpy_elbo_eq11(phi, r, mu, Sigma, sigma_eta2, sigma_beta2):
    """Eq. (11) summed over the head's N samples (log term counted per sample), plain numpy."""
    N, D = phi.shape
    resid = r - phi @ mu
    quad = np.einsum("nd,de,ne->n", phi, Sigma, phi)
    _, logdet = np.linalg.slogdet(Sigma)
    return (
        -0.5 * N * np.log(2 * np.pi * sigma_eta2)
        - (np.trace(Sigma) + mu @ mu) / (2 * sigma_beta2)
        - (resid**2).sum() / (2 * sigma_eta2)
        - quad.sum() / (2 * sigma_eta2)
        + 0.5 * (D + logdet - D * np.log(sigma_beta2))
    )


@pytest.mark.parametrize("D", [1, 4, 7])
@pytest.mark.parametrize("sigma_eta2", [0.05, 1.3])
@pytest.mark.parametrize("sigma_beta2", [0.5, 2.0])
def test_elbo_equals_numpy_closed_form(D: int, sigma_eta2: float, sigma_beta2: float) -> None:
    rng = np.random.default_rng(D)
    N = 37
    phi = rng.normal(size=(N, D))
    r = rng.normal(size=N)
    mu, L = _random_head(D, seed=D + 10)
    got = elbo(
        torch.tensor(phi),
        torch.tensor(r),
        mu,
        L,
        torch.tensor(math.log(sigma_eta2), dtype=torch.float64),
        sigma_beta2,
    )
    Sigma = (L @ L.T).numpy()
    want = _numpy_elbo_eq11(phi, r, mu.numpy(), Sigma, sigma_eta2, sigma_beta2) / N
    assert got.item() == pytest.approx(want, rel=1e-10, abs=1e-10)


def test_elbo_kl_scaling_uses_n_k() -> None:
    """With n_k != B the likelihood terms are batch means and the KL is divided by n_k."""
    rng = np.random.default_rng(0)
    phi, r = rng.normal(size=(20, 3)), rng.normal(size=20)
    mu, L = _random_head(3, seed=1)
    ls = torch.tensor(math.log(0.7), dtype=torch.float64)
    Sigma = (L @ L.T).numpy()
    full = _numpy_elbo_eq11(phi, r, mu.numpy(), Sigma, 0.7, 1.5)
    kl = 0.5 * (
        np.trace(Sigma) / 1.5
        + mu.numpy() @ mu.numpy() / 1.5
        - 3
        - np.linalg.slogdet(Sigma)[1]
        + 3 * np.log(1.5)
    )
    want = (full + kl) / 20 - kl / 500
    got = elbo(torch.tensor(phi), torch.tensor(r), mu, L, ls, 1.5, n_k=500)
    assert got.item() == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("what", ["mu", "L_diag", "L_offdiag", "both"])
@pytest.mark.parametrize("scale", [1e-3, 1e-1])
def test_elbo_is_maximized_at_conjugate_posterior(what: str, scale: float) -> None:
    phi, r, k, _ = _linear_data(1, N=200, D=5)
    phi, r = phi[k == 0].astype(np.float64), r[k == 0]
    mu_star, Sigma_star = conjugate_posterior(phi, r, 1.0, 0.09)
    L_star = np.linalg.cholesky(Sigma_star)
    ls = torch.tensor(math.log(0.09), dtype=torch.float64)

    def value(mu, L):
        return elbo(torch.tensor(phi), torch.tensor(r), torch.tensor(mu), torch.tensor(L), ls, 1.0).item()

    best = value(mu_star, L_star)
    rng = np.random.default_rng(2)
    for _ in range(5):
        mu, L = mu_star.copy(), L_star.copy()
        if what in ("mu", "both"):
            mu = mu + scale * rng.normal(size=mu.shape)
        if what in ("L_diag", "both"):
            L = L * np.exp(np.diag(scale * rng.normal(size=5)))
        if what == "L_offdiag":
            L = L + np.tril(scale * np.abs(np.diag(L_star)).mean() * rng.normal(size=(5, 5)), -1)
        assert value(mu, L) < best


def test_gradient_at_conjugate_posterior_vanishes() -> None:
    phi, r, k, _ = _linear_data(2, N=200, D=4)
    phi, r = phi[k == 1].astype(np.float64), r[k == 1]
    mu_star, Sigma_star = conjugate_posterior(phi, r, 2.0, 0.2)
    mu = torch.tensor(mu_star, requires_grad=True)
    L = torch.tensor(np.linalg.cholesky(Sigma_star), requires_grad=True)
    value = elbo(
        torch.tensor(phi), torch.tensor(r), mu, L, torch.tensor(math.log(0.2), dtype=torch.float64), 2.0
    )
    value.backward()
    assert mu.grad.abs().max().item() < 1e-9
    assert torch.tril(L.grad).abs().max().item() < 1e-9


def _fixed_noise_params(**kw) -> VBLLParams:
    """Adam, full batch, long enough to reach the optimum (pass ``solver`` to override)."""
    base = dict(
        solver="adam",
        sigma_beta2=1.0,
        sigma_eta2_init=0.09,
        learn_noise=False,
        epochs=800,
        batch_size=500,
        lr=3e-2,
    )
    base.update(kw)
    return VBLLParams(**base)


@pytest.fixture(scope="module")
def fixed_noise_fit():
    phi, r, k, W = _linear_data(0)
    return phi, r, k, fit_vbll_heads(phi, r, k, _fixed_noise_params(), seed=0, standardization=RAW)


@pytest.mark.parametrize("head", [0, 1, 2])
def test_gradient_training_reaches_conjugate_posterior(fixed_noise_fit, head: int) -> None:
    phi, r, k, heads = fixed_noise_fit
    mu_star, Sigma_star = conjugate_posterior(phi[k == head], r[k == head], 1.0, 0.09)
    np.testing.assert_allclose(heads.mu[head], mu_star, atol=1e-3)
    assert np.abs(heads.Sigma[head] - Sigma_star).max() < 1e-2 * np.abs(Sigma_star).max()
    # The test is not trivial: the posterior covariance is not isotropic.
    assert np.diag(Sigma_star).max() / np.diag(Sigma_star).min() > 1.3
    np.testing.assert_allclose(heads.sigma_eta2, 0.09, rtol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_learned_noise_recovers_noise_variance(solver: str) -> None:
    phi, r, k, _ = _linear_data(3, N=1500, D=4, noise=0.5)
    p = _fixed_noise_params(learn_noise=True, sigma_eta2_init=1.0, epochs=600, batch_size=1500, solver=solver)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=RAW)
    np.testing.assert_allclose(heads.sigma_eta2, 0.25, rtol=0.15)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("rewards", ["per_head", "none"])
def test_each_head_sees_only_its_own_expert(rewards: str, solver: str) -> None:
    phi, r, k, _ = _linear_data(4, N=300, D=4)
    p = _fixed_noise_params(epochs=30, batch_size=64, solver=solver)
    standardization = StandardizationParams(rewards=rewards, features=False)
    r_other = r.copy()
    r_other[k == 2] = r_other[k == 2] * 3.0 - 7.0
    a = fit_vbll_heads(phi, r, k, p, seed=5, standardization=standardization)
    b = fit_vbll_heads(phi, r_other, k, p, seed=5, standardization=standardization)
    for head in (0, 1):
        np.testing.assert_array_equal(a.mu[head], b.mu[head])
        np.testing.assert_array_equal(a.Sigma[head], b.Sigma[head])
    mean_a, std_a = predict(a, phi[:5])
    mean_b, std_b = predict(b, phi[:5])
    np.testing.assert_array_equal(mean_a[:, :2], mean_b[:, :2])
    assert np.abs(mean_a[:, 2] - mean_b[:, 2]).max() > 1.0


@pytest.mark.parametrize("solver", SOLVERS)
def test_shared_heads_see_other_experts_only_through_the_shared_mean_and_scale(solver: str) -> None:
    """Permuting expert 2's rewards among its own samples keeps the shared mean and std: heads 0 and 1
    are unchanged (up to float summation order), head 2 is not."""
    phi, r, k, _ = _linear_data(4, N=300, D=4)
    p = _fixed_noise_params(epochs=30, batch_size=64, solver=solver)
    r_other = r.copy()
    r_other[k == 2] = np.random.default_rng(0).permutation(r[k == 2])
    a = fit_vbll_heads(phi, r, k, p, seed=5, standardization=SHARED)
    b = fit_vbll_heads(phi, r_other, k, p, seed=5, standardization=SHARED)
    assert a.standardizer.shared and b.standardizer.shared
    np.testing.assert_allclose(a.standardizer.r_mean, b.standardizer.r_mean, rtol=1e-12)
    np.testing.assert_allclose(a.mu[:2], b.mu[:2], atol=1e-5)
    np.testing.assert_allclose(a.Sigma[:2], b.Sigma[:2], atol=1e-6)
    assert np.abs(a.mu[2] - b.mu[2]).max() > 0.1


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("rewards", ["per_head", "shared"])
def test_predictions_are_in_original_reward_units(rewards: str, solver: str) -> None:
    phi, r, k, W = _linear_data(5, N=900, D=4, noise=0.2, offset=-15.0)
    p = VBLLParams(solver=solver, epochs=150, batch_size=128, lr=1e-2)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=StandardizationParams(rewards=rewards))
    probe = phi[:50]
    mean, std = predict(heads, probe)
    truth = -15.0 + probe @ W.T
    # Eq. (9) has no intercept: per-head centring leaves a bias (global - head feature mean) . W_k,
    # of order |W_k| / sqrt(N_k) ~ 0.2 here; a unit or scale error would be off by nats.
    np.testing.assert_allclose(mean, truth, atol=0.3)
    # The noise std is 0.2 nats; the intercept bias above inflates sigma_eta a little.
    assert ((std > 0.18) & (std < 0.32)).all(), std.min(0)


def test_predictive_variance_grows_away_from_training_data() -> None:
    rng = np.random.default_rng(6)
    N, D = 600, 5
    phi = np.zeros((N, D), dtype=np.float32)
    phi[:, :3] = rng.normal(size=(N, 3))
    phi[:, 3:] = 0.05 * rng.normal(size=(N, 2))
    k = rng.integers(0, 3, N)
    r = -12.0 + phi[:, 0] - phi[:, 1] + 0.1 * rng.normal(size=N)
    heads = fit_vbll_heads(phi, r, k, VBLLParams(epochs=100, batch_size=128), seed=0, standardization=SHARED)
    near = phi[:20]
    stds = []
    for dist in (0.0, 0.5, 2.0, 8.0):
        far = near.copy()
        far[:, 3] += dist
        stds.append(predict(heads, far)[1].mean(0))
    stds = np.array(stds)
    assert (np.diff(stds, axis=0) > 0).all()
    assert (stds[-1] > 5 * stds[0]).all()


def test_predict_matches_eq_14_15_by_hand() -> None:
    rng = np.random.default_rng(7)
    K, D = 3, 4
    A = rng.normal(size=(K, D, D))
    Sigma = (A @ A.transpose(0, 2, 1) / D).astype(np.float32)
    std = Standardizer(
        rng.normal(size=D).astype(np.float32),
        rng.uniform(0.5, 2, D).astype(np.float32),
        rng.normal(size=K) - 15,
        rng.uniform(0.5, 3, K),
    )
    heads = VBLLHeads(
        rng.normal(size=(K, D)).astype(np.float32), Sigma, np.array([0.1, 0.5, 1.0], np.float32), std
    )
    phi = rng.normal(size=(6, D)).astype(np.float32)
    mean, sd = predict(heads, phi)
    for b in range(6):
        x = (phi[b].astype(np.float64) - std.phi_mean) / std.phi_scale
        for j in range(K):
            m = std.r_mean[j] + std.r_scale[j] * x @ heads.mu[j]
            v = std.r_scale[j] ** 2 * (x @ Sigma[j] @ x + heads.sigma_eta2[j])
            assert mean[b, j] == pytest.approx(m, rel=1e-5)
            assert sd[b, j] == pytest.approx(np.sqrt(v), rel=1e-5)


@pytest.mark.filterwarnings(
    "ignore:divide by zero:RuntimeWarning"
)  # vbll draws its unused noise init with log(0)
@pytest.mark.parametrize("seed", [0, 1])
def test_loss_and_predictive_agree_with_vbll_package_at_same_parameters(seed: int) -> None:
    """A `vbll.Regression` layer is one of our heads. Mapping, read from vbll/layers/regression.py (0.4.9):

    ``Regression(D, 1, regularization_weight=1/N_k, parameterization='dense', prior_scale=sigma_beta2 * D,
    wishart_scale=0, dof=-2)``. Its prior covariance is ``prior_scale / in_features`` I, hence
    prior_scale = sigma_beta^2 D. Its train loss is
    ``-(mean_n [log N(y_n; W_mean phi_n, s^2) - phi_n^T Sigma phi_n / (2 s^2)] + w (wishart - KL'))``
    with w the regularization weight (1 / N_k), ``s = exp(noise_logdiag)`` the noise *std*, and KL' the
    Gaussian KL without its ``-D/2`` constant. dof = -2 makes its Wishart exponent (dof + 2) / 2 zero and
    wishart_scale = 0 removes the trace part, so the Wishart term is 0. Hence
    loss_vbll = -ELBO_ours + D / (2 N_k). Its covariance is ``L L^T`` with
    ``L = tril(W_offdiag, -1) + diag(exp(W_logdiag))``, as ours.
    """
    phi, r, k, _ = _linear_data(seed, N=300, D=5)
    phi, r = phi[k == 0], r[k == 0]
    N_k, D = phi.shape
    sigma_beta2, sigma_eta2 = 1.7, 0.3
    gen = torch.Generator().manual_seed(seed)
    mu = torch.randn(D, generator=gen)
    L_offdiag = 0.2 * torch.randn(D, D, generator=gen)
    L_logdiag = 0.3 * torch.randn(D, generator=gen) - 1.0
    layer = vbll.Regression(
        D, 1, 1.0 / N_k, parameterization="dense", prior_scale=sigma_beta2 * D, wishart_scale=0.0, dof=-2.0
    )
    with torch.no_grad():
        layer.W_mean.copy_(mu[None])
        layer.W_offdiag.copy_(L_offdiag[None])
        layer.W_logdiag.copy_(L_logdiag[None])
        layer.noise_logdiag.fill_(0.5 * math.log(sigma_eta2))
    x, y = torch.as_tensor(phi), torch.as_tensor(r, dtype=torch.float32)
    out = layer(x)
    theirs = out.train_loss_fn(y[:, None])
    L = cholesky_factor(L_offdiag, L_logdiag)
    ours = -elbo(x, y, mu, L, torch.tensor(math.log(sigma_eta2)), sigma_beta2)
    assert theirs.item() == pytest.approx(ours.item() + D / (2 * N_k), rel=1e-5)
    # The same through eq. (12) with a single head.
    ours12 = vbll_loss(
        x,
        y,
        torch.zeros(N_k, dtype=torch.int64),
        mu[None],
        L[None],
        torch.tensor([math.log(sigma_eta2)]),
        sigma_beta2,
        [N_k],
    )
    assert ours12.item() == pytest.approx(ours.item(), rel=1e-6)
    heads = VBLLHeads(
        mu[None].numpy(),
        (L @ L.T)[None].detach().numpy(),
        np.array([sigma_eta2], np.float32),
        Standardizer(np.zeros(D, np.float32), np.ones(D, np.float32), np.zeros(1), np.ones(1)),
    )
    mean, std = predict(heads, phi)
    np.testing.assert_allclose(mean[:, 0], out.predictive.mean[:, 0].detach().numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(std[:, 0] ** 2, out.predictive.variance[:, 0].detach().numpy(), rtol=1e-4)


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")
def test_trained_heads_agree_with_trained_vbll_package_layer() -> None:
    """Train a `vbll.Regression` layer (mapping as above, noise frozen at sigma_eta^2) with the optimizer,
    schedule and start point of ``fit_vbll_heads`` on head 0's samples; compare predictives."""
    phi, r, k, _ = _linear_data(8, N=500, D=5)
    p = _fixed_noise_params(epochs=800)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=RAW)
    x, y = torch.as_tensor(phi[k == 0]), torch.as_tensor(r[k == 0], dtype=torch.float32)
    N_k, D = x.shape
    layer = vbll.Regression(
        D, 1, 1.0 / N_k, parameterization="dense", prior_scale=D * 1.0, wishart_scale=0.0, dof=-2.0
    )
    s0 = 1.0 / (N_k * (x.double() ** 2).sum(1).mean().item() / (D * 0.09) + 1.0)
    with torch.no_grad():
        layer.W_mean.zero_()
        layer.W_offdiag.zero_()
        layer.W_logdiag.fill_(0.5 * math.log(s0))
        layer.noise_logdiag.fill_(0.5 * math.log(0.09))
    layer.noise_logdiag.requires_grad_(False)
    opt = torch.optim.Adam(
        [layer.W_mean, layer.W_offdiag, layer.W_logdiag], lr=p.lr, betas=(0.9, p.adam_beta2)
    )
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=p.epochs)
    for _ in range(p.epochs):
        loss = layer(x).train_loss_fn(y[:, None])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    probe = np.concatenate([phi[:10], 3.0 * phi[10:20]])
    mean, std = predict(heads, probe)
    with torch.no_grad():
        pred = layer.predictive(torch.as_tensor(probe))
    np.testing.assert_allclose(mean[:, 0], pred.mean[:, 0].numpy(), atol=2e-3)
    np.testing.assert_allclose(std[:, 0] ** 2, pred.variance[:, 0].numpy(), rtol=1e-3)


def test_state_dict_round_trip_is_exact(fixed_noise_fit) -> None:
    phi, _, _, heads = fixed_noise_fit
    state = heads.state_dict()
    assert all(isinstance(t, torch.Tensor) for t in state.values())
    back = VBLLHeads.from_state(json.loads(json.dumps(heads.config())), state)
    for name in ("mu", "Sigma", "sigma_eta2"):
        np.testing.assert_array_equal(getattr(back, name), getattr(heads, name))
    np.testing.assert_array_equal(predict(back, phi[:7])[0], predict(heads, phi[:7])[0])
    np.testing.assert_array_equal(predict(back, phi[:7])[1], predict(heads, phi[:7])[1])


def test_adam_fit_is_seed_deterministic_and_does_not_mutate_inputs() -> None:
    phi, r, k, _ = _linear_data(9, N=200, D=4)
    copies = (phi.copy(), r.copy(), k.copy())
    p = VBLLParams(solver="adam", epochs=5, batch_size=32)
    a = fit_vbll_heads(phi, r, k, p, seed=11, standardization=SHARED)
    b = fit_vbll_heads(phi, r, k, p, seed=11, standardization=SHARED)
    c = fit_vbll_heads(phi, r, k, p, seed=12, standardization=SHARED)
    np.testing.assert_array_equal(a.mu, b.mu)
    assert not np.array_equal(a.mu, c.mu)
    for original, copy in zip((phi, r, k), copies, strict=True):
        np.testing.assert_array_equal(original, copy)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize(
    "mutate, error",
    [
        (lambda phi, r, k: (phi[:, :, None], r, k), ValueError),
        (lambda phi, r, k: (phi, r[:-1], k), ValueError),
        (lambda phi, r, k: (phi, r, k + 1), ValueError),
        (lambda phi, r, k: (phi, r, np.where(k == 1, 0, k)), ValueError),
        (lambda phi, r, k: (phi, np.where(k == 0, np.nan, r), k), ValueError),
        (lambda phi, r, k: (phi, r, k.astype(float)), TypeError),
    ],
)
def test_fit_rejects_bad_inputs(mutate, error, solver: str) -> None:
    phi, r, k, _ = _linear_data(10, N=60, D=3)
    with pytest.raises(error):
        fit_vbll_heads(
            *mutate(phi, r, k), VBLLParams(solver=solver, epochs=1), seed=0, standardization=SHARED
        )


def test_predict_rejects_wrong_feature_dimension(fixed_noise_fit) -> None:
    with pytest.raises(ValueError, match="phi must be"):
        predict(fixed_noise_fit[3], np.zeros((2, 5), np.float32))


def test_golden_loss_grad_norm_and_fit() -> None:
    golden = json.loads((GOLDEN_DIR / "vbll_golden.json").read_text())
    now = _golden_module().compute_golden()
    assert now["loss"] == pytest.approx(golden["loss"], rel=1e-5)
    assert now["grad_norm"] == pytest.approx(golden["grad_norm"], rel=1e-5)
    np.testing.assert_allclose(now["fit_mean"], golden["fit_mean"], rtol=1e-5)
    np.testing.assert_allclose(now["fit_std"], golden["fit_std"], rtol=1e-5)


def test_conjugate_posterior_computes_in_float64_and_names_bad_shapes() -> None:
    rng = np.random.default_rng(3)
    phi32 = rng.normal(size=(40, 5)).astype(np.float32)
    r32 = rng.normal(size=40).astype(np.float32)
    mu, Sigma = conjugate_posterior(phi32, r32, 2.0, 0.3)
    mu64, Sigma64 = conjugate_posterior(phi32.astype(np.float64), r32.astype(np.float64), 2.0, 0.3)
    assert mu.dtype == Sigma.dtype == np.float64
    np.testing.assert_array_equal(mu, mu64)
    np.testing.assert_array_equal(Sigma, Sigma64)
    for phi, r in ((np.ones(5), np.ones(5)), (np.ones((5, 3)), np.ones(4))):
        with pytest.raises(ValueError, match=r"^need phi \(N, D\) and r \(N,\), got "):
            conjugate_posterior(phi, r, 2.0, 0.3)


def test_config_names_the_shapes_and_from_state_refuses_another_expert_count(fixed_noise_fit) -> None:
    _, _, _, heads = fixed_noise_fit
    assert heads.config() == {"name": heads.name, "d": heads.d, "n_experts": heads.n_experts}
    wrong = {**heads.config(), "n_experts": heads.n_experts + 1}
    with pytest.raises(ValueError, match=r"^state dict shapes .* do not match config "):
        VBLLHeads.from_state(wrong, heads.state_dict())


def test_training_evaluates_eq_12_in_float32(monkeypatch) -> None:
    """Heads train in float32 (features, rewards and parameters): a float64 reward tensor would promote the
    loss to float64 and move the fit at float32 rounding, below what the golden and `vbll` tolerances see."""
    import components.selectors.vbll as module

    seen = []

    def spy(phi, r, k, mu, L, log_sigma_eta2, sigma_beta2, n_per_head):
        seen.append((phi.dtype, r.dtype, mu.dtype, L.dtype, log_sigma_eta2.dtype))
        return vbll_loss(phi, r, k, mu, L, log_sigma_eta2, sigma_beta2, n_per_head)

    monkeypatch.setattr(module, "vbll_loss", spy)
    phi, r, k, _ = _linear_data(4, N=60, D=3)
    p = VBLLParams(solver="adam", epochs=1, batch_size=30)
    fit_vbll_heads(phi, r, k, p, seed=0, standardization=SHARED)
    assert seen and set(seen) == {(torch.float32,) * 5}


def test_scores_are_the_eq_14_15_prediction(fixed_noise_fit) -> None:
    phi, _, _, heads = fixed_noise_fit
    mean, std = heads.scores(phi[:5])
    want_mean, want_std = predict(heads, phi[:5])
    np.testing.assert_array_equal(mean, want_mean)
    np.testing.assert_array_equal(std, want_std)


@pytest.mark.parametrize("sigma_beta2", [0.25, 4.0])
def test_a_vanishing_step_returns_the_isotropic_conjugate_start(sigma_beta2: float) -> None:
    """lr = 1e-12: Adam moves each parameter by about 1e-12, so the heads are the initialization, mu = 0 and
    Sigma_k = s_k I with 1 / s_k = N_k E|phi|^2 / (D sigma_eta2_init) + 1 / sigma_beta2 over each head's
    standardized features, and sigma_eta^2 = sigma_eta2_init. Unequal head sizes and sigma_beta2 != 1
    (where 1 / sigma_beta2 and sigma_beta2 differ)."""
    rng = np.random.default_rng(21)
    N, D = 600, 3
    phi = (rng.normal(size=(N, D)) * [1.0, 2.0, 0.5] + 3.0).astype(np.float32)
    k = rng.choice(3, size=N, p=[0.5, 0.3, 0.2])
    r = rng.normal(size=N) - 10.0
    p = VBLLParams(
        solver="adam", lr=1e-12, epochs=1, batch_size=64, sigma_beta2=sigma_beta2, sigma_eta2_init=0.3
    )
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=SHARED)
    phi_s = Standardizer.from_params(phi, r, k, 3, SHARED).features(phi).astype(np.float64)
    for j in range(3):
        rows = phi_s[k == j]
        s = 1.0 / (len(rows) * (rows**2).sum(1).mean() / (D * 0.3) + 1.0 / sigma_beta2)
        np.testing.assert_allclose(heads.Sigma[j], s * np.eye(D), rtol=1e-5, atol=1e-9)
    assert np.abs(heads.mu).max() < 1e-9
    np.testing.assert_allclose(heads.sigma_eta2, 0.3, rtol=1e-6)


def test_elbo_refuses_each_bad_shape_by_name() -> None:
    """Each shape is checked on its own (one wrong argument among right ones), with the shapes it got."""
    phi, r, mu, L, s2 = torch.zeros(5, 2), torch.zeros(5), torch.zeros(2), torch.eye(2), torch.tensor(0.0)
    need = r"^need phi \(B, D\), r \(B,\), mu \(D,\); got "
    for args, got in (
        ((torch.zeros(5), r, mu), r"\(5,\), \(5,\), \(2,\)$"),
        ((phi, torch.zeros(4), mu), r"\(5, 2\), \(4,\), \(2,\)$"),
        ((phi, r, torch.zeros(3)), r"\(5, 2\), \(5,\), \(3,\)$"),
    ):
        with pytest.raises(ValueError, match=need + got):
            elbo(*args, L, s2, 1.0)
    with pytest.raises(ValueError, match=r"^L must be \(D, D\) = \(2, 2\), got \(3, 3\)$"):
        elbo(phi, r, mu, torch.eye(3), s2, 1.0)
    with pytest.raises(ValueError, match=r"^n_k must be >= 1, got 0$"):
        elbo(phi, r, mu, L, s2, 1.0, n_k=0)
    # One sample in the whole training set is a valid head (n_k = 1 is the smallest).
    assert torch.isfinite(elbo(phi[:1], r[:1], mu, L, s2, 1.0, n_k=1))


def test_vbll_loss_refuses_each_bad_shape() -> None:
    B, K, D = 6, 3, 2
    phi, r, k = torch.zeros(B, D), torch.zeros(B), torch.arange(B) % K
    mu, L, s2, n = torch.zeros(K, D), torch.eye(D).repeat(K, 1, 1), torch.zeros(K), np.full(K, 2)
    message = r"^need k \(B,\), mu \(K, D\), L \(K, D, D\), log_sigma_eta2 \(K,\), n_per_head \(K,\)$"
    for bad in (
        (phi, r, k[:-1], mu, L, s2, 1.0, n),
        (phi, r, k, mu, L[:-1], s2, 1.0, n),
        (phi, r, k, mu, L, s2[:-1], 1.0, n),
        (phi, r, k, mu, L, s2, 1.0, n[:-1]),
    ):
        with pytest.raises(ValueError, match=message):
            vbll_loss(*bad)
    assert torch.isfinite(vbll_loss(phi, r, k, mu, L, s2, 1.0, n))


def test_heads_refuse_shapes_that_do_not_match() -> None:
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(30, 2)).astype(np.float32)
    r, k = rng.normal(size=30), np.arange(30) % 3
    std = Standardizer.fit(phi, r, k, 3, "shared", True)
    mu, Sigma, s2 = np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), np.ones(3)
    VBLLHeads(mu, Sigma, s2, std)  # consistent
    need = r"^need mu \(K, D\), Sigma \(K, D, D\), sigma_eta2 \(K,\); got mu \(3, 2\), "
    with pytest.raises(ValueError, match=need + r"Sigma \(2, 2, 2\), sigma_eta2 \(3,\)$"):
        VBLLHeads(mu, Sigma[:2], s2, std)
    with pytest.raises(ValueError, match=need + r"Sigma \(3, 2, 2\), sigma_eta2 \(2,\)$"):
        VBLLHeads(mu, Sigma, s2[:2], std)
    other_d = Standardizer.fit(np.zeros((30, 3), np.float32), r, k, 3, "shared", True)
    other_k = Standardizer.fit(phi, r, k % 2, 2, "shared", True)
    for wrong, shapes in (
        (other_d, r"phi_mean \(3,\), r_mean \(3,\)"),
        (other_k, r"phi_mean \(2,\), r_mean \(2,\)"),
    ):
        with pytest.raises(
            ValueError, match=r"^standardizer shapes do not match the heads \(D = 2, K = 3\): " + shapes + "$"
        ):
            VBLLHeads(mu, Sigma, s2, wrong)


def test_a_diverging_adam_fit_is_refused() -> None:
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(90, 3)).astype(np.float32)
    r, k = rng.normal(size=90), np.arange(90) % 3
    with pytest.raises(ValueError, match=r"^non-finite VBLL loss (nan|inf|-inf)$"):
        fit_vbll_heads(
            phi,
            r,
            k,
            VBLLParams(solver="adam", lr=1e12, epochs=20, batch_size=30),
            seed=0,
            standardization=SHARED,
        )


@pytest.mark.parametrize("solver", SOLVERS)
def test_fitted_heads_are_float32(solver: str) -> None:
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(90, 3)).astype(np.float32)
    r, k = rng.normal(size=90), np.arange(90) % 3
    p = VBLLParams(solver=solver, epochs=2, batch_size=30)
    heads = fit_vbll_heads(phi, r, k, p, seed=0, standardization=SHARED)
    assert heads.mu.dtype == heads.Sigma.dtype == heads.sigma_eta2.dtype == np.float32


@pytest.mark.parametrize("rewards", ["shared", "per_head"])
def test_epistemic_heads_keep_the_mean_and_drop_only_the_noise_term(rewards: str) -> None:
    phi, r, k, _ = _linear_data(1)
    standardization = StandardizationParams(rewards=rewards)
    heads = fit_vbll_heads(phi, r, k, VBLLParams(), seed=0, standardization=standardization)
    epistemic = heads.epistemic()
    mean, std = heads.scores(phi[:20])
    e_mean, e_std = epistemic.scores(phi[:20])
    np.testing.assert_array_equal(e_mean, mean)
    # eq. (15) in nats: var = r_scale^2 (phi_s^T Sigma phi_s + sigma_eta^2)
    noise = heads.standardizer.r_scale**2 * heads.sigma_eta2
    np.testing.assert_allclose(std**2 - e_std**2, np.broadcast_to(noise, std.shape), rtol=1e-4)
    assert (e_std > 0).all() and (e_std < std).all()
    assert (epistemic.mu is heads.mu) and (heads.sigma_eta2 > 0).all()
