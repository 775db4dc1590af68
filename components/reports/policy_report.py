"""The `policy_diagnostics` table (ours): conditioning fidelity of the diffusion policy, rendered.

Three parts (components/evaluation/policy_fidelity.py computes the first two):

1. the action-error matrix M[i, j] of the expert-conditioned policy on held-out demonstration states,
   one row per recording expert i and one column per condition j, with each row's separation and
   MATT-Diff's (unconditioned) error beside it;
2. the overall separation and the hit share (closest condition = own expert) with episode-bootstrap
   intervals, against chance;
3. per expert k the closed-loop imitation gap NLL(DDPM-k) - NLL(k-rule) with its paired bootstrap interval,
   and the behaviour statistics of DDPM-k beside k-rule (components/reports/fidelity.py), on the training
   map and, when the profile has them, the held-out plans.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from components.evaluation.policy_fidelity import ActionErrors, diagonal_rows
from components.evaluation.rollout import MethodEvaluation
from components.reports.artifact import RenderedTable
from components.reports.fidelity import evaluation_episodes
from components.reports.figures import learning_curve_figure
from components.reports.markdown import markdown_image
from components.reports.stats import pair_episodes, paired_bootstrap_ci

__all__ = ["BEHAVIOUR_SHOWN", "curve_row", "imitation_gaps", "render_policy_diagnostics"]

BEHAVIOUR_SHOWN = {
    "path_px": ("Path (px)", 0),
    "moved_share": ("Moved", 2),
    "update_share": ("Update share", 4),
    "targets_detected_share": ("Targets detected", 2),
}
"""Behaviour statistics shown per row: column heading and decimals (fidelity.BEHAVIOUR's meaning)."""


def imitation_gaps(
    pairs: Mapping[str, tuple[MethodEvaluation, MethodEvaluation]], T_act: int, n_boot: int, seed: int
) -> pd.DataFrame:
    """Per expert: NLL(DDPM-k) - NLL(k-rule) on their shared paired seeds, and both rows' behaviour.

    Args:
        pairs: expert name -> (DDPM-k evaluation, k-rule evaluation) of one setting.
        T_act: executed steps per decision.
        n_boot: bootstrap resamples; seed: bootstrap seed (one generator per expert, from this seed).

    Returns:
        One row per expert: expert, learned, rule, n_paired, gap, gap_lo, gap_hi, and for each of
        BEHAVIOUR_SHOWN `<stat>_learned` and `<stat>_rule` (means over the paired episodes).
    """
    rows = []
    for expert, (learned, rule) in pairs.items():
        ours = {name: evaluation_episodes(ev, T_act) for name, ev in (("learned", learned), ("rule", rule))}
        nll = pair_episodes(ours, "nll")
        gap, lo, hi = paired_bootstrap_ci(
            nll["learned"].to_numpy(), nll["rule"].to_numpy(), n_boot, np.random.default_rng(seed)
        )
        row = {
            "expert": expert,
            "learned": learned.method,
            "rule": rule.method,
            "n_paired": len(nll),
            "nll_learned": float(nll["learned"].mean()),
            "nll_rule": float(nll["rule"].mean()),
            "gap": gap,
            "gap_lo": lo,
            "gap_hi": hi,
        }
        for stat in BEHAVIOUR_SHOWN:
            for side, frame in ours.items():
                paired = frame[frame["seed"].isin(nll.index)]
                row[f"{stat}_{side}"] = float(paired[stat].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def curve_row(step: int, errors: ActionErrors, scores: Mapping[str, float], K: int) -> dict[str, float]:
    """One point of the learning curve: the scores of the checkpoint after `step` optimizer steps and its
    mean diagonal error (the policy told the recording expert, averaged over the K rows)."""
    keys = ("separation", "separation_lo", "separation_hi", "hit_share", "chance")
    diag = float(np.nanmean(np.diag(errors.matrix(K))))
    return {"step": int(step), **{k: scores[k] for k in keys}, "diag_error": diag}


def _curve_markdown(curve: pd.DataFrame) -> str:
    lines = [
        "| Optimizer steps | Separation [95 %] | Hit share | Diagonal error |",
        "|---:|---:|---:|---:|",
    ]
    for _, r in curve.sort_values("step").iterrows():
        lines.append(
            f"| {int(r['step'])} | {r['separation']:+.4f} "
            f"[{r['separation_lo']:+.4f}, {r['separation_hi']:+.4f}] "
            f"| {r['hit_share']:.3f} | {r['diag_error']:.4f} |"
        )
    return "\n".join(lines)


def _fmt(x: float, digits: int) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _matrix_markdown(
    conditioned: ActionErrors, unconditioned: ActionErrors | None, experts: tuple[str, ...]
) -> tuple[str, pd.DataFrame]:
    K = len(experts)
    M = conditioned.matrix(K)
    sep = diagonal_rows(M)
    frame = pd.DataFrame(M, columns=[f"condition {e}" for e in experts])
    frame.insert(0, "states of", list(experts))
    frame["states"] = [int((conditioned.expert == i).sum()) for i in range(K)]
    frame["row separation"] = sep
    if unconditioned is not None:
        frame["MATT-Diff (no condition)"] = unconditioned.matrix(K)[:, 0]
    heads = ["States of"] + [f"told {e}" for e in experts] + ["States", "Row separation ↑"]
    heads += ["MATT-Diff"] if unconditioned is not None else []
    lines = ["| " + " | ".join(heads) + " |", "|---|" + "---:|" * (len(heads) - 1)]
    for i, e in enumerate(experts):
        cells = [f"**{M[i, j]:.4f}**" if j == i else f"{M[i, j]:.4f}" for j in range(K)]
        cells += [str(frame["states"].iloc[i]), f"{sep[i]:+.4f}"]
        if unconditioned is not None:
            cells.append(f"{frame['MATT-Diff (no condition)'].iloc[i]:.4f}")
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    return "\n".join(lines), frame


def _gaps_markdown(gaps: pd.DataFrame) -> str:
    heads = ["Expert", "Rows", "Paired", "NLL learned", "NLL rule", "Gap learned - rule [95 %]"]
    for label, _ in BEHAVIOUR_SHOWN.values():
        heads.append(f"{label}: learned / rule")
    lines = ["| " + " | ".join(heads) + " |", "|---|---|" + "---:|" * (len(heads) - 2)]
    for _, r in gaps.iterrows():
        cells = [
            r["expert"],
            f"{r['learned']} vs {r['rule']}",
            str(int(r["n_paired"])),
            f"{r['nll_learned']:.3f}",
            f"{r['nll_rule']:.3f}",
            f"{r['gap']:+.3f} [{r['gap_lo']:+.3f}, {r['gap_hi']:+.3f}]",
        ]
        for stat, (_, digits) in BEHAVIOUR_SHOWN.items():
            cells.append(f"{_fmt(r[f'{stat}_learned'], digits)} / {_fmt(r[f'{stat}_rule'], digits)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _spread(gaps: pd.DataFrame) -> str:
    """Whether the learned rows keep their rule rows' order, and the two spreads."""
    learned = gaps.set_index("expert")["nll_learned"]
    rule = gaps.set_index("expert")["nll_rule"]
    same = list(learned.sort_values().index) == list(rule.sort_values().index)
    return (
        f"Order of the learned rows by NLL: {', '.join(learned.sort_values().index)}; of the rule rows: "
        f"{', '.join(rule.sort_values().index)} ({'the same' if same else 'not the same'}). Spread "
        f"(max - min mean NLL): learned {learned.max() - learned.min():.3f}, "
        f"rule {rule.max() - rule.min():.3f} nats."
    )


def _counterfactual_markdown(
    M: np.ndarray, c: Mapping[str, float], exact: Mapping[str, float], experts: tuple[str, ...]
) -> str:
    heads = ["Actions of"] + [f"told {e}" for e in experts]
    lines = ["| " + " | ".join(heads) + " |", "|---|" + "---:|" * len(experts)]
    for i, e in enumerate(experts):
        cells = [f"**{M[i, j]:.4f}**" if j == i else f"{M[i, j]:.4f}" for j in range(len(experts))]
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    return "\n\n".join(
        [
            "Counterfactual fidelity (ours): at the branched states of the held-out demonstration episodes "
            "every expert's own first actions from that state are known (its branch), so the policy told j "
            "is compared with each expert i's actions at the same state: rows i, columns j, mean squared "
            "difference of the first T_act actions in the [-1, 1] scaling. The state cannot tell the policy "
            "whose actions to expect: a policy that ignores its condition scores 0.",
            "\n".join(lines),
            f"Counterfactual separation: **{c['separation']:+.4f}** [{c['separation_lo']:+.4f}, "
            f"{c['separation_hi']:+.4f}] (episode bootstrap 95 %). Hit share (told i comes closest to i's "
            f"actions): **{c['hit_share']:.3f}** [{c['hit_share_lo']:.3f}, {c['hit_share_hi']:.3f}], chance "
            f"{c['chance']:.3f}. {c['states']} states of {c['episodes']} episodes. An exact imitator "
            f"(told j, it takes j's own actions) would score {exact['separation']:+.4f} "
            f"[{exact['separation_lo']:+.4f}, {exact['separation_hi']:+.4f}], hit share "
            f"{exact['hit_share']:.3f} (experts that act alike at a state leave nothing to separate there).",
        ]
    )


def render_policy_diagnostics(
    conditioned: ActionErrors,
    unconditioned: ActionErrors | None,
    scores: Mapping[str, float],
    gaps: Mapping[str, pd.DataFrame],
    experts: tuple[str, ...],
    settings: str,
    curve: pd.DataFrame | None = None,
    counterfactual: tuple[np.ndarray, Mapping[str, float], Mapping[str, float]] | None = None,
) -> RenderedTable:
    """The table of the module docstring.

    Args:
        conditioned: err(s, j) of the expert-conditioned checkpoint.
        unconditioned: err(s) of MATT-Diff's checkpoint, or None.
        scores: `policy_fidelity.separation` output.
        gaps: setting title -> `imitation_gaps` output.
        experts: expert names in index order.
        settings: the settings line (states, samples, sampler, episodes).
        curve: `curve_row` of every snapshot and the final checkpoint; drawn when it has two or more rows.
        counterfactual: (`counterfactual_matrix`, `counterfactual_separation`) of the conditioned checkpoint
            at the branched held-out states, and the separation of an exact imitator there
            (`exact_imitator_errors`), when the demonstrations hold counterfactual actions.
    """
    matrix, frame = _matrix_markdown(conditioned, unconditioned, experts)
    s = scores
    lines = [
        "Action error of the diffusion policy on held-out demonstration states (ours): rows are the expert "
        "that recorded the state, columns the expert the policy was told to imitate; mean squared "
        "difference of the first T_act actions in the policy's [-1, 1] action scaling (0 = the recorded "
        "actions). The diagonal should be the lowest of its row.",
        "",
        matrix,
        "",
        f"Separation (mean over rows of off-diagonal minus diagonal): **{s['separation']:+.4f}** "
        f"[{s['separation_lo']:+.4f}, {s['separation_hi']:+.4f}] (episode bootstrap 95 %; 0 = the condition "
        f"is ignored). Hit share (the closest condition is the recording expert): **{s['hit_share']:.3f}** "
        f"[{s['hit_share_lo']:.3f}, {s['hit_share_hi']:.3f}], chance {s['chance']:.3f}. "
        f"{s['states']} states of {s['episodes']} episodes.",
        "",
        settings,
    ]
    extras = {}
    if counterfactual is not None:
        extras["counterfactual fidelity"] = _counterfactual_markdown(*counterfactual, experts)
    for title, table in gaps.items():
        extras[f"imitation gap, {title}"] = "\n\n".join(
            [
                "Closed-loop imitation gap: NLL(DDPM-k) - NLL(k-rule) on the paired seeds both ran (nats, "
                "paired bootstrap 95 %), with each row's behaviour (means over those episodes; "
                "components/reports/fidelity.py).",
                _gaps_markdown(table),
                _spread(table),
            ]
        )
    if curve is not None and len(curve) >= 2:
        png = learning_curve_figure(curve)
        extras["learning curve"] = "\n\n".join(
            [
                "Conditioning fidelity along training: the same scores for the EMA weights kept after each "
                "of `models.train.snapshot_steps` optimizer steps and for the final checkpoint.",
                _curve_markdown(curve),
                markdown_image(
                    png,
                    "Learning curve of conditioning fidelity",
                    "Left: separation (off-diagonal minus diagonal action error) with its episode-bootstrap "
                    "95 % interval against optimizer steps, 0 dashed. Right: hit share with chance dashed, "
                    "and the mean diagonal action error (right axis).",
                ),
            ]
        )
    csv = frame.to_csv(index=False)
    latex = frame.to_latex(index=False, float_format="%.4f")
    return RenderedTable("policy_diagnostics", "\n".join(lines), csv, latex, extras)
