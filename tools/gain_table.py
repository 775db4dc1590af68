"""What each stored row gains over a base row, and how much of a top row's gain that is (issue 23, ours).

    python tools/gain_table.py --base /work/store_fp32/eval_track_rule \
        --top /work/store_fp32/eval_oracle_rule --row "state, 4 futures=/work/store_fut/f4_map" \
        --row "belief, 4 futures=/work/store_fut/b4_map"

Each folder is an evaluation asset (`eval_<method>` or its `_heldout` twin) in some assets store, e.g. the
Oracle-rule variants `tools/oracle_variants.py` saves. Every row is paired with the base and the top on the
seeds all of them ran (`pair_episodes`, the pipeline's one pairing rule), so each line has its own episode
count. Per row: its mean NLL, its gain over the base NLL(base) - NLL(row) and its shortfall behind the top
NLL(row) - NLL(top), both with the claims' paired bootstrap 95 % interval, and the share of the top's gain it
takes, mean(base - row) / mean(base - top), with `gap_share_ci`'s interval (the claims' C7 share, with the
top in the oracle's place). The top itself is the first line (share 1). Prints one Markdown table; each
number comes from the stored episodes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from components.artifacts import load_artifact
from components.evaluation.rollout import MethodEvaluation
from components.reports.stats import episode_values, gap_share_ci, pair_episodes, paired_bootstrap_ci


def _evaluation(folder: Path) -> MethodEvaluation:
    if not (folder / "current").exists():
        raise FileNotFoundError(f"{folder}: no materialized evaluation (its 'current' version is missing)")
    return load_artifact(folder, expected_kind=MethodEvaluation.KIND)


def gain_rows(
    base: Path, top: Path, rows: list[tuple[str, Path]], samples: int = 2000, seed: int = 0
) -> pd.DataFrame:
    """One row per labelled folder (the top first): paired episodes, NLL, gain over the base, shortfall
    behind the top, and share of the top's gain, each with its interval.

    Raises:
        FileNotFoundError / ValueError: a folder with no evaluation, or no seed shared by the three (named).
    """
    top_run = _evaluation(top)
    runs = {"base": _evaluation(base).episodes, "top": top_run.episodes}
    out = []
    for label, folder in [(f"{top_run.method} (the top)", top), *rows]:
        runs["row"] = _evaluation(folder).episodes
        paths = {"base": str(base), "top": str(top), "row": str(folder)}
        nll = pair_episodes({k: episode_values(runs, k, paths[k]) for k in ("base", "top", "row")}, "nll")
        b, t, r = (nll[k].to_numpy() for k in ("base", "top", "row"))
        gain = paired_bootstrap_ci(b, r, samples, np.random.default_rng(seed))
        behind = paired_bootstrap_ci(r, t, samples, np.random.default_rng(seed))
        share = gap_share_ci(b, r, t, samples, np.random.default_rng(seed))
        out.append(
            {
                "row": label,
                "episodes": len(nll),
                "nll": float(r.mean()),
                "base_nll": float(b.mean()),
                "gain": gain[0],
                "gain_lo": gain[1],
                "gain_hi": gain[2],
                "behind": behind[0],
                "behind_lo": behind[1],
                "behind_hi": behind[2],
                "share": share[0],
                "share_lo": share[1],
                "share_hi": share[2],
            }
        )
    return pd.DataFrame(out)


def markdown(table: pd.DataFrame, base: str) -> str:
    """The rows as one Markdown table."""
    lines = [
        f"| Row | Paired episodes | NLL | {base} NLL | Gain over it [95 %] | Behind the top [95 %] | "
        "Share of the top's gain [95 %] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in table.iterrows():
        share = (
            "-" if np.isnan(r["share"]) else f"{r['share']:+.2f} [{r['share_lo']:+.2f}, {r['share_hi']:+.2f}]"
        )
        lines.append(
            f"| {r['row']} | {int(r['episodes'])} | {r['nll']:.3f} | {r['base_nll']:.3f} | "
            f"{r['gain']:+.3f} [{r['gain_lo']:+.3f}, {r['gain_hi']:+.3f}] | "
            f"{r['behind']:+.3f} [{r['behind_lo']:+.3f}, {r['behind_hi']:+.3f}] | {share} |"
        )
    return "\n".join(lines)


def _row(text: str) -> tuple[str, Path]:
    label, sep, folder = text.rpartition("=")
    if not sep or not label:
        raise argparse.ArgumentTypeError(f"--row must be LABEL=FOLDER, got {text!r}")
    return label, Path(folder)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="the row to gain over, e.g. eval_track_rule")
    parser.add_argument(
        "--top", type=Path, required=True, help="the row whose gain is shared, e.g. Oracle-rule"
    )
    parser.add_argument("--row", type=_row, action="append", default=[], help="LABEL=FOLDER, repeatable")
    parser.add_argument("--samples", type=int, default=2000, help="bootstrap resamples (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = parser.parse_args(argv)
    try:
        table = gain_rows(args.base, args.top, args.row, args.samples, args.seed)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown(table, _evaluation(args.base).method))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
