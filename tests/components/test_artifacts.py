"""The artifact store: atomic swaps; a killed write keeps the old version; corrupt folders name themselves."""

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from components.artifacts import (
    ARTIFACT_KINDS,
    GONE,
    KEEP_PREVIOUS,
    ArtifactError,
    read_manifest,
    save_artifact,
)
from components.artifacts import load_artifact as _load_artifact


@dataclass(frozen=True)
class _Vector:
    KIND = "test_vector"
    values: np.ndarray

    def save(self, folder: Path) -> None:
        np.save(folder / "values.npy", self.values)

    @classmethod
    def load(cls, folder: Path) -> "_Vector":
        return cls(np.load(folder / "values.npy"))


KINDS = {**ARTIFACT_KINDS, _Vector.KIND: _Vector}


def load_artifact(root, expected_kind=None):
    return _load_artifact(root, expected_kind, KINDS)


class _Exploding(_Vector):
    KIND = "test_vector"

    def save(self, folder: Path) -> None:
        np.save(folder / "values.npy", self.values)
        raise KeyboardInterrupt("killed mid-write")


def test_round_trip_and_manifest(tmp_path):
    save_artifact(_Vector(np.arange(4.0)), tmp_path / "a", {"code_version": "v1-abc"})
    loaded = load_artifact(tmp_path / "a", expected_kind="test_vector")
    np.testing.assert_array_equal(loaded.values, np.arange(4.0))
    assert read_manifest(tmp_path / "a")["code_version"] == "v1-abc"


def _versions(root: Path) -> list[Path]:
    return [p for p in root.iterdir() if p.name.startswith("v-")]


def test_the_store_keeps_one_earlier_version_whole_and_says_older_ones_are_gone(tmp_path):
    assert KEEP_PREVIOUS == 1
    first = save_artifact(_Vector(np.zeros(2)), tmp_path / "a", {"code_version": "first", "run_id": "r1"})
    second = save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    np.testing.assert_array_equal(load_artifact(tmp_path / "a").values, np.ones(2))
    assert sorted(_versions(tmp_path / "a")) == sorted([first, second])
    assert (first / "values.npy").is_file()  # the version a failed or unwanted re-run replaced
    third = save_artifact(_Vector(np.full(2, 2.0)), tmp_path / "a")
    assert sorted(_versions(tmp_path / "a")) == sorted([first, second, third])
    assert (second / "values.npy").is_file() and (tmp_path / "a" / "current").resolve() == third
    # The oldest is emptied to a note that names it gone, the version that replaced it and its manifest.
    assert [p.name for p in first.iterdir()] == [GONE]
    note = (first / GONE).read_text()
    assert "is gone" in note and third.name in note and '"code_version": "first"' in note and "r1" in note
    save_artifact(_Vector(np.full(2, 3.0)), tmp_path / "a")
    assert [p.name for p in second.iterdir()] == [GONE] and [p.name for p in first.iterdir()] == [GONE]
    assert (third / "values.npy").is_file()


def test_a_refused_swap_writes_nothing_and_keeps_current(tmp_path):
    kept = save_artifact(_Vector(np.full(3, 7.0)), tmp_path / "a")
    seen = []

    def refuse() -> None:
        seen.append(sorted(p.name for p in (tmp_path / "a").iterdir() if p.name.startswith("tmp-")))
        raise RuntimeError("the run is gone")

    with pytest.raises(RuntimeError, match="the run is gone"):
        save_artifact(_Vector(np.zeros(3)), tmp_path / "a", before_swap=refuse)
    assert len(seen) == 1 and len(seen[0]) == 1  # asked once, with the complete new folder still aside
    assert (tmp_path / "a" / "current").resolve() == kept and _versions(tmp_path / "a") == [kept]
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith("tmp-")]
    np.testing.assert_array_equal(load_artifact(tmp_path / "a").values, np.full(3, 7.0))


def test_killed_write_leaves_previous_version_intact(tmp_path):
    save_artifact(_Vector(np.full(3, 7.0)), tmp_path / "a")
    with pytest.raises(KeyboardInterrupt):
        save_artifact(_Exploding(np.zeros(3)), tmp_path / "a")
    np.testing.assert_array_equal(load_artifact(tmp_path / "a").values, np.full(3, 7.0))
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith("tmp-")]


def test_missing_artifact_names_path(tmp_path):
    with pytest.raises(ArtifactError, match="materialize the asset first"):
        load_artifact(tmp_path / "nothing")


def test_corrupt_artifact_names_file_and_remedy(tmp_path):
    folder = save_artifact(_Vector(np.arange(3.0)), tmp_path / "a")
    (folder / "values.npy").write_bytes(b"not a numpy file")
    with pytest.raises(ArtifactError, match=r"corrupt 'test_vector' artifact.*re-materialize") as err:
        load_artifact(tmp_path / "a")
    assert str(folder) in str(err.value)


