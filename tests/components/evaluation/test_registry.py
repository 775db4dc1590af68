"""The method registry: every row of Tables I-III, unique keys, and the lambda wiring (specs say that they
read lambda and the oracle horizon; `bind` fills the values in from the params, reading nothing else)."""

from typing import get_args

import pytest

from components.evaluation import registry
from components.evaluation.registry import (
    SELECTOR_ASSETS,
    MethodSpec,
    TableLayout,
    TableRow,
    all_methods,
    by_key,
    lambda_key,
    table_i,
    table_i_ours,
    table_ii,
    table_iii,
    table_iv,
    table_layouts,
)
from components.experts import EXPERT_NAMES, K
from components.selectors import rules
from components.selectors.registry import SELECTORS
from params.evaluation import EvaluationParams

PAPER_TABLE_I = [
    "Track-rule",
    "Reacq-rule",
    "Explore-rule",
    "Random-rule",
    "VBLL-rule",
    "MATT-Diff",
    "DDPM-Track",
    "DDPM-Reacq",
    "DDPM-Explore",
    "DDPM-Random",
    "DDPM-MoE Selection",
    "DDPM-MLP Regression",
    "DDPM-MC Dropout",
    "DDPM-Neuralbandit",
    "VBLL",
]


def test_table_i_has_the_papers_rows_in_order():
    assert [s.name for s in table_i()] == PAPER_TABLE_I


def test_every_method_once_with_table_ii_and_iii():
    specs = all_methods(EvaluationParams(lambdas=(0.0, 0.1, 1.0, 3.0)))
    keys = [s.key for s in specs]
    assert len(keys) == len(set(keys)) == 15 + 5 + 2 + 4  # Table I, ours, Table II's two, Table III's four
    assert {"eval_vbll_ucb", "eval_vbll_ts", "eval_vbll_lam_0", "eval_vbll_lam_0p1", "eval_vbll_lam_3"} <= {
        s.asset_name for s in specs
    }


def test_only_uncertainty_aware_rows_read_evaluation_lam():
    readers = {s.name for s in all_methods(EvaluationParams()) if s.reads_lam}
    assert readers == {
        "VBLL-rule",
        "DDPM-MC Dropout",
        "DDPM-Neuralbandit",
        "VBLL",
        "VBLL-UCB",
        "VBLL-CF (ours)",
        "VBLL-CF-rule (ours)",
        "Online-VBLL-rule (ours)",
        "Online-VBLL-CF-rule (ours)",
    }


def test_our_rows_are_marked_and_wired():
    p = EvaluationParams(lam=0.5, oracle_horizon=37)
    by_row = by_key(s.bind(p) for s in table_i_ours())
    oracle, cf, cf_rule = by_row["oracle_rule"], by_row["vbll_cf"], by_row["vbll_cf_rule"]
    online = by_row["online_vbll_rule"]
    assert [s.key for s in table_i_ours()] == [s.key for s in table_i()][:5] + [
        "oracle_rule",
        "vbll_cf_rule",
        "online_vbll_rule",
        "online_vbll_cf_rule",
    ] + [s.key for s in table_i()][5:] + ["vbll_cf"]
    assert online.ours and online.name == "Online-VBLL-rule (ours)" and online.learning == "online"
    assert (online.execution, online.chooser, online.rule, online.lam, online.selector_asset) == (
        "rule",
        "vbll",
        "lcb",
        0.5,
        "online_vbll",
    )
    online_cf = by_row["online_vbll_cf_rule"]
    assert online_cf.ours and online_cf.name == "Online-VBLL-CF-rule (ours)"
    assert (online_cf.labels, online_cf.learning, online_cf.execution, online_cf.lam) == (
        "counterfactual", "online", "rule", 0.5,
    )  # fmt: skip
    assert online_cf.selector_asset == "online_vbll_cf"  # its own learning state, not VBLL-CF's heads
    assert by_row["vbll_rule"].learning == "offline" and by_row["vbll_rule"].selector_asset == "vbll_heads"
    assert cf_rule.ours and cf_rule.name == "VBLL-CF-rule (ours)"
    assert (cf_rule.execution, cf_rule.chooser, cf_rule.rule, cf_rule.lam, cf_rule.selector_asset) == (
        "rule",
        "vbll",
        "lcb",
        0.5,
        "vbll_cf_heads",
    )
    # held out: the paper's rows and every rule row of ours (the oracle included), not VBLL-CF
    held = [s.key for s in registry.table_i_heldout()]
    assert (
        held
        == [s.key for s in table_i()][:5]
        + ["oracle_rule", "vbll_cf_rule", "online_vbll_rule", "online_vbll_cf_rule"]
        + [s.key for s in table_i()][5:]
    )
    assert oracle.ours and cf.ours and not by_row["vbll"].ours
    assert oracle.name == "Oracle-rule (ours)" and cf.name == "VBLL-CF (ours)"
    assert (oracle.execution, oracle.chooser, oracle.horizon, oracle.selector_asset) == (
        "rule",
        "oracle",
        37,
        None,
    )
    assert not oracle.uses_conditioned_policy
    assert (cf.chooser, cf.rule, cf.lam, cf.selector_asset) == ("vbll", "lcb", 0.5, "vbll_cf_heads")
    p = EvaluationParams(oracle_horizon=9)
    by = {s.key: s.bind(p) for s in all_methods(p)}
    assert by["oracle_rule"].horizon == 9 and by["vbll"].selector_asset == "vbll_heads"


