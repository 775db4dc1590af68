"""Counterfactual branching: every expert's future from one simulator state (the floor above the experts)."""
