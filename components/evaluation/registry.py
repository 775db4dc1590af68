"""The method registry: every evaluated configuration of Tables I-IV, what it executes and what it reads.

A `MethodSpec` says how a row of the paper's tables acts (rule-based expert or the diffusion policy),
how it chooses the expert k every T_act steps, and which trained models and parameters it depends on.
A `TableLayout` says which specs a table shows, under which labels, in which blocks. The pipeline makes
one `eval_<key>` asset per spec of the layouts (`all_methods`), so adding a row is one entry here.

A spec says *which* profile values it reads (`reads_lam`: `evaluation.lam`; the oracle chooser:
`evaluation.oracle_horizon`), never the values themselves: the layouts take no lambda, and
`MethodSpec.bind` fills the values in at run time from the evaluation asset's params view.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Literal

from components.experts.experts import K
from components.selectors.registry import SELECTORS
from components.selectors.rules import Rule
from params.evaluation import EvaluationParams

Execution = Literal["rule", "learned"]
Chooser = Literal["fixed", "random", "vbll", "moe", "mlp", "mc_dropout", "neuralcb", "implicit", "oracle"]

SELECTOR_ASSETS: dict[str, str] = {name: s.asset for name, s in SELECTORS.items()}
"""The trained selector asset each selector chooser reads (from the selector table)."""
CF_SELECTOR_ASSETS: dict[str, str] = {"vbll": "vbll_cf_heads"}
"""Selectors fitted on counterfactual labels, every expert's reward at the same state (ours)."""
ONLINE_SELECTOR_ASSETS: dict[str, dict[str, str]] = {
    "demonstration": {"vbll": "online_vbll"},
    "counterfactual": {"vbll": "online_vbll_cf"},
}
"""Selectors that went on learning from deployment rounds under rule execution (ours), by the labels their
offline heads were fitted on: the asset holding the heads of every round, whose `selector` is the last round's
(components/evaluation/online.py)."""

OURS = " (ours)"
"""Suffix of the row label of every configuration that is ours, not the paper's."""


