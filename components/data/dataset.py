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
| `meta.json` | | horizons, S, J, F, robot limits, expert names, counterfactual windows |

Counterfactual labels (ours, DESIGN.md section 7), in `steps.parquet` when collected: `cf` (bool, the row was
branched) and, per expert name, `cf_reward_<name>` (eq. (8) over T_act steps of that expert from this
row's state) and `cf_reward_h_<name>` (over the long window H); NaN on rows that were not branched; and
`cf_actions.npy`, (N_cf, K, T_pred, 2) float32: the first T_pred actions (v px/s, omega rad/s) of every
expert's branch, entry i for the i-th branched row (`counterfactual_rows()[i]`); the demonstrator's entry is
its recorded actions.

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
CF_ACTIONS = "cf_actions"
"""Optional array: every expert's counterfactual actions at the branched rows (module docstring)."""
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
CF_FLAG = "cf"
"""Steps column: True on rows that carry counterfactual labels."""


def cf_columns(experts: list[str] | tuple[str, ...], long: bool) -> list[str]:
    """Steps columns of the counterfactual labels, one per expert: short (T_act) or long (H) window."""
    return [f"cf_reward_{'h_' if long else ''}{name}" for name in experts]


@dataclass(frozen=True)
class Demonstrations:
    """Recorded expert episodes (see the module docstring for the layout)."""

    KIND = "demonstrations"

    steps: pd.DataFrame
    """One row per step, columns STEP_COLUMNS."""
    arrays: dict[str, np.ndarray]
    """Per-step arrays keyed by ARRAYS, and CF_ACTIONS where collected; memory-mapped after `load`."""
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
        if CF_ACTIONS in self.arrays:
            n_cf = int(self.steps[CF_FLAG].sum()) if CF_FLAG in self.steps.columns else 0
            shape = tuple(self.arrays[CF_ACTIONS].shape)
            if len(shape) != 4 or shape[0] != n_cf or shape[-1] != 2:
                raise ValueError(
                    f"Demonstrations.arrays[{CF_ACTIONS!r}] must be (branched rows = {n_cf}, K, T_pred, 2), "
                    f"got {shape}"
                )

    def __len__(self) -> int:
        return len(self.steps)

    def save(self, folder: Path) -> None:
        """Write the layout of the module docstring into an empty folder."""
        self.steps.to_parquet(folder / "steps.parquet", index=False)
        for name in (*ARRAYS, CF_ACTIONS):
            if name in self.arrays:
                np.save(folder / f"{name}.npy", np.ascontiguousarray(self.arrays[name]), allow_pickle=False)
        (folder / "meta.json").write_text(json.dumps(self.meta, indent=2, sort_keys=True))

    @classmethod
    def load(cls, folder: Path) -> Demonstrations:
        """Open a saved dataset; arrays are memory-mapped, not read."""
        steps = pd.read_parquet(folder / "steps.parquet")
        arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in ARRAYS}
        if (folder / f"{CF_ACTIONS}.npy").exists():
            arrays[CF_ACTIONS] = np.load(folder / f"{CF_ACTIONS}.npy", mmap_mode="r", allow_pickle=False)
        meta = json.loads((folder / "meta.json").read_text())
        return cls(steps, arrays, meta)

    def sample_rows(self) -> np.ndarray:
        """Rows t that start a full training sample: T_pred actions and a reward inside the episode."""
        T_pred, T_act = self.meta["T_pred"], self.meta["T_act"]
        t = self.steps["t"].to_numpy()
        length = self.steps.groupby("episode")["t"].transform("size").to_numpy()
        valid = (t + max(T_pred, T_act + 1) <= length) & np.isfinite(self.steps["reward"].to_numpy())
        return np.flatnonzero(valid)

    def counterfactual_rows(self) -> np.ndarray:
        """Rows that carry counterfactual labels (`cf` True), in row order.

        Raises:
            ValueError: if the dataset was collected without counterfactual labels.
        """
        if CF_FLAG not in self.steps.columns:
            raise ValueError(
                "these demonstrations carry no counterfactual labels (data.counterfactual_every = 0)"
            )
        return np.flatnonzero(self.steps[CF_FLAG].to_numpy(dtype=bool))

    def counterfactual_rewards(self, rows: np.ndarray, long: bool) -> np.ndarray:
        """(len(rows), K) every expert's counterfactual eq. (8) reward at each row, nats.

        Args:
            rows: rows among `counterfactual_rows()`.
            long: the long window H (`meta['counterfactual_horizon']`) instead of T_act.
        """
        cols = cf_columns(self.meta["experts"], long)
        out = self.steps[cols].to_numpy(dtype=np.float64)[np.asarray(rows)]
        if not np.isfinite(out).all():
            raise ValueError("counterfactual_rewards: some rows carry no counterfactual labels")
        return out

    def counterfactual_actions(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), K, T_pred, 2) every expert's counterfactual actions at each row (raw units).

        Args:
            rows: rows among `counterfactual_rows()`.

        Raises:
            ValueError: if the dataset holds no counterfactual actions, or a row was not branched.
        """
        if CF_ACTIONS not in self.arrays:
            raise ValueError(
                "these demonstrations hold no counterfactual actions (collected with "
                "data.counterfactual_every = 0, or by an earlier version)"
            )
        branched = self.counterfactual_rows()
        rows = np.asarray(rows, dtype=np.int64)
        index = np.searchsorted(branched, rows)
        if len(rows) and (index.max() >= len(branched) or not (branched[index] == rows).all()):
            raise ValueError("counterfactual_actions: some rows were not branched")
        return np.asarray(self.arrays[CF_ACTIONS][index], dtype=np.float32)

    def branched_sample_rows(self, heldout: int, held_out: bool) -> np.ndarray:
        """Branched rows that start a full training sample, in row order: those of the held-out episodes
        (`held_out`, `heldout` per (plan, expert), as `heldout_episodes`) or of every other episode."""
        rows = np.intersect1d(self.counterfactual_rows(), self.sample_rows())
        inside = np.isin(self.steps["episode"].to_numpy()[rows], self.heldout_episodes(heldout))
        return rows[inside] if held_out else rows[~inside]

    def heldout_episodes(self, n: int) -> np.ndarray:
        """The last n episodes (by index) of every (plan, expert): kept out of selector training.

        Collection records each (plan, expert)'s episodes in world order, so these are the last n paired
        worlds of every plan, the same worlds for every expert.

        Args:
            n: episodes per (plan, expert), >= 0.

        Returns:
            Sorted episode indices.

        Raises:
            ValueError: if n leaves some (plan, expert) without a training episode.
        """
        if n < 0:
            raise ValueError(f"held-out episodes per (plan, expert) must be >= 0, got {n}")
        groups = self.steps.groupby(["plan", "expert"])["episode"].unique()
        if n and min(len(g) for g in groups) <= n:
            raise ValueError(
                f"holding out {n} episode(s) per (plan, expert) leaves none to train on: "
                f"{min(len(g) for g in groups)} recorded "
                "(selectors.heldout_episodes vs data.episodes_per_expert)"
            )
        held = [np.sort(g)[len(g) - n :] for g in groups] if n else []
        return np.sort(np.concatenate(held)) if held else np.zeros(0, dtype=np.int64)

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

    Counterfactual samples (ours, `models.train.counterfactual_repeats`): each demonstration state is
    recorded under one expert only, so the state itself can tell the network whose actions to expect and
    the expert condition could be ignored at no loss (docs/CONDITIONING.md tests this). At the branched
    rows given as `counterfactual`, every other expert's branch (`cf_actions`) adds a sample with the same
    observation, that expert's condition, its first T_pred actions and its short-window counterfactual
    reward: at those states only the condition tells the experts apart. They follow the demonstration
    items, each `repeats` times (more weight in the shuffled epochs).
    """

    def __init__(
        self,
        demos: Demonstrations,
        rows: np.ndarray | None = None,
        counterfactual: np.ndarray | None = None,
        repeats: int = 1,
    ) -> None:
        self.demos = demos
        self.rows = demos.sample_rows() if rows is None else np.asarray(rows)
        if len(self.rows) == 0:
            raise ValueError("PolicySamples: the dataset has no complete training sample")
        T_pred = demos.meta["T_pred"]
        steps = demos.steps
        base_rows, base_experts = self.rows, steps["expert"].to_numpy(np.int64)[self.rows]
        actions = steps[["v", "omega"]].to_numpy(np.float32)
        base_actions = actions[self.rows[:, None] + np.arange(T_pred)[None, :]]
        base_rewards = steps["reward"].to_numpy(np.float32)[self.rows]
        cf_rows, cf_experts, cf_actions, cf_rewards = self._counterfactual(demos, counterfactual, repeats)
        self.n_demonstration = len(base_rows)
        self.item_rows = np.concatenate([base_rows, cf_rows])
        self.item_experts = np.concatenate([base_experts, cf_experts])
        self.item_actions = np.concatenate([base_actions, cf_actions])
        self.item_rewards = np.concatenate([base_rewards, cf_rewards])
        self.hist = demos.history_rows(self.item_rows)

    @staticmethod
    def _counterfactual(
        demos: Demonstrations, rows: np.ndarray | None, repeats: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(rows, experts, actions (n, T_pred, 2), rewards) of the counterfactual items, repeats included."""
        T_pred = demos.meta["T_pred"]
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, T_pred, 2), np.float32),
                 np.zeros(0, np.float32))  # fmt: skip
        if rows is None or len(rows) == 0:
            return empty
        if isinstance(repeats, bool) or not isinstance(repeats, int | np.integer) or repeats < 1:
            raise ValueError(f"PolicySamples: counterfactual repeats must be an int >= 1, got {repeats!r}")
        rows = np.asarray(rows, dtype=np.int64)
        incomplete = np.setdiff1d(rows, demos.sample_rows())
        if len(incomplete):
            raise ValueError(
                f"PolicySamples: counterfactual rows {incomplete[:5].tolist()} start no full sample"
            )
        actions = demos.counterfactual_actions(rows)  # (n, K, T_pred, 2)
        rewards = demos.counterfactual_rewards(rows, long=False).astype(np.float32)  # (n, K)
        K = actions.shape[1]
        demonstrator = demos.steps["expert"].to_numpy(np.int64)[rows]
        # every expert but the demonstrator, whose branch repeats its recorded sample
        pick = np.arange(K)[None, :] != demonstrator[:, None]  # (n, K)
        r_idx, k_idx = np.nonzero(pick)
        out = (rows[r_idx], k_idx.astype(np.int64), actions[r_idx, k_idx], rewards[r_idx, k_idx])
        return tuple(np.tile(x, (repeats,) + (1,) * (x.ndim - 1)) for x in out)  # type: ignore[return-value]

    def __len__(self) -> int:
        return len(self.item_rows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        h = self.hist[i]
        a = self.demos.arrays
        return {
            "map": torch.from_numpy(np.asarray(a["frames"][h], dtype=np.float32) / 255.0),
            "targets": torch.from_numpy(np.asarray(a["targets"][h], dtype=np.float32)),
            "target_mask": torch.from_numpy(np.asarray(a["target_mask"][h], dtype=bool)),
            "actions": torch.from_numpy(self.item_actions[i]),
            "expert": torch.tensor(self.item_experts[i]),
            "reward": torch.tensor(self.item_rewards[i]),
        }


def training_samples(
    demos: Demonstrations, conditioned: bool, counterfactual_repeats: int, heldout_episodes: int
) -> PolicySamples:
    """The samples a checkpoint trains on: every demonstration sample, and for the expert-conditioned policy
    with `counterfactual_repeats` > 0 the counterfactual samples of the branched rows outside the held-out
    episodes (`heldout_episodes` per (plan, expert), `selectors.heldout_episodes`), so the held-out states
    stay a test of what the condition does there.

    Raises:
        ValueError: if counterfactual samples are asked of demonstrations without counterfactual actions.
    """
    if not conditioned or counterfactual_repeats == 0:
        return PolicySamples(demos)
    rows = demos.branched_sample_rows(heldout_episodes, held_out=False)
    return PolicySamples(demos, counterfactual=rows, repeats=counterfactual_repeats)
