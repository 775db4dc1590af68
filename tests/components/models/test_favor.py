"""FAVOR+ against exact softmax attention, key padding masks in numerator and denominator, seeded features.

Cases: the random-feature estimate converges to the softmax kernel (a biased orthogonal draw plateaus, which
the convergence case catches); attention output within a stated error at m = 256; masked keys and values
change nothing and a masked call equals the call on the valid keys only (so the denominator is masked too); an
all-masked row is zero, not NaN; large-norm valid keys beside masked zero padding stay finite (mask before
exp) and match exact attention where the kernel cannot matter; feature draws are seeded and orthogonal within
blocks.
"""

from __future__ import annotations

import math
import re

import pytest
import torch

from components.models.favor import (
    MultiheadAttention,
    draw_orthogonal_features,
    exact_attention,
    favor_attention,
    positive_features,
)

torch.set_num_threads(1)

B, H, N, D_H = 2, 2, 48, 16


def _qkv(radius: float, seed: int = 0, n: int = N) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Queries and keys of norm `radius` (radius = d_h^(1/4) gives |x'| = 1), standard normal values."""
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, H, n, D_H, generator=g)
    k = torch.randn(B, H, n, D_H, generator=g)
    v = torch.randn(B, H, n, D_H, generator=g)
    return q / q.norm(dim=-1, keepdim=True) * radius, k / k.norm(dim=-1, keepdim=True) * radius, v


def _kernel_rel_error(m: int) -> float:
    q, k, _ = _qkv(1.0, seed=3)
    W = draw_orthogonal_features(m, D_H, torch.Generator().manual_seed(1)).double()
    q, k = q.double(), k.double()
    K_hat = positive_features(q, W, is_query=True) @ positive_features(k, W, is_query=False).transpose(-1, -2)
    K = torch.exp(q @ k.transpose(-1, -2) / math.sqrt(D_H))
    # The stabilisers scale each query row and all keys by constants: compare row-normalised kernels.
    K_hat = K_hat / K_hat.sum(-1, keepdim=True)
    K = K / K.sum(-1, keepdim=True)
    return float(((K_hat - K).abs() / K).mean())


def test_random_feature_kernel_converges() -> None:
    err_small, err_large = _kernel_rel_error(256), _kernel_rel_error(16384)
    assert err_large < 0.2 * err_small
    assert err_large < 0.01


def test_favor_approximates_exact_attention_with_256_features() -> None:
    q, k, v = _qkv(D_H**0.25)
    exact = exact_attention(q, k, v)
    feats = [draw_orthogonal_features(256, D_H, torch.Generator().manual_seed(s)) for s in range(4)]
    errs = [float((favor_attention(q, k, v, W) - exact).abs().mean()) for W in feats]
    assert max(errs) < 0.03  # stated bound: mean abs error < 0.03 at m = 256, |q| = |k| = d_h^(1/4)
    many = favor_attention(q, k, v, draw_orthogonal_features(8192, D_H, torch.Generator().manual_seed(9)))
    assert float((many - exact).abs().mean()) < 0.5 * min(errs)


@pytest.mark.parametrize("kind", ["favor", "exact"])
def test_masked_keys_and_values_change_nothing(kind: str) -> None:
    q, k, v = _qkv(D_H**0.25)
    mask = torch.rand(B, N, generator=torch.Generator().manual_seed(5)) > 0.4
    W = draw_orthogonal_features(64, D_H, torch.Generator().manual_seed(0))

    def attend(k_: torch.Tensor, v_: torch.Tensor) -> torch.Tensor:
        return favor_attention(q, k_, v_, W, mask) if kind == "favor" else exact_attention(q, k_, v_, mask)

    out = attend(k, v)
    hidden = ~mask[:, None, :, None]
    k2 = torch.where(hidden, 50 * torch.randn_like(k), k)
    v2 = torch.where(hidden, 1e4 * torch.randn_like(v), v)
    torch.testing.assert_close(attend(k2, v2), out, rtol=0, atol=1e-5)
    assert float((attend(k, v) - attend(k2, v2)).abs().max()) <= 1e-5
    assert float((out - attend(k, torch.where(hidden, v, v + 1))).abs().max()) > 0.1  # valid values do matter


