"""The experts of MATT-Diff's first version where they differ from the paper's text [MD-v1].

MATT-Diff's first public version (CINAPSLab/MATT-Diff, commit fbff6f7) is the world in which the paper's
numbers were measured (DESIGN.md section 5b, issue 21). Its experts do not behave as paper section III-B
`subsec:experts` describes them; this module holds each difference as one mechanism beside our experts
(`experts.py`), which it subclasses. `make_expert` comes here when a switch of `world.variant` is on
(params/world.py) and gets today's classes back when none of the switches below is. File:line references
are to that commit.

Switch -> mechanism here (v1 source):

- `planning_band` -> `V1BandNavigator`, `V1PurePursuit`, `band_maps` (`pursuer/mm_planner.py:496-507`,
  `pursuer/controller/simple.py:7,158`, `pursuer/explore_only.py:934-967`);
- `deadlock_on_failed_plan` -> `V1BandNavigator(deadlock=True)`, `V1Recovery` (`planner/rrt_star.py:69-70,
  99-100`, `mm_planner.py:733-762,992-1035`, `evals/eval_track.py:79-81`);
- `track_never_entered` -> `V1TimeHybridExpert._new_detections`, `_V1ReacquireRules._still_chased`
  (`mm_planner.py:839`);
- `reacquire_dropped` -> `_V1ReacquireRules._give_up`, `.candidates` (`mm_planner.py:941-957`);
- `expert_profiles_v1` -> `v1_expert_params`, `V1NearestFrontierExplorer`, `_V1ReacquireRules._lock`, the
  track expert's chaser `_V1Chaser`, `V1TimeHybridExpert._track_radius_px` (`evals/eval_*.py`).

The hybrid experts (v1 `mm_planner.Coordinator`) plan on the band of cells at least 8 px from walls and
track with v1's pure pursuit, which never drives slower than 5.8 px/s and cuts corners, so the robot
drifts out of the band. From a start outside the band every RRT* edge fails, v1's planner returns
[start, goal], that path is rejected, and the evaluation sends a zero action: the expert stands still
until a recovery (stall and no-path counters, `V1Recovery`) moves it one step, which may bring it back into
the band. The frontier expert (v1 `explore_only.Coordinator`) plans on its own band but drives straight to
the band first when outside it (its entry mode) and so is never deadlocked.

Every v1 expert keeps our takeover and `Expert.clone` contract: its extra state (band navigator, recovery
timers, the dropped targets, the time expert's chaser) is plain attributes that `clone` deep-copies, and
the per-plan band maps are cached per plan like `plan_maps`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from components.experts.experts import (
    Expert,
    FrontierExpert,
    Navigator,
    PlanMaps,
    TimeHybridExpert,
    UncertaintyHybridExpert,
)
from components.experts.frontier import FrontierExplorer, frontier_window
from components.experts.planner import (
    PlanningMap,
    _clearance,
    build_planning_map,
    cell_of,
    plan_path,
    reachable,
    snap_to_safe,
)
from components.plan_cache import GridCache
from params.experts import ExpertParams, PlannerParams
from params.world import RobotParams, WorldParams

__all__ = [
    "EXPERT_SWITCHES",
    "V1BandNavigator",
    "V1FrontierExpert",
    "V1NearestFrontierExplorer",
    "V1PurePursuit",
    "V1Recovery",
    "V1TimeHybridExpert",
    "V1UncertaintyHybridExpert",
    "band_maps",
    "make_v1_expert",
    "v1_expert_params",
]

EXPERT_SWITCHES = (
    "planning_band",
    "deadlock_on_failed_plan",
    "track_never_entered",
    "reacquire_dropped",
    "expert_profiles_v1",
)
"""The switches of `world.variant` this module implements; the others belong to the simulator."""

# --- planning band and v1's pure pursuit [MD-v1] -------------------------------------------------------

HYBRID_BAND_PX = 8.0
"""The hybrids plan on cells whose clearance is at least this, px (`plan_safety_margin_px` 8 in every
profile, `evals/eval_reacq.py:33`, `evals/eval_track.py:33`; the band `mm_planner.py:496-507`) [MD-v1]."""
ENV_KEEPOUT_PX = 3.0
"""v1's environment hands the planners its own planning grid, clearance >= 3 px (`envs/env_gym.py:51-57`)
[MD-v1]."""
FRONTIER_BAND_PX = HYBRID_BAND_PX + ENV_KEEPOUT_PX
"""The frontier expert's band: 8 px inside the environment's grid (`explore_only.py:542-559`, margin 8 at
`evals/eval_frontier.py:34`), so about 11 px from walls [MD-v1]."""
PP_V_MIN = 5.8
"""v1's pure pursuit never commands less than this forward speed, px/s (`controller/simple.py:7,158`)
[MD-v1]."""
PP_LOOKAHEAD_PX = 22.0
"""Arc length along the path to the pursued vertex, px (`controller/simple.py:8`) [MD-v1]."""
PP_KAPPA_V_GAIN = 60.0
"""Speed cap gain over the pursuit curvature, px^2/s (`controller/simple.py:8,130`) [MD-v1]."""
PP_CLEAR_STOP_PX = 5.0
"""Below this clearance the speed drops to 0.6 v_min (`controller/simple.py:9,136-145`,
`mm_planner.py:554`) [MD-v1]."""
PP_CLEAR_SLOW_PX = 8.0
"""Speed scales with clearance / this below it (`controller/simple.py:9,147-150`; the hybrids pass their
band margin, `mm_planner.py:553`, the frontier expert the default) [MD-v1]."""
PP_SPIN_ANGLE_RAD = 0.9
"""A heading error above this, with the same sign, for PP_SPIN_STEPS steps counts as spinning
(`controller/simple.py:17-18,113-121`) [MD-v1]."""
PP_SPIN_STEPS = 18
"""See PP_SPIN_ANGLE_RAD (`controller/simple.py:18`) [MD-v1]."""
PP_SPIN_OMEGA_MAX = 0.45
"""Turn-rate cap while breaking a spin, rad/s (`controller/simple.py:19,126`) [MD-v1]."""
PP_SPIN_LOOKAHEAD_PX = 35.0
"""Lookahead while breaking a spin, px (`controller/simple.py:20,58-62`) [MD-v1]."""
PP_SPIN_COOLDOWN_STEPS = 35
"""Steps a spin break lasts (`controller/simple.py:21,122`) [MD-v1]."""
REPLAN_GOAL_SHIFT_PX = 20.0
"""v1 replans when the goal moves farther than this; it has no off-path test (`mm_planner.py:647-655`)
[MD-v1]."""

# --- recovery of the hybrids [MD-v1] --------------------------------------------------------------------

STALL_EPS_PX = 1.0
"""A step that moves less than this counts as stalled, px (`mm_planner.py:580,679`) [MD-v1]."""
STALL_STEPS = 10
"""Stalled steps that trigger a recovery (`mm_planner.py:581,857`) [MD-v1]."""
NEW_CELLS_WINDOW = 12
"""Steps over which newly seen cells are summed (`mm_planner.py:590-593`) [MD-v1]."""
NEW_CELLS_MIN = 12
"""Fewer new cells than this over the window is a 'map stall' and triggers a recovery
(`mm_planner.py:597,854-857`) [MD-v1]."""
NO_PATH_TRIGGER = 12
"""Steps without a path that start a recovery after the replan (`mm_planner.py:605,1028-1033`) [MD-v1]."""
RECOVER_TIMEOUT_STEPS = 120
"""A recovery ends after this many steps at the latest (`mm_planner.py:585,771`) [MD-v1]."""
RECOVER_COOLDOWN_STEPS = 30
"""After a recovery, the pre-plan triggers wait this long (`mm_planner.py:778,856`; the profiles' `cooldown`
is parsed, `mm_planner.py:575`, and never read) [MD-v1]."""
RECOVER_DONE_PX = 8.0
"""A recovery ends within this distance of its goal or of its path's end (`mm_planner.py:770-772`)
[MD-v1]."""
RECOVER_CANDIDATES = 60
"""Random recovery goals drawn per recovery (`mm_planner.py:702`) [MD-v1]."""
RECOVER_RADIUS_PX = (200.0, 300.0)
"""Distance range of the recovery goals from the robot, px (`mm_planner.py:703`) [MD-v1]."""
RECOVER_RETREAT_STEPS = 30
"""A recovery goal near the robot's last RECOVER_RETREAT_STEPS positions (within RECOVER_AWAY_PX) scores
lower; without a candidate the goal is the position that many steps back (`mm_planner.py:582-583,
682-686,705-711`) [MD-v1]."""
RECOVER_AWAY_PX = 40.0
"""See RECOVER_RETREAT_STEPS (`mm_planner.py:583`) [MD-v1]."""
RECOVER_SCORE = (2.0, 1.5, 0.5)
"""Recovery goal score weights of clearance, 'away from the recent track' and visits
(`mm_planner.py:748`) [MD-v1]."""

# --- the evaluation scripts' profiles [MD-v1] ----------------------------------------------------------

REACQ_SIGMA_PX = 150.0
"""The reacq expert chases a seen target whose larger std exceeds this, px (`evals/eval_reacq.py:34`)
[MD-v1]."""
REACQ_STALE_STEPS = 60
"""... or that was not detected for more steps (`evals/eval_reacq.py:36`) [MD-v1]."""
TRACK_SIGMA_PX = 350.0
"""The track expert runs the same coordinator and chases at this std, px (`evals/eval_track.py:34`)
[MD-v1]."""
TRACK_STALE_STEPS = 200
"""... or this staleness (`evals/eval_track.py:36`) [MD-v1]."""
REACQ_MAX_STEPS = 60
"""A chase times out after this many steps (`mm_planner.py:573`, no profile overrides it) [MD-v1]."""
DROP_WARMUP_STEPS = 20
"""A chase that times out before this step releases its target instead of dropping it
(`mm_planner.py:945-950`) [MD-v1]."""
TRACK_STEPS = 80
"""A TRACK interval lasts this long (`mm_planner.py:613,920-927`); the profiles' `T_track` (70 / 150,
`eval_reacq.py:37`, `eval_track.py:37`) is parsed (`mm_planner.py:574`) and never read [MD-v1]."""
TRACK_RADIUS_SIGMAS = 20.0
"""The tracking circle's radius is this many belief stds, clipped to TRACK_RADIUS_CLIP_PX
(`mm_planner.py:224-226`: 2 sigma times 10) [MD-v1]."""
TRACK_RADIUS_CLIP_PX = (8.0, 35.0)
"""See TRACK_RADIUS_SIGMAS (`mm_planner.py:226`) [MD-v1]."""
HYBRID_GOAL_HOLD_STEPS = 20
"""The hybrids hold a goal this long (`evals/eval_reacq.py:39`, `evals/eval_track.py:39`) [MD-v1]."""
FRONTIER_GOAL_HOLD_STEPS = 10
"""The frontier expert holds a goal this long (`evals/eval_frontier.py:33`) [MD-v1]."""
HYBRID_RRT_ITERATIONS = 500
"""RRT* iterations of the hybrids (`mm_planner.py:998`) [MD-v1]."""
HYBRID_RRT_STEP_PX = 30.0
"""RRT* step of the hybrids, px (`mm_planner.py:999`) [MD-v1]."""
FRONTIER_RRT_ITERATIONS = 700
"""RRT* iterations of the frontier expert; 1400 after NO_PATH_TRIGGER_FRONTIER failed steps
(`explore_only.py:997-999`) [MD-v1]."""
FRONTIER_RRT_STEP_PX = 20.0
"""RRT* step of the frontier expert, px (`explore_only.py:1006`) [MD-v1]."""
NEAREST_W_DIST = 1.0
"""Nearest-frontier cost weight of the distance, per px (`mm_planner.py:39,343`) [MD-v1]."""
NEAREST_W_VISIT = 0.3
"""... of the mean visit count near the frontier (`mm_planner.py:40,344`) [MD-v1]."""
NEAREST_W_TABU = 0.8
"""... of the tabu term, 1 - (distance to the nearest recent goal) / radius (`mm_planner.py:42,336-345`)
[MD-v1]."""
NEAREST_TABU_RADIUS_PX = 70.0
"""See NEAREST_W_TABU (`mm_planner.py:41`) [MD-v1]."""
NEAREST_RECENT_GOALS = 40
"""Recent goals the tabu term remembers (`mm_planner.py:81`) [MD-v1]."""


@dataclass(frozen=True)
class NearestFrontierProfile:
    """The frontier choice each evaluation script configures (`goal_params`, `use_simple_nearest` True)."""

    min_area_cells: int
    """Frontier components with fewer pixels are skipped (`frontier_min_area`)."""
    exclusion_px: float
    """Frontier points nearer the robot than this are skipped (`frontier_excl_radius`), px."""
    gain_radius_px: float
    """`frontier_gain_radius`, px: the goal is pushed min(12, 0.15 r) px beyond the frontier point and visits
    are averaged over a disc of max(8, r // 6) px (`mm_planner.py:317-333`)."""


NEAREST_PROFILES = (
    NearestFrontierProfile(300, 80.0, 140.0),
    NearestFrontierProfile(300, 80.0, 60.0),
    NearestFrontierProfile(8, 10.0, 60.0),
)
"""Per expert k: explore (`evals/eval_frontier.py:41-43`, gain radius 0.7 x the 200 px sensor range),
reacq (`evals/eval_reacq.py:48-50`), track (`evals/eval_track.py:47-49`) [MD-v1]."""


def v1_expert_params(k: int, p: ExpertParams) -> ExpertParams:
    """The expert parameters v1's evaluation script for expert k passes (`expert_profiles_v1`) [MD-v1].

    Args:
        k: expert index (0 explore, 1 reacquire, 2 track).
        p: our expert parameters.

    Returns:
        A copy of p with v1's goal hold, RRT* budget and step, and (k = 1) reacquire triggers. The track
        expert's own reacquire triggers are `_time_chaser_params`.
    """
    if k == 0:
        # DEVIATION [MD-v1] explore_only.py:997-999: v1 doubles the budget to 1400 after 4 failed steps;
        # ours keeps its one retry at 4x the budget
        planner = p.planner.model_copy(
            update={"rrt_iterations": FRONTIER_RRT_ITERATIONS, "rrt_range_px": FRONTIER_RRT_STEP_PX}
        )
        frontier = p.frontier.model_copy(update={"goal_hold_steps": FRONTIER_GOAL_HOLD_STEPS})
        return p.model_copy(update={"planner": planner, "frontier": frontier})
    # DEVIATION [MD-v1] mm_planner.py:994-1004: v1 tries RRT* once per step; ours once, no retry
    planner = p.planner.model_copy(
        update={"rrt_iterations": HYBRID_RRT_ITERATIONS, "rrt_range_px": HYBRID_RRT_STEP_PX, "rrt_retries": 0}
    )
    frontier = p.frontier.model_copy(update={"goal_hold_steps": HYBRID_GOAL_HOLD_STEPS})
    update = {"planner": planner, "frontier": frontier}
    if k == 1:
        update["uncertainty"] = p.uncertainty.model_copy(
            update={
                "sigma_max_px": REACQ_SIGMA_PX,
                "stale_steps": REACQ_STALE_STEPS,
                "give_up_steps": REACQ_MAX_STEPS,
            }
        )
    else:
        update["time"] = p.time.model_copy(update={"track_steps": TRACK_STEPS})
    return p.model_copy(update=update)


def _time_chaser_params(p: ExpertParams) -> ExpertParams:
    """The reacquire triggers of the track expert's profile (`evals/eval_track.py:34,36`) [MD-v1]."""
    return p.model_copy(
        update={
            "uncertainty": p.uncertainty.model_copy(
                update={
                    "sigma_max_px": TRACK_SIGMA_PX,
                    "stale_steps": TRACK_STALE_STEPS,
                    "give_up_steps": REACQ_MAX_STEPS,
                }
            )
        }
    )


# --- per-plan band maps ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BandMaps:
    """A v1 planning band of one floor plan (built once per plan, `band_maps`)."""

    free: np.ndarray
    """(H, W) bool floor-plan free space (the plan's own array)."""
    band_px: float
    """Least clearance of a band cell, px."""
    pmap: PlanningMap
    """Planning map whose `safe` grid is the band (clearance >= band_px): RRT*'s validity and the start
    test read it, every path lies in it."""
    clearance: np.ndarray
    """(H, W) float64 clearance v1's pure pursuit slows by, px."""


_BANDS: GridCache[BandMaps] = GridCache()
"""Band maps of recent plans, by the identity of the (read-only) free array, band_px and the offset."""


def band_maps(free: np.ndarray, band_px: float, clearance_offset_px: float) -> BandMaps:
    """The planning band of a plan: cells at least band_px from every wall [MD-v1].

    v1 thresholds OpenCV's exact distance transform, the distance from a cell centre to the nearest
    obstacle cell centre (`mm_planner.py:496-507`), which is our `planner._clearance`.

    Args:
        free: (H, W) bool floor-plan free space (e.g. `env.plan.free`).
        band_px: least clearance of a band cell, px.
        clearance_offset_px: subtracted from the clearance the controller reads, px (the frontier expert's
            controller reads the environment's 3 px grid, `explore_only.py:644-650`).

    Returns:
        The cached or newly built BandMaps.
    """

    def build() -> BandMaps:
        margin = 2.0
        # safe = clearance > inflate + margin, i.e. >= band_px on the sqrt-of-integer clearance values
        return BandMaps(
            free=free,
            band_px=float(band_px),
            pmap=build_planning_map(free, band_px - margin - 1e-6, margin),
            clearance=_clearance(free) - clearance_offset_px,
        )

    return _BANDS.get(free, (float(band_px), float(clearance_offset_px)), build)


ENTRY_WINDOW_PX = 24
"""The entry mode drives to the clearest band cell within this many px (in x and y) of the robot
(`_snap_to_clear`, window max(12, 3 x 8), `explore_only.py:89-148,936-939`) [MD-v1]."""


def clearest_band_cell(band: BandMaps, xy: np.ndarray) -> np.ndarray:
    """Centre of the band cell of largest clearance within ENTRY_WINDOW_PX of xy (the nearest band cell
    when that window holds none) [MD-v1].

    Args:
        band: the band maps.
        xy: (2,) px position (x, y).

    Returns:
        (2,) px cell centre (x, y).
    """
    H, W = band.free.shape
    r, c = cell_of(band.pmap, xy)
    w = ENTRY_WINDOW_PX
    r0, r1, c0, c1 = max(r - w, 0), min(r + w + 1, H), max(c - w, 0), min(c + w + 1, W)
    score = np.where(band.pmap.safe[r0:r1, c0:c1], band.clearance[r0:r1, c0:c1], -np.inf)
    i = int(np.argmax(score))
    if not np.isfinite(score.flat[i]):
        return snap_to_safe(band.pmap, xy)[0]
    dr, dc = divmod(i, c1 - c0)
    return np.array([c0 + dc + 0.5, r0 + dr + 0.5])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class V1PurePursuit:
    """v1's path tracker: a speed floor of 5.8 px/s and a 22 px lookahead that cuts corners [MD-v1].

    Our own reading of `controller/simple.py:47-162`: the pursued point is the farthest path vertex ahead
    of the robot within PP_LOOKAHEAD_PX of arc past the progress cursor; speed falls with the heading
    error and the clearance but never below PP_V_MIN, and the robot never turns in place; a heading error
    that stays large on one side for PP_SPIN_STEPS steps caps the turn rate and lengthens the lookahead
    for a while (v1's spin break). v1's push away from walls below PP_CLEAR_STOP_PX changes the pursued
    point after the heading error was computed, so it has no effect; only its speed drop is kept.

    Args:
        robot: robot limits (v_max px/s, omega_max rad/s).
        clear_slow_px: clearance below which the speed scales down, px.
    """

    def __init__(self, robot: RobotParams, clear_slow_px: float) -> None:
        self.robot = robot
        self.clear_slow_px = float(clear_slow_px)
        self.reset()

    def reset(self) -> None:
        """Forget the path progress and the spin state."""
        self._path: np.ndarray | None = None
        self._cursor = 0
        self._prev_alpha = 0.0
        self._spin_streak = 0
        self._spin_cooldown = 0

    def action(self, pose: np.ndarray, path: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        """One action along a path.

        Args:
            pose: (3,) (x px, y px, theta rad).
            path: (P, 2) px waypoints, P >= 2.
            clearance: (H, W) px clearance the speed scales with.

        Returns:
            (2,) (v px/s, omega rad/s), v >= PP_V_MIN.
        """
        r = self.robot
        q = np.asarray(pose[:2], dtype=np.float64)
        L = PP_SPIN_LOOKAHEAD_PX if self._spin_cooldown > 0 else PP_LOOKAHEAD_PX
        nearest = int(np.argmin(np.hypot(*(path - q).T)))
        if path is not self._path:
            self._path, self._cursor = path, nearest
        self._cursor = min(max(self._cursor, nearest), len(path) - 2)
        heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
        pursued, arc = self._cursor + 1, 0.0
        for i in range(self._cursor, len(path) - 1):
            arc += float(np.hypot(*(path[i + 1] - path[i])))
            if float((path[i + 1] - q) @ heading) >= 0.0:
                pursued = i + 1
                if arc >= L:
                    break
        d = path[pursued] - q
        alpha = _wrap(math.atan2(d[1], d[0]) - pose[2])
        self._spin_streak = (
            self._spin_streak + 1 if abs(alpha) > PP_SPIN_ANGLE_RAD and alpha * self._prev_alpha > 0 else 0
        )
        self._prev_alpha = alpha
        if self._spin_streak >= PP_SPIN_STEPS:
            self._spin_cooldown = PP_SPIN_COOLDOWN_STEPS
        if self._spin_cooldown > 0:
            self._spin_cooldown -= 1
        w_cap = PP_SPIN_OMEGA_MAX if self._spin_cooldown > 0 else r.omega_max
        s = math.sin(abs(alpha))
        v = max(PP_V_MIN, r.v_max * max(0.2, 1.0 - 1.5 * abs(alpha) / math.pi))
        clr = float(clearance[cell_of_grid(clearance, q)])
        v = 0.6 * PP_V_MIN if clr <= PP_CLEAR_STOP_PX else v * max(0.2, clr / max(self.clear_slow_px, 1e-6))
        v_turn = r.v_max if abs(alpha) < 1e-3 else w_cap * L / (2.0 * max(1e-6, s))
        v_curv = PP_KAPPA_V_GAIN / (2.0 * s / L + 1e-6)
        v = max(PP_V_MIN, min(v, v_turn, v_curv, r.v_max))
        return np.array([v, float(np.clip(2.0 * v * math.sin(alpha) / L, -w_cap, w_cap))])


def cell_of_grid(grid: np.ndarray, xy: np.ndarray) -> tuple[int, int]:
    """(row, col) of the cell holding xy, clipped into the grid."""
    H, W = grid.shape
    return min(max(int(math.floor(xy[1])), 0), H - 1), min(max(int(math.floor(xy[0])), 0), W - 1)


class V1BandNavigator(Navigator):
    """v1's goal driver: RRT* on the planning band and v1's pure pursuit (`planning_band`) [MD-v1].

    A path is replanned when there is none or the goal moved more than REPLAN_GOAL_SHIFT_PX; unlike ours,
    never because the robot left it (`mm_planner.py:647-655`), so the robot drifts off the path and out of
    the band, and only the next replan starts from there. From a start outside the band:

    - `entry=True` (the frontier expert, `explore_only.py:934-949`): drive straight to the nearest band cell;
      plans snap start and goal into the band (`explore_only.py:955-967`, our `plan_path` snapping);
    - `deadlock=True` (the hybrids, `deadlock_on_failed_plan`): every RRT* edge from the start fails
      (`rrt_star.py:69-70`), the planner returns [start, goal] (99-100), the path is rejected
      (`mm_planner.py:1005`) and the action is None (1018, 1035), which the evaluation sends as (0, 0)
      (`eval_track.py:79-81`). We detect the start directly, without calling OMPL, keep no path, set
      `blocked` and return (0, 0) with status 'moving' (v1 keeps its goal and tries again next step);
    - neither: our planner snaps the start into the band.

    Args:
        p: planner parameters.
        robot: robot limits.
        rng: source of the RRT* seeds.
        band_px: least clearance of a band cell, px.
        clearance_offset_px: see `band_maps`.
        clear_slow_px: the controller's slow-down clearance, px.
        entry: drive into the band first when outside it.
        deadlock: fail every plan from outside the band.
    """

    def __init__(
        self,
        p: PlannerParams,
        robot: RobotParams,
        rng: np.random.Generator,
        *,
        band_px: float,
        clearance_offset_px: float,
        clear_slow_px: float,
        entry: bool,
        deadlock: bool,
    ) -> None:
        if entry and deadlock:
            raise ValueError("V1BandNavigator: entry and deadlock exclude each other")
        self.band_px = float(band_px)
        self.clearance_offset_px = float(clearance_offset_px)
        self.entry = entry
        self.deadlock = deadlock
        self.controller = V1PurePursuit(robot, clear_slow_px)
        self.blocked = False
        super().__init__(p, robot, rng)

    def reset(self) -> None:
        """Forget the path and the controller state."""
        super().reset()
        self.controller.reset()
        self.blocked = False

    def band(self, maps: PlanMaps) -> BandMaps:
        """The band maps of the plan `maps` belongs to."""
        return band_maps(maps.free, self.band_px, self.clearance_offset_px)

    def in_band(self, maps: PlanMaps, xy: np.ndarray) -> bool:
        """Whether position xy (px) lies on the planning band."""
        return bool(self.band(maps).pmap.safe[cell_of(self.band(maps).pmap, xy)])

    def drive(self, pose: np.ndarray, goal: np.ndarray, maps: PlanMaps) -> tuple[np.ndarray, str]:
        """One action towards a goal (see the class docstring; statuses as `Navigator.drive`)."""
        p = self.p
        band = self.band(maps)
        goal = np.asarray(goal, dtype=np.float64)
        xy = np.asarray(pose[:2], dtype=np.float64)
        if float(np.hypot(*(goal - xy))) < p.goal_tolerance_px:
            return np.zeros(2), "reached"
        inside = bool(band.pmap.safe[cell_of(band.pmap, xy)])
        if not inside and self.entry:
            self.path, self.goal, self.seg = None, None, 0
            entry = np.stack([xy, clearest_band_cell(band, xy)])
            return self.controller.action(pose, entry, band.clearance), "moving"
        if self._needs_plan(xy, goal):
            if not inside and self.deadlock:
                self.path, self.goal, self.seg = None, None, 0
                self.blocked = True
                return np.zeros(2), "moving"
            self.path = plan_path(band.pmap, xy, goal, p, self.rng)
            self.goal = goal.copy()
            self.seg = 0
            self.plans += 1
            if self.path is None:
                return np.zeros(2), "unreachable"
        assert self.path is not None
        return self.controller.action(pose, self.path, band.clearance), "moving"

    def _needs_plan(self, xy: np.ndarray, goal: np.ndarray) -> bool:
        if self.path is None or self.goal is None:
            return True
        return float(np.hypot(*(goal - self.goal))) > REPLAN_GOAL_SHIFT_PX


class V1Recovery:
    """The hybrids' recovery timers, as far as they move a deadlocked robot (`deadlock_on_failed_plan`).

    Per step (`mm_planner.py:845-860,1028-1035`): (1) before the replan, a recovery starts when the
    cooldown is over, none is running, and fewer than NEW_CELLS_MIN cells were newly seen over the last
    NEW_CELLS_WINDOW steps or the robot stalled STALL_STEPS steps; its straight path is thrown away by the
    replan of the same step (992), so it moves nothing. (2) A recovery ends at its goal, at its path's end,
    or after RECOVER_TIMEOUT_STEPS, and the cooldown of RECOVER_COOLDOWN_STEPS begins (767-782). (3) After
    the replan, a step without a path counts; at NO_PATH_TRIGGER of them, with no recovery running, a
    recovery starts and its straight path [robot, goal] (733-738, 759-762) is driven this step: the one
    move a deadlocked robot makes, which the next replan throws away again (992) unless it reached the band.

    DEVIATION [MD-v1] mm_planner.py:688-696,1011-1017: v1 also adds visit penalties around the recent track
    and failed goals, and a recovery changes its goal hold; our visit counts are the environment's, so
    neither is modelled. Newly seen cells are counted on `env.seen` (`env.seen_count`).
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new episode: no recovery, no cooldown, no history."""
        self.recovering = False
        self.goal: np.ndarray | None = None
        self.deadline = -1
        self.cooldown_until = -1
        self.no_path_steps = 0
        self.interrupt()

    def interrupt(self) -> None:
        """Another controller drove in between: forget the motion history (timers are in env steps)."""
        self.stall_steps = 0
        self._prev_xy: np.ndarray | None = None
        self._seen_count: int | None = None
        self._new_cells: deque[int] = deque(maxlen=NEW_CELLS_WINDOW)
        self._track: deque[np.ndarray] = deque(maxlen=RECOVER_RETREAT_STEPS + 1)

    def before_plan(self, env, nav: V1BandNavigator, maps: PlanMaps, rng: np.random.Generator) -> None:
        """Steps (1) and (2): update the stall counters, maybe start a recovery, maybe end one."""
        xy = np.asarray(env.pose[:2], dtype=np.float64)
        moved = 0.0 if self._prev_xy is None else float(np.hypot(*(xy - self._prev_xy)))
        self.stall_steps = self.stall_steps + 1 if moved < STALL_EPS_PX else 0
        self._prev_xy = xy.copy()
        self._track.append(xy.copy())
        count = env.seen_count
        self._new_cells.append(0 if self._seen_count is None else max(0, count - self._seen_count))
        self._seen_count = count
        stalled = sum(self._new_cells) < NEW_CELLS_MIN or self.stall_steps >= STALL_STEPS
        if env.t >= self.cooldown_until and not self.recovering and stalled:
            self._start(env, nav, maps, rng)
        if self.recovering:
            assert self.goal is not None
            at_goal = float(np.hypot(*(xy - self.goal))) < RECOVER_DONE_PX
            path_done = nav.path is not None and float(np.hypot(*(nav.path[-1] - xy))) < RECOVER_DONE_PX
            if at_goal or path_done or env.t >= self.deadline:
                self.recovering = False
                self.goal = None
                self.cooldown_until = env.t + RECOVER_COOLDOWN_STEPS

    def after_plan(
        self, env, nav: V1BandNavigator, maps: PlanMaps, rng: np.random.Generator, action: np.ndarray
    ) -> np.ndarray:
        """Step (3): the action to send, the recovery's one move when it starts on a blocked step."""
        self.no_path_steps = self.no_path_steps + 1 if nav.blocked else 0
        if not nav.blocked or self.recovering or self.no_path_steps < NO_PATH_TRIGGER:
            return action
        self._start(env, nav, maps, rng)
        if not self.recovering:
            return action
        assert self.goal is not None
        xy = np.asarray(env.pose[:2], dtype=np.float64)
        return nav.controller.action(env.pose, np.stack([xy, self.goal]), nav.band(maps).clearance)

    def _start(self, env, nav: V1BandNavigator, maps: PlanMaps, rng: np.random.Generator) -> None:
        """Choose a recovery goal (`mm_planner.py:698-765`); v1's plan towards it always exists."""
        goal = self._goal(env, nav.band(maps), rng)
        if goal is None:
            return
        self.recovering = True
        self.goal = goal
        self.deadline = env.t + RECOVER_TIMEOUT_STEPS

    def _goal(self, env, band: BandMaps, rng: np.random.Generator) -> np.ndarray | None:
        H, W = band.free.shape
        xy = np.asarray(env.pose[:2], dtype=np.float64)
        ang = rng.uniform(-math.pi, math.pi, RECOVER_CANDIDATES)
        rad = rng.uniform(*RECOVER_RADIUS_PX, RECOVER_CANDIDATES)
        cand = xy + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
        inside = (cand[:, 0] >= 0) & (cand[:, 0] < W) & (cand[:, 1] >= 0) & (cand[:, 1] < H)
        cand = cand[inside]
        cells = np.floor(cand).astype(np.int64)
        cand = cand[band.pmap.safe[cells[:, 1], cells[:, 0]]]
        if len(cand) == 0:
            return self._track[0].copy() if len(self._track) > 1 else None
        cells = np.floor(cand).astype(np.int64)
        recent = np.array(list(self._track)[-RECOVER_RETREAT_STEPS:])
        near = (np.hypot(*(cand[:, None, :] - recent[None, :, :]).transpose(2, 0, 1)) <= RECOVER_AWAY_PX).any(
            1
        )
        w_clear, w_away, w_visits = RECOVER_SCORE
        score = (
            w_clear * band.clearance[cells[:, 1], cells[:, 0]]
            + w_away * (~near)
            - w_visits * np.asarray(env.visits)[cells[:, 1], cells[:, 0]]
        )
        return cand[int(np.argmax(score))].copy()


class V1NearestFrontierExplorer(FrontierExplorer):
    """v1's frontier choice: the nearest frontier, plus a visit and a tabu term (`expert_profiles_v1`).

    `mm_planner.py:294-356` (`use_simple_nearest`): per 8-connected frontier component of at least
    min_area_cells pixels, its pixel nearest the robot; points nearer than exclusion_px are skipped; the
    point is pushed min(12, 0.15 gain_radius) px further from the robot; cost = NEAREST_W_DIST distance +
    NEAREST_W_VISIT (mean visits within max(8, gain_radius // 6) px) + NEAREST_W_TABU tabu, the tabu term
    1 - d / NEAREST_TABU_RADIUS_PX (>= 0) with d the distance to the nearest of the last
    NEAREST_RECENT_GOALS goals. The cheapest point, moved onto the safe grid, is the goal. Reached goals are
    not excluded (v1 has no such list; its exclusion radius plays that part); goals the planner could not
    reach are. With no candidate, our scored choice is the fallback.

    DEVIATION [MD-v1] mm_planner.py:264-278,332: v1 keeps only frontier pixels its flood fill reaches
    through seen free space, and counts visits per field-of-view pass; we keep the candidates whose goal is
    in the robot's component and use the environment's footprint visit counts.

    Args:
        profile: the script's frontier parameters.
        (the rest as `FrontierExplorer`)
    """

    def __init__(self, profile: NearestFrontierProfile, *args, **kwargs) -> None:
        self.profile = profile
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        """Forget the recent goals too."""
        super().reset()
        self.recent: deque[np.ndarray] = deque(maxlen=NEAREST_RECENT_GOALS)

    def _excluded(self, g: np.ndarray) -> bool:
        tol = 2.0 * self.planner.goal_tolerance_px
        return any(float(np.hypot(*(g - h))) < tol for h in self._rejected)

    def _best_goal(self, xy, seen, visits, free, pmap, fmap, boxes) -> tuple[np.ndarray, str]:
        pr = self.profile
        # The window aligned as the fallback wants it: its extra rows and columns above and to the left hold
        # no frontier cell, so the labels (numbered in raster order) and every choice below are unchanged.
        window = frontier_window(seen, free, align=self.p.block_px, box=boxes[0])
        mask, r0, c0 = window
        labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
        if n > 0:
            ys, xs = np.nonzero(mask)
            lab = labels[ys, xs]
            ys, xs = ys + r0, xs + c0
            d = np.hypot(xs - xy[0], ys - xy[1])
            area = np.bincount(lab, minlength=n + 1)
            order = np.lexsort((d, lab))
            first = order[np.unique(lab[order], return_index=True)[1]]
            first = first[(area[lab[first]] >= pr.min_area_cells) & (d[first] >= pr.exclusion_px)]
            if len(first):
                pts = np.stack([xs[first], ys[first]], axis=1) + 0.5
                dist = d[first]
                push = min(12.0, 0.15 * pr.gain_radius_px)
                pts = pts + (pts - xy) / (np.hypot(*(pts - xy).T)[:, None] + 1e-6) * push
                H, W = free.shape
                pts[:, 0] = np.clip(pts[:, 0], 0.0, W - 1e-6)
                pts[:, 1] = np.clip(pts[:, 1], 0.0, H - 1e-6)
                cost = NEAREST_W_DIST * dist + NEAREST_W_VISIT * self._local_visits(visits, pts)
                if self.recent:
                    rec = np.array(self.recent)
                    dmin = np.hypot(*(pts[:, None, :] - rec[None]).transpose(2, 0, 1)).min(axis=1)
                    cost = cost + NEAREST_W_TABU * np.maximum(0.0, 1.0 - dmin / NEAREST_TABU_RADIUS_PX)
                start, _ = snap_to_safe(pmap, xy)
                for i in np.argsort(cost, kind="stable"):
                    g, moved = snap_to_safe(pmap, pts[i])
                    if (
                        moved <= self.planner.goal_snap_px
                        and reachable(pmap, start, g)
                        and not self._excluded(g)
                    ):
                        self.recent.append(g.copy())
                        return g, "frontier"
        return super()._best_goal(xy, seen, visits, free, pmap, fmap, boxes, window)

    def _local_visits(self, visits: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Mean visit count in a disc of max(8, gain_radius // 6) px around each point."""
        r = max(8, int(self.profile.gain_radius_px) // 6)
        H, W = visits.shape
        k = np.arange(-r, r + 1)
        disc = k[:, None] ** 2 + k[None, :] ** 2 <= r * r
        out = np.zeros(len(pts))
        for i, (x, y) in enumerate(np.floor(pts).astype(np.int64)):
            r0, r1, c0, c1 = max(y - r, 0), min(y + r + 1, H), max(x - r, 0), min(x + r + 1, W)
            window = disc[r0 - (y - r) : r1 - (y - r), c0 - (x - r) : c1 - (x - r)]
            out[i] = float(np.asarray(visits)[r0:r1, c0:c1][window].mean())
        return out


# --- the experts ----------------------------------------------------------------------------------------


class _V1Switches:
    """Reads the expert-side switches of `world.variant` once."""

    def _init_switches(self, world: WorldParams) -> None:
        v = world.variant
        self.v1_band = bool(v.planning_band)
        self.v1_deadlock = bool(v.deadlock_on_failed_plan)
        self.v1_no_track = bool(v.track_never_entered)
        self.v1_drop = bool(v.reacquire_dropped)
        self.v1_profiles = bool(v.expert_profiles_v1)


class _V1Explorer(_V1Switches, Expert):
    """The frontier choice of v1's profiles (`expert_profiles_v1`), shared by all three v1 experts."""

    def _make_explorer(self) -> FrontierExplorer:
        if not self.v1_profiles:
            return super()._make_explorer()
        return V1NearestFrontierExplorer(
            NEAREST_PROFILES[self.k], self.p.frontier, self.p.planner, self.world.sensor.radius_px, self.rng
        )


class _V1ReacquireRules(_V1Switches, UncertaintyHybridExpert):
    """v1's reacquire rules over our chase (`mm_planner.py:878-963`)."""

    def _reset_mode(self) -> None:
        super()._reset_mode()
        self.dropped: set[int] = set()

    def candidates(self, env) -> np.ndarray:
        """(J,) bool, our candidates less the targets dropped for good (`_dead_ids`, `mm_planner.py:823`)."""
        cand = super().candidates(env)
        if self.dropped:
            cand[list(self.dropped)] = False
        return cand

    def _still_chased(self, env, cand: np.ndarray) -> bool:
        if not self.v1_no_track:
            return super()._still_chased(env, cand)
        # [MD-v1] mm_planner.py:839,878-889: re-detection never registers ('newly tracked' is empty), so a
        # chase ends only when its target stops existing (or by the timeout)
        return bool(env.exist[self.target]) and self.target not in self.dropped

    def _lock(self, env, cand: np.ndarray) -> int:
        if not self.v1_profiles:
            return super()._lock(env, cand)
        # [MD-v1] mm_planner.py:902-907: the stalest candidate, ties to the larger index
        stale = np.where(env.last_detect_t >= 0, env.t - env.last_detect_t, np.iinfo(np.int64).max)
        idx = np.flatnonzero(cand)
        return int(max(zip(stale[idx].tolist(), idx.tolist(), strict=True))[1])

    def _give_up(self, env, j: int) -> None:
        if not self.v1_drop:
            return super()._give_up(env, j)
        # [MD-v1] mm_planner.py:941-962: dropped for good when not tracked now (always, with
        # track_never_entered; else: not detected now), ever seen and step >= 20; otherwise released
        tracked_now = False if self.v1_no_track else bool(env.detected[j])
        if not tracked_now and env.last_detect_t[j] >= 0 and env.t >= DROP_WARMUP_STEPS:
            self.dropped.add(j)
        return None


class _V1Chaser(_V1ReacquireRules):
    """The reacquire of the track expert's coordinator (driven by `V1TimeHybridExpert`, never alone)."""

    def __init__(self, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> None:
        self._init_switches(world)
        super().__init__(p, world, rng)


class _V1Hybrid(_V1Explorer):
    """The band navigator and the recovery of v1's hybrids (`planning_band`, `deadlock_on_failed_plan`)."""

    def _make_navigator(self) -> Navigator:
        if not self.v1_band:
            return super()._make_navigator()
        return V1BandNavigator(
            self.p.planner,
            self.world.robot,
            self.rng,
            band_px=HYBRID_BAND_PX,
            clearance_offset_px=0.0,
            clear_slow_px=HYBRID_BAND_PX,
            entry=False,
            deadlock=self.v1_deadlock,
        )

    def _reset_mode(self) -> None:
        super()._reset_mode()
        self.recovery = V1Recovery() if self.v1_deadlock else None

    def _interrupt(self) -> None:
        super()._interrupt()
        if self.v1_band:
            # a takeover replans from where the robot stands (v1 has no off-path test to do it)
            self.nav.path, self.nav.goal = None, None
            self.nav.controller.reset()
        if self.recovery is not None:
            self.recovery.interrupt()

    def _act(self, env) -> np.ndarray:
        return self._with_recovery(env, super()._act)

    def _with_recovery(self, env, act) -> np.ndarray:
        """The action of `act(env)` under the deadlock: (0, 0) without a path outside the band, except the
        recovery's one move (`V1Recovery`)."""
        if self.recovery is None:
            return act(env)
        assert self._maps is not None and isinstance(self.nav, V1BandNavigator)
        self.nav.blocked = False
        self.recovery.before_plan(env, self.nav, self._maps, self.rng)
        action = act(env)
        if self.nav.path is None and not self.nav.in_band(self._maps, env.pose[:2]):
            # [MD-v1] mm_planner.py:1035: every v1 action comes from a path, and from outside the band
            # there is none, whatever the mode (our track steering and chase turns included)
            self.nav.blocked = True
            action = np.zeros(2)
        return self.recovery.after_plan(env, self.nav, self._maps, self.rng, action)


class V1FrontierExpert(_V1Explorer, FrontierExpert):
    """pi_1 as v1's `explore_only.Coordinator` drives it [MD-v1].

    `planning_band`: a band of FRONTIER_BAND_PX, v1's pure pursuit, and the entry mode (outside the band it
    drives straight into it, so it is never deadlocked). `expert_profiles_v1`: nearest frontier with tabu,
    goal hold 10, RRT* 700 iterations with step 20.
    """

    def __init__(self, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> None:
        self._init_switches(world)
        super().__init__(v1_expert_params(0, p) if self.v1_profiles else p, world, rng)

    def _make_navigator(self) -> Navigator:
        if not self.v1_band:
            return super()._make_navigator()
        return V1BandNavigator(
            self.p.planner,
            self.world.robot,
            self.rng,
            band_px=FRONTIER_BAND_PX,
            clearance_offset_px=ENV_KEEPOUT_PX,
            clear_slow_px=PP_CLEAR_SLOW_PX,
            entry=True,
            deadlock=False,
        )


class V1UncertaintyHybridExpert(_V1Hybrid, _V1ReacquireRules):
    """pi_2 as v1's `mm_planner.Coordinator` with the REACQ_STRONG profile drives it [MD-v1].

    Every switch of the module applies (table in the module docstring); the chase itself (ellipse goal,
    facing, scanning) is ours.
    """

    def __init__(self, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> None:
        self._init_switches(world)
        super().__init__(v1_expert_params(1, p) if self.v1_profiles else p, world, rng)


class V1TimeHybridExpert(_V1Hybrid, TimeHybridExpert):
    """pi_3 as v1's `mm_planner.Coordinator` with the TRACK_STRONG profile drives it [MD-v1].

    `track_never_entered`: no detection is ever new (`mm_planner.py:839`: the environment's update step
    is one behind the planner's step count when the planner runs, `eval_track.py:78-83`), so TRACK is never
    entered. `expert_profiles_v1`: the same coordinator also reacquires, with the track profile's triggers
    (`_V1Chaser`, sigma TRACK_SIGMA_PX, stale TRACK_STALE_STEPS), before any tracking
    (`mm_planner.py:911-913`); the tracking circle's radius is clip(20 sigma, 8, 35) px.
    """

    def __init__(self, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> None:
        self._init_switches(world)
        super().__init__(v1_expert_params(2, p) if self.v1_profiles else p, world, rng)
        self.chaser: _V1Chaser | None = None
        if self.v1_profiles:
            self.chaser = _V1Chaser(_time_chaser_params(self.p), world, rng)
            self.chaser.nav, self.chaser.explorer = self.nav, self.explorer

    def _reset_mode(self) -> None:
        super()._reset_mode()
        if getattr(self, "chaser", None) is not None:
            self.chaser._reset_mode()

    def _new_detections(self, det: np.ndarray, prev: np.ndarray) -> np.ndarray:
        if self.v1_no_track:
            return np.zeros_like(det)
        return super()._new_detections(det, prev)

    def _track_radius_px(self, env, j: int) -> float:
        if not self.v1_profiles:
            return super()._track_radius_px(env, j)
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(env.Sigma[j])[-1]), 0.0) + 1e-6)
        return float(np.clip(TRACK_RADIUS_SIGMAS * sigma, *TRACK_RADIUS_CLIP_PX))

    def _act(self, env) -> np.ndarray:
        return self._with_recovery(env, self._coordinator_act)

    def _coordinator_act(self, env) -> np.ndarray:
        """REACQUIRE (the chaser, with the same navigator, explorer, maps and stream) before our modes."""
        if self.chaser is not None:
            self.chaser._maps = self._maps
            action = self.chaser._reacquire(env)
            if action is not None:
                self._mode = self.chaser.mode
                self._prev = np.asarray(env.detected, dtype=bool) & np.asarray(env.exist, dtype=bool)
                return action
        return TimeHybridExpert._act(self, env)


_V1_EXPERTS = (V1FrontierExpert, V1UncertaintyHybridExpert, V1TimeHybridExpert)


def make_v1_expert(k: int, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> Expert | None:
    """The v1 expert with index k when an expert-side switch of `world.variant` is on, else None.

    Args:
        k: expert index in {0, 1, 2} (checked by `make_expert`).
        p: our expert parameters (the v1 profile replaces parts of them, `v1_expert_params`).
        world: world parameters; `world.variant` holds the switches.
        rng: the expert's random stream.

    Returns:
        A fresh V1FrontierExpert, V1UncertaintyHybridExpert or V1TimeHybridExpert, or None when every
        switch in EXPERT_SWITCHES is off (then `make_expert` returns today's class).
    """
    if not any(getattr(world.variant, name) for name in EXPERT_SWITCHES):
        return None
    return _V1_EXPERTS[k](p, world, rng)
