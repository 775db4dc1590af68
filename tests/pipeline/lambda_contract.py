"""The lambda contract, written once for every pipeline test: what editing `evaluation.lam` must touch."""

LAMBDA_READERS = frozenset(
    {
        "eval_vbll",
        "eval_vbll_rule",
        "eval_vbll_ucb",
        "eval_ddpm_mc_dropout",
        "eval_ddpm_neuralbandit",
        "eval_vbll_cf",
        "eval_vbll_cf_rule",
        "eval_online_vbll_rule",
        "eval_online_vbll_cf_rule",
    }
)
"""Evaluations whose params slice holds evaluation.lam (every LCB/UCB method of Tables I-II, VBLL-CF and
VBLL-CF-rule, both online rows; not `online_vbll` nor `online_vbll_cf`, whose deployment rule has its own
weight)."""
LAMBDA_CODE_VERSION_CHANGED = LAMBDA_READERS | {
    "table_i",
    "table_ii",
    "selector_diagnostics",
    "online_vbll_curve",
    "online_vbll_cf_curve",
    "rule_selector_diagnostics",
    "oracle_state_diagnostics",
}
"""Assets whose code version changes: Tables I and II also print lambda in their settings line; the selector
diagnostics apply each selector's LCB rule, both online curves evaluate every round's heads with LCB, and
the visited-state and oracle-state diagnostics apply the selecting rule rows' LCB. No layout carries lambda,
so nothing else reads it."""
LAMBDA_STALE = LAMBDA_CODE_VERSION_CHANGED | {"table_iv", "figure_1", "claims", "world_fidelity"}
"""Everything stale after the edit: Table IV, Fig. 1, the claims and the world fidelity table read the lambda
readers' evaluations; Table III has fixed lambdas."""
