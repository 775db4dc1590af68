"""The automation sensor: on by default, so editing lambda and reloading re-runs exactly what went stale."""

import dagster as dg


def build() -> list[dg.AutomationConditionSensorDefinition]:
    """One sensor evaluating every asset's `rematerialize_when_stale` condition (assets/common.py)."""
    return [
        dg.AutomationConditionSensorDefinition(
            "rematerialize_stale_assets",
            target=dg.AssetSelection.all(),
            default_status=dg.DefaultSensorStatus.RUNNING,
            minimum_interval_seconds=30,
            description="Re-materializes assets whose params (code version) changed, then their dependents.",
        )
    ]
