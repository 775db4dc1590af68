"""How stored rule rows choose: how often they switch expert, and how long each expert drives (ours).

    python tools/row_behaviour.py --t-act 4 /work/store_fp32/eval_oracle_rule \
        /work/store_fp32/eval_vbll_cf_rule

Each folder is a rule-execution evaluation asset (`eval_<method>` or `_heldout`, or a tool's saved variant).
From its per-step table (column k, the expert that drove each step; a decision every `--t-act` steps from an
episode's first step): the share of decisions, after an episode's first, whose expert differs from the
previous decision's, and the share of steps each expert drove, both averaged over the episodes (issue 23).
Prints one Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from components.artifacts import ArtifactError, load_artifact
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES


def behaviour(steps: pd.DataFrame, t_act: int) -> dict[str, float]:
    """Switch share per decision and the share of steps per expert, averaged over episodes.

    Raises:
        ValueError: steps without an expert column (learned rows without a chooser) or a bad t_act.
    """
    if isinstance(t_act, bool) or not isinstance(t_act, int) or t_act < 1:
        raise ValueError(f"--t-act must be a positive int, got {t_act!r}")
    if "k" not in steps.columns or steps["k"].isna().any():
        raise ValueError("the steps carry no expert k at every step (not a choosing row)")
    switches, shares = [], []
    for _, ep in steps.sort_values(["episode", "t"]).groupby("episode"):
        k = ep["k"].to_numpy(dtype=np.int64)
        decided = k[::t_act]
        switches.append(float(np.mean(decided[1:] != decided[:-1])) if len(decided) > 1 else 0.0)
        shares.append(np.bincount(k, minlength=len(EXPERT_NAMES)) / len(k))
    share = np.mean(shares, axis=0)
    return {"episodes": float(len(switches)), "switch": float(np.mean(switches))} | {
        f"share_{name}": float(share[j]) for j, name in enumerate(EXPERT_NAMES)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+", help="evaluation asset folders")
    parser.add_argument("--t-act", type=int, required=True, help="steps per decision (horizons.T_act)")
    args = parser.parse_args(argv)
    names = " | ".join(f"{n} steps" for n in EXPERT_NAMES)
    lines = [
        f"| Row | Folder | Episodes | Switching decisions | {names} |",
        "|---|---|---:|---:|" + "---:|" * 3,
    ]
    for folder in args.folders:
        try:
            ev = load_artifact(folder, expected_kind=MethodEvaluation.KIND)
            b = behaviour(ev.steps, args.t_act)
        except (ArtifactError, FileNotFoundError, ValueError) as err:
            print(f"error: {folder}: {err}", file=sys.stderr)
            return 2
        cells = " | ".join(f"{b[f'share_{n}']:.2f}" for n in EXPERT_NAMES)
        lines.append(f"| {ev.method} | {folder} | {int(b['episodes'])} | {b['switch']:.3f} | {cells} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
