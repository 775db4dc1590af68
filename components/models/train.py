"""Training loop for eq. (6) `eq:diffusion_loss`, self-describing checkpoints, frozen-feature extraction.

`train_policy` jointly optimizes the U-Net theta, the encoder W and the expert embedding E (eq. (4) `eq:c_n`)
with AdamW, a linear warm-up then cosine learning-rate decay (Chi et al.'s recipe [MD]), and an exponential
moving average of the weights that deployment and the selectors use. `TrainParams.precision` chooses the
forward pass: fp32, or bf16 autocast (matmuls and convolutions in bfloat16, weights, gradients, optimizer
state and EMA in fp32; no loss scaling is needed with bf16's fp32 exponent range); 'auto' picks bf16 where
the hardware has it (`resolve_precision`). Every random draw comes from torch
Generators seeded by `TrainParams.seed`: one (CPU) for the initial weights and FAVOR+ features, one (CPU) for
the batch order, one (on the training device) for diffusion steps and noise, one (CPU) for FAVOR+ redraws.

A checkpoint folder holds `model.pt` (a dict {"ema": state_dict, "raw": state_dict} of tensors only, loadable
with `torch.load(weights_only=True)`), `config.json` (the params slices as JSON and the input shapes, enough
to rebuild the network) and `loss_curve.json`. Files are written under a temporary name and moved into place
with `os.replace`, so a folder never holds a half-written file.
"""

from __future__ import annotations

import copy
import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler

from components.experts.experts import K
from components.models.favor import MultiheadAttention
from components.models.policy import BATCH_KEYS, OBS_KEYS, ExpertConditionedPolicy
from params.horizons import HorizonParams
from params.models import ModelParams
from params.world import RobotParams

__all__ = [
    "CONFIG_FILE",
    "cpu_flags",
    "cpu_has_bf16",
    "emulated_bf16_refusal",
    "resolve_precision",
    "CheckpointError",
    "LOSS_FILE",
    "WEIGHTS_FILE",
    "TrainResult",
    "extract_features",
    "load_policy",
    "policy_from_config",
    "save_checkpoint",
    "train_policy",
]

WEIGHTS_FILE = "model.pt"
CONFIG_FILE = "config.json"
LOSS_FILE = "loss_curve.json"
SNAPSHOT_DIR = "snapshots"
"""Subfolder of the EMA snapshots along training (`train.snapshot_steps`)."""
FORMAT_VERSION = 1
"""Bumped when the config layout or the state-dict keys change meaning."""
TRAINED_DIFFUSION_FIELDS = ("I_diff", "schedule", "clip_sample")
"""The DiffusionParams a network is trained with. `sampler` and `ddim_steps` are chosen by whoever samples
(the evaluation passes them), so training neither reads them nor records them in a checkpoint: editing the
deployment sampler never changes a checkpoint."""


class CheckpointError(ValueError):
    """A checkpoint folder is missing files or does not match the network its config describes."""


@dataclass(frozen=True)
class TrainResult:
    """Outcome of `train_policy`."""

    ema_state: dict[str, torch.Tensor]
    """EMA weights (CPU tensors), the ones deployment and the selectors use."""
    state: dict[str, torch.Tensor]
    """Raw weights after the last optimizer step (CPU tensors)."""
    config: dict[str, Any]
    """JSON-serialisable: params slices (models, horizons, robot), conditioned, K, input shapes S, J, F, and
    train_precision (the forward precision that ran)."""
    losses: list[float]
    """Training loss of every optimizer step."""
    snapshots: dict[int, dict[str, torch.Tensor]] = field(default_factory=dict)
    """EMA weights after each of `train.snapshot_steps` optimizer steps (CPU tensors), by step."""


