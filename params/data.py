"""Demonstration collection parameters (paper section IV-A)."""

from __future__ import annotations

from pydantic import Field

from params.base import Section


class DataParams(Section):
    """How many expert episodes are recorded, and their seeds."""

    episodes_per_expert: int = Field(2, ge=1)
    """Episodes per expert on each training plan; episode i of every expert runs in world i [R]."""
    steps_per_episode: int = Field(1000, ge=16)
    """Simulator steps per demonstration episode [P]."""
    seed: int = Field(0, ge=0)
    """Root of every random draw in collection, split per plan and paired world, then per expert [R]."""
