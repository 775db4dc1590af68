"""Claims C1-C6 decided by code: verdicts on per-episode results whose answer is known by construction.

The verdict's boundaries: an interval with one end exactly at its threshold (0, or a time limit) is
unresolved; fewer than 10 paired episodes is unresolved even wholly on the wrong side; one comparison on the
wrong side refutes a claim whatever the others say. Each comparison's values are the paired statistics of
components/reports/stats.py on the shared episodes, in float64 whatever the columns' dtype; the CSV's texts,
the Markdown and the LaTeX are checked as whole strings on hand-made frames with round values.
"""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from components.evaluation import registry
from components.reports.claims import (
    WRONG_SIDE,
    Claim,
    Comparison,
    claims_latex,
    claims_markdown,
    decide_claims,
    paper_claims,
)
from components.reports.stats import MIN_PAIRED_EPISODES, pair_episodes, paired_bootstrap_ci, paired_ratio_ci

LAMBDAS = (0.0, 1.0, 3.0)


def _claims(t1=None, t2=None, t3=None) -> dict[str, Claim]:
    """The paper's claims over the registry's layouts (Table III over LAMBDAS), any of them replaced."""
    layouts = (t1 or registry.table_i(), t2 or registry.table_ii(), t3 or registry.table_iii(LAMBDAS))
    return {c.id: c for c in paper_claims(*layouts)}


def _episodes(nll: np.ndarray, step_ms: np.ndarray | None = None, seeds=None) -> pd.DataFrame:
    E = len(nll)
    return pd.DataFrame(
        {
            "seed": np.arange(E) if seeds is None else seeds,
            "nll": nll,
            "step_ms_mean": np.full(E, 10.0) if step_ms is None else step_ms,
        }
    )


def _decide(claim: Claim, results, n_boot=2000):
    claims, details = decide_claims([claim], results, n_boot=n_boot, seed=0)
    return claims.iloc[0], details


