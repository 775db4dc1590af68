"""The contract every fitted expert selector meets, input checks, and the standardization they share.

A selector is fitted offline on frozen encoder features ``phi (N, D)``, rewards ``r (N,)`` of eq. (8)
(negative average NLL, higher is better) and the generating expert ``k (N,)`` in ``{0, ..., K-1}``. At
evaluation time it scores a batch of contexts ``phi (B, D)`` with a predicted reward ``mean (B, K)`` and a
width ``std (B, K)`` (the MoE gate returns class probabilities and ``None``); a rule of ``rules.py`` turns
the scores into a choice ``k (B,)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
import torch

RewardStandardization = Literal["global", "per_head", "none"]
REWARD_STANDARDIZATIONS: tuple[str, ...] = ("global", "per_head", "none")


@runtime_checkable
class Selector(Protocol):
    """A fitted selector: scores contexts and round-trips through ``(config, state_dict)``."""

    name: str
    """Registry name: 'vbll', 'moe', 'mlp', 'mc_dropout' or 'neuralcb'."""

    def scores(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Score ``phi (B, D)``: ``mean (B, K)`` nats (MoE: probabilities), ``std (B, K)`` or None."""
        ...

    def config(self) -> dict[str, Any]:
        """JSON-serializable settings that, with ``state_dict()``, rebuild the selector."""
        ...

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Every fitted array, as CPU tensors."""
        ...


def check_training_data(
    phi: np.ndarray | torch.Tensor, r: np.ndarray | torch.Tensor, k: np.ndarray | torch.Tensor, n_experts: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate and convert a selector's training set.

    Args:
        phi: (N, D) frozen features.
        r: (N,) rewards of eq. (8), negative NLL (nats).
        k: (N,) generating expert, ints in ``{0, ..., n_experts - 1}``.
        n_experts: K.

    Returns:
        ``phi (N, D) float32``, ``r (N,) float64``, ``k (N,) int64`` as numpy arrays (copies).

    Raises:
        ValueError: on a wrong shape, a non-finite value, an expert index out of range, or an expert with
            no sample (each head must see its own expert's data).
    """
    phi = np.array(phi, dtype=np.float32)
    r = np.array(r, dtype=np.float64)
    k_raw = np.asarray(k)
    if phi.ndim != 2:
        raise ValueError(f"phi must be (N, D), got shape {phi.shape}")
    N = phi.shape[0]
    if r.shape != (N,):
        raise ValueError(f"r must be (N,) = ({N},), got shape {r.shape}")
    if k_raw.shape != (N,):
        raise ValueError(f"k must be (N,) = ({N},), got shape {k_raw.shape}")
    if not np.issubdtype(k_raw.dtype, np.integer):
        raise TypeError(f"k must hold integers, got dtype {k_raw.dtype}")
    if not (np.isfinite(phi).all() and np.isfinite(r).all()):
        raise ValueError("phi and r must be finite")
    k = k_raw.astype(np.int64)
    if N == 0 or k.min() < 0 or k.max() >= n_experts:
        raise ValueError(f"k must lie in {{0, ..., {n_experts - 1}}} and N must be > 0")
    counts = np.bincount(k, minlength=n_experts)
    if (counts == 0).any():
        raise ValueError(f"every expert needs at least one sample, counts per expert: {counts.tolist()}")
    return phi, r, k


def check_features(phi: np.ndarray | torch.Tensor, d: int) -> np.ndarray:
    """Validate contexts to score: ``phi (B, D)`` with ``D = d``; returns a float32 numpy array."""
    if isinstance(phi, torch.Tensor):
        phi = phi.detach().cpu().numpy()
    phi = np.asarray(phi, dtype=np.float32)
    if phi.ndim != 2 or phi.shape[1] != d:
        raise ValueError(f"phi must be (B, {d}), got shape {phi.shape}")
    return phi


@dataclass(frozen=True)
class Standardizer:
    """Affine maps between original units and the units a selector is fitted in.

    Rewards are mapped per head, ``r_s = (r - r_mean[k]) / r_scale[k]``; with ``global`` standardization
    every head shares one mean and scale, so the map is the same increasing affine function for all
    experts and ``argmax_k (mean - lam * std)`` is the same in both units. Features are z-scored per
    dimension with the statistics of the whole training set (a constant dimension keeps scale 1).
    """

    phi_mean: np.ndarray
    """(D,) feature mean, zeros when features are not standardized."""
    phi_scale: np.ndarray
    """(D,) feature std, ones when features are not standardized."""
    r_mean: np.ndarray
    """(K,) reward mean per head, nats."""
    r_scale: np.ndarray
    """(K,) reward scale per head, nats."""

    @classmethod
    def fit(
        cls,
        phi: np.ndarray,
        r: np.ndarray,
        k: np.ndarray,
        n_experts: int,
        rewards: RewardStandardization,
        features: bool,
    ) -> Standardizer:
        """Statistics of a checked training set (``check_training_data``).

        Args:
            phi: (N, D) features.
            r: (N,) rewards, nats.
            k: (N,) experts.
            n_experts: K.
            rewards: 'global' (one mean/std over all samples), 'per_head' (each expert's own samples) or
                'none'.
            features: z-score the feature dimensions.
        """
        if rewards not in REWARD_STANDARDIZATIONS:
            raise ValueError(f"rewards must be one of {REWARD_STANDARDIZATIONS}, got {rewards!r}")
        D = phi.shape[1]
        if features:
            phi_mean = phi.mean(0, dtype=np.float64)
            phi_scale = phi.std(0, dtype=np.float64)
            phi_scale = np.where(phi_scale > 1e-8, phi_scale, 1.0)
        else:
            phi_mean, phi_scale = np.zeros(D), np.ones(D)
        if rewards == "global":
            scale = r.std() if r.std() > 1e-8 else 1.0
            r_mean, r_scale = np.full(n_experts, r.mean()), np.full(n_experts, scale)
        elif rewards == "per_head":
            r_mean = np.array([r[k == j].mean() for j in range(n_experts)])
            r_scale = np.array([r[k == j].std() for j in range(n_experts)])
            r_scale = np.where(r_scale > 1e-8, r_scale, 1.0)
        else:
            r_mean, r_scale = np.zeros(n_experts), np.ones(n_experts)
        return cls(
            phi_mean.astype(np.float32),
            phi_scale.astype(np.float32),
            r_mean.astype(np.float64),
            r_scale.astype(np.float64),
        )

    def features(self, phi: np.ndarray) -> np.ndarray:
        """``phi (B, D)`` -> standardized ``(B, D)`` float32."""
        return ((phi - self.phi_mean) / self.phi_scale).astype(np.float32)

    def rewards(self, r: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``r (N,)`` nats of experts ``k (N,)`` -> standardized ``(N,)``."""
        return (r - self.r_mean[k]) / self.r_scale[k]

    def to_reward_units(self, mean_s: np.ndarray, std_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Standardized ``mean_s, std_s (B, K)`` -> ``(mean, std) (B, K)`` in nats."""
        return self.r_mean + self.r_scale * mean_s, self.r_scale * std_s

    def state_dict(self, prefix: str = "") -> dict[str, torch.Tensor]:
        """The four arrays as tensors, keys ``prefix + field``."""
        return {
            prefix + name: torch.from_numpy(np.array(getattr(self, name)))
            for name in ("phi_mean", "phi_scale", "r_mean", "r_scale")
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor], prefix: str = "") -> Standardizer:
        """Inverse of ``state_dict``."""
        return cls(
            **{n: state[prefix + n].numpy().copy() for n in ("phi_mean", "phi_scale", "r_mean", "r_scale")}
        )
