"""1-D temporal U-Net eps_theta(a^(i), i, c) of eq. (6) `eq:diffusion_loss` and eq. (7) `eq:reverse`.

The architecture follows the idea of Chi et al.'s ConditionalUnet1D (Diffusion Policy,
https://arxiv.org/abs/2303.04137), written here from the description: the action sequence is a 1-D signal over
T_pred steps with 2 channels (v, omega); each level has two residual blocks of Conv1d-GroupNorm-Mish whose
hidden activations are modulated by FiLM (Perez et al. 2018, https://arxiv.org/abs/1709.07871): a per-channel
scale and bias computed from the condition

    cond = [MLP(sinusoidal(i)), c],  c = [phi_W(o), phi_E(k)] of eq. (4) `eq:c_n` (phi_W(o) for MATT-Diff).

Levels halve the time axis (stride-2 conv) except the last; the decoder mirrors them: a transposed conv
doubles the length, the encoder's activation of that level is concatenated (skip), and two residual FiLM
blocks follow. With L = len(unet_channels) levels, T_pred must be divisible by 2^(L-1) (T_pred = 16 with L <=
5).

Shapes: B batch, T = T_pred, C channels, D_c = condition size.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from components.models.encoder import group_count

__all__ = ["ConditionalUnet1D", "sinusoidal_embedding"]


def sinusoidal_embedding(i: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sinusoidal embedding of diffusion steps.

    Args:
        i: (B,) diffusion step indices (any numeric dtype).
        dim: embedding size (even).

    Returns:
        (B, dim) float32: [sin(i w_0..w_{dim/2-1}), cos(...)] with w_j = 10000^(-j / (dim/2 - 1)).
    """
    if dim % 2 != 0 or dim < 4:
        raise ValueError(f"sinusoidal embedding size must be even and >= 4, got {dim}")
    half = dim // 2
    w = torch.exp(-math.log(10000.0) * torch.arange(half, device=i.device, dtype=torch.float32) / (half - 1))
    arg = i.float()[:, None] * w[None, :]
    return torch.cat([arg.sin(), arg.cos()], dim=-1)


class _ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving. (B, C_in, T) -> (B, C_out, T)."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int) -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(group_count(c_out), c_out),
            nn.Mish(),
        )


class _ResidualFiLMBlock(nn.Module):
    """Two conv blocks with FiLM between them and a 1x1 residual projection.

    x (B, C_in, T), cond (B, D_c) -> (B, C_out, T): h = block1(x); h = scale(cond) * h + bias(cond);
    out = block2(h) + res(x).
    """

    def __init__(self, c_in: int, c_out: int, d_cond: int, kernel_size: int) -> None:
        super().__init__()
        self.block1 = _ConvBlock(c_in, c_out, kernel_size)
        self.block2 = _ConvBlock(c_out, c_out, kernel_size)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(d_cond, 2 * c_out))
        self.res = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[..., None].chunk(2, dim=1)  # (B, C_out, 1) each
        h = self.block1(x) * scale + bias
        return self.block2(h) + self.res(x)


class ConditionalUnet1D(nn.Module):
    """epsilon_theta(a, i, c): (B, T_pred, A), (B,), (B, D_global) -> (B, T_pred, A).

    Args:
        action_dim: A, channels of the action signal (2: v, omega).
        global_cond_dim: size of c (d + d_e, or d for MATT-Diff).
        channels: channels per level (len = number of levels L).
        kernel_size: 1-D kernel size (odd keeps the length).
        step_embed: size of the diffusion-step embedding.
        T_pred: sequence length; must be divisible by 2^(L-1).
    """

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        channels: tuple[int, ...],
        kernel_size: int,
        step_embed: int,
        T_pred: int,
    ) -> None:
        super().__init__()
        if not channels:
            raise ValueError("unet_channels must list at least one level")
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd to preserve the sequence length, got {kernel_size}")
        if T_pred % 2 ** (len(channels) - 1) != 0:
            raise ValueError(
                f"T_pred ({T_pred}) must be divisible by 2^(levels - 1) = {2 ** (len(channels) - 1)} "
                f"for unet_channels {channels}"
            )
        self.action_dim, self.global_cond_dim, self.T_pred = action_dim, global_cond_dim, T_pred
        self.step_embed = step_embed
        self.step_mlp = nn.Sequential(
            nn.Linear(step_embed, 4 * step_embed), nn.Mish(), nn.Linear(4 * step_embed, step_embed)
        )
        d_cond = step_embed + global_cond_dim
        widths = (action_dim, *channels)
        self.down = nn.ModuleList()
        for lvl, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            last = lvl == len(channels) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        _ResidualFiLMBlock(c_in, c_out, d_cond, kernel_size),
                        _ResidualFiLMBlock(c_out, c_out, d_cond, kernel_size),
                        nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        c_mid = channels[-1]
        self.mid = nn.ModuleList([_ResidualFiLMBlock(c_mid, c_mid, d_cond, kernel_size) for _ in range(2)])
        self.up = nn.ModuleList()
        rev = channels[::-1]
        for c_deep, c_out in zip(rev[:-1], rev[1:], strict=True):
            self.up.append(
                nn.ModuleList(
                    [
                        nn.ConvTranspose1d(c_deep, c_deep, 4, stride=2, padding=1),
                        _ResidualFiLMBlock(c_deep + c_out, c_out, d_cond, kernel_size),
                        _ResidualFiLMBlock(c_out, c_out, d_cond, kernel_size),
                    ]
                )
            )
        self.final = nn.Sequential(
            _ConvBlock(channels[0], channels[0], kernel_size), nn.Conv1d(channels[0], action_dim, 1)
        )

    def forward(self, a: torch.Tensor, i: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Predict the noise of eq. (6).

        Args:
            a: (B, T_pred, A) noisy normalized actions a^(i).
            i: (B,) int64 diffusion step index (code index i - 1 in {0, ..., I_diff - 1}).
            c: (B, D_global) condition of eq. (4).

        Returns:
            eps_hat: (B, T_pred, A).
        """
        B = a.shape[0]
        if a.shape[1:] != (self.T_pred, self.action_dim):
            raise ValueError(
                f"a must be (B, T_pred, A) = (B, {self.T_pred}, {self.action_dim}), got {tuple(a.shape)}"
            )
        if i.shape != (B,) or c.shape != (B, self.global_cond_dim):
            raise ValueError(
                f"i must be (B,) and c (B, {self.global_cond_dim}) with B = {B}, "
                f"got {tuple(i.shape)} and {tuple(c.shape)}"
            )
        cond = torch.cat([self.step_mlp(sinusoidal_embedding(i, self.step_embed)), c], dim=-1)
        x = a.transpose(1, 2)  # (B, A, T)
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, cond)
        skips.pop()  # the deepest level has no decoder partner; the mid blocks take its place
        for upsample, res1, res2 in self.up:
            x = upsample(x)
            x = torch.cat([x, skips.pop()], dim=1)
            x = res2(res1(x, cond), cond)
        return self.final(x).transpose(1, 2)