@dataclass(frozen=True)
class MethodSpec:
    """One evaluated configuration."""

    name: str
    """Row label as in the paper's tables, e.g. 'VBLL-rule'."""
    key: str
    """Identifier used in asset names, e.g. 'vbll_rule' -> asset `eval_vbll_rule`."""
    execution: Execution
    """'rule': the selected expert's planner acts; 'learned': the diffusion policy generates actions."""
    chooser: Chooser
    """How k is chosen every T_act steps; 'implicit' is MATT-Diff (no k at all)."""
    rule: Rule | None = None
    """Selection rule applied to the selector's scores (eq. 16-17 for 'lcb')."""
    fixed_lam: float | None = None
    """A lambda the method fixes itself (Table III's sweep: one evaluation per value)."""
    fixed_k: int | None = None
    """The expert of a fixed-expert method."""
    reads_lam: bool = False
    """The rule's lambda is the profile's `evaluation.lam` (so editing lambda re-runs this method)."""
    labels: Literal["demonstration", "counterfactual"] = "demonstration"
    """Reward labels the selector was fitted on: the paper's eq. (8) labels of the demonstrating expert, or
    every expert's counterfactual eq. (8) label at the same state (ours)."""
    learning: Literal["offline", "online"] = "offline"
    """'offline': the selector as fitted on the demonstrations (the paper's); 'online': its heads after the
    deployment rounds of `selectors.online` (ours, rule execution only)."""
    bound_lam: float | None = None
    """`evaluation.lam` once `bind` filled it in (None in the layouts; never set by hand)."""
    bound_horizon: int | None = None
    """`evaluation.oracle_horizon` once `bind` filled it in (None in the layouts; never set by hand)."""
    ours: bool = False
    """The configuration is ours, not the paper's: shown in the tables but never ranked, and in no claim.
    Its label ends in OURS, so a reader sees it too."""

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z0-9_]+", self.key):
            raise ValueError(f"MethodSpec.key must be snake_case, got {self.key!r}")
        if self.chooser == "fixed" and self.fixed_k not in range(K):
            raise ValueError(f"{self.name}: a fixed chooser needs fixed_k in 0..{K - 1}")
        if self.reads_lam and self.fixed_lam is not None:
            raise ValueError(f"{self.name}: lambda is either fixed by the method or read from evaluation.lam")
        if self.rule in ("lcb", "ucb") and self.fixed_lam is None and not self.reads_lam:
            raise ValueError(f"{self.name}: rule {self.rule!r} needs lam (fixed_lam, or reads_lam)")
        if self.execution == "rule" and self.chooser == "implicit":
            raise ValueError(f"{self.name}: implicit selection exists only for the learned policy")
        if self.chooser == "oracle" and self.execution != "rule":
            raise ValueError(f"{self.name}: the oracle branches the planners, so it needs rule execution")
        if self.labels == "counterfactual" and self.chooser not in CF_SELECTOR_ASSETS:
            raise ValueError(
                f"{self.name}: counterfactual labels exist for {sorted(CF_SELECTOR_ASSETS)} only"
            )
        if self.learning == "online" and (
            self.chooser not in ONLINE_SELECTOR_ASSETS[self.labels] or self.execution != "rule"
        ):
            raise ValueError(
                f"{self.name}: online learning exists for {sorted(ONLINE_SELECTOR_ASSETS[self.labels])} "
                f"({self.labels} labels) under rule execution"
            )
        if self.bound_lam is not None and not self.reads_lam:
            raise ValueError(f"{self.name}: bound_lam is set by bind, for a method that reads_lam")
        if self.bound_horizon is not None and not (self.reads_oracle_horizon and self.bound_horizon >= 1):
            raise ValueError(f"{self.name}: bound_horizon is set by bind: the oracle's horizon >= 1")
        if self.ours != self.name.endswith(OURS):
            raise ValueError(f"{self.name}: ours={self.ours}, but a label ends in {OURS!r} exactly when ours")

    @property
    def reads_oracle_horizon(self) -> bool:
        """The look-ahead H is the profile's `evaluation.oracle_horizon` (the 'oracle' chooser)."""
        return self.chooser == "oracle"

    @property
    def params_fields(self) -> tuple[str, ...]:
        """The `EvaluationParams` fields the spec reads: 'lam' where `reads_lam`, 'oracle_horizon' where
        `reads_oracle_horizon`. `bind` fills in exactly these, and the evaluation asset declares them."""
        fields = ("lam",) if self.reads_lam else ()
        return fields + (("oracle_horizon",) if self.reads_oracle_horizon else ())

    def bind(self, p: EvaluationParams) -> MethodSpec:
        """This spec with the profile values it reads (`params_fields`) filled in, reading nothing else of `p`
        (an asset passes its params view, which holds only what it declares). A spec that reads no field
        comes back equal to itself."""
        values = {f: getattr(p, f) for f in self.params_fields}
        return replace(self, bound_lam=values.get("lam"), bound_horizon=values.get("oracle_horizon"))

    @property
    def lam(self) -> float | None:
        """The rule's lambda: `fixed_lam`, or `evaluation.lam` once bound; None for a rule without one.

        Raises:
            ValueError: the spec reads `evaluation.lam` and was not bound (a decider would otherwise run
                its LCB rule without lambda).
        """
        if not self.reads_lam:
            return self.fixed_lam
        if self.bound_lam is None:
            raise ValueError(f"{self.name} reads evaluation.lam: bind the spec to the profile first (bind)")
        return self.bound_lam

    @property
    def horizon(self) -> int | None:
        """Look-ahead H, steps, of the 'oracle' chooser once bound; None for every other chooser.

        Raises:
            ValueError: the oracle's spec was not bound to `evaluation.oracle_horizon`.
        """
        if not self.reads_oracle_horizon:
            return None
        if self.bound_horizon is None:
            raise ValueError(
                f"{self.name} reads evaluation.oracle_horizon: bind the spec to the profile first (bind)"
            )
        return self.bound_horizon

    @property
    def asset_name(self) -> str:
        """The Dagster asset of this method's evaluation."""
        return f"eval_{self.key}"

    @property
    def uses_conditioned_policy(self) -> bool:
        """Reads the expert-conditioned checkpoint (to act, or for its frozen encoder features)."""
        return (self.execution == "learned" and self.chooser != "implicit") or self.chooser in SELECTOR_ASSETS

    @property
    def uses_mattdiff(self) -> bool:
        """Reads the unconditioned MATT-Diff checkpoint."""
        return self.chooser == "implicit"

    @property
    def selects(self) -> bool:
        """Chooses among the experts (random or learned), i.e. not a fixed expert and not MATT-Diff."""
        return self.chooser not in ("fixed", "implicit")

    @property
    def selector_asset(self) -> str | None:
        """The trained selector asset this method reads, if any."""
        if self.learning == "online":
            return ONLINE_SELECTOR_ASSETS[self.labels][self.chooser]
        if self.labels == "counterfactual":
            return CF_SELECTOR_ASSETS[self.chooser]
        return SELECTOR_ASSETS.get(self.chooser)

    @property
    def episodes_field(self) -> str:
        """The `EvaluationParams` field with this method's episode count."""
        if self.chooser == "oracle":
            return "oracle_episodes"
        return "rule_episodes" if self.execution == "rule" else "episodes"


