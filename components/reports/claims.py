"""The paper's claims C1-C6 decided by code, from paired episodes (`../shared/DESIGN.md` section 7).

A claim is a set of directed comparisons "method a does better than method b". Each comparison is the
paired bootstrap 95 % interval of the mean per-episode difference (components/reports/stats.py: episodes
paired by `pair_episodes`, the interval of `paired_bootstrap_ci`):

* NLL claims (C1-C5): d = NLL(a) - NLL(b) in nats; the comparison *holds* when the interval lies below
  0, is *refuted* when it lies above 0, and is *unresolved* when it contains 0;
* the time claim (C6): the relative overhead of a's mean per-step time over b's (`paired_ratio_ci`),
  against a threshold.

A claim holds when every comparison holds, is refuted when any comparison is refuted, and is unresolved
otherwise. Fewer than `MIN_PAIRED_EPISODES` paired episodes is always unresolved, whatever the interval
says: five resamples of five numbers do not decide anything. Each interval is a 95 % interval on its own
(no correction for the several comparisons of C1, C2 and C5), which the table's note states.

Rows that are ours and not the paper's (`MethodSpec.ours`: Oracle-rule, VBLL-CF) take part in no claim of
the paper's. Our own claim C7, "a learned selector beats the best fixed expert under rule execution"
(`selection_claims`), is decided by the same code, one claim per selecting rule row, with the share of the
oracle gap each row captures beside it (`oracle_gap_shares`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from components.evaluation.registry import (
    MethodSpec,
    by_key,
    oracle_rule,
    table_i,
    table_i_ours,
    table_ii,
    table_iii,
)
from components.reports.artifact import RenderedTable
from components.reports.render import escape_latex
from components.reports.stats import (
    FIXED_RULE_ROWS,
    MIN_PAIRED_EPISODES,
    gap_share_ci,
    pair_episodes,
    paired_bootstrap_ci,
    paired_ratio_ci,
)

__all__ = [
    "WRONG_SIDE",
    "Claim",
    "Comparison",
    "ORACLE_SHARE",
    "claims_latex",
    "claims_markdown",
    "claims_table",
    "decide_claims",
    "oracle_gap_markdown",
    "oracle_gap_shares",
    "paper_claims",
    "selection_claims",
]

Verdict = Literal["holds", "refuted", "unresolved"]

ORACLE_SHARE = "C7 (ours): share of the oracle gap each selecting rule row captures"
"""The title of the claims table's section that holds `oracle_gap_markdown`."""


@dataclass(frozen=True)
class Comparison:
    """One directed comparison: `better` should have the lower metric than `worse`."""

    better: str
    """Method the paper says is better (a results key)."""
    worse: str
    """Method it should beat."""


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and the comparisons that decide it."""

    id: str
    """'C1'..'C6'."""
    statement: str
    """The paper's claim in words."""
    comparisons: tuple[Comparison, ...]
    """All must hold for the claim to hold."""
    metric: Literal["nll", "step_ms_mean"] = "nll"
    """Per-episode column compared: NLL (nats) or the mean per-step time (ms)."""
    max_overhead: float | None = None
    """For time claims: the largest relative overhead of `better` over `worse` that still holds."""


NAMED = ("vbll_rule", "vbll", "ddpm_mlp", "ddpm_moe", "mattdiff")
"""The method keys of Table I that the claims name."""


def _by(specs: Iterable[MethodSpec], attribute: str, what: str) -> dict:
    """Results key by the value of one spec attribute (e.g. rule -> name), which must not repeat."""
    values = [(getattr(s, attribute), s.name) for s in specs]
    out = dict(values)
    if len(out) != len(values):
        raise ValueError(f"{what} repeat: {[v for v, _ in values]}")
    return out


