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

Inference fast path (`ConditionalUnet1D.bind`): the same network, evaluated for one fixed condition c over the
many diffusion steps of a sampler. Two exact rewritings make it several times faster on a CPU at B = 1:

- FiLM splits: Mish acts per entry, so Linear(Mish([s, c])) = W_s Mish(s) + (W_c Mish(c) + b). The c-part of
  every FiLM layer is computed once per condition; each step adds only the step part.
- Time-major layout: activations are (B, T, C), and each convolution is one GEMM of the unfolded windows
  (B T', C_in K) with the weight (C_out, C_in K) (a transposed convolution: one GEMM (B T, C_in) x (C_in,
  C_out K), then overlap-add). For B = 1 and T <= 16 PyTorch's CPU conv1d takes a generic im2col kernel
  whose GEMM orientation is several times slower than this one.

Both paths sum the same products, in a different order: they agree to float32 rounding (tested in
tests/components/models/test_inference_equivalence.py). Training and the golden noise prediction use
`forward`.

Shapes: B batch, T = T_pred, C channels, D_c = condition size.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from components.models import batch_invariant as bi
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


_TAP_MAJOR: dict[tuple[int, bool], tuple[weakref.ref, int, torch.Tensor]] = {}
"""(id(weight), transposed) -> (a weak reference to the weight, its version, the tap-major matrix)."""


_FILM: dict[int, tuple[weakref.ref, tuple[int, ...], tuple[torch.Tensor, ...]]] = {}
"""id(U-Net) -> (a weak reference to it, the FiLM weights' versions, `_film_weights`)."""


def _tap_major(weight: torch.Tensor, transposed: bool = False) -> torch.Tensor:
    """A conv weight as the GEMM matrix of the time-major path, ordered by tap; kept per weight and version.

    Conv1d weight (C_out, C_in, K) -> (C_out, K C_in), columns ordered (k, c_in); ConvTranspose1d weight
    (C_in, C_out, K) (`transposed`) -> (K C_out, C_in), rows ordered (k, c_out).
    """
    key = (id(weight), transposed)
    hit = _TAP_MAJOR.get(key)
    if hit is not None and hit[0]() is weight and hit[1] == weight._version:
        return hit[2]
    w = weight.detach()
    w2 = (
        w.permute(2, 1, 0).reshape(-1, w.shape[0])
        if transposed
        else w.permute(0, 2, 1).reshape(w.shape[0], -1)
    )
    w2 = w2.contiguous()
    _TAP_MAJOR[key] = (weakref.ref(weight, lambda _: _TAP_MAJOR.pop(key, None)), weight._version, w2)
    return w2


def _conv_tm(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: int, padding: int):
    """nn.Conv1d in time-major layout, one GEMM: x (B, T, C_in), weight (C_out, C_in, K) -> (B, T', C_out).

    The unfolded windows are ordered (k, c_in): each row of the GEMM's input is K whole time steps of the
    padded input, which copies in contiguous runs of C_in (ordered (c_in, k) the copy is a strided gather,
    several times slower); the weight is kept in the same order (`_tap_major`).
    """
    B, _, C_in = x.shape
    C_out, _, K = weight.shape
    xp = F.pad(x, (0, 0, padding, padding)).contiguous()  # (B, T + 2 padding, C_in)
    T_out = (xp.shape[1] - K) // stride + 1
    cols = xp.as_strided((B, T_out, K, C_in), (xp.stride(0), stride * C_in, C_in, 1))
    y = bi.linear(cols.reshape(B * T_out, K * C_in), _tap_major(weight), bias)
    return y.view(B, T_out, C_out)


def _conv_transpose_tm(x: torch.Tensor, up: nn.ConvTranspose1d) -> torch.Tensor:
    """nn.ConvTranspose1d in time-major layout: one GEMM for every input step and tap, then overlap-add.

    x (B, T, C_in) -> (B, (T - 1) stride - 2 padding + K, C_out). Tap k of input step t lands on output
    step t stride + k - padding; the K taps are added as K strided slices (faster than `F.fold` here).
    """
    B, T, C_in = x.shape
    _, C_out, K = up.weight.shape
    stride, padding = up.stride[0], up.padding[0]
    taps = bi.linear(x, _tap_major(up.weight, transposed=True))  # (B, T, K C_out), ordered (k, c_out)
    taps = taps.view(B, T, K, C_out)
    full = x.new_zeros(B, (T - 1) * stride + K, C_out)
    for k in range(K):
        full[:, k : k + (T - 1) * stride + 1 : stride] += taps[:, :, k]
    T_out = (T - 1) * stride - 2 * padding + K
    return full[:, padding : padding + T_out] + up.bias


def _conv_block_tm(block: _ConvBlock, x: torch.Tensor) -> torch.Tensor:
    """`_ConvBlock` in time-major layout: (B, T, C_in) -> (B, T, C_out)."""
    conv, norm = block[0], block[1]
    h = _conv_tm(x, conv.weight, conv.bias, 1, conv.padding[0])
    B, T, C = h.shape
    # GroupNorm over (T, channels of the group): the native kernel on the (B, C, T) view, same statistics.
    h = F.group_norm(h.transpose(1, 2), norm.num_groups, norm.weight, norm.bias, norm.eps).transpose(1, 2)
    return bi.mish(h)


