"""Code versions that hash exactly the parameters an asset reads, and the view that enforces it.

Each asset declares its params slice once, as dotted paths into the profile. The same declaration feeds
its `code_version` (`code_version`) and the only params its body can see (`ParamsView`): a read outside
the declared paths raises `UndeclaredParamsRead` naming the asset and the path, so the hash and the
reads cannot drift apart.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel

from params import Profile


def slice_value(profile: BaseModel, path: str) -> Any:
    """The params value at a dotted path of fields such as 'evaluation.lam'."""
    node: Any = profile
    for part in path.split("."):
        if not (isinstance(node, BaseModel) and part in type(node).model_fields):
            raise KeyError(f"params path {path!r}: {type(node).__name__} has no field {part!r}")
        node = getattr(node, part)
    return node


def slice_values(profile: Profile, paths: Sequence[str]) -> dict[str, Any]:
    """JSON-ready values of every declared path."""
    out: dict[str, Any] = {}
    for path in paths:
        value = slice_value(profile, path)
        out[path] = value.model_dump(mode="json") if isinstance(value, BaseModel) else _jsonable(value)
    return out


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


PARAMS_RECORD = "params (JSON)"
"""Definition-metadata key of the declared params values as one line of JSON (`params_record`), which the
IO manager writes into each artifact's manifest. The UI's `params` entry is the same values as a table
(`params_markdown`): Dagster draws a JSON entry of under 1000 characters inline, one value per line, which
made a checkpoint's or an evaluation's page mostly a 50-100 line dump."""


def params_record(metadata: Any) -> dict[str, Any]:
    """The declared params values (path -> JSON value) from an asset's definition metadata.

    Raises:
        KeyError: the metadata has no PARAMS_RECORD (an asset not made by `versioned_asset`).
    """
    value = metadata[PARAMS_RECORD]
    return json.loads(getattr(value, "value", value))


def _leaves(node: Any, path: str) -> list[tuple[str, Any, str]]:
    """(dotted path, value, field docstring) of every leaf under `node`, fields in declaration order."""
    if not isinstance(node, BaseModel):
        return [(path, node, "")]
    out = []
    for name, field in type(node).model_fields.items():
        child = getattr(node, name)
        if isinstance(child, BaseModel):
            out += _leaves(child, f"{path}.{name}")
        else:
            out.append((f"{path}.{name}", child, field.description or ""))
    return out


def _doc(profile: BaseModel, path: str) -> str:
    """The docstring of the field at a dotted path (its one line with the source tag)."""
    *parents, name = path.split(".")
    node: Any = profile
    for part in parents:
        node = getattr(node, part)
    return type(node).model_fields[name].description or ""


def params_markdown(profile: Profile, paths: Sequence[str]) -> str:
    """The declared params as a Markdown table: one row per leaf value under each declared path (path,
    value as JSON, the field's docstring with its source tag), in declaration order.

    Raises:
        KeyError: for a path that is not a field (`slice_value`).
    """
    if not paths:
        return "No params: the asset reads none."
    rows = []
    for path in paths:
        value = slice_value(profile, path)
        leaves = (
            _leaves(value, path) if isinstance(value, BaseModel) else [(path, value, _doc(profile, path))]
        )
        for leaf, v, doc in leaves:
            cell = json.dumps(_jsonable(v)).replace("|", "\\|")
            rows.append(f"| {leaf} | `{cell}` | {doc.replace('|', '/').replace(chr(10), ' ')} |")
    return "\n".join(["| Param | Value | Meaning |", "|---|---|---|", *rows]) + "\n"


def code_version(
    prefix: str, profile: Profile, paths: Sequence[str], extra: dict[str, Any] | None = None
) -> str:
    """`<prefix>-<hash of the declared params values>`; bump `prefix` when the code changes meaning."""
    payload = json.dumps({"params": slice_values(profile, paths), "extra": extra or {}}, sort_keys=True)
    return f"{prefix}-{hashlib.sha256(payload.encode()).hexdigest()[:12]}"


def covers(declared: str, path: str) -> bool:
    """True when reading `path` is allowed by the declaration `declared` (equal, or a child of it)."""
    return path == declared or path.startswith(declared + ".")


class UndeclaredParamsRead(LookupError):
    """An asset body read a params path its declaration does not hold.

    Deliberately not an AttributeError, so `getattr(p, name, default)` cannot swallow it.
    """


class ParamsView:
    """Read-only view of a profile that lets an asset body read only the paths it declares.

    Reading a declared path (or anything under one) returns the real value, a pydantic section or a
    leaf, and records the path as read: passing `view.world` to a component counts as reading all of
    `world`. A node above the declared paths (e.g. `models` when only `models.train` is declared) is
    itself a view, so a component it is passed to is guarded the same way, field by field. Any other
    read raises `UndeclaredParamsRead`. A view cannot be pickled (it would leave the guard behind):
    pass a declared section to code that ships values to other processes.

    Args:
        node: the profile (or, for a child view, the section at `path`).
        declared: the asset's declared dotted paths.
        asset: the asset's name, for error messages.
        path: dotted path of `node` in the profile ('' for the profile itself).
        reads: the shared set the root view and all its children record into.
    """

    __slots__ = ("_node", "_declared", "_asset", "_path", "_reads")

    def __init__(
        self,
        node: BaseModel,
        declared: Sequence[str],
        asset: str,
        path: str = "",
        reads: set[str] | None = None,
    ) -> None:
        if not path:
            for d in declared:
                slice_value(node, d)  # a declared path that is not a field fails here, at definition time
        object.__setattr__(self, "_node", node)
        object.__setattr__(self, "_declared", tuple(declared))
        object.__setattr__(self, "_asset", asset)
        object.__setattr__(self, "_path", path)
        object.__setattr__(self, "_reads", set() if reads is None else reads)

    @property
    def reads(self) -> frozenset[str]:
        """Every declared path read so far, through this view or any of its children."""
        return frozenset(self._reads)

    def _undeclared(self, path: str, what: str = "") -> UndeclaredParamsRead:
        return UndeclaredParamsRead(
            f"asset {self._asset!r} read params path {path!r}{what}, which it does not declare "
            f"(declared: {', '.join(self._declared) or 'none'}); add it to the asset's params"
        )

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        node = self._node
        child = f"{self._path}.{name}" if self._path else name
        if name not in type(node).model_fields:
            if hasattr(type(node), name):
                # A model method or property (model_dump, a derived value) reads the whole node.
                raise self._undeclared(self._path or "<profile>", f" (through .{name})")
            raise AttributeError(f"{type(node).__name__} at params path {self._path!r} has no field {name!r}")
        value = getattr(node, name)
        if any(covers(d, child) for d in self._declared):
            self._reads.add(child)
            return value
        if any(d.startswith(child + ".") for d in self._declared):
            return ParamsView(value, self._declared, self._asset, child, self._reads)
        raise self._undeclared(child)

    def __setattr__(self, name: str, value: Any) -> None:
        raise TypeError(f"params are read-only (asset {self._asset!r} set {name!r})")

    def __reduce__(self) -> Any:
        raise TypeError(
            f"asset {self._asset!r}: a params view of {self._path or 'the profile'!r} cannot be pickled; "
            f"pass a declared section (a pydantic model) or plain values to code that ships them"
        )

    def __repr__(self) -> str:
        return f"ParamsView(asset={self._asset!r}, path={self._path!r}, declared={self._declared!r})"
