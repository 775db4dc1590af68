"""Claims C1-C6 decided by code: verdicts on per-episode results whose answer is known by construction."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from components.evaluation import registry
from components.reports.claims import (
    WRONG_SIDE,
    Claim,
    Comparison,
    claims_markdown,
    decide_claims,
    paper_claims,
)
from components.reports.stats import MIN_PAIRED_EPISODES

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
    from components.reports.claims import claims_latex

    rng = np.random.default_rng(3)
    base = rng.uniform(10.0, 12.0, 12)
    results = {"VBLL": _episodes(np.zeros(12), base * 1.05), "MATT-Diff": _episodes(np.zeros(12), base)}
    c6 = _claims()["C6"]
    claims, _ = decide_claims([c6, ONE], {**results, **_pair(-0.3, 12)}, 500, 0)
    tex = claims_latex(claims, "paper map")
    assert tex.count("\\\\\n") == 1 + 2  # header and two claims
    assert "overhead +5.0 \\%" in tex and "\\toprule" in tex