EPISODE_COUNTS = {
    "episodes": "per learned method",
    "rule_episodes": "per rule-based method",
    "oracle_episodes": f"for Oracle-rule{OURS}",
}
"""`EvaluationParams` episode-count field -> the methods it counts, as a settings line names them."""


def episode_counts(specs: Iterable[MethodSpec], p: EvaluationParams) -> dict[str, int]:
    """Each method's paired-episode count by name (what its evaluation runs and its checks expect)."""
    return {s.name: int(getattr(p, s.episodes_field)) for s in specs}


def lambda_key(lam: float) -> str:
    """Asset-safe form of a lambda value: 0.1 -> '0p1', 3.0 -> '3'."""
    text = f"{lam:g}"
    if not re.fullmatch(r"[0-9.]+", text):
        raise ValueError(f"lambda {lam!r} has no asset-safe form")
    return text.replace(".", "p")


@dataclass(frozen=True)
class TableRow:
    """One row of one of the paper's tables."""

    label: str
    """The row's label in the paper, e.g. 'VBLL-Greedy' (often the method's own name)."""
    spec: MethodSpec
    """The evaluation the row shows; its results are keyed by `spec.name`."""


@dataclass(frozen=True)
class TableLayout:
    """Which evaluations a table shows, under which labels, in which blocks: the one declaration that the
    report renderer (components/reports/tables.py), the table assets, their checks and the tests read.

    Iterating a layout gives the specs of its rows in order, and `len` counts the rows.
    """

    name: str
    """Paper table number, 'I' to 'IV' (the key of data/paper_tables.csv's `table` column)."""
    asset: str
    """The Dagster asset that renders the table, e.g. 'table_i'."""
    blocks: tuple[tuple[str | None, tuple[TableRow, ...]], ...]
    """(block title, rows) in the paper's order; a title of None draws no block header."""

    def __post_init__(self) -> None:
        labels = [r.label for r in self.rows]
        dupes = sorted({x for x in labels if labels.count(x) > 1})
        if dupes or any(not rows for _, rows in self.blocks):
            raise ValueError(f"table {self.name}: empty block or repeated row labels {dupes}")

    @property
    def rows(self) -> tuple[TableRow, ...]:
        """Every row, block after block."""
        return tuple(r for _, rows in self.blocks for r in rows)

    @property
    def episode_fields(self) -> tuple[str, ...]:
        """The `EvaluationParams` episode-count fields its rows read, in `EPISODE_COUNTS` order."""
        used = {s.episodes_field for s in self}
        return tuple(f for f in EPISODE_COUNTS if f in used)

    def __iter__(self) -> Iterator[MethodSpec]:
        return (r.spec for r in self.rows)

    def __len__(self) -> int:
        return len(self.rows)


def _rows(*specs: MethodSpec) -> tuple[TableRow, ...]:
    """Rows labelled with their methods' own names."""
    return tuple(TableRow(s.name, s) for s in specs)


def _vbll_sweep(lam: float) -> MethodSpec:
    """The VBLL evaluation of Table III at a fixed lambda (lambda = 0 is Greedy, the others LCB)."""
    return MethodSpec(
        f"VBLL lambda={lam:g}",
        f"vbll_lam_{lambda_key(lam)}",
        "learned",
        "vbll",
        rule="greedy" if lam == 0 else "lcb",
        fixed_lam=lam,
    )


