"""Paired comparisons of evaluated methods: the one pairing rule, the paired bootstrap and the oracle gap.

Every comparison the reports make (Table I's bootstrap intervals, the oracle gap, the claims C1-C6 of
components/reports/claims.py) goes through `pair_episodes` and the paired bootstrap below
(`../shared/DESIGN.md` section 7, "Paired protocol").

Pairing rule [R]: episode i of every method runs the same world whatever the method's episode count (its
seed streams depend only on `evaluation.seed` and i: `rollout.paired_seeds`), and a per-episode row names
that world in its ``seed`` column. Methods are compared on the episodes they share: the seeds present in
every one of them, in sorted order. Sharing none is an error naming the methods (they did not run on the
same paired seeds); a method that repeats a seed is an error too (its pairs would be ambiguous). With the
profiles' counts (one per kind of method: learned, rule-based, Oracle-rule, each running episodes
0..n-1) one method's seeds always contain the other's, so the shared episodes are the first
min(n_a, n_b); a rule-based row's extra episodes take part in no comparison with a learned row.

Paired bootstrap (`paired_bootstrap_ci`): resample the paired episodes with replacement, the same index for
both methods, and take the 2.5 / 97.5 percentiles of the resampled mean differences. Fewer than
`MIN_PAIRED_EPISODES` paired episodes decide nothing.

The per-episode results every table and comparison reads are checked once, by `episode_values`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from components.reports.render import METRIC_HEADS

__all__ = [
    "FIXED_RULE_ROWS",
    "METRICS",
    "MIN_PAIRED_EPISODES",
    "bootstrap_markdown",
    "bootstrap_mean_ci",
    "bootstrap_ratio_ci",
    "bootstrap_table",
    "episode_values",
    "oracle_gap",
    "pair_episodes",
    "paired_bootstrap_ci",
    "paired_ratio_ci",
]

METRICS = ("rmse", "nll", "entropy")
"""Per-episode metrics of Tables I-III (components/tracking/metrics.py): RMSE px, NLL nats, entropy nats."""
MIN_PAIRED_EPISODES = 10
"""Below this many paired episodes an interval decides nothing: no 'excludes 0', no verdict [R]."""
FIXED_RULE_ROWS = ("Track-rule", "Reacq-rule", "Explore-rule")
"""The rule rows that run one expert for the whole episode."""


def episode_values(results: Mapping[str, pd.DataFrame], key: str, label: str) -> pd.DataFrame:
    """One method's per-episode results, checked: the columns ``seed`` and METRICS, >= 1 episode, finite.

    Args:
        results: method name -> per-episode DataFrame.
        key: the method's results key.
        label: the row that shows it (named in the error).

    Raises:
        ValueError: naming the method, on a missing method or column, no episode, or a NaN or infinite metric.
    """
    if key not in results:
        raise ValueError(f"results lack method {key!r} (row {label!r}); have {sorted(results)}")
    df = results[key]
    missing = [c for c in ("seed",) + METRICS if c not in df.columns]
    if missing:
        raise ValueError(f"results[{key!r}] lacks columns {missing}")
    if len(df) == 0:
        raise ValueError(f"results[{key!r}] has no episodes")
    for m in METRICS:
        values = df[m].to_numpy(dtype=np.float64)
        if not np.isfinite(values).all():
            raise ValueError(
                f"results[{key!r}] has a NaN or infinite {m!r} (episode seeds {df['seed'].tolist()})"
            )
    return df


def _names(names: Sequence[str]) -> str:
    """Two or more names quoted, e.g. "'A', 'B' and 'C'" (pairing always has two or more methods)."""
    quoted = [repr(n) for n in names]
    return ", ".join(quoted[:-1]) + " and " + quoted[-1]


def pair_episodes(episodes: Mapping[str, pd.DataFrame], column: str) -> pd.DataFrame:
    """The pairing rule (module docstring): one per-episode column of each method, on the shared seeds.

    Args:
        episodes: method name -> per-episode results with the columns ``seed`` and `column`; two or more
            methods.
        column: the compared per-episode column, e.g. 'nll' (nats) or 'step_ms_mean' (ms).

    Returns:
        (E, M) frame indexed by the E seeds every method ran (sorted), one column per method in the order of
        `episodes`, with the values as stored.

    Raises:
        ValueError: for fewer than two methods, a missing column, a repeated seed, or methods that share no
            seed (the message names them).
    """
    if len(episodes) < 2:
        raise ValueError(f"pairing needs two or more methods, got {list(episodes)}")
    by_seed = {}
    for name, df in episodes.items():
        missing = [c for c in ("seed", column) if c not in df.columns]
        if missing:
            raise ValueError(f"results[{name!r}] lacks columns {missing}")
        values = df.set_index("seed")[column]
        if values.index.has_duplicates:
            raise ValueError(f"results[{name!r}] repeats an episode seed")
        by_seed[name] = values
    shared = set.intersection(*(set(v.index) for v in by_seed.values()))
    if not shared:
        counts = ", ".join(f"{len(v)} for {name!r}" for name, v in by_seed.items())
        raise ValueError(
            f"{_names(list(by_seed))} share no episode seed (episodes: {counts}): they were not run on the "
            "same paired seeds (rollout.paired_seeds of one evaluation.seed)"
        )
    seeds = sorted(shared)
    return pd.DataFrame(
        {name: v.loc[seeds].to_numpy() for name, v in by_seed.items()}, index=pd.Index(seeds, name="seed")
    )


def _checked_pair(a: np.ndarray, b: np.ndarray, n_boot: int) -> tuple[np.ndarray, np.ndarray]:
    """`a` and `b` as float64 (E,) arrays, E >= 1, finite; `n_boot` a positive int (else ValueError)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape or a.size == 0:
        raise ValueError(f"a and b must have the same shape (E,) with E >= 1, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("a and b must be finite")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int | np.integer) or n_boot < 1:
        raise ValueError(f"n_boot must be a positive int, got {n_boot!r}")
    return a, b


def paired_bootstrap_ci(
    a: np.ndarray, b: np.ndarray, n_boot: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Paired bootstrap 95 % percentile interval of mean(a - b) over matched episodes.

    Episodes are resampled with replacement (the same index for a and b, so the pairing is kept), the mean
    difference is taken per resample, and the 2.5 / 97.5 percentiles of those means (numpy's linear
    interpolation) bound the interval. The indices are one draw ``rng.integers(0, E, size=(n_boot, E))``,
    row k the k-th resample, so one seed gives one interval.

    Args:
        a: (E,) per-episode metric of one method (episodes in the same order as ``b``).
        b: (E,) per-episode metric of the reference method.
        n_boot: number of resamples, >= 1.
        rng: random generator (seeded by the caller).

    Returns:
        (mean_diff, lo, hi): the observed mean difference and the interval bounds, in the metric's unit.

    Raises:
        ValueError: on mismatched or empty shapes, non-finite values, or n_boot < 1.
    """
    a, b = _checked_pair(a, b, n_boot)
    d = a - b
    idx = rng.integers(0, d.size, size=(int(n_boot), d.size))
    boot = d[idx].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(d.mean()), float(lo), float(hi)


def paired_ratio_ci(
    a: np.ndarray, b: np.ndarray, n_boot: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Paired bootstrap 95 % percentile interval of mean(a) / mean(b) - 1 (a relative overhead).

    Resampled as in `paired_bootstrap_ci` (the same index draw), with the ratio of the resampled means in
    place of their difference.

    Args:
        a: (E,) per-episode values of one method, e.g. mean step time, ms.
        b: (E,) the reference's, in the same episode order, > 0.
        n_boot: number of resamples, >= 1.
        rng: random generator (seeded by the caller).

    Returns:
        (overhead, lo, hi) as fractions (0.1 = 10 % more than b).

    Raises:
        ValueError: on mismatched or empty shapes, non-finite values, a value of b <= 0, or n_boot < 1.
    """
    a, b = _checked_pair(a, b, n_boot)
    if not (b > 0).all():
        raise ValueError("b must be > 0 (the reference of a ratio)")
    idx = rng.integers(0, a.size, size=(int(n_boot), a.size))
    boot = a[idx].mean(axis=1) / b[idx].mean(axis=1) - 1.0
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(a.mean() / b.mean() - 1.0), float(lo), float(hi)


def bootstrap_mean_ci(x: np.ndarray, n_boot: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """One-sample bootstrap 95 % percentile interval of mean(x) over episodes.

    The paired bootstrap against a reference of zeros (`paired_bootstrap_ci`), so the draw, the percentiles
    and therefore the interval for one seed are the ones every paired comparison uses; mean(x) - c for a
    constant c (e.g. the paper's one mean per row) has the interval shifted by c.

    Args:
        x: (E,) per-episode values, E >= 1, finite.
        n_boot: number of resamples, >= 1.
        rng: random generator (seeded by the caller).

    Returns:
        (mean, lo, hi) in the unit of x.

    Raises:
        ValueError: as `paired_bootstrap_ci`.
    """
    x = np.asarray(x, dtype=np.float64)
    return paired_bootstrap_ci(x, np.zeros_like(x), n_boot, rng)


def bootstrap_ratio_ci(
    num: np.ndarray, den: np.ndarray, n_boot: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Bootstrap 95 % percentile interval of sum(num) / sum(den), pooled over episodes.

    A share of events pooled over episodes (e.g. of all switches, those that ended a standstill): the
    episodes are resampled as in `paired_bootstrap_ci` (one draw ``rng.integers(0, E, size=(n_boot, E))``)
    and the ratio of the resampled sums is taken. Resamples whose denominator sums to 0 (no event drawn)
    have no ratio and are left out of the percentiles.

    Args:
        num: (E,) per-episode counts of the events counted, >= 0.
        den: (E,) per-episode counts of the events they are a share of, >= num.
        n_boot: number of resamples, >= 1.
        rng: random generator (seeded by the caller).

    Returns:
        (ratio, lo, hi); all NaN when no episode has an event (sum(den) = 0).

    Raises:
        ValueError: as `paired_bootstrap_ci`, or for a negative count or num > den.
    """
    num, den = _checked_pair(num, den, n_boot)
    if (num < 0).any() or (num > den).any():
        raise ValueError("bootstrap_ratio_ci needs 0 <= num <= den per episode")
    if den.sum() == 0:
        return math.nan, math.nan, math.nan
    idx = rng.integers(0, den.size, size=(int(n_boot), den.size))
    n, d = num[idx].sum(axis=1), den[idx].sum(axis=1)
    ratios = n[d > 0] / d[d > 0]
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return float(num.sum() / den.sum()), float(lo), float(hi)


def bootstrap_table(
    results: Mapping[str, pd.DataFrame],
    reference: str = "VBLL",
    metric: str = "nll",
    n_boot: int = 2000,
    seed: int = 0,
) -> pd.DataFrame:
    """Paired-bootstrap comparison of every method with ``reference`` on one metric.

    Each comparison pairs the episodes the method and the reference share (`pair_episodes`). Every method
    is resampled with a fresh ``np.random.default_rng(seed)``: with equal E this uses the same resampled
    episode sets for every method, and the result does not depend on the order of ``results``.

    Args:
        results: method name -> per-episode DataFrame (columns ``seed`` and ``metric``).
        reference: the method every other one is compared with (its own row is omitted).
        metric: 'rmse', 'nll' or 'entropy'.
        n_boot: bootstrap resamples (EvaluationParams.bootstrap_samples).
        seed: bootstrap seed.

    Returns:
        DataFrame with columns method, reference, metric, mean_diff (method - reference; negative means the
        method is better), ci_lo, ci_hi, excludes_zero (bool), n_episodes; rows sorted by method name.

    Raises:
        ValueError: on an unknown metric, a missing reference, a repeated seed, a method that shares no
            seed with the reference, or non-finite values.
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    ref = episode_values(results, reference, reference)
    rows = []
    for name in sorted(results):
        if name == reference:
            continue
        paired = pair_episodes({name: episode_values(results, name, name), reference: ref}, metric)
        a = paired[name].to_numpy(dtype=np.float64)
        b = paired[reference].to_numpy(dtype=np.float64)
        mean, lo, hi = paired_bootstrap_ci(a, b, n_boot, np.random.default_rng(seed))
        rows.append(
            {
                "method": name,
                "reference": reference,
                "metric": metric,
                "mean_diff": mean,
                "ci_lo": lo,
                "ci_hi": hi,
                "excludes_zero": bool(lo > 0 or hi < 0),
                "n_episodes": len(paired),
            }
        )
    columns = ["method", "reference", "metric", "mean_diff", "ci_lo", "ci_hi", "excludes_zero", "n_episodes"]
    return pd.DataFrame(rows, columns=columns)


def bootstrap_markdown(frame: pd.DataFrame) -> str:
    """Markdown rendering of ``bootstrap_table``: difference, [lo, hi] and whether the interval excludes 0.

    With fewer than MIN_PAIRED_EPISODES paired episodes the last column says that no verdict is drawn.
    """
    if len(frame) == 0:
        raise ValueError("bootstrap table is empty")
    ref, metric = frame["reference"].iloc[0], frame["metric"].iloc[0]
    lines = [
        f"| Method | {METRIC_HEADS[metric]} - {ref} | 95 % CI | excludes 0 | episodes |",
        "|---|:---:|:---:|:---:|:---:|",
    ]
    for _, r in frame.iterrows():
        if r["n_episodes"] < MIN_PAIRED_EPISODES:
            decided = f"n < {MIN_PAIRED_EPISODES}: no verdict"
        else:
            decided = "yes" if r["excludes_zero"] else "no"
        lines.append(
            f"| {r['method']} | {r['mean_diff']:+.3f} | [{r['ci_lo']:+.3f}, {r['ci_hi']:+.3f}] | "
            f"{decided} | {r['n_episodes']} |"
        )
    return "\n".join(lines) + "\n"


def oracle_gap(
    results: Mapping[str, pd.DataFrame],
    oracle: str,
    horizon: int,
    n_boot: int,
    seed: int,
    fixed: Sequence[str] = FIXED_RULE_ROWS,
) -> str:
    """Markdown: the NLL gap between the best fixed rule row and Oracle-rule, with its paired 95 % interval.

    Oracle-rule executes, at every decision, the expert whose H-step branch scores best; the gap bounds
    what choosing among the experts can gain under rule execution with that look-ahead. The best fixed row
    is chosen, and compared, on the episodes the oracle and every fixed row share (`pair_episodes`): the
    oracle may run fewer episodes than the fixed rows.

    Args:
        results: method name -> per-episode DataFrame (columns seed, nll), with the oracle and fixed rows.
        oracle: the oracle row's results key.
        horizon: its look-ahead H, steps.
        n_boot, seed: paired bootstrap resamples and seed.
        fixed: the fixed-expert rows to compare with.

    Returns:
        One Markdown paragraph.
    """
    nll = pair_episodes({m: episode_values(results, m, m) for m in (*fixed, oracle)}, "nll")
    best = min(fixed, key=lambda m: float(nll[m].mean()))
    gap, lo, hi = paired_bootstrap_ci(
        nll[best].to_numpy(), nll[oracle].to_numpy(), n_boot, np.random.default_rng(seed)
    )
    return (
        f"Best fixed rule row: {best}, NLL {nll[best].mean():.3f}. {oracle} (H = {horizon} steps): NLL "
        f"{nll[oracle].mean():.3f}. Gap NLL({best}) - NLL(oracle) = {gap:+.3f} nats, paired bootstrap 95 % "
        f"interval [{lo:+.3f}, {hi:+.3f}] over {len(nll)} episodes: the most choosing among the experts "
        f"gained at this look-ahead (positive: the oracle is better)."
    )


def gap_share_ci(
    best: np.ndarray, row: np.ndarray, oracle: np.ndarray, n_boot: int, rng: np.random.Generator
) -> tuple[float, float, float, int]:
    """Share of the oracle gap a row captures, mean(best - row) / mean(best - oracle), with a 95 % interval.

    1 is the oracle's NLL, 0 the best fixed row's, negative worse than the best fixed row. The episodes are
    resampled as in `paired_bootstrap_ci` (one draw, the same index for the three arrays); a resample whose
    oracle gap is not positive has no share and is left out of the percentiles (their count is returned).

    Args:
        best, row, oracle: (E,) per-episode NLL of the best fixed row, the row, and Oracle-rule, paired.
        n_boot: resamples, >= 1; rng: random generator (seeded by the caller).

    Returns:
        (share, lo, hi, resamples left out); share NaN when the observed oracle gap is not positive.

    Raises:
        ValueError: as `paired_bootstrap_ci`.
    """
    best, row = _checked_pair(best, row, n_boot)
    _, oracle = _checked_pair(best, oracle, n_boot)
    gained, possible = best - row, best - oracle
    idx = rng.integers(0, best.size, size=(int(n_boot), best.size))
    g, p = gained[idx].mean(axis=1), possible[idx].mean(axis=1)
    ok = p > 0
    if possible.mean() <= 0 or not ok.any():
        return math.nan, math.nan, math.nan, int((~ok).sum())
    lo, hi = np.percentile(g[ok] / p[ok], [2.5, 97.5])
    return float(gained.mean() / possible.mean()), float(lo), float(hi), int((~ok).sum())
