"""One record per report asset: how each table (and Fig. 1) is declared and presented, said once.

A `TableRecord` holds everything about a table that is not its numbers: the section title of the export
and the UI, the asset's description, the params it declares and its code-version prefix
(pipeline/assets/tables.py makes the asset and its checks from it), and the LaTeX caption, label and
first-column heading the renderers draw (components/reports/tables.py, inference_time.py). Which rows a
table has is its `TableLayout` (components/evaluation/registry.py); `RECORDS` is keyed by the same asset
name as the layouts.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BOOTSTRAP", "RECORDS", "TableRecord", "record"]

BOOTSTRAP = ("evaluation.bootstrap_samples", "evaluation.bootstrap_seed")
"""The params of every paired-bootstrap interval (Table I's side table, the claims)."""
RULE_DIAGNOSTICS_PARAMS = (
    "evaluation.rule_diagnostics_episodes",
    "evaluation.rule_diagnostics_every",
    "evaluation.lam",
    "evaluation.seed",
    "evaluation.steps",
    "world",
    "horizons",
    "experts",
    "selectors.heldout_episodes",
)
"""What both rule_selector_diagnostics records read (the training plans' and the held-out plans')."""
ORACLE_DIAGNOSTICS_PARAMS = (
    *(x for x in RULE_DIAGNOSTICS_PARAMS if x != "evaluation.rule_diagnostics_episodes"),
    "evaluation.oracle_diagnostics_episodes",
    "evaluation.oracle_horizon",
)
"""What both oracle_state_diagnostics records read: the same probes, on Oracle-rule's episodes."""

ONLINE_CURVE_PARAMS = (
    "selectors.online.curve_episodes",
    "evaluation.lam",
    "world",
    "horizons",
    "experts",
    "evaluation.steps",
    "evaluation.seed",
    "evaluation.lockstep",
    *BOOTSTRAP,
)
"""What both online curves read: every round's heads evaluated with LCB on the same paired episodes."""


@dataclass(frozen=True)
class TableRecord:
    """How one report asset is declared and presented (module docstring)."""

    asset: str
    """The Dagster asset that renders it, e.g. 'table_i' (the `TableLayout.asset` of a paper table)."""
    title: str
    """Section title in the export and the UI, e.g. 'Table I: tracking performance'."""
    short: str
    """Its name in a few words, e.g. 'Table I': the UI titles each side table '<short>: <side table>'."""
    description: str
    """The asset's description in the UI; '{rows}' is replaced by the layout's row count."""
    params: tuple[str, ...]
    """The params paths the asset reads, besides its settings line's (`settings`)."""
    prefix: str
    """Code-version prefix (pipeline/versioning.py), bumped when the asset's output changes meaning."""
    group: str = "tables"
    """Dagster asset group."""
    kinds: tuple[str, ...] = ("markdown",)
    """Dagster kind tags."""
    settings: bool = False
    """The asset prints a settings line (episode counts, steps), so it also reads those params."""
    caption: str = ""
    """LaTeX caption of a paper table; '{E}' is replaced by the episode count(s)."""
    label: str = ""
    """LaTeX label, e.g. 'tab:main_results'."""
    row_header: str = "Method"
    """Heading of the first column (Markdown: what the UI and the export show)."""
    latex_row_header: str = ""
    """Heading of the first column in LaTeX, when it differs (Table III's '$\\lambda$')."""
    show_blocks: bool = False
    """Draw the layout's block titles as header rows (Table I)."""
    show_shares: bool = False
    """Show the selection shares of the rows that select (Table I)."""


_RECORDS = (
    TableRecord(
        "table_i",
        "Table I: tracking performance",
        "Table I",
        "Table I `tab:main_results`: all {rows} rows (the paper's methods and ours), mean +- std over the "
        "paired episodes, with the selection shares (ours) of every method that selects.",
        ("evaluation.paper_tables_csv", "evaluation.lam", "evaluation.oracle_horizon", *BOOTSTRAP),
        "tab7",
        settings=True,
        caption="Tracking performance over {E} episodes. \\textbf{{Best}} and \\underline{{second-best}} "
        "results marked within each category.",
        label="tab:main_results",
        show_blocks=True,
        show_shares=True,
    ),
    TableRecord(
        "table_ii",
        "Table II: selection strategy",
        "Table II",
        "Table II `tab:ablation_strategy`: Greedy (lambda = 0), UCB, TS and LCB on the same VBLL heads.",
        ("evaluation.paper_tables_csv", "evaluation.lam"),
        "tab5",
        settings=True,
        caption="Ablation on expert selection strategy.",
        label="tab:ablation_strategy",
        row_header="Selection Strategy",
    ),
    TableRecord(
        "table_iii",
        "Table III: sensitivity to lambda",
        "Table III",
        "Table III `tab:beta_sensitivity`: VBLL-LCB for every lambda of the sweep.",
        # Its rows carry their own lambdas, so its settings line does not print evaluation.lam.
        ("evaluation.paper_tables_csv", "evaluation.lambdas"),
        "tab4",
        settings=True,
        caption="Sensitivity to pessimism coefficient $\\lambda$ in LCB selection.",
        label="tab:beta_sensitivity",
        row_header="λ",
        latex_row_header="$\\lambda$",
    ),
    TableRecord(
        "table_iv",
        "Table IV: per-step inference time",
        "Table IV",
        "Table IV `tab:inference_time`: mean per-step inference time (the paper's figure) with the median "
        "and the 95th percentile, measured in the evaluations.",
        ("evaluation.paper_times_csv",),
        "tab2",
        label="tab:inference_time",
    ),
    TableRecord(
        "claims",
        "Claims C1-C6 and C7 (ours) on the training map",
        "Claims",
        "The paper's claims C1-C6 (DESIGN.md section 7) and ours, C7 (a learned selector beats the best "
        "fixed expert under rule execution, per selecting rule row, with the share of the oracle gap it "
        "captures), decided from paired bootstrap intervals of the paired evaluation episodes: holds, "
        "refuted or unresolved (always unresolved under 10 episodes).",
        # The claims address their rows by method, so of lambda they read Table III's sweep only.
        ("evaluation.lambdas", *BOOTSTRAP),
        "clm2",
    ),
    TableRecord(
        "table_i_heldout",
        "Table I on the held-out plans (ours)",
        "Table I held-out",
        "Table I's layout on the held-out plans (ours: the paper evaluates on its training map only), with "
        "the oracle gap of Oracle-rule there.",
        ("evaluation.lam", "evaluation.oracle_horizon", *BOOTSTRAP),
        "tab3",
        group="heldout",
        settings=True,
    ),
    TableRecord(
        "claims_heldout",
        "Claims on the held-out plans (ours)",
        "Claims held-out",
        "The claims that Table I decides (C1, C2, C3, C6, and C7 of ours, with the share of the oracle gap "
        "each C7 row captures), on the held-out plans.",
        ("evaluation.lambdas", *BOOTSTRAP),
        "clm3",
        group="heldout",
    ),
    TableRecord(
        "world_fidelity",
        "World fidelity: how the rule-based rows behave (ours)",
        "World fidelity",
        "Per rule-based row (issue 21): path length, moved and standstill shares, update share, targets ever "
        "detected, first-detection step and NLL with bootstrap 95 % intervals, beside MATT-Diff v1's own "
        "logged episodes and the paper's NLL (ours - paper with its interval); for the rows that switch "
        "experts, how often a switch ended a standstill. On the training map, and on the held-out plans when "
        "the profile has them.",
        ("evaluation.paper_tables_csv", "horizons.T_act", "world.variant", *BOOTSTRAP),
        "wfid2",
        settings=True,
        caption="World fidelity: behaviour of the rule-based rows.",
        label="tab:world_fidelity",
        row_header="Row",
    ),
    TableRecord(
        "selector_diagnostics",
        "Selector diagnostics (ours)",
        "Selector diagnostics",
        "Regret, accuracy, rank correlation and interval coverage of every selector, on held-out "
        "demonstration episodes and on Random-rule states of the paired evaluation episodes (ours).",
        # Besides these, the values its selector methods read (pipeline/assets/evaluations.py spec_params).
        (
            "world",
            "horizons",
            "experts",
            "evaluation.episodes",
            "evaluation.steps",
            "evaluation.seed",
            "evaluation.diagnostics_every",
            "selectors.heldout_episodes",
        ),
        "diag1",
        group="evaluation",
        kinds=("markdown", "png"),
    ),
    TableRecord(
        "policy_diagnostics",
        "Policy diagnostics: does the policy act like the expert it is told to imitate? (ours)",
        "Policy diagnostics",
        "Conditioning fidelity of the diffusion policy (issue 22, ours): on held-out demonstration states, "
        "the action error of the policy told to imitate each expert against each recording expert, the "
        "separation score and hit share with episode-bootstrap intervals, MATT-Diff's unconditioned error "
        "beside it; per expert the closed-loop imitation gap NLL(DDPM-k) - NLL(k-rule) with its paired "
        "interval and both rows' behaviour, on the training map and the held-out plans.",
        (
            "selectors.heldout_episodes",
            "evaluation.policy_diagnostics_every",
            "evaluation.policy_diagnostics_samples",
            "evaluation.seed",
            "models.diffusion.sampler",
            "models.diffusion.ddim_steps",
            "models.train.steps",
            "horizons.T_act",
            *BOOTSTRAP,
        ),
        "pdiag3",
        group="evaluation",
    ),
    TableRecord(
        "rule_selector_diagnostics",
        "Rule-execution selectors on the states they visit (ours)",
        "Rule-execution selectors",
        "Why rule-execution selectors fail (issue 23, ours): every selecting rule row drives its own paired "
        "evaluation episodes and every few decisions each expert planner is branched from the reached state; "
        "regret and accuracy per row, by third of the episode, the (best, chosen) confusion, and how far the "
        "visited states lie from the demonstrations each head was fitted on.",
        RULE_DIAGNOSTICS_PARAMS,
        "rdiag3",
        group="evaluation",
    ),
    TableRecord(
        "rule_selector_diagnostics_heldout",
        "Rule-execution selectors on the states they visit, held-out plans (ours)",
        "Rule-execution selectors held-out",
        "rule_selector_diagnostics on the held-out plans (issue 23, ours): every selecting rule row drives "
        "its own paired held-out episodes, probed the same way; how far those states lie from the training "
        "plans' demonstrations is the shift a held-out plan adds.",
        RULE_DIAGNOSTICS_PARAMS,
        "rdiagh3",
        group="heldout",
    ),
    TableRecord(
        "oracle_state_diagnostics",
        "Rule-execution selectors on Oracle-rule's states (ours)",
        "Rule-execution selectors on Oracle-rule's states",
        "Would the selectors choose well where a better policy goes (issue 23, ours)? Oracle-rule drives its "
        "own paired evaluation episodes; at every few decisions each expert planner is branched from the "
        "reached state and every selecting rule row's choice there is scored, without acting: regret and "
        "accuracy per row beside the oracle's own, the confusion and the feature shift.",
        ORACLE_DIAGNOSTICS_PARAMS,
        "odiag3",
        group="evaluation",
    ),
    TableRecord(
        "oracle_state_diagnostics_heldout",
        "Rule-execution selectors on Oracle-rule's states, held-out plans (ours)",
        "Rule-execution selectors on Oracle-rule's states held-out",
        "oracle_state_diagnostics on the held-out plans (issue 23, ours): Oracle-rule's paired held-out "
        "episodes, probed the same way.",
        ORACLE_DIAGNOSTICS_PARAMS,
        "odiagh3",
        group="heldout",
    ),
    TableRecord(
        "online_vbll_curve",
        "Online VBLL under rule execution: NLL against deployment rounds (ours)",
        "Online VBLL",
        "Online VBLL's learning curve (issue 23, ours): the heads after each deployment round of "
        "`selectors.online`, evaluated with LCB on the same first paired evaluation episodes, their NLL and "
        "paired difference from round 0 (the offline heads) with a bootstrap interval, beside the NLL of "
        "each round's deployment episodes.",
        ONLINE_CURVE_PARAMS,
        "onl2",
        group="selectors",
        kinds=("markdown", "png"),
    ),
    TableRecord(
        "online_vbll_cf_curve",
        "Online VBLL-CF under rule execution: NLL against deployment rounds (ours)",
        "Online VBLL-CF",
        "Online VBLL-CF's learning curve (issue 23, ours): online VBLL started from VBLL-CF's heads "
        "(counterfactual labels), each learning decision's feedback over the window those heads were "
        "fitted on, its expert held for that window; the heads after each deployment round evaluated with "
        "LCB on the same first paired evaluation episodes, their NLL and paired difference from round 0 "
        "(VBLL-CF-rule's heads) with a bootstrap interval.",
        ONLINE_CURVE_PARAMS,
        "onlcf2",
        group="selectors",
        kinds=("markdown", "png"),
    ),
    TableRecord(
        "figure_1",
        "Fig. 1: trajectories of one paired episode",
        "Fig. 1",
        "Fig. 1 `fig:trajectory`: MATT-Diff, VBLL-rule and VBLL trajectories of one paired episode.",
        ("evaluation.figure_episode",),
        "fig1",
        kinds=("png",),
        label="fig:trajectory",
    ),
)

RECORDS: dict[str, TableRecord] = {r.asset: r for r in _RECORDS}
"""Every report asset's record by asset name."""


def record(asset: str) -> TableRecord:
    """The record of `asset`.

    Raises:
        KeyError: naming the assets that have a record.
    """
    if asset not in RECORDS:
        raise KeyError(f"no table record for {asset!r}; have {sorted(RECORDS)}")
    return RECORDS[asset]
