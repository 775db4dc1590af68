"""What the pipeline's asset checks test, as pure functions over the asset values.

Each `*_findings` function returns `(problems, observed)`: the list of what is wrong (empty when the value
passes) and the observed values the check reports beside the expected ones.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image, UnidentifiedImageError

from components.evaluation.registry import TableLayout
from components.reports.curves import loss_ends
from components.reports.markdown import PNG_SIGNATURE
from components.reports.stats import METRICS
from components.reports.tables import COLUMNS, SHARE_COLUMNS

__all__ = [
    "DIAGNOSTIC_SHARES",
    "Findings",
    "diagnostics_findings",
    "evaluation_findings",
    "identical_rows",
    "inference_table_findings",
    "loss_findings",
    "png_bytes_findings",
    "png_findings",
    "table_findings",
]

Findings = tuple[list[str], dict[str, Any]]
"""(problems, observed values); no problems means the check passes."""


def table_findings(csv: str, layout: TableLayout, episodes: Mapping[str, int]) -> Findings:
    """One of Tables I-III as CSV (`Table.to_csv`): the layout's rows in order, each over its method's
    episode count, no NaN metric, and selection shares (Table I) on exactly the rows whose method selects
    (the others are blank by design).

    Args:
        csv: the table's CSV.
        layout: the table's layout (components/evaluation/registry.py).
        episodes: method name -> its paired-episode count (`registry.episode_counts`).

    Returns:
        The problems, and the observed rows, episode count per row (as the CSV holds it: NaN for a blank
        cell), NaN columns and rows with shares.
    """
    frame = pd.read_csv(io.StringIO(csv))
    missing_cols = [c for c in COLUMNS if c not in frame.columns]
    if missing_cols:
        return [f"CSV lacks columns {missing_cols}"], {"columns": list(frame.columns)}
    problems = []
    labels = [r.label for r in layout.rows]
    rows = frame["method"].astype(str).tolist()
    if rows != labels:
        problems.append(f"rows {rows}, expected {labels}")
    metrics = frame[[c for c in COLUMNS if c not in ("method", "block")]]
    nan_columns = [str(c) for c in metrics.columns[metrics.isna().any()]]
    if nan_columns:
        problems.append(f"NaN in columns {nan_columns}")
    shares = [c for c in SHARE_COLUMNS if c in frame.columns]
    present = frame[shares].notna()  # no share columns: no column, so no row has a share
    if shares:
        selects = frame["method"].isin({r.label for r in layout.rows if r.spec.selects})
        wrong = frame.loc[(selects & ~present.all(axis=1)) | (~selects & present.any(axis=1)), "method"]
        if len(wrong):
            problems.append(f"selection shares missing or unexpected for {wrong.tolist()}")
    expected = frame["method"].map({r.label: episodes[r.spec.name] for r in layout.rows})
    bad = frame.loc[frame["n_episodes"] != expected, ["method", "n_episodes"]]
    if len(bad):
        problems.append(
            "methods without their episode count: "
            + ", ".join(f"{m} ({n}, expected {expected[i]})" for i, (m, n) in bad.iterrows())
        )
    observed = {
        "rows": rows,
        "episodes": dict(zip(rows, frame["n_episodes"].tolist(), strict=True)),
        "nan_columns": nan_columns,
        "rows_with_shares": frame.loc[present.any(axis=1), "method"].astype(str).tolist(),
    }
    return problems, observed


def inference_table_findings(csv: str, methods: Sequence[str]) -> Findings:
    """Table IV `tab:inference_time` as CSV: exactly `methods`, each a finite positive time, one device named
    (a time that is no number counts as missing).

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
    ms = pd.to_numeric(frame["ms_per_step"], errors="coerce")
    bad = frame.loc[~(np.isfinite(ms) & (ms > 0)), "method"].astype(str).tolist()
    if bad:
        problems.append(f"no finite positive time for {bad}")
    if len(devices) != 1 or frame["device"].isna().any():
        problems.append(f"expected one named device for every row, got {devices or 'none'}")
    return problems, {"rows": rows, "device": devices[0] if len(devices) == 1 else str(devices)}


_UNDECODABLE = (OSError, UnidentifiedImageError, SyntaxError, ValueError, Image.DecompressionBombError)
"""What Pillow raises for bytes that are no image it will decode: truncated or corrupt data (OSError), no
format recognised (UnidentifiedImageError), a chunk of the image data with a broken type (SyntaxError), a
truncated IHDR chunk (ValueError), or a size past its decompression-bomb limit."""


