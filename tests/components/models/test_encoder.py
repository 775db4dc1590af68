"""Observation encoder phi_W, eq. (3): output layout, masking of target slots, the null token, both attention
kinds.

Cases: features are (B, d_map + d_target) with the map part first; masked slots (even NaN ones) do not change
the features, and garbage embeddings of masked tokens (after the MLP) change nothing, so attention
masks keys; an all-masked target set gives finite features that differ from a set with one valid slot; the
map branch sees the whole history; wrong shapes and dtypes raise naming the expected shape.
"""

from __future__ import annotations

import pytest
import torch

from components.models.encoder import ObservationEncoder
from components.models.policy import init_parameters_
from params.models import EncoderParams

torch.set_num_threads(1)

T_OBS, S, J, F = 2, 16, 3, 7
TINY = EncoderParams(
    d_map=16, d_target=24, cnn_channels=(8, 16), performer_layers=1, heads=2, favor_features=8, ff_mult=1
)


def _encoder(p: EncoderParams = TINY) -> ObservationEncoder:
    g = torch.Generator().manual_seed(0)
    enc = ObservationEncoder(p, T_OBS, S, J, F, g)
    init_parameters_(enc, g)
    return enc.eval()


def _obs(B: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, T_OBS, J, generator=g) > 0.5
    mask[0, 0, 0] = True
    return torch.rand(B, T_OBS, 4, S, S, generator=g), torch.randn(B, T_OBS, J, F, generator=g), mask


@pytest.mark.parametrize("attention", ["favor", "exact"])
@torch.no_grad()
def test_feature_layout_is_eq3(attention: str) -> None:
    enc = _encoder(TINY.model_copy(update={"attention": attention}))
    map_, targets, mask = _obs()
    phi = enc(map_, targets, mask)
    assert phi.shape == (3, TINY.d) == (3, 40)
    torch.testing.assert_close(phi[:, :16], enc.map(map_), rtol=0, atol=0)
    torch.testing.assert_close(phi[:, 16:], enc.target(targets, mask), rtol=0, atol=0)
    assert enc.map.n_tokens == (S // 4) ** 2


@torch.no_grad()
def test_masked_slots_do_not_change_features() -> None:
    enc = _encoder()
    map_, targets, mask = _obs()
    garbage = torch.where(mask[..., None], targets, torch.full_like(targets, float("nan")))
    torch.testing.assert_close(enc(map_, garbage, mask), enc(map_, targets, mask), rtol=0, atol=1e-6)
    other = targets.clone()
    other[0, 0, 0] += 1.0  # a valid slot: must matter
    assert float((enc(map_, other, mask) - enc(map_, targets, mask)).abs().max()) > 1e-4


@pytest.mark.parametrize("attention", ["favor", "exact"])
@torch.no_grad()
def test_attention_masks_keys_garbage_tokens_after_the_mlp_change_nothing(attention: str) -> None:
    """Masked slots are zeroed before the MLP, so every masked token would still be the same embedding
    mlp(0) + time[t]; an attention that ignored the key mask would then pass the input-garbage case. Here
    the masked tokens' embeddings themselves are replaced with garbage (a hook on the MLP's output): only a
    key mask keeps them out of the null token's output."""
    p = TINY.model_copy(update={"target_attention": attention, "target_layers": 2})
    enc = _encoder(p)
    map_, targets, mask = _obs()
    clean = enc(map_, targets, mask)
    g = torch.Generator().manual_seed(4)

    def garbage(module: torch.nn.Module, args: tuple, out: torch.Tensor) -> torch.Tensor:
        noise = 5.0 * torch.randn(out.shape, generator=g)
        return torch.where(mask[..., None], out, noise)

    handle = enc.target.mlp.register_forward_hook(garbage)
    try:
        dirty = enc(map_, targets, mask)
        valid_changed = targets.clone()
        valid_changed[0, 0, 0] += 1.0
        still_matters = enc(map_, valid_changed, mask)
    finally:
        handle.remove()
    torch.testing.assert_close(dirty, clean, rtol=0, atol=1e-5)
    assert float((still_matters - clean).abs().max()) > 1e-4


@torch.no_grad()
def test_all_masked_target_set_gives_finite_features() -> None:
    enc = _encoder()
    map_, targets, _ = _obs()
    none = torch.zeros(3, T_OBS, J, dtype=torch.bool)
    phi = enc(map_, targets * float("nan"), none)
    assert bool(torch.isfinite(phi).all())
    one = none.clone()
    one[:, -1, 0] = True
    assert float((enc(map_, targets, one)[:, 16:] - phi[:, 16:]).abs().max()) > 1e-4


def test_every_history_frame_matters_and_gradients_reach_both_branches() -> None:
    enc = _encoder().train()
    map_, targets, mask = _obs()
    early = map_.clone()
    early[:, 0] = 1 - early[:, 0]
    with torch.no_grad():
        assert float((enc(early, targets, mask) - enc(map_, targets, mask)).abs().max()) > 1e-4
    enc(map_, targets, mask).pow(2).sum().backward()
    assert float(enc.map.stem[0].weight.grad.abs().sum()) > 0
    assert float(enc.target.mlp[0].weight.grad.abs().sum()) > 0
    assert float(enc.target.null.grad.abs().sum()) > 0


def test_bad_inputs_raise() -> None:
    enc = _encoder()
    map_, targets, mask = _obs()
    with pytest.raises(ValueError, match=r"map must have shape"):
        enc(map_[:, :1], targets, mask)
    with pytest.raises(ValueError, match=r"targets must have shape"):
        enc(map_, targets[..., :5], mask)
    with pytest.raises(TypeError, match="bool"):
        enc(map_, targets, mask.float())
