"""The lambda contract, written once for every pipeline test: what editing `evaluation.lam` must touch."""

LAMBDA_READERS = frozenset(
    {"eval_vbll", "eval_vbll_rule", "eval_vbll_ucb", "eval_ddpm_mc_dropout", "eval_ddpm_neuralbandit"}
)
"""Evaluations whose params slice holds evaluation.lam (every LCB/UCB method of Tables I-II)."""
LAMBDA_CODE_VERSION_CHANGED = LAMBDA_READERS | {"table_i", "table_ii", "claims"}
"""Assets whose code version changes: Tables I and II also print lambda in their caption; the claims
build their comparisons from the layouts, which carry lambda."""
LAMBDA_STALE = LAMBDA_CODE_VERSION_CHANGED | {"table_iv", "figure_1"}
"""Everything stale after the edit: Table IV and Fig. 1 read eval_vbll; Table III has fixed lambdas."""
