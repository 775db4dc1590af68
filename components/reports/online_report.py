"""Online VBLL's learning curve (ours, issue 23): NLL against deployment rounds.

Every round's heads (round 0: the offline VBLL heads) are evaluated with the paper's LCB on the same first
`selectors.online.curve_episodes` paired evaluation episodes; the curve shows each round's mean NLL, its
paired difference from round 0 with a bootstrap interval, and what the round's own deployment episodes saw
(their NLL under the deployment rule, and how many decisions the heads had learned from by then).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from components.evaluation.online import OnlineRun
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES
from components.reports.artifact import RenderedTable
from components.reports.figures import online_curve_figure
from components.reports.markdown import markdown_image
from components.reports.stats import pair_episodes, paired_bootstrap_ci


def online_curve(
    run: OnlineRun, evaluations: Sequence[MethodEvaluation], n_boot: int, seed: int
) -> pd.DataFrame:
    """One row per round r = 0..R: the evaluation of round r's heads against round 0's, paired by seed.

    Columns: round, episodes, nll (mean over the paired episodes), diff / diff_lo / diff_hi (NLL(r) - NLL(0)
    with its paired bootstrap 95 % interval; 0 for round 0), nll_lo / nll_hi (round 0's mean plus that
    interval, for the figure), learned_from (deployment decisions round r's heads have learned from: rounds
    1..r),
    deployment_nll (mean NLL of round r's deployment episodes; NaN for round 0), and the evaluation's
    selection share per expert.

    Raises:
        ValueError: if there is not one evaluation per round.
    """
    if len(evaluations) != run.rounds + 1:
        raise ValueError(f"need one evaluation per round 0..{run.rounds}, got {len(evaluations)}")
    nll = pair_episodes({f"round {r}": e.episodes for r, e in enumerate(evaluations)}, "nll")
    base = nll["round 0"].to_numpy()
    rows = []
    for r, e in enumerate(evaluations):
        x = nll[f"round {r}"].to_numpy()
        if r == 0:
            diff = lo = hi = 0.0
        else:
            diff, lo, hi = paired_bootstrap_ci(x, base, n_boot, np.random.default_rng(seed))
        mean0 = float(base.mean())
        deployed = run.deployments[run.deployments["round"] == r]
        row = {
            "round": r,
            "episodes": len(x),
            "nll": float(x.mean()),
            "diff": diff,
            "diff_lo": lo,
            "diff_hi": hi,
            "nll_lo": mean0 + lo,
            "nll_hi": mean0 + hi,
            "learned_from": int((run.observations["round"] <= r).sum()),
            "deployment_nll": float(deployed["nll"].mean()) if len(deployed) else float("nan"),
        }
        for name in EXPERT_NAMES:
            row[f"selected_{name}"] = float(e.episodes[f"selected_{name}"].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def _curve_markdown(curve: pd.DataFrame) -> str:
    head = (
        "| Round | Decisions learned from | Deployment NLL | Evaluation NLL | - round 0 [95 %] | "
        + " | ".join(f"{n} share" for n in EXPERT_NAMES)
        + " |"
    )
    lines = [head, "|" + "---:|" * (5 + len(EXPERT_NAMES))]
    for _, r in curve.iterrows():
        dep = "-" if np.isnan(r["deployment_nll"]) else f"{r['deployment_nll']:.3f}"
        diff = "0" if r["round"] == 0 else f"{r['diff']:+.3f} [{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}]"
        shares = " | ".join(f"{r[f'selected_{n}']:.2f}" for n in EXPERT_NAMES)
        lines.append(
            f"| {int(r['round'])} | {int(r['learned_from'])} | {dep} | {r['nll']:.3f} | {diff} | {shares} |"
        )
    return "\n".join(lines)


def render_online_curve(
    curve: pd.DataFrame,
    settings: str,
    asset: str = "online_vbll_curve",
    start: str = "VBLL-rule",
) -> RenderedTable:
    """The curve as Markdown (with its figure), CSV and LaTeX.

    Args:
        curve: `online_curve`'s rows.
        settings: the settings line.
        asset: the curve asset's name (the rendered table's).
        start: the row whose offline heads are round 0.
    """
    png = online_curve_figure(curve)
    last = curve.iloc[-1]
    lines = [
        f"Online learning under rule execution (ours): {start}'s offline heads deployed for rounds of "
        "episodes on seeds of their own, each head's posterior updated in closed form from the eq. (8) "
        "reward of every decision it made (bandit feedback, nothing branched); each round's heads are then "
        f"evaluated with LCB on the same paired evaluation episodes. Round 0 is {start}'s heads.",
        "",
        _curve_markdown(curve),
        "",
        f"After {int(last['round'])} round(s) the evaluation NLL differs from round 0 by "
        f"**{last['diff']:+.3f}** [{last['diff_lo']:+.3f}, {last['diff_hi']:+.3f}] nats over "
        f"{int(last['episodes'])} paired episodes (negative: the updated heads choose better).",
        "",
        settings,
        "",
        markdown_image(
            png,
            "Online VBLL: NLL against deployment rounds",
            "Evaluation NLL of each round's heads (circles; shaded: round 0's mean plus the 95 % interval of "
            "the paired difference) and the mean NLL of each round's deployment episodes (squares).",
        ),
    ]
    return RenderedTable(
        asset,
        "\n".join(lines),
        curve.to_csv(index=False),
        curve.to_latex(index=False, float_format="%.3f"),
    )
