"""Classifier-free guidance (ours, issue 22; components/models/policy.py): a null condition only when the
policy is trained with condition dropout, dropout that replaces the expert by the null index at its rate and
draws nothing without it, and guided sampling that is the conditioned policy at w = 1, the null-conditioned
one at w = 0 and their extrapolation in every denoising step otherwise."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from components.models.policy import ExpertConditionedPolicy

torch.set_num_threads(1)

_GOLDEN = Path(__file__).resolve().parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_models", _GOLDEN / "regenerate_models.py")
gm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gm)


def _policy(dropout: float, conditioned: bool = True) -> ExpertConditionedPolicy:
    p = gm.TINY.model_copy(
        update={"policy": gm.TINY.policy.model_copy(update={"condition_dropout": dropout})}
    )
    return ExpertConditionedPolicy(
        p, gm.HORIZONS, gm.ROBOT, gm.S, gm.J, gm.F, conditioned, generator=torch.Generator().manual_seed(0)
    ).eval()


def _obs(n: int) -> dict[str, torch.Tensor]:
    batch = gm.batch_of(gm.SyntheticDemos(n), n)
    return {key: batch[key] for key in ("map", "targets", "target_mask")}


def test_the_null_row_exists_only_with_condition_dropout():
    plain, cfg = _policy(0.0), _policy(0.2)
    assert plain.expert_embedding.num_embeddings == plain.K and not plain.has_null
    assert cfg.expert_embedding.num_embeddings == cfg.K + 1 and cfg.has_null
    assert not _policy(0.2, conditioned=False).has_null  # MATT-Diff has no condition to drop
    phi = torch.zeros(2, gm.TINY.encoder.d)
    with pytest.raises(ValueError, match="no null condition"):
        plain.null_condition(phi)
    null = cfg.null_condition(phi)
    assert torch.equal(null[:, gm.TINY.encoder.d :], cfg.expert_embedding.weight[cfg.K].expand(2, -1))


def test_dropout_replaces_experts_at_its_rate_and_draws_nothing_without_it():
    k = torch.arange(3).repeat(4000)
    g = torch.Generator().manual_seed(1)
    dropped = _policy(0.25).training_experts(k, g)
    null = dropped == 3
    assert abs(float(null.float().mean()) - 0.25) < 0.02
    assert torch.equal(dropped[~null], k[~null])
    g0 = torch.Generator().manual_seed(1)
    state = g0.get_state()
    assert torch.equal(_policy(0.0).training_experts(k, g0), k)
    assert torch.equal(g0.get_state(), state)  # the paper's policy consumes no draw
    with pytest.raises(ValueError, match="expert index must lie in"):
        _policy(0.25).training_experts(torch.tensor([3]), g)  # the null index is not an expert


def test_guidance_1_is_the_conditioned_policy_and_0_the_null_one():
    policy = _policy(0.3)
    obs = _obs(3)
    phi = policy.features(obs)
    sample = lambda k, w: policy.sample_from_features(  # noqa: E731
        phi, k, torch.Generator().manual_seed(4), "ddim", 4, guidance=w
    )
    assert torch.equal(
        sample(1, 1.0), policy.sample_from_features(phi, 1, torch.Generator().manual_seed(4), "ddim", 4)
    )
    # w = 0: eps_null alone, whatever the expert
    assert torch.allclose(sample(0, 0.0), sample(2, 0.0), atol=1e-6)
    assert not torch.allclose(sample(0, 1.0), sample(2, 1.0), atol=1e-6)
    assert not torch.allclose(sample(1, 3.0), sample(1, 1.0), atol=1e-6)


def test_guided_noise_prediction_is_the_extrapolation_in_every_step(monkeypatch):
    """With constant predictors eps_k = 1 and eps_null = 0.5, guidance w = 3 must denoise exactly as a single
    predictor 0.5 + 3 (1 - 0.5) = 2 does, in every one of the DDIM steps, with one call to each per step."""
    policy = _policy(0.3)
    phi = policy.features(_obs(2))
    null = policy.null_condition(phi)
    calls = {"k": 0, "null": 0}

    def constant_by_condition(c):
        is_null = torch.equal(c, null)

        def eps(a, i):
            calls["null" if is_null else "k"] += 1
            return torch.full_like(a, 0.5 if is_null else 1.0)

        return eps

    monkeypatch.setattr(policy.unet, "bind", constant_by_condition)
    guided = policy.sample_from_features(phi, 2, torch.Generator().manual_seed(0), "ddim", 5, guidance=3.0)
    assert calls == {"k": 5, "null": 5}
    monkeypatch.setattr(policy.unet, "bind", lambda c: lambda a, i: torch.full_like(a, 2.0))
    single = policy.sample_from_features(phi, 2, torch.Generator().manual_seed(0), "ddim", 5)
    assert torch.allclose(guided, single, atol=1e-6)


def test_guidance_needs_a_null_condition_and_an_expert():
    phi = torch.zeros(1, gm.TINY.encoder.d)
    with pytest.raises(ValueError, match="no null condition"):
        _policy(0.0).sample_from_features(phi, 0, torch.Generator().manual_seed(0), "ddim", 2, guidance=2.0)
    with pytest.raises(ValueError, match="needs an expert condition"):
        _policy(0.0, conditioned=False).sample_from_features(
            phi, None, torch.Generator().manual_seed(0), "ddim", 2, guidance=2.0
        )
