"""World, sensing, belief and observation parameters (DESIGN.md sections 3-4).

Units: px (1 px = 1 cm at 100 px/m), rad, s; one simulator step is one control period tau.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from params.base import Section


class ProceduralPlanParams(Section):
    """Procedurally generated HouseExpo-format plans, so a fresh clone needs no download."""

    seeds: tuple[int, ...] = (0,)
    """One plan per seed [R]."""
    width_m: float = Field(10.0, gt=2.0, le=40.0)
    """Outer width of the house, m [R]."""
    height_m: float = Field(8.0, gt=2.0, le=40.0)
    """Outer height of the house, m [R]."""
    rooms: int = Field(5, ge=2, le=16)
    """Number of rooms produced by recursive splitting [R]."""
    wall_m: float = Field(0.12, gt=0.0, le=0.5)
    """Interior wall thickness, m; HouseExpo notches are 0.11-0.13 m [HE]."""
    door_m: float = Field(0.9, gt=0.3, le=3.0)
    """Door gap width, m [R]."""
    clearance_m: float = Field(0.2, ge=0.0, le=2.0)
    """Least gap between a door and a wall that meets the same wall, m; keeps doors full width [R]."""


class FloorplanParams(Section):
    """Where the floor plans come from and how they are rasterized."""

    source: Literal["procedural", "houseexpo", "png"] = "procedural"
    """Which loader provides the plans [R]."""
    px_per_m: float = Field(100.0, gt=0.0, le=400.0)
    """Raster resolution for HouseExpo JSON plans, px per m [MD]."""
    margin_px: int = Field(2, ge=0, le=100)
    """Obstacle cells added around a HouseExpo plan's bounding box when rasterized, px [R]."""
    png_px_per_m: float = Field(100.0, gt=0.0, le=400.0)
    """Resolution the PNG maps were drawn at, px per m; MATT-Diff maps use 100 [MD]."""
    procedural: ProceduralPlanParams = ProceduralPlanParams()
    """Generator settings, used when source is 'procedural'."""
    houseexpo_dir: Path | None = None
    """Directory of HouseExpo JSON files (relative paths are from the project root) [HE]."""
    houseexpo_ids: tuple[str, ...] = ()
    """Plan ids to take from houseexpo_dir; empty takes every file, sorted [R]."""
    png_paths: tuple[Path, ...] = ()
    """PNG maps (free iff grey >= 127), relative paths from the project root [MD]."""
    heldout_ids: tuple[str, ...] = ()
    """Names of loaded plans kept out of demonstrations and the paired evaluation; they are evaluated
    only in the held-out evaluation (`eval_*_heldout`, `table_i_heldout`) [R]."""
    heldout_houseexpo_ids: tuple[str, ...] = ()
    """HouseExpo plan ids (files `<id>.json` in houseexpo_dir) loaded as held-out plans whatever `source`
    is, e.g. real HouseExpo plans beside a PNG training map [R]."""

    @model_validator(mode="after")
    def _source_has_inputs(self) -> FloorplanParams:
        if self.source == "houseexpo" and self.houseexpo_dir is None:
            raise ValueError("floorplans.houseexpo_dir is required when floorplans.source is 'houseexpo'")
        if self.heldout_houseexpo_ids and self.houseexpo_dir is None:
            raise ValueError(
                "floorplans.houseexpo_dir is required when floorplans.heldout_houseexpo_ids is set"
            )
        if len(set(self.heldout_houseexpo_ids)) != len(self.heldout_houseexpo_ids):
            raise ValueError("floorplans.heldout_houseexpo_ids repeats an id")
        if self.source == "png" and not self.png_paths:
            raise ValueError(
                "floorplans.png_paths must list at least one PNG when floorplans.source is 'png'"
            )
        if self.source == "procedural" and not self.procedural.seeds:
            raise ValueError("floorplans.procedural.seeds must hold at least one seed")
        return self


class RobotParams(Section):
    """Unicycle robot [MD]."""

    v_max: float = Field(13.0, gt=0.0)
    """Largest forward speed, px/s [MD]."""
    omega_max: float = Field(1.2, gt=0.0)
    """Largest turn rate, rad/s [MD]."""
    tau: float = Field(0.8, gt=0.0)
    """Control period, s [MD]."""
    footprint_px: int = Field(5, ge=1, le=51)
    """Side of the square footprint, px; a move that would overlap an obstacle is rejected [MD]."""