class _ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving. (B, C_in, T) -> (B, C_out, T)."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int) -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(group_count(c_out), c_out),
            bi.Mish(),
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
        self.film = nn.Sequential(bi.Mish(), nn.Linear(d_cond, 2 * c_out))
        self.res = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[..., None].chunk(2, dim=1)  # (B, C_out, 1) each
        h = self.block1(x) * scale + bias
        return self.block2(h) + self.res(x)

    def forward_tm(self, x: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """`forward` in time-major layout with precomputed FiLM: x (B, T, C_in), scale, bias (B, 1, C_out)."""
        h = torch.addcmul(bias, _conv_block_tm(self.block1, x), scale)
        out = _conv_block_tm(self.block2, h)
        if isinstance(self.res, nn.Identity):
            return out + x
        return out + bi.linear(x, self.res.weight[..., 0], self.res.bias)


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
            nn.Linear(step_embed, 4 * step_embed), bi.Mish(), nn.Linear(4 * step_embed, step_embed)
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

    def _film_blocks(self) -> list[_ResidualFiLMBlock]:
        """Every FiLM block in the order `forward` (and `bind`) runs them."""
        blocks = [blk for res1, res2, _ in self.down for blk in (res1, res2)]
        blocks += list(self.mid)
        return blocks + [blk for _, res1, res2 in self.up for blk in (res1, res2)]

    def _film_weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every FiLM linear stacked (in `_film_blocks` order): weight (sum 2 C_out, d_s + D_global), bias
        (sum 2 C_out,), and the step part of the weight transposed, (d_s, sum 2 C_out); kept until a weight
        changes."""
        linears = [blk.film[1] for blk in self._film_blocks()]
        versions = tuple(t._version for lin in linears for t in (lin.weight, lin.bias))
        key = id(self)
        hit = _FILM.get(key)
        if hit is not None and hit[0]() is self and hit[1] == versions:
            return hit[2]
        W = torch.cat([lin.weight.detach() for lin in linears])
        b = torch.cat([lin.bias.detach() for lin in linears])
        stacked = (W, b, W[:, : self.step_embed].t().contiguous())
        _FILM[key] = (weakref.ref(self, lambda _: _FILM.pop(key, None)), versions, stacked)
        return stacked

    def bind(self, c: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """eps_theta(., ., c) for one fixed condition: the inference fast path of `forward` (see module doc).

        Args:
            c: (B, D_global) condition of eq. (4).

        Returns:
            eps(a (B, T_pred, A), i (B,) int64) -> eps_hat (B, T_pred, A), equal to `forward(a, i, c)` up to
            float rounding. The weights are read when `bind` is called: bind again after changing them.
        """
        B = c.shape[0]
        if c.shape != (B, self.global_cond_dim):
            raise ValueError(f"c must be (B, {self.global_cond_dim}), got {tuple(c.shape)}")
        blocks = self._film_blocks()
        d_s = self.step_embed
        W_film, b_film, W_step_t = self._film_weights()
        # The c-part of every FiLM layer, once per condition and in one GEMM: the stacked weights applied to
        # [0, Mish(c)] (the zero step entries add exact zeros).
        padded = torch.cat([c.new_zeros(B, d_s), bi.mish(c)], dim=1)
        film_c = bi.linear(padded, W_film, b_film)  # (B, sum 2 C_out)
        widths = [blk.film[1].out_features // 2 for blk in blocks]
        splits = [w for width in widths for w in (width, width)]
        final_block, final_conv = self.final[0], self.final[1]
        mlp1, mlp2 = self.step_mlp[0], self.step_mlp[2]

        def eps(a: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
            if a.shape != (B, self.T_pred, self.action_dim) or i.shape != (B,):
                raise ValueError(
                    f"a must be (B, T_pred, A) = {(B, self.T_pred, self.action_dim)} and i ({B},), "
                    f"got {tuple(a.shape)} and {tuple(i.shape)}"
                )
            s = sinusoidal_embedding(i, self.step_embed)
            s = bi.linear(bi.mish(bi.linear(s, mlp1.weight, mlp1.bias)), mlp2.weight, mlp2.bias)
            film = bi.addmm_rows(film_c, bi.mish(s), W_step_t).split(splits, dim=1)
            films = iter(zip(film[0::2], film[1::2], strict=True))

            def res(blk: _ResidualFiLMBlock, x: torch.Tensor) -> torch.Tensor:
                scale, bias = next(films)
                return blk.forward_tm(x, scale[:, None, :], bias[:, None, :])

            x = a  # (B, T, A): time-major from the start
            skips = []
            for res1, res2, down in self.down:
                x = res(res2, res(res1, x))
                skips.append(x)
                if isinstance(down, nn.Conv1d):
                    x = _conv_tm(x, down.weight, down.bias, down.stride[0], down.padding[0])
            for blk in self.mid:
                x = res(blk, x)
            skips.pop()
            for up, res1, res2 in self.up:
                x = _conv_transpose_tm(x, up)
                x = torch.cat([x, skips.pop()], dim=-1)
                x = res(res2, res(res1, x))
            x = _conv_block_tm(final_block, x)
            return bi.linear(x, final_conv.weight[..., 0], final_conv.bias)

        return eps
