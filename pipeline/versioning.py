"""Code versions that hash exactly the parameters an asset reads.

Each asset declares its params slice once, as dotted paths into the profile; the same declaration
feeds the asset body (`slice_values`) and its `code_version`, so they cannot drift apart.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel

from params import Profile


def slice_value(profile: Profile, path: str) -> Any:
    """The params value at a dotted path such as 'evaluation.lam'."""
    node: Any = profile
    for part in path.split("."):
        if not hasattr(node, part):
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


def code_version(
    prefix: str, profile: Profile, paths: Sequence[str], extra: dict[str, Any] | None = None
) -> str:
    """`<prefix>-<hash of the declared params values>`; bump `prefix` when the code changes meaning."""
    payload = json.dumps({"params": slice_values(profile, paths), "extra": extra or {}}, sort_keys=True)
    return f"{prefix}-{hashlib.sha256(payload.encode()).hexdigest()[:12]}"
