"""Report values as folder artifacts: a table in Markdown, CSV and LaTeX; a figure as PNG; the selector
diagnostics as CSV, Markdown and their calibration PNG."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from components.reports.render import source_name


@dataclass(frozen=True)
class RenderedTable:
    """One table rendered three ways, plus optional side tables (e.g. the paper's numbers beside ours)."""

    KIND = "rendered_table"

    name: str
    """Table id, e.g. 'I'."""
    markdown: str
    """Markdown, shown as asset metadata in the UI."""
    csv: str
    """CSV of the table's numbers."""
    latex: str
    """LaTeX (booktabs) in the paper's layout."""
    extras: dict[str, str] = field(default_factory=dict)
    """Further Markdown sections by title (paper comparison, bootstrap intervals)."""

    def save(self, folder: Path) -> None:
        """`table.md`, `table.csv`, `table.tex` and `extras.json`."""
        (folder / "table.md").write_text(self.markdown)
        (folder / "table.csv").write_text(self.csv)
        (folder / "table.tex").write_text(self.latex)
        (folder / "extras.json").write_text(json.dumps({"name": self.name, "extras": self.extras}, indent=2))

    @classmethod
    def load(cls, folder: Path) -> RenderedTable:
        """Read the four files back."""
        meta = json.loads((folder / "extras.json").read_text())
        return cls(
            meta["name"],
            (folder / "table.md").read_text(),
            (folder / "table.csv").read_text(),
            (folder / "table.tex").read_text(),
            meta["extras"],
        )


@dataclass(frozen=True)
class Figure:
    """A PNG figure and its caption."""

    KIND = "figure"
    PNG_FILE = "figure.png"

    png: bytes
    """The PNG file."""
    caption: str
    """What it shows."""

    def save(self, folder: Path) -> None:
        """`figure.png` and `caption.txt`."""
        (folder / self.PNG_FILE).write_bytes(self.png)
        (folder / "caption.txt").write_text(self.caption)

    @classmethod
    def load(cls, folder: Path) -> Figure:
        """Read both back."""
        return cls((folder / cls.PNG_FILE).read_bytes(), (folder / "caption.txt").read_text())


@dataclass(frozen=True)
class SelectorDiagnostics:
    """Every selector's regret, accuracy, rank correlation and coverage, with its calibration curve (ours;
    the numbers are components/evaluation/diagnostics.py's, `report.selector_report` draws the curve)."""

    KIND = "selector_diagnostics"

    table: pd.DataFrame
    """`diagnostics.diagnose` output."""
    calibration: pd.DataFrame
    """`diagnostics.calibration` output."""
    png: bytes
    """`figures.calibration_figure` of the calibration."""

    HEADS = {
        "method": "Method",
        "rule": "Rule",
        "window": "Window (steps)",
        "distinct": "Unique best",
        "regret": "Regret (nats) ↓",
        "accuracy": "Accuracy ↑",
        "rank_corr": "Rank corr. ↑",
        "rank_corr_pooled": "Rank corr., pooled ↑",
        "coverage_50": "Coverage 50 % (→ 0.50)",
        "coverage_90": "Coverage 90 % (→ 0.90)",
    }
    """Markdown column headings, with the direction of better (coverage: closest to the nominal level)."""
    LEGEND = (
        "Random-rule evaluation states: states of Random-rule episodes on the paired evaluation seeds. "
        "Regret: mean over states of the best expert's counterfactual eq. (8) reward minus the chosen "
        "expert's, nats (0 is perfect). Accuracy: share of states where the chosen expert is a best one. "
        "Rank corr.: mean Spearman correlation of predicted and counterfactual rewards across the experts, "
        "over the states whose rewards differ (1 is perfect); pooled: over every (state, expert) pair. "
        "Coverage q: share of counterfactual rewards inside the central q predictive interval (calibrated: "
        "q). Unique best: share of states whose best expert is unique (on the others every choice is "
        "correct). '-': not defined (the MoE gate scores probabilities, not rewards)."
    )
    """The line under the Markdown table."""

    def to_markdown(self) -> str:
        """The table as Markdown: a block per set of states (its state count in the block title), the numbers
        to three decimals, '-' where a score is not defined, and a legend saying what each column is."""
        cols = list(self.HEADS)
        lines = ["| " + " | ".join(self.HEADS.values()) + " |", "|---|---|" + ":---:|" * (len(cols) - 2)]
        for source, block in self.table.groupby("source", sort=False):
            title = f"{source_name(str(source))} ({int(block['states'].iloc[0])})"
            lines.append(f"| *{title}* |" + " |" * (len(cols) - 1))
            for _, r in block.iterrows():
                cells = [str(r["method"]), str(r["rule"]), str(int(r["window"]))]
                cells += ["-" if pd.isna(r[c]) else f"{r[c]:.3f}" for c in cols[3:]]
                lines.append("| " + " | ".join(cells) + " |")
        return "\n".join([*lines, "", self.LEGEND]) + "\n"

    def save(self, folder: Path) -> None:
        """`diagnostics.csv`, `diagnostics.md`, `calibration.csv`, `calibration.png`."""
        self.table.to_csv(folder / "diagnostics.csv", index=False)
        (folder / "diagnostics.md").write_text(self.to_markdown())
        self.calibration.to_csv(folder / "calibration.csv", index=False)
        (folder / "calibration.png").write_bytes(self.png)

    @classmethod
    def load(cls, folder: Path) -> SelectorDiagnostics:
        """Read the tables and the PNG back."""
        return cls(
            pd.read_csv(folder / "diagnostics.csv"),
            pd.read_csv(folder / "calibration.csv"),
            (folder / "calibration.png").read_bytes(),
        )
