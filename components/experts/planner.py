"""Collision-free paths for the experts: obstacle inflation, grid segment checks and RRT* through OMPL.

Paper section III-B `subsec:experts` (RRT*, Karaman & Frazzoli 2011, https://arxiv.org/abs/1105.1186);
DESIGN.md section 5. Positions are (x, y) px in the image frame (x = column, y = row); a position lies in
cell `(floor(y), floor(x))`.

Two grids per floor plan, both in `PlanningMap`:

- `free`, the inflated map: a cell is free iff its centre is farther than `inflate_px` from every obstacle
  cell centre (and the map border counts as obstacle). Every returned path lies in it.
- `safe`, the same with `check_margin_px` more clearance. OMPL's validity callback and the sampled segment
  checks read this one. A segment whose points at half-cell steps are all in `safe` stays in `free` along
  its whole length: a point of the segment is within 0.25 px of a sample, cell centres are within 0.71 px
  of their points, and the distance transform is 1-Lipschitz, so clearance drops by at most 1.67 px.

`plan_path` is cheap in the common cases: a goal in another component of `safe` is refused without
planning, and a straight segment that is free is returned without RRT*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy import ndimage

from components.plan_cache import GridCache
from params.experts import PlannerParams

SAMPLE_STEP_PX = 0.5
"""Segment checks sample points every half cell, px (the OMPL motion-check resolution too)."""

_EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)
"""Labels use 8-connectivity: half-cell sampled segments may pass between cells that share a corner."""

ou.setLogLevel(ou.LOG_WARN)  # OMPL prints an INFO line per planner call otherwise


@dataclass(frozen=True, eq=False)
class PlanningMap:
    """Everything the planner needs about one floor plan, computed once per plan (`planning_map`).

    Build it with `planning_map(free, inflate_px, check_margin_px)`.
    """

    source: np.ndarray
    """(H, W) bool, the floor plan's free grid this map was built from (not copied)."""
    inflate_px: float
    """Obstacle inflation, px."""
    check_margin_px: float
    """Extra clearance of `safe` over `free`, px."""
    free: np.ndarray
    """(H, W) bool, the inflated map: True where the cell centre is farther than inflate_px from obstacles."""
    safe: np.ndarray
    """(H, W) bool, `free` with check_margin_px more clearance; what sampled checks read."""
    labels: np.ndarray
    """(H, W) int32, 8-connected component of `safe` per cell, 0 outside `safe`."""
    nearest: np.ndarray
    """(2, H, W) int32, (row, col) of the nearest `safe` cell of every cell."""
    snap_dist: np.ndarray
    """(H, W) float32, distance from every cell centre to the nearest `safe` cell centre, px."""
    _validity: list = field(default_factory=list, repr=False)
    """Lazily built validity callback over `safe` (pure, read-only data: safe to share between episodes)."""

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in px."""
        return self.free.shape  # type: ignore[return-value]

    def space_information(self) -> tuple[ob.RealVectorStateSpace, ob.SpaceInformation]:
        """A new OMPL state space (bounds = map) and space information with the validity callback.

        Built fresh on every call: OMPL objects own samplers whose random state is drawn when they are
        first used, so an instance kept across RRT* runs would make a path depend on earlier episodes in
        the same process. Only the callback's grid bytes are cached (building the rest takes microseconds).

        Returns:
            (space, si), set up and ready for a planner.
        """
        if not self._validity:
            self._validity.append(_validity_callback(self.safe))
        H, W = self.shape
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, 0.0)
        bounds.setHigh(0, float(W))
        bounds.setLow(1, 0.0)
        bounds.setHigh(1, float(H))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(self._validity[0])
        si.setStateValidityCheckingResolution(SAMPLE_STEP_PX / space.getMaximumExtent())
        si.setup()
        return space, si


def _validity_callback(safe: np.ndarray):
    """A state validity callback over a grid that returns a Python bool (OMPL rejects numpy.bool_)."""
    H, W = safe.shape
    buf = np.ascontiguousarray(safe, dtype=np.uint8).tobytes()

    def valid(state) -> bool:
        x = state[0]
        y = state[1]
        if not (0.0 <= x < W and 0.0 <= y < H):
            return False
        return buf[int(y) * W + int(x)] == 1

    return valid


def inflate_obstacles(free: np.ndarray, inflate_px: float) -> np.ndarray:
    """Inflate the obstacles of a free-space grid; the map border counts as obstacle.

    Args:
        free: (H, W) bool, True where walkable; not modified.
        inflate_px: clearance, px; a cell stays free iff its centre is farther than this from every
            obstacle cell centre.

    Returns:
        (H, W) bool, the inflated free space (a subset of `free`).
    """
    _check_free(free)
    if inflate_px < 0:
        raise ValueError(f"inflate_px must be non-negative, got {inflate_px}")
    return _clearance(free) > inflate_px


def _clearance(free: np.ndarray) -> np.ndarray:
    """(H, W) float64 distance from each cell centre to the nearest obstacle cell centre or outside, px."""
    padded = np.pad(free, 1, constant_values=False)
    return ndimage.distance_transform_edt(padded)[1:-1, 1:-1]


def _check_free(free: np.ndarray) -> None:
    if not isinstance(free, np.ndarray) or free.dtype != np.bool_ or free.ndim != 2:
        raise TypeError(
            f"free must be an (H, W) bool array, got {type(free).__name__} {getattr(free, 'shape', '')}"
        )


def build_planning_map(free: np.ndarray, inflate_px: float, check_margin_px: float) -> PlanningMap:
    """Inflated map, check grid, component labels and snapping table for one floor plan.

    Args:
        free: (H, W) bool floor-plan free space; not modified.
        inflate_px: obstacle inflation, px.
        check_margin_px: extra clearance of the check grid, px (>= 1.7, see the module docstring).

    Returns:
        The PlanningMap.

    Raises:
        ValueError: if no cell keeps the required clearance.
    """
    _check_free(free)
    if inflate_px < 0 or check_margin_px < 1.7:
        raise ValueError(
            f"need inflate_px >= 0 and check_margin_px >= 1.7, got {inflate_px}, {check_margin_px}"
        )
    clearance = _clearance(free)
    inflated = clearance > inflate_px
    safe = clearance > inflate_px + check_margin_px
    if not safe.any():
        raise ValueError(
            f"no cell has clearance > {inflate_px + check_margin_px} px: the plan is too narrow for the robot"
        )
    labels, _ = ndimage.label(safe, structure=_EIGHT_CONNECTED)
    snap_dist, nearest = ndimage.distance_transform_edt(~safe, return_indices=True)
    return PlanningMap(
        source=free,
        inflate_px=float(inflate_px),
        check_margin_px=float(check_margin_px),
        free=inflated,
        safe=safe,
        labels=labels.astype(np.int32),
        nearest=nearest.astype(np.int32),
        snap_dist=snap_dist.astype(np.float32),
    )


_MAP_CACHE: GridCache[PlanningMap] = GridCache()
"""Planning maps of recent plans, by the identity of the (read-only) source array and the inflation."""


def planning_map(free: np.ndarray, p: PlannerParams) -> PlanningMap:
    """The PlanningMap of a floor plan, built once per plan and reused afterwards (`GridCache`).

    Args:
        free: (H, W) bool floor-plan free space (e.g. `env.plan.free`).
        p: planner parameters (inflate_px, check_margin_px).

    Returns:
        The cached or newly built PlanningMap.
    """
    return _MAP_CACHE.get(
        free,
        (p.inflate_px, p.check_margin_px),
        lambda: build_planning_map(free, p.inflate_px, p.check_margin_px),
    )


def segments_free(
    grid: np.ndarray, A: np.ndarray, B: np.ndarray, step_px: float = SAMPLE_STEP_PX
) -> np.ndarray:
    """Check many segments against a grid by sampling points at `step_px` spacing (both ends included).

    Args:
        grid: (H, W) bool, True where free.
        A: (N, 2) px segment starts (x, y).
        B: (N, 2) px segment ends (x, y).
        step_px: largest spacing between samples, px.

    Returns:
        (N,) bool, True where every sample lies inside the grid on a free cell.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 2 or A.shape != B.shape:
        raise ValueError(f"A and B must both be (N, 2), got {A.shape} and {B.shape}")
    if step_px <= 0:
        raise ValueError(f"step_px must be positive, got {step_px}")
    N = A.shape[0]
    if N == 0:
        return np.zeros(0, dtype=bool)
    H, W = grid.shape
    D = B - A
    counts = np.ceil(np.hypot(D[:, 0], D[:, 1]) / step_px).astype(np.int64) + 1
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    seg = np.repeat(np.arange(N), counts)
    local = np.arange(counts.sum()) - starts[seg]
    t = local / np.maximum(counts - 1, 1)[seg]
    pts = A[seg] + t[:, None] * D[seg]
    x = np.floor(pts[:, 0])
    y = np.floor(pts[:, 1])
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    ok = inside.copy()
    ok[inside] = grid[y[inside].astype(np.intp), x[inside].astype(np.intp)]
    return np.logical_and.reduceat(ok, starts)