def cpu_flags(cpuinfo: str | None = None) -> frozenset[str]:
    """The CPU's feature flags, from the `flags` lines of /proc/cpuinfo.

    Args:
        cpuinfo: the text of /proc/cpuinfo (read from the file when None; no file, e.g. not Linux: none).
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return frozenset()
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[1].split())
    return frozenset(flags)


def cpu_has_bf16(cpuinfo: str | None = None) -> bool:
    """Whether the CPU has bf16 instructions: the `amx_bf16` or `avx512_bf16` flag of /proc/cpuinfo.

    Args:
        cpuinfo: the text of /proc/cpuinfo (read from the file when None; no file, e.g. not Linux: False).
    """
    return bool(cpu_flags(cpuinfo) & {"amx_bf16", "avx512_bf16"})


def emulated_bf16_refusal(precision: str, device: torch.device | str) -> str | None:
    """Why training at `precision` on `device` is refused, or None: bf16 on a CPU without bf16 instructions,
    which torch emulates in software (the same arithmetic, 24 x slower than fp32 at paper sizes on an
    AVX2-only AMD EPYC, BENCHMARKS.md). `train_policy` raises it before any step; `pipeline.preflight`
    prints it before a run starts."""
    device = torch.device(device)
    if device.type != "cpu" or resolve_precision(precision, device) != "bf16" or cpu_has_bf16():
        return None
    return (
        "models.train.precision is 'bf16', but this CPU has neither the avx512_bf16 nor the amx_bf16 flag "
        "(/proc/cpuinfo): torch would emulate bf16, about 24 x slower than fp32 at paper sizes "
        "(benchmarks/bench_training.py). Set models.train.precision to 'auto' (fp32 on this CPU) or 'fp32' "
        "in a copy of the profile (MATT_PROFILE=path/to/copy.yaml), or run on a CPU with bf16 instructions "
        "or a GPU."
    )


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """'fp32' or 'bf16' for `TrainParams.precision` on `device` ('auto': bf16 where the hardware has it).

    Raises:
        ValueError: on a precision other than 'fp32', 'bf16', 'auto'.
    """
    if precision in ("fp32", "bf16"):
        return precision
    if precision != "auto":
        raise ValueError(f"train.precision must be 'fp32', 'bf16' or 'auto', got {precision!r}")
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and cpu_has_bf16() else "fp32"


def policy_from_config(
    config: dict[str, Any], generator: torch.Generator | None = None
) -> ExpertConditionedPolicy:
    """Build an (untrained) policy from a checkpoint config (see `TrainResult.config`)."""
    if config.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint format_version {config.get('format_version')} != {FORMAT_VERSION}")
    trained = {f: config["models"]["diffusion"][f] for f in TRAINED_DIFFUSION_FIELDS}
    # A checkpoint records no deployment sampler (older ones did; it is ignored): a caller that names none
    # samples by eq. (7), and 'ddim' without a step count runs all I_diff steps.
    diffusion = {**trained, "sampler": "ddpm", "ddim_steps": trained["I_diff"]}
    return ExpertConditionedPolicy(
        ModelParams.model_validate({**config["models"], "diffusion": diffusion}),
        HorizonParams.model_validate(config["horizons"]),
        RobotParams.model_validate(config["robot"]),
        S=int(config["S"]),
        J=int(config["J"]),
        F=int(config["F"]),
        conditioned=bool(config["conditioned"]),
        K=int(config["K"]),
        generator=generator,
    )


def _input_shapes(dataset: Dataset) -> tuple[int, int, int]:
    """S, J, F from the first item; raises ValueError naming the expected item layout."""
    if len(dataset) == 0:  # type: ignore[arg-type]
        raise ValueError("the training dataset is empty")
    item = dataset[0]
    missing = [key for key in BATCH_KEYS if key not in item]
    if missing:
        raise ValueError(f"dataset items must be dicts with keys {BATCH_KEYS}; item 0 lacks {missing}")
    map_shape, tgt_shape = tuple(item["map"].shape), tuple(item["targets"].shape)
    if len(map_shape) != 4 or map_shape[1] != 4 or map_shape[2] != map_shape[3] or len(tgt_shape) != 3:
        raise ValueError(
            f"items need map (T_obs, 4, S, S) and targets (T_obs, J, F), got {map_shape}, {tgt_shape}"
        )
    return map_shape[-1], tgt_shape[1], tgt_shape[2]


def _batches(
    dataset: Dataset, batch_size: int, generator: torch.Generator, workers: int = 0, pin: bool = False
) -> Iterator[dict[str, torch.Tensor]]:
    """Endless shuffled mini-batches (a fresh seeded permutation per epoch).

    The permutation is drawn in this process whatever `workers` is, so worker processes (which only load
    the items) never change which samples form a batch.
    """
    sampler = RandomSampler(dataset, generator=generator)
    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        drop_last=len(dataset) >= batch_size,
        num_workers=workers,
        persistent_workers=workers > 0,
        pin_memory=pin,
    )
    while True:
        yield from loader


def _lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up to 1 over `warmup` steps, then cosine decay to 0 at `total`."""
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """ema <- ema + (1 - decay) (model - ema) for every parameter (one foreach call); buffers copied."""
    torch._foreach_lerp_(list(ema.parameters()), list(model.parameters()), 1 - decay)
    for e, m in zip(ema.buffers(), model.buffers(), strict=True):
        e.copy_(m)


def _cpu_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu", copy=True) for k, v in module.state_dict().items()}