# Episode difficulty varies a lot (shared by both methods), the method effect is small: only pairing
# resolves it.
def _pair(effect: float, E: int, noise: float = 0.05, seed: int = 0) -> dict[str, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    world = rng.normal(14.0, 1.0, E)
    return {
        "A": _episodes(world + effect + noise * rng.standard_normal(E)),
        "B": _episodes(world + noise * rng.standard_normal(E)),
    }


ONE = Claim("X", "A beats B", (Comparison("A", "B"),))


@pytest.mark.parametrize(
    ("effect", "E", "verdict"),
    [
        (-0.3, 20, "holds"),
        (+0.3, 20, "refuted"),
        (0.0, 20, "unresolved"),
        (-0.3, MIN_PAIRED_EPISODES - 1, "unresolved"),  # a clear interval, but too few episodes
        (-0.3, MIN_PAIRED_EPISODES, "holds"),
    ],
)
def test_a_paired_nll_comparison_decides_as_its_interval_says(effect, E, verdict):
    row, details = _decide(ONE, _pair(effect, E))
    assert row["verdict"] == verdict
    d = details.iloc[0]
    assert d["n_paired"] == E
    assert d["ci_lo"] <= d["diff"] <= d["ci_hi"]
    assert d["diff"] == pytest.approx(effect, abs=4 * 0.05 * np.sqrt(2 / E))


def test_pairing_matters_unpaired_differences_would_not_resolve():
    results = _pair(-0.3, 20)
    # The same per-method values, but episode seeds shuffled in B: the pairing is lost and the episode
    # spread (std 1 nat) swamps the 0.3 nat effect.
    shuffled = results["B"].copy()
    shuffled["seed"] = np.random.default_rng(5).permutation(shuffled["seed"].to_numpy())
    row, _ = _decide(ONE, {"A": results["A"], "B": shuffled})
    assert row["verdict"] == "unresolved"


def test_a_claim_is_refuted_by_one_refuted_comparison_and_holds_only_if_all_hold():
    rng = np.random.default_rng(1)
    world = rng.normal(14.0, 1.0, 30)
    results = {
        "A": _episodes(world - 0.5 + 0.02 * rng.standard_normal(30)),
        "B": _episodes(world + 0.02 * rng.standard_normal(30)),
        "C": _episodes(world - 1.0 + 0.02 * rng.standard_normal(30)),
        "D": _episodes(world - 0.5 + 2.0 * rng.standard_normal(30)),
    }
    assert _decide(Claim("X", "", (Comparison("A", "B"),)), results)[0]["verdict"] == "holds"
    both = Claim("X", "", (Comparison("A", "B"), Comparison("A", "C")))
    assert _decide(both, results)[0]["verdict"] == "refuted"
    mixed = Claim("X", "", (Comparison("A", "B"), Comparison("A", "D")))
    assert _decide(mixed, results)[0]["verdict"] == "unresolved"


@pytest.mark.parametrize(("overhead", "verdict"), [(0.05, "holds"), (0.20, "refuted"), (0.10, "unresolved")])
def test_the_time_claim_compares_the_relative_overhead_with_ten_percent(overhead, verdict):
    rng = np.random.default_rng(2)
    base = rng.uniform(10.0, 12.0, 25)
    results = {
        "VBLL": _episodes(np.zeros(25), base * (1 + overhead) + 0.01 * rng.standard_normal(25)),
        "MATT-Diff": _episodes(np.zeros(25), base),
    }
    row, details = _decide(_claims()["C6"], results)
    assert row["verdict"] == verdict
    assert details.iloc[0]["diff"] == pytest.approx(overhead, abs=0.01)


def test_paper_claims_compare_the_paper_rows_only():
    claims = _claims(t1=registry.table_i_ours())  # our rows (Oracle-rule, VBLL-CF) take part in no claim
    assert [c.worse for c in claims["C1"].comparisons] == [
        "Track-rule",
        "Reacq-rule",
        "Explore-rule",
        "Random-rule",
    ]
    assert {c.better for c in claims["C1"].comparisons} == {"VBLL-rule"}
    worse = [c.worse for c in claims["C2"].comparisons]
    assert len(worse) == 9 and worse[0] == "MATT-Diff" and "VBLL-CF (ours)" not in worse
    assert [(c.better, c.worse) for c in claims["C3"].comparisons] == [
        ("DDPM-MLP Regression", "DDPM-MoE Selection")
    ]
    assert [(c.better, c.worse) for c in claims["C4"].comparisons] == [
        ("VBLL", "VBLL-TS"),
        ("VBLL-TS", "VBLL-UCB"),
        ("VBLL-UCB", "VBLL lambda=0"),
    ]
    assert [(c.better, c.worse) for c in claims["C5"].comparisons] == [
        ("VBLL lambda=1", "VBLL lambda=0"),
        ("VBLL lambda=3", "VBLL lambda=0"),
    ]
    assert [(c.better, c.worse) for c in claims["C6"].comparisons] == [("VBLL", "MATT-Diff")]
    assert claims["C6"].metric == "step_ms_mean" and claims["C6"].max_overhead == 0.10


def _relabelled(layout: registry.TableLayout, labels: dict[str, str]) -> registry.TableLayout:
    blocks = tuple(
        (title, tuple(replace(r, label=labels.get(r.label, r.label)) for r in rows[::-1]))
        for title, rows in layout.blocks
    )
    return replace(layout, blocks=blocks)


def test_claims_address_rows_by_key_and_attribute_not_by_label():
    """Table II's labels no longer end in the strategy and its rows are reversed, Table I's blocks are
    reversed within: the claims are the same, since they read the specs' rules, keys and executions."""
    t2 = _relabelled(registry.table_ii(), {"VBLL-Greedy": "a", "VBLL-UCB": "b", "VBLL-TS": "c"})
    t1 = _relabelled(registry.table_i(), {})
    relabelled, plain = _claims(t1=t1, t2=t2), _claims()
    assert relabelled["C4"] == plain["C4"] and relabelled["C5"] == plain["C5"]
    assert {c.worse for c in relabelled["C1"].comparisons} == {c.worse for c in plain["C1"].comparisons}


def test_missing_rows_and_bad_inputs_fail_naming_what_is_wrong():
    with pytest.raises(ValueError, match="no evaluation for 'B'"):
        decide_claims([ONE], {"A": _episodes(np.zeros(12))}, 100, 0)
    with pytest.raises(ValueError, match="lambda = 0"):
        _claims(t3=registry.table_iii((1.0, 3.0)))
    t2 = registry.table_ii()
    no_ts = replace(t2, blocks=((None, tuple(r for r in t2.rows if r.spec.rule != "ts")),))
    with pytest.raises(ValueError, match=r"lacks the strategies \['ts'\]"):
        _claims(t2=no_ts)
    t1 = registry.table_i()
    no_mlp = replace(
        t1, blocks=tuple((t, tuple(r for r in rows if r.spec.key != "ddpm_mlp")) for t, rows in t1.blocks)
    )
    with pytest.raises(ValueError, match=r"lacks the methods \['ddpm_mlp'\]"):
        _claims(t1=no_mlp)
    twice = replace(t2, blocks=((None, (*t2.rows, replace(t2.rows[0], label="again"))),))
    with pytest.raises(ValueError, match="Table II's rules repeat"):
        _claims(t2=twice)
    with pytest.raises(ValueError, match="share no episode seed"):
        decide_claims(
            [ONE],
            {"A": _episodes(np.zeros(12)), "B": _episodes(np.zeros(12), seeds=np.arange(12) + 100)},
            100,
            0,
        )


def test_markdown_states_the_rule_and_every_verdict():
    claims, details = decide_claims([ONE], _pair(-0.3, 20), 500, 0)
    md = claims_markdown(claims, details, "paper map")
    assert "fewer than 10 paired episodes is always" in md
    assert "| X | A beats B | **holds** | 20 | none of 1 |" in md
    d = details.iloc[0]
    row = f"| X | A | B | {d['better_mean']:.3f} vs {d['worse_mean']:.3f} nats | {d['diff']:+.3f} ["
    assert row in md and md.rstrip().endswith("| below 0 |")
    assert ";" not in md.split("\n\n", 1)[1]  # one comparison per row, no semicolon-joined prose


def test_markdown_flags_an_interval_wholly_on_the_wrong_side_even_when_unresolved():
    """Five episodes where A is clearly worse: unresolved (too few episodes), but the interval lies wholly
    above 0, and the Markdown says so in the claim's row and the comparison's."""
    results = _pair(+0.5, 5)
    claims, details = decide_claims([ONE], results, 500, 0)
    assert claims.iloc[0]["verdict"] == "unresolved" and details.iloc[0]["ci_lo"] > 0
    md = claims_markdown(claims, details, "paper map")
    assert f"| **unresolved** | 5 | {WRONG_SIDE} 1 of 1 |" in md
    assert md.rstrip().endswith(f"| {WRONG_SIDE} wholly above 0 |")


def test_the_time_claim_reads_against_its_limit():
    rng = np.random.default_rng(2)
    base = rng.uniform(10.0, 12.0, 12)
    results = {"VBLL": _episodes(np.zeros(12), base * 1.3), "MATT-Diff": _episodes(np.zeros(12), base)}
    claims, details = decide_claims([_claims()["C6"]], results, 500, 0)
    md = claims_markdown(claims, details, "paper map")
    assert "| C6 | VBLL | MATT-Diff |" in md and " ms | overhead +30.0 % [" in md
    assert md.rstrip().endswith(f"| {WRONG_SIDE} wholly above +10 % |")
    with pytest.raises(ValueError, match="have no claim"):
        claims_markdown(claims, details.assign(id="C9"), "paper map")


def test_the_registry_layouts_give_the_paper_claims():
    claims = _claims(t3=registry.table_iii((0.0, 0.1, 1.0, 3.0)))
    assert len(claims["C2"].comparisons) == 9 and "MATT-Diff" in {c.worse for c in claims["C2"].comparisons}
    assert [c.better for c in claims["C5"].comparisons] == [
        "VBLL lambda=0.1",
        "VBLL lambda=1",
        "VBLL lambda=3",
    ]


def test_latex_has_one_row_per_claim_and_escapes_percent():
    rng = np.random.default_rng(3)
    base = rng.uniform(10.0, 12.0, 12)
    results = {"VBLL": _episodes(np.zeros(12), base * 1.05), "MATT-Diff": _episodes(np.zeros(12), base)}
    c6 = _claims()["C6"]
    claims, _ = decide_claims([c6, ONE], {**results, **_pair(-0.3, 12)}, 500, 0)
    tex = claims_latex(claims, "paper map")
    assert tex.count("\\\\\n") == 1 + 2  # header and two claims
    assert "overhead +5.0 \\%" in tex and "\\toprule" in tex


# --- Verdict boundaries, the frames and their texts, the renderings as whole strings (issue 20 item 9) ---

STATEMENTS = {
    "C1": "VBLL-rule achieves the lowest NLL among rule-based methods",
    "C2": "VBLL achieves the lowest NLL among learning-based methods",
    "C3": "MLP regression selection beats MoE selection",
    "C4": "LCB beats Thompson sampling, which beats UCB, which beats greedy selection",
    "C5": "lambda = 0 (greedy) is the worst of the lambda sweep; pessimism (lambda > 0) helps",
    "C6": "VBLL adds under 10 % per-step inference time over MATT-Diff (paper: +6.8 %)",
}


def test_paper_claims_state_the_papers_claims_and_name_their_better_rows():
    claims = _claims()
    assert {i: c.statement for i, c in claims.items()} == STATEMENTS
    assert {c.better for c in claims["C2"].comparisons} == {"VBLL"}
    assert all(c.metric == "nll" and c.max_overhead is None for i, c in claims.items() if i != "C6")


def test_paper_claims_refuse_a_repeated_lambda_and_a_sweep_without_zero_by_their_messages():
    t3 = list(registry.table_iii((0.0, 1.0)))
    with pytest.raises(ValueError) as err:
        _claims(t3=[*t3, replace(t3[1], name="VBLL lambda=1 again")])
    assert str(err.value) == "Table III's lambdas repeat: [0.0, 1.0, 1.0]"
    with pytest.raises(ValueError) as err:
        _claims(t3=registry.table_iii((1.0, 3.0)))
    assert str(err.value) == "Table III must hold the lambda = 0 run"


def _touching(sign: float, E: int = 40) -> dict[str, pd.DataFrame]:
    """A equals B on all but its last episode, which is off by `sign`: over a third of the resamples miss
    that episode, so one end of the interval is exactly 0 (the lower for sign > 0, the upper for < 0)."""
    b = 10.0 + np.arange(E, dtype=np.float64)
    a = b.copy()
    a[-1] += sign
    return {"A": _episodes(a, step_ms=1.0 + b), "B": _episodes(b, step_ms=1.0 + b)}


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_interval_touching_zero_is_unresolved(sign):
    row, details = _decide(ONE, _touching(sign), n_boot=400)
    d = details.iloc[0]
    touching, far = (d["ci_lo"], d["ci_hi"]) if sign > 0 else (d["ci_hi"], d["ci_lo"])
    assert touching == 0.0 and sign * far > 0 and d["n_paired"] == 40
    assert d["verdict"] == row["verdict"] == "unresolved"
    md = claims_markdown(*decide_claims([ONE], _touching(sign), 400, 0), "paper map")
    assert md.rstrip().endswith("| contains 0 |") and WRONG_SIDE not in md.split("\n\n", 1)[1]


def test_a_time_interval_touching_its_threshold_is_unresolved():
    """The same construction on step times against a 0 % limit: equal resampled means give a ratio of
    exactly 1, so the lower end is exactly the threshold."""
    at_zero = Claim("T", "A is no slower than B", (Comparison("A", "B"),), "step_ms_mean", max_overhead=0.0)
    step_ms = 1.0 + 10.0 + np.arange(40.0)
    results = {"A": _episodes(np.zeros(40), step_ms + np.eye(40)[-1]), "B": _episodes(np.zeros(40), step_ms)}
    row, details = _decide(at_zero, results, n_boot=400)
    d = details.iloc[0]
    assert d["ci_lo"] == 0.0 < d["ci_hi"] and d["threshold"] == 0.0
    assert d["verdict"] == row["verdict"] == "unresolved"


@pytest.mark.parametrize(
    ("effect", "E", "verdict"),
    [
        (-0.3, 20, "holds"),
        (+0.3, 20, "refuted"),
        (0.0, 20, "unresolved"),
        (+0.3, MIN_PAIRED_EPISODES - 1, "unresolved"),  # wholly above 0, but too few episodes to refute
    ],
)
def test_each_comparison_carries_its_own_verdict(effect, E, verdict):
    _, details = _decide(ONE, _pair(effect, E))
    assert list(details["verdict"]) == [verdict]


def test_one_comparison_on_the_wrong_side_refutes_a_claim_whose_others_hold_or_are_unresolved():
    rng = np.random.default_rng(4)
    world = rng.normal(14.0, 1.0, 20)
    results = {
        "A": _episodes(world - 0.5 + 0.02 * rng.standard_normal(20)),
        "B": _episodes(world + 0.02 * rng.standard_normal(20)),  # A holds against B
        "C": _episodes(world - 0.5 + 0.02 * rng.standard_normal(20)),  # unresolved
        "D": _episodes(world - 1.0 + 0.02 * rng.standard_normal(20)),  # refuted: A is worse than D
    }
    claim = Claim("X", "A beats B, C and D", tuple(Comparison("A", w) for w in "BCD"))
    row, details = _decide(claim, results)
    assert list(details["verdict"]) == ["holds", "unresolved", "refuted"]
    assert row["verdict"] == "refuted"


def test_the_frames_columns_and_the_csv_texts_of_each_comparison():
    """Constant differences give exact intervals: the 'ours' and 'intervals' texts of the CSV, joined by
    '; ', the least paired count per claim, and every comparison's values as the paired statistics give."""
    world = np.linspace(13.45, 14.55, 12)  # mean 14.0
    results = {
        "A": _episodes(world - 0.3, step_ms=1.3 * (world - 4.0)),
        "B": _episodes(world, step_ms=world - 4.0),
        "C": _episodes(world[:10] + 0.2, seeds=np.arange(10)),
    }
    nll = Claim("N", "A beats B and C", (Comparison("A", "B"), Comparison("A", "C")))
    time = Claim("T", "A adds at most 50 %", (Comparison("A", "B"),), "step_ms_mean", max_overhead=0.5)
    claims, details = decide_claims([nll, time], results, 300, 5)
    assert list(claims.columns) == ["id", "statement", "verdict", "n_paired", "ours", "intervals"]
    assert list(details.columns) == [
        "id", "better", "worse", "metric", "better_mean", "worse_mean", "diff", "ci_lo", "ci_hi",
        "threshold", "n_paired", "verdict",
    ]  # fmt: skip
    assert claims.to_dict("records") == [
        {
            "id": "N",
            "statement": "A beats B and C",
            "verdict": "holds",
            "n_paired": 10,
            "ours": "A 13.700 vs B 14.000; A 13.600 vs C 14.100",
            "intervals": "A - B: -0.300 [-0.300, -0.300]; A - C: -0.500 [-0.500, -0.500]",
        },
        {
            "id": "T",
            "statement": "A adds at most 50 %",
            "verdict": "holds",
            "n_paired": 12,
            "ours": "A 13.000 ms vs B 10.000 ms",
            "intervals": "overhead +30.0 % [+30.0, +30.0]",
        },
    ]
    for (_, d), (x, y, column) in zip(
        details.iterrows(), [("A", "B", "nll"), ("A", "C", "nll"), ("A", "B", "step_ms_mean")], strict=True
    ):
        paired = pair_episodes({x: results[x], y: results[y]}, column)
        a, b = paired[x].to_numpy(), paired[y].to_numpy()
        interval = paired_ratio_ci if column == "step_ms_mean" else paired_bootstrap_ci
        assert (d["diff"], d["ci_lo"], d["ci_hi"]) == interval(a, b, 300, np.random.default_rng(5))
        assert (d["better_mean"], d["worse_mean"], d["n_paired"]) == (a.mean(), b.mean(), len(a))
        assert d["threshold"] == (0.5 if column == "step_ms_mean" else 0.0)


def test_comparisons_are_computed_in_float64_whatever_the_columns_dtype():
    rng = np.random.default_rng(6)
    nll, step_ms = rng.normal(14.0, 1.0, (2, 12)), rng.uniform(0.4, 0.6, (2, 12))
    time = Claim("T", "A adds at most 10 %", (Comparison("A", "B"),), "step_ms_mean", max_overhead=0.1)

    def frames(dtype):
        return {m: _episodes(nll[i].astype(dtype), step_ms[i].astype(dtype)) for i, m in enumerate("AB")}

    want = decide_claims([ONE, time], frames(np.float32), 200, 0)[1]
    as_float64 = {
        m: df.astype({"nll": np.float64, "step_ms_mean": np.float64}) for m, df in frames(np.float32).items()
    }
    pd.testing.assert_frame_equal(want, decide_claims([ONE, time], as_float64, 200, 0)[1], check_exact=True)
    assert want["better_mean"].iloc[0] == float(np.mean(nll[0].astype(np.float32).astype(np.float64)))


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ([1.0, np.nan], [1.0, 1.0]),
        ([1.0, 1.0], [np.inf, 1.0]),
        ([1.0, 1.0], [0.0, 1.0]),
        ([1.0, 1.0], [-1.0, 1.0]),
    ],
)
def test_the_time_claim_refuses_step_times_naming_the_methods(a, b):
    time = Claim("T", "", (Comparison("A", "B"),), "step_ms_mean", max_overhead=0.1)
    results = {"A": _episodes(np.zeros(2), np.array(a)), "B": _episodes(np.zeros(2), np.array(b))}
    with pytest.raises(ValueError) as err:
        decide_claims([time], results, 10, 0)
    assert str(err.value) == "claims: step times of 'A' / 'B' must be finite, > 0"