def test_wrong_kind_is_refused(tmp_path):
    save_artifact(_Vector(np.arange(3.0)), tmp_path / "a")
    with pytest.raises(ArtifactError, match="expected 'floorplans'"):
        load_artifact(tmp_path / "a", expected_kind="floorplans")


def test_an_unknown_kind_names_the_folder_and_the_known_ones(tmp_path):
    folder = save_artifact(_Vector(np.arange(3.0)), tmp_path / "a")
    with pytest.raises(
        ArtifactError, match=r"unknown artifact kind 'test_vector'; known: \['demonstrations'"
    ):
        _load_artifact(tmp_path / "a")  # the project's table does not hold the test kind
    assert str(folder) in str(pytest.raises(ArtifactError, _load_artifact, tmp_path / "a").value)


def test_every_kind_is_listed_under_its_own_kind():
    assert len(ARTIFACT_KINDS) == 10
    for kind, cls in ARTIFACT_KINDS.items():
        assert cls.KIND == kind and callable(cls.save) and callable(cls.load)


def test_kinds_table_refuses_two_classes_of_one_kind():
    from components.artifacts import _kinds

    class _Other(_Vector):
        pass

    assert _kinds(_Vector) == {"test_vector": _Vector}
    with pytest.raises(
        ValueError, match=r"artifact kind 'test_vector' is claimed by .*_Vector.* and .*_Other"
    ):
        _kinds(_Vector, _Other)


def test_manifest_is_sorted_indented_json_with_paths_as_strings(tmp_path):
    folder = save_artifact(_Vector(np.zeros(1)), tmp_path / "deep" / "er" / "a", {"b": 1, "a": Path("x/y")})
    assert re.fullmatch(r"v-[0-9a-f]{12}", folder.name)
    text = (folder / "artifact.json").read_text()
    assert text == json.dumps({"a": "x/y", "b": 1, "kind": "test_vector"}, indent=2, sort_keys=True)


def test_unreadable_manifest_names_the_file(tmp_path):
    folder = save_artifact(_Vector(np.zeros(1)), tmp_path / "a")
    (folder / "artifact.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="unreadable manifest") as err:
        read_manifest(tmp_path / "a")
    assert str(folder / "artifact.json") in str(err.value)


def test_corrupt_artifact_names_the_exception_type(tmp_path):
    folder = save_artifact(_Vector(np.arange(3.0)), tmp_path / "a")
    (folder / "values.npy").write_bytes(b"not a numpy file")
    with pytest.raises(ArtifactError, match=r"\((ValueError|UnpicklingError|OSError): "):
        load_artifact(tmp_path / "a")


class _Vanishing(_Vector):
    KIND = "test_vector"

    def save(self, folder: Path) -> None:
        shutil.rmtree(folder)  # the clean-up then finds nothing to remove
        raise RuntimeError("the writer's own error")


def test_a_failed_write_raises_its_own_error_even_when_its_folder_is_gone(tmp_path):
    with pytest.raises(RuntimeError, match="the writer's own error"):
        save_artifact(_Vanishing(np.zeros(1)), tmp_path / "a")


def test_an_old_version_that_cannot_be_removed_does_not_fail_the_write(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "v-stray-file").write_text("not a folder")  # rmtree refuses a plain file
    save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    np.testing.assert_array_equal(load_artifact(tmp_path / "a").values, np.ones(2))


@dataclass(frozen=True)
class _Nested(_Vector):
    """A value stored with a sub-folder (as checkpoints keep their parts)."""

    KIND = "test_vector"

    def save(self, folder: Path) -> None:
        (folder / "part").mkdir()
        np.save(folder / "part" / "values.npy", self.values)
        np.save(folder / "values.npy", self.values)


def test_an_emptied_version_keeps_only_its_note_whatever_it_held(tmp_path):
    old = save_artifact(_Nested(np.zeros(2)), tmp_path / "a", {"code_version": "c0"})
    manifest = (old / "artifact.json").read_text()
    save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    newest = save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    assert [p.name for p in old.iterdir()] == [GONE]  # the sub-folder went too
    note = (old / GONE).read_text()
    assert note.startswith(f"# This version of `a` is gone\n\nReplaced by `{newest.name}`; emptied ")
    assert re.search(r"emptied \d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00\. ", note)  # UTC, to the second
    assert note.endswith(f"(components/artifacts.py). Its manifest was:\n\n```json\n{manifest}\n```\n")


def test_an_old_version_that_cannot_be_emptied_leaves_the_others_emptied(tmp_path, monkeypatch):
    import components.artifacts as artifacts

    first = save_artifact(_Vector(np.zeros(2)), tmp_path / "a")
    second = save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    (second / GONE).mkdir()  # its note cannot be written: emptying it fails with an OSError
    monkeypatch.setattr(artifacts, "KEEP_PREVIOUS", 0)
    third = save_artifact(_Vector(np.full(2, 2.0)), tmp_path / "a")
    assert (tmp_path / "a" / "current").resolve() == third
    assert (second / "values.npy").is_file()  # the one that failed is left as it was
    assert [p.name for p in first.iterdir()] == [GONE]  # ... and the older one is still emptied
