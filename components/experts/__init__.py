"""The three expert planners pi1-pi3 (paper section III-B), RRT* through OMPL and pure pursuit."""

from components.experts.experts import EXPERT_NAMES, Expert, K, make_expert

__all__ = ["EXPERT_NAMES", "K", "Expert", "make_expert"]
