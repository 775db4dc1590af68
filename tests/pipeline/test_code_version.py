"""Code versions (pipeline/versioning.py): dotted params paths, JSON-ready slices, the hash of them.

The expected hash is recomputed here from the documented payload ({"params": slice, "extra": extra}, sorted
keys, SHA-256, first 12 hex digits), so a change of payload, ordering or digest length is caught.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from params import Profile
from pipeline.versioning import code_version, slice_value, slice_values

BASE = Profile(name="t")


def _profile(**evaluation) -> Profile:
    return BASE.model_copy(update={"evaluation": BASE.evaluation.model_copy(update=evaluation)})


def test_slice_value_walks_dotted_paths():
    assert slice_value(BASE, "evaluation.lam") == BASE.evaluation.lam
    assert slice_value(BASE, "evaluation") is BASE.evaluation
    assert slice_value(BASE, "world.robot.v_max") == BASE.world.robot.v_max


@pytest.mark.parametrize(
    "path, message",
    [
        ("evaluation.lamda", r"^\"params path 'evaluation.lamda': EvaluationParams has no field 'lamda'\"$"),
        ("nope", r"^\"params path 'nope': Profile has no field 'nope'\"$"),
    ],
)
def test_an_unknown_path_names_the_path_the_section_and_the_field(path, message):
    with pytest.raises(KeyError, match=message):
        slice_value(BASE, path)


def test_slice_values_are_json_ready():
    out = slice_values(BASE, ["evaluation.lambdas", "evaluation", "evaluation.paper_tables_csv", "name"])
    assert list(out) == ["evaluation.lambdas", "evaluation", "evaluation.paper_tables_csv", "name"]
    assert out["evaluation.lambdas"] == [0.0, 0.1, 1.0, 3.0]  # a tuple becomes a list
    assert out["evaluation"] == BASE.evaluation.model_dump(mode="json")
    assert isinstance(out["evaluation"]["paper_tables_csv"], str)
    assert out["evaluation.paper_tables_csv"] == str(Path("../shared/data/paper_tables.csv"))
    assert out["name"] == "t"
    json.dumps(out)  # serializable as is


def _by_hand(prefix: str, params: dict, extra: dict) -> str:
    payload = json.dumps({"params": params, "extra": extra}, sort_keys=True)
    return f"{prefix}-{hashlib.sha256(payload.encode()).hexdigest()[:12]}"


def test_code_version_is_the_prefix_and_the_hash_of_the_slice():
    paths = ["evaluation.lam", "evaluation.episodes"]
    got = code_version("v3", BASE, paths)
    assert got == _by_hand("v3", {"evaluation.lam": 1.0, "evaluation.episodes": BASE.evaluation.episodes}, {})
    assert len(got) == len("v3-") + 12
    with_extra = code_version("v3", BASE, paths, {"b": 2, "a": [1, "x"]})
    assert with_extra == _by_hand(
        "v3",
        {"evaluation.lam": 1.0, "evaluation.episodes": BASE.evaluation.episodes},
        {"a": [1, "x"], "b": 2},
    )
    assert with_extra != got


def test_code_version_changes_exactly_with_the_declared_params():
    paths = ["evaluation.lam"]
    assert code_version("v1", _profile(lam=2.0), paths) != code_version("v1", BASE, paths)
    assert code_version("v1", _profile(episodes=9), paths) == code_version("v1", BASE, paths)
    assert code_version("v2", BASE, paths) != code_version("v1", BASE, paths)
    assert code_version("v1", BASE, paths, {"k": 1}) != code_version("v1", BASE, paths, {"k": 2})
    # The extra's key order does not matter (sorted keys).
    assert code_version("v1", BASE, paths, {"a": 1, "b": 2}) == code_version(
        "v1", BASE, paths, {"b": 2, "a": 1}
    )
