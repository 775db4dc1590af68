"""Simulator speed on the paper's map (MATT-Diff's first-version PNG, 1909 x 955 px).

Six targets, the default sensor and beliefs, a seeded random action sequence. Prints

    env_steps_per_second            steps/s, step() only (no observation, `seen` never read), wall clock
    env_steps_per_second_cpu_time   the same by process CPU time (steadier on a shared machine)
    env_detections_per_step         detected targets per step on the way (the random walk rarely sees any)
    env_steps_per_second_with_seen  steps/s, step() plus reading `seen` every step (what pi1 does)
    observation_ms_128 / _64        median ms of one observation() call every T_act steps, i.e. with
                                    T_act new frames to render (map_px 128 and 64, crop 256) and, as
                                    `seen` is never read here, the T_act queued views to mark as seen
                                    (the seen / unseen free channels need them)
    observation_cpu_ms_128 / _64    the same by process CPU time
    observation_frame_ms_128 / _64  the wall-clock figure divided by the frames rendered per call
    machine                         CPU, cores, load, numpy/torch versions

Run: `python benchmarks/bench_env.py [path/to/map.png]`. Aims: >= 2000 steps/s, observation < 2 ms.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import machine_description, report, time_call  # noqa: E402

from components.world.env import TrackingEnv  # noqa: E402
from components.world.grid import FloorPlan  # noqa: E402
from params.horizons import HorizonParams  # noqa: E402
from params.world import ObservationParams, TargetParams, WorldParams  # noqa: E402

DEFAULT_MAP = (
    Path(__file__).resolve().parents[2] / "shared/data/mattdiff_maps/0a1a5807d65749c1194ce1840354be39.png"
)


_BLOCKS = 5
"""Timed blocks per measurement; the median block is reported."""


def _load(path: Path) -> FloorPlan:
    try:
        from components.world.floorplan import load_png
    except ImportError:
        from PIL import Image

        grey = np.asarray(Image.open(path).convert("L"))
        return FloorPlan(path.stem, grey >= 127, 100.0, "png")
    return load_png(path)


def _actions(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.0, 13.0, n), rng.uniform(-1.2, 1.2, n)], axis=1)


def _steps_per_second(plan: FloorPlan, world: WorldParams, n: int, read_seen: bool) -> tuple[dict, int]:
    """Timing of blocks of n steps (median over blocks), and the detections counted on the way."""
    env = TrackingEnv(plan, world, HorizonParams(), seed=0)
    acts = iter(_actions(n * (_BLOCKS + 1), 1))
    detections = [0]

    def block() -> None:
        for _ in range(n):
            env.step(next(acts))
            detections[0] += int(env.detected.sum())
            if read_seen:
                env.seen  # noqa: B018 (materializes the queued view)

    return time_call(block, repeats=_BLOCKS, warmup=1), detections[0]


def _observation_ms(plan: FloorPlan, map_px: int, calls: int) -> tuple[float, float]:
    """Median wall and CPU ms of observation() called once every T_act steps (T_act new frames each)."""
    world = WorldParams(targets=TargetParams(n_min=6, n_max=6), observation=ObservationParams(map_px=map_px))
    horizons = HorizonParams()
    env = TrackingEnv(plan, world, horizons, seed=0)
    acts = iter(_actions(horizons.T_act * (calls + 2), 2))

    def control_period() -> None:
        for _ in range(horizons.T_act):
            env.step(next(acts))

    wall, cpu = [], []
    for _ in range(calls + 1):
        control_period()
        stats = time_call(env.observation, repeats=1, warmup=0)
        wall.append(stats["median_ms"])
        cpu.append(stats["median_cpu_ms"])
    return float(np.median(wall[1:])), float(np.median(cpu[1:]))


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_MAP
    plan = _load(path)
    world = WorldParams(targets=TargetParams(n_min=6, n_max=6))
    n = 600
    stats, det = _steps_per_second(plan, world, n, read_seen=False)
    report("env_steps_per_second", n / stats["median_ms"] * 1e3, "steps/s")
    report("env_steps_per_second_cpu_time", n / stats["median_cpu_ms"] * 1e3, "steps/s")
    report("env_detections_per_step", det / (n * (_BLOCKS + 1)), "targets")
    stats, _ = _steps_per_second(plan, world, n, read_seen=True)
    report("env_steps_per_second_with_seen", n / stats["median_ms"] * 1e3, "steps/s")
    T_act = HorizonParams().T_act
    for S in (128, 64):
        ms, cpu_ms = _observation_ms(plan, S, calls=60)
        report(f"observation_ms_{S}", ms, "ms")
        report(f"observation_cpu_ms_{S}", cpu_ms, "ms")
        report(f"observation_frame_ms_{S}", ms / T_act, "ms")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
