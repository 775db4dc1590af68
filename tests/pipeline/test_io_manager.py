"""The IO manager, tested by materializing two tiny assets into a temporary store."""

from pathlib import Path

import dagster as dg
import numpy as np
import pytest

from components.artifacts import ArtifactError, load_artifact, read_manifest
from components.world.grid import FloorPlan
from components.world.plan_set import FloorPlanSet
from pipeline.io_manager import ArtifactIOManager
from pipeline.versioning import PARAMS_RECORD


@dg.asset(code_version="t1", metadata={PARAMS_RECORD: '{"answer": 42}', "code_version": "t1"})
def tiny_plans() -> FloorPlanSet:
    free = np.zeros((5, 7), bool)
    free[1:4, 1:6] = True
    return FloorPlanSet((FloorPlan("tiny", free, 100.0, "procedural"),))


@dg.asset
def plan_cells(tiny_plans: FloorPlanSet) -> FloorPlanSet:
    plan = tiny_plans.plans[0]
    return FloorPlanSet((FloorPlan("copy", plan.free.copy(), plan.px_per_m, plan.source),))


def _materialize(store: Path) -> dg.ExecuteInProcessResult:
    return dg.materialize(
        [tiny_plans, plan_cells], resources={"io_manager": ArtifactIOManager(base_dir=str(store))}
    )


def test_values_round_trip_through_the_store(tmp_path):
    result = _materialize(tmp_path)
    assert result.success
    loaded = load_artifact(tmp_path / "plan_cells")
    assert loaded.plans[0].name == "copy" and int(loaded.plans[0].free.sum()) == 15
    manifest = read_manifest(tmp_path / "tiny_plans")
    assert manifest["code_version"] == "t1" and manifest["params"] == {"answer": 42}


def test_corrupt_upstream_names_the_file_and_the_remedy(tmp_path):
    _materialize(tmp_path)
    current = (tmp_path / "tiny_plans" / "current").resolve()
    (current / "plans.json").write_text("{broken")
    with pytest.raises(ArtifactError, match="re-materialize") as err:
        dg.materialize(
            [tiny_plans.to_source_asset(), plan_cells],
            resources={"io_manager": ArtifactIOManager(base_dir=str(tmp_path))},
            selection=[plan_cells],
        )
    assert str(current) in str(err.value)
