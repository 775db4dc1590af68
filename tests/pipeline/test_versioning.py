"""The params view (pipeline/versioning.py) and the asset decorator that hands it to every body.

The view is what makes "an asset's code_version hashes exactly the params it reads" enforceable: each
case below is one way a body could read a value its code version does not hash, and each must fail
loudly, naming the asset and the dotted path.
"""

import pickle

import dagster as dg
import numpy as np
import pytest

from components.artifacts import read_manifest
from components.world.grid import FloorPlan
from components.world.plan_set import FloorPlanSet
from params import load_profile, profile_path
from params.world import RobotParams, WorldParams
from pipeline.assets.common import versioned_asset
from pipeline.io_manager import ArtifactIOManager
from pipeline.versioning import (
    PARAMS_RECORD,
    ParamsView,
    UndeclaredParamsRead,
    covers,
    params_markdown,
    params_record,
)

PROFILE = load_profile(profile_path("smoke"))


def _view(*declared: str) -> ParamsView:
    return ParamsView(PROFILE, declared, "some_asset")


@pytest.mark.parametrize(
    ("declared", "path", "allowed"),
    [
        ("world", "world", True),
        ("world", "world.robot.v_max", True),
        ("world.robot", "world", False),
        ("evaluation.lam", "evaluation.lambdas", False),
        ("models.diffusion", "models.diffusion_x", False),
    ],
)
def test_covers(declared, path, allowed):
    assert covers(declared, path) is allowed


def test_a_declared_leaf_reads_its_value_and_is_recorded():
    v = _view("evaluation.lam", "evaluation.steps")
    assert v.evaluation.lam == PROFILE.evaluation.lam == 1.0
    assert v.reads == {"evaluation.lam"}
    assert v.evaluation.steps == 120
    assert v.reads == {"evaluation.lam", "evaluation.steps"}


def test_a_declared_section_is_the_real_model_and_counts_as_reading_all_of_it():
    """Passing `params.world` to a component reads every world field, so the whole path is recorded."""
    v = _view("world")
    world = v.world
    assert isinstance(world, WorldParams) and world is PROFILE.world
    assert world.robot.v_max == PROFILE.world.robot.v_max
    assert v.reads == {"world"}


def test_a_node_above_the_declared_paths_is_itself_a_guarded_view():
    v = _view("world.robot", "models.diffusion.sampler")
    assert isinstance(v.world, ParamsView) and isinstance(v.world.robot, RobotParams)
    assert v.models.diffusion.sampler == "ddim"
    assert v.reads == {"world.robot", "models.diffusion.sampler"}
    with pytest.raises(UndeclaredParamsRead, match=r"'some_asset' read params path 'world\.sensor'"):
        _ = v.world.sensor
    with pytest.raises(UndeclaredParamsRead, match=r"'models\.diffusion\.ddim_steps'"):
        _ = v.models.diffusion.ddim_steps


@pytest.mark.parametrize(
    ("path", "refused"),
    [
        ("evaluation.bootstrap_samples", "evaluation.bootstrap_samples"),
        ("name", "name"),
        ("data.seed", "data"),
    ],
)
def test_an_undeclared_read_names_the_asset_the_path_and_the_declaration(path, refused):
    v = _view("evaluation.lam")
    node = v
    with pytest.raises(UndeclaredParamsRead) as err:
        for part in path.split("."):
            node = getattr(node, part)
    assert f"'some_asset' read params path {refused!r}," in str(err.value)
    assert "declared: evaluation.lam" in str(err.value)
    assert v.reads == frozenset()


def test_getattr_with_a_default_cannot_swallow_an_undeclared_read():
    with pytest.raises(UndeclaredParamsRead):
        getattr(_view("evaluation.lam"), "data", None)


def test_model_methods_on_a_partial_view_read_the_whole_node():
    v = _view("models.train")
    with pytest.raises(UndeclaredParamsRead, match=r"'models' \(through \.model_dump\)"):
        v.models.model_dump()
    with pytest.raises(UndeclaredParamsRead, match="through .d"):
        _ = _view("models.encoder.d_map").models.encoder.d


def test_unknown_fields_are_attribute_errors():
    with pytest.raises(AttributeError, match="no field 'lamda'"):
        _ = _view("evaluation.lam").evaluation.lamda


def test_the_view_is_read_only_and_cannot_leave_the_process():
    v = _view("evaluation.lam")
    with pytest.raises(TypeError, match="read-only"):
        v.evaluation = None
    with pytest.raises(TypeError, match="'some_asset'.*cannot be pickled"):
        pickle.dumps(v.evaluation)


