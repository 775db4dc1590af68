"""Regenerate tests/golden/models.json: a seeded one-batch loss, gradient norm and sampled actions of the
policy.

Run from the project root:  .venv/bin/python tests/golden/regenerate_models.py

When regenerating is legitimate: only when a change is MEANT to alter the numbers of a fixed seed, i.e. a
deliberate change of the network (layers, initialization, FAVOR+ feature draw), of the schedule or samplers
(eq. (5)-(7)), of the loss (eq. (6)) or of the action scaling, or a torch upgrade that changes kernels. Say
which in the commit message, and bump `FORMAT_VERSION` in components/models/train.py when old checkpoints no
longer load into the new network. Regenerating to make a failing test pass after an unintended change is not
legitimate: the golden test exists to catch exactly that.

This file also holds the tiny model params and the synthetic demonstration dataset that the model tests share
(tests/components/models/test_policy.py and test_train.py load it by path).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset

from components.models.policy import ExpertConditionedPolicy
from params.horizons import HorizonParams
from params.models import DiffusionParams, EncoderParams, ModelParams, PolicyParams, TrainParams
from params.world import RobotParams

GOLDEN_PATH = Path(__file__).with_name("models.json")

T_OBS, T_PRED, T_ACT = 2, 8, 4
S, J, F = 16, 3, 7

TINY = ModelParams(
    encoder=EncoderParams(
        d_map=16, d_target=16, cnn_channels=(8, 16), performer_layers=1, heads=2, favor_features=8, ff_mult=1
    ),
    policy=PolicyParams(d_e=8, unet_channels=(16, 32), kernel_size=3, diffusion_step_embed=16),
    diffusion=DiffusionParams(I_diff=20, schedule="cosine", sampler="ddim", ddim_steps=5),
    train=TrainParams(
        steps=300, batch_size=32, lr=3e-3, weight_decay=1e-6, ema_decay=0.99, seed=0, warmup_steps=20
    ),
)
"""Tiny sizes for tests: a forward+backward pass takes milliseconds on one CPU thread."""
HORIZONS = HorizonParams(T_obs=T_OBS, T_pred=T_PRED, T_act=T_ACT)
ROBOT = RobotParams()


class SyntheticDemos(Dataset):
    """Items whose actions depend on the expert k and on the observation (targets[-1, 0, 0]).

    Per item n: k = n % 3; x = targets[-1, 0, 0] (slot 0 is always valid at the last step);
    k = 0: v = 0.9 v_max, omega = +0.8 omega_max tanh(x);
    k = 1: v = 0.2 v_max, omega = -0.8 omega_max tanh(x);
    k = 2: v = 0.5 v_max, omega = 0.8 omega_max cos(pi t / T_pred) (a turn that reverses).
    The map and the other slots are distractors; a policy that ignores k or x cannot fit the actions.
    """

    def __init__(self, n: int, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.map = torch.rand(n, T_OBS, 4, S, S, generator=g)
        self.targets = torch.randn(n, T_OBS, J, F, generator=g)
        self.mask = torch.rand(n, T_OBS, J, generator=g) > 0.3
        self.mask[:, -1, 0] = True
        self.expert = torch.arange(n) % 3
        x = torch.tanh(self.targets[:, -1, 0, 0])
        t = torch.arange(T_PRED, dtype=torch.float32)
        v = torch.tensor([0.9, 0.2, 0.5])[self.expert] * ROBOT.v_max
        w_sign = torch.tensor([0.8, -0.8, 0.0])[self.expert] * ROBOT.omega_max
        omega = w_sign[:, None] * x[:, None] + (self.expert == 2).float()[
            :, None
        ] * 0.8 * ROBOT.omega_max * torch.cos(math.pi * t / T_PRED)
        self.actions = torch.stack([v[:, None].expand(n, T_PRED), omega], dim=-1).float()

    def __len__(self) -> int:
        return self.map.shape[0]

    def __getitem__(self, n: int) -> dict[str, torch.Tensor]:
        return {
            "map": self.map[n],
            "targets": self.targets[n],
            "target_mask": self.mask[n],
            "actions": self.actions[n],
            "expert": self.expert[n],
        }


def batch_of(dataset: SyntheticDemos, n: int) -> dict[str, torch.Tensor]:
    """The first n items stacked as a batch."""
    items = [dataset[i] for i in range(n)]
    return {key: torch.stack([item[key] for item in items]) for key in items[0]}


def compute_golden() -> dict[str, Any]:
    """Seeded numbers on CPU, one thread.

    - one batch at initialization: loss of eq. (6), gradient norm, parameter sum, and the U-Net's noise
      prediction on a fixed (a, i, c);
    - a 40-step `train_policy` run: first and last loss, then DDIM and DDPM actions of its EMA weights (an
      untrained network's samples all sit on the clip limits, so they would pin nothing down).
    """
    from components.models.train import train_policy

    torch.set_num_threads(1)
    policy = ExpertConditionedPolicy(
        TINY, HORIZONS, ROBOT, S, J, F, generator=torch.Generator().manual_seed(0)
    )
    batch = batch_of(SyntheticDemos(8, seed=1), 8)
    loss = policy.compute_loss(batch, torch.Generator().manual_seed(2))
    loss.backward()
    grad_norm = torch.sqrt(sum((p.grad**2).sum() for p in policy.parameters() if p.grad is not None))
    g = torch.Generator().manual_seed(4)
    a, c = torch.randn(2, T_PRED, 2, generator=g), torch.randn(2, policy.unet.global_cond_dim, generator=g)
    with torch.no_grad():
        eps_hat = policy.unet(a, torch.tensor([3, 17]), c)

    result = train_policy(
        SyntheticDemos(96, seed=0),
        TINY.model_copy(update={"train": TINY.train.model_copy(update={"steps": 40})}),
        HORIZONS,
        ROBOT,
        conditioned=True,
    )
    trained = ExpertConditionedPolicy(TINY, HORIZONS, ROBOT, S, J, F)
    trained.load_state_dict(result.ema_state)
    obs = {key: batch[key][:2] for key in ("map", "targets", "target_mask")}
    k = torch.tensor([0, 2])
    ddim = trained.sample_actions(obs, k, torch.Generator().manual_seed(3), sampler="ddim")
    ddpm = trained.sample_actions(obs, k, torch.Generator().manual_seed(3), sampler="ddpm")
    return {
        "loss": float(loss.detach()),
        "grad_norm": float(grad_norm),
        "param_sum": float(sum(p.detach().double().sum() for p in policy.parameters())),
        "eps_hat": eps_hat.tolist(),
        "train_loss_first": result.losses[0],
        "train_loss_last": result.losses[-1],
        "actions_ddim": ddim.tolist(),
        "actions_ddpm": ddpm.tolist(),
    }


if __name__ == "__main__":
    GOLDEN_PATH.write_text(json.dumps(compute_golden(), indent=1) + "\n")
    print(f"wrote {GOLDEN_PATH}")
