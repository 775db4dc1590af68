"""Fixtures shared by every test: the repository root and the shared data folder beside it.

The shared data folder holds real data that may not be committed into the project: HouseExpo floor plans,
MATT-Diff's PNG maps and the paper's table numbers. It is `../shared/data` beside the repository root, or
the folder `$MATT_SHARED_DATA` names. Tests that read it take the `shared_data` fixture, which is the only
place that decides what happens when the folder is missing:

- on a user's fresh clone the test is skipped, and the run ends with one message naming the folder and
  where its data comes from;
- with `CI` set (CI has the folder), the test fails with that message instead.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_REPO_ROOT = Path(__file__).resolve().parents[1]

SHARED_DATA_ENV = "MATT_SHARED_DATA"
"""Environment variable that moves the shared data folder (default `../shared/data` beside the root)."""

SHARED_PARTS = {
    "houseexpo": "HouseExpo JSON floor plans, from github.com/TeaganLi/HouseExpo (HouseExpo/json.tar.gz)",
    "mattdiff_maps": "MATT-Diff's PNG maps, from the map/ folder of github.com/CINAPSLab/MATT-Diff",
    "paper_tables.csv": "the paper's Tables I-III numbers, transcribed from the paper",
}
"""What the tests read from the shared folder, and where each part comes from."""


def shared_data_root() -> Path:
    """The shared data folder: `$MATT_SHARED_DATA` if set, else `../shared/data` beside the repository."""
    override = os.environ.get(SHARED_DATA_ENV)
    return Path(override).resolve() if override else (_REPO_ROOT.parent / "shared" / "data").resolve()


def in_ci() -> bool:
    """True when the `CI` environment variable is set to anything but '', '0' or 'false'."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


def missing_shared_data_message(root: Path) -> str | None:
    """The one message for a missing shared data folder (or missing parts of it); None when complete."""
    missing = [name for name in SHARED_PARTS if not (root / name).exists()]
    if not missing:
        return None
    head = f"folder {root} is missing" if not root.is_dir() else f"folder {root} lacks {', '.join(missing)}"
    parts = "; ".join(f"{name}: {SHARED_PARTS[name]}" for name in missing)
    return (
        f"shared data {head}; the tests that read real plans, maps or the paper's numbers need it. "
        f"Needed: {parts}. Put them there or set {SHARED_DATA_ENV} to their folder; README.md, "
        f"'Real data: HouseExpo plans and the MATT-Diff map', lists the files."
    )


_skipped_for_data: list[str] = []


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The project root (the folder holding pyproject.toml)."""
    return _REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared data folder (`shared_data_root()`): real HouseExpo plans and MATT-Diff maps.

    Skips the requesting test when the folder (or a part of it) is missing, or fails it when `CI` is set.
    """
    root = shared_data_root()
    message = missing_shared_data_message(root)
    if message is not None:
        if in_ci():
            pytest.fail(f"CI is set and {message}", pytrace=False)
        _skipped_for_data.append(message)
        pytest.skip(message)
    return root


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say once, at the end of the run, why the data tests were skipped."""
    if not _skipped_for_data:
        return
    message = _skipped_for_data[0]
    n = sum(
        1
        for report in terminalreporter.stats.get("skipped", [])
        if isinstance(report.longrepr, tuple) and message in str(report.longrepr[2])
    )
    terminalreporter.section("shared data missing")
    terminalreporter.write_line(f"{n} test(s) skipped: {message}")


LONGEST_FILES = (
    "tests/pipeline/test_end_to_end.py",
    "tests/tools/test_conditioning_experiment.py",
    "tests/pipeline/test_heldout.py",
    "tests/components/data/test_collect_independence.py",
    "tests/components/evaluation/test_process_independence.py",
    "tests/pipeline/test_dagster_dev.py",
)
"""Test files that keep one pytest-xdist worker busy for minutes (`./dev test --durations=30` on 2 cores).
`--dist loadfile` hands out whole files in collection order, so these go first: a file of ten minutes
handed out late leaves the other workers idle at the end while it runs (the end-to-end file: about 10 min)."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Collect LONGEST_FILES first, in that order; every other test keeps its place (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}

    def key(item: pytest.Item) -> int:
        path = Path(str(item.path)).resolve()
        relative = path.relative_to(_REPO_ROOT).as_posix() if path.is_relative_to(_REPO_ROOT) else ""
        return rank.get(relative, len(LONGEST_FILES))

    items.sort(key=key)
