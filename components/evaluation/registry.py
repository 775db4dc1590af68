"""The method registry: every evaluated configuration of Tables I-III, what it executes and what it reads.

A `MethodSpec` says how a row of the paper's tables acts (rule-based expert or the diffusion policy),
how it chooses the expert k every T_act steps, and which trained models and parameters it depends on.
The pipeline makes one `eval_<key>` asset per spec from this list, so adding a row is one entry here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from components.experts.experts import EXPERT_NAMES
from params.evaluation import EvaluationParams

Execution = Literal["rule", "learned"]
Chooser = Literal["fixed", "random", "vbll", "moe", "mlp", "mc_dropout", "neuralcb", "implicit"]
Rule = Literal["greedy", "lcb", "ucb", "ts"]

# Selector models each chooser reads (asset names of the trained selectors).
SELECTOR_ASSETS: dict[str, str] = {
    "vbll": "vbll_heads",
    "moe": "moe_gate",
    "mlp": "mlp_regressor",
    "mc_dropout": "mc_dropout_regressor",
    "neuralcb": "neuralcb_regressor",
}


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
    lam: float | None = None
    """Pessimism coefficient lambda, when the rule uses one."""
    fixed_k: int | None = None
    """The expert of a fixed-expert method."""
    reads_lam: bool = False
    """True when `lam` comes from `evaluation.lam` (so editing lambda re-runs this method)."""

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z0-9_]+", self.key):
            raise ValueError(f"MethodSpec.key must be snake_case, got {self.key!r}")
        if self.chooser == "fixed" and self.fixed_k not in range(len(EXPERT_NAMES)):
            raise ValueError(f"{self.name}: a fixed chooser needs fixed_k in 0..{len(EXPERT_NAMES) - 1}")
        if self.rule in ("lcb", "ucb") and self.lam is None:
            raise ValueError(f"{self.name}: rule {self.rule!r} needs lam")
        if self.execution == "rule" and self.chooser == "implicit":
            raise ValueError(f"{self.name}: implicit selection exists only for the learned policy")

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
        return SELECTOR_ASSETS.get(self.chooser)


def lambda_key(lam: float) -> str:
    """Asset-safe form of a lambda value: 0.1 -> '0p1', 3.0 -> '3'."""
    text = f"{lam:g}"
    if not re.fullmatch(r"[0-9.]+", text):
        raise ValueError(f"lambda {lam!r} has no asset-safe form")
    return text.replace(".", "p")


def table_i(lam: float) -> list[MethodSpec]:
    """The 15 rows of Table I, in the paper's order."""
    return [
        MethodSpec("Track-rule", "track_rule", "rule", "fixed", fixed_k=2),
        MethodSpec("Reacq-rule", "reacq_rule", "rule", "fixed", fixed_k=1),
        MethodSpec("Explore-rule", "explore_rule", "rule", "fixed", fixed_k=0),
        MethodSpec("Random-rule", "random_rule", "rule", "random"),
        MethodSpec("VBLL-rule", "vbll_rule", "rule", "vbll", rule="lcb", lam=lam, reads_lam=True),
        MethodSpec("MATT-Diff", "mattdiff", "learned", "implicit"),
        MethodSpec("DDPM-Track", "ddpm_track", "learned", "fixed", fixed_k=2),
        MethodSpec("DDPM-Reacq", "ddpm_reacq", "learned", "fixed", fixed_k=1),
        MethodSpec("DDPM-Explore", "ddpm_explore", "learned", "fixed", fixed_k=0),
        MethodSpec("DDPM-Random", "ddpm_random", "learned", "random"),
        MethodSpec("DDPM-MoE Selection", "ddpm_moe", "learned", "moe", rule="greedy"),
        MethodSpec("DDPM-MLP Regression", "ddpm_mlp", "learned", "mlp", rule="greedy"),
        MethodSpec(
            "DDPM-MC Dropout", "ddpm_mc_dropout", "learned", "mc_dropout", rule="lcb", lam=lam, reads_lam=True
        ),
        MethodSpec(
            "DDPM-Neuralbandit",
            "ddpm_neuralbandit",
            "learned",
            "neuralcb",
            rule="lcb",
            lam=lam,
            reads_lam=True,
        ),
        MethodSpec("VBLL", "vbll", "learned", "vbll", rule="lcb", lam=lam, reads_lam=True),
    ]


def table_ii_extra(lam: float) -> list[MethodSpec]:
    """Table II rows not already evaluated elsewhere (Greedy is the lambda = 0 row, LCB is VBLL)."""
    return [
        MethodSpec("VBLL-UCB", "vbll_ucb", "learned", "vbll", rule="ucb", lam=lam, reads_lam=True),
        MethodSpec("VBLL-TS", "vbll_ts", "learned", "vbll", rule="ts"),
    ]


def table_iii(lambdas: tuple[float, ...]) -> list[MethodSpec]:
    """One VBLL-LCB evaluation per lambda of the Table III sweep (lambda = 0 is Greedy)."""
    return [
        MethodSpec(
            f"VBLL lambda={lam:g}",
            f"vbll_lam_{lambda_key(lam)}",
            "learned",
            "vbll",
            rule="greedy" if lam == 0 else "lcb",
            lam=lam,
        )
        for lam in lambdas
    ]


def all_methods(p: EvaluationParams) -> list[MethodSpec]:
    """Every configuration the profile evaluates; keys are unique."""
    if 0.0 not in p.lambdas:
        raise ValueError("evaluation.lambdas must contain 0: Table II's Greedy row is the lambda = 0 run")
    specs = table_i(p.lam) + table_ii_extra(p.lam) + table_iii(p.lambdas)
    keys = [s.key for s in specs]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise ValueError(f"duplicate method keys {dupes}; evaluation.lambdas must not repeat a value")
    return specs


def by_name(specs: list[MethodSpec]) -> dict[str, MethodSpec]:
    """Map row label -> spec."""
    return {s.name: s for s in specs}
