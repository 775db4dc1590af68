"""FAVOR+ linear attention with positive orthogonal random features, and exact softmax attention.

The map branch of the observation encoder phi_W (eq. (3) `eq:feature_concat`, built in
`components/models/encoder.py`) is a Performer: a transformer whose softmax attention is replaced by
FAVOR+ (Choromanski et al. 2021, "Rethinking Attention with Performers", https://arxiv.org/abs/2009.14794).
The softmax kernel exp(q^T k / sqrt(d_h)) is written as an expectation over random features,

    exp(x^T y) = E_w[ phi_w(x) phi_w(y) ],   phi_w(x) = exp(w^T x - |x|^2 / 2),   w ~ N(0, I),
    x = q / d_h^(1/4),  y = k / d_h^(1/4),

and estimated with m features whose directions are orthogonal in blocks of d_h (Sec. 2.4 of the paper)
and whose norms are chi-distributed, so each row is still marginally N(0, I). Attention then costs
O(N m d_h) instead of O(N^2 d_h):

    out_n = phi(q_n)^T (sum_s phi(k_s) v_s^T) / (phi(q_n)^T sum_s phi(k_s)).

Key padding masks act in BOTH sums: a masked key's feature vector is set to zero, so it adds nothing to the
numerator and nothing to the denominator, exactly as a -inf logit does in softmax attention
(`performer-pytorch` masks only the numerator's values, which is why it is not used). A query row with no
valid key returns zeros in both `favor_attention` and `exact_attention`.

Numerical stabilisation subtracts a per-query maximum from the query exponents and one maximum over valid
keys (per batch element and head) from the key exponents; both constants cancel between numerator and
denominator. Masked keys get a -inf exponent before the exponential (not a zero factor after it), so padding
whose exponent lies far above the valid keys' maximum cannot overflow to inf * 0 = NaN.

Shapes: B batch, H heads, N queries, S keys, d_h head size, m random features.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import nn

__all__ = [
    "MultiheadAttention",
    "draw_orthogonal_features",
    "exact_attention",
    "favor_attention",
    "positive_features",
]

AttentionKind = Literal["favor", "exact"]


def draw_orthogonal_features(
    m: int,
    d_h: int,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Positive orthogonal random features of FAVOR+: blocks of orthonormal rows with chi norms.

    Args:
        m: number of random features.
        d_h: head size.
        generator: torch.Generator on `device` (None uses the global generator).
        device: where the features live.

    Returns:
        W: (m, d_h) float32; rows within each block of d_h are orthogonal, each row has the norm of a
        d_h-dimensional standard Gaussian vector.
    """
    if m < 1 or d_h < 1:
        raise ValueError(f"m and d_h must be positive, got m={m}, d_h={d_h}")
    blocks = []
    for _ in range(math.ceil(m / d_h)):
        G = torch.randn(d_h, d_h, generator=generator, device=device)
        Q, R = torch.linalg.qr(G)
        # Signs of diag(R) make Q Haar-distributed; plain QR is biased (Mezzadri 2007, arXiv:math-ph/0609050).
        Q = Q * torch.sgn(torch.diagonal(R))[None, :]
        blocks.append(Q.T)
    W = torch.cat(blocks, dim=0)[:m]
    norms = torch.randn(m, d_h, generator=generator, device=device).norm(dim=1, keepdim=True)
    return (W * norms).float()


