"""The one way assets are declared: a params slice, a code-version prefix, and the automation rule.

An asset body never sees the profile: it takes a `params` argument, a `ParamsView` that lets it read only
the paths it declares (pipeline/versioning.py), and the paths it read go out as `params_read` metadata
(the IO manager writes them into the artifact's manifest beside the declared values, which it reads from
the definition metadata's `PARAMS_RECORD`). The UI shows the declared values as the `params` table, one row
per leaf with its docstring, after the materialization's own numbers.
"""

from __future__ import annotations

import functools
import inspect
import json
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

import dagster as dg

from components.reports.markdown import round_floats
from components.reports.records import TableRecord
from params import Profile
from params.base import Section
from pipeline import lifeline
from pipeline.versioning import PARAMS_RECORD, ParamsView, code_version, params_markdown, slice_values

PARAMS_ARG = "params"
"""Name of the asset-body argument that receives the asset's ParamsView."""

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


PRIORITY = {
    "expert_demonstrations": 40,
    "eval_oracle_rule": 30,
    "diffusion_checkpoint": 20,
    "mattdiff_checkpoint": 20,
    "demonstration_features": 15,
    "eval_oracle_rule_heldout": 5,
}
"""Run order among ready steps (the `dagster/priority` op tag; higher first, default 0), not a result: the
critical path plans -> demonstrations -> training -> learned evaluations starts first, and the single
longest task (Oracle-rule, branching every expert at each decision) starts beside it, so the many short
rule-based evaluations fill the idle core instead of delaying training. Selector heads come before the
evaluations that read them; the held-out Oracle-rule, the second-longest task, comes after them (ahead of
training it would hold a core the critical path needs) and before the short rule-based evaluations."""
SELECTOR_PRIORITY = 10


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
    priority: int | None = None,
) -> Callable[[Callable[..., Any]], dg.AssetsDefinition]:
    """Decorator: an asset whose code_version hashes exactly `params` (dotted paths into the profile).

    The decorated body takes `params: ParamsView` (any position after `context`) and returns a
    `dg.Output`; it may read only the declared paths, and must not close over params sections.
    `priority` (default `PRIORITY.get(name, 0)`) orders ready steps; it changes no result or version.
    """
    version = code_version(prefix, profile, params, extra_version)
    values = slice_values(profile, params)
    table = params_markdown(profile, params)
    declared = tuple(params)

    def wrap(fn: Callable[..., Any]) -> dg.AssetsDefinition:
        _check_body(name, fn)
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def body(*args: Any, **kwargs: Any) -> dg.Output:
            lifeline.bind_step_to_run()  # the step dies with its run (pipeline/lifeline.py)
            view = ParamsView(profile, declared, name)
            started, wall, cpu = time.time(), time.perf_counter(), time.process_time()
            out = fn(*args, **{PARAMS_ARG: view}, **kwargs)
            if not isinstance(out, dg.Output):
                raise TypeError(f"asset {name!r} must return a dg.Output, got {type(out).__name__}")
            # The body's own cost (the export's stage timings), never part of a result or a version.
            timing = {
                "started_at": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
                "wall_s": round(time.perf_counter() - wall, 1),
                "cpu_s": round(time.process_time() - cpu, 1),
            }
            return out.with_metadata(
                {**out.metadata, "params_read": dg.MetadataValue.json(sorted(view.reads)), **timing}
            )

        body.__signature__ = sig.replace(parameters=[p for n, p in sig.parameters.items() if n != PARAMS_ARG])
        body.__annotations__ = {k: v for k, v in fn.__annotations__.items() if k != PARAMS_ARG}
        return dg.asset(
            name=name,
            ins=dict(ins or {}),
            code_version=version,
            group_name=group,
            description=description or (fn.__doc__ or "").strip() or None,
            # What a reader looks for first comes first; the params are a table, in a dialog when long.
            metadata={
                "profile": profile.name,
                "code_version": version,
                "params": dg.MetadataValue.md(table),
                PARAMS_RECORD: dg.MetadataValue.text(json.dumps(values, sort_keys=True)),
            },
            kinds=kinds,
            op_tags={"dagster/priority": str(PRIORITY.get(name, 0) if priority is None else priority)},
            automation_condition=REMATERIALIZE_WHEN_STALE,
        )(body)

    return wrap


def _check_body(asset: str, fn: Callable[..., Any]) -> None:
    """The body reads params only through its view: it takes `params` and closes over no params section."""
    if PARAMS_ARG not in inspect.signature(fn).parameters:
        raise TypeError(f"asset {asset!r}: its body must take a {PARAMS_ARG!r} argument (its ParamsView)")
    for var, cell in zip(fn.__code__.co_freevars, fn.__closure__ or (), strict=True):
        try:
            value = cell.cell_contents
        except ValueError:  # an empty cell: a name assigned later in the enclosing scope
            continue
        if isinstance(value, Section):
            raise TypeError(
                f"asset {asset!r}: its body closes over params ({var!r}, a {type(value).__name__}); "
                f"read them through its {PARAMS_ARG!r} view so that only declared paths can be read"
            )


def record_asset(
    profile: Profile,
    rec: TableRecord,
    *,
    reads: Sequence[str],
    ins: Mapping[str, dg.AssetIn],
    description: str | None = None,
    extra_version: dict[str, Any] | None = None,
) -> Callable[[Callable[..., Any]], dg.AssetsDefinition]:
    """Decorator: the report asset `rec` declares (name, prefix, group, kinds, description), declaring its
    record's params plus `reads` (what else its body reads); `description` overrides the record's;
    `extra_version` is hashed into the code version beside the params (a committed file the body reads)."""
    return versioned_asset(
        profile,
        name=rec.asset,
        params=(*rec.params, *reads),
        prefix=rec.prefix,
        group=rec.group,
        ins=ins,
        kinds=set(rec.kinds) or None,
        description=rec.description if description is None else description,
        extra_version=extra_version,
    )
