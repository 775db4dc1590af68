"""The code location: the chosen profile's whole asset graph.

The profile is chosen here and nowhere else: `MATT_PROFILE` names a file in params/ (default `smoke`), or
is the path of a profile YAML elsewhere (e.g. an edited copy). Every result-changing value lives in that file
and is hashed into asset code versions; the store location (`MATT_ASSETS_STORE`, default
`assets_store/<profile>`) only says where files land, and `MATT_EPISODE_ENGINE` (`local` | `dask`, default
`local`) with `MATT_DASK_ADDRESS` only says where demonstration and evaluation episodes run
(docs/DISTRIBUTED.md), and `MATT_WORKERS` (`WORKERS`) how many processes load training batches and make up
Dask's local cluster; none of them changes a result.
"""

from __future__ import annotations

import os

# Each asset runs in its own process, two at a time on a 2-core laptop: one BLAS/torch thread per process
# avoids oversubscription, which made training ~10x slower. MATT_THREADS raises it on bigger machines.
THREADS = os.environ.get("MATT_THREADS", "1")
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, THREADS)

from pathlib import Path  # noqa: E402

import dagster as dg  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(int(THREADS))

from params import PROJECT_ROOT, load_profile, profile_file  # noqa: E402
from pipeline import sensors  # noqa: E402
from pipeline.assets import (  # noqa: E402
    ablation,
    demonstrations,
    diagnostics,
    evaluations,
    floorplans,
    models,
    online,
    selectors,
    tables,
)
from pipeline.io_manager import ArtifactIOManager  # noqa: E402
from pipeline.resources import EpisodeEngine  # noqa: E402

PROFILE = load_profile(profile_file(os.environ.get("MATT_PROFILE", "smoke")))
STORE = Path(os.environ.get("MATT_ASSETS_STORE", PROJECT_ROOT / "assets_store" / PROFILE.name))
WORKERS = int(os.environ.get("MATT_WORKERS", "1"))
"""`MATT_WORKERS`, default 1: the DataLoader processes beside the trainer (1 means none: the trainer loads
its own batches) and the worker processes of Dask's local cluster (`MATT_EPISODE_ENGINE=dask`, no address)."""
ENGINE = EpisodeEngine(
    engine=os.environ.get("MATT_EPISODE_ENGINE", "local"),
    dask_address=os.environ.get("MATT_DASK_ADDRESS") or None,
    dask_workers=WORKERS,
)

EXECUTOR = dg.multiprocess_executor.configured(
    {"start_method": {"forkserver": {"preload_modules": ["pipeline.definitions"]}}}, name="multiprocess"
)
"""Each step in its own process, forked from a server that has imported this code location once: a `spawn`ed
step re-imported torch, Dagster and every stage (about 7 s of CPU per step, ~100 steps per graph); a forked
one starts at once. Steps stay separate processes (one torch thread each, two at a time on two cores)."""

STAGES = (floorplans, demonstrations, models, selectors, online, evaluations, ablation, diagnostics, tables)


def build_definitions(
    profile=PROFILE, store: Path = STORE, engine: EpisodeEngine = ENGINE, workers: int = WORKERS
) -> dg.Definitions:
    """Definitions for one profile, store and episode engine; tests call this with their own."""
    built = []
    for stage in STAGES:
        if stage is models:
            built += stage.build(profile, workers=workers if workers > 1 else 0)
        else:
            built += stage.build(profile)
    # Each stage declares an asset's checks beside it (pipeline/checks.py has the builders).
    asset_checks = [d for d in built if isinstance(d, dg.AssetChecksDefinition)]
    return dg.Definitions(
        assets=[d for d in built if not isinstance(d, dg.AssetChecksDefinition)],
        asset_checks=asset_checks,
        sensors=sensors.build(),
        executor=EXECUTOR,
        resources={"io_manager": ArtifactIOManager(base_dir=str(store)), "episode_engine": engine},
    )


defs = build_definitions()