def segment_free(grid: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment a -> b is free on `grid` (half-cell samples, see `segments_free`).

    Args:
        grid: (H, W) bool, True where free.
        a: (2,) px start (x, y).
        b: (2,) px end (x, y).

    Returns:
        True iff every sample is on a free cell.
    """
    return bool(segments_free(grid, np.reshape(a, (1, 2)), np.reshape(b, (1, 2)))[0])


def path_free(grid: np.ndarray, P: np.ndarray) -> bool:
    """Whether every segment of a waypoint path is free on `grid`.

    Args:
        grid: (H, W) bool, True where free.
        P: (N, 2) px waypoints (x, y), N >= 1.

    Returns:
        True iff all N - 1 segments (or the single point) are free.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) == 0:
        raise ValueError(f"P must be (N, 2) with N >= 1, got {P.shape}")
    if len(P) == 1:
        return bool(segments_free(grid, P, P)[0])
    return bool(segments_free(grid, P[:-1], P[1:]).all())


def cell_of(pmap: PlanningMap, xy: np.ndarray) -> tuple[int, int]:
    """(row, col) of the cell holding a position, clipped into the map.

    Args:
        pmap: the planning map.
        xy: (2,) px position (x, y).

    Returns:
        (row, col) indices.
    """
    H, W = pmap.shape
    return min(max(int(math.floor(xy[1])), 0), H - 1), min(max(int(math.floor(xy[0])), 0), W - 1)


