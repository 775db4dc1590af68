"""Report values as folder artifacts: a table in Markdown, CSV and LaTeX; a figure as PNG; the selector
diagnostics as CSV, Markdown and their calibration PNG."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd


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

    def to_markdown(self) -> str:
        """The table as Markdown (nats, shares)."""
        cols = ["method", "rule", "source", "window", "states", "distinct", "regret", "accuracy", "rank_corr"]
        cols += ["rank_corr_pooled", "coverage_50", "coverage_90"]
        return self.table[cols].to_markdown(index=False, floatfmt=".3f") + "\n"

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
