"""The active multi-target tracking environment of paper section III-A.

Robot dynamics x_{t+1} = f(x_t, u_t) (`robot.py`), random-walk targets (`targets.py`), the occluded
sector sensor of eq. (1) `eq:sensor_model` (`sensor.py`), one Kalman belief per target slot
(`components/tracking/kalman.py`) and the egocentric observation (`observation.py`).

World rules [MD-v1]: the functions that have a MATT-Diff v1 version (the move's collision rule, the
detection test, the visible cells behind `seen` and `fov`, the FoV channel's geometry) come from one
`WorldRules` chosen at construction from `world.variant` (`components/world/rules.py`); the described
world is `rules.DESCRIBED`.

Order of one `step(action)`:
    1. move the robot (clipped action, exact SE(2) integration, colliding sweep rejected);
    2. move the targets (random walk, steps into obstacles rejected);
    3. cast the field of view from the new pose;
    4. detect the targets inside it and draw z = y + eta for every slot;
    5. Kalman predict for every slot, then update the detected ones (the paper: "the filter update
       executes only when a target is detected ... while prediction continues regardless");
    6. add the robot footprint to the visit counts, queue the view for `seen`;
    7. append the step's snapshot to the observation history.
`reset()` places robot and targets and casts the first view (it marks `seen`), but takes no measurement:
after `reset()` every belief is the prior N(map centre, diag(P0^2)) and the first update is in step 1.

Random streams [R]: the seed's SeedSequence is spawned into four children, for the robot spawn, the
target spawn (count and positions), the target motion and the measurement noise. Each draws a fixed
number of variates per call, so the target trajectories (and the noise) of an episode depend only on
the seed, never on the actions (the paired protocol of DESIGN.md section 7). `reset()` replays the same
episode; a new episode is a new environment with another seed.

Lazy work [R] (so a step costs only what every controller needs):
- `seen` is materialized on access: a step queues (t, pose, ray lengths), and reading `seen` (or calling
  `observation()`) marks the queued views' cells, recording for each newly seen cell the step it was
  first seen. Reading it every step costs the same as marking eagerly. The first-seen steps let a past
  frame show the seen mask of its own step (seen at step s = first seen <= s), so the lazily rendered
  history equals frames rendered at every step.
- `fov` (the current view as an (H, W) mask) is built on access and cached until the next step.
- Observation frames are rendered only in `observation()`. The history keeps, for the last T_obs steps,
  the pose, ray lengths, beliefs, the ever-detected flags and the footprint cells added to the visits, and
  caches rendered frames by step. A past frame's visit channel needs the visit counts of its step: they
  are recovered exactly by subtracting the later steps' footprints (integer counts in float32), rendering,
  and adding them back, together with the histogram that gives the percentile normalizer.
Arrays that are replaced every step (pose, x_true, mu, Sigma, detected, last_detect_t, ray_lengths) may
be kept by reference; `seen` and `visits` are read-only views updated in place (copy them to keep them).

Branching [R] (DESIGN.md section 7): `clone()` is an exact, independent copy of the episode state (robot,
targets, beliefs, seen mask, visits, observation history, both random streams), sharing the static plan
arrays (`STATIC`); stepping the clone never touches the original, and the clone's future target motion
and sensor noise are the original's (`components/branching/branching.py`), unless `clone(future_seed)`
gives it another future.
"""

from __future__ import annotations

import copy
import math
import weakref
from collections import deque
from dataclasses import dataclass

import numpy as np

from components.seeding import as_seed_sequence, children
from components.tracking import kalman
from components.world import robot as robot_mod
from components.world import sensor as sensor_mod
from components.world import targets as targets_mod
from components.world.grid import FloorPlan
from components.world.observation import (
    TARGET_FEATURES,
    Observation,
    crop_pad,
    first_seen_grid,
    render_map,
    target_features,
    visit_scale,
)
from components.world.rules import world_rules
from params.horizons import HorizonParams
from params.world import WorldParams

__all__ = ["EnvSnapshot", "EnvTrace", "TrackingEnv", "stack_snapshots"]

