"""Simulator speed on the paper's map (MATT-Diff's first-version PNG, 1909 x 955 px).

Six targets, the default sensor and beliefs, a seeded random action sequence. Prints

    env_steps_per_second            steps/s, step() only (no observation, `seen` never read)
    env_steps_per_second_with_seen  steps/s, step() plus reading `seen` every step (what pi1 does)
    observation_ms_128 / _64        median ms of one observation() call every T_act steps, i.e. with
                                    T_act new frames to render (map_px 128 and 64, crop 256)
    observation_frame_ms_128 / _64  the same divided by the frames rendered per call
    machine                         CPU, cores, load, numpy/torch versions

Run: `python benchmarks/bench_env.py [path/to/map.png]`. Aims: >= 2000 steps/s, observation < 2 ms.
"""

from __future__ import annotations

import sys
import time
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


def _steps_per_second(plan: FloorPlan, world: WorldParams, n: int, read_seen: bool) -> tuple[float, int]:
    env = TrackingEnv(plan, world, HorizonParams(), seed=0)
    acts = _actions(n, 1)
    detections = 0
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
        detections += int(env.detected.sum())
        if read_seen:
            env.seen  # noqa: B018 (materializes the queued view)
    return n / (time.perf_counter() - t0), detections


def _observation_ms(plan: FloorPlan, map_px: int, calls: int) -> float:
    world = WorldParams(targets=TargetParams(n_min=6, n_max=6), observation=ObservationParams(map_px=map_px))
    horizons = HorizonParams()
    env = TrackingEnv(plan, world, horizons, seed=0)
    acts = iter(_actions(horizons.T_act * (calls + 2), 2))

    def control_period() -> None:
        for _ in range(horizons.T_act):
            env.step(next(acts))

    times = []
    for _ in range(calls + 1):
        control_period()
        times.append(time_call(env.observation, repeats=1, warmup=0)["median_ms"])
    return float(np.median(times[1:]))


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_MAP
    plan = _load(path)
    world = WorldParams(targets=TargetParams(n_min=6, n_max=6))
    _steps_per_second(plan, world, 200, read_seen=False)  # warm the table cache
    sps, det = _steps_per_second(plan, world, 3000, read_seen=False)
    report("env_steps_per_second", sps, "steps/s")
    report("env_detections_per_step", det / 3000, "targets")
    report(
        "env_steps_per_second_with_seen", _steps_per_second(plan, world, 1000, read_seen=True)[0], "steps/s"
    )
    T_act = HorizonParams().T_act
    for S in (128, 64):
        ms = _observation_ms(plan, S, calls=60)
        report(f"observation_ms_{S}", ms, "ms")
        report(f"observation_frame_ms_{S}", ms / T_act, "ms")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
