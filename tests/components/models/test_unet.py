"""1-D temporal U-Net: shapes for T_pred = 16 at 1-3 levels, FiLM conditioning acts, sinusoidal embedding
formula.

Cases: output shape equals input shape for every level count that divides T_pred; the condition and the
diffusion step both change the output (FiLM is wired); the step embedding equals its formula computed in a
plain loop; T_pred not divisible by 2^(L-1) and even kernels raise.
"""

from __future__ import annotations

import math

import pytest
import torch

from components.models.policy import init_parameters_
from components.models.unet import ConditionalUnet1D, sinusoidal_embedding

torch.set_num_threads(1)


def _unet(channels: tuple[int, ...], T_pred: int = 16) -> ConditionalUnet1D:
    net = ConditionalUnet1D(2, 12, channels, 5, 16, T_pred)
    init_parameters_(net, torch.Generator().manual_seed(0))
    return net


@pytest.mark.parametrize("channels", [(8,), (8, 16), (8, 16, 32)])
@torch.no_grad()
def test_output_shape_and_conditioning(channels: tuple[int, ...]) -> None:
    net = _unet(channels)
    g = torch.Generator().manual_seed(1)
    a, c = torch.randn(4, 16, 2, generator=g), torch.randn(4, 12, generator=g)
    i = torch.tensor([0, 3, 7, 9])
    out = net(a, i, c)
    assert out.shape == (4, 16, 2)
    assert float((net(a, i, c + 1.0) - out).abs().max()) > 1e-4
    assert float((net(a, i + 5, c) - out).abs().max()) > 1e-4
    # samples in a batch are independent (GroupNorm normalizes per sample)
    torch.testing.assert_close(net(a[:2], i[:2], c[:2]), out[:2], rtol=1e-5, atol=1e-6)


def test_sinusoidal_embedding_formula() -> None:
    i = torch.tensor([0, 1, 5, 99])
    dim = 8
    emb = sinusoidal_embedding(i, dim)
    for row, step in enumerate(i.tolist()):
        for j in range(dim // 2):
            w = math.exp(-math.log(10000.0) * j / (dim // 2 - 1))
            assert emb[row, j].item() == pytest.approx(math.sin(step * w), abs=1e-6)
            assert emb[row, dim // 2 + j].item() == pytest.approx(math.cos(step * w), abs=1e-6)


def test_invalid_configurations_raise() -> None:
    with pytest.raises(ValueError, match="divisible"):
        ConditionalUnet1D(2, 12, (8, 16, 32), 5, 16, T_pred=6)
    with pytest.raises(ValueError, match="odd"):
        ConditionalUnet1D(2, 12, (8,), 4, 16, T_pred=16)
    net = _unet((8, 16))
    with pytest.raises(ValueError, match="T_pred"):
        net(torch.zeros(2, 8, 2), torch.zeros(2, dtype=torch.long), torch.zeros(2, 12))
