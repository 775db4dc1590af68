"""DDPM: forward eq. (5) `eq:forward`, loss eq. (6) `eq:diffusion_loss`, reverse step eq. (7) `eq:reverse`.

    a^(i) = sqrt(abar_i) a^(0) + sqrt(1 - abar_i) eps,  abar_i = prod_{s<=i} alpha_s     (5) eq:forward
    L = E_{n, i, eps} || eps - eps_theta(a^(i), i, c) ||^2                               (6) eq:diffusion_loss
    a^(i-1) = (a^(i) - (1 - alpha_i) / sqrt(1 - abar_i) eps_theta) / sqrt(alpha_i) + sigma_i z  (7) eq:reverse
    sigma_i^2 = (1 - abar_{i-1}) / (1 - abar_i) (1 - alpha_i),  abar_0 := 1,  z = 0 at i = 1.

Eq. (6) sums over n and every i; training draws one i uniformly per sample and averages over the batch and the
action entries, an unbiased estimate of the same objective up to a constant factor (Ho et al. 2020).

Index convention: the paper's step i in {1, ..., I_diff} is the code index t = i - 1 in {0, ..., I_diff - 1};
every schedule array is indexed by t, and the noise predictor receives t.

Schedules: 'cosine' (Nichol & Dhariwal 2021, https://arxiv.org/abs/2102.09672, eq. (17)): abar(t) = f(t) /
f(0), f(t) = cos^2(((t / I) + s) / (1 + s) * pi / 2), s = 0.008, beta_i = 1 - abar_i / abar_{i-1} clipped to
<= 0.999 (and abar recomputed from the clipped betas). 'linear': Ho et al.'s betas 1e-4 .. 0.02 for 1000
steps, rescaled by 1000 / I_diff so that a shorter chain still ends near pure noise.

Samplers: `ddpm_sample` runs eq. (7) for every i. `ddim_sample` is DDIM (Song et al. 2021,
https://arxiv.org/abs/2010.02502) with eta = 0 on a decreasing subsequence of timesteps,

    a0_hat = (a^(t) - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t),
    a^(t') = sqrt(abar_t') a0_hat + sqrt(1 - abar_t') eps_hat.

Relation between the two (tested in tests/components/models/test_ddpm.py): with the exact noise predictor of a
Gaussian data distribution, DDPM (stochastic) and DDIM with eta = 0 on all I_diff steps push N(0, I) to the
same endpoint distribution, and DDIM's deterministic map equals the probability-flow transport. Eq. (7) with z
set to 0 (the posterior-mean path) is NOT DDIM: in the many-step limit it follows the reverse-SDE drift
without noise, whose score term is twice DDIM's, so it over-contracts towards the mode.

Clipping (`clip=True`, DiffusionParams.clip_sample): a0_hat = (a^(i) - sqrt(1 - abar_i) eps_hat) /
sqrt(abar_i) is clamped to [-1, 1] before the step. Eq. (7) is algebraically the posterior mean mu =
sqrt(abar_{i-1}) beta_i / (1 - abar_i) a0_hat + sqrt(alpha_i) (1 - abar_{i-1}) / (1 - abar_i) a^(i), so the
clipped DDPM step uses that form with the clamped a0_hat; the clipped DDIM step recomputes eps_hat from the
clamped a0_hat. Without it, the first steps of the cosine schedule (abar_I ~ 0 after the 0.999 beta clip)
multiply any error of eps_hat by 1 / sqrt(abar_I), and samples of a network that is not yet near-perfect land
on the action box's corners.

Randomness comes only from the torch.Generator arguments (on the same device as the tensors). The samplers
also take one generator per row: row b's noise then comes from generators[b] alone, drawn in the order a
batch of one would draw it, so a lockstep batch samples exactly what its rows would sample one by one.
Shapes: B batch, (B, ...) any action shape, typically (B, T_pred, 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch

__all__ = [
    "DiffusionSchedule",
    "EpsModel",
    "Generators",
    "cosine_alpha_bar",
    "ddim_sample",
    "ddim_step",
    "ddim_timesteps",
    "ddpm_sample",
    "diffusion_loss",
    "make_schedule",
    "q_sample",
    "randn",
    "reverse_step",
]

Generators = torch.Generator | Sequence[torch.Generator] | None
"""One generator for the whole batch, one per row, or None (torch's global generator)."""

EpsModel = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""eps_theta(a^(t) (B, ...), t (B,) int64) -> eps_hat (B, ...); the condition c is bound by the caller."""

BETA_MAX = 0.999
"""Upper clip of the cosine schedule's betas (Nichol & Dhariwal 2021)."""


@dataclass(frozen=True)
class DiffusionSchedule:
    """Variance schedule {alpha_i}, float64, indexed by t = i - 1."""

    betas: torch.Tensor
    """(I_diff,) beta_i = 1 - alpha_i."""
    alphas: torch.Tensor
    """(I_diff,) alpha_i."""
    alpha_bar: torch.Tensor
    """(I_diff,) abar_i = prod_{s <= i} alpha_s."""
    alpha_bar_prev: torch.Tensor
    """(I_diff,) abar_{i-1}, with abar_0 = 1."""
    posterior_var: torch.Tensor
    """(I_diff,) sigma_i^2 of eq. (7), zero at i = 1."""

    @property
    def I_diff(self) -> int:
        """Number of diffusion steps."""
        return int(self.betas.shape[0])

    def to(self, device: torch.device | str) -> DiffusionSchedule:
        """The same schedule with every array on `device`."""
        return DiffusionSchedule(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))