def paper_claims(
    table_i: Iterable[MethodSpec], table_ii: Iterable[MethodSpec], table_iii: Iterable[MethodSpec]
) -> tuple[Claim, ...]:
    """C1-C6 over the paper's own rows of Tables I-III (the specs of their layouts, e.g. `table_i()`).

    Rows are addressed by method key and attribute, never by label: Table I's rule-based rows are those
    with rule execution, its learned rows those with learned execution, each without ours
    (`MethodSpec.ours`); VBLL-rule, VBLL, MLP, MoE and MATT-Diff are the keys `vbll_rule`, `vbll`,
    `ddpm_mlp`, `ddpm_moe`, `mattdiff`; Table II's strategies are its specs' rules, and Table III's lambdas
    its specs' fixed lambdas. A comparison names its methods by results key (`MethodSpec.name`).

    Returns:
        The six claims, in order.

    Raises:
        ValueError: if a named method, a strategy or the lambda = 0 run is missing, or two rows of Table II
            share a rule or of Table III a lambda.
    """
    paper = [s for s in table_i if not s.ours]
    named = by_key(paper)
    missing = sorted(set(NAMED) - set(named))
    if missing:
        raise ValueError(f"Table I lacks the methods {missing} that the claims name")
    strategies = _by(table_ii, "rule", "Table II's rules")
    lambdas = _by(table_iii, "fixed_lam", "Table III's lambdas")
    if 0.0 not in lambdas:
        raise ValueError("Table III must hold the lambda = 0 run")
    lacking = {"greedy", "ucb", "ts", "lcb"} - set(strategies)
    if lacking:
        raise ValueError(f"Table II lacks the strategies {sorted(lacking)}")
    rule_rows = [s.name for s in paper if s.execution == "rule"]
    learned_rows = [s.name for s in paper if s.execution == "learned"]
    n = {key: named[key].name for key in NAMED}
    st = strategies
    return (
        Claim(
            "C1",
            "VBLL-rule achieves the lowest NLL among rule-based methods",
            tuple(Comparison(n["vbll_rule"], r) for r in rule_rows if r != n["vbll_rule"]),
        ),
        Claim(
            "C2",
            "VBLL achieves the lowest NLL among learning-based methods",
            tuple(Comparison(n["vbll"], r) for r in learned_rows if r != n["vbll"]),
        ),
        Claim(
            "C3",
            "MLP regression selection beats MoE selection",
            (Comparison(n["ddpm_mlp"], n["ddpm_moe"]),),
        ),
        Claim(
            "C4",
            "LCB beats Thompson sampling, which beats UCB, which beats greedy selection",
            (
                Comparison(st["lcb"], st["ts"]),
                Comparison(st["ts"], st["ucb"]),
                Comparison(st["ucb"], st["greedy"]),
            ),
        ),
        Claim(
            "C5",
            "lambda = 0 (greedy) is the worst of the lambda sweep; pessimism (lambda > 0) helps",
            tuple(Comparison(lambdas[lam], lambdas[0.0]) for lam in sorted(lambdas) if lam > 0),
        ),
        Claim(
            "C6",
            "VBLL adds under 10 % per-step inference time over MATT-Diff (paper: +6.8 %)",
            (Comparison(n["vbll"], n["mattdiff"]),),
            metric="step_ms_mean",
            max_overhead=0.10,
        ),
    )


def best_fixed(results: Mapping[str, pd.DataFrame], row: str, fixed: Sequence[str] = FIXED_RULE_ROWS) -> str:
    """The fixed-expert rule row with the lowest mean NLL on the episodes it shares with `row` and the other
    fixed rows (chosen on the same episodes C7 then compares on, so the choice favours the fixed row)."""
    nll = pair_episodes({m: results[m] for m in (*fixed, row)}, "nll")
    return min(fixed, key=lambda m: float(nll[m].mean()))


def selection_claims(
    results: Mapping[str, pd.DataFrame], selecting: Sequence[str], fixed: Sequence[str] = FIXED_RULE_ROWS
) -> tuple[Claim, ...]:
    """C7 (ours), one claim per selecting rule row r present in `results`: r has a lower NLL than the best
    fixed-expert rule row (`best_fixed`), "a learned selector beats the best fixed expert under rule
    execution". Labelled C7a, C7b, ... by the row's place in `selecting`, present or not, so a row keeps its
    label in a partial run that lacks an earlier one.

    Raises:
        ValueError: if a fixed row is missing from `results`.
    """
    missing = [m for m in fixed if m not in results]
    if missing:
        raise ValueError(f"C7 needs the fixed rule rows {missing}")
    out = []
    for letter, row in zip("abcdefgh", selecting, strict=False):
        if row not in results:
            continue
        best = best_fixed(results, row, fixed)
        out.append(
            Claim(
                f"C7{letter} (ours)",
                f"{row} beats the best fixed expert ({best}) under rule execution",
                (Comparison(row, best),),
            )
        )
    return tuple(out)


