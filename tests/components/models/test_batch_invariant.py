"""Batch invariance of the inference path: a row computed inside a batch equals the same row computed alone.

Lockstep evaluation relies on it (components/models/batch_invariant.py says why CPU kernels break it unless
GEMMs and convolutions are padded). Checked bit for bit at the network sizes of every profile, for the
encoder phi_W, the U-Net's inference path, and both samplers with one generator per row.
"""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from components.models import batch_invariant as bi
from components.models.ddpm import ddpm_sample, make_schedule, randn
from components.models.policy import ExpertConditionedPolicy
from components.world.observation import TARGET_FEATURES
from params.profile import load_profile, profile_path

B = 5


def _profile_models(name):
    profile = load_profile(profile_path(name))
    return profile, profile.models


@pytest.fixture(scope="module", params=["smoke", "paper", "paper-exact-attention"])
def policy(request):
    name = request.param.removesuffix("-exact-attention")
    profile, models = _profile_models(name)
    if request.param.endswith("exact-attention"):
        models = models.model_copy(
            update={"encoder": models.encoder.model_copy(update={"attention": "exact"})}
        )
    S, J = profile.world.observation.map_px, profile.world.targets.n_max
    pol = ExpertConditionedPolicy(
        models,
        profile.horizons,
        profile.world.robot,
        S,
        J,
        TARGET_FEATURES,
        generator=torch.Generator().manual_seed(3),
    )
    return pol.eval()


def _obs(policy, seed=0):
    g = torch.Generator().manual_seed(seed)
    enc = policy.encoder
    m = (torch.rand(B, enc.T_obs, 4, enc.S, enc.S, generator=g) > 0.5).float()
    targets = torch.randn(B, enc.T_obs, enc.J, enc.F, generator=g)
    mask = torch.rand(B, enc.T_obs, enc.J, generator=g) > 0.3
    mask[1] = False  # an episode that has detected nothing yet
    return m, targets, mask


def _rows(fn, *xs):
    """fn on every row alone, concatenated."""
    return torch.cat([fn(*(x[b : b + 1] for x in xs)) for b in range(B)])


@torch.inference_mode()
def test_encoder_rows_do_not_depend_on_the_batch(policy):
    m, targets, mask = _obs(policy)
    batched = policy.encoder(m, targets, mask)
    torch.testing.assert_close(batched, _rows(policy.encoder, m, targets, mask), rtol=0, atol=0)
    torch.testing.assert_close(batched[:2], policy.encoder(m[:2], targets[:2], mask[:2]), rtol=0, atol=0)


@torch.inference_mode()
def test_unet_inference_path_rows_do_not_depend_on_the_batch(policy):
    g = torch.Generator().manual_seed(1)
    c = torch.randn(B, policy.unet.global_cond_dim, generator=g)
    a = torch.randn(B, policy.T_pred, 2, generator=g)
    i = torch.tensor([0, 3, 7, 20, policy.schedule.I_diff - 1])
    batched = policy.unet.bind(c)(a, i)
    alone = _rows(lambda cb, ab, ib: policy.unet.bind(cb)(ab, ib), c, a, i)
    torch.testing.assert_close(batched, alone, rtol=0, atol=0)
    # ... and the fast path is still the network of `forward` (float32 rounding apart).
    torch.testing.assert_close(batched, policy.unet(a, i, c), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
@torch.inference_mode()
def test_sampling_with_a_generator_per_row_equals_each_row_sampled_alone(policy, sampler):
    phi = policy.encoder(*_obs(policy, seed=2))
    k = torch.tensor([0, 1, 2, 0, 1]) if policy.conditioned else None
    steps = 4 if sampler == "ddpm" else None

    def gens(seeds):
        return [torch.Generator().manual_seed(s) for s in seeds]

    if sampler == "ddpm":  # a short chain (the same code path as I_diff steps): fresh noise in every step
        eps = policy.unet.bind(policy.condition(phi, k))
        short = make_schedule(steps, policy.p.diffusion.schedule)
        batched = ddpm_sample(eps, (B, policy.T_pred, 2), short, gens(range(B)), clip=True)
        alone = torch.cat(
            [
                ddpm_sample(
                    policy.unet.bind(policy.condition(phi[b : b + 1], None if k is None else k[b : b + 1])),
                    (1, policy.T_pred, 2),
                    short,
                    gens([b]),
                    clip=True,
                )
                for b in range(B)
            ]
        )
    else:
        batched = policy.sample_from_features(phi, k, gens(range(B)), "ddim", 10)
        alone = torch.cat(
            [
                policy.sample_from_features(
                    phi[b : b + 1], None if k is None else k[b : b + 1], gens([b]), "ddim", 10
                )
                for b in range(B)
            ]
        )
    torch.testing.assert_close(batched, alone, rtol=0, atol=0)


def test_per_row_generators_draw_each_row_as_a_batch_of_one():
    got = randn((3, 4, 2), [torch.Generator().manual_seed(s) for s in (5, 6, 7)])
    for b, s in enumerate((5, 6, 7)):
        torch.testing.assert_close(
            got[b : b + 1], torch.randn((1, 4, 2), generator=torch.Generator().manual_seed(s))
        )
    with pytest.raises(ValueError, match="one generator per row"):
        randn((3, 4, 2), [torch.Generator()])


@pytest.mark.parametrize("rows", [1, 3, 15, 16, 40])
def test_padded_kernels_compute_the_plain_ops(rows):
    g = torch.Generator().manual_seed(rows)
    x, w, b = (
        torch.randn(rows, 300, generator=g),
        torch.randn(70, 300, generator=g),
        torch.randn(70, generator=g),
    )
    torch.testing.assert_close(bi.linear(x, w, b), F.linear(x, w, b), rtol=1e-5, atol=1e-4)
    bias2 = torch.randn(rows, 70, generator=g)
    torch.testing.assert_close(
        bi.addmm_rows(bias2, x, w.t()), torch.addmm(bias2, x, w.t()), rtol=1e-5, atol=1e-4
    )
    assert bi.linear(x.reshape(rows, 3, 100)[..., :100], w[:, :100]).shape == (rows, 3, 70)
    conv = torch.nn.Conv2d(4, 6, 3, stride=2, padding=1)
    img = torch.randn(min(rows, 3), 4, 9, 9, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(bi.conv2d(conv, img), conv(img), rtol=1e-5, atol=1e-5)


def test_fast_mish_matches_torch_mish_over_the_whole_range():
    x = torch.cat(
        [torch.linspace(-60, 60, 10001), torch.tensor([0.0, -1e-8, 1e-8, 19.99, 20.0, 20.01, 88.0, 1e4])]
    )
    torch.testing.assert_close(bi.mish(x.clone()), F.mish(x), rtol=2e-6, atol=1e-7)
    assert np.isfinite(bi.mish(torch.tensor([1e30, -1e30])).numpy()).all()


def test_the_training_mish_has_the_true_gradient():
    x = torch.linspace(-6.0, 24.0, 61, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(bi.Mish(), (x,))
    y = torch.randn(4, 7, dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(bi.Mish()(y), F.mish(y))
    with torch.no_grad():
        torch.testing.assert_close(bi.Mish()(y), F.mish(y))
