"""Figures as PNG bytes, drawn on bare matplotlib `Figure` objects (no pyplot state, no global backend).

`trajectory_figure`: Fig. 1 `fig:trajectory`, robot trajectories of several methods on one episode over
the floor plan. Frame convention (components/world/grid.py): positions are (x, y) px with x the column and
y the row of the (H, W) grid, y growing downward, so the map is drawn with ``origin="upper"`` and the axes
in px. Colours follow the paper's Fig. 1: MATT-Diff blue, VBLL-rule green, VBLL orange; other methods take
the remaining colours of matplotlib's tab10 cycle. Targets' true paths are thin black lines and their final
positions coloured diamonds.

`calibration_figure` (ours): the selectors' observed coverage of the counterfactual rewards against the
nominal level of their central predictive intervals (components/evaluation/diagnostics.py `calibration`).
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from components.reports.render import source_name

__all__ = ["METHOD_COLOURS", "calibration_figure", "trajectory_figure"]

METHOD_COLOURS: dict[str, str] = {"MATT-Diff": "tab:blue", "VBLL-rule": "tab:green", "VBLL": "tab:orange"}
"""Fixed colours of the paper's Fig. 1."""

_OTHER_COLOURS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
_TARGET_COLOURS = ("gold", "magenta", "darkcyan", "crimson", "lime", "navy")