def snap_to_safe(pmap: PlanningMap, xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Move a position to the centre of the nearest `safe` cell if its own cell is not safe.

    Args:
        pmap: the planning map.
        xy: (2,) px position (x, y).

    Returns:
        ((2,) px snapped position, distance moved in px); the position itself and 0 when already safe.
    """
    r, c = cell_of(pmap, xy)
    if pmap.safe[r, c]:
        return np.asarray(xy, dtype=np.float64).copy(), 0.0
    nr, nc = int(pmap.nearest[0, r, c]), int(pmap.nearest[1, r, c])
    snapped = np.array([nc + 0.5, nr + 0.5])
    return snapped, float(np.hypot(*(snapped - np.asarray(xy, dtype=np.float64))))


def reachable(pmap: PlanningMap, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two `safe` positions lie in the same connected component (grid precheck, no planning).

    Args:
        pmap: the planning map.
        a: (2,) px position (x, y).
        b: (2,) px position (x, y).

    Returns:
        True iff both cells are safe and share a component label.
    """
    la = pmap.labels[cell_of(pmap, a)]
    return la != 0 and la == pmap.labels[cell_of(pmap, b)]


def plan_path(
    pmap: PlanningMap, start_xy: np.ndarray, goal_xy: np.ndarray, p: PlannerParams, rng: np.random.Generator
) -> np.ndarray | None:
    """A collision-free waypoint path from start to goal on the inflated map, or None if there is none.

    Steps: (1) a start inside an inflated obstacle is snapped to the nearest safe cell centre (the robot
    may stand closer to a wall than the inflation; the path then begins at that cell, and the caller drives
    there first); a goal is snapped likewise if within `p.goal_snap_px`, else None. (2) Start and goal in
    different components of the safe grid: None, without planning. (3) A free straight segment is returned
    as it is. (4) RRT* (OMPL) with an iteration budget, retried `p.rrt_retries` times with 4x the budget,
    seeded from `rng`; only an exact solution counts. (5) The path is simplified (OMPL reduceVertices, then
    a greedy line-of-sight shortcut on the safe grid) and every segment re-checked on the inflated grid; if
    the simplified path fails, the unsimplified one is returned.

    Args:
        pmap: the planning map of the floor plan (`planning_map`).
        start_xy: (2,) px start (x, y).
        goal_xy: (2,) px goal (x, y).
        p: planner parameters.
        rng: source of the OMPL seeds (one draw per RRT* try).

    Returns:
        (P, 2) float64 px waypoints from the (snapped) start to the (snapped) goal, P >= 2, every segment
        free on `pmap.free`; or None when the goal is unreachable or RRT* found no exact solution.

    Raises:
        ValueError: for positions that are not finite (2,) vectors or lie outside the map.
        RuntimeError: if OMPL returns an exact path that fails the grid check (a broken invariant).
    """
    start = _check_xy(pmap, start_xy, "start_xy")
    goal = _check_xy(pmap, goal_xy, "goal_xy")
    start, _ = snap_to_safe(pmap, start)
    goal, moved = snap_to_safe(pmap, goal)
    if moved > p.goal_snap_px:
        return None
    if not reachable(pmap, start, goal):
        return None
    if segment_free(pmap.safe, start, goal):
        return np.stack([start, goal])
    budget = p.rrt_iterations
    for _ in range(1 + p.rrt_retries):
        path = _rrt_star(pmap, start, goal, p, budget, int(rng.integers(1, 2**31 - 1)))
        if path is not None:
            return path
        budget *= 4
    return None


def _check_xy(pmap: PlanningMap, xy: np.ndarray, name: str) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    H, W = pmap.shape
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"{name} must be a finite (2,) position (x, y) px, got {xy!r}")
    if not (0.0 <= xy[0] < W and 0.0 <= xy[1] < H):
        raise ValueError(f"{name} {xy.tolist()} lies outside the {W} x {H} px map")
    return xy