_STREAMS = ("robot", "target_spawn", "target_motion", "sensor")
"""Children of the episode's SeedSequence, in spawn order."""


@dataclass(frozen=True)
class EnvSnapshot:
    """The loggable state of one step (copies)."""

    t: int
    """Step index."""
    pose: np.ndarray
    """(3,) (x px, y px, theta rad)."""
    x_true: np.ndarray
    """(J, 2) px true positions (NaN rows past n_targets)."""
    exist: np.ndarray
    """(J,) bool."""
    mu: np.ndarray
    """(J, 2) px belief means."""
    Sigma: np.ndarray
    """(J, 2, 2) px^2 belief covariances."""
    detected: np.ndarray
    """(J,) bool, detected at this step."""


@dataclass(frozen=True)
class EnvTrace:
    """Snapshots of T steps stacked on a leading time axis."""

    t: np.ndarray
    """(T,) int step indices."""
    pose: np.ndarray
    """(T, 3)."""
    x_true: np.ndarray
    """(T, J, 2) px."""
    exist: np.ndarray
    """(T, J) bool."""
    mu: np.ndarray
    """(T, J, 2) px."""
    Sigma: np.ndarray
    """(T, J, 2, 2) px^2."""
    detected: np.ndarray
    """(T, J) bool."""


def stack_snapshots(snapshots: list[EnvSnapshot]) -> EnvTrace:
    """Stack per-step snapshots into per-step arrays for logging.

    Args:
        snapshots: one or more snapshots, in time order.

    Returns:
        The trace with a leading axis of length len(snapshots).

    Raises:
        ValueError: on an empty list.
    """
    if not snapshots:
        raise ValueError("stack_snapshots needs at least one snapshot")
    return EnvTrace(
        t=np.array([s.t for s in snapshots], dtype=np.int64),
        pose=np.stack([s.pose for s in snapshots]),
        x_true=np.stack([s.x_true for s in snapshots]),
        exist=np.stack([s.exist for s in snapshots]),
        mu=np.stack([s.mu for s in snapshots]),
        Sigma=np.stack([s.Sigma for s in snapshots]),
        detected=np.stack([s.detected for s in snapshots]),
    )


@dataclass(frozen=True)
class _Step:
    """What the observation history keeps of one step."""

    t: int
    pose: np.ndarray
    ray_lengths: np.ndarray
    mu: np.ndarray
    Sigma: np.ndarray
    ever: np.ndarray
    footprint: np.ndarray
    """(size^2,) int64 flat padded-grid cells whose visit count this step incremented."""


_PLAN_MAPS: dict[tuple[int, int], tuple[weakref.ref, np.ndarray, np.ndarray]] = {}
"""(id(plan), footprint_px) -> (a weak reference to the plan, clearance map, footprint-free cells)."""


