"""The automation sensor and `REMATERIALIZE_WHEN_STALE` (pipeline/assets/common.py), evaluated tick by tick.

Contract (DESIGN.md section 8): in `dagster dev` the sensor is on by default, and editing lambda and
reloading the code location re-materializes exactly the lambda-dependent evaluations and the tables;
checkpoints, demonstrations and selectors are reused, and nothing missing is ever started.

Nothing is trained here. A stand-in multi-asset with the real graph's keys, deps and code versions stands in
for the assets; each "run" materializes the requested keys in one run on the same instance, as the
sensor's single run request would. (`any_deps_updated` ignores a parent updated by a run that also
targeted the child, so runless events would not be a faithful stand-in.) `dg.evaluate_automation_conditions`
then plays the sensor's ticks, each with the previous tick's cursor, over the sensor's own target.

What the ticks show about Dagster 1.13's semantics:
- `code_version_changed` compares with the code version the previous tick saw (its cursor), not with the
  code version of the latest materialization. A cursor that never saw the old version requests nothing,
  which is why DAGSTER_HOME must persist.
- `any_deps_updated` includes parents that `will_be_requested` on the same tick, so the lambda edit
  requests the six evaluations, table_i/table_ii (own code version) and table_iv/figure_1/claims (deps) in one
  tick, not two.
- `since_last_handled` resets on `newly_requested`: the tick after a request asks for nothing again, even
  before the run has finished.
- `~missing` leaves a never-materialized asset alone, and `~any_deps_missing` makes its children wait.
"""

from collections.abc import Set
from pathlib import Path

import dagster as dg
import pytest

from params import load_profile, profile_path
from pipeline.assets.common import REMATERIALIZE_WHEN_STALE
from pipeline.definitions import build_definitions
from tests.pipeline.lambda_contract import LAMBDA_CODE_VERSION_CHANGED, LAMBDA_READERS, LAMBDA_STALE

REUSED = {
    "floorplans",
    "expert_demonstrations",
    "diffusion_checkpoint",
    "mattdiff_checkpoint",
    "vbll_heads",
    "table_iii",
    "eval_vbll_lam_3",
    "eval_explore_rule",
    "eval_mattdiff",
}


def _defs(tmp_path: Path, old: str = "", new: str = "") -> dg.Definitions:
    text = profile_path("smoke").read_text()
    assert old in text, f"smoke.yaml no longer contains {old!r}"
    path = tmp_path / "profile.yaml"
    path.write_text(text.replace(old, new, 1))
    return build_definitions(load_profile(path), tmp_path / "store")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> dg.Definitions:
    return _defs(tmp_path_factory.mktemp("smoke"))


@pytest.fixture(scope="module")
def lam_3(tmp_path_factory) -> dg.Definitions:
    return _defs(tmp_path_factory.mktemp("lam_3"), "  lam: 1.0\n", "  lam: 3.0\n")


def _sensor(defs: dg.Definitions) -> dg.AutomationConditionSensorDefinition:
    (sensor,) = defs.sensors
    assert isinstance(sensor, dg.AutomationConditionSensorDefinition)
    return sensor


def _keys(defs: dg.Definitions) -> set[str]:
    return {k.to_user_string() for k in defs.resolve_asset_graph().get_all_asset_keys()}


def _run(defs: dg.Definitions, instance: dg.DagsterInstance, names: Set[str]) -> None:
    """Materialize `names` in one run of a stand-in with the graph's keys, deps and code versions."""
    graph = defs.resolve_asset_graph()
    specs = [
        dg.AssetSpec(k, deps=graph.get(k).parent_keys, code_version=graph.get(k).code_version, skippable=True)
        for k in graph.get_all_asset_keys()
    ]

    @dg.multi_asset(specs=specs, can_subset=True, name="stand_in")
    def stand_in(context: dg.AssetExecutionContext):
        for key in graph.toposorted_asset_keys:
            if key in context.selected_asset_keys:
                yield dg.MaterializeResult(asset_key=key)

    selection = [dg.AssetKey.from_user_string(n) for n in names]
    assert dg.materialize([stand_in], instance=instance, selection=selection).success


