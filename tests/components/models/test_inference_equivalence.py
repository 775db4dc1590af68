"""The U-Net's inference fast path (`ConditionalUnet1D.bind`) computes the same function as `forward`.

Cases: each time-major convolution helper equals the nn layer it replaces (stride 1 and 2, kernels 3-5, the
U-Net's transposed convolution); the bound noise predictor equals `forward` within 1e-5 for 1-3 levels, the
paper's sizes, batches of 1 and 3, and steps at both ends of the chain; whole DDIM and DDPM chains through the
fast path (what `sample_from_features` runs) end where the reference chains end; `bind` leaves its condition
untouched and rejects wrong shapes.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch
from torch import nn

from components.models.ddpm import ddim_sample, ddpm_sample
from components.models.policy import ExpertConditionedPolicy, init_parameters_
from components.models.unet import ConditionalUnet1D, _conv_tm, _conv_transpose_tm

torch.set_num_threads(1)

_GOLDEN = Path(__file__).resolve().parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_models", _GOLDEN / "regenerate_models.py")
gm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gm)

TOL = {"rtol": 1e-5, "atol": 1e-5}


def _unet(channels: tuple[int, ...], d_cond: int, kernel: int, step_embed: int, seed: int = 0):
    net = ConditionalUnet1D(2, d_cond, channels, kernel, step_embed, 16)
    init_parameters_(net, torch.Generator().manual_seed(seed))
    return net.eval()


@pytest.mark.parametrize(
    ("c_in", "c_out", "kernel", "stride", "padding"), [(3, 5, 5, 1, 2), (4, 4, 3, 2, 1), (2, 6, 3, 1, 1)]
)
@torch.no_grad()
def test_time_major_conv_equals_conv1d(c_in: int, c_out: int, kernel: int, stride: int, padding: int) -> None:
    conv = nn.Conv1d(c_in, c_out, kernel, stride=stride, padding=padding)
    x = torch.randn(2, c_in, 16, generator=torch.Generator().manual_seed(1))
    got = _conv_tm(x.transpose(1, 2).contiguous(), conv.weight, conv.bias, stride, padding)
    torch.testing.assert_close(got, conv(x).transpose(1, 2), **TOL)


@pytest.mark.parametrize("T", [1, 4, 8])
@torch.no_grad()
def test_time_major_conv_transpose_equals_conv_transpose1d(T: int) -> None:
    up = nn.ConvTranspose1d(6, 6, 4, stride=2, padding=1)
    x = torch.randn(2, 6, T, generator=torch.Generator().manual_seed(2))
    got = _conv_transpose_tm(x.transpose(1, 2).contiguous(), up)
    torch.testing.assert_close(got, up(x).transpose(1, 2), **TOL)


@pytest.mark.parametrize(
    ("channels", "d_cond", "kernel", "step_embed"),
    [((8,), 12, 5, 16), ((8, 16), 12, 3, 16), ((8, 16, 32), 20, 5, 8), ((64, 128, 256), 544, 5, 64)],
    ids=["1-level", "2-level", "3-level", "paper"],
)
@pytest.mark.parametrize("B", [1, 3])
@torch.no_grad()
def test_bound_eps_equals_forward(
    channels: tuple[int, ...], d_cond: int, kernel: int, step_embed: int, B: int
):
    net = _unet(channels, d_cond, kernel, step_embed)
    g = torch.Generator().manual_seed(3)
    a, c = torch.randn(B, 16, 2, generator=g), torch.randn(B, d_cond, generator=g)
    eps = net.bind(c)
    for step in (0, 7, 99):
        i = torch.full((B,), step, dtype=torch.long)
        want = net(a, i, c)
        torch.testing.assert_close(eps(a, i), want, **TOL)
    assert float(want.abs().max()) > 1e-2  # a network whose output were ~0 would pin nothing down


@pytest.mark.parametrize("conditioned", [True, False])
@torch.no_grad()
def test_sampling_chains_match_the_reference_path(conditioned: bool) -> None:
    policy = ExpertConditionedPolicy(
        gm.TINY,
        gm.HORIZONS,
        gm.ROBOT,
        gm.S,
        gm.J,
        gm.F,
        conditioned,
        generator=torch.Generator().manual_seed(5),
    ).eval()
    phi = torch.randn(2, gm.TINY.encoder.d, generator=torch.Generator().manual_seed(6))
    c = policy.condition(phi, torch.tensor([0, 2]) if conditioned else None)
    shape = (2, gm.T_PRED, 2)
    sched, clip = policy.schedule, gm.TINY.diffusion.clip_sample

    def reference(a: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return policy.unet(a, t, c)

    for sample in (
        lambda eps, g: ddim_sample(eps, shape, sched, gm.TINY.diffusion.ddim_steps, g, clip=clip),
        lambda eps, g: ddpm_sample(eps, shape, sched, g, clip=clip),
    ):
        want = sample(reference, torch.Generator().manual_seed(7))
        got = sample(policy.unet.bind(c), torch.Generator().manual_seed(7))
        torch.testing.assert_close(got, want, **TOL)


@torch.no_grad()
def test_bind_keeps_its_condition_and_checks_shapes() -> None:
    net = _unet((8, 16), 12, 5, 16)
    c = torch.randn(2, 12, generator=torch.Generator().manual_seed(8))
    before = c.clone()
    eps = net.bind(c)
    eps(torch.zeros(2, 16, 2), torch.zeros(2, dtype=torch.long))
    assert torch.equal(c, before)
    with pytest.raises(ValueError, match="c must be"):
        net.bind(torch.zeros(2, 11))
    with pytest.raises(ValueError, match="a must be"):
        eps(torch.zeros(1, 16, 2), torch.zeros(1, dtype=torch.long))