def _plan_maps(plan: FloorPlan, footprint_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Read-only clearance map and footprint-free cells of a plan, computed once per live plan object.

    Every episode on a plan needs the same two maps (about 0.1 s on the 1909 x 955 map, a large share of a
    short episode); the cache holds them while the plan object lives and never outlives it.
    """
    key = (id(plan), footprint_px)
    hit = _PLAN_MAPS.get(key)
    if hit is not None and hit[0]() is plan:
        return hit[1], hit[2]
    clearance = targets_mod.clearance_map(plan.free)
    footprint_ok = robot_mod.footprint_free_cells(plan.free, footprint_px)
    for a in (clearance, footprint_ok):
        a.setflags(write=False)
    _PLAN_MAPS[key] = (weakref.ref(plan, lambda _: _PLAN_MAPS.pop(key, None)), clearance, footprint_ok)
    return clearance, footprint_ok


def _grown_box(box: tuple[int, int, int, int], r: np.ndarray, c: np.ndarray) -> tuple[int, int, int, int]:
    """The padded-grid box (r0, r1, c0, c1) holding `box` and the cells at rows r, columns c (non-empty)."""
    lo_r, hi_r, lo_c, hi_c = int(r.min()), int(r.max()) + 1, int(c.min()), int(c.max()) + 1
    if box[1] <= box[0]:
        return lo_r, hi_r, lo_c, hi_c
    return min(box[0], lo_r), max(box[1], hi_r), min(box[2], lo_c), max(box[3], hi_c)


class TrackingEnv:
    """One episode of active multi-target tracking on a floor plan (state persists across steps).

    Args:
        plan: the floor plan (known to the robot).
        world: world parameters (robot, sensor, targets, beliefs, observation).
        horizons: horizon parameters (T_obs sets the observation history).
        seed: the episode seed, an int >= 0 or a SeedSequence (not mutated).

    Attributes (see docs/ARCHITECTURE.md): t, pose, J, n_targets, x_true, exist, mu, Sigma, detected,
    last_detect_t, seen, visits, fov, ray_lengths, plan, world, horizons.
    """

    STATIC = frozenset(
        (
            "plan",
            "world",
            "horizons",
            "_seeds",
            "_free",
            "_pad",
            "_free_pad",
            "_tables",
            "_geom",
            "_clearance",
            "_footprint_ok",
            "_robot_cells",
            "_foot_offsets",
            "_Q",
            "_R",
            "_rules",
            "J",
        )
    )
    """Attributes fixed at construction by (plan, params, seed) and never written afterwards; `clone` shares
    them. Every other attribute is episode state and is copied."""

    def __init__(
        self, plan: FloorPlan, world: WorldParams, horizons: HorizonParams, seed: int | np.random.SeedSequence
    ) -> None:
        if not isinstance(plan, FloorPlan):
            raise TypeError(f"plan must be a FloorPlan, got {type(plan).__name__}")
        ss = as_seed_sequence(seed)
        self.plan = plan
        self.world = world
        self.horizons = horizons
        self._seeds = dict(zip(_STREAMS, children(ss, len(_STREAMS)), strict=True))
        self._rules = world_rules(world.variant)

        free = plan.free
        self._free = free
        H, W = free.shape
        self._pad = max(sensor_mod.sensor_pad(world.sensor), crop_pad(world.observation))
        self._free_pad = sensor_mod.pad_grid(free, self._pad)
        self._free_pad.setflags(write=False)
        self._tables = sensor_mod.build_sensor_tables(world.sensor, self._free_pad.shape[1], self._pad)
        self._geom = self._rules.crop_geometry(world.observation, world.sensor)
        self._clearance, self._footprint_ok = _plan_maps(plan, world.robot.footprint_px)
        self._robot_cells = np.flatnonzero(self._footprint_ok)
        if self._robot_cells.size == 0:
            raise ValueError(
                f"plan {plan.name!r} has no cell where the {world.robot.footprint_px} px footprint fits"
            )
        k = np.arange(world.robot.footprint_px) - (world.robot.footprint_px - 1) // 2
        self._foot_offsets = (k[:, None] * self._free_pad.shape[1] + k[None, :]).ravel()
        self._Q = np.diag(np.asarray(world.beliefs.Q_diag, dtype=np.float64))
        self._R = sensor_mod.measurement_cov(world.sensor)
        self.J = world.targets.n_max
        self.reset()

    def reset(self) -> None:
        """Start the episode of this seed again: spawn robot and targets, prior beliefs, first view."""
        w = self.world
        rng = {name: np.random.default_rng(s) for name, s in self._seeds.items()}
        self._rng_motion, self._rng_sensor = rng["target_motion"], rng["sensor"]
        H, W = self._free.shape
        cell = int(self._robot_cells[rng["robot"].integers(self._robot_cells.size)])
        r, c = divmod(cell, W)
        self.pose = np.array([c + 0.5, r + 0.5, rng["robot"].uniform(-math.pi, math.pi)])

        spawn = rng["target_spawn"]
        self.n_targets = targets_mod.sample_count(w.targets, spawn)
        self.x_true = np.full((self.J, 2), np.nan)
        self.x_true[: self.n_targets] = targets_mod.spawn_targets(
            self._clearance, self.n_targets, self.pose[:2], w.targets, spawn
        )
        self.exist = np.arange(self.J) < self.n_targets
        self.mu = np.tile([W / 2.0, H / 2.0], (self.J, 1))
        self.Sigma = np.tile(
            np.diag(np.square(np.asarray(w.beliefs.P0_std_px, dtype=np.float64))), (self.J, 1, 1)
        )
        self.detected = np.zeros(self.J, dtype=bool)
        self.last_detect_t = np.full(self.J, -1, dtype=np.int64)
        self.t = 0

        self._visits_pad = np.zeros(self._free_pad.shape, dtype=np.float32)
        self._hist = np.zeros(64, dtype=np.int64)
        # every cell ever visible (`seen`), and the step each free cell was first seen (the ego map's free
        # channels read it, so a past frame shows its own step's seen mask)
        self._seen_pad = np.zeros(self._free_pad.shape, dtype=bool)
        self._first_seen_pad = first_seen_grid(self._free_pad)
        # Kept as cells are marked, so the experts need not scan the whole plan each step: the interior
        # cells of `seen`, and padded-grid boxes (r0, r1, c0, c1) holding every seen / ever-visited cell.
        self._seen_count = 0
        self._seen_box_pad = (0, 0, 0, 0)
        self._visits_box_pad = (0, 0, 0, 0)
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._fov_cache: tuple[int, np.ndarray] | None = None
        self._history: deque[_Step] = deque(maxlen=self.horizons.T_obs)
        self._frames: dict[int, np.ndarray] = {}
        self.ray_lengths = sensor_mod.cast_rays(self._free_pad, self.pose, w.sensor, self._tables)
        self._after_move()

    def step(self, action: np.ndarray) -> None:
        """Advance one control period tau (order in the module docstring).

        Args:
            action: (2,) (v px/s, omega rad/s), clipped to the robot's bounds.

        Raises:
            ValueError: if the action is not a finite (2,) array.
        """
        w = self.world
        self.pose, _ = self._rules.step_robot(self._footprint_ok, self.pose, action, w.robot)
        self.x_true = targets_mod.random_walk_step(
            self._free, self.x_true, w.targets, self._rng_motion, self.exist
        )
        self.ray_lengths = sensor_mod.cast_rays(self._free_pad, self.pose, w.sensor, self._tables)
        self.t += 1
        self.detected = self.exist & self._rules.in_fov(self.x_true, self.pose, self.ray_lengths, w.sensor)
        z = sensor_mod.measure(self.x_true, w.sensor, self._rng_sensor)
        mu, Sigma = kalman.predict(self.mu, self.Sigma, self._Q)
        self.mu, self.Sigma = kalman.update(mu, Sigma, z, self._R, self.detected)
        self.last_detect_t = np.where(self.detected, self.t, self.last_detect_t)
        self._after_move()

    def _after_move(self) -> None:
        foot = sensor_mod.cell_base(self.pose, self._tables) + self._foot_offsets
        self._add_visits(foot, +1)
        self._pending.append((self.t, self.pose, self.ray_lengths))
        self._history.append(
            _Step(self.t, self.pose, self.ray_lengths, self.mu, self.Sigma, self.last_detect_t >= 0, foot)
        )
        for s in [s for s in self._frames if s <= self.t - self.horizons.T_obs]:
            del self._frames[s]

    def _add_visits(self, foot: np.ndarray, sign: int) -> None:
        """Add sign (+1 or -1) to the visit counts of the footprint cells, keeping their histogram."""
        flat = self._visits_pad.reshape(-1)
        counts = flat[foot].astype(np.int64)
        if sign > 0 and counts.max() + 1 >= self._hist.size:
            self._hist = np.concatenate([self._hist, np.zeros_like(self._hist)])
        np.subtract.at(self._hist, counts, 1)
        np.add.at(self._hist, counts + sign, 1)
        flat[foot] += np.float32(sign)
        if sign > 0 and len(foot):
            rows, cols = np.divmod(foot, self._visits_pad.shape[1])
            self._visits_box_pad = _grown_box(self._visits_box_pad, rows, cols)

    @property
    def seen(self) -> np.ndarray:
        """(H, W) bool, cells ever inside the field of view (read-only view, updated in place)."""
        self._mark_seen()
        return self._interior(self._seen_pad)

    def _mark_seen(self) -> None:
        """Mark the queued views' cells as seen, in time order, with the step each cell was first seen."""
        if not self._pending:
            return
        seen, first = self._seen_pad.reshape(-1), self._first_seen_pad.reshape(-1)
        free = self._free_pad.reshape(-1)
        for t, pose, lengths in self._pending:
            cells = self._rules.visible_cells(pose, lengths, self.world.sensor, self._tables)
            new = cells[~seen[cells]]
            seen[new] = True
            first[new[free[new]]] = t
            if len(new):
                r, c = np.divmod(new, self._seen_pad.shape[1])
                H, W = self._free.shape
                p = self._pad
                self._seen_count += int(np.count_nonzero((r >= p) & (r < p + H) & (c >= p) & (c < p + W)))
                self._seen_box_pad = _grown_box(self._seen_box_pad, r, c)
        self._pending = []

    def _interior_box(self, box: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        p = self._pad
        return box[0] - p, box[1] - p, box[2] - p, box[3] - p

    @property
    def clearance(self) -> np.ndarray:
        """(H, W) px from every cell centre to the nearest obstacle (`targets.clearance_map` of the plan;
        read-only, shared by every episode on the plan): where targets may spawn."""
        return self._clearance

    @property
    def seen_count(self) -> int:
        """Number of cells of `seen` (the plan's cells ever inside the field of view)."""
        self._mark_seen()
        return self._seen_count

    @property
    def seen_box(self) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1) in plan cells, a box holding every cell of `seen` (possibly reaching past the
        plan's edge, and empty before anything was seen): `frontier.nonzero_window`'s `box`."""
        self._mark_seen()
        return self._interior_box(self._seen_box_pad)

    @property
    def visits_box(self) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1) in plan cells, a box holding every cell `visits` ever counted (the counts a
        rendering removes for a moment come back), as `seen_box`."""
        return self._interior_box(self._visits_box_pad)

    @property
    def visits(self) -> np.ndarray:
        """(H, W) float32, footprint visit counts (read-only view, updated in place)."""
        return self._interior(self._visits_pad)

    @property
    def fov(self) -> np.ndarray:
        """(H, W) bool, cells inside the current field of view (a new read-only array per step)."""
        if self._fov_cache is None or self._fov_cache[0] != self.t:
            idx = self._rules.visible_cells(self.pose, self.ray_lengths, self.world.sensor, self._tables)
            r, c = np.divmod(idx, self._free_pad.shape[1])
            r, c = r - self._pad, c - self._pad
            H, W = self._free.shape
            inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            mask = np.zeros((H, W), dtype=bool)
            mask[r[inside], c[inside]] = True
            mask.setflags(write=False)
            self._fov_cache = (self.t, mask)
        return self._fov_cache[1]

    def _interior(self, a: np.ndarray) -> np.ndarray:
        H, W = self._free.shape
        view = a[self._pad : self._pad + H, self._pad : self._pad + W]
        view.flags.writeable = False
        return view

    def clone(
        self, future_seed: int | None = None, targets: tuple[np.ndarray, np.ndarray] | None = None
    ) -> TrackingEnv:
        """An exact, independent copy of the episode state that shares the static plan arrays.

        Every attribute outside `STATIC` is deep-copied (random generators included, so the copy draws the
        same future target motion and sensor noise); the `STATIC` ones are shared by reference. Stepping,
        observing or reading `seen` on either never changes the other.

        Args:
            future_seed: None (the default) keeps the episode's own target-motion and sensor streams: the
                copy's future is the episode's. An int replaces both by streams of
                `SeedSequence(future_seed)`: the same state with another future, one a controller that
                does not know the episode's draws could expect (clones with one seed share that future,
                so experts branched with it see the same target motion and noise).
            targets: None (the default) keeps the true targets. (x_true (J, 2) px, exist (J,) bool) puts
                other ones in their place (NaN where a slot does not exist), e.g. targets drawn from the
                robot's beliefs (`branching.belief_targets`); everything the robot has recorded (beliefs,
                detections, views) stays as it is.

        Returns:
            A TrackingEnv in exactly this state (with `targets`: but for the targets).

        Raises:
            ValueError: if future_seed is neither None nor a non-negative int, or targets are malformed.
        """
        if future_seed is not None and (
            isinstance(future_seed, bool) or not isinstance(future_seed, int | np.integer) or future_seed < 0
        ):
            raise ValueError(f"future_seed must be None or an int >= 0, got {future_seed!r}")
        new = object.__new__(TrackingEnv)
        state = self.__dict__
        memo = {id(state[name]): state[name] for name in self.STATIC}
        new.__dict__.update(
            {name: v if name in self.STATIC else copy.deepcopy(v, memo) for name, v in state.items()}
        )
        if future_seed is not None:
            motion, sensor = np.random.SeedSequence(int(future_seed)).spawn(2)
            new._rng_motion, new._rng_sensor = np.random.default_rng(motion), np.random.default_rng(sensor)
        if targets is not None:
            x_true = np.array(targets[0], dtype=np.float64)
            exist = np.array(targets[1])
            if x_true.shape != (self.J, 2) or exist.shape != (self.J,) or exist.dtype != np.bool_:
                raise ValueError(
                    f"targets must be (x_true ({self.J}, 2) px, exist ({self.J},) bool), got "
                    f"{x_true.shape} and {exist.dtype} {exist.shape}"
                )
            if not np.isfinite(x_true[exist]).all() or not np.isnan(x_true[~exist]).all():
                raise ValueError("targets: x_true must be finite where a target exists and NaN elsewhere")
            new.x_true, new.exist, new.n_targets = x_true, exist, int(exist.sum())
        return new

    def snapshot(self) -> EnvSnapshot:
        """A copy of the loggable state of the current step."""
        return EnvSnapshot(
            t=self.t,
            pose=self.pose.copy(),
            x_true=self.x_true.copy(),
            exist=self.exist.copy(),
            mu=self.mu.copy(),
            Sigma=self.Sigma.copy(),
            detected=self.detected.copy(),
        )

    def observation(self) -> Observation:
        """The last T_obs frames, oldest first; before step T_obs - 1 the first frame is repeated.

        Returns:
            `Observation` with map (T_obs, 4, S, S), targets (T_obs, J, F), target_mask (T_obs, J).
        """
        w = self.world
        steps = list(self._history)
        missing = [k for k, st in enumerate(steps) if st.t not in self._frames]
        if missing:
            self._mark_seen()
            oldest = missing[0]
            # Walk back from the newest step, rendering with the visit counts of each step and then removing
            # that step's footprint, down to the oldest uncached frame; then restore the counts.
            for k in range(len(steps) - 1, oldest - 1, -1):
                st = steps[k]
                if st.t not in self._frames:
                    scale = visit_scale(self._hist, w.observation.visit_percentile)
                    self._frames[st.t] = render_map(
                        self._first_seen_pad,
                        st.t,
                        self._visits_pad,
                        self._pad,
                        st.pose,
                        st.ray_lengths,
                        scale,
                        self._geom,
                    )
                if k > oldest:
                    self._add_visits(st.footprint, -1)
            for k in range(oldest + 1, len(steps)):
                self._add_visits(steps[k].footprint, +1)
        T = self.horizons.T_obs
        frames = [steps[0]] * (T - len(steps)) + steps
        feats = [target_features(st.mu, st.Sigma, st.pose, st.ever, w.sensor, w.beliefs) for st in frames]
        obs = Observation(
            map=np.stack([self._frames[st.t] for st in frames]),
            targets=np.stack([f for f, _ in feats]).astype(np.float32, copy=False),
            target_mask=np.stack([m for _, m in feats]),
        )
        assert obs.targets.shape == (T, self.J, TARGET_FEATURES)
        return obs
