"""Pictures of floor plans for asset metadata: a PNG of the grid (embedded by components/reports/markdown)."""

from __future__ import annotations

import io
import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from components.world.grid import FloorPlan


def plan_png(plan: FloorPlan, max_px: int = 800) -> bytes:
    """A PNG picture of a plan: free white, obstacle black, titled with its name and size.

    Grids larger than `max_px` are shrunk by an integer factor s, and an s x s block is drawn black if any
    of its cells is obstacle, so 1-cell walls stay visible.

    Args:
        plan: the floor plan; `plan.free` is (H, W) bool.
        max_px: the longer side of the drawn map is at most this many image pixels.

    Returns:
        PNG bytes (matplotlib Agg; the image is the map plus a title strip).

    Raises:
        ValueError: if `max_px` < 16.
    """
    if max_px < 16:
        raise ValueError(f"max_px must be >= 16, got {max_px}")
    H, W = plan.shape
    s = max(1, math.ceil(max(H, W) / max_px))
    shown = _block_all(plan.free, s)
    h, w = shown.shape
    title_px = 30
    dpi = 100
    fig = Figure(figsize=(w / dpi, (h + title_px) / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, h / (h + title_px)))
    ax.imshow(shown, cmap="gray", vmin=0, vmax=1, interpolation="nearest", origin="upper", aspect="auto")
    ax.set_axis_off()
    fig.suptitle(
        f"{plan.name}  {W} x {H} px  ({W / plan.px_per_m:.2f} x {H / plan.px_per_m:.2f} m)",
        y=1.0 - 2.0 / (h + title_px),
        va="top",
        fontsize=8,
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _block_all(free: np.ndarray, s: int) -> np.ndarray:
    """(ceil(H/s), ceil(W/s)) float: 1 where all cells of an s x s block are free (padding counts as free)."""
    if s == 1:
        return free.astype(np.float64)
    H, W = free.shape
    padded = np.pad(free, ((0, -H % s), (0, -W % s)), constant_values=True)
    blocks = padded.reshape(padded.shape[0] // s, s, padded.shape[1] // s, s)
    return blocks.all(axis=(1, 3)).astype(np.float64)