def positive_features(
    x: torch.Tensor, W: torch.Tensor, is_query: bool, key_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """phi(x) = exp(W x' - |x'|^2 / 2 - c) / sqrt(m) with x' = x / d_h^(1/4) and a stabiliser c.

    The stabiliser multiplies phi by exp(-c), which cancels in the attention ratio (`favor_attention`): for
    queries c is per row, and the per-row |x'|^2 / 2 cancels with it, so it is not computed.

    Args:
        x: (B, H, N, d_h) queries or keys.
        W: (m, d_h) random features from `draw_orthogonal_features`.
        is_query: queries use one c per row; keys use one c per (batch, head) over the valid keys.
        key_mask: (B, N) bool, True = valid key; only for keys. Masked keys get phi = 0.

    Returns:
        phi: (B, H, N, m), non-negative.
    """
    d_h = x.shape[-1]
    m = W.shape[0]
    # W x' = (d_h^(-1/4) W) x, and the 1/sqrt(m) joins the stabiliser in the exponent: fewer full-size passes.
    proj = torch.einsum("bhnd,md->bhnm", x, (W * d_h**-0.25).to(x.dtype))
    log_sqrt_m = 0.5 * math.log(m)
    if is_query:
        # |x'|^2 / 2 is one constant per row, like c: it cancels, c = max of W x' alone.
        c = proj.amax(dim=-1, keepdim=True).detach()
        return torch.exp(proj - (c + log_sqrt_m))
    logits = proj - (0.5 * d_h**-0.5) * (x * x).sum(-1, keepdim=True)
    if key_mask is not None:
        logits = logits.masked_fill(~key_mask[:, None, :, None], float("-inf"))  # exp(-inf) = 0: phi = 0
    c = logits.amax(dim=(-2, -1), keepdim=True).detach()
    c = torch.where(torch.isfinite(c), c, torch.zeros_like(c))
    return torch.exp(logits - (c + log_sqrt_m))


def _check_qkv(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None) -> None:
    if q.ndim != 4 or k.ndim != 4 or v.ndim != 4:
        raise ValueError(
            f"q, k, v must be (B, H, N, d_h), got {tuple(q.shape)}, {tuple(k.shape)}, {tuple(v.shape)}"
        )
    if k.shape[:3] != v.shape[:3] or q.shape[:2] != k.shape[:2] or q.shape[-1] != k.shape[-1]:
        raise ValueError(
            f"incompatible q {tuple(q.shape)}, k {tuple(k.shape)}, v {tuple(v.shape)}: need (B, H, N, d_h), "
            "(B, H, S, d_h), (B, H, S, d_v)"
        )
    if key_mask is not None:
        if key_mask.dtype != torch.bool or key_mask.shape != (k.shape[0], k.shape[2]):
            raise ValueError(
                f"key_mask must be bool (B, S) = {(k.shape[0], k.shape[2])}, got {key_mask.dtype} "
                f"{tuple(key_mask.shape)}"
            )


def favor_attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    W: torch.Tensor,
    key_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """FAVOR+ estimate of softmax(q k^T / sqrt(d_h)) v with masked keys removed from both sums.

    Args:
        q: (B, H, N, d_h) queries.
        k: (B, H, S, d_h) keys.
        v: (B, H, S, d_v) values.
        W: (m, d_h) random features.
        key_mask: (B, S) bool, True = valid key; None = all valid.

    Returns:
        (B, H, N, d_v); rows whose keys are all masked are zero.
    """
    _check_qkv(q, k, v, key_mask)
    phi_q = positive_features(q, W, is_query=True)
    phi_k = positive_features(k, W, is_query=False, key_mask=key_mask)
    kv = torch.einsum("bhsm,bhsd->bhmd", phi_k, v)
    num = torch.einsum("bhnm,bhmd->bhnd", phi_q, kv)
    # A matmul, not einsum: einsum's "bhnm,bhm->bhn" folds the batch differently for B = 1, and lockstep
    # evaluation needs each row's result independent of the batch (components/models/batch_invariant.py).
    den = (phi_q @ phi_k.sum(dim=2)[..., None])[..., 0]
    den = torch.where(den > 0, den, torch.ones_like(den))
    return num / den[..., None]


def exact_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """softmax(q k^T / sqrt(d_h)) v with masked keys at -inf logits.

    Args:
        q: (B, H, N, d_h) queries.
        k: (B, H, S, d_h) keys.
        v: (B, H, S, d_v) values.
        key_mask: (B, S) bool, True = valid key; None = all valid.

    Returns:
        (B, H, N, d_v); rows whose keys are all masked are zero (not NaN).
    """
    _check_qkv(q, k, v, key_mask)
    logits = (q @ k.transpose(-1, -2)) / math.sqrt(q.shape[-1])
    if key_mask is None:
        return torch.softmax(logits, dim=-1) @ v
    valid = key_mask[:, None, None, :]
    logits = logits.masked_fill(~valid, float("-inf"))
    any_valid = valid.any(dim=-1, keepdim=True)
    logits = torch.where(any_valid, logits, torch.zeros_like(logits))
    weights = torch.softmax(logits, dim=-1) * any_valid.to(logits.dtype)
    return weights @ v


class MultiheadAttention(nn.Module):
    """Multi-head self-attention with a FAVOR+ / exact switch and key padding masks.

    Args:
        d_model: token size D (divisible by `heads`).
        heads: number of heads H.
        kind: 'favor' (FAVOR+ linear attention) or 'exact' (softmax).
        m: random features of FAVOR+ (ignored for 'exact', but the buffer is kept so that both kinds have
            the same state dict).
        generator: torch.Generator for the initial random features.

    The random features are a persistent buffer `W` (m, d_h), shared by all heads, so a checkpoint reproduces
    the exact attention estimate it was trained with; `redraw_features(generator)` replaces them.
    """

    def __init__(
        self, d_model: int, heads: int, kind: AttentionKind, m: int, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        if d_model % heads != 0:
            raise ValueError(f"d_model ({d_model}) must be divisible by heads ({heads})")
        if kind not in ("favor", "exact"):
            raise ValueError(f"attention kind must be 'favor' or 'exact', got {kind!r}")
        self.heads = heads
        self.kind: AttentionKind = kind
        self.d_h = d_model // heads
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.register_buffer("W", draw_orthogonal_features(m, self.d_h, generator))

    @torch.no_grad()
    def redraw_features(self, generator: torch.Generator | None = None) -> None:
        """Replace the random features W (m, d_h) with a fresh seeded draw (Performer feature redraw)."""
        m = self.W.shape[0]
        self.W.copy_(draw_orthogonal_features(m, self.d_h, generator, device=self.W.device))

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Self-attention over tokens.

        Args:
            x: (B, N, D) tokens.
            key_mask: (B, N) bool, True = valid token; masked tokens are never attended to.

        Returns:
            (B, N, D).
        """
        B, N, D = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.heads, self.d_h).permute(2, 0, 3, 1, 4)
        # Each (B, H, N, d_h) contiguous: matmul folds a permuted view into a view for B = 1 and a copy for
        # B >= 2, so its GEMMs would see other layouts (components/models/batch_invariant.py).
        q, k, v = (t.contiguous() for t in qkv)
        if self.kind == "favor":
            y = favor_attention(q, k, v, self.W, key_mask)
        else:
            y = exact_attention(q, k, v, key_mask)
        return self.out(y.transpose(1, 2).reshape(B, N, D))