def oracle_gap_shares(
    results: Mapping[str, pd.DataFrame],
    claims: Sequence[Claim],
    oracle: str,
    n_boot: int,
    seed: int,
) -> pd.DataFrame:
    """For each C7 claim: the share of the oracle gap its row captures on the episodes the row, its best fixed
    row and `oracle` share (`gap_share_ci`), one row per claim (id, row, best, oracle, n_paired, share,
    ci_lo, ci_hi, left_out); empty when `oracle` was not evaluated."""
    rows = []
    if oracle not in results:
        return pd.DataFrame(rows)
    for claim in claims:
        (c,) = claim.comparisons
        nll = pair_episodes({m: results[m] for m in (c.better, c.worse, oracle)}, "nll")
        share, lo, hi, out = gap_share_ci(
            nll[c.worse].to_numpy(),
            nll[c.better].to_numpy(),
            nll[oracle].to_numpy(),
            n_boot,
            np.random.default_rng(seed),
        )
        rows.append(
            {"id": claim.id, "row": c.better, "best": c.worse, "oracle": oracle, "n_paired": len(nll)}
            | {"share": share, "ci_lo": lo, "ci_hi": hi, "left_out": out}
        )
    return pd.DataFrame(rows)


def oracle_gap_markdown(shares: pd.DataFrame) -> str:
    """The shares as Markdown, one line per C7 row."""
    lines = [
        "Share of the oracle gap each C7 row captures: mean(NLL(best fixed) - NLL(row)) / "
        "mean(NLL(best fixed) - NLL(Oracle-rule)) on the episodes all three share, with its bootstrap 95 % "
        "interval (1: as good as the oracle; 0: as the best fixed row; negative: worse).",
        "",
        "| Claim | Row | Best fixed | Paired with the oracle | Share of the oracle gap [95 %] |",
        "|---|---|---|:---:|---:|",
    ]
    for _, r in shares.iterrows():
        if np.isnan(r["share"]):
            cell = "- (the oracle does not beat the best fixed row on these episodes: no gap to share)"
        else:
            left = (
                f" ({int(r['left_out'])} resamples without a positive gap left out)" if r["left_out"] else ""
            )
            cell = f"{r['share']:+.2f} [{r['ci_lo']:+.2f}, {r['ci_hi']:+.2f}]{left}"
        lines.append(f"| {r['id']} | {r['row']} | {r['best']} | {int(r['n_paired'])} | {cell} |")
    return "\n".join(lines)


def _paired(results: Mapping[str, pd.DataFrame], c: Comparison, metric: str) -> tuple[np.ndarray, ...]:
    for name in (c.better, c.worse):
        if name not in results:
            raise ValueError(f"claims: no evaluation for {name!r}; have {sorted(results)}")
    paired = pair_episodes({c.better: results[c.better], c.worse: results[c.worse]}, metric)
    return paired[c.better].to_numpy(np.float64), paired[c.worse].to_numpy(np.float64)


def _comparison_verdict(lo: float, hi: float, threshold: float, n: int) -> Verdict:
    if n < MIN_PAIRED_EPISODES:
        return "unresolved"
    if hi < threshold:
        return "holds"
    if lo > threshold:
        return "refuted"
    return "unresolved"


