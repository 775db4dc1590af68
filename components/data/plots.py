"""Pictures of demonstration trajectories, for asset metadata."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from components.data.dataset import Demonstrations  # noqa: E402
from components.experts.experts import EXPERT_NAMES  # noqa: E402
from components.world.plan_set import FloorPlanSet  # noqa: E402

EXPERT_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def _colour_names() -> str:
    return ", ".join(
        f"{name} (pi{k + 1}) {EXPERT_COLOURS[k].removeprefix('tab:')}" for k, name in enumerate(EXPERT_NAMES)
    )


def demonstrations_png(demos: Demonstrations, plans: FloorPlanSet, per_expert: int = 1) -> bytes:
    """PNG: the first `per_expert` episodes of each expert drawn over their plan (see the caption below)."""
    steps = demos.steps
    first_plan = steps["plan"].iloc[0]
    plan = plans.by_name(first_plan)
    H, W = plan.shape
    fig, ax = plt.subplots(figsize=(7, 7 * H / W + 0.6), dpi=100)
    ax.imshow(plan.free, cmap="gray", origin="upper", interpolation="nearest")
    on_plan = steps[steps["plan"] == first_plan]
    for k, name in enumerate(EXPERT_NAMES):
        episodes = on_plan.loc[on_plan["expert"] == k, "episode"].unique()[:per_expert]
        for e in episodes:
            ep = on_plan[on_plan["episode"] == e]
            ax.plot(ep["x"], ep["y"], color=EXPERT_COLOURS[k], lw=1.2, label=f"{name} (episode {e})")
            ax.plot(ep["x"].iloc[0], ep["y"].iloc[0], "o", color=EXPERT_COLOURS[k], ms=5)
    ax.set_title(f"demonstrations on {first_plan}")
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def demonstrations_caption(demos: Demonstrations, per_expert: int = 1) -> str:
    """What `demonstrations_png` draws, in words."""
    episodes = "episode" if per_expert == 1 else f"{per_expert} episodes"
    return (
        f"Robot paths of the first {episodes} of each expert on plan {demos.steps['plan'].iloc[0]}: "
        f"{_colour_names()}; a dot marks each start. Free space is light, walls dark."
    )


def reward_histogram_caption() -> str:
    """What `reward_histogram_png` draws, in words."""
    return (
        "Histogram of the eq. (8) reward labels r (minus the mean NLL of the next T_act steps, nats) of "
        f"every training sample, one colour per generating expert: {_colour_names()}."
    )


def reward_histogram_png(demos: Demonstrations) -> bytes:
    """PNG: the distribution of eq. (8) reward labels per expert."""
    rows = demos.sample_rows()
    s = demos.steps.iloc[rows]
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    finite = s["reward"].to_numpy()
    bins = np.linspace(np.nanmin(finite), np.nanmax(finite) + 1e-9, 40)
    for k, name in enumerate(EXPERT_NAMES):
        ax.hist(s.loc[s["expert"] == k, "reward"], bins=bins, alpha=0.5, color=EXPERT_COLOURS[k], label=name)
    ax.set_xlabel("reward r = -mean NLL over the next T_act steps (eq. 8)")
    ax.set_ylabel("samples")
    ax.legend()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