class SensorParams(Section):
    """Occluded circular-sector field of view, eq. (1) `eq:sensor_model`."""

    radius_px: float = Field(200.0, gt=0.0)
    """Sensing range, px [MD]."""
    fov_rad: float = Field(1.0, gt=0.0, le=2 * math.pi)
    """Full opening angle of the sector, rad [MD]."""
    n_rays: int = Field(64, ge=50, le=2048)
    """Rays cast for occlusion [MD]."""
    meas_std_px: tuple[float, float] = (0.05, 0.05)
    """Measurement noise std, px: z = y + N(0, diag(std^2)) [P]."""
    filter_var_px2: tuple[float, float] | None = None
    """Measurement variance the Kalman filters assume, R = diag(filter_var_px2) px^2; None: the true noise,
    R = diag(meas_std_px^2) [P]."""
    ray_step_px: float = Field(1.0, gt=0.0, le=2.0)
    """Sample spacing along each ray, px; at 1 px a ray running >= 1 px inside a wall cell samples it [R]."""
    heading_bins: int = Field(4096, ge=360, le=65536)
    """Ray directions are quantized to this many bins per turn (precomputed cell offsets) [R]."""

    @model_validator(mode="after")
    def _positive_noise(self) -> SensorParams:
        if min(self.meas_std_px) < 0:
            raise ValueError(f"sensor.meas_std_px must be non-negative, got {self.meas_std_px}")
        if self.filter_var_px2 is not None and min(self.filter_var_px2) < 0:
            raise ValueError(f"sensor.filter_var_px2 must be non-negative, got {self.filter_var_px2}")
        return self


class TargetParams(Section):
    """Random-walk targets and their spawn rules [MD]."""

    n_min: int = Field(3, ge=1, le=6)
    """Fewest targets in an episode [P]."""
    n_max: int = Field(6, ge=1, le=6)
    """Most targets in an episode (also the number of target slots J) [P]."""
    step_std_px: tuple[float, float] = (0.8, 1.2)
    """Per-step random-walk std in x and y, px [MD]."""
    clearance_px: float = Field(6.0, ge=0.0)
    """Spawn distance from any obstacle, px [MD]."""
    pairwise_px: float = Field(40.0, ge=0.0)
    """Spawn distance between targets, px [MD]."""
    robot_px: float = Field(60.0, ge=0.0)
    """Spawn distance from the robot, px [MD]."""

    @model_validator(mode="after")
    def _ordered(self) -> TargetParams:
        if self.n_min > self.n_max:
            raise ValueError(f"targets.n_min ({self.n_min}) exceeds targets.n_max ({self.n_max})")
        if min(self.step_std_px) < 0:
            raise ValueError(f"targets.step_std_px must be non-negative, got {self.step_std_px}")
        return self


class BeliefParams(Section):
    """Per-target Kalman filters, F = H = I [P][MD]."""

    Q_diag: tuple[float, float] = (90.0, 40.0)
    """Process noise per step, px^2 (deliberately conservative) [P][MD]."""
    P0_std_px: tuple[float, float] = (300.0, 200.0)
    """Initial belief std at the map centre, px [MD]."""
    lost_std_px: float = Field(250.0, gt=0.0)
    """A belief whose larger std exceeds this is 'lost' and its slot is masked [MD]."""

    @model_validator(mode="after")
    def _positive(self) -> BeliefParams:
        if min(self.Q_diag) < 0:
            raise ValueError(f"beliefs.Q_diag must be non-negative, got {self.Q_diag}")
        if min(self.P0_std_px) <= 0:
            raise ValueError(f"beliefs.P0_std_px must be positive, got {self.P0_std_px}")
        return self


class MetricParams(Section):
    """Covariance clipping for NLL and entropy [MD]."""

    eig_min: float = Field(1e-6, gt=0.0)
    """Smallest covariance eigenvalue kept, px^2 [MD]."""
    eig_max: float = Field(250.0**2, gt=0.0)
    """Largest covariance eigenvalue kept, px^2 [MD]."""
    jitter: float = Field(1e-9, ge=0.0)
    """Added to the diagonal after clipping, px^2 [MD]."""


class ObservationParams(Section):
    """Egocentric observation: 4-channel map crop and target slots [MD]."""

    crop_px: int = Field(256, ge=16, le=1024)
    """Side of the egocentric crop around the robot, px [MD]."""
    map_px: int = Field(128, ge=16, le=256)
    """Side of the crop after downsampling, px; 64 allowed in small profiles [MD]."""
    visit_percentile: float = Field(99.0, gt=0.0, le=100.0)
    """Visit counts are divided by this percentile of the nonzero counts [MD]."""

    @model_validator(mode="after")
    def _divides(self) -> ObservationParams:
        if self.crop_px % self.map_px != 0:
            raise ValueError(
                f"observation.crop_px ({self.crop_px}) must be a multiple of map_px ({self.map_px})"
            )
        return self