def test_step_times_under_one_millisecond_are_valid():
    time = Claim("T", "", (Comparison("A", "B"),), "step_ms_mean", max_overhead=0.1)
    b = np.linspace(0.4, 0.6, 12)
    _, details = decide_claims(
        [time], {"A": _episodes(np.zeros(12), 1.05 * b), "B": _episodes(np.zeros(12), b)}, 50, 0
    )
    assert details.iloc[0]["diff"] == pytest.approx(0.05) and details.iloc[0]["verdict"] == "holds"


def test_a_claim_without_comparisons_is_refused_by_name():
    with pytest.raises(ValueError) as err:
        decide_claims([Claim("C9", "nothing", ())], _pair(0.0, 12), 10, 0)
    assert str(err.value) == "claim C9 has no comparison (too few rows evaluated?)"


# Hand-made frames with round values, in the columns `decide_claims` returns: what the renderings show.
CLAIMS = pd.DataFrame(
    [
        ["C1", "A beats B, C and D", "refuted", 12, "(ours)", "A - B: -0.500 [-0.750, -0.250]; x_y"],
        ["C6", "A adds at most 60 %", "unresolved", 9, "(ours)", "overhead +50.0 % [+25.0, +60.0]"],
    ],
    columns=["id", "statement", "verdict", "n_paired", "ours", "intervals"],
)
COMPARISONS = pd.DataFrame(
    [
        ["C1", "A", "B", "nll", 13.5, 14.0, -0.5, -0.75, -0.25, 0.0, 12, "holds"],
        ["C1", "A", "C", "nll", 13.5, 13.25, 0.25, 0.125, 0.375, 0.0, 12, "refuted"],
        ["C1", "A", "D", "nll", 13.5, 13.25, 0.25, 0.0, 0.5, 0.0, 12, "unresolved"],  # lower end at 0
        ["C6", "A", "B", "step_ms_mean", 1.5, 1.0, 0.5, 0.25, 0.6, 0.6, 9, "unresolved"],  # upper at +60 %
    ],
    columns=[
        "id", "better", "worse", "metric", "better_mean", "worse_mean", "diff", "ci_lo", "ci_hi", "threshold",
        "n_paired", "verdict",
    ],
)  # fmt: skip


