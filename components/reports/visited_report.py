"""The visited-state selector diagnostics as a table (ours, issue 23; components/evaluation/visited.py)."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from components.reports.artifact import RenderedTable


def _regret_markdown(regrets: pd.DataFrame, experts: Sequence[str]) -> str:
    head = (
        "| Row | Window (steps) | Decisions | Regret (nats) ↓ | Accuracy ↑ | Unique best / all tied | "
        "Regret untied ↓ | Accuracy unique ↑ | Regret early / middle / late | "
        + " | ".join(f"{n}: chosen / best" for n in experts)
        + " |"
    )
    lines = [head, "|---|" + "---:|" * (8 + len(experts))]
    for _, r in regrets.iterrows():
        thirds = " / ".join(f"{r[f'regret_{p}']:.3f}" for p in ("early", "middle", "late"))
        shares = " | ".join(f"{r[f'chose_{n}']:.2f} / {r[f'best_{n}']:.2f}" for n in experts)
        lines.append(
            f"| {r['method']} | {int(r['window'])} | {int(r['decisions'])} | {r['regret']:.3f} | "
            f"{r['accuracy']:.3f} | {r['unique_best']:.2f} / {r['all_tied']:.2f} | "
            f"{r['regret_untied']:.3f} | {r['accuracy_unique']:.3f} | {thirds} | {shares} |"
        )
    return "\n".join(lines)


def _confusion_markdown(conf: pd.DataFrame, experts: Sequence[str]) -> str:
    head = "| Row | Best expert | " + " | ".join(f"chose {n}" for n in experts) + " | regret carried (nats) |"
    lines = [head, "|---|---|" + "---:|" * (len(experts) + 1)]
    for (method, best), block in conf.groupby(["method", "best"], sort=False):
        counts = block.set_index("chosen")["count"]
        carried = block["regret_sum"].sum()
        cells = " | ".join(str(int(counts.get(c, 0))) for c in range(len(experts)))
        lines.append(f"| {method} | {experts[int(best)]} | {cells} | {carried:.2f} |")
    return "\n".join(lines)


def _shift_markdown(shift: pd.DataFrame) -> str:
    lines = [
        "| Row | Head | Nearest training state, visited (median) | held-out demonstrations (median) | "
        "ratio | Epistemic std ratio |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for _, r in shift.iterrows():
        lines.append(
            f"| {r['method']} | {r['expert']} | {r['visited_distance']:.2f} | {r['heldout_distance']:.2f} | "
            f"{r['distance_ratio']:.2f} | {r['std_ratio']:.2f} |"
        )
    return "\n".join(lines)


VISITED_INTRO = (
    "Selecting rule rows scored on the states they visit themselves (ours): at every probed decision of the "
    "row's own paired evaluation episodes every expert planner is branched from the reached state, giving "
    "each expert's counterfactual eq. (8) reward."
)
"""What `rule_selector_diagnostics` probes."""
ORACLE_STATES_INTRO = (
    "Selecting rule rows scored on the states Oracle-rule (ours) visits (ours): Oracle-rule drives its own "
    "paired evaluation episodes, and at every probed decision every expert planner is branched from the "
    "reached state, giving each expert's counterfactual eq. (8) reward, while each row chooses from its "
    "scores at that state without acting; the Oracle-rule row is the oracle's own choice (regret 0 over its "
    "look-ahead window)."
)
"""What `oracle_state_diagnostics` probes."""


def render_visited(
    regrets: pd.DataFrame,
    conf: pd.DataFrame,
    shift: pd.DataFrame,
    experts: Sequence[str],
    long_window: int,
    settings: str,
    intro: str = VISITED_INTRO,
    name: str = "rule_selector_diagnostics",
) -> RenderedTable:
    """Regret per row and window, the (best, chosen) confusion on the long window, and the feature shift.

    Args:
        intro: the paragraph that says whose states were probed (`VISITED_INTRO`, `ORACLE_STATES_INTRO`).
        name: the table's name (its asset, without the held-out suffix).
    """
    lines = [
        intro + " Regret = best reward - the chosen expert's (0 is perfect), accuracy = share of decisions "
        "that chose a best expert. 'Unique best / all tied': the share of states with one best expert, and "
        "with every expert's reward equal (no choice changes the window's NLL: no expert detects a target in "
        "it). 'Regret untied': the regret over the states where not every expert ties; 'accuracy unique': "
        "the share choosing the best where exactly one expert is best (the plain accuracy counts every tie "
        "as correct). 'chosen / best': the share of decisions choosing each expert and the share of states "
        "where it was the best (ties to the lowest k, explore).",
        "",
        _regret_markdown(regrets, experts),
        "",
        settings,
    ]
    extras = {
        "confusion": "\n\n".join(
            [
                f"Which expert was best (window {long_window} steps; ties to the lowest k, explore) against "
                "which one the row chose, counts of probed decisions; the last column is the regret those "
                "decisions carry.",
                _confusion_markdown(conf, experts),
            ]
        ),
        "feature shift": "\n\n".join(
            [
                "How far the visited states lie from the demonstrations each head was fitted on, in the "
                "row's own standardized feature units: median distance to the nearest training state of "
                "that expert, for the visited states and for held-out demonstration states (the "
                "in-distribution baseline), their ratio, and the ratio of the head's epistemic std "
                "sqrt(phi^T Sigma_k phi) at the visited states over at the held-out ones.",
                _shift_markdown(shift),
            ]
        ),
    }
    csv = regrets.to_csv(index=False)
    latex = regrets.to_latex(index=False, float_format="%.3f")
    return RenderedTable(name, "\n".join(lines), csv, latex, extras)
