"""The one way assets are declared: a params slice, a code-version prefix, and the automation rule."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import dagster as dg

from components.reports.markdown import round_floats
from params import Profile
from pipeline.versioning import code_version, slice_values

# Re-materialize what was materialized before when its own code version changes (e.g. lambda edited
# in params and the code location reloaded) or when an upstream asset was re-materialized. Missing
# assets are left to the user, so `dagster dev` never starts hours of training by itself.
REMATERIALIZE_WHEN_STALE = (
    (
        dg.AutomationCondition.code_version_changed() | dg.AutomationCondition.any_deps_updated()
    ).since_last_handled()
    & ~dg.AutomationCondition.missing()
    & ~dg.AutomationCondition.any_deps_missing()
    & ~dg.AutomationCondition.any_deps_in_progress()
    & ~dg.AutomationCondition.in_progress()
).with_label("rematerialize_when_stale")


def output(value: Any, metadata: Mapping[str, Any]) -> dg.Output:
    """An asset's value with its metadata, floats rounded to 4 significant digits for the UI."""
    return dg.Output(value, metadata=round_floats(dict(metadata)))


def versioned_asset(
    profile: Profile,
    *,
    name: str,
    params: Sequence[str],
    prefix: str,
    group: str,
    ins: Mapping[str, dg.AssetIn] | None = None,
    description: str | None = None,
    kinds: set[str] | None = None,
    extra_version: dict[str, Any] | None = None,
) -> Callable[[Callable[..., Any]], dg.AssetsDefinition]:
    """Decorator: an asset whose code_version hashes exactly `params` (dotted paths into the profile)."""
    version = code_version(prefix, profile, params, extra_version)
    values = slice_values(profile, params)

    def wrap(fn: Callable[..., Any]) -> dg.AssetsDefinition:
        return dg.asset(
            name=name,
            ins=dict(ins or {}),
            code_version=version,
            group_name=group,
            description=description or (fn.__doc__ or "").strip() or None,
            metadata={
                "params": dg.MetadataValue.json(values),
                "code_version": version,
                "profile": profile.name,
            },
            kinds=kinds,
            automation_condition=REMATERIALIZE_WHEN_STALE,
        )(fn)

    return wrap