@pytest.mark.parametrize("kind", ["favor", "exact"])
def test_masked_call_equals_call_on_valid_keys(kind: str) -> None:
    """A masked key adds to neither sum: same result as dropping it (a numerator-only mask fails this)."""
    q, k, v = _qkv(D_H**0.25)
    q, k, v = q[:1], k[:1], v[:1]
    mask = torch.zeros(1, N, dtype=torch.bool)
    mask[0, ::3] = True
    W = draw_orthogonal_features(64, D_H, torch.Generator().manual_seed(0))
    keep = mask[0]
    if kind == "favor":
        masked = favor_attention(q, k, v, W, mask)
        dropped = favor_attention(q, k[:, :, keep], v[:, :, keep], W)
    else:
        masked = exact_attention(q, k, v, mask)
        dropped = exact_attention(q, k[:, :, keep], v[:, :, keep])
    torch.testing.assert_close(masked, dropped, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["favor", "exact"])
def test_all_masked_row_gives_zeros(kind: str) -> None:
    q, k, v = _qkv(D_H**0.25)
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[1] = False
    W = draw_orthogonal_features(32, D_H, torch.Generator().manual_seed(0))
    out = favor_attention(q, k, v, W, mask) if kind == "favor" else exact_attention(q, k, v, mask)
    assert bool(torch.isfinite(out).all())
    assert float(out[1].abs().max()) == 0.0
    assert float(out[0].abs().max()) > 0.0


def test_features_seeded_orthogonal_and_gaussian_norms() -> None:
    W1 = draw_orthogonal_features(40, D_H, torch.Generator().manual_seed(7))
    W2 = draw_orthogonal_features(40, D_H, torch.Generator().manual_seed(7))
    W3 = draw_orthogonal_features(40, D_H, torch.Generator().manual_seed(8))
    assert W1.shape == (40, D_H)
    assert torch.equal(W1, W2) and not torch.equal(W1, W3)
    block = W1[:D_H]
    gram = block @ block.T
    off = gram - torch.diag(torch.diagonal(gram))
    assert float(off.abs().max()) < 1e-4
    norms = draw_orthogonal_features(4096, D_H, torch.Generator().manual_seed(1)).norm(dim=1)
    assert abs(float((norms**2).mean()) - D_H) < 0.5  # E|w|^2 = d_h for w ~ N(0, I)


def test_module_redraw_is_seeded_and_switch_matches_exact() -> None:
    torch.manual_seed(0)
    attn = MultiheadAttention(32, 2, "favor", 64, torch.Generator().manual_seed(0))
    W0 = attn.W.clone()
    attn.redraw_features(torch.Generator().manual_seed(1))
    W1 = attn.W.clone()
    attn.redraw_features(torch.Generator().manual_seed(1))
    assert not torch.equal(W0, W1) and torch.equal(attn.W, W1)
    assert "W" in attn.state_dict()
    x = 0.3 * torch.randn(2, 10, 32, generator=torch.Generator().manual_seed(2))
    mask = torch.ones(2, 10, dtype=torch.bool)
    mask[:, 7:] = False
    exact = MultiheadAttention(32, 2, "exact", 64)
    exact.load_state_dict(attn.state_dict())
    attn.W = draw_orthogonal_features(16384, 16, torch.Generator().manual_seed(3))
    torch.testing.assert_close(attn(x, mask), exact(x, mask), rtol=0, atol=0.01)


