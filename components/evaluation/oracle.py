"""Oracle-rule (ours, not the paper's; DESIGN.md section 7): the best expert by look-ahead in the simulator.

At every re-planning step, every expert's planner is branched for H steps from the current simulator state
(`components/branching/branching.py`), and the expert whose branch scores the best eq. (8)
`eq:reward_target` reward is executed for T_act steps. An upper bound on what choosing among the experts can
gain under rule-based execution, for that look-ahead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from components.branching.branching import branch_experts
from components.evaluation.rollout import Decision
from components.experts.experts import Expert
from components.world.env import TrackingEnv
from components.world.observation import Observation

__all__ = ["OracleDecider"]


class OracleDecider:
    """Oracle-rule (ours, not the paper's): branch every planner for H steps, execute the best one.

    At each re-planning step, every expert's planner is branched from the current simulator state for
    `horizon` steps (`branch_experts`), and the expert with the highest eq. (8) reward over those steps is
    executed for T_act steps. Ties go to the lowest k. The look-ahead runs past the episode's last step
    when the episode ends within it (the simulator has no end).

    Args:
        horizon: look-ahead H, steps (`evaluation.oracle_horizon`).
    """

    reads_simulator = True
    """The rollout calls `decide_in` with the simulator and its planners instead of `decide`."""

    def __init__(self, horizon: int) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"oracle horizon must be a positive int, got {horizon!r}")
        self.horizon = int(horizon)

    def decide_in(
        self, env: TrackingEnv, planners: Sequence[Expert], obs: Observation, rng: np.random.Generator
    ) -> Decision:
        """The expert whose H-step branch scores best; its planner then acts (rule-based execution).

        Args:
            env: the simulator at the re-planning step (not changed).
            planners: the rollout's K planners, index k (not changed).
            obs: the observation (unused: the oracle reads the simulator).
            rng: the method stream (unused: the oracle draws nothing).

        Returns:
            Decision(k, None).
        """
        rewards = [b.reward() for b in branch_experts(env, planners, self.horizon)]
        return Decision(int(np.argmax(rewards)), None)

    def decide(self, obs: Observation, rng: np.random.Generator) -> Decision:
        """Refused: the oracle needs the simulator (`decide_in`)."""
        raise RuntimeError("OracleDecider reads the simulator: the rollout must call decide_in")
