"""Oracle-rule (ours, not the paper's; DESIGN.md section 7): the best expert by look-ahead in the simulator.

At every re-planning step, every expert's planner is branched for H steps from the current simulator state
(`components/branching/branching.py`), and the expert whose branch scores the best eq. (8)
`eq:reward_target` reward is executed for T_act steps. An upper bound on what choosing among the experts can
gain under rule-based execution, for that look-ahead.
"""

from __future__ import annotations

import numpy as np

from components.evaluation.rollout import Decision, DecisionContext, EpisodeDecider

__all__ = ["OracleDecider"]


class OracleDecider(EpisodeDecider):
    """Oracle-rule (ours, not the paper's): branch every planner for H steps, execute the best one.

    At each re-planning step, every expert's planner is branched from the current simulator state for
    `horizon` steps (`context.simulator.branches`, which copies both), and the expert with the highest
    eq. (8) reward over those steps is executed for T_act steps. Ties go to the lowest k (`ties`). The
    look-ahead runs past the episode's last step when the episode ends within it (the simulator has no end).

    Args:
        horizon: look-ahead H, steps (`evaluation.oracle_horizon`).
        ties: which expert a tie goes to: 'lowest' k (explore; the row's rule) or 'highest' k (track; an
            experiment of tools/oracle_ties.py, which asks how much of the oracle's gain is its tie rule).
    """

    def __init__(self, horizon: int, ties: str = "lowest") -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"oracle horizon must be a positive int, got {horizon!r}")
        if ties not in ("lowest", "highest"):
            raise ValueError(f"oracle ties must go to the 'lowest' or 'highest' k, got {ties!r}")
        self.horizon, self.ties = int(horizon), ties

    def decide(self, context: DecisionContext) -> Decision:
        """The expert whose H-step branch scores best; its planner then acts (rule-based execution).

        Reads neither the observation nor the method stream: the oracle reads the simulator and draws nothing.

        Returns:
            Decision(k, None).
        """
        rewards = [b.reward() for b in context.simulator.branches(self.horizon)]
        if self.ties == "highest":
            return Decision(len(rewards) - 1 - int(np.argmax(rewards[::-1])), None)
        return Decision(int(np.argmax(rewards)), None)
