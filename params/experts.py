"""Expert planner parameters (paper section III-B `subsec:experts`; DESIGN.md section 5)."""

from __future__ import annotations

from pydantic import Field

from params.base import Section


class PlannerParams(Section):
    """RRT* through OMPL and pure pursuit [MD]."""

    inflate_px: int = Field(4, ge=0, le=50)
    """Obstacle inflation: robot radius plus a cell, px [MD]."""
    rrt_iterations: int = Field(1500, ge=10)
    """RRT* stops after this many iterations, for reproducible paths [R]."""
    rrt_range_px: float = Field(60.0, gt=0.0)
    """RRT* maximum edge length, px [R]."""
    lookahead_px: float = Field(25.0, gt=0.0)
    """Pure-pursuit lookahead distance, px [R]."""
    goal_tolerance_px: float = Field(10.0, gt=0.0)
    """A goal closer than this is reached, px [R]."""


class FrontierParams(Section):
    """pi1 frontier exploration [MD]."""

    min_component_cells: int = Field(20, ge=1)
    """Frontier components smaller than this are dropped, cells [MD]."""
    goal_hold_steps: int = Field(20, ge=1)
    """Steps a chosen frontier goal is kept before re-scoring [MD]."""
    stall_steps: int = Field(8, ge=1)
    """Steps without progress before recovery [MD]."""
    w_distance: float = Field(1.0, ge=0.0)
    """Score weight of the path distance to a frontier [MD]."""
    w_visits: float = Field(1.0, ge=0.0)
    """Score weight of how often a frontier's area was visited [MD]."""
    w_gain: float = Field(1.0, ge=0.0)
    """Score weight of the expected coverage gain [MD]."""


class UncertaintyHybridParams(Section):
    """pi2 uncertainty-based hybrid [MD]."""

    sigma_max_px: float = Field(100.0, gt=0.0)
    """A detected target whose larger std exceeds this is chased, px [MD]."""
    stale_steps: int = Field(60, ge=1)
    """A target unseen for this many steps counts as stale, steps [MD]."""
    give_up_steps: int = Field(60, ge=1)
    """Steps after which a chase is abandoned [MD]."""


class TimeHybridParams(Section):
    """pi3 time-based hybrid [MD]."""

    track_steps: int = Field(80, ge=1)
    """How long a newly detected target is tracked, steps [MD]."""
    track_radius_px: float = Field(60.0, gt=0.0)
    """Radius of the circle around the target on which tracking goals lie, px [MD]."""


class ExpertParams(Section):
    """All three experts and their shared planner."""

    planner: PlannerParams = PlannerParams()
    frontier: FrontierParams = FrontierParams()
    uncertainty: UncertaintyHybridParams = UncertaintyHybridParams()
    time: TimeHybridParams = TimeHybridParams()
