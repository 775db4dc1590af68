"""Checkpoints and frozen features as folder artifacts (plain state dicts + config, never pickles)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from components.models.policy import ExpertConditionedPolicy
from components.models.train import (
    LOSS_FILE,
    TrainResult,
    load_policy,
    load_snapshot,
    policy_from_config,
    save_checkpoint,
    snapshot_steps,
)


@dataclass(frozen=True)
class PolicyCheckpoint:
    """A trained diffusion policy: its EMA network (eval mode, CPU) and its training curve."""

    KIND = "policy_checkpoint"

    policy: ExpertConditionedPolicy
    """EMA weights; conditioned on k, or the unconditioned MATT-Diff network."""
    losses: tuple[float, ...]
    """Eq. (6) loss of every optimizer step."""
    result: TrainResult | None = None
    """The training outcome, present only before the first save."""
    folder: Path | None = None
    """The folder it was loaded from (its snapshots are read from there, on demand)."""

    @property
    def snapshot_steps(self) -> list[int]:
        """Steps of the EMA snapshots along training (`train.snapshot_steps`), ascending."""
        if self.result is not None:
            return sorted(self.result.snapshots)
        return snapshot_steps(self.folder) if self.folder is not None else []

    def snapshot(self, step: int) -> ExpertConditionedPolicy:
        """The policy with the EMA weights after `step` optimizer steps (eval mode, CPU).

        Raises:
            KeyError / CheckpointError: naming the step when there is no such snapshot.
        """
        if self.result is not None:
            if step not in self.result.snapshots:
                raise KeyError(f"no snapshot at step {step}; the checkpoint holds {self.snapshot_steps}")
            policy = policy_from_config(self.result.config)
            policy.load_state_dict(self.result.snapshots[step], strict=True)
            return policy.eval()
        if self.folder is None:
            raise KeyError(f"no snapshot at step {step}: the checkpoint has neither a result nor a folder")
        return load_snapshot(self.folder, step)

    @classmethod
    def from_training(cls, result: TrainResult) -> PolicyCheckpoint:
        """Wrap a fresh training result; the EMA network is rebuilt from its own config."""
        policy = policy_from_config(result.config)
        policy.load_state_dict(result.ema_state, strict=True)
        return cls(policy.eval(), tuple(result.losses), result)

    def save(self, folder: Path) -> None:
        """model.pt, config.json, loss_curve.json and the snapshots (see components/models/train.py)."""
        if self.result is None:
            raise ValueError(
                "PolicyCheckpoint.save needs the training result; a loaded checkpoint is saved already"
            )
        save_checkpoint(self.result, folder)

    @classmethod
    def load(cls, folder: Path) -> PolicyCheckpoint:
        """Rebuild from the folder alone (torch.load weights_only=True)."""
        policy = load_policy(folder, "cpu", ema=True)
        losses = tuple(json.loads((folder / LOSS_FILE).read_text()))
        # the version folder itself, not a `current` link a later materialization may swap
        return cls(policy, losses, folder=Path(folder).resolve())


@dataclass(frozen=True)
class FrozenFeatures:
    """phi_W(o_n) of every training sample from the frozen EMA encoder, with its reward and expert."""

    KIND = "frozen_features"

    phi: np.ndarray
    """(N, d) float32 features, eq. (3)."""
    reward: np.ndarray
    """(N,) eq. (8) reward labels, nats (negative mean NLL)."""
    expert: np.ndarray
    """(N,) int64 generating expert k."""
    episode: np.ndarray
    """(N,) int64 demonstration episode of each sample (for held-out splits)."""
    row: np.ndarray
    """(N,) int64 demonstration row (`Demonstrations.steps` index) of each sample, e.g. to find the rows
    that carry counterfactual labels."""

    def __post_init__(self) -> None:
        n = len(self.phi)
        if self.phi.ndim != 2 or any(len(a) != n for a in (self.reward, self.expert, self.episode, self.row)):
            raise ValueError(
                f"FrozenFeatures: phi (N, d) and reward/expert/episode/row (N,) must agree, got "
                f"{self.phi.shape}, {self.reward.shape}, {self.expert.shape}, {self.episode.shape}, "
                f"{self.row.shape}"
            )
        if not (np.isfinite(self.phi).all() and np.isfinite(self.reward).all()):
            raise ValueError("FrozenFeatures: phi and reward must be finite")

    def save(self, folder: Path) -> None:
        """features.npz with the five arrays (no pickles)."""
        np.savez(
            folder / "features.npz",
            phi=self.phi,
            reward=self.reward,
            expert=self.expert,
            episode=self.episode,
            row=self.row,
        )

    @classmethod
    def load(cls, folder: Path) -> FrozenFeatures:
        """Read features.npz back."""
        with np.load(folder / "features.npz", allow_pickle=False) as z:
            return cls(z["phi"], z["reward"], z["expert"], z["episode"], z["row"])

    def rows_at(self, rows: np.ndarray) -> np.ndarray:
        """Indices i with `row[i]` equal to each of `rows`, in that order.

        Raises:
            ValueError: if a row has no feature (not a training sample).
        """
        order = np.argsort(self.row, kind="stable")
        pos = np.searchsorted(self.row[order], rows)
        pos = np.minimum(pos, len(order) - 1)
        idx = order[pos]
        missing = np.asarray(rows)[self.row[idx] != rows]
        if missing.size:
            raise ValueError(
                f"FrozenFeatures: rows {missing[:5].tolist()} have no features (not training samples)"
            )
        return idx
