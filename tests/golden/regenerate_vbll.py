"""Regenerate tests/golden/vbll_golden.json: a seeded one-batch VBLL loss (eq. (12)), its gradient norm,
and the predictive (eq. (14)-(15)) of heads fitted for a few steps.

Run from the project root:  .venv/bin/python tests/golden/regenerate_vbll.py

When regenerating is legitimate: only when a change is MEANT to alter the numbers of a fixed seed, i.e. a
deliberate change of the bound's terms or their scaling (eq. (11)-(12)), of the Cholesky parameterization,
of the initialization, optimizer or schedule of ``fit_vbll_heads``, of the standardization, or a torch
upgrade that changes kernels. Say which in the commit message. Regenerating to make a failing test pass
after an unintended change is not legitimate: the golden test exists to catch exactly that.

``compute_golden`` is also what tests/components/selectors/test_vbll.py calls (it loads this file by path).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from components.selectors.vbll import cholesky_factor, fit_vbll_heads, predict, vbll_loss
from params.selectors import StandardizationParams, VBLLParams

GOLDEN_PATH = Path(__file__).with_name("vbll_golden.json")
N, D, K = 64, 8, 3
FIT_PARAMS = VBLLParams(solver="adam", epochs=2, batch_size=16, lr=1e-2)
"""The Adam solver: a few seeded steps (the closed form has its own tests against the conjugate posterior)."""
FIT_STANDARDIZATION = StandardizationParams()
"""The default: one reward mean and std shared by every head."""


def golden_data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded ``phi (N, D)``, ``r (N,)`` nats around -15, ``k (N,)``."""
    gen = torch.Generator().manual_seed(0)
    phi = torch.randn(N, D, generator=gen)
    k = torch.arange(N) % K
    w = torch.randn(K, D, generator=gen)
    r = -15.0 + (phi * w[k]).sum(1) + 0.5 * torch.randn(N, generator=gen)
    return phi.numpy(), r.double().numpy(), k.numpy()


def compute_golden() -> dict[str, Any]:
    """The numbers stored in the golden file."""
    phi, r, k = golden_data()
    gen = torch.Generator().manual_seed(1)
    mu = (0.5 * torch.randn(K, D, generator=gen)).requires_grad_(True)
    L_offdiag = (0.1 * torch.randn(K, D, D, generator=gen)).requires_grad_(True)
    L_logdiag = (0.1 * torch.randn(K, D, generator=gen) - 1.0).requires_grad_(True)
    log_sigma_eta2 = (0.1 * torch.randn(K, generator=gen)).requires_grad_(True)
    r_s = torch.as_tensor((r - r.mean()) / r.std(), dtype=torch.float32)
    loss = vbll_loss(
        torch.as_tensor(phi),
        r_s,
        torch.as_tensor(k),
        mu,
        cholesky_factor(L_offdiag, L_logdiag),
        log_sigma_eta2,
        2.0,
        np.bincount(k, minlength=K),
    )
    loss.backward()
    grads = torch.cat([t.grad.flatten() for t in (mu, L_offdiag, L_logdiag, log_sigma_eta2)])
    heads = fit_vbll_heads(phi, r, k, FIT_PARAMS, seed=3, standardization=FIT_STANDARDIZATION)
    mean, std = predict(heads, phi[:4])
    return {
        "loss": loss.item(),
        "grad_norm": float(grads.norm()),
        "fit_mean": mean.tolist(),
        "fit_std": std.tolist(),
    }


if __name__ == "__main__":
    GOLDEN_PATH.write_text(json.dumps(compute_golden(), indent=2) + "\n")
    print(f"wrote {GOLDEN_PATH}")
