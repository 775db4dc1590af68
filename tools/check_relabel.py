"""Two demonstration sets that differ only in their long counterfactual labels (issue 23, ours)?

    python tools/check_relabel.py /work/store_fp32/expert_demonstrations \
        /work/store_cf60/expert_demonstrations

`docs/experiments/paper_fp32_cf60.yaml` changes `data.counterfactual_horizon` only, and
`docs/experiments/paper_fp32_cfb4.yaml` `data.counterfactual_futures` only (what the long labels average
over). The labels are branched from copies of the episode (components/data/collect.py), so every recorded
step, every per-step array, the short-window labels and every expert's first T_pred actions must be bit for
bit those of the other set; only the long-window rewards (`cf_columns(experts, long=True)`) and the meta's
`LABEL_META` may differ. Then the checkpoint and features fitted on the first set are exactly what the
second would give, and a copy of the first store needs only the demonstrations and what reads their long
labels re-materialized. This checks it and exits 1 naming the first difference; on success it prints
`name: value unit` lines on how the long labels changed: at how many branched states each set has a unique
best expert, every expert tied, and how often the best expert differs between them. Each argument is an
`expert_demonstrations` asset folder (its `current` version) or a version folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from components.data.dataset import CF_ACTIONS, Demonstrations, cf_columns

LABEL_META = ("counterfactual_horizon", "counterfactual_futures")
"""The meta entries that say what the long labels are (a set without `counterfactual_futures` has 0)."""


def _version(folder: Path) -> Path:
    current = folder / "current"
    chosen = current if current.exists() else folder
    if not (chosen / "meta.json").exists():
        raise FileNotFoundError(f"{folder}: no saved demonstrations (meta.json) there or in current/")
    return chosen


def compare_relabelled(a: Demonstrations, b: Demonstrations) -> dict[str, float]:
    """Check that b is a with other long labels only; the label statistics of both.

    Raises:
        ValueError: naming the first thing that differs beyond the long labels, or sets without them.
    """
    meta_a = {k: v for k, v in a.meta.items() if k not in LABEL_META}
    meta_b = {k: v for k, v in b.meta.items() if k not in LABEL_META}
    if meta_a != meta_b:
        diff = sorted(k for k in meta_a.keys() | meta_b.keys() if meta_a.get(k) != meta_b.get(k))
        raise ValueError(
            f"the meta differs beyond what the long labels are ({', '.join(LABEL_META)}): {diff}"
        )
    long_cols = cf_columns(a.meta["experts"], True)
    if not set(long_cols) <= set(a.steps.columns):
        raise ValueError("the first set has no long counterfactual labels (data.counterfactual_every 0)")
    if list(a.steps.columns) != list(b.steps.columns):
        raise ValueError(f"the step columns differ: {list(a.steps.columns)} against {list(b.steps.columns)}")
    rest = [c for c in a.steps.columns if c not in long_cols]
    try:
        pd.testing.assert_frame_equal(a.steps[rest], b.steps[rest], check_exact=True)
    except AssertionError as err:
        raise ValueError(f"the recorded steps differ beyond the long labels: {err}") from None
    for name in sorted(a.arrays.keys() | b.arrays.keys()):
        if name not in a.arrays or name not in b.arrays:
            raise ValueError(f"array {name!r} is in one set only")
        x, y = np.asarray(a.arrays[name]), np.asarray(b.arrays[name])
        if x.shape != y.shape or x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=True):
            raise ValueError(
                f"array {name!r} differs" + (f" ({CF_ACTIONS}: the branches)" if name == CF_ACTIONS else "")
            )
    rows = a.counterfactual_rows()
    ra, rb = a.counterfactual_rewards(rows, True), b.counterfactual_rewards(rows, True)

    def ties(r: np.ndarray) -> tuple[float, float]:
        top = r == r.max(1, keepdims=True)
        return float((top.sum(1) == 1).mean()), float(top.all(1).mean())

    (unique_a, tied_a), (unique_b, tied_b) = ties(ra), ties(rb)
    both_unique = ((ra == ra.max(1, keepdims=True)).sum(1) == 1) & (
        (rb == rb.max(1, keepdims=True)).sum(1) == 1
    )
    return {
        "branched_states": float(len(rows)),
        "horizon_a": float(a.meta["counterfactual_horizon"]),
        "horizon_b": float(b.meta["counterfactual_horizon"]),
        "futures_a": float(a.meta.get("counterfactual_futures", 0)),
        "futures_b": float(b.meta.get("counterfactual_futures", 0)),
        "unique_best_a": unique_a,
        "unique_best_b": unique_b,
        "all_tied_a": tied_a,
        "all_tied_b": tied_b,
        "best_changed": float((ra.argmax(1) != rb.argmax(1))[both_unique].mean())
        if both_unique.any()
        else float("nan"),
        "both_unique": float(both_unique.mean()),
    }


def _label(r: dict[str, float], key: str) -> str:
    """A set's long labels in a printed name: h20, or h20_futures4 over imagined futures."""
    futures = int(r[f"futures_{key}"])
    return f"h{int(r[f'horizon_{key}'])}" + (f"_futures{futures}" if futures else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="the first expert_demonstrations folder")
    parser.add_argument("b", type=Path, help="the relabelled one")
    args = parser.parse_args(argv)
    try:
        r = compare_relabelled(Demonstrations.load(_version(args.a)), Demonstrations.load(_version(args.b)))
    except ValueError as err:
        print(f"check_relabel: {args.b} is not {args.a} relabelled: {err}", file=sys.stderr)
        return 1
    ha, hb = _label(r, "a"), _label(r, "b")
    if ha == hb:
        ha, hb = f"a_{ha}", f"b_{hb}"
    print(f"branched_states: {int(r['branched_states'])} states (everything else bit for bit equal)")
    print(f"unique_best_{ha}: {r['unique_best_a']:.3f} share")
    print(f"unique_best_{hb}: {r['unique_best_b']:.3f} share")
    print(f"all_tied_{ha}: {r['all_tied_a']:.3f} share")
    print(f"all_tied_{hb}: {r['all_tied_b']:.3f} share")
    print(
        f"best_changed: {r['best_changed']:.3f} share of the {r['both_unique']:.3f} of states with a unique "
        "best in both"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