def table_i() -> TableLayout:
    """Table I `tab:main_results`: the 15 rows in the paper's three blocks and order."""
    return TableLayout(
        "I",
        "table_i",
        (
            (
                "Rule-based execution",
                _rows(
                    MethodSpec("Track-rule", "track_rule", "rule", "fixed", fixed_k=2),
                    MethodSpec("Reacq-rule", "reacq_rule", "rule", "fixed", fixed_k=1),
                    MethodSpec("Explore-rule", "explore_rule", "rule", "fixed", fixed_k=0),
                    MethodSpec("Random-rule", "random_rule", "rule", "random"),
                    MethodSpec("VBLL-rule", "vbll_rule", "rule", "vbll", rule="lcb", reads_lam=True),
                ),
            ),
            (
                "Learning-based execution: fixed & deterministic",
                _rows(
                    MethodSpec("MATT-Diff", "mattdiff", "learned", "implicit"),
                    MethodSpec("DDPM-Track", "ddpm_track", "learned", "fixed", fixed_k=2),
                    MethodSpec("DDPM-Reacq", "ddpm_reacq", "learned", "fixed", fixed_k=1),
                    MethodSpec("DDPM-Explore", "ddpm_explore", "learned", "fixed", fixed_k=0),
                    MethodSpec("DDPM-Random", "ddpm_random", "learned", "random"),
                    MethodSpec("DDPM-MoE Selection", "ddpm_moe", "learned", "moe", rule="greedy"),
                    MethodSpec("DDPM-MLP Regression", "ddpm_mlp", "learned", "mlp", rule="greedy"),
                ),
            ),
            (
                "Learning-based execution: uncertainty-aware",
                _rows(
                    MethodSpec(
                        "DDPM-MC Dropout",
                        "ddpm_mc_dropout",
                        "learned",
                        "mc_dropout",
                        rule="lcb",
                        reads_lam=True,
                    ),
                    MethodSpec(
                        "DDPM-Neuralbandit",
                        "ddpm_neuralbandit",
                        "learned",
                        "neuralcb",
                        rule="lcb",
                        reads_lam=True,
                    ),
                    MethodSpec("VBLL", "vbll", "learned", "vbll", rule="lcb", reads_lam=True),
                ),
            ),
        ),
    )


def oracle_rule() -> MethodSpec:
    """Oracle-rule (ours): branch every expert for `evaluation.oracle_horizon` steps at each decision, execute
    the best (`OracleDecider`); what choosing among the experts can gain under rule execution."""
    return MethodSpec(f"Oracle-rule{OURS}", "oracle_rule", "rule", "oracle", ours=True)


def vbll_cf() -> MethodSpec:
    """VBLL-CF (ours): VBLL with LCB on heads fitted on counterfactual labels (every head sees every
    labelled state), beside the paper's VBLL."""
    return MethodSpec(
        f"VBLL-CF{OURS}",
        "vbll_cf",
        "learned",
        "vbll",
        rule="lcb",
        reads_lam=True,
        labels="counterfactual",
        ours=True,
    )


def vbll_cf_rule() -> MethodSpec:
    """VBLL-CF-rule (ours): the VBLL-CF heads with LCB choosing among the expert planners (rule execution),
    beside the paper's VBLL-rule."""
    return MethodSpec(
        f"VBLL-CF-rule{OURS}",
        "vbll_cf_rule",
        "rule",
        "vbll",
        rule="lcb",
        reads_lam=True,
        labels="counterfactual",
        ours=True,
    )


def online_vbll_rule() -> MethodSpec:
    """Online-VBLL-rule (ours): VBLL-rule's heads after the deployment rounds of `selectors.online` (each
    head's posterior updated in closed form from the rewards of its own decisions), choosing with the
    paper's LCB (`evaluation.lam`) among the expert planners."""
    return MethodSpec(
        f"Online-VBLL-rule{OURS}",
        "online_vbll_rule",
        "rule",
        "vbll",
        rule="lcb",
        reads_lam=True,
        learning="online",
        ours=True,
    )


def online_vbll_cf_rule() -> MethodSpec:
    """Online-VBLL-CF-rule (ours): VBLL-CF-rule's heads after the deployment rounds of `selectors.online`,
    each decision's feedback the eq. (8) reward of the window the heads were fitted on
    (`selectors.counterfactual_label`), choosing with LCB (`evaluation.lam`) among the expert planners."""
    return MethodSpec(
        f"Online-VBLL-CF-rule{OURS}",
        "online_vbll_cf_rule",
        "rule",
        "vbll",
        rule="lcb",
        reads_lam=True,
        labels="counterfactual",
        learning="online",
        ours=True,
    )


def _with_ours(paper: TableLayout, extra: tuple[tuple[MethodSpec, ...], ...]) -> TableLayout:
    blocks = tuple(
        (title, rows + _rows(*more)) for (title, rows), more in zip(paper.blocks, extra, strict=True)
    )
    return TableLayout(paper.name, paper.asset, blocks)


def table_i_ours() -> TableLayout:
    """Table I with our rows (not the paper's) at the end of their blocks: Oracle-rule, VBLL-CF-rule,
    Online-VBLL-rule and Online-VBLL-CF-rule after the rule rows, VBLL-CF after VBLL. The table assets, checks
    and reports show this layout; the paper's own 15 rows are `table_i()`."""
    rule_rows = (oracle_rule(), vbll_cf_rule(), online_vbll_rule(), online_vbll_cf_rule())
    return _with_ours(table_i(), (rule_rows, (), (vbll_cf(),)))


