"""The contract every fitted expert selector meets, input checks, and the standardization they share.

A selector is fitted offline on frozen encoder features ``phi (N, D)``, rewards ``r (N,)`` of eq. (8)
(negative average NLL, higher is better) and the generating expert ``k (N,)`` in ``{0, ..., K-1}``. At
evaluation time it scores a batch of contexts ``phi (B, D)`` with a predicted reward ``mean (B, K)`` and a
width ``std (B, K)`` (the MoE gate returns class probabilities and ``None``); a rule of ``rules.py`` turns
the scores into a choice ``k (B,)``.

Reward scale (DESIGN.md section 6). Every reward head of VBLL, MLP regression, MC dropout and NeuraLCB is
fitted in the units of one ``Standardizer``, built by ``Standardizer.fit`` from
``StandardizationParams``; no selector standardizes on its own. By default ('shared') the rewards of all
experts are centred and scaled by one mean and one std over all samples, and the features are z-scored
with the statistics of all samples. We chose this over an explicit per-head intercept with a wide prior:

* eq. (9) has no intercept and a zero-mean prior; in shared units it is fitted exactly as printed, so the
  conjugate-posterior checks of eq. (11) hold unchanged, and with little data every head falls back to the
  same value (the mean reward of all demonstrations), not to its own expert's mean;
* the map back to nats, ``r = r_mean + r_scale * r_s``, is one increasing affine function for every head,
  so ``argmax_k (mean - lam * std)`` is the same in both units: no rule of eq. (16)-(17) can prefer an
  expert through the standardization;
* a per-head intercept, however wide its prior, would be each expert's mean reward over its own
  demonstration episodes. With a handful of episodes per expert the episode explains most of the label
  variance (issue 9: 59 % with 4 episodes), so the intercept records which worlds that expert happened to
  be demonstrated in and becomes a fixed preference; the same holds for per-head centring, which is kept
  only as the tagged 'per_head' option. An expert can still be preferred where its features say so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, get_args, runtime_checkable

import numpy as np
import torch

from params.selectors import RewardStandardization, StandardizationParams

REWARD_STANDARDIZATIONS: tuple[str, ...] = get_args(RewardStandardization)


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
    phi, r, k = (x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x for x in (phi, r, k))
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
    """Validate contexts to score: ``phi (B, D)`` with ``D = d``; returns a C-contiguous float32 array.

    Row-major whatever the caller's layout: BLAS runs a transposed (F-ordered) or strided operand by another
    kernel, whose last bits differ on some CPUs, and a row's score must not depend on how it was sliced
    (components/models/batch_invariant.py).
    """
    if isinstance(phi, torch.Tensor):
        phi = phi.detach().cpu().numpy()
    phi = np.ascontiguousarray(phi, dtype=np.float32)
    if phi.ndim != 2 or phi.shape[1] != d:
        raise ValueError(f"phi must be (B, {d}), got shape {phi.shape}")
    return phi


@dataclass(frozen=True)
class Standardizer:
    """Affine maps between nats and the units the reward heads are fitted in (module docstring).

    Rewards map per head, ``r_s = (r - r_mean[k]) / r_scale[k]``. With 'shared' standardization every head
    has the same mean and scale, so the map is the same increasing affine function for all experts and
    ``argmax_k (mean - lam * std)`` is the same in both units. Features are z-scored per dimension with the
    statistics of the whole training set (a constant dimension keeps scale 1).
    """

    phi_mean: np.ndarray
    """(D,) feature mean, zeros when features are not standardized."""
    phi_scale: np.ndarray
    """(D,) feature std, ones when features are not standardized."""
    r_mean: np.ndarray
    """(K,) reward mean per head, nats (one value repeated K times when shared)."""
    r_scale: np.ndarray
    """(K,) reward scale per head, nats (one value repeated K times when shared)."""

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
            rewards: 'shared' (one mean/std over all samples), 'per_head' (each expert's own samples) or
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
        if rewards == "shared":
            scale = r.std() if r.std() > 1e-8 else 1.0
            r_mean, r_scale = np.full(n_experts, r.mean()), np.full(n_experts, scale)
        elif rewards == "per_head":
            # DEVIATION [R] eq:vbll_model: each head centred and scaled by its own expert's rewards, so far
            # from its data head k reverts to its expert's mean reward; kept only to compare with 'shared'
            # (module docstring: with few episodes per expert that mean is a property of the worlds).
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

    @classmethod
    def from_params(
        cls, phi: np.ndarray, r: np.ndarray, k: np.ndarray, n_experts: int, p: StandardizationParams
    ) -> Standardizer:
        """``fit`` with the profile's ``selectors.standardization``: what every reward selector calls."""
        return cls.fit(phi, r, k, n_experts, p.rewards, p.features)

    @property
    def shared(self) -> bool:
        """Every head has the same reward mean and scale."""
        return bool((self.r_mean == self.r_mean[0]).all() and (self.r_scale == self.r_scale[0]).all())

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
