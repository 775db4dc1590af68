"""From evaluations to the rendered report values: Tables I-IV with their side tables, Fig. 1, and the
selector diagnostics with their calibration figure.

What the table assets store and show: a `RenderedTable` (Markdown, CSV, LaTeX) whose extras hold, in this
order, our numbers beside the paper's (when the paper's CSV is given), the settings that produced the
numbers, and any further side table (Table I's paired-bootstrap intervals); and the Fig. 1 `Figure`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import pandas as pd

from components.evaluation.diagnostics import SelectorScores
from components.evaluation.registry import TableLayout
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES
from components.reports.artifact import Figure, RenderedTable, SelectorDiagnostics
from components.reports.figures import calibration_figure, trajectory_figure
from components.reports.inference_time import decision_legend, inference_table, step_time_stats
from components.reports.tables import paper_comparison, render_table
from components.world.plan_set import FloorPlanSet
from params import resolve_path

__all__ = [
    "episodes_by_method",
    "figure_1",
    "paper_csv",
    "render_inference_table",
    "render_paper_table",
    "selection_markdown",
    "selector_report",
    "settings_line",
    "ui_sections",
]

_COMPARED = [
    "method",
    "rmse_mean",
    "paper_rmse_mean",
    "nll_mean",
    "paper_nll_mean",
    "entropy_mean",
    "paper_entropy_mean",
]


def episodes_by_method(evaluations: Iterable[MethodEvaluation]) -> dict[str, pd.DataFrame]:
    """Method name -> its per-episode table, the results every table renderer takes."""
    return {ev.method: ev.episodes for ev in evaluations}


def paper_csv(path: Path | None, field: str) -> Path | None:
    """The resolved path of one of the paper's CSVs (a params path, relative to the project root).

    Args:
        path: the params value; None skips the paper's numbers.
        field: its params name, e.g. 'evaluation.paper_tables_csv', for the error message.

    Raises:
        FileNotFoundError: naming the field and the path when it does not exist.
    """
    if path is None:
        return None
    resolved = resolve_path(path)
    if not resolved.is_file():
        raise FileNotFoundError(
            f"{field} = {path}: {resolved} does not exist; point it at the paper's CSV or set it to null"
        )
    return resolved


def settings_line(episodes: int | Mapping[str, int], steps: int, lam: float | None = None) -> str:
    """What produced the numbers, printed under a table; `lam` only for tables whose rows read it.

    Args:
        episodes: paired episodes per method, or, when the table's kinds of methods run different counts,
            which methods -> count (e.g. {'per learned method': 20, 'per rule-based method': 50}).
    """
    counts = {"per method": episodes} if isinstance(episodes, int) else dict(episodes)
    if len(set(counts.values())) == 1:
        line = f"{next(iter(counts.values()))} paired episodes of {steps} steps per method"
    else:
        each = ", ".join(f"{n} {which}" for which, n in counts.items())
        line = f"paired episodes of {steps} steps: {each} (comparisons pair the episodes two methods share)"
        line = line[0].upper() + line[1:]
    if lam is None:
        return line + "."
    return line + f"; lambda = {lam:g} for every LCB/UCB method of Tables I-II."


def render_paper_table(
    layout: TableLayout,
    results: Mapping[str, pd.DataFrame],
    paper: Path | None,
    settings: str,
    extras: Mapping[str, str] | None = None,
) -> RenderedTable:
    """One of Tables I-III rendered three ways, with the paper's numbers beside ours and the settings line.

    Args:
        layout: the table (components/evaluation/registry.py).
        results: method name -> per-episode DataFrame (`episodes_by_method`).
        paper: the paper's tables CSV (`paper_csv`), or None.
        settings: `settings_line(...)`.
        extras: further side tables by title, after the settings.
    """
    table = render_table(layout, results)
    sections = {"settings": settings, **(extras or {})}
    if paper is not None:
        cmp = paper_comparison(table, paper)
        sections = {"ours vs paper": cmp[_COMPARED].to_markdown(index=False, floatfmt=".2f"), **sections}
    return RenderedTable(table.name, table.to_markdown(), table.to_csv(), table.to_latex(), sections)


def render_inference_table(
    layout: TableLayout, evaluations: Iterable[MethodEvaluation], device: str, paper: Path | None
) -> RenderedTable:
    """Table IV: mean (the paper's figure, every replanning burst included), median and 95th percentile of
    the inference time per control step, every step of every episode pooled, ms, on `device`.

    Args:
        layout: Table IV's layout; its rows name the methods, in display order.
        evaluations: at least the evaluations of those methods.
        device: the machine the times were measured on (`components.reports.machine.machine_name`).
        paper: the paper's inference-time CSV (`paper_csv`), or None.
    """
    by_method = {ev.method: ev for ev in evaluations}
    missing = [s.name for s in layout if s.name not in by_method]
    if missing:
        raise ValueError(f"Table {layout.name}: no evaluation of {missing}; have {sorted(by_method)}")
    rows = [(r.label, by_method[r.spec.name]) for r in layout.rows]
    times = {label: step_time_stats(ev.steps["infer_ms"].to_numpy()) for label, ev in rows}
    batch = max(int(ev.episodes["lockstep_batch"].max()) for _, ev in rows)
    note = ""
    if batch > 1:
        note = f"decisions of up to {batch} episodes batched in lockstep, each episode's share counted"
    for label, ev in rows:
        if "decisions" not in ev.episodes.columns:
            raise ValueError(f"the evaluation of {label!r} lacks the episodes column 'decisions'")
    share = {label: float(ev.episodes["decisions"].sum()) / len(ev.steps) for label, ev in rows}
    legend = decision_legend({label: t["median"] for label, t in times.items()}, share)
    table = inference_table(times, device, paper, note, legend)
    return RenderedTable(layout.name, table.to_markdown(), table.to_csv(), table.to_latex(), {})


def ui_sections(table: RenderedTable, title: str, short: str) -> dict[str, str]:
    """The Markdown the Dagster UI shows, one metadata entry per section, each named by what it holds (the
    UI titles a section's dialog with its name): the table under `title`, then every side table under
    '<short>: <side table>', in order.

    Args:
        table: the rendered table.
        title: e.g. 'Table I: tracking performance' (`TableRecord.title`).
        short: e.g. 'Table I' (`TableRecord.short`).
    """
    return {title: table.markdown, **{f"{short}: {name}": body for name, body in table.extras.items()}}


def selection_markdown(episodes: pd.DataFrame) -> str:
    """One evaluation's choices as Markdown: per expert, the mean over episodes of the share of decisions
    that chose it, in % ('-' for a method that never chooses an expert: MATT-Diff).

    Args:
        episodes: `MethodEvaluation.episodes`, with the `selected_<expert>` columns (shares in [0, 1]).
    """
    cols = [f"selected_{name}" for name in EXPERT_NAMES]
    missing = [c for c in cols if c not in episodes.columns]
    if missing:
        raise ValueError(f"episodes lack the selection columns {missing}")
    shares = episodes[cols].mean()
    lines = ["| Expert | Decisions (%) |", "|---|:---:|"]
    lines += [
        f"| {name} | {'-' if pd.isna(v) else f'{100 * v:.1f}'} |"
        for name, v in zip(EXPERT_NAMES, shares, strict=True)
    ]
    return "\n".join(lines) + "\n"


def figure_1(plans: FloorPlanSet, evaluations: Iterable[MethodEvaluation], episode: int) -> Figure:
    """Fig. 1 `fig:trajectory`: every method's robot path on one paired episode, over its floor plan.

    The target paths are those recorded by the first evaluation (paired episodes share them).

    Raises:
        ValueError: if no evaluation is given or the episode was not evaluated.
    """
    evals = list(evaluations)
    if not evals:
        raise ValueError("figure_1 needs at least one evaluation")
    first = evals[0]
    if episode not in set(first.episodes["episode"]):
        raise ValueError(f"episode {episode} was not evaluated; have {sorted(first.episodes['episode'])}")
    steps = first.steps[first.steps["episode"] == episode]
    plan_name = first.episodes.set_index("episode").loc[episode, "plan"]
    J = sum(1 for c in steps.columns if c.endswith("_exists"))
    targets = steps[[f"target{j}_{a}" for j in range(J) for a in "xy"]].to_numpy().reshape(len(steps), J, 2)
    exist = steps[[f"target{j}_exists" for j in range(J)]].to_numpy()[0]
    trajectories = {
        ev.method: ev.steps.loc[ev.steps["episode"] == episode, ["x", "y", "theta"]].to_numpy()
        for ev in evals
    }
    png = trajectory_figure(
        plans.by_name(plan_name).free,
        trajectories,
        targets,
        exist,
        f"episode {episode} on {plan_name}, {int(exist.sum())} targets",
    )
    caption = (
        f"Trajectories of {', '.join(trajectories)} on paired episode {episode} ({plan_name}); "
        f"diamonds mark the targets' final positions."
    )
    return Figure(png, caption)


def selector_report(scores: SelectorScores) -> SelectorDiagnostics:
    """The selector diagnostics as stored and shown: the scores with their calibration figure."""
    return SelectorDiagnostics(scores.table, scores.calibration, calibration_figure(scores.calibration))
