"""Data flows one way (STYLE.md rule 16): every `components` import points down the floors, or stays level.

The test reads every module under `components/` with `ast` (imports inside functions and `TYPE_CHECKING`
blocks included, since an arrow is an arrow wherever it is written), maps each `components.X` import to
the floor of X and fails, naming the file, the line and both floors, on one that points up. A sub-package
or top-level module missing from `FLOORS` fails too: a new room must be placed on a floor before it is
used. `params/` is not a floor of `components/`: it lies beneath every one of them.

Cases: the real tree; and, on hand-written sources, an upward import is reported with both floors, a
level or downward one is not, a relative import resolves to its package, and an unknown room is refused.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COMPONENTS = ROOT / "components"

FLOORS: dict[str, int] = {
    "seeding": 0,
    "executors": 0,
    "plan_cache": 0,
    "tracking": 1,
    "world": 2,
    "experts": 3,
    "branching": 4,
    "data": 5,
    "models": 6,
    "selectors": 7,
    "evaluation": 8,
    "reports": 9,
    "artifacts": 10,
}
"""Room (sub-package or top-level module of `components/`) -> floor; a module imports only rooms on its own
floor or below. 0 is the shared machinery every floor may use (seed streams, episode executors); 10 is the
store, which names every kind of stored value and so may import every floor."""

TOP_LEVEL = {"__init__"}
"""Modules of `components/` itself that are no room: the package docstring."""


def room_of(module: str) -> str | None:
    """'components.world.env' -> 'world'; None for 'components' itself or a module outside it."""
    parts = module.split(".")
    if parts[0] != "components" or len(parts) < 2:
        return None
    return parts[1]


def module_name(path: Path, root: Path) -> str:
    """Dotted name of the module at `path` under the folder `root` that holds `components/`."""
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in `tree`; relative imports are resolved against `module`.

    `from components import world` names the module `components.world`; `from components.world import
    env` names `components.world`, whose floor is the same.
    """
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                package = module.split(".") if is_package else module.split(".")[:-1]
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "components":
                out += [(node.lineno, f"components.{alias.name}") for alias in node.names]
            else:
                out.append((node.lineno, target))
    return out


def floor_violations(root: Path) -> list[str]:
    """Every import under `root`/components that points up the floors or names a room without a floor."""
    problems = []
    for path in sorted((root / "components").rglob("*.py")):
        module = module_name(path, root)
        here = room_of(module)
        rel = path.relative_to(root)
        if here is None or (path.parent == root / "components" and here in TOP_LEVEL):
            here_floor = max(FLOORS.values())  # the package's own __init__ may name any room
        elif here not in FLOORS:
            problems.append(f"{rel}: room '{here}' has no floor: place it in FLOORS")
            continue
        else:
            here_floor = FLOORS[here]
        tree = ast.parse(path.read_text(), filename=str(path))
        for line, target in imported_modules(tree, module, path.name == "__init__.py"):
            there = room_of(target)
            if there is None:
                continue
            if there not in FLOORS:
                problems.append(f"{rel}:{line}: imports {target}, whose room '{there}' has no floor")
            elif FLOORS[there] > here_floor:
                problems.append(
                    f"{rel}:{line}: {here} (floor {here_floor}) imports {target} "
                    f"({there}, floor {FLOORS[there]}): the import points up"
                )
    return problems


def test_no_import_of_components_points_up_the_floors():
    rooms = {
        p.stem if p.is_file() else p.name for p in COMPONENTS.iterdir() if p.suffix == ".py" or p.is_dir()
    }
    rooms -= TOP_LEVEL | {"__pycache__"}
    assert rooms == set(FLOORS), f"rooms without a floor: {sorted(rooms - set(FLOORS))}"
    assert floor_violations(ROOT) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / "components" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


@pytest.mark.parametrize(
    "files, expected",
    [
        (  # an upward import, named with its file, line and both floors
            {"data/collect.py": "import numpy\nfrom components.evaluation.rollout import Decision\n"},
            [
                "components/data/collect.py:2: data (floor 5) imports components.evaluation.rollout "
                "(evaluation, floor 8): the import points up"
            ],
        ),
        (  # inside a function, and `from components import X`
            {"world/env.py": "def f():\n    from components import experts\n"},
            [
                "components/world/env.py:2: world (floor 2) imports components.experts "
                "(experts, floor 3): the import points up"
            ],
        ),
        (  # level and downward imports are allowed, and so is the store importing every floor
            {
                "evaluation/rollout.py": "from components.executors import LocalExecutor\n"
                "from components.evaluation import registry\nimport components.world.env\n",
                "artifacts.py": "from components.reports.artifact import Figure\n",
            },
            [],
        ),
        (  # a relative import resolves to its own package first
            {"tracking/metrics.py": "from .rewards import reward_labels\nfrom ..world import env\n"},
            [
                "components/tracking/metrics.py:2: tracking (floor 1) imports components.world "
                "(world, floor 2): the import points up"
            ],
        ),
        (  # a new room must be placed on a floor, and so must a room that is imported
            {"online/bandit.py": "x = 1\n", "reports/x.py": "from components.online import bandit\n"},
            [
                "components/online/bandit.py: room 'online' has no floor: place it in FLOORS",
                "components/reports/x.py:1: imports components.online, whose room 'online' has no floor",
            ],
        ),
    ],
)
def test_floor_violations_on_hand_written_trees(tmp_path, files, expected):
    assert floor_violations(_tree(tmp_path, files)) == expected