def test_every_method_is_a_row_of_some_table():
    p = EvaluationParams(lambdas=(0.0, 0.1, 1.0, 3.0))
    rows = {s.key for layout in table_layouts(p).values() for s in layout}
    assert rows == {s.key for s in all_methods(p)}


def test_tables_share_evaluations_where_the_paper_does():
    """Table II's Greedy is Table III's lambda = 0 run, its LCB is Table I's VBLL, and Table IV's rows are
    Table I's evaluations: the same specs, so the same assets."""
    one, two, three, four = table_i(), table_ii(), table_iii((0.0, 3.0)), table_iv()
    labels = {r.label: r.spec for r in two.rows}
    assert labels["VBLL-LCB"] == by_key(one)["vbll"]
    assert labels["VBLL-Greedy"] == three.rows[0].spec and three.rows[0].label == "0 (Greedy)"
    assert [s.key for s in four] == ["explore_rule", "mattdiff", "vbll"]
    assert all(s == by_key(one)[s.key] for s in four)
    assert [s.key for s in registry.figure_1_methods()] == ["mattdiff", "vbll_rule", "vbll"]
    assert len(one) == 15 and [len(rows) for _, rows in one.blocks] == [5, 7, 3]


def test_a_layout_refuses_repeated_labels_and_empty_blocks():
    spec = MethodSpec("X", "x", "rule", "random")
    with pytest.raises(ValueError, match="repeated row labels"):
        TableLayout("II", "table_ii", ((None, (TableRow("a", spec), TableRow("a", spec))),))
    with pytest.raises(ValueError, match="empty block"):
        TableLayout("II", "table_ii", ((None, ()),))


def test_selector_choosers_and_assets_come_from_the_selector_table():
    choosers = set(get_args(registry.Chooser)) - {"fixed", "random", "implicit", "oracle"}
    assert choosers == set(SELECTORS)
    assert SELECTOR_ASSETS == {name: s.asset for name, s in SELECTORS.items()}
    assert registry.Rule is rules.Rule


def test_fixed_experts_range_over_k():
    assert K == len(EXPERT_NAMES)
    MethodSpec("x", "x", "rule", "fixed", fixed_k=K - 1)
    with pytest.raises(ValueError, match=f"0..{K - 1}"):
        MethodSpec("x", "x", "rule", "fixed", fixed_k=K)


def test_selecting_rows_are_every_row_but_fixed_experts_and_mattdiff():
    selecting = {s.name for s in table_i() if s.selects}
    assert selecting == set(PAPER_TABLE_I) - {
        "Track-rule",
        "Reacq-rule",
        "Explore-rule",
        "MATT-Diff",
        "DDPM-Track",
        "DDPM-Reacq",
        "DDPM-Explore",
    }


def test_table_iii_lambdas_are_fixed_per_row():
    specs = table_iii((0.0, 0.1, 3.0))
    assert [(s.rule, s.lam, s.reads_lam) for s in specs] == [
        ("greedy", 0.0, False),
        ("lcb", 0.1, False),
        ("lcb", 3.0, False),
    ]


def test_dependencies_follow_the_chooser():
    by = {s.name: s for s in all_methods(EvaluationParams())}
    assert by["Explore-rule"].selector_asset is None and not by["Explore-rule"].uses_conditioned_policy
    assert by["VBLL-rule"].uses_conditioned_policy and by["VBLL-rule"].selector_asset == "vbll_heads"
    assert by["MATT-Diff"].uses_mattdiff and not by["MATT-Diff"].uses_conditioned_policy
    assert by["DDPM-Random"].uses_conditioned_policy and by["DDPM-Random"].selector_asset is None


@pytest.mark.parametrize(("lam", "key"), [(0.0, "0"), (0.1, "0p1"), (3.0, "3"), (2.5, "2p5")])
def test_lambda_keys(lam, key):
    assert lambda_key(lam) == key