def _seed_ompl(seed: int) -> None:
    """Reseed OMPL's seed generator; every sampler and planner created afterwards draws from it.

    OMPL logs an error when the generator is reseeded after its first use ("will not lead to deterministic
    sampling"); it does reseed, and objects created afterwards are deterministic (tested), so the message
    is silenced for this call only.
    """
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(seed)
    finally:
        ou.setLogLevel(level)


def _rrt_star(
    pmap: PlanningMap, start: np.ndarray, goal: np.ndarray, p: PlannerParams, iterations: int, seed: int
) -> np.ndarray | None:
    """One RRT* run of exactly `iterations` iterations; the simplified, grid-checked path or None."""
    # Seed first: every OMPL object of this run (space information, planner, samplers, simplifier) is
    # created afterwards, so it draws its random state from this run's seed alone.
    _seed_ompl(seed)
    space, si = pmap.space_information()
    s = space.allocState()
    s[0], s[1] = float(start[0]), float(start[1])
    g = space.allocState()
    g[0], g[1] = float(goal[0]), float(goal[1])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(s, g, 1.0)
    planner = og.RRTstar(si)
    planner.setRange(p.rrt_range_px)
    planner.setGoalBias(p.rrt_goal_bias)
    planner.setProblemDefinition(pdef)
    planner.setup()
    status = planner.solve(ob.PlannerTerminationCondition(lambda: planner.numIterations() >= iterations))
    if status != ob.PlannerStatus.EXACT_SOLUTION:
        return None
    path = pdef.getSolutionPath()
    raw = _states(path)
    if not path_free(pmap.free, raw):
        raise RuntimeError(f"RRT* returned a path that crosses the inflated map: {raw.tolist()}")
    simplifier = og.PathSimplifier(si)
    simplifier.reduceVertices(path)
    simple = _shortcut(pmap.safe, _states(path))
    if len(simple) >= 2 and path_free(pmap.free, simple) and np.allclose(simple[-1], raw[-1]):
        return simple
    return raw


def _shortcut(grid: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcut: from each kept vertex jump to the farthest vertex visible on `grid`.

    Args:
        grid: (H, W) bool check grid.
        P: (N, 2) px waypoints whose consecutive segments are free on `grid`.

    Returns:
        (M, 2) px waypoints, M <= N, the same endpoints.
    """
    keep = [0]
    i = 0
    n = len(P)
    while i < n - 1:
        later = np.arange(i + 1, n)
        ok = segments_free(grid, np.repeat(P[i : i + 1], len(later), axis=0), P[later])
        ok[0] = True
        i = int(later[np.flatnonzero(ok)[-1]])
        keep.append(i)
    return P[keep]


def _states(path) -> np.ndarray:
    """(P, 2) px waypoints of an OMPL geometric path."""
    return np.array([[st[0], st[1]] for st in path.getStates()], dtype=np.float64)