def test_a_declared_path_must_be_a_field():
    with pytest.raises(KeyError, match="evaluation.lamda"):
        _view("evaluation.lamda")


def _plans() -> FloorPlanSet:
    free = np.zeros((4, 4), bool)
    free[1:3, 1:3] = True
    return FloorPlanSet((FloorPlan("tiny", free, 100.0, "procedural"),))


def test_a_body_that_closes_over_params_is_refused_at_definition_time():
    p = PROFILE.evaluation
    with pytest.raises(TypeError, match=r"'tiny'.*closes over params \('p', a EvaluationParams\)"):

        @versioned_asset(PROFILE, name="tiny", params=("evaluation.lam",), prefix="t1", group="g")
        def tiny(params: ParamsView) -> dg.Output[FloorPlanSet]:
            return dg.Output(_plans(), metadata={"lam": p.lam})


def test_a_body_without_a_params_argument_is_refused():
    with pytest.raises(TypeError, match="'params' argument"):

        @versioned_asset(PROFILE, name="tiny", params=(), prefix="t1", group="g")
        def tiny() -> dg.Output[FloorPlanSet]:
            return dg.Output(_plans())


def _materialize(tmp_path, read: str) -> dg.ExecuteInProcessResult:
    @versioned_asset(PROFILE, name="tiny", params=("evaluation.lam", "world.robot"), prefix="t1", group="g")
    def tiny(context: dg.AssetExecutionContext, params: ParamsView) -> dg.Output[FloorPlanSet]:
        node = params
        for part in read.split("."):
            node = getattr(node, part)
        return dg.Output(_plans(), metadata={"value": str(node)})

    return dg.materialize(
        [tiny], resources={"io_manager": ArtifactIOManager(base_dir=str(tmp_path))}, raise_on_error=False
    )


def test_a_materialization_records_the_paths_read(tmp_path):
    result = _materialize(tmp_path, "world.robot")
    assert result.success
    (event,) = result.asset_materializations_for_node("tiny")
    assert event.metadata["params_read"].value == ["world.robot"]
    manifest = read_manifest(tmp_path / "tiny")  # the IO manager keeps both beside the value
    assert manifest["params_read"] == ["world.robot"]
    assert sorted(manifest["params"]) == ["evaluation.lam", "world.robot"]
    assert manifest["params"]["world.robot"] == PROFILE.world.robot.model_dump(mode="json")


def test_the_ui_shows_the_params_as_a_table_after_profile_and_code_version():
    """Definition metadata: profile and code version first, then the params as a Markdown table (one row
    per leaf, with its docstring), and the same values as one line of JSON for the manifest: no JSON entry
    that Dagster would draw inline, one value per line."""

    @versioned_asset(PROFILE, name="tiny", params=("evaluation.lam", "world.robot"), prefix="t1", group="g")
    def tiny(params: ParamsView) -> dg.Output[FloorPlanSet]:
        return dg.Output(_plans())

    meta = tiny.metadata_by_key[dg.AssetKey("tiny")]
    assert list(meta) == ["profile", "code_version", "params", PARAMS_RECORD]
    assert not any(isinstance(v, dg.JsonMetadataValue) for v in meta.values())
    table = meta["params"].value
    assert table.splitlines()[:2] == ["| Param | Value | Meaning |", "|---|---|---|"]
    assert f"| evaluation.lam | `{PROFILE.evaluation.lam}` | Pessimism coefficient lambda" in table
    leaves = [line.split(" | ")[0].strip("| ") for line in table.splitlines()[2:]]
    assert leaves[1:] == [f"world.robot.{f}" for f in type(PROFILE.world.robot).model_fields]
    assert params_record(meta) == {
        "evaluation.lam": PROFILE.evaluation.lam,
        "world.robot": PROFILE.world.robot.model_dump(mode="json"),
    }


def test_params_markdown_of_no_params_says_so():
    assert params_markdown(PROFILE, ()) == "No params: the asset reads none."


def test_a_materialization_with_an_undeclared_read_fails_naming_asset_and_path(tmp_path):
    result = _materialize(tmp_path, "evaluation.seed")
    assert not result.success
    (failure,) = [e for e in result.all_events if e.is_step_failure]
    message = str(failure.step_failure_data.error)
    assert "UndeclaredParamsRead" in message and "'tiny' read params path 'evaluation.seed'" in message