def table_i_heldout() -> TableLayout:
    """Table I on the held-out plans: the paper's rows and the rule rows of ours, Oracle-rule, VBLL-CF-rule
    and both online rows (deployed on the training plans only), so the held-out claims C7 have their oracle
    gap too. VBLL-CF (learned execution, whose policy barely follows its condition) runs on the training map
    only."""
    rule_rows = (oracle_rule(), vbll_cf_rule(), online_vbll_rule(), online_vbll_cf_rule())
    return _with_ours(table_i(), (rule_rows, (), ()))


def selector_methods() -> list[MethodSpec]:
    """The learned-execution rows of Table I that choose with a trained selector (the paper's and VBLL-CF)."""
    return [s for s in [*table_i(), vbll_cf()] if s.selector_asset and s.execution == "learned"]


def table_ii() -> TableLayout:
    """Table II `tab:ablation_strategy`: Greedy is the lambda = 0 run of Table III, LCB is Table I's VBLL."""
    vbll = by_key(table_i())["vbll"]
    rows = (
        TableRow("VBLL-Greedy", _vbll_sweep(0.0)),
        TableRow(
            "VBLL-UCB",
            MethodSpec("VBLL-UCB", "vbll_ucb", "learned", "vbll", rule="ucb", reads_lam=True),
        ),
        TableRow("VBLL-TS", MethodSpec("VBLL-TS", "vbll_ts", "learned", "vbll", rule="ts")),
        TableRow("VBLL-LCB", vbll),
    )
    return TableLayout("II", "table_ii", ((None, rows),))


def table_iii(lambdas: tuple[float, ...]) -> TableLayout:
    """Table III `tab:beta_sensitivity`: one VBLL evaluation per lambda, labelled '0 (Greedy)', '0.1', ..."""
    rows = tuple(TableRow("0 (Greedy)" if lam == 0 else f"{lam:g}", _vbll_sweep(lam)) for lam in lambdas)
    return TableLayout("III", "table_iii", ((None, rows),))


def table_iv() -> TableLayout:
    """Table IV `tab:inference_time`: the per-step time of Explore-rule, MATT-Diff and VBLL."""
    by = by_key(table_i())
    return TableLayout("IV", "table_iv", ((None, _rows(by["explore_rule"], by["mattdiff"], by["vbll"])),))


def figure_1_methods() -> list[MethodSpec]:
    """Fig. 1 `fig:trajectory`: the methods whose trajectories are drawn, in the paper's order."""
    by = by_key(table_i())
    return [by["mattdiff"], by["vbll_rule"], by["vbll"]]


def world_fidelity() -> TableLayout:
    """The rows of the `world_fidelity` table (issue 21, ours): every rule-based row of Table I with ours
    (Oracle-rule), whose behaviour is set beside MATT-Diff v1's logs and the paper's NLL, then the learned
    VBLL, a row that switches experts, for the switch and standstill statistics."""
    rule = [r for r in table_i_ours().rows if r.spec.execution == "rule"]
    vbll = by_key(table_i())["vbll"]
    return TableLayout(
        "world fidelity",
        "world_fidelity",
        (("Rule-based execution", tuple(rule)), ("Learning-based execution", _rows(vbll))),
    )


def table_layouts(p: EvaluationParams) -> dict[str, TableLayout]:
    """Tables I-IV of the profile by asset name (only Table III's rows depend on it: `p.lambdas`)."""
    # Table II's Greedy row is Table III's lambda = 0 run: `EvaluationParams` refuses lambdas without 0.
    layouts = (table_i_ours(), table_ii(), table_iii(p.lambdas), table_iv())
    return {t.asset: t for t in layouts}


def all_methods(p: EvaluationParams) -> list[MethodSpec]:
    """Every configuration the profile evaluates, each once: the rows of every table."""
    specs: dict[str, MethodSpec] = {}
    for layout in table_layouts(p).values():
        for spec in layout:
            if specs.setdefault(spec.key, spec) != spec:
                raise ValueError(
                    f"two different methods share the key {spec.key!r}: {specs[spec.key]} and {spec}"
                )
    return list(specs.values())


def by_key(specs: Iterable[MethodSpec]) -> dict[str, MethodSpec]:
    """Map method key -> spec."""
    return {s.key: s for s in specs}


def by_name(specs: Iterable[MethodSpec]) -> dict[str, MethodSpec]:
    """Map row label -> spec."""
    return {s.name: s for s in specs}
