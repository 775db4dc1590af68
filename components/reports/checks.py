"""What the pipeline's asset checks test, as pure functions over the asset values.

Each `*_findings` function returns `(problems, observed)`: the list of what is wrong (empty when the value
passes) and the observed values the check reports beside the expected ones.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image, UnidentifiedImageError

from components.reports.curves import loss_ends
from components.reports.markdown import PNG_SIGNATURE
from components.reports.stats import METRICS

__all__ = [
    "Findings",
    "evaluation_findings",
    "identical_rows",
    "inference_table_findings",
    "loss_findings",
    "png_findings",
]

Findings = tuple[list[str], dict[str, Any]]
"""(problems, observed values); no problems means the check passes."""


def inference_table_findings(csv: str, methods: Sequence[str]) -> Findings:
    """Table IV `tab:inference_time` as CSV: exactly `methods`, each a finite positive time, one device named.

    Args:
        csv: the table's CSV (columns method, ms_per_step, device; see `InferenceTable.to_csv`).
        methods: the rows the table must hold, in order.
    """
    frame = pd.read_csv(io.StringIO(csv))
    missing_cols = [c for c in ("method", "ms_per_step", "device") if c not in frame.columns]
    if missing_cols:
        return [f"CSV lacks columns {missing_cols}"], {"columns": list(frame.columns)}
    rows = frame["method"].astype(str).tolist()
    devices = sorted({str(d).strip() for d in frame["device"] if isinstance(d, str) and d.strip()})
    problems = []
    if rows != list(methods):
        problems.append(f"rows {rows}, expected {list(methods)}")
    ms = frame["ms_per_step"].to_numpy(dtype=np.float64)
    bad = [m for m, t in zip(rows, ms, strict=True) if not (math.isfinite(t) and t > 0)]
    if bad:
        problems.append(f"no finite positive time for {bad}")
    if len(devices) != 1 or frame["device"].isna().any():
        problems.append(f"expected one named device for every row, got {devices or 'none'}")
    return problems, {"rows": rows, "device": devices[0] if len(devices) == 1 else str(devices)}


def png_findings(path: Path) -> Findings:
    """A PNG file on disk: it exists, is non-empty, starts with the PNG signature and decodes to W x H > 0."""
    path = Path(path)
    if not path.is_file():
        return [f"{path} does not exist"], {"path": str(path), "bytes": 0}
    data = path.read_bytes()
    observed: dict[str, Any] = {"path": str(path), "bytes": len(data)}
    if not data:
        return [f"{path} is empty"], observed
    if not data.startswith(PNG_SIGNATURE):
        return [f"{path} is not a PNG (no PNG signature)"], observed
    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            width, height = img.size
    except (OSError, UnidentifiedImageError) as exc:
        return [f"{path} does not decode as a PNG: {exc}"], observed
    observed.update(width=width, height=height)
    return ([] if width > 0 and height > 0 else [f"{path} is {width} x {height} px"]), observed


def loss_findings(losses: Sequence[float], fraction: float = 0.05) -> Findings:
    """A training curve: non-empty, every loss finite, and the last 5 % mean below the first 5 % mean."""
    y = np.asarray(losses, dtype=np.float64)
    if y.size == 0:
        return ["no training loss recorded"], {"steps": 0}
    bad = np.flatnonzero(~np.isfinite(y))
    first, last = loss_ends(y, fraction)
    observed = {"steps": int(y.size), "loss_first_5pct": first, "loss_last_5pct": last}
    problems = []
    if bad.size:
        problems.append(f"{bad.size} non-finite losses, the first at step {int(bad[0])}")
    elif not last < first:
        problems.append(f"loss did not fall: last 5 % mean {last:.4g} >= first 5 % mean {first:.4g}")
    return problems, observed


def evaluation_findings(episodes: pd.DataFrame, n_episodes: int, steps: int) -> Findings:
    """One method's paired episodes: `n_episodes` distinct episodes of `steps` steps, no NaN RMSE/NLL/entropy.

    Args:
        episodes: `MethodEvaluation.episodes`, one row per episode (columns episode, steps, rmse, nll,
            entropy, ...).
        n_episodes: EvaluationParams.episodes.
        steps: EvaluationParams.steps.
    """
    missing_cols = [c for c in ("episode", "steps", *METRICS) if c not in episodes.columns]
    if missing_cols:
        return [f"episodes lack columns {missing_cols}"], {"columns": list(episodes.columns)}
    problems = []
    found = sorted(int(e) for e in episodes["episode"])
    if found != list(range(n_episodes)):
        problems.append(f"episodes {found}, expected 0..{n_episodes - 1}")
    short = sorted(int(e) for e in episodes.loc[episodes["steps"] != steps, "episode"])
    if short:
        problems.append(f"episodes {short} do not have {steps} steps")
    values = episodes.loc[:, list(METRICS)].to_numpy(dtype=np.float64)
    nan_cols = [m for m, col in zip(METRICS, values.T, strict=True) if not np.isfinite(col).all()]
    if nan_cols:
        problems.append(f"NaN or infinite {nan_cols}")
    observed = {"episodes": len(episodes), "steps": sorted({int(s) for s in episodes["steps"]})}
    observed.update({f"{m}_mean": float(np.mean(col)) for m, col in zip(METRICS, values.T, strict=True)})
    return problems, observed


def identical_rows(frame: pd.DataFrame, columns: Sequence[str]) -> list[list[str]]:
    """Groups of rows (by `method`) whose `columns` are all equal: methods that gave the same numbers.

    Args:
        frame: one row per method, with a `method` column and the numeric `columns`.
        columns: the columns compared exactly, e.g. the Table I means and stds.

    Returns:
        Each group of two or more methods with identical rows, methods and groups in table order.
    """
    values = frame.loc[:, list(columns)].to_numpy(dtype=np.float64)
    names = frame["method"].astype(str).tolist()
    groups: list[list[int]] = []
    for i in range(len(names)):
        for group in groups:
            if np.array_equal(values[group[0]], values[i], equal_nan=True):
                group.append(i)
                break
        else:
            groups.append([i])
    return [[names[i] for i in g] for g in groups if len(g) > 1]