def test_markdown_is_the_documented_text_and_tables():
    assert claims_markdown(CLAIMS, COMPARISONS, "paper map") == (
        "Claims on the paper map. Each comparison is the paired bootstrap 95 % interval of the better "
        "method's value minus the worse one's (NLL, nats; C6: the relative per-step time overhead). A claim "
        "holds when every interval lies below its threshold (0; C6: +10 %), is refuted when one lies wholly "
        "above it, and is unresolved otherwise; fewer than 10 paired episodes is always unresolved, and "
        f"{WRONG_SIDE} marks an interval wholly on the wrong side (each interval is a 95 % interval on its "
        "own).\n"
        "\n"
        "| Claim | Paper's statement | Verdict | Paired episodes | Intervals on the wrong side |\n"
        "|---|---|:---:|:---:|:---:|\n"
        f"| C1 | A beats B, C and D | **refuted** | 12 | {WRONG_SIDE} 1 of 3 |\n"
        "| C6 | A adds at most 60 % | **unresolved** | 9 | none of 1 |\n"
        "\n"
        "| Claim | Better | Worse | Means | Difference [95 % interval] | Interval |\n"
        "|---|---|---|---|---|---|\n"
        "| C1 | A | B | 13.500 vs 14.000 nats | -0.500 [-0.750, -0.250] | below 0 |\n"
        f"| C1 | A | C | 13.500 vs 13.250 nats | +0.250 [+0.125, +0.375] | {WRONG_SIDE} wholly above 0 |\n"
        "| C1 | A | D | 13.500 vs 13.250 nats | +0.250 [+0.000, +0.500] | contains 0 |\n"
        "| C6 | A | B | 1.500 vs 1.000 ms | overhead +50.0 % [+25.0, +60.0] | contains +60 % |\n"
    )