VARIANT_SWITCHES = (
    "planning_band",
    "deadlock_on_failed_plan",
    "track_never_entered",
    "reacquire_dropped",
    "exact_measurements",
    "rejected_move_keeps_pose",
    "sensor_v1",
    "expert_profiles_v1",
)
"""The mechanisms by which MATT-Diff's first version (CINAPSLab/MATT-Diff, commit fbff6f7) behaves unlike
the paper's text, in the order of their measured effect (DESIGN.md section 5b). Each is one switch of
`WorldVariantParams`; `components/world/mattdiff_v1.py` and `components/experts/mattdiff_v1.py` implement
them [MD-v1]."""

VARIANT_NEEDS = {"deadlock_on_failed_plan": "planning_band"}
"""Switch -> the switch it needs: a failed plan is possible only from a start outside the planning band."""


class WorldVariantParams(Section):
    """Which world the simulator and the experts implement: the paper's text or MATT-Diff v1 [MD-v1].

    `preset` 'described' (the default) is the world of the paper's text (DESIGN.md sections 3 and 5);
    'mattdiff_v1' turns every switch on, the world in which the paper's numbers were measured. A switch left
    unset takes its value from the preset; setting one explicitly ablates that mechanism alone. After
    loading, every switch holds its effective value (so the asset hashes see the world that runs).
    """

    preset: Literal["described", "mattdiff_v1"] = "described"
    """'described' (every switch off) or 'mattdiff_v1' (every switch on) [R]."""
    planning_band: bool | None = None
    """The hybrid experts plan on cells at least 8 px from walls and track paths with v1's pure pursuit
    (speed floor 5.8 px/s, 22 px look-ahead), which drifts out of that band
    (`pursuer/mm_planner.py:496-507`, `pursuer/controller/simple.py:7,158`) [MD-v1]."""
    deadlock_on_failed_plan: bool | None = None
    """From a start outside the band every RRT* edge fails, the path is rejected and the hybrid experts send
    a zero action; a recovery's straight line moves the robot one step now and then
    (`planner/rrt_star.py:69-70,99-100`, `mm_planner.py:733-762,992-1035`, `evals/eval_track.py:79-81`).
    Needs planning_band [MD-v1]."""
    track_never_entered: bool | None = None
    """'Newly tracked' compares the environment's update step with the planner's step count, which is one
    ahead, so it is always empty: TRACK is never entered and a reacquire does not end on re-detection
    (`mm_planner.py:839`, `eval_track.py:78-83`) [MD-v1]."""
    reacquire_dropped: bool | None = None
    """A reacquire that times out (60 steps) drops its target for good instead of resting it
    (`mm_planner.py:941-957`, `_dead_ids`) [MD-v1]."""
    exact_measurements: bool | None = None
    """Measurements are the true positions (no noise) and the filters use R = 0.25 I
    (`utilities/KalmanFilter.py:44`, `envs/env_gym.py:397`) [MD-v1]."""
    rejected_move_keeps_pose: bool | None = None
    """A colliding move is rejected whole, heading included (`envs/env_gym.py:373-375`) [MD-v1]."""
    sensor_v1: bool | None = None
    """50 rays (`envs/env_gym.py:479`), a 10 px inner cut of the sector (`utilities/utils.py:54-62`) and
    its far side on the chord between the two edge rays' ends (`utilities/utils.py:66-73`) [MD-v1]."""
    expert_profiles_v1: bool | None = None
    """The parameters each v1 evaluation script passes (`evals/eval_*.py`): reacquire triggers, the stalest
    target locked, the track expert's reacquire, track circle, RRT* budgets, nearest-frontier choice, goal
    hold [MD-v1]."""

    @model_validator(mode="after")
    def _resolve(self) -> WorldVariantParams:
        on = self.preset == "mattdiff_v1"
        for name in VARIANT_SWITCHES:
            if getattr(self, name) is None:
                object.__setattr__(self, name, on)
        for name, needed in VARIANT_NEEDS.items():
            if getattr(self, name) and not getattr(self, needed):
                raise ValueError(f"world.variant.{name} needs world.variant.{needed} (set it true)")
        return self

    @property
    def switches(self) -> dict[str, bool]:
        """Every switch's effective value."""
        return {name: bool(getattr(self, name)) for name in VARIANT_SWITCHES}

    @property
    def is_described(self) -> bool:
        """Whether no mechanism of v1 is on (the world of the paper's text)."""
        return not any(self.switches.values())


