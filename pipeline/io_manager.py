"""IO manager: every asset value is a folder artifact under `<base_dir>/<asset_key>/` (atomic writes).

A step process that initializes it is bound to its run's process (pipeline/lifeline.py), and a value is
swapped in as `current` only while that run is alive and not marked failed or canceled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import dagster as dg

from components.artifacts import CURRENT, artifact_folder, load_artifact, save_artifact
from pipeline import lifeline
from pipeline.versioning import PARAMS_RECORD, params_record

TIMING = ("started_at", "wall_s", "cpu_s")
"""Output metadata the manifest keeps (pipeline/assets/common.py measures it)."""


def _plain(value: Any) -> Any:
    """Definition metadata arrives wrapped in MetadataValue objects; the manifest wants plain JSON."""
    return getattr(value, "value", value)


class ArtifactIOManager(dg.ConfigurableIOManager):
    """Writes values with `save_artifact` and reads them with `load_artifact`."""

    base_dir: str
    """Root of the store, e.g. assets_store/smoke. Where files land, never what they contain."""

    def setup_for_execution(self, context: dg.InitResourceContext) -> None:
        # Every step process that writes or reads an asset initializes this resource first.
        lifeline.bind_step_to_run()

    def _root(self, key: dg.AssetKey) -> Path:
        return Path(self.base_dir).joinpath(*key.path)

    def current_path(self, key: dg.AssetKey) -> Path:
        """`<base_dir>/<asset key>/current`: where the current version of `key` lives (it may not exist)."""
        return self._root(key) / CURRENT

    def handle_output(self, context: dg.OutputContext, obj: Any) -> None:
        key = context.asset_key
        meta = context.definition_metadata or {}
        out_meta = context.output_metadata or {}
        info = {
            "asset_key": key.to_user_string(),
            "code_version": meta.get("code_version"),
            "params": params_record(meta) if PARAMS_RECORD in meta else None,
            # The paths the body read (pipeline/assets/common.py); each lies inside a declared one.
            "params_read": _plain(out_meta.get("params_read")),
            "run_id": context.run_id,
            # When the body started and what it cost (wall and its process's CPU seconds), for the stage
            # timings of pipeline/export_results.py.
            **{k: _plain(out_meta[k]) for k in TIMING if k in out_meta},
        }

        def run_alive() -> None:
            try:
                instance = context.step_context.instance
            except dg.DagsterInvariantViolationError:  # an OutputContext built without a run (unit tests)
                instance = None
            run = instance.get_run_by_id(context.run_id) if instance is not None else None
            status = run.status.value if run is not None else None
            lifeline.ensure_run_alive(key.to_user_string(), status)

        folder = save_artifact(obj, self._root(key), info, before_swap=run_alive)
        size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
        context.add_output_metadata({"path": dg.MetadataValue.path(str(folder)), "bytes_on_disk": size})

    def load_input(self, context: dg.InputContext) -> Any:
        key = context.upstream_output.asset_key if context.upstream_output else context.asset_key
        root = self._root(key)
        value = load_artifact(root)
        context.log.debug(f"loaded {key.to_user_string()} from {artifact_folder(root)}")
        return value