@pytest.mark.parametrize(
    ("claims", "comparisons", "message"),
    [
        (CLAIMS.iloc[:0], COMPARISONS, "claims table is empty"),
        # A comparison of no claim beside complete claims, and a claim without comparisons.
        (
            CLAIMS,
            pd.concat([COMPARISONS, COMPARISONS.iloc[[0]].assign(id="C9")]),
            "comparisons ['C9'] have no claim, or a claim has no comparison",
        ),
        (CLAIMS, COMPARISONS.iloc[:3], "comparisons [] have no claim, or a claim has no comparison"),
    ],
)
def test_markdown_refuses_frames_that_do_not_match(claims, comparisons, message):
    with pytest.raises(ValueError) as err:
        claims_markdown(claims, comparisons, "paper map")
    assert str(err.value) == message


def test_latex_is_the_documented_table():
    assert claims_latex(CLAIMS, "held-out plans: a_1, b & c") == (
        "\\begin{table}[t]\n"
        "\\centering\n"
        "\\caption{The paper's claims on the held-out plans: a\\_1, b \\& c: paired bootstrap 95\\,\\% "
        "intervals; fewer than 10 paired episodes is unresolved.}\n"
        "\\begin{tabular}{llcp{0.55\\linewidth}}\n"
        "\\toprule\n"
        "Claim & Verdict & Episodes & Interval(s) \\\\\n"
        "\\midrule\n"
        "C1 & refuted & 12 & A - B: -0.500 [-0.750, -0.250]; x\\_y \\\\\n"
        "C6 & unresolved & 9 & overhead +50.0 \\% [+25.0, +60.0] \\\\\n"
        "\\bottomrule\n"
        "\\end{tabular}\n"
        "\\end{table}\n"
    )
    one = claims_latex(CLAIMS.iloc[[1]], "paper map")
    assert one.count(" \\\\\n") == 2 and "C6 & unresolved & 9 &" in one
    with pytest.raises(ValueError) as err:
        claims_latex(CLAIMS.iloc[:0], "paper map")
    assert str(err.value) == "claims table is empty"


