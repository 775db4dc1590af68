"""Write components/reports/reference/mattdiff_v1_logs.csv: the behaviour statistics and NLL of MATT-Diff v1's
own logged evaluation episodes, per episode, for the `world_fidelity` table (issue 21).

MATT-Diff's first public version (CINAPSLab/MATT-Diff, commit fbff6f7) committed the logs of its rule-based
evaluations on the paper's map: five episodes of 1000 steps per expert, `results/explore/frontier_ep00*.npz`,
`results/reacq/reacq_ep00*.npz` and `results/track/track_ep00*.npz`. Each log holds `mu` (T, 10, 2) px,
`Sigma` (T, 10, 2, 2) px^2, `x_true` (T, 10, 2) px, `did_update` (T, 10) and `exist_mask` (T, 10) as 0/1
floats, and `robot` (T + 1, 3), the start pose and the pose after each step (the track logs also repeat it
as `observations`). The logs are read from a local mirror of that repository with `git show` into memory
(nothing is written but the CSV); the statistics are components/reports/fidelity.py's `episode_behaviour`,
the NLL is components/tracking/metrics.py's `episode_metrics` with DESIGN.md's clipping (`MetricParams()`).
The pipeline never runs this: the asset reads the committed CSV.

    .venv/bin/python tools/mattdiff_v1_reference.py [--mirror PATH] [--out PATH]

The mirror defaults to `../.mirror/CINAPSLab+MATT-Diff/repo` beside the project (a bare clone of
https://github.com/CINAPSLab/MATT-Diff). Rerunning it is legitimate when the statistics' definitions change
(components/reports/fidelity.py); the logs themselves are fixed at the commit.
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from components.reports.fidelity import BEHAVIOUR, REFERENCE_CSV, episode_behaviour
from components.tracking.metrics import episode_metrics
from params import PROJECT_ROOT
from params.world import MetricParams

COMMIT = "fbff6f7"
"""MATT-Diff v1's commit whose logs are read."""
EPISODES = range(5)
"""The logged episodes per expert (ep000 .. ep004)."""
LOGS = {
    "explore": "results/explore/frontier_ep{:03d}.npz",
    "reacquire": "results/reacq/reacq_ep{:03d}.npz",
    "track": "results/track/track_ep{:03d}.npz",
}
"""Our expert name (components/experts/experts.py EXPERT_NAMES) -> v1's log path pattern at COMMIT."""
DEFAULT_MIRROR = PROJECT_ROOT.parent / ".mirror" / "CINAPSLab+MATT-Diff" / "repo"
"""Where the project's machines keep the bare mirror of CINAPSLab/MATT-Diff."""
COLUMNS = ("expert", "file", "episode", *BEHAVIOUR, "nll", "rmse", "steps")
"""The CSV's columns."""


def git_show(mirror: Path, path: str, commit: str = COMMIT) -> bytes:
    """The bytes of `path` at `commit` in the git repository `mirror`.

    Raises:
        FileNotFoundError: naming the mirror when it is not a git repository or lacks the file.
    """
    done = subprocess.run(["git", "-C", str(mirror), "show", f"{commit}:{path}"], capture_output=True)
    if done.returncode != 0:
        raise FileNotFoundError(f"{mirror}: cannot read {commit}:{path}: {done.stderr.decode().strip()}")
    return done.stdout


def log_statistics(log: dict[str, np.ndarray]) -> dict[str, float]:
    """BEHAVIOUR, nll, rmse and steps of one v1 log (module docstring for its arrays).

    Raises:
        ValueError: on a log whose arrays disagree in length or lack a key.
    """
    missing = [k for k in ("mu", "Sigma", "x_true", "did_update", "exist_mask", "robot") if k not in log]
    if missing:
        raise ValueError(f"the log lacks arrays {missing}")
    exist = log["exist_mask"] > 0.5
    detected = log["did_update"] > 0.5
    robot = np.asarray(log["robot"], dtype=np.float64)
    T = len(exist)
    if robot.shape != (T + 1, 3):
        raise ValueError(f"robot must be (T + 1, 3) = ({T + 1}, 3), got {robot.shape}")
    # Slots without a target may hold anything; the metric ignores them, NaN makes sure.
    x_true = np.where(exist[..., None], log["x_true"], np.nan)
    m = episode_metrics(log["mu"], log["Sigma"], x_true, exist, p=MetricParams())
    behaviour = episode_behaviour(robot[1:], exist, detected, start=robot[0])
    return {**behaviour, "nll": float(m["nll"]), "rmse": float(m["rmse"]), "steps": T}


def reference_frame(mirror: Path = DEFAULT_MIRROR) -> pd.DataFrame:
    """Every logged episode's statistics, one row each, columns COLUMNS, experts in LOGS order."""
    rows = []
    for expert, pattern in LOGS.items():
        for i in EPISODES:
            path = pattern.format(i)
            with np.load(io.BytesIO(git_show(mirror, path))) as z:
                log = {k: z[k] for k in z.files}
            rows.append({"expert": expert, "file": path, "episode": i, **log_statistics(log)})
    return pd.DataFrame(rows, columns=list(COLUMNS))


def csv_text(frame: pd.DataFrame, mirror: Path) -> str:
    """The CSV with its header: the commit, the files and the command that wrote it."""
    full = subprocess.run(
        ["git", "-C", str(mirror), "rev-parse", COMMIT], capture_output=True, text=True, check=True
    ).stdout.strip()
    header = [
        f"# MATT-Diff v1 (CINAPSLab/MATT-Diff commit {full}): its own logged rule-based evaluation episodes",
        "# on the paper's map, per episode. Files: " + ", ".join(p.format(0) for p in LOGS.values()),
        f"# and their ep001-ep{max(EPISODES):03d} siblings. Statistics: components/reports/fidelity.py;",
        "# nll, rmse: components/tracking/metrics.py episode_metrics, MetricParams() clipping.",
        "# Written by: .venv/bin/python tools/mattdiff_v1_reference.py (read by the world_fidelity asset).",
    ]
    return "\n".join(header) + "\n" + frame.to_csv(index=False, float_format="%.10g")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mirror", type=Path, default=DEFAULT_MIRROR, help="bare clone of MATT-Diff")
    parser.add_argument("--out", type=Path, default=REFERENCE_CSV)
    args = parser.parse_args(argv)
    frame = reference_frame(args.mirror)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(csv_text(frame, args.mirror))
    means = frame.groupby("expert", sort=False)[[*BEHAVIOUR, "nll"]].mean()
    print(f"wrote {args.out}\n{means.to_string(float_format=lambda v: f'{v:.4g}')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
