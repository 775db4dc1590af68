"""Fixtures shared by every test: the repository root and the shared data folder beside it."""

from pathlib import Path

import pytest

_REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The project root (the folder holding pyproject.toml)."""
    return _REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data` beside the project root: real HouseExpo plans and MATT-Diff maps (never committed)."""
    return _REPO_ROOT.parent / "shared" / "data"
