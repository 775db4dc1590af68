"""The artifact store: atomic swaps; a killed write keeps the old version; corrupt folders name themselves."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from components.artifacts import ARTIFACT_KINDS, ArtifactError, read_manifest, save_artifact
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


def test_second_write_replaces_and_cleans_old_version(tmp_path):
    save_artifact(_Vector(np.zeros(2)), tmp_path / "a")
    save_artifact(_Vector(np.ones(2)), tmp_path / "a")
    np.testing.assert_array_equal(load_artifact(tmp_path / "a").values, np.ones(2))
    assert len([p for p in (tmp_path / "a").iterdir() if p.name.startswith("v-")]) == 1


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
    assert len(ARTIFACT_KINDS) == 8
    for kind, cls in ARTIFACT_KINDS.items():
        assert cls.KIND == kind and callable(cls.save) and callable(cls.load)
