"""Write one Markdown file with every table and the figure caption of a materialized profile.

    MATT_PROFILE=paper python -m pipeline.export_results            # -> results/paper_profile.md
    python -m pipeline.export_results --out somewhere.md --notes my_notes.md

The file holds what the table assets hold (ours, the paper's numbers beside them, the paired-bootstrap
intervals, Table IV with its device) and, when `--notes` is given, a reader's commentary appended after them.
Nothing is recomputed: an asset that was never materialized is an error naming it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from components.artifacts import load_artifact, read_manifest
from params import PROJECT_ROOT

TABLES = (
    ("table_i", "Table I: tracking performance"),
    ("table_ii", "Table II: selection strategy"),
    ("table_iii", "Table III: sensitivity to lambda"),
    ("table_iv", "Table IV: per-step inference time"),
)


DIAGNOSTICS = "selector_diagnostics"


def export(store: Path, profile_name: str, notes: str | None = None) -> str:
    """The Markdown document for the tables under `store`."""
    parts = [f"# Results of the `{profile_name}` profile", ""]
    for key, title in TABLES:
        table = load_artifact(store / key, expected_kind="rendered_table")
        version = read_manifest(store / key).get("code_version")
        parts += [f"## {title}", "", f"(asset `{key}`, code version `{version}`)", "", table.markdown, ""]
        for name, body in table.extras.items():
            parts += [f"**{name}**", "", body, ""]
    diag = load_artifact(store / DIAGNOSTICS, expected_kind="selector_diagnostics")
    version = read_manifest(store / DIAGNOSTICS).get("code_version")
    parts += [
        "## Selector diagnostics (ours)",
        "",
        f"(asset `{DIAGNOSTICS}`, code version `{version}`; regret and rank correlation in nats against the "
        "counterfactual best expert; coverage of central predictive intervals)",
        "",
        diag.to_markdown(),
        f"The calibration plot is `{store / DIAGNOSTICS / 'current' / 'calibration.png'}`.",
        "",
    ]
    figure = load_artifact(store / "figure_1", expected_kind="figure")
    parts += [
        "## Fig. 1",
        "",
        figure.caption,
        f"The PNG is `{store / 'figure_1' / 'current' / 'figure.png'}`.",
        "",
    ]
    if notes:
        parts += [notes.strip(), ""]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="default: results/<profile>_profile.md")
    parser.add_argument("--notes", type=Path, default=None, help="Markdown appended after the tables")
    args = parser.parse_args(argv)
    from pipeline.definitions import PROFILE, STORE

    out = args.out or PROJECT_ROOT / "results" / f"{PROFILE.name}_profile.md"
    notes = args.notes.read_text() if args.notes else None
    text = export(STORE, PROFILE.name, notes)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