def trajectory_figure(
    plan_free: np.ndarray,
    trajectories: Mapping[str, np.ndarray],
    targets: np.ndarray,
    exist: np.ndarray,
    title: str,
    figsize: tuple[float, float] = (8.0, 5.0),
    dpi: int = 100,
) -> bytes:
    """Render Fig. 1 as a PNG.

    Args:
        plan_free: (H, W) bool, True where the floor plan is free; row = y px, column = x px.
        trajectories: method name -> (T, 3) robot poses (x px, y px, theta rad) of that method's episode.
        targets: (T, J, 2) px true target positions of the episode (identical for every method: the target
            stream depends only on the seed). Rows of non-existing slots are ignored.
        exist: (J,) bool, True where the slot holds a target.
        title: figure title.
        figsize: figure size, inches.
        dpi: resolution; the PNG is figsize * dpi pixels.

    Returns:
        The PNG file's bytes.

    Raises:
        ValueError: on a wrong shape, an empty ``trajectories``, or non-finite robot poses.
    """
    plan_free = np.asarray(plan_free)
    targets = np.asarray(targets, dtype=np.float64)
    exist = np.asarray(exist)
    if plan_free.ndim != 2 or plan_free.dtype != np.bool_:
        raise ValueError(f"plan_free must be a (H, W) bool array, got {plan_free.dtype} {plan_free.shape}")
    if targets.ndim != 3 or targets.shape[-1] != 2:
        raise ValueError(f"targets must have shape (T, J, 2) px, got {targets.shape}")
    if exist.dtype != np.bool_ or exist.shape != targets.shape[1:2]:
        raise ValueError(
            f"exist must be a bool array of shape (J,) = {targets.shape[1:2]}, got {exist.shape}"
        )
    if not trajectories:
        raise ValueError("trajectories must hold at least one method")
    poses = {}
    for name, traj in trajectories.items():
        traj = np.asarray(traj, dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] != 3 or traj.shape[0] == 0:
            raise ValueError(
                f"trajectories[{name!r}] must have shape (T, 3) (x px, y px, theta rad), got {traj.shape}"
            )
        if traj.shape[0] != targets.shape[0]:
            raise ValueError(
                f"trajectories[{name!r}] has {traj.shape[0]} steps but targets has T = {targets.shape[0]}"
            )
        if not np.isfinite(traj).all():
            raise ValueError(f"trajectories[{name!r}] must be finite")
        poses[name] = traj

    H, W = plan_free.shape
    # A bare Figure on the Agg canvas: no pyplot state, no global backend switch, nothing to close.
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    # Free cells white, obstacles dark grey.
    shade = np.where(plan_free, 1.0, 0.25)
    ax.imshow(
        shade, cmap="gray", vmin=0.0, vmax=1.0, origin="upper", extent=(0, W, H, 0), interpolation="nearest"
    )
    others = iter(_OTHER_COLOURS * (1 + len(poses) // len(_OTHER_COLOURS)))
    for name, traj in poses.items():
        colour = METHOD_COLOURS.get(name) or next(others)
        ax.plot(traj[:, 0], traj[:, 1], color=colour, linewidth=1.5, label=name)
        ax.plot(traj[0, 0], traj[0, 1], marker="o", color=colour, markersize=5)
    for j in np.flatnonzero(exist):
        path = targets[:, j]
        path = path[np.isfinite(path).all(axis=1)]
        if len(path) == 0:
            continue
        colour = _TARGET_COLOURS[j % len(_TARGET_COLOURS)]
        ax.plot(path[:, 0], path[:, 1], color="black", linewidth=0.6, alpha=0.6)
        ax.plot(path[-1, 0], path[-1, 1], marker="D", color=colour, markeredgecolor="black", markersize=7)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


CALIBRATION_COLUMNS = ("method", "source", "window", "level", "coverage")
"""The columns `calibration_figure` reads (those of components/evaluation/diagnostics.py `calibration`)."""
CALIBRATION_COLUMNS_PER_ROW = 2
"""Panels side by side in the calibration figure: two (840 px) fit the Dagster UI's dialog (80 % of the
window), four in a row (1680 px) did not."""


def calibration_figure(cal: pd.DataFrame) -> bytes:
    """PNG: observed vs nominal coverage, a panel per (source, window) in rows of two, a line per selector.

    Args:
        cal: one row per (method, source, window, level) with the columns CALIBRATION_COLUMNS: level and
            coverage are shares in [0, 1], window in steps (components/evaluation/diagnostics.py
            `calibration`). Empty gives one empty panel.

    Returns:
        The PNG file's bytes: the panels in rows of at most CALIBRATION_COLUMNS_PER_ROW (so the picture fits
        the Dagster UI's dialog), each panel 420 px wide and 400 px high.

    Raises:
        ValueError: if `cal` lacks a column.
    """
    missing = [c for c in CALIBRATION_COLUMNS if c not in cal.columns]
    if missing:
        raise ValueError(f"calibration frame lacks columns {missing}; need {CALIBRATION_COLUMNS}")
    panels = list(cal.groupby(["source", "window"]).groups) or [("none", 0)]
    cols = min(len(panels), CALIBRATION_COLUMNS_PER_ROW)
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(4.2 * cols, 4.0 * rows), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[len(panels) :]:
        ax.set_axis_off()  # an odd panel count leaves the last cell empty
    for ax, (source, window) in zip(axes, panels, strict=False):
        ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
        part = cal[(cal["source"] == source) & (cal["window"] == window)]
        for method, g in part.groupby("method", sort=False):
            ax.plot(g["level"], g["coverage"], marker="o", ms=3, label=method)
        ax.set_title(f"{source_name(str(source))}, window {window} steps", fontsize=9)
        ax.set_xlabel("nominal central interval")
        ax.set_ylabel("observed coverage")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


LEARNING_CURVE_COLUMNS = ("step", "separation", "separation_lo", "separation_hi", "hit_share", "diag_error")
"""Columns `learning_curve_figure` reads (components/reports/policy_report.py `learning_curve`)."""


def learning_curve_figure(curve: pd.DataFrame) -> bytes:
    """PNG: conditioning fidelity against optimizer steps, two panels side by side.

    Left: the separation score with its 95 % interval (shaded) and the zero line (the condition ignored).
    Right: the hit share (the closest condition is the recording expert) with the chance level 1/K dashed,
    and the mean diagonal action error (the policy told the recording expert) on a second axis.

    Args:
        curve: one row per checkpoint, LEARNING_CURVE_COLUMNS, plus `chance`.

    Raises:
        ValueError: if `curve` lacks a column or is empty.
    """
    missing = [c for c in (*LEARNING_CURVE_COLUMNS, "chance") if c not in curve.columns]
    if missing or curve.empty:
        raise ValueError(
            f"learning curve needs rows with columns {LEARNING_CURVE_COLUMNS} + chance; lacks {missing}"
        )
    c = curve.sort_values("step")
    fig = Figure(figsize=(8.4, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    left.fill_between(c["step"], c["separation_lo"], c["separation_hi"], alpha=0.25, color="C0")
    left.plot(c["step"], c["separation"], marker="o", ms=4, color="C0", label="separation")
    left.axhline(0.0, color="0.5", lw=1, ls="--", label="condition ignored")
    left.set_xlabel("optimizer steps")
    left.set_ylabel("off-diagonal - diagonal action error")
    left.legend(fontsize=7, loc="best")
    right.plot(c["step"], c["hit_share"], marker="o", ms=4, color="C1", label="hit share")
    right.axhline(float(c["chance"].iloc[0]), color="C1", lw=1, ls="--", label="chance")
    right.set_ylim(0, 1)
    right.set_xlabel("optimizer steps")
    right.set_ylabel("hit share")
    twin = right.twinx()
    twin.plot(c["step"], c["diag_error"], marker="s", ms=3, color="C2", label="diagonal error")
    twin.set_ylabel("diagonal action error")
    lines = right.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    right.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


ONLINE_CURVE_COLUMNS = ("round", "nll", "nll_lo", "nll_hi", "deployment_nll")
"""Columns `online_curve_figure` reads (`online_report.online_curve`)."""


def online_curve_figure(curve: pd.DataFrame) -> bytes:
    """PNG: online VBLL's NLL against deployment rounds.

    The evaluation NLL of each round's heads on the paired evaluation episodes, with the 95 % interval of its
    paired difference from round 0 drawn around it (shaded), and the mean NLL of the round's own deployment
    episodes (the episodes it learned from; round 0 has none).

    Raises:
        ValueError: if `curve` lacks a column or is empty.
    """
    missing = [c for c in ONLINE_CURVE_COLUMNS if c not in curve.columns]
    if missing or curve.empty:
        raise ValueError(f"online curve needs rows with columns {ONLINE_CURVE_COLUMNS}; lacks {missing}")
    c = curve.sort_values("round")
    fig = Figure(figsize=(5.6, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.fill_between(c["round"], c["nll_lo"], c["nll_hi"], alpha=0.25, color="C0")
    ax.plot(c["round"], c["nll"], marker="o", ms=4, color="C0", label="evaluation (paired seeds), LCB")
    deployed = c[c["round"] > 0]
    ax.plot(
        deployed["round"],
        deployed["deployment_nll"],
        marker="s",
        ms=3,
        ls=":",
        color="C1",
        label="deployment episodes of the round",
    )
    ax.set_xlabel("deployment rounds")
    ax.set_ylabel("NLL (nats), lower is better")
    ax.set_xticks(list(c["round"]))
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
