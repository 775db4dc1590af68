"""Batch-invariant inference kernels: a row's result does not depend on how many rows share the call.

Lockstep evaluation (`components/evaluation/rollout.py`) runs the encoder and the sampler once on the batch
of every live episode; its tables must equal the per-episode loop's bit for bit, because one flipped last
bit in an action changes a closed-loop trajectory from then on. Each row of a batched network is computed
independently, but CPU libraries choose their kernels by problem size, and two kernels may sum the same
products in a different order. Measured on this project's CPUs (torch 2.13, MKL 2024.2, oneDNN 3.12;
tests/components/models/test_batch_invariant.py checks it wherever the tests run):

- MKL's sgemm gives row i of ``x @ W^T`` bit-identically for any number of rows M >= 16, but takes other
  kernels for M <= 8, whose results differ in the last bits (K >= 256).
- OpenBLAS (numpy's matmul, used by the VBLL heads) computes one row (M = 1) by another kernel than M >= 2.
- oneDNN's 2-D convolution gives sample i identically for every batch N >= 2, but not for N = 1 (seen on
  the 64 -> 128 channel, 16 x 16 layer of the map stem).

- Layout matters as much as row count. A GEMM whose input is a strided view (a transposed (B, T, C) view
  of a (B, C, T) tensor, overlapping unfolded windows, an expanded batch) runs another kernel than the same
  values stored row-major: `x.reshape(-1, C)` of such a view is itself a view for B = 1 (MKL then runs a
  transposed-A GEMM) but a row-major copy for B >= 2. On the Intel Xeon the two kernels happened to agree bit
  for bit; on the AMD EPYC (Zen 4) they differ by up to 4e-6, which broke lockstep = per-episode there.

So the inference paths pad and copy: a GEMM with fewer than `MIN_GEMM_ROWS` rows gets zero rows appended,
a convolution of one sample runs on two (the sample twice), the padding is sliced off, and every operand a
helper hands to a GEMM or a convolution is contiguous (row-major), whatever the caller's layout; a copy of
an already contiguous tensor is free. Training batches never need the padding. Elementwise ops, per-sample
norms and batched matmuls (`torch.bmm`, one GEMM per batch entry, given contiguous entries) are invariant
as they are. tests/components/models/test_gemm_layout.py records the layout of every GEMM the inference
path issues, so a strided operand fails on any CPU, not only where the BLAS happens to differ.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MIN_CONV_BATCH", "MIN_GEMM_ROWS", "Mish", "addmm_rows", "conv2d", "linear", "mish", "pad_rows"]

MIN_GEMM_ROWS = 16
"""Fewest rows a GEMM runs with; smaller calls are zero-padded up to it."""
MIN_CONV_BATCH = 2
"""Fewest samples a convolution runs with; a single sample is duplicated."""


def _pad_rows(x: torch.Tensor, rows: int) -> torch.Tensor:
    """x with zero rows appended up to `rows`, always contiguous (row-major: see the module doc)."""
    if x.shape[0] < rows:
        return torch.cat([x, x.new_zeros(rows - x.shape[0], *x.shape[1:])])
    return x.contiguous()


def pad_rows(x: np.ndarray, rows: int = MIN_GEMM_ROWS) -> np.ndarray:
    """x (B, ...) with zero rows appended up to `rows`, C-contiguous (a copy only when x is not), for
    row-wise models such as the selectors: score the padded batch, keep the first B rows."""
    if x.shape[0] >= rows:
        return np.ascontiguousarray(x)
    return np.concatenate([x, np.zeros((rows - x.shape[0], *x.shape[1:]), dtype=x.dtype)])


def addmm_rows(bias: torch.Tensor, x: torch.Tensor, w_t: torch.Tensor) -> torch.Tensor:
    """``bias + x @ w_t`` with at least `MIN_GEMM_ROWS` rows in the GEMM.

    Args:
        bias: (N,) or (M, N).
        x: (M, K).
        w_t: (K, N).

    Returns:
        (M, N), each row independent of M and of x's layout.
    """
    M = x.shape[0]
    if bias.ndim == 2:
        bias = _pad_rows(bias, MIN_GEMM_ROWS)
    y = torch.addmm(bias, _pad_rows(x, MIN_GEMM_ROWS), w_t.contiguous())
    return y[:M] if M < MIN_GEMM_ROWS else y


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """`F.linear` over the last axis of x (..., K) with weight (N, K), rows padded to `MIN_GEMM_ROWS`.

    Returns:
        (..., N), each row independent of how many rows x has and of x's layout.
    """
    lead = x.shape[:-1]
    x2 = x.reshape(-1, x.shape[-1])  # a strided view for some layouts: _pad_rows makes it row-major
    M = x2.shape[0]
    y = F.linear(_pad_rows(x2, MIN_GEMM_ROWS), _weight_layout(weight), bias)
    return y[:M].reshape(*lead, weight.shape[0])


def _weight_layout(weight: torch.Tensor) -> torch.Tensor:
    """weight (N, K) contiguous: `F.linear` hands the GEMM its transpose, so every call sees one layout."""
    return weight.contiguous()


def conv2d(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """``conv(x)`` for x (B, C, H, W), run on at least `MIN_CONV_BATCH` samples, stored contiguously."""
    if x.shape[0] >= MIN_CONV_BATCH:
        return conv(x.contiguous())
    return conv(x.expand(MIN_CONV_BATCH, *x.shape[1:]).contiguous())[: x.shape[0]]


def mish(x: torch.Tensor) -> torch.Tensor:
    """Mish(x) = x tanh(softplus(x)) = x n / (n + 2) with n = e^x (e^x + 2), for inference.

    tanh(log(1 + e^x)) = ((1 + e^x)^2 - 1) / ((1 + e^x)^2 + 1); e^x is clamped at x = 20, where the ratio is
    1 in float32. Four elementwise passes, several times faster than torch's own CPU Mish on the activations
    of a lockstep batch (about 20k entries); it agrees with `F.mish` to float32 rounding (tested).
    """
    e = x.clamp(max=20.0).exp_()
    n = e.mul(e.add(2.0))
    return n.div_(n.add(2.0)).mul_(x)


class _MishFunction(torch.autograd.Function):
    """Mish with a hand-written backward, d/dx x t(x) = t + x sigmoid(x) (1 - t^2), t = tanh(softplus(x)):
    about 30 % faster than torch's CPU kernels forward and backward (measured at the stem's 2 M entries)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        e = x.clamp(max=20.0).exp_()
        n = e * (e + 2.0)
        t = n.div_(n + 2.0)  # tanh(softplus(x)), see `mish`
        ctx.save_for_backward(x, t)
        return x * t

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        x, t = ctx.saved_tensors
        return grad * torch.addcmul(t, x * torch.sigmoid(x), 1.0 - t * t)


class Mish(nn.Module):
    """nn.Mish: with a gradient recorded (training) through `_MishFunction`, otherwise (inference:
    evaluation, feature extraction) the in-place `mish`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _MishFunction.apply(x) if torch.is_grad_enabled() and x.requires_grad else mish(x)