def _c7_results(vbll_cf_shift: float, E: int = 20) -> dict[str, pd.DataFrame]:
    """Track-rule is the best fixed row; VBLL-CF-rule sits `vbll_cf_shift` nats from it; the oracle 1 nat
    below it on the first 12 seeds only."""
    rng = np.random.default_rng(5)
    base = 14.0 + rng.normal(0.0, 0.3, E)
    noise = lambda: rng.normal(0.0, 0.05, E)  # noqa: E731
    out = {
        "Track-rule": _episodes(base),
        "Reacq-rule": _episodes(base + 0.5 + noise()),
        "Explore-rule": _episodes(base + 0.8 + noise()),
        "VBLL-rule": _episodes(base + 0.6 + noise()),
        "VBLL-CF-rule (ours)": _episodes(base + vbll_cf_shift + noise()),
    }
    out["Oracle-rule (ours)"] = _episodes(base[:12] - 1.0 + rng.normal(0.0, 0.05, 12))
    return out


def test_c7_compares_each_selecting_row_with_the_best_fixed_row():
    from components.reports.claims import selection_claims

    results = _c7_results(-0.5)
    c7 = selection_claims(results, ["VBLL-rule", "VBLL-CF-rule (ours)", "Absent-rule"])
    assert [c.id for c in c7] == ["C7a (ours)", "C7b (ours)"]
    # A row keeps its letter when an earlier one is missing (a partial run): no C7b here, VBLL-CF is C7c.
    later = selection_claims(results, ["VBLL-rule", "Absent-rule", "VBLL-CF-rule (ours)"])
    assert [(c.id, c.comparisons[0].better) for c in later] == [
        ("C7a (ours)", "VBLL-rule"),
        ("C7c (ours)", "VBLL-CF-rule (ours)"),
    ]
    assert [c.comparisons for c in c7] == [
        (Comparison("VBLL-rule", "Track-rule"),),
        (Comparison("VBLL-CF-rule (ours)", "Track-rule"),),
    ]
    decided, _ = decide_claims(list(c7), results, 500, 0)
    assert decided["verdict"].tolist() == ["refuted", "holds"]
    with pytest.raises(ValueError, match="fixed rule rows"):
        selection_claims({k: v for k, v in results.items() if k != "Reacq-rule"}, ["VBLL-rule"])