def test_bad_mask_raises() -> None:
    q, k, v = _qkv(1.0)
    with pytest.raises(ValueError, match="key_mask"):
        exact_attention(q, k, v, torch.ones(B, N + 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="divisible"):
        MultiheadAttention(30, 4, "favor", 8)


def _large_norm_keys_beside_padding(
    identical: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Valid keys of norm 80 (|k'| = 40, key exponents near -800) beside zero padding (exponent 0), masked."""
    g = torch.Generator().manual_seed(11)
    s, n_valid = 12, 8
    q = torch.randn(B, H, s, D_H, generator=g)
    k = torch.randn(B, H, 1 if identical else s, D_H, generator=g).expand(B, H, s, D_H).clone()
    k = 80.0 * k / k.norm(dim=-1, keepdim=True)
    v = torch.randn(B, H, s, D_H, generator=g)
    mask = torch.zeros(B, s, dtype=torch.bool)
    mask[:, :n_valid] = True
    k = torch.where(mask[:, None, :, None], k, torch.zeros_like(k))
    return q, k, v, mask


def test_large_norm_valid_keys_beside_masked_padding_match_exact() -> None:
    """Identical valid keys: softmax weights are uniform over them whatever the kernel, so FAVOR+ must equal
    exact attention (the mean of the valid values). A mask applied after exp gives inf * 0 = NaN here."""
    q, k, v, mask = _large_norm_keys_beside_padding(identical=True)
    W = draw_orthogonal_features(64, D_H, torch.Generator().manual_seed(0))
    exact = exact_attention(q, k, v, mask)
    mean_valid = v[:, :, :8].mean(dim=2, keepdim=True).expand_as(exact)
    torch.testing.assert_close(exact, mean_valid, rtol=0, atol=1e-5)
    torch.testing.assert_close(favor_attention(q, k, v, W, mask), exact, rtol=0, atol=1e-5)


def test_large_norm_distinct_valid_keys_beside_masked_padding_are_finite_and_drop_padding() -> None:
    """Distinct large-norm valid keys: finite, equal to the call on the valid keys only and to the same
    estimate in float64; the gradient is finite too."""
    q, k, v, mask = _large_norm_keys_beside_padding(identical=False)
    W = draw_orthogonal_features(64, D_H, torch.Generator().manual_seed(0))
    k.requires_grad_(True)
    out = favor_attention(q, k, v, W, mask)
    assert bool(torch.isfinite(out).all())
    assert bool(torch.isfinite(exact_attention(q, k, v, mask)).all())
    dropped = favor_attention(q, k[:, :, :8], v[:, :, :8], W)
    torch.testing.assert_close(out, dropped, rtol=1e-5, atol=1e-6)
    wide = favor_attention(q.double(), k.double(), v.double(), W.double(), mask)
    torch.testing.assert_close(out.double(), wide, rtol=0, atol=1e-4)  # float32 exponents near -800
    out.sum().backward()
    assert k.grad is not None and bool(torch.isfinite(k.grad).all())


def test_positive_features_by_hand() -> None:
    """phi = exp(W x' - |x'|^2 / 2 - c) / sqrt(m), x' = x / d_h^(1/4); c is the row maximum for queries and
    the maximum over the valid keys and features of each (batch, head) for keys; masked keys are zero."""
    g = torch.Generator().manual_seed(21)
    x = torch.randn(B, H, 6, D_H, generator=g, dtype=torch.float64) * torch.linspace(0.5, 3.0, 6)[:, None]
    W = draw_orthogonal_features(24, D_H, torch.Generator().manual_seed(2)).double()
    xs = x / D_H**0.25
    logits = xs @ W.T - 0.5 * (xs**2).sum(-1, keepdim=True)
    want_q = torch.exp(logits - logits.amax(-1, keepdim=True)) / math.sqrt(24)
    torch.testing.assert_close(positive_features(x, W, is_query=True), want_q, rtol=1e-12, atol=0)
    mask = torch.tensor([[True, True, False, True, False, True], [False, True, True, True, True, True]])
    valid = mask[:, None, :, None]
    c = torch.where(valid, logits, torch.tensor(-torch.inf, dtype=logits.dtype)).amax(
        dim=(-2, -1), keepdim=True
    )
    want_k = torch.where(valid, torch.exp(logits - c), torch.zeros(())) / math.sqrt(24)
    torch.testing.assert_close(
        positive_features(x, W, is_query=False, key_mask=mask), want_k, rtol=1e-12, atol=0
    )
    c_all = logits.amax(dim=(-2, -1), keepdim=True)
    want_all = torch.exp(logits - c_all) / math.sqrt(24)
    torch.testing.assert_close(positive_features(x, W, is_query=False), want_all, rtol=1e-12, atol=0)


def test_keys_of_different_norms_weigh_as_in_softmax() -> None:
    """Keys of unequal norm: the -|k'|^2 / 2 term does not cancel, and FAVOR+ with many features must still
    approach exact attention (a sign error in that term gives errors of order one)."""
    g = torch.Generator().manual_seed(12)
    q = torch.randn(1, 1, 8, D_H, generator=g)
    q = q / q.norm(dim=-1, keepdim=True) * D_H**0.25
    k = torch.randn(1, 1, 12, D_H, generator=g)
    k = k / k.norm(dim=-1, keepdim=True) * torch.linspace(0.3, 1.6, 12)[:, None] * D_H**0.25
    v = torch.randn(1, 1, 12, D_H, generator=g)
    exact = exact_attention(q, k, v)
    favor = favor_attention(q, k, v, draw_orthogonal_features(16384, D_H, torch.Generator().manual_seed(4)))
    assert float((favor - exact).abs().mean()) < 0.03


def test_queries_are_independent_even_beside_a_large_norm_query() -> None:
    """Each query row has its own stabiliser: a row's output does not depend on the other queries, even when
    one query's exponents lie ~800 below the others' (a shared constant would underflow it to zero)."""
    q, k, v = _qkv(D_H**0.25, seed=13, n=10)
    q = q.clone()
    q[:, :, 3] = 80.0 * q[:, :, 3] / q[:, :, 3].norm(dim=-1, keepdim=True)
    W = draw_orthogonal_features(64, D_H, torch.Generator().manual_seed(0))
    together = favor_attention(q, k, v, W)
    alone = torch.cat([favor_attention(q[:, :, i : i + 1], k, v, W) for i in range(10)], dim=2)
    torch.testing.assert_close(together, alone, rtol=1e-5, atol=1e-6)
    assert float(together[:, :, 3].abs().amin()) > 0.0


def test_float64_inputs_with_float32_features() -> None:
    q, k, v = _qkv(D_H**0.25, seed=14, n=8)
    W = draw_orthogonal_features(32, D_H, torch.Generator().manual_seed(0))
    out = favor_attention(q.double(), k.double(), v.double(), W)
    assert out.dtype == torch.float64
    torch.testing.assert_close(out, favor_attention(q.double(), k.double(), v.double(), W.double()))


def test_feature_counts_are_validated() -> None:
    assert draw_orthogonal_features(1, 1, torch.Generator().manual_seed(0)).shape == (1, 1)
    assert draw_orthogonal_features(1, 4, torch.Generator().manual_seed(0)).shape == (1, 4)
    assert draw_orthogonal_features(3, 1, torch.Generator().manual_seed(0)).shape == (3, 1)
    for m, d_h in ((0, 4), (4, 0)):
        with pytest.raises(ValueError, match=rf"^m and d_h must be positive, got m={m}, d_h={d_h}$"):
            draw_orthogonal_features(m, d_h)


def test_shape_errors_name_the_shapes() -> None:
    q, k, v = _qkv(1.0, n=6)
    W = draw_orthogonal_features(8, D_H, torch.Generator().manual_seed(0))
    ndim = r"^q, k, v must be \(B, H, N, d_h\), got "
    for args, shapes in (
        ((q[0], k, v), "(2, 6, 16), (2, 2, 6, 16), (2, 2, 6, 16)"),
        ((q, k[0], v), "(2, 2, 6, 16), (2, 6, 16), (2, 2, 6, 16)"),
        ((q, k, v[0]), "(2, 2, 6, 16), (2, 2, 6, 16), (2, 6, 16)"),
    ):
        with pytest.raises(ValueError, match=ndim + re.escape(shapes) + "$"):
            exact_attention(*args)
    need = re.escape(": need (B, H, N, d_h), (B, H, S, d_h), (B, H, S, d_v)") + "$"
    for args, shapes in (
        ((q, k, v[:, :, :5]), "q (2, 2, 6, 16), k (2, 2, 6, 16), v (2, 2, 5, 16)"),
        ((q[:, :1], k, v), "q (2, 1, 6, 16), k (2, 2, 6, 16), v (2, 2, 6, 16)"),
        ((q[..., :8], k, v), "q (2, 2, 6, 8), k (2, 2, 6, 16), v (2, 2, 6, 16)"),
    ):
        with pytest.raises(ValueError, match="^incompatible " + re.escape(shapes) + need):
            exact_attention(*args)
    q3, k3, v3 = (torch.cat([t, t[:1]]) for t in (q, k, v))  # B = 3, H = 2, S = 6, d_h = 16
    bad = torch.ones(3, 7, dtype=torch.bool)
    msg = re.escape("key_mask must be bool (B, S) = (3, 6), got torch.bool (3, 7)")
    with pytest.raises(ValueError, match=msg):
        favor_attention(q3, k3, v3, W, bad)
    with pytest.raises(ValueError, match=msg):
        exact_attention(q3, k3, v3, bad)
    with pytest.raises(ValueError, match=r"^attention kind must be 'favor' or 'exact', got 'linear'$"):
        MultiheadAttention(32, 2, "linear", 8)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["favor", "exact"])
@torch.no_grad()
def test_module_is_projection_attention_projection_by_hand(kind: str) -> None:
    """forward = out(attention(split_heads(qkv(x)))) with heads merged back in (B, N, H * d_h) order; the
    initial features come from the given generator."""
    attn = MultiheadAttention(32, 4, kind, 4, torch.Generator().manual_seed(5))
    torch.testing.assert_close(attn.W, draw_orthogonal_features(4, 8, torch.Generator().manual_seed(5)))
    assert attn.kind == kind
    for p in attn.parameters():
        p.copy_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    x = torch.randn(2, 7, 32, generator=torch.Generator().manual_seed(6))
    mask = torch.ones(2, 7, dtype=torch.bool)
    mask[1, 5:] = False
    qkv = attn.qkv(x)
    heads = [qkv[..., i * 32 : (i + 1) * 32].reshape(2, 7, 4, 8).transpose(1, 2) for i in range(3)]
    if kind == "favor":
        y = favor_attention(*heads, attn.W, mask)
        assert float((y - exact_attention(*heads, mask)).abs().mean()) > 0.01  # 4 features: not exact
    else:
        y = exact_attention(*heads, mask)
    want = attn.out(torch.cat([y[:, h] for h in range(4)], dim=-1))
    torch.testing.assert_close(attn(x, mask), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("m", "d_h"), [(5, 4), (8, 4), (3, 7)])
def test_the_draw_takes_exactly_its_blocks_then_the_norms_from_the_generator(m, d_h):
    """The features are a fixed function of the seed: ceil(m / d_h) Gaussian (d_h, d_h) blocks, then one
    (m, d_h) Gaussian draw for the norms, and nothing else (a checkpoint's other layers draw next)."""
    got = draw_orthogonal_features(m, d_h, torch.Generator().manual_seed(11))
    g = torch.Generator().manual_seed(11)
    blocks = [torch.randn(d_h, d_h, generator=g) for _ in range(-(-m // d_h))]
    norms = torch.randn(m, d_h, generator=g).norm(dim=1)
    torch.testing.assert_close(got.norm(dim=1), norms, rtol=1e-5, atol=1e-6)
    for b, G in enumerate(blocks):
        rows = got[b * d_h : (b + 1) * d_h] / norms[b * d_h : (b + 1) * d_h, None]
        Q, R = torch.linalg.qr(G)
        want = (Q * torch.sgn(torch.diagonal(R))[None, :]).T[: rows.shape[0]]
        torch.testing.assert_close(rows, want, rtol=1e-5, atol=1e-6)
