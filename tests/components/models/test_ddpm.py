"""DDPM/DDIM math: schedule closed forms, eq. (5) and eq. (7) by hand, loss eq. (6), and the sampler relation.

The sampler cases use the exact noise predictor of a Gaussian data distribution N(m, s^2 I), for which
E[eps | a^(t)] = sqrt(1 - abar_t) (a^(t) - sqrt(abar_t) m) / (abar_t s^2 + 1 - abar_t). With it:
- DDPM (eq. (7), stochastic) and DDIM (eta = 0, all I_diff steps) both end at N(m, s^2): they agree in
  distribution, which is the relation the module docstring documents;
- DDIM's deterministic map a^(I) -> a^(0) equals the probability-flow transport
  m + s (a^(I) - sqrt(abar_I) m) / sqrt(abar_I s^2 + 1 - abar_I) within a tolerance that shrinks with steps;
- eq. (7) with z = 0 (the posterior-mean path) is a different map that over-contracts, so "DDPM without noise"
  must not be mistaken for DDIM.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from components.models.ddpm import (
    BETA_MAX,
    cosine_alpha_bar,
    ddim_sample,
    ddim_step,
    ddim_timesteps,
    ddpm_sample,
    diffusion_loss,
    make_schedule,
    q_sample,
    reverse_step,
)

torch.set_num_threads(1)

M_DATA, S_DATA = 0.4, 0.5


def _oracle_eps(sched):
    ab = sched.alpha_bar

    def eps(a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        abt = ab[t].to(a.dtype).reshape(-1, *([1] * (a.ndim - 1)))
        return (1 - abt).sqrt() * (a - abt.sqrt() * M_DATA) / (abt * S_DATA**2 + 1 - abt)

    return eps


@pytest.mark.parametrize("I_diff", [10, 100, 1000])
def test_cosine_schedule_matches_closed_form(I_diff: int) -> None:
    sched = make_schedule(I_diff, "cosine")
    s = 0.008
    f = [math.cos(((i / I_diff) + s) / (1 + s) * math.pi / 2) ** 2 for i in range(I_diff + 1)]
    ab_closed = np.array([f[i] / f[0] for i in range(1, I_diff + 1)])
    betas = np.minimum(1 - ab_closed / np.array([f[i] / f[0] for i in range(I_diff)]), BETA_MAX)
    np.testing.assert_allclose(sched.betas.numpy(), betas, rtol=1e-12, atol=1e-15)
    assert float(sched.betas[-1]) == BETA_MAX  # abar(I) = 0 forces the clip
    np.testing.assert_allclose(sched.alpha_bar[:-1].numpy(), ab_closed[:-1], rtol=1e-9)
    np.testing.assert_allclose(sched.alpha_bar.numpy(), np.cumprod(1 - betas), rtol=1e-12)
    assert float(sched.alpha_bar_prev[0]) == 1.0
    var = (1 - sched.alpha_bar_prev) / (1 - sched.alpha_bar) * sched.betas
    np.testing.assert_allclose(sched.posterior_var.numpy(), var.numpy(), rtol=1e-12)
    assert float(sched.posterior_var[0]) == 0.0


def test_linear_schedule_is_rescaled_ho() -> None:
    sched = make_schedule(100, "linear")
    np.testing.assert_allclose(sched.betas.numpy(), np.linspace(1e-3, 0.2, 100), rtol=1e-12)
    assert float(sched.alpha_bar[-1]) < 1e-3
    with pytest.raises(ValueError, match="schedule"):
        make_schedule(100, "quadratic")  # type: ignore[arg-type]


def test_q_sample_is_eq5() -> None:
    sched = make_schedule(50)
    g = torch.Generator().manual_seed(0)
    a0, eps = torch.randn(3, 4, 2, generator=g), torch.randn(3, 4, 2, generator=g)
    t = torch.tensor([0, 17, 49])
    out = q_sample(a0, t, eps, sched)
    for b in range(3):
        ab = float(np.prod(1 - sched.betas.numpy()[: int(t[b]) + 1]))
        torch.testing.assert_close(out[b], math.sqrt(ab) * a0[b] + math.sqrt(1 - ab) * eps[b])


@pytest.mark.parametrize("t", [0, 1, 30, 99])
def test_reverse_step_is_eq7_by_hand(t: int) -> None:
    sched = make_schedule(100)
    g = torch.Generator().manual_seed(t)
    a, eps_hat, z = (torch.randn(2, 16, 2, generator=g, dtype=torch.float64) for _ in range(3))
    betas = sched.betas.numpy()
    alpha_i = 1 - betas[t]
    ab_i = np.prod(1 - betas[: t + 1])
    ab_prev = np.prod(1 - betas[:t])  # empty product = 1 = abar_0
    sigma2 = (1 - ab_prev) / (1 - ab_i) * (1 - alpha_i)
    want = (a.numpy() - (1 - alpha_i) / np.sqrt(1 - ab_i) * eps_hat.numpy()) / np.sqrt(alpha_i)
    if t > 0:
        want = want + np.sqrt(sigma2) * z.numpy()
    np.testing.assert_allclose(reverse_step(a, eps_hat, t, sched, z).numpy(), want, rtol=1e-12, atol=1e-12)


def test_ddim_timesteps() -> None:
    assert ddim_timesteps(100, 100) == list(range(99, -1, -1))
    ts = ddim_timesteps(100, 10)
    assert (
        len(ts) == 10 and ts[0] == 99 and ts[-1] == 0 and all(a > b for a, b in zip(ts, ts[1:], strict=False))
    )
    assert ddim_timesteps(50, 1) == [49]
    with pytest.raises(ValueError, match="ddim steps"):
        ddim_timesteps(10, 11)


def test_ddim_step_with_true_noise_recovers_a0() -> None:
    sched = make_schedule(100)
    g = torch.Generator().manual_seed(0)
    a0, eps = (
        torch.randn(4, 8, 2, generator=g, dtype=torch.float64),
        torch.randn(4, 8, 2, generator=g, dtype=torch.float64),
    )
    at = q_sample(a0, torch.full((4,), 60), eps, sched)
    torch.testing.assert_close(ddim_step(at, eps, 60, None, sched), a0)
    torch.testing.assert_close(
        ddim_step(at, eps, 60, 20, sched), q_sample(a0, torch.full((4,), 20), eps, sched)
    )


def test_diffusion_loss_is_eq6_with_the_same_draws() -> None:
    sched = make_schedule(20)
    a0 = torch.randn(5, 8, 2, generator=torch.Generator().manual_seed(1))

    def model(a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return 0.5 * a + 0.01 * t.float()[:, None, None]

    loss = diffusion_loss(model, a0, sched, torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(3)
    t = torch.randint(0, 20, (5,), generator=g)
    eps = torch.randn(a0.shape, generator=g)
    want = ((eps - model(q_sample(a0, t, eps, sched), t)) ** 2).mean()
    torch.testing.assert_close(loss, want, rtol=0, atol=0)


def test_ddpm_and_full_ddim_reach_the_same_gaussian_endpoint() -> None:
    """I_diff = 1000 so that discretisation error is small (at I_diff = 100 DDPM's std is ~4% low)."""
    sched = make_schedule(1000)
    shape = (1000, 16, 2)
    ddpm = ddpm_sample(_oracle_eps(sched), shape, sched, torch.Generator().manual_seed(0))
    ddim = ddim_sample(_oracle_eps(sched), shape, sched, 1000, torch.Generator().manual_seed(1))
    for x in (ddpm, ddim):
        assert abs(float(x.mean()) - M_DATA) < 0.01
        assert abs(float(x.std()) - S_DATA) < 0.01
    assert abs(float(ddpm.std()) - float(ddim.std())) < 0.015


def test_ddim_is_the_probability_flow_transport_and_converges() -> None:
    sched = make_schedule(1000)
    g = torch.Generator().manual_seed(0)
    x_T = torch.randn(64, 16, 2, generator=g).double()  # the samplers draw float32 start noise
    ab_T = float(sched.alpha_bar[-1])
    transport = M_DATA + S_DATA * (x_T - math.sqrt(ab_T) * M_DATA) / math.sqrt(ab_T * S_DATA**2 + 1 - ab_T)

    def endpoint(n_steps: int) -> torch.Tensor:
        gen = torch.Generator().manual_seed(0)  # the same start noise x_T as above
        return ddim_sample(_oracle_eps(sched), tuple(x_T.shape), sched, n_steps, gen).double()

    err_full = float((endpoint(1000) - transport).abs().max())
    err_10 = float((endpoint(10) - transport).abs().max())
    assert err_full < 5e-3
    assert err_full < 0.2 * err_10


def test_posterior_mean_path_is_not_ddim() -> None:
    """Eq. (7) with z = 0 shrinks the spread well below s; DDIM keeps it."""
    sched = make_schedule(100)
    eps = _oracle_eps(sched)
    a = torch.randn(2000, 16, 2, generator=torch.Generator().manual_seed(0))
    ddim = a.clone()
    ts = ddim_timesteps(100, 100)
    for j, t in enumerate(ts):
        t_vec = torch.full((a.shape[0],), t)
        a = reverse_step(a, eps(a, t_vec), t, sched, None)
        ddim = ddim_step(ddim, eps(ddim, t_vec), t, ts[j + 1] if j + 1 < len(ts) else None, sched)
    assert abs(float(ddim.std()) - S_DATA) < 0.02
    assert float(a.std()) < 0.5 * S_DATA


@pytest.mark.parametrize("t", [1, 10, 19])
def test_clipped_reverse_step_is_eq7_inside_the_box_and_clamps_outside(t: int) -> None:
    sched = make_schedule(20)
    g = torch.Generator().manual_seed(t)
    a0 = 0.5 * torch.rand(3, 8, 2, generator=g, dtype=torch.float64) - 0.25
    eps, z = (
        torch.randn(3, 8, 2, generator=g, dtype=torch.float64),
        torch.randn(3, 8, 2, generator=g, dtype=torch.float64),
    )
    a_t = q_sample(a0, torch.full((3,), t), eps, sched)
    # a0_hat = a0 lies inside [-1, 1]: the posterior-mean form equals eq. (7)
    torch.testing.assert_close(
        reverse_step(a_t, eps, t, sched, z, clip=True), reverse_step(a_t, eps, t, sched, z)
    )
    torch.testing.assert_close(
        ddim_step(a_t, eps, t, t - 1, sched, clip=True), ddim_step(a_t, eps, t, t - 1, sched)
    )
    # a0_hat far outside: the clipped step is the posterior mean of the clamped a0_hat, by hand
    far = a0 + 5.0
    a_far = q_sample(far, torch.full((3,), t), eps, sched)
    b = sched.betas.numpy()
    ab, ab_prev, alpha = np.prod(1 - b[: t + 1]), np.prod(1 - b[:t]), 1 - b[t]
    mean = (
        np.sqrt(ab_prev) * b[t] / (1 - ab) * np.clip(far.numpy(), -1, 1)
        + np.sqrt(alpha) * (1 - ab_prev) / (1 - ab) * a_far.numpy()
    )
    want = mean + np.sqrt((1 - ab_prev) / (1 - ab) * b[t]) * z.numpy()
    np.testing.assert_allclose(reverse_step(a_far, eps, t, sched, z, clip=True).numpy(), want, rtol=1e-10)
    assert float(ddim_step(a_far, eps, t, None, sched, clip=True).abs().max()) <= 1.0
    # The clipped DDIM step to a real t' < t: eps_hat recomputed from the clamped a0_hat, then the DDIM map
    a0_c = np.clip(((a_far - math.sqrt(1 - ab) * eps) / math.sqrt(ab)).numpy(), -1, 1)
    eps_c = (a_far.numpy() - np.sqrt(ab) * a0_c) / np.sqrt(1 - ab)
    for t_prev in sorted({t - 1, t // 2, 0}):
        ab_t_prev = np.prod(1 - b[: t_prev + 1])
        want_ddim = np.sqrt(ab_t_prev) * a0_c + np.sqrt(1 - ab_t_prev) * eps_c
        got = ddim_step(a_far, eps, t, t_prev, sched, clip=True)
        np.testing.assert_allclose(got.numpy(), want_ddim, rtol=1e-10, atol=1e-12)
        assert float((got - ddim_step(a_far, eps, t, t_prev, sched)).abs().max()) > 0.1  # the clip acts


def test_cosine_alpha_bar_is_the_closed_form_for_integer_steps() -> None:
    """abar(t) = f(t) / f(0) in float64, also for an integer t (abar(0) = 1 exactly)."""
    t = torch.arange(0, 11)
    got = cosine_alpha_bar(t, 10)
    assert got.dtype == torch.float64
    s = 0.008
    f = [math.cos(((i / 10) + s) / (1 + s) * math.pi / 2) ** 2 for i in range(11)]
    np.testing.assert_allclose(got.numpy(), np.array(f) / f[0], rtol=1e-13, atol=1e-16)
    assert float(got[0]) == 1.0


def test_two_steps_are_the_shortest_chain() -> None:
    sched = make_schedule(2)
    assert sched.I_diff == 2 and float(sched.alpha_bar_prev[0]) == 1.0
    with pytest.raises(ValueError, match=r"^I_diff must be >= 2, got 1$"):
        make_schedule(1)


def test_diffusion_loss_draws_noise_in_the_actions_dtype() -> None:
    sched = make_schedule(20)
    a0 = torch.randn(5, 8, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)

    def model(a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return 0.5 * a

    loss = diffusion_loss(model, a0, sched, torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(3)
    t = torch.randint(0, 20, (5,), generator=g)
    eps = torch.randn(a0.shape, generator=g, dtype=torch.float64)
    assert loss.dtype == torch.float64
    torch.testing.assert_close(
        loss, ((eps - model(q_sample(a0, t, eps, sched), t)) ** 2).mean(), rtol=0, atol=0
    )


def test_clipping_clamps_from_below_too() -> None:
    sched = make_schedule(20)
    g = torch.Generator().manual_seed(4)
    a0 = -5.0 + 0.1 * torch.randn(2, 4, 2, generator=g, dtype=torch.float64)
    eps = torch.randn(2, 4, 2, generator=g, dtype=torch.float64)
    t = 7
    a_t = q_sample(a0, torch.full((2,), t), eps, sched)
    torch.testing.assert_close(ddim_step(a_t, eps, t, None, sched, clip=True), torch.full_like(a0, -1.0))
    b = sched.betas.numpy()
    ab, ab_prev, alpha = np.prod(1 - b[: t + 1]), np.prod(1 - b[:t]), 1 - b[t]
    want = np.sqrt(ab_prev) * b[t] / (1 - ab) * -1.0 + np.sqrt(alpha) * (1 - ab_prev) / (1 - ab) * a_t.numpy()
    np.testing.assert_allclose(reverse_step(a_t, eps, t, sched, None, clip=True).numpy(), want, rtol=1e-12)


def _wild_eps(a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """A noise predictor whose a0_hat leaves the action box (so clipping matters), depending on t."""
    return torch.sin(3.0 * a) - 0.02 * t.to(a.dtype).reshape(-1, *([1] * (a.ndim - 1)))


@pytest.mark.parametrize("clip", [False, True])
def test_ddpm_sample_is_the_documented_loop(clip: bool) -> None:
    """a^(I) ~ N(0, I), then for t = I-1 .. 0: eps_hat at (a, t), z ~ N(0, I) only for t > 0, eq. (7); the
    generator is left exactly after those draws."""
    sched = make_schedule(12)
    g = torch.Generator().manual_seed(5)
    got = ddpm_sample(_wild_eps, (3, 4, 2), sched, g, clip=clip)
    ref = torch.Generator().manual_seed(5)
    a = torch.randn((3, 4, 2), generator=ref)
    for t in range(11, -1, -1):
        t_vec = torch.full((3,), t, dtype=torch.long)
        eps_hat = _wild_eps(a, t_vec)
        z = torch.randn((3, 4, 2), generator=ref) if t > 0 else None
        a = reverse_step(a, eps_hat, t, sched, z, clip)
    torch.testing.assert_close(got, a, rtol=0, atol=0)
    assert torch.equal(g.get_state(), ref.get_state())
    again = ddpm_sample(_wild_eps, (3, 4, 2), sched, torch.Generator().manual_seed(5), clip=clip)
    torch.testing.assert_close(again, got, rtol=0, atol=0)
    other = ddpm_sample(_wild_eps, (3, 4, 2), sched, torch.Generator().manual_seed(5), clip=not clip)
    assert float((other - got).abs().max()) > 1e-3


@pytest.mark.parametrize("clip", [False, True])
def test_ddim_sample_is_the_documented_loop(clip: bool) -> None:
    sched = make_schedule(20)
    got = ddim_sample(_wild_eps, (3, 4, 2), sched, 5, torch.Generator().manual_seed(6), clip=clip)
    ts = ddim_timesteps(20, 5)
    a = torch.randn((3, 4, 2), generator=torch.Generator().manual_seed(6))
    for j, t in enumerate(ts):
        t_prev = ts[j + 1] if j + 1 < len(ts) else None
        a = ddim_step(a, _wild_eps(a, torch.full((3,), t, dtype=torch.long)), t, t_prev, sched, clip)
    torch.testing.assert_close(got, a, rtol=0, atol=0)
    other = ddim_sample(_wild_eps, (3, 4, 2), sched, 5, torch.Generator().manual_seed(6), clip=not clip)
    assert float((other - got).abs().max()) > 1e-3
