"""Closed-loop evaluation parameters (paper section V; DESIGN.md section 7)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from params.base import Section


class EvaluationParams(Section):
    """The paired protocol: every method runs the same episode seeds."""

    episodes: int = Field(5, ge=1)
    """Episodes per learned method (the diffusion policy acts) [P]."""
    rule_episodes: int = Field(5, ge=1)
    """Episodes per rule-based method other than Oracle-rule (the selected expert's planner acts; 3-5 CPU
    seconds per 1000-step episode on the paper map), so that the rule-based claim (C1) can get more paired
    episodes than the learned rows; the paired protocol makes episode i the same world for every method,
    so comparisons pair the common episodes [R]."""
    oracle_episodes: int = Field(5, ge=1)
    """Episodes of Oracle-rule (ours), which branches every expert at each decision: about 20 rule-based
    episodes' cost each (61 s per 1000-step episode on the paper map) [R]."""
    steps: int = Field(1000, ge=1)
    """Steps per episode [P]."""
    seed: int = Field(1000, ge=0)
    """Root of the episode seeds (map, spawns, motion noise) shared by every method [R]."""
    lockstep: int = Field(20, ge=1)
    """Episodes of a method advanced together in one process, one batched decision call for all of them
    (ours); 1 = the per-episode loop. The episode and step tables are identical for every value; the timing
    columns (and Table IV) are then per episode, the batch's decision time shared equally [R]."""
    ablation_episodes: int = Field(0, ge=0)
    """Paired episodes per rule-based row of C1 in each world of the mechanism ablation (ours): a profile
    whose world turns on MATT-Diff v1 mechanisms (`world.variant`) re-runs Explore-, Reacq-, Track-, Random-
    and VBLL-rule with each mechanism switched off in turn (`mechanism_ablation`); 0 builds no ablation.
    Fewer than 10 leaves every verdict unresolved [R]."""
    lam: float = Field(1.0, ge=0.0)
    """Pessimism coefficient lambda of eq. (16) for every uncertainty-aware method [P]."""
    oracle_horizon: int = Field(20, ge=1)
    """Look-ahead H, steps, of the Oracle-rule row (ours): at each decision every expert is branched for H
    steps and the best is executed for T_act steps (DESIGN.md section 7) [R]."""
    diagnostics_every: int = Field(5, ge=1)
    """Decisions between counterfactual probes in selector_diagnostics' evaluation states (Random-rule
    episodes on the paired seeds; ours) [R]."""
    rule_diagnostics_episodes: int = Field(5, ge=1)
    """Paired episodes (the first ones of the paired seeds) each selecting rule row drives, probed, for
    rule_selector_diagnostics (ours) [R]."""
    oracle_diagnostics_episodes: int = Field(3, ge=1)
    """Paired episodes (the first ones) Oracle-rule drives, probed every rule_diagnostics_every decisions, for
    oracle_state_diagnostics (ours): every selecting rule row's choice on the oracle's states. Up to
    oracle_episodes they are eval_oracle_rule's own episodes, past it further paired seeds. Each costs an
    Oracle-rule episode and the probes [R]."""
    rule_diagnostics_every: int = Field(10, ge=1)
    """Decisions between the probes of rule_selector_diagnostics: each probe branches every expert for the
    long window, about (K x H) / (every x T_act) times the episode's own steps (ours) [R]."""
    policy_diagnostics_every: int = Field(10, ge=1)
    """Sample rows between the held-out demonstration states policy_diagnostics probes (ours) [R]."""
    policy_diagnostics_samples: int = Field(4, ge=1)
    """Action sequences policy_diagnostics draws per (state, condition) (ours) [R]."""
    lambdas: tuple[float, ...] = (0.0, 0.1, 1.0, 3.0)
    """Table III sweep of lambda [P]."""
    bootstrap_samples: int = Field(2000, ge=100)
    """Paired-bootstrap resamples for the 95 % intervals [R]."""
    bootstrap_seed: int = Field(0, ge=0)
    """Seed of the paired bootstrap [R]."""
    figure_episode: int = Field(0, ge=0)
    """Episode drawn in Fig. 1 [R]."""
    paper_tables_csv: Path | None = Path("../shared/data/paper_tables.csv")
    """The paper's Tables I-III numbers shown beside ours (path from the project root); None skips [P]."""
    paper_times_csv: Path | None = Path("../shared/data/paper_inference_time.csv")
    """The paper's Table IV numbers, shown beside ours; None skips it [P]."""

    @model_validator(mode="after")
    def _non_negative(self) -> EvaluationParams:
        if any(lam < 0 for lam in self.lambdas):
            raise ValueError(f"evaluation.lambdas must be non-negative, got {self.lambdas}")
        if len(set(self.lambdas)) != len(self.lambdas):
            raise ValueError(f"evaluation.lambdas must not repeat a value, got {self.lambdas}")
        if 0.0 not in self.lambdas:
            raise ValueError("evaluation.lambdas must contain 0: Table II's Greedy row is the lambda = 0 run")
        # Fig. 1 draws learned and rule-based rows (not Oracle-rule): the episode must exist in both.
        if self.figure_episode >= min(self.episodes, self.rule_episodes):
            raise ValueError(
                f"evaluation.figure_episode ({self.figure_episode}) must be < episodes ({self.episodes}) "
                f"and < rule_episodes ({self.rule_episodes})"
            )
        return self
