"""Expert-conditioned policy: action scaling, condition eq. (4), batch immutability, sampling contract, golden
numbers.

Cases: normalization maps the robot box onto [-1, 1]^2 and round-trips for torch and numpy; c = [phi,
phi_E(k)] (and c = phi for MATT-Diff); compute_loss leaves its batch untouched; sampling is seeded, in the
box, and both samplers run; bad expert indices and missing keys raise; the seeded golden numbers of
tests/golden/regenerate_models.py are reproduced (see its docstring for when regenerating is legitimate).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from components.models.policy import ExpertConditionedPolicy, normalize_actions, unnormalize_actions
from params import load_profile, profile_path
from params.world import RobotParams

torch.set_num_threads(1)

_GOLDEN = Path(__file__).resolve().parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_models", _GOLDEN / "regenerate_models.py")
gm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gm)

ROBOT = RobotParams(v_max=13.0, omega_max=1.2)


def _policy(conditioned: bool = True, seed: int = 0) -> ExpertConditionedPolicy:
    return ExpertConditionedPolicy(
        gm.TINY,
        gm.HORIZONS,
        gm.ROBOT,
        gm.S,
        gm.J,
        gm.F,
        conditioned,
        generator=torch.Generator().manual_seed(seed),
    )


def _obs(batch: dict[str, torch.Tensor], n: int) -> dict[str, torch.Tensor]:
    return {key: batch[key][:n] for key in ("map", "targets", "target_mask")}


@pytest.mark.parametrize(
    ("raw", "normalized"),
    [
        ((0.0, -1.2), (-1.0, -1.0)),
        ((13.0, 1.2), (1.0, 1.0)),
        ((6.5, 0.0), (0.0, 0.0)),
        ((3.25, 0.6), (-0.5, 0.5)),
    ],
)
def test_normalization_maps_the_box(raw: tuple[float, float], normalized: tuple[float, float]) -> None:
    out = normalize_actions(torch.tensor([raw], dtype=torch.float64), ROBOT)
    np.testing.assert_allclose(out.numpy()[0], normalized, atol=1e-12)
    np.testing.assert_allclose(normalize_actions(np.array([raw]), ROBOT)[0], normalized, atol=1e-12)


def test_normalization_round_trips() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.rand(5, 16, 2, generator=g, dtype=torch.float64) * torch.tensor(
        [13.0, 2.4], dtype=torch.float64
    )
    a[..., 1] -= 1.2
    torch.testing.assert_close(unnormalize_actions(normalize_actions(a, ROBOT), ROBOT), a, rtol=0, atol=1e-12)
    x = np.random.default_rng(0).uniform(-1, 1, size=(7, 2))
    np.testing.assert_allclose(normalize_actions(unnormalize_actions(x, ROBOT), ROBOT), x, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        normalize_actions(torch.zeros(3, 3), ROBOT)


@torch.no_grad()
def test_condition_is_eq4_and_mattdiff_has_no_embedding() -> None:
    policy = _policy()
    batch = gm.batch_of(gm.SyntheticDemos(4), 4)
    phi = policy.features(batch)
    assert phi.shape == (4, gm.TINY.encoder.d)
    k = torch.tensor([0, 1, 2, 1])
    c = policy.condition(phi, k)
    assert c.shape == (4, gm.TINY.encoder.d + gm.TINY.policy.d_e)
    assert torch.equal(c[:, : phi.shape[1]], phi)
    assert torch.equal(c[:, phi.shape[1] :], policy.expert_embedding.weight[k])
    base = _policy(conditioned=False)
    assert base.expert_embedding is None
    assert torch.equal(base.condition(phi, None), phi)
    assert base.unet.global_cond_dim == gm.TINY.encoder.d


def test_compute_loss_does_not_mutate_its_batch() -> None:
    policy = _policy()
    batch = gm.batch_of(gm.SyntheticDemos(6), 6)
    before = {key: value.clone() for key, value in batch.items()}
    loss = policy.compute_loss(batch, torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss) and float(loss.detach()) > 0
    for key, value in batch.items():
        assert torch.equal(value, before[key]), key


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_sampling_is_seeded_and_in_the_action_box(sampler: str) -> None:
    policy = _policy().eval()
    obs = _obs(gm.batch_of(gm.SyntheticDemos(3), 3), 3)
    a1 = policy.sample_actions(obs, 1, torch.Generator().manual_seed(5), sampler=sampler)
    a2 = policy.sample_actions(
        obs, torch.tensor([1, 1, 1]), torch.Generator().manual_seed(5), sampler=sampler
    )
    a3 = policy.sample_actions(obs, 1, torch.Generator().manual_seed(6), sampler=sampler)
    assert a1.shape == (3, gm.T_PRED, 2)
    assert torch.equal(a1, a2) and not torch.equal(a1, a3)
    assert float(a1[..., 0].min()) >= 0.0 and float(a1[..., 0].max()) <= ROBOT.v_max
    assert float(a1[..., 1].abs().max()) <= ROBOT.omega_max + 1e-6


def test_ddim_deployment_deviation_calls_the_unet_ddim_steps_times(monkeypatch) -> None:
    """DEVIATION [P] alg:inference: both profiles deploy DDIM; DDPM (Algorithm 1) costs I_diff U-Net calls."""
    for name in ("smoke", "paper"):
        assert load_profile(profile_path(name)).models.diffusion.sampler == "ddim"
    policy = _policy().eval()
    calls = []
    bind = policy.unet.bind

    def counting_bind(c):
        eps = bind(c)

        def counted(a, t):
            calls.append(1)
            return eps(a, t)

        return counted

    monkeypatch.setattr(policy.unet, "bind", counting_bind)
    obs = _obs(gm.batch_of(gm.SyntheticDemos(1), 1), 1)
    diffusion = gm.TINY.diffusion
    for sampler, want in (("ddpm", diffusion.I_diff), ("ddim", diffusion.ddim_steps)):
        calls.clear()
        policy.sample_actions(obs, 0, torch.Generator().manual_seed(0), sampler=sampler)
        assert len(calls) == want, sampler
    assert diffusion.ddim_steps < diffusion.I_diff


def test_bad_expert_and_missing_keys_raise() -> None:
    policy = _policy()
    batch = gm.batch_of(gm.SyntheticDemos(2), 2)
    obs = _obs(batch, 2)
    with pytest.raises(ValueError, match="needs k"):
        policy.sample_actions(obs, None)
    with pytest.raises(ValueError, match=r"\{0, \.\.\., 2\}"):
        policy.sample_actions(obs, 3)
    with pytest.raises(ValueError, match="no expert index"):
        _policy(conditioned=False).sample_actions(obs, 0)
    with pytest.raises(ValueError, match="lacks keys"):
        policy.compute_loss({key: value for key, value in batch.items() if key != "actions"})
    bad = dict(batch, actions=batch["actions"][:, :3])
    with pytest.raises(ValueError, match="actions must be"):
        policy.compute_loss(bad)


def test_backward_compatibility_with_golden_numbers() -> None:
    """Seeded loss, grad norm, noise prediction, short training and sampled actions equal the golden file.

    If this fails after a change that was meant to alter these numbers, regenerate with
    tests/golden/regenerate_models.py (its docstring says when that is legitimate); otherwise find the
    regression.
    """
    want = json.loads((_GOLDEN / "models.json").read_text())
    got = gm.compute_golden()
    assert set(got) == set(want)
    for key in ("loss", "grad_norm", "param_sum", "train_loss_first", "train_loss_last"):
        assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-6), key
    for key in ("eps_hat", "actions_ddim", "actions_ddpm"):
        np.testing.assert_allclose(np.array(got[key]), np.array(want[key]), rtol=1e-4, atol=1e-4, err_msg=key)
