"""Folder artifacts: how a materialized value lives on disk, written atomically.

Every value that crosses an asset boundary is a frozen dataclass with a `KIND`, `save(folder)` and a
classmethod `load(folder)`, listed in `ARTIFACT_KINDS` (explicit imports, one table). On disk an artifact is

    <root>/current -> v-<uuid>/     (a symlink, swapped with one atomic os.replace)
    <root>/v-<uuid>/artifact.json   (kind, code_version, params of the asset that wrote it)
    <root>/v-<uuid>/...             (Parquet tables, .npy arrays, torch state dicts, JSON)

A killed write leaves only a stray `tmp-*` folder and the previous `current` intact. Nothing is pickled.
The store keeps the current version and `KEEP_PREVIOUS` earlier ones whole; an older version folder is
emptied down to a `GONE.md` that says it is gone and what it held (its manifest), so the path an old
materialization shows in the UI still exists and explains itself.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from components.data.dataset import Demonstrations
from components.evaluation.online import OnlineRun
from components.evaluation.rollout import MethodEvaluation
from components.models.checkpoint import FrozenFeatures, PolicyCheckpoint
from components.reports.artifact import Figure, RenderedTable, SelectorDiagnostics
from components.selectors.artifact import FittedSelector
from components.world.plan_set import FloorPlanSet

CURRENT = "current"
MANIFEST = "artifact.json"
GONE = "GONE.md"
"""The one file left in a version folder that the store no longer keeps."""
KEEP_PREVIOUS = 1
"""Earlier versions kept whole beside `current` (the one a failed or unwanted re-run replaced)."""


class Artifact(Protocol):
    """A value that can write itself into an empty folder and be rebuilt from that folder alone."""

    KIND: str

    def save(self, folder: Path) -> None: ...


class ArtifactError(RuntimeError):
    """An artifact folder is missing, corrupt or of the wrong kind; the message names the path."""


def _kinds(*classes: type) -> dict[str, type]:
    table: dict[str, type] = {}
    for cls in classes:
        if cls.KIND in table:
            raise ValueError(f"artifact kind {cls.KIND!r} is claimed by {table[cls.KIND]} and {cls}")
        table[cls.KIND] = cls
    return table


ARTIFACT_KINDS: dict[str, type] = _kinds(
    FloorPlanSet,
    Demonstrations,
    PolicyCheckpoint,
    FrozenFeatures,
    FittedSelector,
    MethodEvaluation,
    OnlineRun,
    SelectorDiagnostics,
    RenderedTable,
    Figure,
)
"""Every kind of value the store holds: kind -> class (its `load(folder)` rebuilds a value)."""


def save_artifact(
    value: Artifact,
    root: Path,
    info: dict[str, Any] | None = None,
    before_swap: Callable[[], None] | None = None,
) -> Path:
    """Write `value` under `root` and atomically make it the current version; return its folder.

    Args:
        before_swap: called once the new folder is complete, right before `current` moves to it; whatever
            it raises aborts the write (the new folder is removed, `current` and every old version stay).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:12]
    tmp = root / f"tmp-{tag}"
    final = root / f"v-{tag}"
    tmp.mkdir()
    try:
        value.save(tmp)
        manifest = {"kind": value.KIND, **(info or {})}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True, default=str))
        if before_swap is not None:
            before_swap()
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    link_tmp = root / f"current-{tag}"
    os.symlink(final.name, link_tmp)
    os.replace(link_tmp, root / CURRENT)
    _retire_old_versions(root, final)
    return final


def _retire_old_versions(root: Path, current: Path) -> None:
    """Keep the `KEEP_PREVIOUS` newest versions before `current` whole; empty the older ones to a GONE.md."""
    kept = [
        old
        for old in root.iterdir()
        if old.name.startswith("v-") and old != current and old.is_dir() and (old / MANIFEST).is_file()
    ]
    kept.sort(key=lambda folder: (folder / MANIFEST).stat().st_mtime_ns, reverse=True)
    for old in kept[KEEP_PREVIOUS:]:
        try:
            manifest = (old / MANIFEST).read_text()
            note = (
                f"# This version of `{root.name}` is gone\n\n"
                f"Replaced by `{current.name}`; emptied {datetime.now(UTC).isoformat(timespec='seconds')}. "
                f"The store keeps the current version and {KEEP_PREVIOUS} earlier one(s) whole "
                "(components/artifacts.py). Its manifest was:\n\n```json\n" + manifest + "\n```\n"
            )
            (old / GONE).write_text(note)
            for entry in old.iterdir():
                if entry.name != GONE:
                    shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
        except OSError:  # an old version that cannot be emptied never fails the write that replaced it
            continue


def artifact_folder(root: Path) -> Path:
    """The current version folder of an artifact root, or ArtifactError naming the path."""
    link = Path(root) / CURRENT
    if not link.exists():
        raise ArtifactError(f"{link}: no materialized artifact here; materialize the asset first")
    return link.resolve()


def read_manifest(root: Path) -> dict[str, Any]:
    """The manifest of the current version (kind, code_version, params)."""
    folder = artifact_folder(root)
    try:
        return json.loads((folder / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(
            f"{folder / MANIFEST}: unreadable manifest ({exc}); re-materialize the asset"
        ) from exc


def load_artifact(
    root: Path, expected_kind: str | None = None, kinds: Mapping[str, type] = ARTIFACT_KINDS
) -> Any:
    """Rebuild the current value under `root`; a corrupt or foreign folder raises ArtifactError.

    Args:
        kinds: kind -> class to rebuild with (the project's `ARTIFACT_KINDS`; tests pass their own).
    """
    manifest = read_manifest(root)
    folder = artifact_folder(root)
    kind = manifest.get("kind")
    if expected_kind is not None and kind != expected_kind:
        raise ArtifactError(f"{folder}: holds a {kind!r} artifact, expected {expected_kind!r}")
    if kind not in kinds:
        raise ArtifactError(f"{folder}: unknown artifact kind {kind!r}; known: {sorted(kinds)}")
    try:
        return kinds[kind].load(folder)
    except ArtifactError:
        raise
    except Exception as exc:  # noqa: BLE001 - re-raised with the path and the remedy
        raise ArtifactError(
            f"{folder}: corrupt {kind!r} artifact ({type(exc).__name__}: {exc}); re-materialize the asset"
        ) from exc
