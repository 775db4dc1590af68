"""Observation encoder phi_W: eq. (3) `eq:feature_concat`; its output feeds the condition of eq. (4) `eq:c_n`.

    phi_W(o) = [z_map^T, z_target^T]^T in R^d,   d = d_map + d_target            (3) eq:feature_concat

Map branch (z_map, d_map): the T_obs egocentric 4-channel frames are stacked on the channel axis
(T_obs * 4 channels), a CNN stem of stride-2 Conv-GroupNorm-Mish blocks (one per `cnn_channels` entry) turns
the S x S map into (S / 2^L)^2 spatial tokens, a linear projection and a learned positional embedding make
them d_map-wide, `performer_layers` pre-norm transformer layers mix them with FAVOR+ linear attention (or
exact softmax, `EncoderParams.attention`), and the tokens are mean-pooled.

Target branch (z_target, d_target): every slot at every observed step is one token (T_obs * J tokens of F
features). A per-token MLP plus a learned time embedding embeds them; masked self-attention runs over them
together with one learned null token that is always valid, and the null token's output is the pooled
feature. Masked slots are zeroed before the MLP and are never attended to, so an observation in which no
target was ever detected still gives finite features (the null token attends to itself only).

The paper specifies the two branches and the concatenation; layer counts, widths of the feed-forward
blocks, the null token and the time embedding are our choices [R] (params/models.py `EncoderParams`).
"""

from __future__ import annotations

import torch
from torch import nn

from components.models import batch_invariant as bi
from components.models.favor import AttentionKind, MultiheadAttention
from params.models import EncoderParams

__all__ = ["MapEncoder", "ObservationEncoder", "TargetEncoder", "TransformerLayer", "group_count"]


def group_count(channels: int, max_groups: int = 8) -> int:
    """Largest number of GroupNorm groups <= max_groups that divides `channels`."""
    return max(g for g in range(1, max_groups + 1) if channels % g == 0)


