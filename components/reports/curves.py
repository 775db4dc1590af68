"""Training-curve pictures for asset metadata."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure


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