def train_policy(
    dataset: Dataset,
    p: ModelParams,
    horizons: HorizonParams,
    robot: RobotParams,
    conditioned: bool,
    device: torch.device | str = "cpu",
    log: Callable[[int, float], None] | None = None,
    loader_workers: int = 0,
    allow_emulated_bf16: bool = False,
) -> TrainResult:
    """Minimize eq. (6) `eq:diffusion_loss` over the demonstrations with AdamW and an EMA of the weights.

    Args:
        dataset: items are dicts (unbatched) with map (T_obs, 4, S, S), targets (T_obs, J, F),
            target_mask (T_obs, J) bool, actions (T_pred, 2) raw (v px/s, omega rad/s),
            expert () int in {0, 1, 2}.
        p: model params: encoder, policy, train, and the TRAINED_DIFFUSION_FIELDS of diffusion (the only
            fields read, so a params view that holds just those is enough).
        horizons: T_obs and T_pred must match the items.
        robot: action limits for the [-1, 1] scaling.
        conditioned: True trains the expert-conditioned policy, False the MATT-Diff baseline.
        device: 'cpu' or a CUDA device.
        log: called as log(step, loss) about 20 times over the run.
        loader_workers: DataLoader worker processes that load the items (0 = in this process); where the
            loading runs, never which batches: the result does not depend on it.
        allow_emulated_bf16: train in bf16 on a CPU without bf16 instructions anyway (see Raises).

    Returns:
        TrainResult with EMA and raw state dicts on CPU, the rebuild config and the per-step loss curve.

    Raises:
        ValueError: on malformed items, when the loss becomes non-finite (naming the step), or, before any
            step, when `train.precision` is 'bf16' on a CPU without bf16 instructions and
            `allow_emulated_bf16` is False: torch then emulates bf16 in software, the same arithmetic but
            24 x slower than fp32 at paper sizes on an AVX2-only AMD EPYC (BENCHMARKS.md), so a profile
            sized for bf16 would run for many hours instead of failing at once.
    """
    tp = p.train
    device = torch.device(device)
    precision = resolve_precision(tp.precision, device)
    refusal = emulated_bf16_refusal(tp.precision, device)
    if refusal is not None and not allow_emulated_bf16:
        raise ValueError(refusal)
    S, J, F = _input_shapes(dataset)
    config = {
        "format_version": FORMAT_VERSION,
        "models": {
            "encoder": p.encoder.model_dump(mode="json"),
            "policy": p.policy.model_dump(mode="json"),
            "diffusion": {f: getattr(p.diffusion, f) for f in TRAINED_DIFFUSION_FIELDS},
            "train": tp.model_dump(mode="json"),
        },
        "horizons": horizons.model_dump(mode="json"),
        "robot": robot.model_dump(mode="json"),
        "conditioned": conditioned,
        "K": K,
        "S": S,
        "J": J,
        "F": F,
    }
    seeds = np.random.SeedSequence(tp.seed).generate_state(4)
    init_gen = torch.Generator().manual_seed(int(seeds[0]))
    order_gen = torch.Generator().manual_seed(int(seeds[1]))
    noise_gen = torch.Generator(device=device).manual_seed(int(seeds[2]))
    redraw_gen = torch.Generator().manual_seed(int(seeds[3]))

    config["train_precision"] = precision  # what ran ('auto' resolved on this machine)
    model = policy_from_config(config, init_gen).to(device)
    ema = copy.deepcopy(model).requires_grad_(False)
    # The fused kernel updates every parameter in one call per tensor group, about 3x faster on a CPU than
    # the per-parameter loop (8M parameters in 210 tensors at paper sizes); same AdamW update.
    opt = torch.optim.AdamW(model.parameters(), lr=tp.lr, weight_decay=tp.weight_decay, fused=True)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, tp.warmup_steps, tp.steps))
    batches = _batches(dataset, tp.batch_size, order_gen, loader_workers, pin=device.type == "cuda")
    log_every = max(1, tp.steps // 20)
    losses: list[float] = []
    snapshot_at = set(tp.snapshot_steps)
    snapshots: dict[int, dict[str, torch.Tensor]] = {}
    model.train()
    for step in range(tp.steps):
        if tp.favor_redraw_every and step > 0 and step % tp.favor_redraw_every == 0:
            for mod in model.modules():
                if isinstance(mod, MultiheadAttention) and mod.kind == "favor":
                    mod.redraw_features(redraw_gen)
        batch = next(batches)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            loss = model.compute_loss(batch, noise_gen)
        value = float(loss.detach())
        if not math.isfinite(value):
            raise ValueError(f"diffusion loss became non-finite ({value}) at step {step}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        # EMA warm-up (1 + n) / (10 + n) so early weights are not frozen in by a large decay [R].
        _ema_update(ema, model, min(tp.ema_decay, (1 + step) / (10 + step)))
        losses.append(value)
        if step + 1 in snapshot_at:
            snapshots[step + 1] = _cpu_state(ema)
        if log is not None and (step % log_every == 0 or step == tp.steps - 1):
            log(step, value)
    return TrainResult(
        ema_state=_cpu_state(ema), state=_cpu_state(model), config=config, losses=losses, snapshots=snapshots
    )


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def snapshot_file(folder: str | os.PathLike[str], step: int) -> Path:
    """Where `save_checkpoint` writes the EMA weights after `step` optimizer steps."""
    return Path(folder) / SNAPSHOT_DIR / f"ema_step_{step:07d}.pt"


def save_checkpoint(result: TrainResult, folder: str | os.PathLike[str]) -> Path:
    """Write model.pt ({"ema", "raw"} state dicts), config.json, loss_curve.json and each snapshot's EMA
    state dict (`snapshot_file`) atomically into `folder`.

    Returns:
        The folder as a Path.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for step, state in sorted(result.snapshots.items()):
        path = snapshot_file(folder, step)
        path.parent.mkdir(exist_ok=True)
        _atomic_write(path, lambda f, state=state: torch.save(state, f))
    weights = {"ema": result.ema_state, "raw": result.state}
    _atomic_write(folder / WEIGHTS_FILE, lambda f: torch.save(weights, f))
    _atomic_write(
        folder / CONFIG_FILE, lambda f: f.write_text(json.dumps(result.config, indent=2, sort_keys=True))
    )
    _atomic_write(folder / LOSS_FILE, lambda f: f.write_text(json.dumps(result.losses)))
    return folder


def load_policy(
    folder: str | os.PathLike[str], device: torch.device | str = "cpu", ema: bool = True
) -> ExpertConditionedPolicy:
    """Rebuild a policy in eval mode from its folder alone (config.json + model.pt, weights_only=True).

    Args:
        folder: a folder written by `save_checkpoint`.
        device: where to put the policy.
        ema: load the EMA weights (True) or the raw ones.

    Raises:
        CheckpointError: naming the folder when a file is missing, unreadable or does not fit the config.
    """
    folder = Path(folder)
    missing = [name for name in (WEIGHTS_FILE, CONFIG_FILE) if not (folder / name).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint folder {folder} lacks {missing}")
    try:
        config = json.loads((folder / CONFIG_FILE).read_text())
        weights = torch.load(folder / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        policy = policy_from_config(config)
        policy.load_state_dict(weights["ema" if ema else "raw"], strict=True)
    except (OSError, KeyError, TypeError, ValueError, RuntimeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"checkpoint in {folder} cannot be loaded: {err}") from err
    return policy.to(device).eval()


def load_snapshot(folder: str | os.PathLike[str], step: int) -> ExpertConditionedPolicy:
    """The policy with the EMA weights after `step` optimizer steps, in eval mode on the CPU.

    Raises:
        CheckpointError: naming the folder and the steps it holds when there is no such snapshot.
    """
    folder = Path(folder)
    path = snapshot_file(folder, step)
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {folder} has no snapshot at step {step}; it holds {snapshot_steps(folder)}"
        )
    config = json.loads((folder / CONFIG_FILE).read_text())
    policy = policy_from_config(config)
    policy.load_state_dict(torch.load(path, map_location="cpu", weights_only=True), strict=True)
    return policy.eval()


def snapshot_steps(folder: str | os.PathLike[str]) -> list[int]:
    """The snapshot steps saved in a checkpoint folder, ascending."""
    root = Path(folder) / SNAPSHOT_DIR
    return (
        sorted(int(p.stem.removeprefix("ema_step_")) for p in root.glob("ema_step_*.pt"))
        if root.is_dir()
        else []
    )


@torch.no_grad()
def extract_features(policy: ExpertConditionedPolicy, dataset: Dataset, batch_size: int = 256) -> np.ndarray:
    """Frozen features phi_W(o) of eq. (3) for every item, in dataset order.

    Args:
        policy: a trained policy (load it with ema=True for the EMA encoder); it is put in eval mode.
        dataset: items with map, targets, target_mask (other keys are ignored).
        batch_size: items per forward pass.

    Returns:
        (N, d) float32.
    """
    policy.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    chunks = []
    for batch in loader:
        chunks.append(policy.features({key: batch[key] for key in OBS_KEYS}).float().cpu().numpy())
    if not chunks:
        return np.zeros((0, policy.encoder.d), dtype=np.float32)
    return np.concatenate(chunks, axis=0)