class TransformerLayer(nn.Module):
    """Pre-norm transformer layer: x + Attn(LN(x)), then x + FF(LN(x)).

    Args:
        d_model: token size D.
        heads: attention heads.
        kind: 'favor' or 'exact' attention.
        m: FAVOR+ random features.
        ff_mult: feed-forward hidden size in multiples of D.
        generator: torch.Generator for the random features.
    """

    def __init__(
        self,
        d_model: int,
        heads: int,
        kind: AttentionKind,
        m: int,
        ff_mult: int,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(d_model)
        self.attn = MultiheadAttention(d_model, heads, kind, m, generator)
        self.norm2 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(
            nn.Linear(d_model, ff_mult * d_model), nn.GELU(), nn.Linear(ff_mult * d_model, d_model)
        )

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x: (B, N, D), key_mask: (B, N) bool (True = valid) or None -> (B, N, D)."""
        x = x + self.attn(self.norm1(x), key_mask)
        return x + self.ff(self.norm2(x))


class MapEncoder(nn.Module):
    """CNN stem + Performer over spatial tokens -> z_map (B, d_map).

    Args:
        p: encoder params (d_map, cnn_channels, performer_layers, heads, favor_features, attention, ff_mult).
        T_obs: observed frames stacked on the channel axis.
        S: map side, px (cells of the downsampled crop).
        generator: torch.Generator for the FAVOR+ features.
    """

    def __init__(
        self, p: EncoderParams, T_obs: int, S: int, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        c_in, side = 4 * T_obs, S
        for c in p.cnn_channels:
            blocks += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(group_count(c), c), bi.Mish()]
            c_in, side = c, (side + 1) // 2
        self.stem = nn.Sequential(*blocks)
        self.n_tokens = side * side
        self.proj = nn.Linear(c_in, p.d_map)
        self.pos = nn.Parameter(torch.zeros(self.n_tokens, p.d_map))
        self.layers = nn.ModuleList(
            TransformerLayer(p.d_map, p.heads, p.attention, p.favor_features, p.ff_mult, generator)
            for _ in range(p.performer_layers)
        )
        self.norm = nn.LayerNorm(p.d_map)

    def forward(self, map_: torch.Tensor) -> torch.Tensor:
        """map_: (B, T_obs, 4, S, S) in [0, 1] -> z_map (B, d_map)."""
        B = map_.shape[0]
        x = map_.reshape(B, -1, *map_.shape[-2:])
        for mod in self.stem:  # a batch of one runs as two, so its features equal any batch's (lockstep)
            x = bi.conv2d(mod, x) if isinstance(mod, nn.Conv2d) else mod(x)  # (B, C, S', S') at the end
        # Tokens row-major before the GEMM: the transposed view is a column-major matrix for B = 1 and a
        # row-major copy for B >= 2, two kernels (components/models/batch_invariant.py).
        x = self.proj(x.flatten(2).transpose(1, 2).contiguous()) + self.pos  # (B, S'^2, d_map)
        for layer in self.layers:
            x = layer(x)
        return self.norm(x).mean(dim=1)


class TargetEncoder(nn.Module):
    """Per-slot MLP + time embedding + masked self-attention with a null token -> z_target (B, d_target).

    Args:
        p: encoder params (d_target, heads, favor_features, target_layers, target_attention, ff_mult).
        T_obs: observed steps.
        F: features per target slot.
        generator: torch.Generator for FAVOR+ features (used only when target_attention is 'favor').
    """

    def __init__(
        self, p: EncoderParams, T_obs: int, F: int, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        d = p.d_target
        self.mlp = nn.Sequential(nn.Linear(F, d), bi.Mish(), nn.Linear(d, d))
        self.time = nn.Parameter(torch.zeros(T_obs, d))
        self.null = nn.Parameter(torch.zeros(1, 1, d))
        self.layers = nn.ModuleList(
            TransformerLayer(d, p.heads, p.target_attention, p.favor_features, p.ff_mult, generator)
            for _ in range(p.target_layers)
        )
        self.norm = nn.LayerNorm(d)

    def forward(self, targets: torch.Tensor, target_mask: torch.Tensor) -> torch.Tensor:
        """targets: (B, T_obs, J, F), target_mask: (B, T_obs, J) bool (True = valid) -> (B, d_target)."""
        B, T, J, _ = targets.shape
        x = torch.where(target_mask[..., None], targets, torch.zeros_like(targets))
        x = self.mlp(x) + self.time[None, :, None, :]  # (B, T_obs, J, d)
        x = torch.cat([self.null.expand(B, 1, -1), x.reshape(B, T * J, -1)], dim=1)  # (B, 1 + T_obs J, d)
        ones = torch.ones(B, 1, dtype=torch.bool, device=target_mask.device)
        key_mask = torch.cat([ones, target_mask.reshape(B, T * J)], dim=1)
        for layer in self.layers:
            x = layer(x, key_mask)
        return self.norm(x[:, 0])


class ObservationEncoder(nn.Module):
    """phi_W(o) = [z_map, z_target], eq. (3) `eq:feature_concat`.

    Args:
        p: encoder params; output size p.d = d_map + d_target.
        T_obs: observed steps.
        S: map side (the map is S x S).
        J: target slots.
        F: features per target slot.
        generator: torch.Generator for the FAVOR+ random features.
    """

    def __init__(
        self, p: EncoderParams, T_obs: int, S: int, J: int, F: int, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        self.T_obs, self.S, self.J, self.F = T_obs, S, J, F
        self.d = p.d
        self.map = MapEncoder(p, T_obs, S, generator)
        self.target = TargetEncoder(p, T_obs, F, generator)

    def check_obs(self, map_: torch.Tensor, targets: torch.Tensor, target_mask: torch.Tensor) -> None:
        """Raise ValueError/TypeError unless the observation has the shapes and dtypes built for."""
        B = map_.shape[0] if map_.ndim > 0 else -1
        want = {
            "map": (map_, (B, self.T_obs, 4, self.S, self.S)),
            "targets": (targets, (B, self.T_obs, self.J, self.F)),
            "target_mask": (target_mask, (B, self.T_obs, self.J)),
        }
        for name, (x, shape) in want.items():
            if tuple(x.shape) != shape:
                raise ValueError(f"{name} must have shape (B, T_obs, ...) = {shape}, got {tuple(x.shape)}")
        if not (map_.is_floating_point() and targets.is_floating_point()):
            raise TypeError(f"map and targets must be floating point, got {map_.dtype} and {targets.dtype}")
        if target_mask.dtype != torch.bool:
            raise TypeError(f"target_mask must be bool (True = valid), got {target_mask.dtype}")

    def forward(self, map_: torch.Tensor, targets: torch.Tensor, target_mask: torch.Tensor) -> torch.Tensor:
        """Eq. (3): features of one observation history.

        Args:
            map_: (B, T_obs, 4, S, S) float in [0, 1].
            targets: (B, T_obs, J, F) float, robot-frame slot features.
            target_mask: (B, T_obs, J) bool, True = valid slot.

        Returns:
            phi: (B, d) with d = d_map + d_target.
        """
        self.check_obs(map_, targets, target_mask)
        return torch.cat([self.map(map_), self.target(targets, target_mask)], dim=-1)