def cosine_alpha_bar(t: torch.Tensor, I_diff: int, s: float = 0.008) -> torch.Tensor:
    """Closed-form cosine abar(t) = f(t) / f(0), f(t) = cos^2(((t/I)+s)/(1+s) pi/2), t in [0, I_diff]."""

    def f(u: torch.Tensor) -> torch.Tensor:
        return torch.cos((u / I_diff + s) / (1 + s) * math.pi / 2) ** 2

    t = t.to(torch.float64)
    return f(t) / f(torch.zeros_like(t))


def make_schedule(
    I_diff: int, kind: Literal["cosine", "linear"] = "cosine", device: torch.device | str = "cpu"
) -> DiffusionSchedule:
    """Betas, alphas, abar and the posterior variance of eq. (7) for I_diff steps.

    Args:
        I_diff: number of diffusion steps (>= 2).
        kind: 'cosine' or 'linear'.
        device: where the arrays live.

    Returns:
        DiffusionSchedule with float64 arrays of shape (I_diff,).
    """
    if I_diff < 2:
        raise ValueError(f"I_diff must be >= 2, got {I_diff}")
    if kind == "cosine":
        i = torch.arange(I_diff + 1, dtype=torch.float64)
        ab = cosine_alpha_bar(i, I_diff)
        betas = (1 - ab[1:] / ab[:-1]).clamp(max=BETA_MAX)
    elif kind == "linear":
        scale = 1000.0 / I_diff
        betas = torch.linspace(scale * 1e-4, min(scale * 0.02, BETA_MAX), I_diff, dtype=torch.float64)
    else:
        raise ValueError(f"schedule must be 'cosine' or 'linear', got {kind!r}")
    alphas = 1 - betas
    alpha_bar = torch.cumprod(alphas, dim=0)
    alpha_bar_prev = torch.cat([torch.ones(1, dtype=torch.float64), alpha_bar[:-1]])
    posterior_var = (1 - alpha_bar_prev) / (1 - alpha_bar) * betas
    return DiffusionSchedule(betas, alphas, alpha_bar, alpha_bar_prev, posterior_var).to(device)