def test_bad_specs_are_refused():
    with pytest.raises(ValueError, match="fixed_k"):
        MethodSpec("x", "x", "rule", "fixed")
    with pytest.raises(ValueError, match="needs lam"):
        MethodSpec("x", "x", "learned", "vbll", rule="lcb")
    with pytest.raises(ValueError, match="snake_case"):
        MethodSpec("x", "Bad-Key", "rule", "random")
    with pytest.raises(ValueError, match="oracle"):
        MethodSpec("x", "x", "learned", "oracle")
    with pytest.raises(ValueError, match="either fixed"):
        MethodSpec("x", "x", "learned", "vbll", rule="lcb", fixed_lam=1.0, reads_lam=True)
    with pytest.raises(ValueError, match="bound_lam"):
        MethodSpec("x", "x", "learned", "vbll", rule="lcb", fixed_lam=1.0, bound_lam=2.0)
    with pytest.raises(ValueError, match="horizon >= 1"):
        MethodSpec("x", "x", "rule", "oracle", bound_horizon=0)
    with pytest.raises(ValueError, match="bound_horizon"):
        MethodSpec("x", "x", "rule", "random", bound_horizon=4)
    with pytest.raises(ValueError, match="counterfactual"):
        MethodSpec("x", "x", "learned", "mlp", rule="greedy", labels="counterfactual")
    # Ours is declared (`ours`), and its label says so too: neither without the other.
    with pytest.raises(ValueError, match="ours=False"):
        MethodSpec("x (ours)", "x", "rule", "random")
    with pytest.raises(ValueError, match="ours=True"):
        MethodSpec("x", "x", "rule", "random", ours=True)


def test_selector_methods_are_the_learned_rows_with_a_selector():
    from components.evaluation.registry import selector_methods

    names = [s.name for s in selector_methods()]
    assert names == [
        "DDPM-MoE Selection",
        "DDPM-MLP Regression",
        "DDPM-MC Dropout",
        "DDPM-Neuralbandit",
        "VBLL",
        "VBLL-CF (ours)",
    ]


def test_each_kind_of_method_reads_its_own_episode_count():
    p = EvaluationParams(episodes=20, rule_episodes=50, oracle_episodes=7)
    counts = registry.episode_counts(registry.all_methods(p), p)
    by = registry.by_key(registry.all_methods(p))
    assert counts[by["vbll"].name] == counts[by["mattdiff"].name] == 20
    assert counts[by["track_rule"].name] == counts[by["vbll_rule"].name] == 50
    assert counts[by["oracle_rule"].name] == 7
    layouts = registry.table_layouts(p)
    assert layouts["table_i"].episode_fields == ("episodes", "rule_episodes", "oracle_episodes")
    assert layouts["table_ii"].episode_fields == layouts["table_iii"].episode_fields == ("episodes",)
    assert set(registry.EPISODE_COUNTS) == {s.episodes_field for s in registry.all_methods(p)}


def test_fig_1_episode_must_exist_for_learned_and_rule_rows():
    with pytest.raises(ValueError, match="figure_episode .* rule_episodes"):
        EvaluationParams(episodes=20, rule_episodes=3, figure_episode=5)
    EvaluationParams(episodes=20, rule_episodes=50, oracle_episodes=1, figure_episode=5)


class _Recording:
    """An `EvaluationParams` stand-in that records which fields are read (as an asset's params view does)."""

    def __init__(self, p: EvaluationParams) -> None:
        self.p, self.read = p, set()

    def __getattr__(self, name):
        self.read.add(name)
        return getattr(self.p, name)


@pytest.mark.parametrize(
    ("key", "fields"),
    [("vbll", {"lam"}), ("vbll_ucb", {"lam"}), ("oracle_rule", {"oracle_horizon"}), ("vbll_lam_0p1", set())],
)
def test_bind_reads_exactly_the_fields_a_spec_declares(key, fields):
    p = EvaluationParams(lam=0.25, oracle_horizon=6)
    spec = by_key(all_methods(p))[key]
    view = _Recording(p)
    bound = spec.bind(view)
    assert view.read == fields == set(spec.params_fields)
    assert (bound.lam, bound.horizon) == {
        "vbll": (0.25, None),
        "vbll_ucb": (0.25, None),
        "oracle_rule": (None, 6),
        "vbll_lam_0p1": (0.1, None),
    }[key]


def test_a_spec_carries_no_profile_value_until_bound():
    """No layout takes lambda or the horizon: an unbound reader refuses to give them (a decider would run
    its LCB rule without lambda), and a spec that reads neither binds to itself."""
    by = by_key(all_methods(EvaluationParams()))
    with pytest.raises(ValueError, match="VBLL reads evaluation.lam"):
        _ = by["vbll"].lam
    with pytest.raises(ValueError, match=r"Oracle-rule \(ours\) reads evaluation.oracle_horizon"):
        _ = by["oracle_rule"].horizon
    assert by["explore_rule"].bind(EvaluationParams(lam=7.0)) == by["explore_rule"]
    assert by["vbll_lam_3"].bind(EvaluationParams(lam=7.0)).lam == 3.0
    assert by["vbll"].bind(EvaluationParams(lam=7.0)) != by["vbll"]
