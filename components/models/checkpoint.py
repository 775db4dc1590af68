"""Checkpoints and frozen features as folder artifacts (plain state dicts + config, never pickles)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from components.models.policy import ExpertConditionedPolicy
from components.models.train import LOSS_FILE, TrainResult, load_policy, policy_from_config, save_checkpoint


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

    @classmethod
    def from_training(cls, result: TrainResult) -> PolicyCheckpoint:
        """Wrap a fresh training result; the EMA network is rebuilt from its own config."""
        policy = policy_from_config(result.config)
        policy.load_state_dict(result.ema_state, strict=True)
        return cls(policy.eval(), tuple(result.losses), result)

    def save(self, folder: Path) -> None:
        """model.pt, config.json, loss_curve.json (see components/models/train.py)."""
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
        return cls(policy, losses)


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

    def __post_init__(self) -> None:
        n = len(self.phi)
        if self.phi.ndim != 2 or any(len(a) != n for a in (self.reward, self.expert, self.episode)):
            raise ValueError(
                f"FrozenFeatures: phi (N, d) and reward/expert/episode (N,) must agree, got "
                f"{self.phi.shape}, {self.reward.shape}, {self.expert.shape}, {self.episode.shape}"
            )
        if not (np.isfinite(self.phi).all() and np.isfinite(self.reward).all()):
            raise ValueError("FrozenFeatures: phi and reward must be finite")

    def save(self, folder: Path) -> None:
        """features.npz with the four arrays (no pickles)."""
        np.savez(
            folder / "features.npz",
            phi=self.phi,
            reward=self.reward,
            expert=self.expert,
            episode=self.episode,
        )

    @classmethod
    def load(cls, folder: Path) -> FrozenFeatures:
        """Read features.npz back."""
        with np.load(folder / "features.npz", allow_pickle=False) as z:
            return cls(z["phi"], z["reward"], z["expert"], z["episode"])