def decide_claims(
    claims: Sequence[Claim], results: Mapping[str, pd.DataFrame], n_boot: int, seed: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every comparison's interval and every claim's verdict.

    Args:
        claims: e.g. `paper_claims(...)`.
        results: method -> per-episode DataFrame (columns seed, nll, step_ms_mean).
        n_boot: bootstrap resamples.
        seed: bootstrap seed; every comparison resamples with a fresh generator from it.

    Returns:
        (claims, comparisons): one row per claim (id, statement, verdict, n_paired, ours, intervals) and one
        row per comparison (id, better, worse, metric, better_mean, worse_mean, diff, ci_lo, ci_hi,
        threshold, n_paired, verdict). `diff` is NLL(better) - NLL(worse) in nats, or the relative time
        overhead of better over worse.

    Raises:
        ValueError: for a claim without comparisons, a missing method, two methods that share no episode
            seed, or non-finite values.
    """
    rows, details = [], []
    for claim in claims:
        if not claim.comparisons:
            raise ValueError(f"claim {claim.id} has no comparison (too few rows evaluated?)")
        verdicts = []
        for c in claim.comparisons:
            a, b = _paired(results, c, claim.metric)
            rng = np.random.default_rng(seed)
            if claim.max_overhead is None:
                diff, lo, hi = paired_bootstrap_ci(a, b, n_boot, rng)
                threshold = 0.0
            else:
                if not (np.isfinite(a).all() and np.isfinite(b).all() and (b > 0).all()):
                    raise ValueError(f"claims: step times of {c.better!r} / {c.worse!r} must be finite, > 0")
                diff, lo, hi = paired_ratio_ci(a, b, n_boot, rng)
                threshold = claim.max_overhead
            verdict = _comparison_verdict(lo, hi, threshold, a.size)
            verdicts.append(verdict)
            details.append(
                {
                    "id": claim.id,
                    "better": c.better,
                    "worse": c.worse,
                    "metric": claim.metric,
                    "better_mean": float(a.mean()),
                    "worse_mean": float(b.mean()),
                    "diff": diff,
                    "ci_lo": lo,
                    "ci_hi": hi,
                    "threshold": threshold,
                    "n_paired": int(a.size),
                    "verdict": verdict,
                }
            )
        mine = [d for d in details if d["id"] == claim.id]
        if "refuted" in verdicts:
            verdict = "refuted"
        elif all(v == "holds" for v in verdicts):
            verdict = "holds"
        else:
            verdict = "unresolved"
        rows.append(
            {
                "id": claim.id,
                "statement": claim.statement,
                "verdict": verdict,
                "n_paired": min(d["n_paired"] for d in mine),
                "ours": "; ".join(_ours(d) for d in mine),
                "intervals": "; ".join(_interval(d) for d in mine),
            }
        )
    return pd.DataFrame(rows), pd.DataFrame(details)


def _ours(d: dict) -> str:
    unit = " ms" if d["metric"] == "step_ms_mean" else ""
    return f"{d['better']} {d['better_mean']:.3f}{unit} vs {d['worse']} {d['worse_mean']:.3f}{unit}"


def _interval(d: dict) -> str:
    if d["metric"] == "step_ms_mean":
        return f"overhead {100 * d['diff']:+.1f} % [{100 * d['ci_lo']:+.1f}, {100 * d['ci_hi']:+.1f}]"
    return f"{d['better']} - {d['worse']}: {d['diff']:+.3f} [{d['ci_lo']:+.3f}, {d['ci_hi']:+.3f}]"


WRONG_SIDE = "⚠"
"""Marks an interval that lies wholly on the wrong side of its threshold (it refutes with enough episodes)."""


def _side(d: pd.Series) -> str:
    """Where a comparison's interval lies against its threshold, in words (⚠ on the wrong side)."""
    limit = f"{100 * d['threshold']:+.0f} %" if d["metric"] == "step_ms_mean" else "0"
    if d["ci_hi"] < d["threshold"]:
        return f"below {limit}"
    if d["ci_lo"] > d["threshold"]:
        return f"{WRONG_SIDE} wholly above {limit}"
    return f"contains {limit}"


def _difference(d: pd.Series) -> str:
    if d["metric"] == "step_ms_mean":
        return f"overhead {100 * d['diff']:+.1f} % [{100 * d['ci_lo']:+.1f}, {100 * d['ci_hi']:+.1f}]"
    return f"{d['diff']:+.3f} [{d['ci_lo']:+.3f}, {d['ci_hi']:+.3f}]"


def _means(d: pd.Series) -> str:
    unit = "ms" if d["metric"] == "step_ms_mean" else "nats"
    return f"{d['better_mean']:.3f} vs {d['worse_mean']:.3f} {unit}"


def claims_markdown(claims: pd.DataFrame, comparisons: pd.DataFrame, setting: str) -> str:
    """The claims as Markdown: the rule that decides a verdict, one row per claim, then one row per
    comparison with its interval and where that lies (⚠ wholly on the wrong side, which `decide_claims`
    calls refuted only from `MIN_PAIRED_EPISODES` paired episodes on).

    Args:
        claims: the first frame of `decide_claims`.
        comparisons: its second frame, the comparisons of those claims.
        setting: where the episodes ran (e.g. 'paper map' or 'held-out plans: a, b, c').
    """
    if len(claims) == 0:
        raise ValueError("claims table is empty")
    unknown = sorted(set(comparisons["id"]) - set(claims["id"]))
    if unknown or not set(claims["id"]) <= set(comparisons["id"]):
        raise ValueError(f"comparisons {unknown} have no claim, or a claim has no comparison")
    sides = comparisons.apply(_side, axis=1)
    lines = [
        f"Claims on the {setting}. Each comparison is the paired bootstrap 95 % interval of the better "
        "method's value minus the worse one's (NLL, nats; C6: the relative per-step time overhead). A claim "
        "holds when every interval lies below its threshold (0; C6: +10 %), is refuted when one lies wholly "
        f"above it, and is unresolved otherwise; fewer than {MIN_PAIRED_EPISODES} paired episodes is always "
        f"unresolved, and {WRONG_SIDE} marks an interval wholly on the wrong side (each interval is a 95 % "
        "interval on its own).",
        "",
        "| Claim | Paper's statement | Verdict | Paired episodes | Intervals on the wrong side |",
        "|---|---|:---:|:---:|:---:|",
    ]
    for _, r in claims.iterrows():
        mine = sides[comparisons["id"] == r["id"]]
        wrong = int(mine.str.startswith(WRONG_SIDE).sum())
        against = f"{WRONG_SIDE} {wrong} of {len(mine)}" if wrong else f"none of {len(mine)}"
        lines.append(f"| {r['id']} | {r['statement']} | **{r['verdict']}** | {r['n_paired']} | {against} |")
    lines += [
        "",
        "| Claim | Better | Worse | Means | Difference [95 % interval] | Interval |",
        "|---|---|---|---|---|---|",
    ]
    for (_, d), side in zip(comparisons.iterrows(), sides, strict=True):
        lines.append(
            f"| {d['id']} | {d['better']} | {d['worse']} | {_means(d)} | {_difference(d)} | {side} |"
        )
    return "\n".join(lines) + "\n"


def claims_latex(claims: pd.DataFrame, setting: str) -> str:
    """The claims table as a booktabs LaTeX table (id, verdict, paired episodes, intervals)."""
    if len(claims) == 0:
        raise ValueError("claims table is empty")
    lines = [
        "\\begin{table}[t]",
        "\\centering",
        f"\\caption{{The paper's claims on the {escape_latex(setting)}: paired bootstrap 95\\,\\% intervals; "
        f"fewer than {MIN_PAIRED_EPISODES} paired episodes is unresolved.}}",
        "\\begin{tabular}{llcp{0.55\\linewidth}}",
        "\\toprule",
        "Claim & Verdict & Episodes & Interval(s) \\\\",
        "\\midrule",
    ]
    for _, r in claims.iterrows():
        lines.append(f"{r['id']} & {r['verdict']} & {r['n_paired']} & {escape_latex(r['intervals'])} \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def claims_table(
    results: Mapping[str, pd.DataFrame],
    lambdas: Sequence[float],
    n_boot: int,
    seed: int,
    setting: str,
) -> tuple[RenderedTable, pd.DataFrame]:
    """Every claim whose rows are all in `results`, decided on them: the paper's (on its own Table I-III
    layouts, without our rows) and C7 (ours, one per selecting rule row, when the fixed rule rows are there),
    with the raw comparisons and the oracle-gap shares as extra sections.

    The `claims` assets call it on every row of their stage; `pipeline.export_results.partial_claims` on
    whatever rows a partial run left in a store, so a claim is decided the same way wherever its rows came
    from.

    Returns:
        the rendered table (Markdown, CSV, LaTeX, extras) and the decided claims (`decide_claims`).
    """
    every = paper_claims(table_i(), table_ii(), table_iii(tuple(lambdas)))
    # The held-out stage evaluates Table I's rows only, so C4 and C5 (Tables II and III) drop out there.
    claims = [c for c in every if all({x.better, x.worse} <= set(results) for x in c.comparisons)]
    selecting = [s.name for s in table_i_ours() if s.execution == "rule" and s.selector_asset]
    ours = selection_claims(results, selecting) if set(FIXED_RULE_ROWS) <= set(results) else ()
    decided, details = decide_claims([*claims, *ours], results, n_boot, seed)
    extras = {"raw comparisons": details.to_markdown(index=False, floatfmt=".3f")}
    shares = oracle_gap_shares(results, ours, oracle_rule().name, n_boot, seed)
    if len(shares):
        extras[ORACLE_SHARE] = oracle_gap_markdown(shares)
    table = RenderedTable(
        "claims",
        claims_markdown(decided, details, setting),
        decided.to_csv(index=False),
        claims_latex(decided, setting),
        extras,
    )
    return table, decided
