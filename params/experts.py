"""Expert planner parameters (paper section III-B `subsec:experts`; DESIGN.md section 5)."""

from __future__ import annotations

from pydantic import Field

from params.base import Section


class PlannerParams(Section):
    """RRT* through OMPL, path reuse and pure pursuit [MD][R]."""

    inflate_px: int = Field(4, ge=0, le=50)
    """Obstacle inflation: robot radius plus a cell, px; a cell is free iff its centre is farther [MD]."""
    check_margin_px: float = Field(2.0, ge=1.7, le=10.0)
    """Extra clearance of the grid that sampled checks and OMPL's validity callback read, px; >= 1.7
    makes a segment checked at half-cell steps free everywhere on the inflated map [R]."""
    goal_snap_px: float = Field(12.0, ge=0.0)
    """A goal inside an inflated obstacle moves to the nearest free cell if that is this close, px [R]."""
    rrt_iterations: int = Field(600, ge=10)
    """RRT* stops after this many iterations, for reproducible paths [R]."""
    rrt_retries: int = Field(1, ge=0, le=4)
    """Further RRT* tries, each with 4x the previous iteration budget, when no exact solution [R]."""
    rrt_range_px: float = Field(80.0, gt=0.0)
    """RRT* maximum edge length, px [R]."""
    rrt_goal_bias: float = Field(0.05, ge=0.0, le=1.0)
    """Probability that RRT* samples the goal [R]."""
    replan_goal_px: float = Field(20.0, gt=0.0)
    """A cached path is reused unless the goal moved farther than this, px [R]."""
    offpath_px: float = Field(25.0, gt=0.0)
    """A cached path is replanned when the robot is farther than this from it, px [R]."""
    lookahead_px: float = Field(25.0, gt=0.0)
    """Pure-pursuit lookahead distance, px [R]."""
    waypoint_reach_px: float = Field(4.0, gt=0.0)
    """Pure pursuit moves on to the next path segment within this distance of a vertex, px [R]."""
    turn_in_place_rad: float = Field(0.6, gt=0.0, le=3.1416)
    """Heading errors larger than this are removed by turning in place (v = 0), rad [R]."""
    sharp_turn_rad: float = Field(0.3, gt=0.0, le=3.1416)
    """Before a path vertex turning more than this the robot slows so it stops on the vertex, rad [R]."""
    goal_tolerance_px: float = Field(10.0, gt=0.0)
    """A goal closer than this is reached, px [R]."""


class FrontierParams(Section):
    """pi1 frontier exploration [MD]."""

    block_px: int = Field(4, ge=1, le=32)
    """Frontiers are found on a grid of block_px x block_px blocks, for speed [R]."""
    geodesic_block_px: int = Field(8, ge=1, le=64)
    """Geodesic distances to frontiers are Dijkstra distances on blocks of this side, px [R]."""
    min_component_cells: int = Field(20, ge=1)
    """Frontier components shorter than this are dropped, cells (blocks x block_px) [MD]."""
    goal_hold_steps: int = Field(20, ge=1)
    """Steps a chosen frontier goal is kept before re-scoring [MD]."""
    stall_steps: int = Field(8, ge=1)
    """Steps without progress before recovery [MD]."""
    stall_dist_px: float = Field(3.0, gt=0.0)
    """Moving less than this over stall_steps steps counts as no progress, px [R]."""
    visit_radius_px: float = Field(50.0, gt=0.0)
    """Visits are summed over a square of this half-side around a frontier, px [R]."""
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
    """Steps after which a chase is abandoned (the target then rests for as long), steps [MD]."""
    ellipse_sigmas: float = Field(2.0, gt=0.0)
    """Chase goals lie on the belief ellipse of this many standard deviations [MD]."""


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
