"""The demonstration dataset: its on-disk format and the training-sample view of it.

One row per recorded simulator step of every demonstration episode. Scalars go to `steps.parquet`;
arrays go to `.npy` files that are memory-mapped on load, so a loader reads a window of frames without
reading the dataset:

| file | shape / columns | meaning |
|---|---|---|
| `steps.parquet` | STEP_COLUMNS (episode, plan, expert, world, t, pose, action, nll, reward) | per step |
| `frames.npy` | (N, 4, S, S) uint8 | egocentric map frame o_t, channels scaled by 255 |
| `targets.npy` | (N, J, F) float32 | target-slot features of o_t |
| `target_mask.npy` | (N, J) bool | valid slots of o_t |
| `x_true.npy`, `mu.npy`, `Sigma.npy` | (N, J, 2), (N, J, 2), (N, J, 2, 2) px | truth and beliefs at o_t |
| `exist.npy`, `detected.npy` | (N, J) bool | slot holds a target / detected at t |
| `meta.json` | | horizons, S, J, F, robot limits, expert names |

Column `world` is the paired world on the plan (`collect.py`): the episodes of every expert with the same
plan and world start in the same world and see the same target motion and measurement noise.

Row t holds the state *before* action a_t = (v, omega) is taken. The reward of row t is eq. (8)
`eq:reward_target` over the states t+1 .. t+T_act that follow it (NaN for the last T_act rows).

A training sample at row t (lerobot/diffusion-policy convention, T_obs = 2, T_pred = 4, T_act = 2 shown):

    step:      t-1   t    t+1  t+2  t+3
    observed:   o    o                      (T_obs frames ending at t; the first frame repeats at t = 0)
    generated:       a    a    a    a       (T_pred actions from t)
    executed:        a    a                 (T_act actions before re-planning)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch.utils.data import Dataset

ARRAYS = ("frames", "targets", "target_mask", "x_true", "mu", "Sigma", "exist", "detected")
STEP_COLUMNS = (
    "episode",
    "plan",
    "expert",
    "world",
    "t",
    "x",
    "y",
    "theta",
    "v",
    "omega",
    "mode",
    "n_targets",
    "nll",
    "rmse",
    "entropy",
    "reward",
)


@dataclass(frozen=True)
class Demonstrations:
    """Recorded expert episodes (see the module docstring for the layout)."""

    KIND = "demonstrations"

    steps: pd.DataFrame
    """One row per step, columns STEP_COLUMNS."""
    arrays: dict[str, np.ndarray]
    """Per-step arrays keyed by ARRAYS; memory-mapped after `load`."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Horizons (T_obs, T_pred, T_act), S, J, F, robot limits (v_max, omega_max), expert names."""

    def __post_init__(self) -> None:
        missing = [c for c in STEP_COLUMNS if c not in self.steps.columns]
        if missing:
            raise ValueError(f"Demonstrations.steps lacks columns {missing}")
        n = len(self.steps)
        for name in ARRAYS:
            if name not in self.arrays:
                raise ValueError(f"Demonstrations.arrays lacks {name!r}")
            if len(self.arrays[name]) != n:
                raise ValueError(
                    f"Demonstrations.arrays[{name!r}] has {len(self.arrays[name])} rows, steps has {n}"
                )

    def __len__(self) -> int:
        return len(self.steps)

    def save(self, folder: Path) -> None:
        """Write the layout of the module docstring into an empty folder."""
        self.steps.to_parquet(folder / "steps.parquet", index=False)
        for name in ARRAYS:
            np.save(folder / f"{name}.npy", np.ascontiguousarray(self.arrays[name]), allow_pickle=False)
        (folder / "meta.json").write_text(json.dumps(self.meta, indent=2, sort_keys=True))

    @classmethod
    def load(cls, folder: Path) -> Demonstrations:
        """Open a saved dataset; arrays are memory-mapped, not read."""
        steps = pd.read_parquet(folder / "steps.parquet")
        arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in ARRAYS}
        meta = json.loads((folder / "meta.json").read_text())
        return cls(steps, arrays, meta)

    def sample_rows(self) -> np.ndarray:
        """Rows t that start a full training sample: T_pred actions and a reward inside the episode."""
        T_pred, T_act = self.meta["T_pred"], self.meta["T_act"]
        t = self.steps["t"].to_numpy()
        length = self.steps.groupby("episode")["t"].transform("size").to_numpy()
        valid = (t + max(T_pred, T_act + 1) <= length) & np.isfinite(self.steps["reward"].to_numpy())
        return np.flatnonzero(valid)

    def history_rows(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), T_obs) row indices of the history ending at each row; the first frame repeats."""
        T_obs = self.meta["T_obs"]
        t = self.steps["t"].to_numpy()[rows]
        offsets = np.arange(-T_obs + 1, 1)
        back = np.minimum(-offsets[None, :], t[:, None])  # never step before the episode's first row
        return rows[:, None] - back


class PolicySamples(Dataset):
    """Training samples of eq. (6) `eq:diffusion_loss` and the selector rewards of eq. (8).

    Item keys -> shapes: map (T_obs, 4, S, S) float32 in [0, 1], targets (T_obs, J, F) float32,
    target_mask (T_obs, J) bool, actions (T_pred, 2) raw (v px/s, omega rad/s), expert () int64,
    reward () float32.
    """

    def __init__(self, demos: Demonstrations, rows: np.ndarray | None = None) -> None:
        self.demos = demos
        self.rows = demos.sample_rows() if rows is None else np.asarray(rows)
        if len(self.rows) == 0:
            raise ValueError("PolicySamples: the dataset has no complete training sample")
        self.hist = demos.history_rows(self.rows)
        T_pred = demos.meta["T_pred"]
        self.act_rows = self.rows[:, None] + np.arange(T_pred)[None, :]
        self.actions = demos.steps[["v", "omega"]].to_numpy(np.float32)
        self.experts = demos.steps["expert"].to_numpy(np.int64)
        self.rewards = demos.steps["reward"].to_numpy(np.float32)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        h = self.hist[i]
        a = self.demos.arrays
        row = self.rows[i]
        return {
            "map": torch.from_numpy(np.asarray(a["frames"][h], dtype=np.float32) / 255.0),
            "targets": torch.from_numpy(np.asarray(a["targets"][h], dtype=np.float32)),
            "target_mask": torch.from_numpy(np.asarray(a["target_mask"][h], dtype=bool)),
            "actions": torch.from_numpy(self.actions[self.act_rows[i]]),
            "expert": torch.tensor(self.experts[row]),
            "reward": torch.tensor(self.rewards[row]),
        }
