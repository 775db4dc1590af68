"""Table IV `tab:inference_time`: inference time per control step, ms, on a named machine.

A row reports, over every control step of every episode of one method pooled (`step_time_stats`), the
mean (the paper's figure: a re-planning step carries its decision, so the mean includes every replanning
burst) and, ours, the median and the 95th percentile. The machine is named in the caption. A learned
method decides once per T_act steps and replays its action chunk in between, so its median step costs
~0 ms; the Markdown says so under the table (`decision_legend`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from components.reports.render import escape_latex

__all__ = ["TIME_STATS", "InferenceTable", "decision_legend", "inference_table", "step_time_stats"]

TIME_STATS = ("mean", "median", "p95")
"""Per-control-step statistics of Table IV: the paper's figure (mean) and ours (median, 95th percentile)."""


def step_time_stats(step_ms: np.ndarray) -> dict[str, float]:
    """Mean, median and 95th percentile of per-control-step inference times (ms), every step pooled.

    Args:
        step_ms: (N,) ms spent in each control step of every episode (`infer_ms` of an evaluation's step
            table): a re-planning step carries its decision, so the mean includes every replanning burst.

    Raises:
        ValueError: when empty, negative or not finite.
    """
    x = np.asarray(step_ms, dtype=np.float64)
    if x.size == 0 or not np.isfinite(x).all() or (x < 0).any():
        raise ValueError(f"step times must be a non-empty array of finite ms >= 0, got {x.size} values")
    return {"mean": float(x.mean()), "median": float(np.median(x)), "p95": float(np.percentile(x, 95))}


@dataclass(frozen=True)
class InferenceTable:
    """Table IV `tab:inference_time`: inference time per control step, ms, on a named machine."""

    frame: pd.DataFrame
    """Columns method, ms_per_step (mean: the paper's figure), ms_per_step_median, ms_per_step_p95 (ours),
    and paper_ms_per_step when the paper's numbers were joined."""
    device: str
    """The machine the times were measured on (CPU/GPU model, threads, library versions)."""
    note: str = ""
    """How the times were taken (e.g. decisions shared by a lockstep batch), in the caption and the CSV."""
    legend: str = ""
    """What a reader needs to read the numbers (`decision_legend`), under the Markdown table only."""

    def _caption(self) -> str:
        return f"Inference time per control step on {self.device}" + (f"; {self.note}" if self.note else "")

    def to_markdown(self) -> str:
        """Markdown table with the device (and the note) in a caption line."""
        paper = "paper_ms_per_step" in self.frame.columns
        head = "| Method | Mean (ms) ↓ | Median (ms) (ours) | 95th pct. (ms) (ours) |" + (
            " paper mean (ms) |" if paper else ""
        )
        lines = [self._caption(), "", head, "|---|:---:|:---:|:---:|" + (":---:|" if paper else "")]
        for _, r in self.frame.iterrows():
            extra = f" {r['paper_ms_per_step']:.2f} |" if paper else ""
            lines.append(
                f"| {r['method']} | {r['ms_per_step']:.2f} | {r['ms_per_step_median']:.2f} | "
                f"{r['ms_per_step_p95']:.2f} |{extra}"
            )
        if self.legend:
            lines += ["", self.legend]
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """The frame as CSV plus ``device`` and ``note`` columns."""
        return self.frame.assign(device=self.device, note=self.note).to_csv(index=False)

    def to_latex(self) -> str:
        """A booktabs LaTeX table like the paper's Table IV (its mean column first), device in the caption."""
        lines = [
            "\\begin{table}[t]",
            "\\centering",
            f"\\caption{{{escape_latex(self._caption())}}}",
            "\\label{tab:inference_time}",
            "\\scriptsize",
            "\\setlength{\\tabcolsep}{3pt}",
            "\\begin{tabular}{lccc}",
            "\\toprule",
            "Method & Mean (ms) $\\downarrow$ & Median (ms) & 95th pct. (ms) \\\\",
            "\\midrule",
        ]
        lines += [
            f"{escape_latex(r['method'])} & {r['ms_per_step']:.2f} & {r['ms_per_step_median']:.2f} & "
            f"{r['ms_per_step_p95']:.2f} \\\\"
            for _, r in self.frame.iterrows()
        ]
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        return "\n".join(lines) + "\n"