def _at(x: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Gather x[t] (B,) and reshape to broadcast against `like` (B, ...), in like's dtype and device."""
    return x.to(t.device)[t].to(like.dtype).reshape(-1, *([1] * (like.ndim - 1)))


def q_sample(a0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor, sched: DiffusionSchedule) -> torch.Tensor:
    """Eq. (5) `eq:forward`: a^(i) = sqrt(abar_i) a^(0) + sqrt(1 - abar_i) eps.

    Args:
        a0: (B, ...) clean normalized actions.
        t: (B,) int64 step index t = i - 1.
        eps: (B, ...) standard normal noise.
        sched: the schedule.

    Returns:
        (B, ...) noisy actions.
    """
    ab = _at(sched.alpha_bar, t, a0)
    return ab.sqrt() * a0 + (1 - ab).sqrt() * eps


def diffusion_loss(
    eps_model: EpsModel, a0: torch.Tensor, sched: DiffusionSchedule, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Eq. (6) `eq:diffusion_loss`: mean of ||eps - eps_theta(a^(i), i)||^2 with i ~ U{1..I}, eps ~ N(0, I).

    Args:
        eps_model: the noise predictor with the condition bound.
        a0: (B, ...) clean normalized actions.
        sched: the schedule (any device).
        generator: torch.Generator on a0's device for i and eps.

    Returns:
        scalar loss (mean over batch and entries).
    """
    t = torch.randint(0, sched.I_diff, (a0.shape[0],), generator=generator, device=a0.device)
    eps = torch.randn(a0.shape, generator=generator, device=a0.device, dtype=a0.dtype)
    return torch.mean((eps - eps_model(q_sample(a0, t, eps, sched), t)) ** 2)


def reverse_step(
    a_t: torch.Tensor,
    eps_hat: torch.Tensor,
    t: int,
    sched: DiffusionSchedule,
    z: torch.Tensor | None,
    clip: bool = False,
) -> torch.Tensor:
    """Eq. (7) `eq:reverse`: a^(i-1) = (a^(i) - (1-alpha_i)/sqrt(1-abar_i) eps_hat)/sqrt(alpha_i) + sigma_i z.

    Args:
        a_t: (B, ...) a^(i).
        eps_hat: (B, ...) predicted noise at a_t.
        t: step index t = i - 1 (int).
        sched: the schedule.
        z: (B, ...) standard normal, or None for z = 0 (always zero at t = 0, where sigma_1 = 0).
        clip: clamp a0_hat to [-1, 1] and use the posterior-mean form (module docstring); False = eq. (7).

    Returns:
        (B, ...) a^(i-1).
    """
    alpha, ab = float(sched.alphas[t]), float(sched.alpha_bar[t])
    if clip:
        # DEVIATION [P] eq:reverse: a0_hat clipped to the action box, as Chi et al.'s scheduler does.
        ab_prev, beta = float(sched.alpha_bar_prev[t]), float(sched.betas[t])
        a0_hat = ((a_t - math.sqrt(1 - ab) * eps_hat) / math.sqrt(ab)).clamp(-1.0, 1.0)
        mean = (
            math.sqrt(ab_prev) * beta / (1 - ab) * a0_hat + math.sqrt(alpha) * (1 - ab_prev) / (1 - ab) * a_t
        )
    else:
        mean = (a_t - (1 - alpha) / math.sqrt(1 - ab) * eps_hat) / math.sqrt(alpha)
    if z is None or t == 0:
        return mean
    return mean + math.sqrt(float(sched.posterior_var[t])) * z


def randn(shape: tuple[int, ...], generator: Generators, device: torch.device | str = "cpu") -> torch.Tensor:
    """Standard normal (B, ...) from one generator, or row b from generators[b] (len B) alone.

    Raises:
        ValueError: when the number of per-row generators is not B.
    """
    if generator is None or isinstance(generator, torch.Generator):
        return torch.randn(shape, generator=generator, device=device)
    if len(generator) != shape[0]:
        raise ValueError(f"need one generator per row: {shape[0]} rows, {len(generator)} generators")
    return torch.cat([torch.randn((1, *shape[1:]), generator=g, device=device) for g in generator])


def ddpm_sample(
    eps_model: EpsModel,
    shape: tuple[int, ...],
    sched: DiffusionSchedule,
    generator: Generators = None,
    device: torch.device | str = "cpu",
    clip: bool = False,
) -> torch.Tensor:
    """Full DDPM sampling: a^(I) ~ N(0, I), then eq. (7) for i = I_diff, ..., 1.

    Args:
        eps_model: the noise predictor with the condition bound.
        shape: (B, ...) of the sample.
        sched: the schedule (any device; CPU avoids a sync per step).
        generator: torch.Generator on `device`, or one per row (see `randn`).
        device: where to sample.
        clip: clamp a0_hat to [-1, 1] in every step (see `reverse_step`).

    Returns:
        (B, ...) a^(0).
    """
    a = randn(shape, generator, device)
    for t in range(sched.I_diff - 1, -1, -1):  # a^(i) -> a^(i-1), i = t + 1
        t_vec = torch.full((shape[0],), t, dtype=torch.long, device=device)
        eps_hat = eps_model(a, t_vec)
        z = randn(shape, generator, device) if t > 0 else None
        a = reverse_step(a, eps_hat, t, sched, z, clip)
    return a


def ddim_timesteps(I_diff: int, n_steps: int) -> list[int]:
    """Decreasing subsequence of n_steps code indices from I_diff - 1 to 0, evenly spaced (both ends kept)."""
    if not 1 <= n_steps <= I_diff:
        raise ValueError(f"ddim steps must be in [1, I_diff = {I_diff}], got {n_steps}")
    if n_steps == 1:
        return [I_diff - 1]
    return [round((I_diff - 1) * (1 - j / (n_steps - 1))) for j in range(n_steps)]


def ddim_step(
    a_t: torch.Tensor,
    eps_hat: torch.Tensor,
    t: int,
    t_prev: int | None,
    sched: DiffusionSchedule,
    clip: bool = False,
) -> torch.Tensor:
    """DDIM eta = 0: a^(t') = sqrt(abar_t') a0_hat + sqrt(1 - abar_t') eps_hat, a0_hat from a^(t) and eps_hat.

    Args:
        a_t: (B, ...) sample at index t.
        eps_hat: (B, ...) predicted noise.
        t: current index.
        t_prev: next (smaller) index, or None for the clean end (abar = 1, returns a0_hat).
        sched: the schedule.
        clip: clamp a0_hat to [-1, 1] and recompute eps_hat from it.

    Returns:
        (B, ...) sample at t_prev.
    """
    ab = float(sched.alpha_bar[t])
    a0_hat = (a_t - math.sqrt(1 - ab) * eps_hat) / math.sqrt(ab)
    if clip:
        a0_hat = a0_hat.clamp(-1.0, 1.0)
        eps_hat = (a_t - math.sqrt(ab) * a0_hat) / math.sqrt(1 - ab)
    if t_prev is None:
        return a0_hat
    ab_prev = float(sched.alpha_bar[t_prev])
    return math.sqrt(ab_prev) * a0_hat + math.sqrt(1 - ab_prev) * eps_hat


def ddim_sample(
    eps_model: EpsModel,
    shape: tuple[int, ...],
    sched: DiffusionSchedule,
    n_steps: int,
    generator: Generators = None,
    device: torch.device | str = "cpu",
    clip: bool = False,
) -> torch.Tensor:
    """DDIM sampling (eta = 0) on `ddim_timesteps(I_diff, n_steps)`, starting from a ~ N(0, I).

    Args:
        eps_model: the noise predictor with the condition bound.
        shape: (B, ...) of the sample.
        sched: the schedule (any device; CPU avoids a sync per step).
        n_steps: number of network evaluations, 1 <= n_steps <= I_diff.
        generator: torch.Generator on `device` (used once, for the start noise), or one per row.
        device: where to sample.
        clip: clamp a0_hat to [-1, 1] in every step (see `ddim_step`).

    Returns:
        (B, ...) a^(0).
    """
    ts = ddim_timesteps(sched.I_diff, n_steps)
    a = randn(shape, generator, device)
    for j, t in enumerate(ts):  # a^(t) -> a^(t'), t' the next index or the clean end
        t_vec = torch.full((shape[0],), t, dtype=torch.long, device=device)
        a = ddim_step(a, eps_model(a, t_vec), t, ts[j + 1] if j + 1 < len(ts) else None, sched, clip)
    return a
