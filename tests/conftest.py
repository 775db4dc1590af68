"""Fixtures shared by every test: the repository root and the shared data folder beside it."""

import sys
from pathlib import Path

import pytest

_REPO_ROOT = Path(__file__).resolve().parents[1]

# pytest's default "prepend" import mode puts this file's folder (tests/) first on sys.path, where the
# folder tests/components would shadow the real `components` package as a namespace package. The project
# root must come first so `import components` finds the package itself.
if sys.path[0] != str(_REPO_ROOT):
    sys.path.insert(0, str(_REPO_ROOT))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The project root (the folder holding pyproject.toml)."""
    return _REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data` beside the project root: real HouseExpo plans and MATT-Diff maps (never committed)."""
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"
