"""The three rule-based experts pi1-pi3 of paper section III-B `subsec:experts` (DESIGN.md section 5).

| k | paper | class | behaviour |
|---|---|---|---|
| 0 | pi_1 | `FrontierExpert` | frontier exploration (`frontier.py`) |
| 1 | pi_2 | `UncertaintyHybridExpert` | chase the most uncertain uncertain-or-stale target, else explore |
| 2 | pi_3 | `TimeHybridExpert` | explore until a new detection, track it for track_steps, explore |

Every expert reaches its goals the same way: RRT* (`planner.py`) on the inflated map, a path that is
reused until the goal moves by more than `replan_goal_px`, the robot leaves it by more than `offpath_px`
or it is finished, and pure pursuit (`pursuit.py`). Per-plan data (inflated map, component labels,
frontier blocks, footprint grid) is computed once per plan (`plan_maps`).

Any expert can take control mid-episode from any state [MD]: on a step that does not follow its own last
step (another controller drove in between) it keeps its goal, path and mode timers (they are in env steps)
but forgets its progress history and which targets it saw on the previous step; on a new environment (or a
reset one) it starts afresh.

`Expert.clone(source, target)` copies an expert's whole state (goal, path, timers, progress history, random
stream) for counterfactual branching [R], sharing the per-plan maps; the copy drives `target` (a
`TrackingEnv.clone()` of `source`) exactly as the original would drive `source`.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from components.experts.frontier import FrontierExplorer, FrontierMap
from components.experts.planner import (
    PlanningMap,
    plan_path,
    planning_map,
    reachable,
    segment_free,
    snap_to_safe,
)
from components.experts.pursuit import guard_action, pure_pursuit, steer_to, turn_towards
from components.plan_cache import GridCache
from components.world import robot as robot_mod
from params.experts import ExpertParams, PlannerParams
from params.world import RobotParams, WorldParams

EXPERT_NAMES = ("explore", "reacquire", "track")
"""Expert names by index k (k = 0, 1, 2 are the paper's pi_1, pi_2, pi_3)."""

K = len(EXPERT_NAMES)
"""Number of experts; every selector, policy embedding and fixed-expert method takes it from here."""

MODES = ("explore", "reacquire", "track")
"""What an expert is doing at a step."""


@dataclass(frozen=True, eq=False)
class PlanMaps:
    """Everything the experts precompute for one floor plan."""

    free: np.ndarray
    """(H, W) bool floor-plan free space (the plan's own array)."""
    pmap: PlanningMap
    """Inflated map, safe grid, labels (`planner.py`)."""
    fmap: FrontierMap
    """Frontier blocks and geodesic grid (`frontier.py`)."""
    footprint_ok: np.ndarray
    """(H, W) bool, cells where the robot footprint fits (`robot.footprint_free_cells`)."""
    key: tuple
    """Parameters the maps were built with."""


_MAPS: GridCache[PlanMaps] = GridCache()
"""Maps of recent plans, by the identity of the (read-only) free array and the key."""


def plan_maps(free: np.ndarray, p: ExpertParams, world: WorldParams) -> PlanMaps:
    """The per-plan expert data, built once per plan and shared by every expert on it.

    Args:
        free: (H, W) bool floor-plan free space (e.g. `env.plan.free`).
        p: expert parameters.
        world: world parameters (robot footprint).

    Returns:
        The cached or newly built PlanMaps.
    """
    key = (
        p.planner.inflate_px,
        p.planner.check_margin_px,
        p.frontier.block_px,
        p.frontier.geodesic_block_px,
        world.robot.footprint_px,
    )

    def build() -> PlanMaps:
        pmap = planning_map(free, p.planner)
        return PlanMaps(
            free=free,
            pmap=pmap,
            fmap=FrontierMap.build(free, pmap, p.frontier),
            footprint_ok=robot_mod.footprint_free_cells(free, world.robot.footprint_px),
            key=key,
        )

    return _MAPS.get(free, key, build)


class Navigator:
    """Drive to a goal: cached RRT* path plus pure pursuit (state: the path and the progress on it).

    Args:
        p: planner parameters.
        robot: robot limits.
        rng: source of the RRT* seeds.
    """

    def __init__(self, p: PlannerParams, robot: RobotParams, rng: np.random.Generator) -> None:
        self.p = p
        self.robot = robot
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        """Forget the path."""
        self.path: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self.seg = 0
        self.plans = 0

    def drive(self, pose: np.ndarray, goal: np.ndarray, maps: PlanMaps) -> tuple[np.ndarray, str]:
        """One action towards a goal, replanning only when needed.

        Args:
            pose: (3,) (x px, y px, theta rad).
            goal: (2,) px goal (x, y).
            maps: per-plan data.

        Returns:
            ((2,) action (v px/s, omega rad/s), status) with status 'moving', 'reached' (within
            goal_tolerance_px of the goal; the action is (0, 0)) or 'unreachable' (no path; the action is
            (0, 0) and the caller should choose another goal).
        """
        p = self.p
        goal = np.asarray(goal, dtype=np.float64)
        xy = np.asarray(pose[:2], dtype=np.float64)
        if float(np.hypot(*(goal - xy))) < p.goal_tolerance_px:
            return np.zeros(2), "reached"
        if self._needs_plan(xy, goal):
            self.path = plan_path(maps.pmap, xy, goal, p, self.rng)
            self.goal = goal.copy()
            self.seg = 0
            self.plans += 1
            if self.path is None:
                return np.zeros(2), "unreachable"
        assert self.path is not None
        action, self.seg = pure_pursuit(pose, self.path, self.seg, p, self.robot)
        if not action.any():
            return action, "reached"
        return guard_action(maps.footprint_ok, pose, action, self.robot), "moving"

    def _needs_plan(self, xy: np.ndarray, goal: np.ndarray) -> bool:
        if self.path is None or self.goal is None:
            return True
        if float(np.hypot(*(goal - self.goal))) > self.p.replan_goal_px:
            return True
        a, b = self.path[self.seg], self.path[self.seg + 1]
        d = b - a
        L2 = float(d @ d)
        s = 0.0 if L2 == 0.0 else min(max(float((xy - a) @ d) / L2, 0.0), 1.0)
        return float(np.hypot(*(a + s * d - xy))) > self.p.offpath_px


class Expert(ABC):
    """Base of the experts: `k`, `name`, `mode`, `reset(env)`, `act(env) -> (2,) (v, omega)`.

    Args:
        p: expert parameters.
        world: world parameters (robot limits, sensor radius).
        rng: the expert's random stream (RRT* seeds, recovery goals).
    """

    k: int = -1
    name: str = ""

    def __init__(self, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.p = p
        self.world = world
        self.rng = rng
        self.nav = self._make_navigator()
        self.explorer = self._make_explorer()
        self._env_id: int | None = None
        self._last_t = -2
        self._mode = "explore"
        self._maps: PlanMaps | None = None

    @property
    def mode(self) -> str:
        """What the expert did at its last step: 'explore', 'reacquire' or 'track'."""
        return self._mode

    def reset(self, env) -> None:
        """Forget every plan and timer and bind to `env` (a new episode).

        Args:
            env: the TrackingEnv (reads `plan`).
        """
        self.nav.reset()
        self.explorer.reset()
        self._reset_mode()
        self._mode = "explore"
        self._env_id = id(env)
        self._last_t = env.t - 1
        self._maps = plan_maps(env.plan.free, self.p, self.world)

    def act(self, env) -> np.ndarray:
        """One action for the current state of `env`.

        Args:
            env: the TrackingEnv (reads pose, t, plan, seen, visits, exist, mu, Sigma, detected,
                last_detect_t).

        Returns:
            (2,) float64 (v px/s, omega rad/s) within the robot's limits.
        """
        if (
            self._env_id != id(env)
            or env.t <= self._last_t
            or self._maps is None
            or self._maps.free is not env.plan.free
        ):
            self.reset(env)
        if env.t != self._last_t + 1:
            self.explorer.interrupt()
            self._interrupt()
        action = self._act(env)
        self._last_t = env.t
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise RuntimeError(f"{self.name} expert produced an invalid action {action!r}")
        r = self.world.robot
        return np.array([min(max(action[0], 0.0), r.v_max), min(max(action[1], -r.omega_max), r.omega_max)])

    def clone(self, source, target) -> Expert:
        """An independent copy of this expert's state, bound to `target` where this one is bound to `source`.

        Goal, path, mode timers, progress history and the random stream are deep-copied (the copy draws the
        RRT* seeds and recovery goals this expert would draw next); the per-plan maps and the params are
        shared. Acting with the copy never changes this expert.

        Args:
            source: the TrackingEnv this expert drives (or has never driven).
            target: the environment the copy drives, normally `source.clone()`.

        Returns:
            The copy; on `target` it continues exactly as this expert would continue on `source`.
        """
        shared = (self._maps, self.p, self.world, self.p.planner, self.p.frontier, self.world.robot)
        new = copy.deepcopy(self, {id(obj): obj for obj in shared if obj is not None})
        if self._env_id == id(source):
            new._env_id = id(target)
        return new

    @abstractmethod
    def _act(self, env) -> np.ndarray:
        """One (v, omega) action of this expert's behaviour, before clipping to the robot's limits."""

    def _make_navigator(self) -> Navigator:
        """The goal driver (path planning and tracking); a world variant swaps it (`mattdiff_v1.py`)."""
        return Navigator(self.p.planner, self.world.robot, self.rng)

    def _make_explorer(self) -> FrontierExplorer:
        """The frontier goal selector; a world variant swaps it (`mattdiff_v1.py`)."""
        return FrontierExplorer(self.p.frontier, self.p.planner, self.world.sensor.radius_px, self.rng)

    def _reset_mode(self) -> None:  # noqa: B027 - optional hook, empty by default
        """Clear the mode state of a subclass (a new episode)."""

    def _interrupt(self) -> None:  # noqa: B027 - optional hook, empty by default
        """Another controller drove in between: drop what depends on the previous step."""

    def _explore(self, env) -> np.ndarray:
        """One frontier-exploration action (pi1's behaviour, shared by the hybrids)."""
        self._mode = "explore"
        maps = self._maps
        assert maps is not None
        pose = env.pose
        self.explorer.observe(pose)
        for _ in range(4):
            goal = self.explorer.select(
                pose, env.seen, env.visits, maps.free, maps.pmap, maps.fmap, env.seen_box, env.visits_box
            )
            action, status = self.nav.drive(pose, goal, maps)
            if status == "moving":
                return action
            if status == "unreachable":
                self.explorer.reject(goal)
            else:
                self.explorer.reached(goal)
        return np.array([0.0, self.world.robot.omega_max])

    def _goto(self, env, goal: np.ndarray) -> tuple[np.ndarray, str]:
        """Drive towards a goal with the shared navigator."""
        assert self._maps is not None
        return self.nav.drive(env.pose, goal, self._maps)


class FrontierExpert(Expert):
    """pi_1 (k = 0): frontier exploration; mode is always 'explore'."""

    k = 0
    name = EXPERT_NAMES[0]

    def _act(self, env) -> np.ndarray:
        return self._explore(env)


def viewpoint_goal(
    maps: PlanMaps, robot_xy: np.ndarray, mu: np.ndarray, offsets: np.ndarray, p: PlannerParams
) -> np.ndarray | None:
    """The candidate viewpoint nearest the robot that is reachable and sees the point mu.

    Args:
        maps: per-plan data.
        robot_xy: (2,) px robot position (x, y).
        mu: (2,) px point to look at (a belief mean).
        offsets: (M, 2) px candidate offsets from mu, in order of preference groups (all are tried).
        p: planner parameters (goal_snap_px).

    Returns:
        (2,) px goal on the safe grid with a free line of sight to mu on the floor plan, or None.
    """
    H, W = maps.free.shape
    start, _ = snap_to_safe(maps.pmap, robot_xy)
    cands = mu[None, :] + offsets
    cands[:, 0] = np.clip(cands[:, 0], 0.0, W - 1e-6)
    cands[:, 1] = np.clip(cands[:, 1], 0.0, H - 1e-6)
    order = np.argsort(np.hypot(*(cands - robot_xy).T))
    target = np.clip(mu, [0.0, 0.0], [W - 1e-6, H - 1e-6])
    for i in order:
        g, moved = snap_to_safe(maps.pmap, cands[i])
        if moved > p.goal_snap_px or not reachable(maps.pmap, start, g):
            continue
        d = target - g
        n = float(np.hypot(*d))
        end = target if n < 3.0 else target - d * (3.0 / n)
        if segment_free(maps.free, g, end):
            return g
    return None


def _sees(maps: PlanMaps, pose: np.ndarray, mu: np.ndarray, radius_px: float) -> bool:
    """Whether mu is within radius_px of the robot with a free straight line to it."""
    H, W = maps.free.shape
    if not (0.0 <= mu[0] < W and 0.0 <= mu[1] < H):
        return False
    return float(np.hypot(*(mu - pose[:2]))) <= radius_px and segment_free(maps.free, pose[:2], mu)


class UncertaintyHybridExpert(Expert):
    """pi_2 (k = 1): reacquire uncertain or stale targets, else explore [MD].

    A target is chased when it was detected at least once, exists, is not resting, and its larger belief
    std exceeds sigma_max_px or it has not been detected for more than stale_steps. The most uncertain such
    target (largest covariance eigenvalue) is chased: the goal is the point of its `ellipse_sigmas`-sigma
    belief ellipse (pulled within 0.8 sensor radii of the mean) nearest the robot with a line of sight to the
    mean; at the goal the robot faces the mean and then scans by turning. The chase ends when the target no
    longer qualifies (it was re-detected) or after give_up_steps, after which that target rests for
    give_up_steps. Mode 'reacquire' while chasing, 'explore' otherwise.
    """

    k = 1
    name = EXPERT_NAMES[1]

    def _reset_mode(self) -> None:  # noqa: B027 - optional hook, empty by default
        self.target: int | None = None
        self._chase_t0 = 0
        self._goal: np.ndarray | None = None
        self._goal_mu: np.ndarray | None = None
        self._rest_until: dict[int, int] = {}

    def candidates(self, env) -> np.ndarray:
        """(J,) bool, the targets that qualify for a chase at this step."""
        q = self.p.uncertainty
        std = np.sqrt(np.linalg.eigvalsh(env.Sigma)[:, -1])
        rest = np.array([self._rest_until.get(j, -1) > env.t for j in range(len(env.exist))])
        ever = env.last_detect_t >= 0
        return (
            env.exist & ever & ~rest & ((std > q.sigma_max_px) | (env.t - env.last_detect_t > q.stale_steps))
        )

    def _act(self, env) -> np.ndarray:
        action = self._reacquire(env)
        return self._explore(env) if action is None else action

    def _reacquire(self, env) -> np.ndarray | None:
        """One chase action, or None when no target is chased at this step."""
        q = self.p.uncertainty
        cand = self.candidates(env)
        if self.target is not None:
            if not self._still_chased(env, cand):
                self.target = None
            elif env.t - self._chase_t0 >= q.give_up_steps:
                self._give_up(env, self.target)
                self.target = None
                cand = self.candidates(env)
        if self.target is None and cand.any():
            self.target = self._lock(env, cand)
            self._chase_t0 = env.t
            self._goal = None
        if self.target is None:
            return None
        self._mode = "reacquire"
        return self._chase(env, self.target)

    def _still_chased(self, env, cand: np.ndarray) -> bool:
        """Whether the chase of `self.target` goes on: the target still qualifies (it was not re-detected)."""
        return bool(cand[self.target])

    def _lock(self, env, cand: np.ndarray) -> int:
        """The target to chase among the (J,) bool candidates: the most uncertain (largest eigenvalue)."""
        lam = np.linalg.eigvalsh(env.Sigma)[:, -1]
        return int(np.argmax(np.where(cand, lam, -np.inf)))

    def _give_up(self, env, j: int) -> None:
        """A chase of target j timed out: the target rests for give_up_steps."""
        self._rest_until[j] = env.t + self.p.uncertainty.give_up_steps

    def _chase(self, env, j: int) -> np.ndarray:
        maps = self._maps
        assert maps is not None
        mu = np.asarray(env.mu[j], dtype=np.float64)
        pp = self.p.planner
        if (
            self._goal is None
            or self._goal_mu is None
            or float(np.hypot(*(mu - self._goal_mu))) > pp.replan_goal_px
        ):
            self._goal = self._ellipse_goal(env, mu, env.Sigma[j])
            self._goal_mu = mu.copy()
            if self._goal is None:
                self._rest_until[j] = env.t + self.p.uncertainty.give_up_steps
                self.target = None
                return self._explore(env)
        action, status = self._goto(env, self._goal)
        if status == "moving":
            return action
        if status == "unreachable":
            self._goal = None
            return turn_towards(env.pose, mu, self.world.robot)
        face = turn_towards(env.pose, mu, self.world.robot)
        if abs(face[1]) * self.world.robot.tau > 0.1:
            return face
        return np.array([0.0, self.world.robot.omega_max])

    def _ellipse_goal(self, env, mu: np.ndarray, Sigma: np.ndarray) -> np.ndarray | None:
        """Viewpoint on the belief ellipse (then on smaller ones) with a line of sight to mu."""
        lam, vec = np.linalg.eigh(np.asarray(Sigma, dtype=np.float64))
        phi = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
        unit = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        ring = self.p.uncertainty.ellipse_sigmas * (unit * np.sqrt(np.maximum(lam, 0.0))) @ vec.T
        r = np.hypot(ring[:, 0], ring[:, 1])
        cap = 0.8 * self.world.sensor.radius_px
        ring = ring * np.minimum(1.0, cap / np.maximum(r, 1e-9))[:, None]
        assert self._maps is not None
        for scale in (1.0, 0.5, 0.25):
            g = viewpoint_goal(self._maps, env.pose[:2], mu, ring * scale, self.p.planner)
            if g is not None:
                return g
        return None


class TimeHybridExpert(Expert):
    """pi_3 (k = 2): explore until a new detection, then track that target for track_steps [MD].

    A new detection is a target detected now that was not detected at the expert's previous step (after a
    takeover every detected target is new) and is not the one being tracked. While tracking, the robot
    keeps the target's belief mean in view: with a line of sight within 1.5 track radii it steers to face
    the mean at distance track_radius_px; otherwise it drives to the point of the circle of track_radius_px
    around the mean nearest to it with a line of sight to the mean (replanned as the mean moves). Mode
    'track' while tracking, 'explore' otherwise.
    """

    k = 2
    name = EXPERT_NAMES[2]

    def _reset_mode(self) -> None:  # noqa: B027 - optional hook, empty by default
        self.target: int | None = None
        self._until = -1
        self._prev: np.ndarray | None = None

    def _interrupt(self) -> None:  # noqa: B027 - optional hook, empty by default
        self._prev = None

    def _act(self, env) -> np.ndarray:
        det = np.asarray(env.detected, dtype=bool) & np.asarray(env.exist, dtype=bool)
        prev = self._prev if self._prev is not None else np.zeros_like(det)
        self._prev = det.copy()
        if self.target is not None and (env.t >= self._until or not env.exist[self.target]):
            self.target = None
        if self.target is None:
            new = self._new_detections(det, prev)
            if new.any():
                d = np.hypot(*(env.mu - env.pose[:2]).T)
                self.target = int(np.argmin(np.where(new, d, np.inf)))
                self._until = env.t + self.p.time.track_steps
        if self.target is None:
            return self._explore(env)
        self._mode = "track"
        return self._track(env, self.target)

    def _new_detections(self, det: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """(J,) bool, targets detected now (det) and not at the previous step (prev)."""
        return det & ~prev

    def _track_radius_px(self, env, j: int) -> float:
        """Radius of the tracking circle around target j's belief mean, px."""
        return self.p.time.track_radius_px

    def _track(self, env, j: int) -> np.ndarray:
        maps = self._maps
        assert maps is not None
        mu = np.asarray(env.mu[j], dtype=np.float64)
        rad = self._track_radius_px(env, j)
        robot = self.world.robot
        pose = env.pose
        d = float(np.hypot(*(mu - pose[:2])))
        if _sees(maps, pose, mu, 1.5 * rad):
            if d <= rad:
                return turn_towards(pose, mu, robot)
            action = steer_to(pose, mu, (d - rad) / robot.tau, self.p.planner, robot)
            return guard_action(maps.footprint_ok, pose, action, robot)
        phi = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
        ring = rad * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        goal = viewpoint_goal(maps, pose[:2], mu, ring, self.p.planner)
        if goal is None:
            goal, _ = snap_to_safe(maps.pmap, np.clip(mu, 0.0, np.array(maps.free.shape[::-1]) - 1e-6))
        action, status = self._goto(env, goal)
        if status == "moving":
            return action
        return turn_towards(pose, mu, robot)


_EXPERTS = (FrontierExpert, UncertaintyHybridExpert, TimeHybridExpert)


def make_expert(k: int, p: ExpertParams, world: WorldParams, rng: np.random.Generator) -> Expert:
    """The expert with index k (0 explore = pi_1, 1 reacquire = pi_2, 2 track = pi_3).

    Args:
        k: expert index in {0, 1, 2}.
        p: expert parameters.
        world: world parameters.
        rng: the expert's random stream.

    Returns:
        A fresh expert; it binds to an environment on its first `act` (or `reset`).

    Raises:
        ValueError: for k outside {0, 1, 2}.
    """
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= int(k) < len(_EXPERTS):
        raise ValueError(f"expert index k must be one of 0, 1, 2 ({', '.join(EXPERT_NAMES)}), got {k!r}")
    if not world.variant.is_described:
        # MATT-Diff v1's experts live in their own module (imported only for that world, which subclasses
        # these classes); it returns None when none of the switches it owns is on.
        from components.experts import mattdiff_v1

        v1 = mattdiff_v1.make_v1_expert(int(k), p, world, rng)
        if v1 is not None:
            return v1
    return _EXPERTS[int(k)](p, world, rng)
