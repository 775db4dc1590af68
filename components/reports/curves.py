"""Training curves for asset metadata and checks: the picture, and how far the loss fell."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure


def loss_ends(losses: Sequence[float], fraction: float = 0.05) -> tuple[float, float]:
    """Mean loss over the first and over the last `fraction` of the steps (at least one step each).

    Args:
        losses: (S,) loss of every optimizer step, S >= 1.
        fraction: share of the steps averaged at each end, in (0, 0.5].

    Returns:
        (first, last): the two means; NaN when a window holds a NaN or infinite loss.

    Raises:
        ValueError: if `losses` is empty or `fraction` is outside (0, 0.5].
    """
    y = np.asarray(losses, dtype=np.float64)
    if y.ndim != 1 or y.size == 0:
        raise ValueError(f"losses must be a non-empty (S,) sequence, got shape {y.shape}")
    if not 0.0 < fraction <= 0.5:
        raise ValueError(f"fraction must be in (0, 0.5], got {fraction}")
    n = max(1, int(y.size * fraction + 1e-9))
    ends = (y[:n], y[-n:])
    return tuple(float(w.mean()) if np.isfinite(w).all() else float("nan") for w in ends)


def loss_caption(losses: Sequence[float], what: str, smooth: int = 20) -> str:
    """What `curve_png` draws for one loss curve, in words, with the two ends of `loss_ends`."""
    first, last = loss_ends(losses)
    return (
        f"{what} of each of the {len(losses)} optimizer steps (faint) and its {smooth}-step moving average; "
        f"mean {first:.4g} over the first 5 % of steps, {last:.4g} over the last 5 %."
    )


def curve_png(curves: Mapping[str, Sequence[float]], ylabel: str, title: str, smooth: int = 20) -> bytes:
    """PNG of one or more loss curves (raw, faint, and a moving average of `smooth` steps)."""
    fig = Figure(figsize=(6, 3.2), dpi=100)
    ax = fig.add_subplot()
    for name, values in curves.items():
        y = np.asarray(values, dtype=np.float64)
        if y.size == 0:
            raise ValueError(f"curve {name!r} is empty")
        (line,) = ax.plot(y, alpha=0.3, lw=0.8)
        w = max(1, min(smooth, y.size))
        avg = np.convolve(y, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(w - 1, y.size), avg, color=line.get_color(), lw=1.6, label=name)
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()