class _Sensor:
    """The sensor's ticks: each evaluation continues from the previous tick's cursor."""

    def __init__(self, instance: dg.DagsterInstance):
        self.instance = instance
        self.cursor = None

    def tick(self, defs: dg.Definitions) -> set[str]:
        result = dg.evaluate_automation_conditions(
            defs=defs,
            instance=self.instance,
            asset_selection=_sensor(defs).asset_selection,
            cursor=self.cursor,
        )
        self.cursor = result.cursor
        return {k for k in _keys(defs) if result.get_num_requested(dg.AssetKey.from_user_string(k))}


def test_sensor_is_running_by_default_and_targets_every_asset(smoke):
    sensor = _sensor(smoke)
    assert sensor.default_status == dg.DefaultSensorStatus.RUNNING
    graph = smoke.resolve_asset_graph()
    assert sensor.asset_selection.resolve(graph) == graph.get_all_asset_keys()


def test_every_asset_carries_the_rule(smoke):
    graph = smoke.resolve_asset_graph()
    assert {k.to_user_string(): graph.get(k).automation_condition for k in graph.get_all_asset_keys()} == {
        k: REMATERIALIZE_WHEN_STALE for k in _keys(smoke)
    }


def test_code_versions_change_for_exactly_the_lambda_readers_and_their_captions(smoke, lam_3):
    before, after = smoke.resolve_asset_graph(), lam_3.resolve_asset_graph()
    changed = {
        k.to_user_string()
        for k in before.get_all_asset_keys()
        if before.get(k).code_version != after.get(k).code_version
    }
    assert changed == LAMBDA_CODE_VERSION_CHANGED


def test_editing_lambda_requests_exactly_the_lambda_dependent_assets(smoke, lam_3):
    instance = dg.DagsterInstance.ephemeral()
    _run(smoke, instance, _keys(smoke))
    sensor = _Sensor(instance)
    assert sensor.tick(smoke) == set(), "a fully materialized graph must be left alone"
    assert sensor.tick(smoke) == set()

    requested = sensor.tick(lam_3)
    assert requested == LAMBDA_STALE
    assert not requested & REUSED
    assert not {k for k in requested if k.endswith(("_checkpoint", "_heads", "demonstrations"))}

    assert sensor.tick(lam_3) == set(), "the request is handled: no second request while it runs"
    _run(lam_3, instance, requested)
    assert sensor.tick(lam_3) == set(), "the run's own updates must not trigger its targets again"


@pytest.mark.parametrize(
    ("materialized", "expected"),
    [
        # Nothing materialized yet: `dagster dev` must never start the training by itself.
        ("none", set()),
        # eval_vbll missing: it is not started, and every table reading it waits (~any_deps_missing);
        # the diagnostics and the online curves do not read it.
        (
            "all_but_eval_vbll",
            (
                LAMBDA_READERS
                | {
                    "selector_diagnostics",
                    "online_vbll_curve",
                    "online_vbll_cf_curve",
                    "rule_selector_diagnostics",
                    "oracle_state_diagnostics",
                }
            )
            - {"eval_vbll"},
        ),
    ],
)
def test_missing_assets_are_never_started(smoke, lam_3, materialized, expected):
    instance = dg.DagsterInstance.ephemeral()
    if materialized != "none":
        _run(smoke, instance, _keys(smoke) - {"eval_vbll"})
    sensor = _Sensor(instance)
    assert sensor.tick(smoke) == set()
    assert sensor.tick(lam_3) == expected


def test_a_rematerialized_upstream_requests_all_of_its_descendants_in_one_tick(smoke):
    instance = dg.DagsterInstance.ephemeral()
    _run(smoke, instance, _keys(smoke))
    sensor = _Sensor(instance)
    assert sensor.tick(smoke) == set()
    _run(smoke, instance, {"vbll_heads"})
    descendants = dg.AssetSelection.assets("vbll_heads").downstream(include_self=False)
    expected = {k.to_user_string() for k in descendants.resolve(smoke.resolve_asset_graph())}
    assert {"table_iii", "eval_vbll_lam_3", "table_i"} <= expected
    assert sensor.tick(smoke) == expected


def test_a_cursor_that_never_saw_the_old_code_versions_requests_nothing(smoke, lam_3):
    """Pins a Dagster semantic the contract relies on: `code_version_changed` compares with the previous
    tick's cursor, not with the materialized code version. A sensor whose cursor is lost (a throwaway
    DAGSTER_HOME) misses the lambda edit; the stale-selection helper (pipeline/stale.py) is the fallback."""
    instance = dg.DagsterInstance.ephemeral()
    _run(smoke, instance, _keys(smoke))
    assert _Sensor(instance).tick(lam_3) == set()
