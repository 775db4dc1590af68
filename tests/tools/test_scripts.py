"""The tools that import a shared tools module run as scripts from the project root (`python tools/X.py`),
where the root is not on the path unless the script puts it there."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    "script, option",
    [("held_selector.py", "--hold"), ("oracle_variants.py", "--knows"), ("feature_heads.py", "--features")],
)
def test_it_runs_as_a_script_from_the_project_root(script, option):
    done = subprocess.run(
        [sys.executable, f"tools/{script}", "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert option in done.stdout