def png_bytes_findings(data: bytes, subject: str = "the PNG") -> Findings:
    """PNG bytes: non-empty, starting with the PNG signature, decoding to W x H > 0; each problem names
    `subject` (e.g. the file).

    Pillow opens no image with a side of 0 px (`ImageFile.__init__`: "not identified by this driver"), so a
    PNG that decodes is at least 1 x 1 px.
    """
    observed: dict[str, Any] = {"bytes": len(data)}
    if not data:
        return [f"{subject} is empty"], observed
    if not data.startswith(PNG_SIGNATURE):
        return [f"{subject} is not a PNG (no PNG signature)"], observed
    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            width, height = img.size
    except _UNDECODABLE as exc:
        return [f"{subject} does not decode as a PNG: {exc}"], observed
    observed.update(width=width, height=height)
    return [], observed


def png_findings(path: Path) -> Findings:
    """A PNG file on disk: it exists, is non-empty, starts with the PNG signature and decodes to W x H > 0."""
    path = Path(path)
    if not path.is_file():
        return [f"{path} does not exist"], {"path": str(path), "bytes": 0}
    problems, observed = png_bytes_findings(path.read_bytes(), str(path))
    return problems, {"path": str(path), **observed}


DIAGNOSTIC_SHARES = ("distinct", "accuracy", "coverage_50", "coverage_90")
"""Selector-diagnostics columns that are shares in [0, 1] (a coverage is NaN for a selector without std)."""


def diagnostics_findings(table: pd.DataFrame, methods: Sequence[str]) -> Findings:
    """The selector diagnostics (`diagnostics.diagnose` output): every method in `methods` and no other,
    each scored once on the same (source, window) pairs, on a non-empty set of states, with a finite regret
    >= 0 (nats) and every share in [0, 1] (a coverage may be NaN: the selector has no std).

    Args:
        table: one row per (method, source, window) with columns method, source, window, states, regret,
            and DIAGNOSTIC_SHARES.
        methods: the selector methods that must be scored (`registry.selector_methods`).

    Returns:
        The problems, and the observed methods, (source, window) pairs and states per source.
    """
    need = ("method", "source", "window", "states", "regret", *DIAGNOSTIC_SHARES)
    missing = [c for c in need if c not in table.columns]
    if missing:
        return [f"diagnostics lack columns {missing}"], {"columns": list(table.columns)}
    problems = []
    found = list(dict.fromkeys(table["method"].astype(str)))
    if sorted(found) != sorted(methods):
        problems.append(f"methods {found}, expected {list(methods)}")
    keys = table[["method", "source", "window"]].astype(str).apply(tuple, axis=1)
    if keys.duplicated().any():
        problems.append(f"scored more than once: {sorted(set(keys[keys.duplicated()]))}")
    pairs = {
        m: set(g[["source", "window"]].astype(str).apply(tuple, axis=1)) for m, g in table.groupby("method")
    }
    if len({frozenset(p) for p in pairs.values()}) > 1:
        problems.append("the methods are not scored on the same (source, window) pairs")
    empty = sorted(set(table.loc[table["states"] <= 0, "source"].astype(str)))
    if empty:
        problems.append(f"no states from {empty}")
    regret = table["regret"].to_numpy(dtype=np.float64)
    if not (np.isfinite(regret).all() and (regret >= 0).all()):
        problems.append("a regret is NaN, infinite or negative")
    for c in DIAGNOSTIC_SHARES:
        v = table[c].to_numpy(dtype=np.float64)
        ok = np.isnan(v) | ((v >= 0) & (v <= 1)) if c.startswith("coverage") else (v >= 0) & (v <= 1)
        if not ok.all():
            problems.append(f"{c} outside [0, 1]")
    observed = {
        "methods": found,
        "pairs": sorted(f"{s}, window {w}" for s, w in set().union(*pairs.values())),
        "states": {str(k): int(v) for k, v in table.groupby("source")["states"].first().items()},
    }
    return problems, observed


def loss_findings(losses: Sequence[float]) -> Findings:
    """A training curve: non-empty, every loss finite (a None counts as NaN), and the last 5 % mean below
    the first 5 % mean (`loss_ends`' default fraction, which the message and the observed keys name)."""
    y = np.asarray(losses, dtype=np.float64)
    if y.size == 0:
        return ["no training loss recorded"], {"steps": 0}
    bad = np.flatnonzero(~np.isfinite(y))
    first, last = loss_ends(y)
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
    values = {m: episodes[m].to_numpy(dtype=np.float64) for m in METRICS}
    nan_cols = [m for m, v in values.items() if not np.isfinite(v).all()]
    if nan_cols:
        problems.append(f"NaN or infinite {nan_cols}")
    observed = {"episodes": len(episodes), "steps": sorted({int(s) for s in episodes["steps"]})}
    observed.update({f"{m}_mean": float(np.mean(v)) for m, v in values.items()})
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
