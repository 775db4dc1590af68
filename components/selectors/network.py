"""The small MLP on frozen features shared by the baseline selectors, and its seeded training loop.

    phi (B, D) -> Linear(D, m) -> ReLU -> [dropout] -> Linear(m, m) -> ReLU -> [dropout] -> Linear(m, K)

Dropout is applied through explicit multiplicative masks drawn from a ``torch.Generator`` (never the
global RNG), so training and MC-dropout inference are reproducible from a seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from params.selectors import MLPSelectorParams

DropoutMasks = tuple[torch.Tensor, torch.Tensor]


class MLPNet(nn.Module):
    """Two hidden layers of width m and K outputs.

    Args:
        d: input feature dimension D.
        hidden: hidden width m.
        n_out: outputs K.
    """

    def __init__(self, d: int, hidden: int, n_out: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, n_out)

    def hidden_features(self, x: torch.Tensor, masks: DropoutMasks | None = None) -> torch.Tensor:
        """Last hidden layer ``h (B, m)`` for ``x (B, D)``; ``masks`` are two ``(B or 1, m)`` multipliers."""
        h = torch.relu(self.fc1(x))
        if masks is not None:
            h = h * masks[0]
        h = torch.relu(self.fc2(h))
        if masks is not None:
            h = h * masks[1]
        return h

    def forward(self, x: torch.Tensor, masks: DropoutMasks | None = None) -> torch.Tensor:
        """``x (B, D) -> (B, K)``."""
        return self.out(self.hidden_features(x, masks))


def init_network(net: MLPNet, generator: torch.Generator) -> None:
    """Re-draw every weight with PyTorch's default Linear init, from ``generator``."""
    with torch.no_grad():
        for layer in (net.fc1, net.fc2, net.out):
            nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(layer.in_features)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def dropout_masks(n: int, hidden: int, rate: float, generator: torch.Generator) -> DropoutMasks:
    """Two inverted-dropout masks ``(n, m)``: 0 with probability ``rate``, else ``1 / (1 - rate)``."""
    keep = 1.0 - rate
    return tuple(torch.bernoulli(torch.full((n, hidden), keep), generator=generator) / keep for _ in range(2))  # type: ignore[return-value]


def train_network(
    net: MLPNet,
    phi: np.ndarray,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    p: MLPSelectorParams,
    generator: torch.Generator,
    dropout: float = 0.0,
) -> float:
    """Adam on mini-batches in a seeded order; returns the last epoch's mean loss.

    Args:
        net: network to train in place.
        phi: (N, D) standardized features.
        loss_fn: ``(outputs (B', K), idx (B',) int64 sample indices) -> () loss``.
        p: network training settings.
        generator: batch order and dropout masks.
        dropout: dropout rate during training (0 disables it).

    Raises:
        ValueError: on a non-finite loss.
    """
    x = torch.as_tensor(phi, dtype=torch.float32)
    N = x.shape[0]
    opt = torch.optim.Adam(net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
    batch = min(p.batch_size, N)
    last = float("nan")
    net.train()
    for _ in range(p.epochs):
        order = torch.randperm(N, generator=generator)
        total = 0.0
        for start in range(0, N, batch):
            idx = order[start : start + batch]
            masks = dropout_masks(len(idx), p.hidden, dropout, generator) if dropout > 0 else None
            loss = loss_fn(net(x[idx], masks), idx)
            if not torch.isfinite(loss):
                raise ValueError(f"non-finite selector loss {loss.item()}")
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        last = total / N
    net.eval()
    return last
