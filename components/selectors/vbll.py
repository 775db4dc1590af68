"""Multi-head VBLL: model Eq. (9) `eq:vbll_model`, closed-form ELBO Eq. (11) `eq:elbo_explicit`,
loss Eq. (12) `eq:vbll_loss`, predictive Eq. (13)-(15).

One Bayesian linear head per expert k on frozen features (the paper's ref. brunzema2024bayesian;
Harrison et al. 2024, "Variational Bayesian Last Layers", https://arxiv.org/abs/2404.11599):

    r_n = phi_n^T beta_k + eta_n,   eta_n ~ N(0, sigma_eta,k^2),   beta_k ~ N(0, sigma_beta^2 I_D),

with variational posterior q(beta_k) = N(mu_k, Sigma_k), Sigma_k = L_k L_k^T (L_k lower triangular with a
positive diagonal, learned through its strict lower part and log-diagonal). Head k sees only the samples
of expert k.

Scaling of the bound. Eq. (11) as printed carries ``-1/2 log(2 pi sigma_eta^2)`` once; the expectation
of the sum of N_k Gaussian log-likelihoods carries it N_k times. We use the standard VBLL per-sample
scaling (Harrison et al. 2024; `vbll.Regression` with regularization weight 1/N_k): on a
mini-batch B_k of head k,

    ELBO_k = mean_{n in B_k} [ -1/2 log(2 pi s2) - (r_n - phi_n^T mu_k)^2 / (2 s2)
                               - phi_n^T Sigma_k phi_n / (2 s2) ]
             - KL(q(beta_k) || p(beta_k)) / N_k,        (s2 = sigma_eta,k^2)

an unbiased estimate of (eq. (11) with the log term counted per sample) / N_k, so it has the same
maximizer: for fixed sigma_eta,k^2 the conjugate Gaussian posterior (``conjugate_posterior``).

Solvers (``VBLLParams.solver``). The default, 'closed_form' (``closed_form_head``), maximizes each head's
full-data bound exactly: coordinate ascent between that conjugate posterior and the stationary
sigma_eta,k^2, in float64. It is the same objective as the mini-batch Adam fit ('adam', the paper-like
training, kept to check it), reached exactly and in seconds instead of minutes [R].

Units. # DEVIATION [P] eq:vbll_model: eq. (9) has no intercept and a zero-mean prior, so raw rewards
around -10..-20 nats would be shrunk towards 0 away from the data. The heads are fitted in the units of
the one ``Standardizer`` every reward selector shares (``base.py``, whose docstring gives the reasons):
by default one mean and std over all samples for every head ('shared') and features z-scored with the
statistics of all samples; the predictive is mapped back to nats. In shared units eq. (9)-(15) hold as
printed. Per-head centring ('per_head', DEVIATION [R]) and raw nats ('none') remain options.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch

from components.experts.experts import K
from components.selectors.base import Standardizer, check_features, check_training_data
from params.selectors import StandardizationParams, VBLLParams


def _expected_log_likelihood(
    phi: torch.Tensor, r: torch.Tensor, mu: torch.Tensor, log_sigma_eta2: torch.Tensor
) -> torch.Tensor:
    """Eq. (11) lines 1 and 3, per sample: mean_n [-1/2 log(2 pi s2) - (r_n - phi_n^T mu)^2 / (2 s2)]."""
    resid = r - phi @ mu
    return -0.5 * (math.log(2.0 * math.pi) + log_sigma_eta2) - 0.5 * (resid**2).mean() * torch.exp(
        -log_sigma_eta2
    )


def _trace_term(phi: torch.Tensor, L: torch.Tensor, log_sigma_eta2: torch.Tensor) -> torch.Tensor:
    """Eq. (11) line 4, per sample: mean_n phi_n^T Sigma phi_n / (2 s2); phi^T L L^T phi = |L^T phi|^2."""
    return 0.5 * ((phi @ L) ** 2).sum(-1).mean() * torch.exp(-log_sigma_eta2)


def _kl_term(mu: torch.Tensor, L: torch.Tensor, sigma_beta2: float) -> torch.Tensor:
    """Eq. (11) lines 2 and 5: KL(N(mu, L L^T) || N(0, sigma_beta2 I)).

    = 1/2 [ (Tr(Sigma) + mu^T mu) / sigma_beta2 - D - log(|Sigma| / sigma_beta2^D) ].
    """
    D = mu.shape[-1]
    trace_and_mean = ((L**2).sum() + (mu**2).sum()) / sigma_beta2
    logdet_ratio = 2.0 * torch.log(torch.abs(torch.diagonal(L))).sum() - D * math.log(sigma_beta2)
    return 0.5 * (trace_and_mean - D - logdet_ratio)


def elbo(
    phi: torch.Tensor,
    r: torch.Tensor,
    mu: torch.Tensor,
    L: torch.Tensor,
    log_sigma_eta2: torch.Tensor,
    sigma_beta2: float,
    n_k: int | None = None,
) -> torch.Tensor:
    """Eq. (11) `eq:elbo_explicit`, per-sample scaled: one head's ELBO on a batch of its own samples.

    Returns ``expected_log_likelihood - trace_term - kl_term / n_k`` (see the module docstring); times
    ``n_k`` on the head's full data set this is eq. (11) with its log term counted once per sample.

    Args:
        phi: (B, D) standardized features of head k's samples.
        r: (B,) standardized rewards.
        mu: (D,) posterior mean mu_N^k.
        L: (D, D) lower-triangular Cholesky factor of Sigma_N^k, positive diagonal.
        log_sigma_eta2: () log noise variance log sigma_eta,k^2.
        sigma_beta2: prior variance sigma_beta^2.
        n_k: N_k, samples of head k in the whole training set; defaults to B (full batch).

    Returns:
        () ELBO per sample, nats.
    """
    if phi.ndim != 2 or r.shape != (phi.shape[0],) or mu.shape != (phi.shape[1],):
        raise ValueError(
            f"need phi (B, D), r (B,), mu (D,); got {tuple(phi.shape)}, {tuple(r.shape)}, {tuple(mu.shape)}"
        )
    if L.shape != (phi.shape[1], phi.shape[1]):
        raise ValueError(f"L must be (D, D) = {(phi.shape[1],) * 2}, got {tuple(L.shape)}")
    n_k = phi.shape[0] if n_k is None else n_k
    if n_k < 1:
        raise ValueError(f"n_k must be >= 1, got {n_k}")
    expected_log_likelihood = _expected_log_likelihood(phi, r, mu, log_sigma_eta2)
    trace_term = _trace_term(phi, L, log_sigma_eta2)
    kl_term = _kl_term(mu, L, sigma_beta2)
    return expected_log_likelihood - trace_term - kl_term / n_k


def vbll_loss(
    phi: torch.Tensor,
    r: torch.Tensor,
    k: torch.Tensor,
    mu: torch.Tensor,
    L: torch.Tensor,
    log_sigma_eta2: torch.Tensor,
    sigma_beta2: float,
    n_per_head: torch.Tensor | np.ndarray,
) -> torch.Tensor:
    """Eq. (12) `eq:vbll_loss`: sum_k |B_k| / B * (-ELBO_k) on one mini-batch.

    Each ELBO_k is the per-sample scaled bound of ``elbo`` on the batch samples of expert k with
    ``n_k = n_per_head[k]``; a head absent from the batch contributes nothing.

    Args:
        phi: (B, D) standardized features.
        r: (B,) standardized rewards.
        k: (B,) int experts.
        mu: (K, D) posterior means.
        L: (K, D, D) Cholesky factors of the posterior covariances.
        log_sigma_eta2: (K,) log noise variances.
        sigma_beta2: prior variance.
        n_per_head: (K,) N_k over the whole training set.

    Returns:
        () loss, nats per sample.
    """
    B = phi.shape[0]
    K = mu.shape[0]
    if k.shape != (B,) or L.shape[0] != K or log_sigma_eta2.shape != (K,) or len(n_per_head) != K:
        raise ValueError("need k (B,), mu (K, D), L (K, D, D), log_sigma_eta2 (K,), n_per_head (K,)")
    loss = phi.new_zeros(())
    for j in range(K):
        in_head = k == j
        B_j = int(in_head.sum())
        if B_j == 0:
            continue
        elbo_j = elbo(
            phi[in_head], r[in_head], mu[j], L[j], log_sigma_eta2[j], sigma_beta2, int(n_per_head[j])
        )
        loss = loss + (B_j / B) * (-elbo_j)
    return loss


def cholesky_factor(L_offdiag: torch.Tensor, L_logdiag: torch.Tensor) -> torch.Tensor:
    """``L (..., D, D)``: strict lower part ``(..., D, D)`` plus ``diag(exp(log-diagonal (..., D)))``."""
    return torch.tril(L_offdiag, diagonal=-1) + torch.diag_embed(torch.exp(L_logdiag))


def gaussian_posterior(
    prior_mean: np.ndarray, prior_precision: np.ndarray, phi: np.ndarray, r: np.ndarray, sigma_eta2: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form Gaussian posterior of eq. (9)'s weights beta under a Gaussian prior N(m0, P0^-1).

    P = P0 + Phi^T Phi / sigma_eta2,  Sigma = P^-1,  mu = Sigma (P0 m0 + Phi^T r / sigma_eta2).

    The last layer is conjugate, so this is the whole Bayesian update: from the prior of eq. (9) it is the
    maximizer of eq. (11) (``conjugate_posterior``); from fitted heads it is online VBLL's round update.

    Args:
        prior_mean: (D,) m0.
        prior_precision: (D, D) P0, symmetric positive definite.
        phi: (N, D) features of one head's samples (N may be 0).
        r: (N,) rewards of those samples.
        sigma_eta2: noise variance.

    Returns:
        ``mu (D,)``, ``Sigma (D, D)``, float64.
    """
    phi = np.asarray(phi, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    m0 = np.asarray(prior_mean, dtype=np.float64)
    P0 = np.asarray(prior_precision, dtype=np.float64)
    D = m0.shape[0]
    if phi.ndim != 2 or phi.shape[1] != D or r.shape != (phi.shape[0],) or P0.shape != (D, D):
        raise ValueError(
            f"need prior mean (D,), precision (D, D), phi (N, D), r (N,); got {m0.shape}, {P0.shape}, "
            f"{phi.shape}, {r.shape}"
        )
    if not sigma_eta2 > 0:
        raise ValueError(f"sigma_eta2 must be > 0, got {sigma_eta2}")
    precision = P0 + phi.T @ phi / sigma_eta2
    Sigma = np.linalg.inv(precision)
    Sigma = 0.5 * (Sigma + Sigma.T)
    mu = np.linalg.solve(precision, P0 @ m0 + phi.T @ r / sigma_eta2)
    return mu, Sigma


def conjugate_posterior(
    phi: np.ndarray, r: np.ndarray, sigma_beta2: float, sigma_eta2: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form Gaussian posterior of eq. (9): the maximizer of eq. (11) for fixed sigma_eta^2.

    Sigma = (Phi^T Phi / sigma_eta2 + I / sigma_beta2)^-1,  mu = Sigma Phi^T r / sigma_eta2
    (``gaussian_posterior`` from the prior N(0, sigma_beta2 I)).

    Args:
        phi: (N, D) features of one head's samples.
        r: (N,) rewards of those samples.
        sigma_beta2: prior variance.
        sigma_eta2: noise variance.

    Returns:
        ``mu (D,)``, ``Sigma (D, D)``, float64.
    """
    phi = np.asarray(phi, dtype=np.float64)
    if phi.ndim != 2 or np.shape(r) != (phi.shape[0],):
        raise ValueError(f"need phi (N, D) and r (N,), got {phi.shape} and {np.shape(r)}")
    D = phi.shape[1]
    return gaussian_posterior(np.zeros(D), np.eye(D) / sigma_beta2, phi, r, sigma_eta2)


def rank_one_update(
    mu: np.ndarray, Sigma: np.ndarray, phi: np.ndarray, r: float, sigma_eta2: float
) -> tuple[np.ndarray, np.ndarray]:
    """``gaussian_posterior`` for one sample, in covariance form (Sherman-Morrison): O(D^2), no inverse.

    s = phi^T Sigma phi + sigma_eta2,  g = Sigma phi / s,
    mu' = mu + g (r - phi^T mu),  Sigma' = Sigma - s g g^T.

    Args:
        mu: (D,) prior mean.
        Sigma: (D, D) prior covariance.
        phi: (D,) the sample's features.
        r: its reward.
        sigma_eta2: noise variance.

    Returns:
        ``mu' (D,)``, ``Sigma' (D, D)``, float64.
    """
    mu = np.asarray(mu, dtype=np.float64)
    Sigma = np.asarray(Sigma, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != mu.shape or Sigma.shape != (*mu.shape, *mu.shape):
        raise ValueError(f"need mu (D,), Sigma (D, D), phi (D,); got {mu.shape}, {Sigma.shape}, {phi.shape}")
    Sigma_phi = Sigma @ phi
    s = float(phi @ Sigma_phi) + sigma_eta2
    g = Sigma_phi / s
    Sigma_new = Sigma - s * np.outer(g, g)
    return mu + g * (r - float(phi @ mu)), 0.5 * (Sigma_new + Sigma_new.T)


@dataclass(frozen=True)
class VBLLHeads:
    """K fitted VBLL heads, in standardized units, with the maps back to nats."""

    mu: np.ndarray
    """(K, D) posterior means mu_N^k (standardized units)."""
    Sigma: np.ndarray
    """(K, D, D) posterior covariances Sigma_N^k."""
    sigma_eta2: np.ndarray
    """(K,) noise variances sigma_eta,k^2 (standardized reward units)."""
    standardizer: Standardizer
    """Feature and reward standardization the heads were fitted in."""

    name: ClassVar[str] = "vbll"

    def __post_init__(self) -> None:
        K, D = self.mu.shape
        if self.Sigma.shape != (K, D, D) or self.sigma_eta2.shape != (K,):
            raise ValueError(
                f"need mu (K, D), Sigma (K, D, D), sigma_eta2 (K,); got mu {self.mu.shape}, "
                f"Sigma {self.Sigma.shape}, sigma_eta2 {self.sigma_eta2.shape}"
            )
        std = self.standardizer
        if std.phi_mean.shape != (D,) or std.r_mean.shape != (K,):
            raise ValueError(
                f"standardizer shapes do not match the heads (D = {D}, K = {K}): "
                f"phi_mean {std.phi_mean.shape}, r_mean {std.r_mean.shape}"
            )

    @property
    def n_experts(self) -> int:
        """K."""
        return self.mu.shape[0]

    @property
    def d(self) -> int:
        """Feature dimension D."""
        return self.mu.shape[1]

    @cached_property
    def _predict_matrix(self) -> np.ndarray:
        """(D, K + K*D) float32 ``[mu^T | F_1 | ... | F_K]``, F_k F_k^T = Sigma_k: one matmul per batch."""
        w, V = np.linalg.eigh(self.Sigma.astype(np.float64))
        F = V * np.sqrt(np.clip(w, 0.0, None))[:, None, :]
        K, D = self.mu.shape
        return np.concatenate([self.mu.T, F.transpose(1, 0, 2).reshape(D, K * D)], axis=1).astype(np.float32)

    def scores(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (14)-(15) for contexts ``phi (B, D)``: ``predict(self, phi)``."""
        return predict(self, phi)

    def epistemic(self) -> VBLLHeads:
        """These heads with sigma_eta,k^2 = 0, whose `scores` give eq. (15) without the noise term: the std of
        each head's mean alone, phi_s^T Sigma_k phi_s, in nats (ours, issue 23). Eq. (16)'s LCB on the
        predictive std penalizes the head whose rewards are noisiest, whatever is known of its mean; on this
        std it penalizes what the heads do not know (docs/experiments/c7_fp32_avx2.md, fourth session)."""
        return dataclasses.replace(self, sigma_eta2=np.zeros_like(self.sigma_eta2))

    def updated(self, phi: np.ndarray, r: np.ndarray, k: np.ndarray) -> VBLLHeads:
        """The heads after observing rewards ``r (N,)`` nats of experts ``k (N,)`` at features ``phi (N, D)``:
        each head's posterior is the prior for its own new samples (``gaussian_posterior``), in the units the
        heads were fitted in (the standardizer and sigma_eta,k^2 stay as fitted), in float64. N may be 0."""
        phi = check_features(phi, self.d)
        r = np.asarray(r, dtype=np.float64)
        k = np.asarray(k, dtype=np.int64)
        if (
            r.shape != (len(phi),)
            or k.shape != (len(phi),)
            or (len(k) and (k.min() < 0 or k.max() >= self.n_experts))
        ):
            raise ValueError(f"need r (N,), k (N,) in 0..{self.n_experts - 1} for phi (N, D) = {phi.shape}")
        if not (np.isfinite(phi).all() and np.isfinite(r).all()):
            raise ValueError("phi and r must be finite")
        phi_s = self.standardizer.features(phi)
        r_s = self.standardizer.rewards(r, k)
        mu, Sigma = self.mu.astype(np.float64).copy(), self.Sigma.astype(np.float64).copy()
        for j in np.unique(k):
            mine = k == j
            prior_precision = np.linalg.inv(Sigma[j])
            mu[j], Sigma[j] = gaussian_posterior(
                mu[j],
                0.5 * (prior_precision + prior_precision.T),
                phi_s[mine],
                r_s[mine],
                float(self.sigma_eta2[j]),
            )
        return VBLLHeads(
            mu.astype(self.mu.dtype), Sigma.astype(self.Sigma.dtype), self.sigma_eta2, self.standardizer
        )

    def config(self) -> dict[str, Any]:
        """Shapes only: everything else is in the state dict."""
        return {"name": self.name, "d": self.d, "n_experts": self.n_experts}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """mu, Sigma, sigma_eta2 and the standardizer's arrays."""
        state = {
            "mu": torch.from_numpy(self.mu.copy()),
            "Sigma": torch.from_numpy(self.Sigma.copy()),
            "sigma_eta2": torch.from_numpy(self.sigma_eta2.copy()),
        }
        state.update(self.standardizer.state_dict("std."))
        return state

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> VBLLHeads:
        """Rebuild from ``config()`` and ``state_dict()``."""
        heads = cls(
            state["mu"].numpy().copy(),
            state["Sigma"].numpy().copy(),
            state["sigma_eta2"].numpy().copy(),
            Standardizer.from_state_dict(state, "std."),
        )
        if heads.d != config["d"] or heads.n_experts != config["n_experts"]:
            raise ValueError(f"state dict shapes {heads.mu.shape} do not match config {config}")
        return heads


def predict(heads: VBLLHeads, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (13)-(15) `eq:predictive`: predictive mean and std of every head, in nats.

    mean_k = phi_s^T mu_k (eq. (14)), var_k = phi_s^T Sigma_k phi_s + sigma_eta,k^2 (eq. (15)), with phi_s the
    standardized features, then mapped back through the reward standardization.

    Args:
        heads: fitted heads.
        phi: (B, D) features.

    Returns:
        ``mean (B, K)`` nats, ``std (B, K)`` nats.
    """
    phi = check_features(phi, heads.d)
    K, D = heads.mu.shape
    phi_s = heads.standardizer.features(phi)
    out = phi_s @ heads._predict_matrix
    mean_s = out[:, :K].astype(np.float64)
    quad = (out[:, K:].reshape(-1, K, D).astype(np.float64) ** 2).sum(-1)
    std_s = np.sqrt(quad + heads.sigma_eta2)
    return heads.standardizer.to_reward_units(mean_s, std_s)


NOISE_FLOOR = 1e-6
"""Least sigma_eta^2 of the closed form, relative to the head's mean squared (standardized) reward [R]."""


def closed_form_head(
    phi: np.ndarray, r: np.ndarray, p: VBLLParams
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Eq. (11) `eq:elbo_explicit` maximized exactly for one head, by coordinate ascent in (q, sigma_eta^2).

    Each iteration takes two steps, neither of which can lower the bound (as in EM):

    1. q = N(mu, Sigma) = ``conjugate_posterior(phi, r, sigma_beta2, s2)``, the maximizer in q for fixed s2;
    2. s2 = mean_n [(r_n - phi_n^T mu)^2 + phi_n^T Sigma phi_n], the maximizer in s2 for fixed q (the KL
       term does not depend on s2).

    It stops when step 2 changes s2 by less than ``p.closed_form_tol`` (relative) or after
    ``p.closed_form_iterations`` iterations, and returns the conjugate posterior at the last s2, so the
    result after j iterations is (q*(s2_j), s2_j). With ``p.learn_noise`` False there are no iterations:
    the conjugate posterior at ``p.sigma_eta2_init``. When the features can interpolate the rewards
    (N <= D) the bound may grow as s2 -> 0; s2 then stops at ``NOISE_FLOOR`` times the mean squared reward.

    Args:
        phi: (N, D) standardized features of head k's samples.
        r: (N,) their standardized rewards.
        p: VBLL parameters (sigma_beta2, sigma_eta2_init, learn_noise and the closed-form fields).

    Returns:
        ``mu (D,)``, ``Sigma (D, D)`` float64, ``sigma_eta2``, and the iterations run.

    Raises:
        ValueError: if sigma_eta^2 becomes zero or non-finite.
    """
    phi = np.asarray(phi, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if phi.ndim != 2 or r.shape != (phi.shape[0],) or len(r) == 0:
        raise ValueError(f"need phi (N, D) and r (N,) with N >= 1, got {phi.shape} and {r.shape}")
    N = len(r)
    sigma_eta2 = p.sigma_eta2_init
    iterations = 0
    if p.learn_noise:
        # sum_n phi_n^T Sigma phi_n = <Phi^T Phi, Sigma>: one Gram matrix, not an (N, D) product per step.
        gram = phi.T @ phi
        # With N <= D the features can interpolate the rewards and the bound grows as s2 -> 0 (the update then
        # shrinks s2 towards 0, and rounding can take it below). s2 is held at a floor of 1e-6 of the mean
        # squared reward, where Adam would still be walking down [R]; all-zero rewards have no floor.
        floor = NOISE_FLOOR * float(np.mean(r**2))
        for iterations in range(1, p.closed_form_iterations + 1):
            mu, Sigma = conjugate_posterior(phi, r, p.sigma_beta2, sigma_eta2)
            new = (((r - phi @ mu) ** 2).sum() + (gram * Sigma).sum()) / N
            if not np.isfinite(new) or (new <= floor and floor <= 0.0):
                raise ValueError(f"closed-form sigma_eta^2 became {new} after {iterations} iterations")
            if new <= floor:  # interpolating: stop where the rewards are fitted to 1e-6 of their power
                sigma_eta2 = floor
                break
            converged = abs(new - sigma_eta2) <= p.closed_form_tol * sigma_eta2
            sigma_eta2 = float(new)
            if converged:
                break
    mu, Sigma = conjugate_posterior(phi, r, p.sigma_beta2, sigma_eta2)
    return mu, Sigma, sigma_eta2, iterations


def fit_vbll_heads(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: VBLLParams,
    seed: int,
    *,
    standardization: StandardizationParams,
    n_experts: int = K,
    device: str | torch.device = "cpu",
) -> VBLLHeads:
    """Fit the K heads on eq. (12) `eq:vbll_loss`, with eq. (11) per head, by ``p.solver``.

    'closed_form' maximizes each head's bound exactly (``closed_form_head``) in float64; 'adam' runs
    mini-batch Adam in float32 (``_fit_adam``). Either way head k sees only expert k's samples, in the
    units of the one ``Standardizer``, and the heads come back as float32.

    Args:
        phi: (N, D) frozen features.
        r: (N,) rewards of eq. (8), nats.
        k: (N,) experts in ``{0, ..., n_experts - 1}``.
        p: VBLL parameters.
        seed: mini-batch order seed (solver 'adam'; the closed form has no randomness).
        standardization: the reward and feature standardization shared by every selector.
        n_experts: K.
        device: torch device for training (solver 'adam'; the closed form runs in numpy).

    Returns:
        The fitted heads (CPU numpy arrays).

    Raises:
        ValueError: on bad inputs, a non-finite loss (Adam) or a non-finite noise variance (closed form).
    """
    phi, r, k = check_training_data(phi, r, k, n_experts)
    std = Standardizer.from_params(phi, r, k, n_experts, standardization)
    phi_s = std.features(phi)
    r_s = std.rewards(r, k)
    if p.solver == "adam":
        mu, Sigma, sigma_eta2 = _fit_adam(phi_s, r_s, k, p, seed, n_experts, device)
    else:
        fits = []
        for j in range(n_experts):
            try:
                fits.append(closed_form_head(phi_s[k == j], r_s[k == j], p))
            except ValueError as exc:
                raise ValueError(f"VBLL head {j}: {exc}") from exc
        mu = np.stack([f[0] for f in fits]).astype(np.float32)
        Sigma = np.stack([f[1] for f in fits]).astype(np.float32)
        sigma_eta2 = np.array([f[2] for f in fits], dtype=np.float32)
    return VBLLHeads(mu, Sigma, sigma_eta2, std)


def _fit_adam(
    phi_s: np.ndarray,
    r_s: np.ndarray,
    k: np.ndarray,
    p: VBLLParams,
    seed: int,
    n_experts: int,
    device: str | torch.device,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Adam on eq. (12) over mini-batches of the standardized ``phi_s (N, D)`` float32 and ``r_s (N,)``.

    Initialization is deterministic (mu = 0, Sigma isotropic, sigma_eta^2 = p.sigma_eta2_init);
    ``seed`` drives the mini-batch order. The learning rate is cosine-annealed to zero so the iterate
    settles at the optimum instead of oscillating around it [R].

    Returns:
        ``mu (K, D)``, ``Sigma (K, D, D)``, ``sigma_eta2 (K,)``, float32.
    """
    N, D = phi_s.shape
    K = n_experts
    phi_t = torch.as_tensor(phi_s, device=device)
    r_t = torch.as_tensor(r_s, dtype=torch.float32, device=device)
    k_t = torch.as_tensor(k, device=device)
    n_per_head = np.bincount(k, minlength=K)

    mu = torch.zeros(K, D, device=device, requires_grad=True)
    L_offdiag = torch.zeros(K, D, D, device=device, requires_grad=True)
    # The trace term's gradient in log L_ii decays like Sigma_ii on the way down from the prior, so
    # starting at the prior takes many Adam steps; start at the isotropic conjugate covariance instead,
    # s_k I with 1 / s_k = N_k E|phi|^2 / (D sigma_eta2_init) + 1 / sigma_beta2 [R].
    sq_norm = np.array([(phi_s[k == j].astype(np.float64) ** 2).sum(1).mean() for j in range(K)])
    s_k = 1.0 / (n_per_head * sq_norm / (D * p.sigma_eta2_init) + 1.0 / p.sigma_beta2)
    L_logdiag = torch.tensor(np.repeat(0.5 * np.log(s_k)[:, None], D, 1), dtype=torch.float32, device=device)
    L_logdiag.requires_grad_(True)
    log_sigma_eta2 = torch.full((K,), math.log(p.sigma_eta2_init), device=device, requires_grad=p.learn_noise)
    trained = [mu, L_offdiag, L_logdiag] + ([log_sigma_eta2] if p.learn_noise else [])
    opt = torch.optim.Adam(trained, lr=p.lr, betas=(0.9, p.adam_beta2))
    batch = min(p.batch_size, N)
    steps_per_epoch = math.ceil(N / batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=p.epochs * steps_per_epoch)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(p.epochs):
        order = torch.randperm(N, generator=gen).to(device)
        for start in range(0, N, batch):
            idx = order[start : start + batch]
            L = cholesky_factor(L_offdiag, L_logdiag)
            loss = vbll_loss(phi_t[idx], r_t[idx], k_t[idx], mu, L, log_sigma_eta2, p.sigma_beta2, n_per_head)
            if not torch.isfinite(loss):
                raise ValueError(f"non-finite VBLL loss {loss.item()}")
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    with torch.no_grad():
        L = cholesky_factor(L_offdiag, L_logdiag)
        return (
            mu.detach().cpu().numpy().copy(),
            (L @ L.transpose(-1, -2)).cpu().numpy(),
            torch.exp(log_sigma_eta2).detach().cpu().numpy().astype(np.float32),
        )