def test_the_oracle_gap_share_is_zero_at_the_best_fixed_row_and_one_at_the_oracle():
    from components.reports.claims import oracle_gap_markdown, oracle_gap_shares, selection_claims
    from components.reports.stats import gap_share_ci

    results = _c7_results(-0.5)
    c7 = selection_claims(results, ["VBLL-rule", "VBLL-CF-rule (ours)"])
    shares = oracle_gap_shares(results, c7, "Oracle-rule (ours)", 500, 0).set_index("id")
    assert (shares["n_paired"] == 12).all()
    assert shares.loc["C7b (ours)", "share"] == pytest.approx(0.5, abs=0.05)
    assert shares.loc["C7a (ours)", "share"] == pytest.approx(-0.6, abs=0.05)
    b = shares.loc["C7b (ours)"]
    assert b["ci_lo"] <= b["share"] <= b["ci_hi"] and b["ci_hi"] - b["ci_lo"] < 0.2
    assert "| C7b (ours) | VBLL-CF-rule (ours) | Track-rule | 12 |" in oracle_gap_markdown(
        shares.reset_index()
    )
    best, oracle = np.array([14.0, 15.0, 13.0]), np.array([13.0, 14.5, 12.0])
    rng = lambda: np.random.default_rng(0)  # noqa: E731
    assert gap_share_ci(best, best, oracle, 100, rng())[0] == 0.0
    assert gap_share_ci(best, oracle, oracle, 100, rng())[:3] == (1.0, 1.0, 1.0)
    assert np.isnan(gap_share_ci(best, oracle, best + 1.0, 100, rng())[0])  # no gap to capture
    none = shares.reset_index().assign(share=np.nan)
    assert "no gap to share" in oracle_gap_markdown(none)
    assert (
        len(
            oracle_gap_shares(
                {k: v for k, v in results.items() if "Oracle" not in k}, c7, "Oracle-rule (ours)", 10, 0
            )
        )
        == 0
    )


def test_claims_table_decides_every_claim_whose_rows_are_there_and_only_those():
    from components.reports.claims import ORACLE_SHARE, claims_table

    lambdas = (0.0, 0.1, 1.0, 3.0)  # the paper profile's sweep
    results = _c7_results(-0.5)
    results["Random-rule"] = results["Explore-rule"].assign(nll=lambda d: d["nll"] + 0.3)
    table, decided = claims_table(results, lambdas, 500, 0, "training plans")
    # VBLL-rule and every paper rule row are there, so C1 is decided beside C7; nothing learned is there.
    assert decided["id"].tolist() == ["C1", "C7a (ours)", "C7b (ours)"]
    assert decided["verdict"].tolist() == ["refuted", "refuted", "holds"]
    assert set(table.extras) == {"raw comparisons", ORACLE_SHARE}
    assert "| C7b (ours) | VBLL-CF-rule (ours) | Track-rule | 12 |" in table.extras[ORACLE_SHARE]
    assert table.csv == decided.to_csv(index=False) and "training plans" in table.markdown
    # Without the oracle there is no share; without a fixed row no C7 (and no C1, which needs it too).
    no_oracle = {k: v for k, v in results.items() if k != "Oracle-rule (ours)"}
    assert set(claims_table(no_oracle, lambdas, 500, 0, "x")[0].extras) == {"raw comparisons"}
    no_reacq = {k: v for k, v in results.items() if k != "Reacq-rule"}
    with pytest.raises(ValueError, match="empty"):
        claims_table(no_reacq, lambdas, 500, 0, "x")


def test_c7_takes_its_best_fixed_row_from_the_fixed_rows_it_is_given_and_says_so():
    from components.reports.claims import best_fixed, selection_claims

    results = _c7_results(-0.5)
    fixed = ("Reacq-rule", "Explore-rule")  # Track-rule left out: Reacq-rule is the best of these
    assert best_fixed(results, "VBLL-CF-rule (ours)", fixed) == "Reacq-rule"
    (c7,) = selection_claims(results, ["VBLL-CF-rule (ours)"], fixed)
    assert c7.comparisons == (Comparison("VBLL-CF-rule (ours)", "Reacq-rule"),)
    assert c7.statement == "VBLL-CF-rule (ours) beats the best fixed expert (Reacq-rule) under rule execution"


