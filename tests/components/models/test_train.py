"""Training loop, checkpoints and feature extraction.

Cases: on synthetic demonstrations whose actions depend on k and on the observation, a tiny policy's loss
drops below half its start within 500 steps and samples for different k on one observation differ far more
than samples for one k; training is seeded; checkpoints round-trip with atol = 0, load with
torch.load(weights_only=True), and missing or mismatched files raise CheckpointError naming the folder;
extract_features equals the policy's own features; a non-finite loss raises.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from components.models.policy import normalize_actions
from components.models.train import (
    CONFIG_FILE,
    TRAINED_DIFFUSION_FIELDS,
    WEIGHTS_FILE,
    CheckpointError,
    TrainResult,
    cpu_has_bf16,
    extract_features,
    load_policy,
    resolve_precision,
    save_checkpoint,
    train_policy,
)

torch.set_num_threads(1)

_GOLDEN = Path(__file__).resolve().parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_models", _GOLDEN / "regenerate_models.py")
gm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gm)


def _params(steps: int):
    return gm.TINY.model_copy(update={"train": gm.TINY.train.model_copy(update={"steps": steps})})


@pytest.fixture(scope="module")
def trained() -> TrainResult:
    return train_policy(gm.SyntheticDemos(192), _params(500), gm.HORIZONS, gm.ROBOT, conditioned=True)


@pytest.mark.slow
def test_policy_learns_expert_dependent_actions(trained: TrainResult, tmp_path: Path) -> None:
    losses = np.array(trained.losses)
    assert len(losses) == 500
    assert losses[-50:].mean() < 0.5 * losses[:10].mean()
    policy = load_policy(save_checkpoint(trained, tmp_path / "ckpt"))
    data = gm.SyntheticDemos(6, seed=7)
    obs = {key: value[:1].expand(24, *value.shape[1:]) for key, value in gm.batch_of(data, 1).items()}
    obs = {key: obs[key] for key in ("map", "targets", "target_mask")}
    # The synthetic v depends on k only (0.9, 0.2, 0.5 v_max = 0.8, -0.6, 0.0 normalized); omega also depends
    # on the observation, which the tiny model fits only partly in 500 steps: the separation is measured on v.
    v = [
        normalize_actions(policy.sample_actions(obs, k, torch.Generator().manual_seed(k)), gm.ROBOT)[..., 0]
        for k in range(3)
    ]
    between = min(abs(float(v[i].mean() - v[j].mean())) for i in range(3) for j in range(i + 1, 3))
    within = max(float(x.std()) for x in v)
    assert between > 2 * within
    assert float(v[0].mean()) > float(v[1].mean()) + 0.8


def test_training_is_seeded() -> None:
    data = gm.SyntheticDemos(40)
    r1 = train_policy(data, _params(4), gm.HORIZONS, gm.ROBOT, conditioned=False)
    r2 = train_policy(data, _params(4), gm.HORIZONS, gm.ROBOT, conditioned=False)
    assert r1.losses == r2.losses
    assert all(torch.equal(r1.ema_state[k], r2.ema_state[k]) for k in r1.ema_state)
    other = _params(4).model_copy(update={"train": _params(4).train.model_copy(update={"seed": 1})})
    r3 = train_policy(data, other, gm.HORIZONS, gm.ROBOT, conditioned=False)
    assert r3.losses != r1.losses
    assert r1.config["conditioned"] is False and (r1.config["S"], r1.config["J"], r1.config["F"]) == (
        16,
        3,
        7,
    )
    assert not any(k.startswith("expert_embedding") for k in r1.state)


def test_checkpoint_round_trips_exactly(tmp_path: Path) -> None:
    result = train_policy(gm.SyntheticDemos(40), _params(3), gm.HORIZONS, gm.ROBOT, conditioned=True)
    folder = save_checkpoint(result, tmp_path / "ckpt")
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "loss_curve.json", "model.pt"]
    raw = torch.load(folder / WEIGHTS_FILE, weights_only=True)
    assert set(raw) == {"ema", "raw"}
    for ema, state in ((True, result.ema_state), (False, result.state)):
        policy = load_policy(folder, ema=ema)
        loaded = policy.state_dict()
        assert set(loaded) == set(state)
        for key, value in state.items():
            torch.testing.assert_close(loaded[key], value, rtol=0, atol=0)
    policy = load_policy(folder)
    obs = {key: value for key, value in gm.batch_of(gm.SyntheticDemos(2), 2).items() if key != "actions"}
    obs.pop("expert")
    twin = load_policy(folder)
    torch.testing.assert_close(
        policy.sample_actions(obs, 1, torch.Generator().manual_seed(0)),
        twin.sample_actions(obs, 1, torch.Generator().manual_seed(0)),
        rtol=0,
        atol=0,
    )
    assert not any(name.startswith(".") for name in (p.name for p in folder.iterdir()))


def test_checkpoint_neither_reads_nor_records_the_deployment_sampler(tmp_path: Path) -> None:
    """sampler and ddim_steps are the evaluation's choice: two profiles that differ only there train the
    same network into the same checkpoint, and a loaded checkpoint samples by eq. (7) unless told."""
    data = gm.SyntheticDemos(40)
    base = _params(2)
    other = base.model_copy(
        update={"diffusion": base.diffusion.model_copy(update={"sampler": "ddpm", "ddim_steps": 3})}
    )
    r1 = train_policy(data, base, gm.HORIZONS, gm.ROBOT, conditioned=True)
    r2 = train_policy(data, other, gm.HORIZONS, gm.ROBOT, conditioned=True)
    assert r1.config == r2.config and r1.losses == r2.losses
    assert set(r1.config["models"]["diffusion"]) == set(TRAINED_DIFFUSION_FIELDS)
    policy = load_policy(save_checkpoint(r1, tmp_path / "ckpt"))
    assert (policy.p.diffusion.sampler, policy.p.diffusion.ddim_steps) == ("ddpm", base.diffusion.I_diff)


def test_load_errors_name_the_folder(tmp_path: Path) -> None:
    result = train_policy(gm.SyntheticDemos(40), _params(1), gm.HORIZONS, gm.ROBOT, conditioned=True)
    folder = save_checkpoint(result, tmp_path / "ckpt")
    (folder / WEIGHTS_FILE).rename(folder / "moved.pt")
    with pytest.raises(CheckpointError, match=rf"{folder}.*model\.pt"):
        load_policy(folder)
    (folder / "moved.pt").rename(folder / WEIGHTS_FILE)
    config = json.loads((folder / CONFIG_FILE).read_text())
    config["models"]["encoder"]["d_map"] = 24
    (folder / CONFIG_FILE).write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match=str(folder)):
        load_policy(folder)


def test_extract_features_matches_policy_features(tmp_path: Path) -> None:
    result = train_policy(gm.SyntheticDemos(40), _params(2), gm.HORIZONS, gm.ROBOT, conditioned=True)
    policy = load_policy(save_checkpoint(result, tmp_path / "c"))
    data = gm.SyntheticDemos(11, seed=3)
    feats = extract_features(policy, data, batch_size=4)
    assert feats.shape == (11, gm.TINY.encoder.d) and feats.dtype == np.float32
    with torch.no_grad():
        direct = policy.features(gm.batch_of(data, 11)).numpy()
    np.testing.assert_allclose(feats, direct, rtol=1e-5, atol=1e-6)


def test_non_finite_loss_raises() -> None:
    data = gm.SyntheticDemos(8)
    data.actions[:] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        train_policy(data, _params(2), gm.HORIZONS, gm.ROBOT, conditioned=True)


def test_malformed_dataset_raises() -> None:
    class Bad(torch.utils.data.Dataset):
        def __len__(self) -> int:
            return 1

        def __getitem__(self, n: int) -> dict[str, torch.Tensor]:
            return {"map": torch.zeros(2, 4, 16, 16)}

    with pytest.raises(ValueError, match="lacks"):
        train_policy(Bad(), _params(1), gm.HORIZONS, gm.ROBOT, conditioned=True)


# ---- precision (TrainParams.precision) ---------------------------------------------------------------------

CPUINFO_AMX = "processor\t: 0\nflags\t\t: fpu sse avx512f avx512_bf16 amx_bf16 amx_tile\n"
CPUINFO_PLAIN = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f\n"


@pytest.mark.parametrize(
    "text, expected",
    [(CPUINFO_AMX, True), (CPUINFO_PLAIN, False), ("flags : avx512_bf16\n", True), ("", False)],
)
def test_cpu_bf16_is_read_from_the_cpuinfo_flags(text: str, expected: bool) -> None:
    assert cpu_has_bf16(text) is expected


def test_precision_resolves_auto_and_rejects_unknown_names(monkeypatch) -> None:
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    import components.models.train as train_mod

    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda: True)
    assert resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    with pytest.raises(ValueError, match="train.precision"):
        resolve_precision("fp16", "cpu")


def _with_precision(steps: int, precision: str):
    p = _params(steps)
    return p.model_copy(update={"train": p.train.model_copy(update={"precision": precision})})


BF16_LOSS_RTOL = 0.15
"""bf16 and fp32 runs may end apart by this fraction of the fp32 loss (mean of the last 50 steps)."""


@pytest.mark.slow
def test_bf16_training_reaches_the_fp32_loss(trained: TrainResult) -> None:
    """Same seed, data and 500 steps as `trained` (fp32): the bf16-autocast run ends at the same loss within
    BF16_LOSS_RTOL, and both fall below half the starting loss. On a CPU without bf16 instructions torch
    emulates bf16, slower but the same arithmetic (allowed here: the golden model is small), so the test
    runs everywhere."""
    bf16 = train_policy(
        gm.SyntheticDemos(192),
        _with_precision(500, "bf16"),
        gm.HORIZONS,
        gm.ROBOT,
        conditioned=True,
        allow_emulated_bf16=True,
    )
    assert trained.config["train_precision"] == "fp32" and bf16.config["train_precision"] == "bf16"
    fp32_end, bf16_end = np.mean(trained.losses[-50:]), np.mean(bf16.losses[-50:])
    assert bf16_end < 0.5 * np.mean(bf16.losses[:10])
    assert abs(bf16_end - fp32_end) <= BF16_LOSS_RTOL * fp32_end
    assert bf16.losses != trained.losses  # autocast really ran in bf16
    assert all(v.dtype == torch.float32 for v in bf16.ema_state.values() if v.is_floating_point())


def test_bf16_on_a_cpu_without_bf16_instructions_is_refused_before_any_step(monkeypatch) -> None:
    """Emulated bf16 is about 24 x slower than fp32 at paper sizes: a profile that names bf16 fails at once on
    such a CPU, naming the param, unless emulation is asked for; 'auto' falls back to fp32 there."""
    import components.models.train as train_mod

    def two_steps(precision: str, **kwargs) -> TrainResult:
        return train_policy(
            gm.SyntheticDemos(40),
            _with_precision(2, precision),
            gm.HORIZONS,
            gm.ROBOT,
            conditioned=True,
            **kwargs,
        )

    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda: False)
    steps: list[int] = []
    with pytest.raises(ValueError, match=r"models\.train\.precision is 'bf16'.*avx512_bf16"):
        two_steps("bf16", log=lambda step, loss: steps.append(step))
    assert steps == []
    emulated = two_steps("bf16", allow_emulated_bf16=True)
    auto = two_steps("auto")
    assert emulated.config["train_precision"] == "bf16" and auto.config["train_precision"] == "fp32"
    # The same machine told it has the flags: the check refuses nothing and changes no arithmetic.
    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda: True)
    flagged = two_steps("bf16")
    assert flagged.config["train_precision"] == "bf16" and flagged.losses == emulated.losses


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")
@pytest.mark.parametrize("precision", ["fp32", "auto"])
def test_training_on_cuda_learns_and_returns_cpu_weights(precision: str) -> None:
    """The CUDA path (device='cuda', AMP bf16 where the GPU has it): the loss falls and the checkpoint's
    tensors come back on the CPU, loadable as any other."""
    result = train_policy(
        gm.SyntheticDemos(192),
        _with_precision(300, precision),
        gm.HORIZONS,
        gm.ROBOT,
        conditioned=True,
        device="cuda",
    )
    assert np.mean(result.losses[-30:]) < 0.5 * np.mean(result.losses[:10])
    assert result.config["train_precision"] == (
        "fp32" if precision == "fp32" else resolve_precision("auto", "cuda")
    )
    assert all(v.device.type == "cpu" for v in result.ema_state.values())


def test_snapshots_are_the_ema_weights_after_their_steps_and_round_trip(tmp_path: Path) -> None:
    from components.models.checkpoint import PolicyCheckpoint

    data = gm.SyntheticDemos(40)
    p = _params(6).model_copy(
        update={"train": _params(6).train.model_copy(update={"snapshot_steps": (2, 5)})}
    )
    result = train_policy(data, p, gm.HORIZONS, gm.ROBOT, conditioned=True)
    assert sorted(result.snapshots) == [2, 5]
    # keeping snapshots changes nothing else: the final weights equal a run without them
    plain = train_policy(data, _params(6), gm.HORIZONS, gm.ROBOT, conditioned=True)
    assert all(torch.equal(result.ema_state[k], plain.ema_state[k]) for k in result.ema_state)
    assert not all(torch.equal(result.snapshots[2][k], result.ema_state[k]) for k in result.ema_state)
    ckpt = PolicyCheckpoint.from_training(result)
    ckpt.save(tmp_path)
    back = PolicyCheckpoint.load(tmp_path)
    assert back.snapshot_steps == ckpt.snapshot_steps == [2, 5]
    for step in (2, 5):
        fresh, loaded = ckpt.snapshot(step).state_dict(), back.snapshot(step).state_dict()
        for key, value in result.snapshots[step].items():
            torch.testing.assert_close(fresh[key], value, rtol=0, atol=0)
            torch.testing.assert_close(loaded[key], value, rtol=0, atol=0)
    with pytest.raises(CheckpointError, match="no snapshot at step 3.*\\[2, 5\\]"):
        back.snapshot(3)
    with pytest.raises(KeyError, match="no snapshot at step 4"):
        ckpt.snapshot(4)


@pytest.mark.parametrize("steps", [(0,), (6,), (3, 2), (2, 2)])
def test_snapshot_steps_outside_training_fail_at_load(steps) -> None:
    with pytest.raises(ValueError, match="snapshot_steps"):
        gm.TINY.train.model_copy(update={"steps": 6}).model_validate(
            {**gm.TINY.train.model_dump(), "steps": 6, "snapshot_steps": steps}
        )