V1_SENSOR = {"n_rays": 50}
"""Sensor params the v1 sensor implies (`world.variant.sensor_v1`): `SDF_RT(..., 50, ...)` casts 50 rays
(`envs/env_gym.py:479`) [MD-v1]."""

V1_MEASUREMENTS = {"meas_std_px": (0.0, 0.0), "filter_var_px2": (0.25, 0.25)}
"""Sensor params of v1's measurements (`world.variant.exact_measurements`): z is the true position
(`envs/env_gym.py:397`) and the filters assume R = 0.25 I (`utilities/KalmanFilter.py:44`) [MD-v1]."""


class WorldParams(Section):
    """Everything the simulator reads.

    The variant's sensor switches are resolved here into the sensor params they imply (`V1_SENSOR`,
    `V1_MEASUREMENTS`), so the tables, the observation geometry and the filters read one value and the
    params dump shows the world that runs. A value the user set explicitly that contradicts a switch is a
    load-time error naming the key.
    """

    robot: RobotParams = RobotParams()
    sensor: SensorParams = SensorParams()
    targets: TargetParams = TargetParams()
    beliefs: BeliefParams = BeliefParams()
    metrics: MetricParams = MetricParams()
    observation: ObservationParams = ObservationParams()
    variant: WorldVariantParams = WorldVariantParams()
    """The world of the paper's text or MATT-Diff v1's, mechanism by mechanism (DESIGN.md section 5b)."""

    @model_validator(mode="after")
    def _variant_sensor(self) -> WorldParams:
        implied: dict[str, object] = {}
        if self.variant.sensor_v1:
            implied |= V1_SENSOR
            if self.sensor.fov_rad >= math.pi:
                raise ValueError(
                    f"world.sensor.fov_rad must be below pi when world.variant.sensor_v1 is on (v1's sector "
                    f"is cut by chords, utilities/utils.py:54-73), got {self.sensor.fov_rad}"
                )
        if self.variant.exact_measurements:
            implied |= V1_MEASUREMENTS
        switch = {
            **dict.fromkeys(V1_SENSOR, "sensor_v1"),
            **dict.fromkeys(V1_MEASUREMENTS, "exact_measurements"),
        }
        for name, value in implied.items():
            if name in self.sensor.model_fields_set and getattr(self.sensor, name) != value:
                raise ValueError(
                    f"world.sensor.{name} = {getattr(self.sensor, name)!r} contradicts "
                    f"world.variant.{switch[name]} (which sets it to {value!r}); leave it unset or turn the "
                    "switch off"
                )
        if implied:
            sensor = SensorParams.model_validate({**self.sensor.model_dump(), **implied})
            object.__setattr__(self, "sensor", sensor)
        return self

    def with_switches(self, **changes: bool) -> WorldParams:
        """The same world with some variant switches changed, for ablations (e.g. one mechanism off).

        The sensor values a switch implied (`V1_SENSOR`, `V1_MEASUREMENTS`) return to their defaults when that
        switch is turned off; everything else is kept. A switch that needs another is turned off with it
        (`VARIANT_NEEDS`), so 'planning_band off' is the world without the band and without the deadlock.

        Raises:
            ValueError: for a name that is not a switch of `VARIANT_SWITCHES`.
        """
        unknown = sorted(set(changes) - set(VARIANT_SWITCHES))
        if unknown:
            raise ValueError(
                f"world.variant has no switch {unknown}; the switches: {', '.join(VARIANT_SWITCHES)}"
            )
        switches = {**self.variant.switches, **{k: bool(v) for k, v in changes.items()}}
        for name, needed in VARIANT_NEEDS.items():
            if not switches[needed]:
                switches[name] = False
        sensor = self.sensor.model_dump()
        for implied, switch in ((V1_SENSOR, "sensor_v1"), (V1_MEASUREMENTS, "exact_measurements")):
            if self.variant.switches[switch] and not switches[switch]:
                sensor |= {k: SensorParams.model_fields[k].default for k in implied}
        return WorldParams.model_validate(
            {
                **self.model_dump(exclude={"variant", "sensor"}),
                "sensor": sensor,
                "variant": {"preset": self.variant.preset, **switches},
            }
        )
