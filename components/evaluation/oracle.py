"""Oracle-rule (ours, not the paper's; DESIGN.md section 7): the best expert by look-ahead in the simulator.

At every re-planning step, every expert's planner is branched for H steps from the current simulator state
(`components/branching/branching.py`), and the expert whose branch scores the best eq. (8)
`eq:reward_target` reward is executed for T_act steps. An upper bound on what choosing among the experts can
gain under rule-based execution, for that look-ahead.

The branches see the episode's own future: the target motion and sensor noise that will happen
(`branching.py`), which no selector can know. `futures` = M > 0 (ours, an experiment of
tools/oracle_variants.py) scores each expert by its mean reward over M other futures from the same state
instead: the best choice in expectation, given the full state (true target positions included), without
knowing the draws to come. The difference between the two splits the oracle's gain into what choosing
gains and what foreknowledge gains. With `knows='belief'` each future also starts from targets drawn from
what the robot knows (`branching.belief_targets`: its beliefs, detections and views), not the true ones:
a selector that plans by simulation with the robot's own information (a model-predictive selector, ours),
which a deployed robot with a model of the targets could run.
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
            experiment of tools/oracle_variants.py, which asks how much of the oracle's gain is its tie rule).
        futures: 0 (the row): branch into the episode's own future. M >= 1: branch every expert into M
            other futures (seeds from the episode's method stream, one future shared by the K experts) and
            score each by its mean reward over them.
        knows: 'state' (the row): the branches start from the true targets; 'belief' (needs futures >= 1):
            each future starts from targets drawn from the robot's knowledge, shared by the K experts.
    """

    def __init__(self, horizon: int, ties: str = "lowest", futures: int = 0, knows: str = "state") -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"oracle horizon must be a positive int, got {horizon!r}")
        if ties not in ("lowest", "highest"):
            raise ValueError(f"oracle ties must go to the 'lowest' or 'highest' k, got {ties!r}")
        if isinstance(futures, bool) or not isinstance(futures, int | np.integer) or futures < 0:
            raise ValueError(f"oracle futures must be an int >= 0, got {futures!r}")
        if knows not in ("state", "belief"):
            raise ValueError(f"the oracle knows the 'state' or the 'belief', got {knows!r}")
        if knows == "belief" and futures < 1:
            raise ValueError("an oracle that knows only the belief needs futures >= 1 to imagine")
        self.horizon, self.ties, self.futures, self.knows = int(horizon), ties, int(futures), knows

    def decide(self, context: DecisionContext) -> Decision:
        """The expert whose H-step branch scores best; its planner then acts (rule-based execution).

        Reads no observation. With `futures` 0 it draws nothing; with M it draws the M futures' seeds from
        the method stream (and, knowing the belief, each future's targets from a stream of its seed).

        Returns:
            Decision(k, None).
        """
        if self.futures == 0:
            rewards = [b.reward() for b in context.simulator.branches(self.horizon)]
        else:
            seeds = context.rng.integers(0, 2**63 - 1, size=self.futures)
            # every expert's mean over the same M futures (one sum, the same order for each expert)
            per_future = []
            for s in seeds:
                targets = self._targets(context, int(s))
                branches = context.simulator.branches(self.horizon, future_seed=int(s), targets=targets)
                per_future.append([b.reward() for b in branches])
            rewards = list(np.mean(per_future, axis=0))
        if self.ties == "highest":
            return Decision(len(rewards) - 1 - int(np.argmax(rewards[::-1])), None)
        return Decision(int(np.argmax(rewards)), None)

    def _targets(self, context: DecisionContext, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
        """None (the true targets) or, knowing the belief, targets drawn from the third child of the
        future's seed (its first two are the future's target motion and sensor noise)."""
        if self.knows == "state":
            return None
        stream = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        return context.simulator.belief_targets(stream)