def inference_table(
    times: Mapping[str, Mapping[str, float]],
    device: str,
    paper_csv_path: Path | str | None = None,
    note: str = "",
    legend: str = "",
) -> InferenceTable:
    """Table IV from measured per-control-step times.

    Args:
        times: method name -> {"mean", "median", "p95"} ms per control step (`step_time_stats`), in display
            order; the mean must be > 0.
        device: description of the machine that measured them (must be non-empty).
        paper_csv_path: optional path of paper_inference_time.csv (columns method, ms_per_step: the paper's
            mean) to join as ``paper_ms_per_step`` (NaN for methods the paper does not list).
        note: how the times were taken, shown in the caption.
        legend: shown under the Markdown table (`decision_legend`).

    Returns:
        The InferenceTable.

    Raises:
        ValueError: on an empty ``times``, a missing statistic, a non-finite or negative time, a mean that is
            not positive, or an empty device.
    """
    if not times:
        raise ValueError("times must name at least one method")
    if not device.strip():
        raise ValueError("device must describe the machine the times were measured on")
    for name, stats in times.items():
        if not isinstance(stats, Mapping) or set(stats) != set(TIME_STATS):
            raise ValueError(f"times of {name!r} must map {TIME_STATS} to ms, got {stats!r}")
        values = [stats[k] for k in TIME_STATS]
        if not all(isinstance(v, int | float | np.floating) and math.isfinite(v) and v >= 0 for v in values):
            raise ValueError(f"times of {name!r} must be finite ms >= 0, got {stats!r}")
        if not stats["mean"] > 0:
            raise ValueError(f"mean time of {name!r} must be positive, got {stats['mean']!r}")
    frame = pd.DataFrame(
        {
            "method": list(times),
            "ms_per_step": [float(t["mean"]) for t in times.values()],
            "ms_per_step_median": [float(t["median"]) for t in times.values()],
            "ms_per_step_p95": [float(t["p95"]) for t in times.values()],
        }
    )
    if paper_csv_path is not None:
        paper = pd.read_csv(paper_csv_path)
        if not {"method", "ms_per_step"} <= set(paper.columns):
            raise ValueError(f"{paper_csv_path} must have columns method, ms_per_step")
        lookup = dict(zip(paper["method"], paper["ms_per_step"].astype(float), strict=True))
        frame["paper_ms_per_step"] = [lookup.get(m, math.nan) for m in frame["method"]]
    return InferenceTable(frame, device, note, legend)


def decision_legend(medians: Mapping[str, float], decide_share: Mapping[str, float]) -> str:
    """Why a per-step median can print 0.00 ms: the methods whose median does, and how rarely they decide.

    A method decides once per T_act control steps; a learned one then replays its queued action chunk on
    the other steps, which costs ~0 ms, so more than half its steps (and its median) are ~0 ms while the
    mean spreads each decision's cost over its steps.

    Args:
        medians: method -> median ms per control step (`step_time_stats`), in display order.
        decide_share: method -> share of its control steps on which it decided, in [0, 1].

    Returns:
        One sentence naming each method whose median prints as 0.00, or '' when none does.
    """
    zero = [m for m, v in medians.items() if f"{v:.2f}" == "0.00"]
    if not zero:
        return ""
    shares = ", ".join(f"{m} {100 * decide_share[m]:.1f} %" for m in zero)
    names = " and ".join(zero)
    return (
        f"Median 0.00 ms ({names}): a decision comes on only part of the control steps ({shares}: one per "
        "T_act steps), and on the others the queued actions are replayed at ~0 ms, so more than half of the "
        "steps print 0.00. The mean spreads each decision over its steps (the paper's figure); the 95th "
        "percentile shows the decision steps."
    )
