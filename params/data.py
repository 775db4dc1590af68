"""Demonstration collection parameters (paper section IV-A)."""

from __future__ import annotations

from pydantic import Field, model_validator

from params.base import Section


class DataParams(Section):
    """How many expert episodes are recorded, and their seeds."""

    episodes_per_expert: int = Field(2, ge=1)
    """Episodes per expert on each training plan; episode i of every expert runs in world i [R]."""
    steps_per_episode: int = Field(1000, ge=16)
    """Simulator steps per demonstration episode [P]."""
    seed: int = Field(0, ge=0)
    """Root of every random draw in collection, split per plan and paired world, then per expert [R]."""
    counterfactual_every: int = Field(25, ge=0)
    """Every n-th step of each demonstration episode (t = 0, n, 2n, ... that start a training sample) gets
    counterfactual labels: every expert's eq. (8) reward from that state, by branching (ours); 0: none [R]."""
    counterfactual_horizon: int = Field(20, ge=1)
    """Long window H, steps, of the counterfactual labels; the short window is horizons.T_act [R]."""
    counterfactual_futures: int = Field(0, ge=0)
    """0: the long labels are each expert's reward in the demonstration's own future from the true targets.
    M >= 1 (ours, an experiment): each is the expert's mean reward over M other futures from targets drawn
    from the robot's beliefs (`belief_future_rewards`, the model-predictive selector's score), so the heads
    fitted on them learn what a selector without foreknowledge can expect. The short labels and the
    branches' actions stay the demonstration's own [R]."""

    @model_validator(mode="after")
    def _futures_need_labels(self) -> DataParams:
        if self.counterfactual_futures and not self.counterfactual_every:
            raise ValueError(
                f"data.counterfactual_futures ({self.counterfactual_futures}) needs counterfactual labels "
                "(data.counterfactual_every > 0)"
            )
        return self
