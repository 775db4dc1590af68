"""Expert-conditioned diffusion policy: features eq. (3) `eq:feature_concat`, condition eq. (4) `eq:c_n`.

    phi_W(o) = [z_map, z_target] in R^d                                     (3) eq:feature_concat
    c_n = [phi_W(o_n)^T, phi_E(k_n)^T]^T in R^(d + d_e)                      (4) eq:c_n

phi_E is a learned embedding table (K x d_e; with classifier-free guidance, ours, a K+1-th row is the null
condition: `PolicyParams.condition_dropout` of the training samples see it, and `guidance` w at sampling
uses eps_null + w (eps_k - eps_null), w = 1 being the plain conditioned policy). The noise predictor
eps_theta(a^(i), i, c) is the 1-D U-Net of `components/models/unet.py`; training and sampling use eq. (5)-(7)
from `components/models/ddpm.py`. With
`conditioned=False` there is no phi_E and c = phi_W(o): the MATT-Diff baseline [P], trained as its own
checkpoint.

Actions are scaled to [-1, 1] per channel from the robot's limits (v in [0, v_max] px/s, omega in [-omega_max,
omega_max] rad/s) by `normalize_actions` and mapped back by `unnormalize_actions`; every caller uses these two
functions. With DiffusionParams.clip_sample the samplers clip their a^(0) estimate in every step (Chi et al.);
the final sample is clipped to [-1, 1] before unnormalizing either way, so actions always lie in the action
box [R].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal, TypeVar

import numpy as np
import torch
from torch import nn

from components.experts.experts import K
from components.models.ddpm import Generators, ddim_sample, ddpm_sample, diffusion_loss, make_schedule
from components.models.encoder import ObservationEncoder
from components.models.unet import ConditionalUnet1D
from params.horizons import HorizonParams
from params.models import ModelParams
from params.world import RobotParams

__all__ = [
    "ACTION_DIM",
    "BATCH_KEYS",
    "OBS_KEYS",
    "ExpertConditionedPolicy",
    "init_parameters_",
    "normalize_actions",
    "unnormalize_actions",
]

ACTION_DIM = 2
"""(v, omega)."""
OBS_KEYS = ("map", "targets", "target_mask")
"""Keys of an observation batch."""
BATCH_KEYS = (*OBS_KEYS, "actions", "expert")
"""Keys of a training batch."""

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)


def _box(robot: RobotParams, like: ArrayT) -> tuple[ArrayT, ArrayT]:
    """Lower and upper action limits (2,) in the array type, dtype and device of `like`."""
    low, high = [0.0, -robot.omega_max], [robot.v_max, robot.omega_max]
    if isinstance(like, torch.Tensor):
        return (torch.tensor(low, dtype=like.dtype, device=like.device),
                torch.tensor(high, dtype=like.dtype, device=like.device))  # fmt: skip
    return np.asarray(low, dtype=like.dtype), np.asarray(high, dtype=like.dtype)


def normalize_actions(a: ArrayT, robot: RobotParams) -> ArrayT:
    """Raw actions (..., 2) (v px/s in [0, v_max], omega rad/s in [-omega_max, omega_max]) -> [-1, 1]^2."""
    if a.shape[-1] != ACTION_DIM:
        raise ValueError(f"actions must have shape (..., 2) = (v px/s, omega rad/s), got {tuple(a.shape)}")
    low, high = _box(robot, a)
    return 2 * (a - low) / (high - low) - 1


def unnormalize_actions(a: ArrayT, robot: RobotParams) -> ArrayT:
    """Inverse of `normalize_actions`: (..., 2) in [-1, 1] -> v px/s, omega rad/s."""
    if a.shape[-1] != ACTION_DIM:
        raise ValueError(f"normalized actions must have shape (..., 2), got {tuple(a.shape)}")
    low, high = _box(robot, a)
    return (a + 1) / 2 * (high - low) + low


@torch.no_grad()
def init_parameters_(module: nn.Module, generator: torch.Generator | None = None) -> None:
    """Re-initialize every parameter of `module` in place from `generator` (seeded construction).

    Linear and conv layers follow PyTorch's default (Kaiming-uniform with a = sqrt(5), bias
    U(+-1/sqrt(fan_in))); embeddings N(0, 1); norm layers weight 1, bias 0; any other parameter (positional
    and time embeddings, the null token) N(0, 0.02^2).
    """
    for mod in module.modules():
        direct = dict(mod.named_parameters(recurse=False))
        if isinstance(mod, (nn.Linear, nn.Conv1d, nn.Conv2d, nn.ConvTranspose1d)):
            nn.init.kaiming_uniform_(mod.weight, a=math.sqrt(5), generator=generator)
            if mod.bias is not None:
                fan_in, _ = nn.init._calculate_fan_in_and_fan_out(mod.weight)
                bound = 1 / math.sqrt(fan_in) if fan_in > 0 else 0.0
                nn.init.uniform_(mod.bias, -bound, bound, generator=generator)
        elif isinstance(mod, nn.Embedding):
            nn.init.normal_(mod.weight, generator=generator)
        elif isinstance(mod, (nn.LayerNorm, nn.GroupNorm)):
            nn.init.ones_(mod.weight)
            nn.init.zeros_(mod.bias)
        else:
            for param in direct.values():
                nn.init.normal_(param, std=0.02, generator=generator)


class ExpertConditionedPolicy(nn.Module):
    """Diffusion policy eps_theta(a^(i), i, c) with c = [phi_W(o), phi_E(k)] (eq. (4)), after Chi et al. 2023.

    Args:
        p: model params (encoder, policy, diffusion; train is not read here).
        horizons: T_obs, T_pred, T_act.
        robot: action limits v_max, omega_max for the [-1, 1] scaling.
        S: map side (the observation map is S x S).
        J: target slots.
        F: features per target slot.
        conditioned: True for the expert-conditioned policy, False for the MATT-Diff baseline (no phi_E).
        K: number of experts.
        generator: torch.Generator (CPU) for the initial weights and FAVOR+ features; None = global RNG.

    Which steps of the receding horizon (Algorithm 1 `alg:inference`) each part touches, with tau the current
    control step (T_obs = 6, T_pred = 16, T_act = 4 by default):

    | steps                          | role      | where                                       |
    |--------------------------------|-----------|---------------------------------------------|
    | tau - T_obs + 1, ..., tau      | observed  | map, targets, target_mask (B, T_obs, ...)   |
    | tau, ..., tau + T_pred - 1     | generated | actions (B, T_pred, 2) from sample_actions  |
    | tau, ..., tau + T_act - 1      | executed  | the first T_act generated actions           |

    Batch contract (`compute_loss`): map (B, T_obs, 4, S, S) float in [0, 1]; targets (B, T_obs, J, F) float;
    target_mask (B, T_obs, J) bool (True = valid); actions (B, T_pred, 2) raw (v px/s, omega rad/s);
    expert (B,) int64 in {0, ..., K-1}. Observation contract (`features`, `sample_actions`): the first three.
    """

    def __init__(
        self,
        p: ModelParams,
        horizons: HorizonParams,
        robot: RobotParams,
        S: int,
        J: int,
        F: int,
        conditioned: bool = True,
        K: int = K,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.p, self.horizons, self.robot = p, horizons, robot
        self.conditioned, self.K = conditioned, K
        self.T_pred = horizons.T_pred
        self.encoder = ObservationEncoder(p.encoder, horizons.T_obs, S, J, F, generator)
        self.condition_dropout = p.policy.condition_dropout if conditioned else 0.0
        self.has_null = self.condition_dropout > 0
        """Row K of phi_E is the null condition of classifier-free guidance (ours)."""
        rows = K + (1 if self.has_null else 0)
        self.expert_embedding = nn.Embedding(rows, p.policy.d_e) if conditioned else None
        d_c = p.encoder.d + (p.policy.d_e if conditioned else 0)
        self.unet = ConditionalUnet1D(
            ACTION_DIM, d_c, p.policy.unet_channels, p.policy.kernel_size, p.policy.diffusion_step_embed,
            horizons.T_pred,
        )  # fmt: skip
        self.schedule = make_schedule(p.diffusion.I_diff, p.diffusion.schedule)
        init_parameters_(self, generator)

    @property
    def device(self) -> torch.device:
        """Device of the parameters."""
        return next(self.parameters()).device

    def _obs(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        missing = [key for key in OBS_KEYS if key not in obs]
        if missing:
            raise ValueError(f"observation batch lacks keys {missing}; expected {OBS_KEYS}")
        dev = self.device
        return obs["map"].to(dev), obs["targets"].to(dev), obs["target_mask"].to(dev)

    def features(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Eq. (3) `eq:feature_concat`: phi_W(o) (B, d) from map, targets, target_mask (class docstring)."""
        return self.encoder(*self._obs(obs))

    def _experts(self, k: int | torch.Tensor | None, B: int) -> torch.Tensor | None:
        if not self.conditioned:
            if k is not None:
                raise ValueError("the unconditioned (MATT-Diff) policy takes no expert index; pass k=None")
            return None
        if k is None:
            raise ValueError(f"the expert-conditioned policy needs k in {{0, ..., {self.K - 1}}}, got None")
        k = torch.as_tensor(k, device=self.device)
        if k.ndim == 0:
            k = k.expand(B)
        if k.shape != (B,) or k.dtype not in (torch.int64, torch.int32):
            raise ValueError(
                f"expert index must be an int or an int64 tensor of shape ({B},), got {k.dtype} {k.shape}"
            )
        if bool(((k < 0) | (k >= self.K)).any()):
            raise ValueError(f"expert index must lie in {{0, ..., {self.K - 1}}}, got {k.tolist()}")
        return k.long()

    def condition(self, phi: torch.Tensor, k: int | torch.Tensor | None) -> torch.Tensor:
        """Eq. (4) `eq:c_n`: c = [phi_W(o), phi_E(k)] (B, d + d_e); MATT-Diff: c = phi_W(o) (B, d), k None."""
        k = self._experts(k, phi.shape[0])
        if k is None:
            return phi
        return torch.cat([phi, self.expert_embedding(k)], dim=-1)

    def null_condition(self, phi: torch.Tensor) -> torch.Tensor:
        """[phi_W(o), phi_E(null)] (B, d + d_e): classifier-free guidance's unconditioned input (ours)."""
        if not self.has_null:
            raise ValueError(
                "this policy has no null condition: train it with models.policy.condition_dropout > 0"
            )
        null = torch.full((phi.shape[0],), self.K, dtype=torch.int64, device=phi.device)
        return torch.cat([phi, self.expert_embedding(null)], dim=-1)

    def training_experts(self, k: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """The experts a training batch is conditioned on: `k` (B,), each replaced by the null index K with
        probability `condition_dropout` (one uniform draw per sample from `generator`; none without dropout,
        so the paper's policy draws exactly what it drew before)."""
        k = self._experts(k, k.shape[0])
        if not self.has_null:
            return k
        drop = torch.rand(k.shape, generator=generator, device=k.device) < self.condition_dropout
        return torch.where(drop, torch.full_like(k, self.K), k)

    def compute_loss(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Eq. (6) `eq:diffusion_loss` on one batch (keys and shapes in the class docstring), not mutated.

        Args:
            batch: map, targets, target_mask, actions (raw), expert (ignored when unconditioned).
            generator: torch.Generator on the model's device for the diffusion step and noise.

        Returns:
            scalar loss.
        """
        missing = [key for key in BATCH_KEYS if key not in batch and (key != "expert" or self.conditioned)]
        if missing:
            raise ValueError(f"training batch lacks keys {missing}; expected {BATCH_KEYS}")
        phi = self.features(batch)
        actions = batch["actions"].to(self.device)
        if tuple(actions.shape) != (phi.shape[0], self.T_pred, ACTION_DIM):
            raise ValueError(
                f"actions must be (B, T_pred, 2) = {(phi.shape[0], self.T_pred, 2)}, "
                f"got {tuple(actions.shape)}"
            )
        if self.conditioned:
            k = self.training_experts(torch.as_tensor(batch["expert"], device=self.device), generator)
            c = torch.cat([phi, self.expert_embedding(k)], dim=-1)
        else:
            c = self.condition(phi, None)
        a0 = normalize_actions(actions.float(), self.robot)
        return diffusion_loss(lambda a, t: self.unet(a, t, c), a0, self.schedule, generator)

    @torch.no_grad()
    def sample_from_features(
        self,
        phi: torch.Tensor,
        k: int | torch.Tensor | None,
        generator: Generators = None,
        sampler: Literal["ddpm", "ddim"] | None = None,
        ddim_steps: int | None = None,
        guidance: float = 1.0,
    ) -> torch.Tensor:
        """Raw actions from precomputed features phi (B, d), so a selector and the policy share one encode.

        Args:
            phi: (B, d) features from `features`.
            k: expert index, int or (B,) int64; None for the unconditioned policy.
            generator: torch.Generator on the model's device, or one per row (row b's noise from
                generator[b] alone, as in a batch of one: lockstep evaluation).
            sampler: 'ddpm' (eq. (7), I_diff steps) or 'ddim' (eta = 0); default DiffusionParams.sampler.
            ddim_steps: DDIM steps; default DiffusionParams.ddim_steps.
            guidance: classifier-free guidance weight w (ours): eps_null + w (eps_k - eps_null) in every step;
                1 (the default) is the conditioned policy itself and calls the U-Net once per step, any other
                value twice and needs a policy trained with a null condition.

        Returns:
            (B, T_pred, 2) raw actions: v px/s in [0, v_max], omega rad/s in [-omega_max, omega_max].
        """
        sampler = sampler or self.p.diffusion.sampler
        phi = phi.to(self.device)
        c = self.condition(phi, k)
        shape = (phi.shape[0], self.T_pred, ACTION_DIM)

        eps = self.unet.bind(c)  # eps_theta(., ., c): the U-Net's inference fast path, c fixed for all steps
        if guidance != 1.0:
            if k is None:
                raise ValueError("guidance needs an expert condition; the unconditioned policy has none")
            eps_k, eps_null = eps, self.unet.bind(self.null_condition(phi))
            w = float(guidance)

            def eps(a: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
                e_null = eps_null(a, i)
                return e_null + w * (eps_k(a, i) - e_null)

        # DEVIATION [P] alg:inference: Algorithm 1 runs the DDPM loop ('ddpm'); the profiles deploy 'ddim'
        # with ddim_steps U-Net calls instead of I_diff, for cost (see params.models.DiffusionParams).
        if sampler == "ddpm":
            a0 = ddpm_sample(eps, shape, self.schedule, generator, self.device, self.p.diffusion.clip_sample)
        elif sampler == "ddim":
            n = ddim_steps or self.p.diffusion.ddim_steps
            a0 = ddim_sample(
                eps, shape, self.schedule, n, generator, self.device, self.p.diffusion.clip_sample
            )
        else:
            raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
        return unnormalize_actions(a0.clamp(-1.0, 1.0), self.robot)

    @torch.no_grad()
    def sample_actions(
        self,
        obs: Mapping[str, torch.Tensor],
        k: int | torch.Tensor | None,
        generator: Generators = None,
        sampler: Literal["ddpm", "ddim"] | None = None,
        ddim_steps: int | None = None,
        guidance: float = 1.0,
    ) -> torch.Tensor:
        """Encode (eq. (3)), condition (eq. (4)), denoise (eq. (7) or DDIM) -> (B, T_pred, 2) raw actions.

        Args and return as in `sample_from_features`, with obs holding map, targets, target_mask.
        """
        return self.sample_from_features(self.features(obs), k, generator, sampler, ddim_steps, guidance)