def test_oracle_gap_shares_are_seeded_and_name_their_rows():
    from components.reports.claims import oracle_gap_shares, selection_claims

    results = _c7_results(-0.5)
    c7 = selection_claims(results, ["VBLL-rule", "VBLL-CF-rule (ours)"])
    first = oracle_gap_shares(results, c7, "Oracle-rule (ours)", 300, 7)
    assert first.columns.tolist() == [
        *("id", "row", "best", "oracle", "n_paired"),
        *("share", "ci_lo", "ci_hi", "left_out"),
    ]
    assert (first["oracle"] == "Oracle-rule (ours)").all() and (first["best"] == "Track-rule").all()
    pd.testing.assert_frame_equal(first, oracle_gap_shares(results, c7, "Oracle-rule (ours)", 300, 7))
    other = oracle_gap_shares(results, c7, "Oracle-rule (ours)", 300, 8)
    assert not np.allclose(first[["ci_lo", "ci_hi"]], other[["ci_lo", "ci_hi"]])


def test_the_oracle_gap_markdown_is_the_documented_text():
    from components.reports.claims import oracle_gap_markdown

    def row(id_, name, n, share, lo, hi, out):
        return dict(
            id=id_, row=name, best="Track-rule", oracle="Oracle-rule (ours)", n_paired=n, share=share,
            ci_lo=lo, ci_hi=hi, left_out=out,
        )  # fmt: skip

    shares = pd.DataFrame(
        [
            row("C7a (ours)", "VBLL-rule", 20, -0.6, -0.912, -0.301, 0),
            row("C7b (ours)", "VBLL-CF-rule (ours)", 12, 0.444, -0.8, 1.204, 3),
            row("C7c (ours)", "Online-VBLL-rule (ours)", 20, np.nan, np.nan, np.nan, 0),
        ]
    )
    assert oracle_gap_markdown(shares) == "\n".join(
        [
            "Share of the oracle gap each C7 row captures: mean(NLL(best fixed) - NLL(row)) / "
            "mean(NLL(best fixed) - NLL(Oracle-rule)) on the episodes all three share, with its bootstrap "
            "95 % interval (1: as good as the oracle; 0: as the best fixed row; negative: worse).",
            "",
            "| Claim | Row | Best fixed | Paired with the oracle | Share of the oracle gap [95 %] |",
            "|---|---|---|:---:|---:|",
            "| C7a (ours) | VBLL-rule | Track-rule | 20 | -0.60 [-0.91, -0.30] |",
            "| C7b (ours) | VBLL-CF-rule (ours) | Track-rule | 12 | +0.44 [-0.80, +1.20] (3 resamples "
            "without a positive gap left out) |",
            "| C7c (ours) | Online-VBLL-rule (ours) | Track-rule | 20 | - (the oracle does not beat the best "
            "fixed row on these episodes: no gap to share) |",
        ]
    )


def test_claims_table_is_seeded_and_renders_every_part_of_the_claims():
    from components.reports.claims import ORACLE_SHARE, claims_latex, claims_table

    lambdas = (0.0, 0.1, 1.0, 3.0)
    results = _c7_results(-0.3)
    results["Random-rule"] = results["Explore-rule"].assign(nll=lambda d: d["nll"] + 0.3)
    table, decided = claims_table(results, lambdas, 300, 3, "training plans")
    again, _ = claims_table(results, lambdas, 300, 3, "training plans")
    assert again == table
    other, _ = claims_table(results, lambdas, 300, 4, "training plans")
    assert other.csv != table.csv and other.extras[ORACLE_SHARE] != table.extras[ORACLE_SHARE]
    assert table.name == "claims" and table.latex == claims_latex(decided, "training plans")
    raw = table.extras["raw comparisons"].splitlines()
    # No index column; a header, a rule and one line per comparison (C1's four, C7a's, C7b's).
    assert raw[0].startswith("| id ") and len(raw) == 2 + 6
    numbers = [x.strip() for x in next(r for r in raw if r.startswith("| C7b")).split("|")[5:10]]
    assert all(len(x.split(".")[1]) == 3 for x in numbers), numbers  # means, difference, interval


def test_claims_table_decides_a_claim_whose_rows_are_exactly_the_results():
    from components.reports.claims import claims_table

    lambdas = (0.0, 0.1, 1.0, 3.0)
    every = paper_claims(registry.table_i(), registry.table_ii(), registry.table_iii(lambdas))
    (c3,) = [c for c in every if c.id == "C3"]
    ((better, worse),) = [(x.better, x.worse) for x in c3.comparisons]
    rng = np.random.default_rng(2)
    base = 14.0 + rng.normal(0.0, 0.3, 12)
    results = {better: _episodes(base - 0.4), worse: _episodes(base + rng.normal(0.0, 0.05, 12))}
    _, decided = claims_table(results, lambdas, 300, 0, "x")
    assert decided["id"].tolist() == ["C3"] and decided["verdict"].tolist() == ["holds"]
