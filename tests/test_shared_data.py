"""The `shared_data` fixture of tests/conftest.py on a fresh clone and in CI.

A small test file is run by pytest in a subprocess with `MATT_SHARED_DATA` pointed at a folder that does
not exist (a fresh clone), once without `CI` (the data test is skipped, and the run ends with one message
naming the folder and where the data comes from) and once with `CI=true` (the data test fails, naming the
folder); a complete folder passes under `CI=true`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import SHARED_DATA_ENV, SHARED_PARTS, missing_shared_data_message

SMALL_TEST = """
def test_reads_the_shared_folder(shared_data):
    assert (shared_data / "houseexpo").is_dir()


def test_needs_no_data():
    assert 1 + 1 == 2
"""


def _pytest(tmp_path: Path, data_root: Path, ci: str | None) -> subprocess.CompletedProcess:
    (tmp_path / "test_small.py").write_text(SMALL_TEST)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env[SHARED_DATA_ENV] = str(data_root)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    if ci is not None:
        env["CI"] = ci
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "tests.conftest", "-p", "no:cacheprovider", "test_small.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_missing_folder_skips_with_one_message(tmp_path):
    absent = tmp_path / "no_such_data"
    done = _pytest(tmp_path, absent, ci=None)
    out = done.stdout
    assert done.returncode == 0, out + done.stderr
    assert "1 passed, 1 skipped" in out
    assert out.count("shared data missing") == 1
    summary = out.split("shared data missing", 1)[1]
    assert f"1 test(s) skipped: shared data folder {absent.resolve()} is missing;" in summary
    for source in ("github.com/TeaganLi/HouseExpo", "github.com/CINAPSLab/MATT-Diff", SHARED_DATA_ENV):
        assert summary.count(source) == 1, source


@pytest.mark.parametrize("ci", ["true", "1"])
def test_missing_folder_fails_under_ci(tmp_path, ci):
    absent = tmp_path / "no_such_data"
    done = _pytest(tmp_path, absent, ci=ci)
    out = done.stdout
    assert done.returncode == 1, out + done.stderr
    assert "1 passed, 1 error" in out
    assert f"CI is set and shared data folder {absent.resolve()} is missing" in out
    assert "shared data missing" not in out


def test_complete_folder_passes_under_ci(tmp_path):
    root = tmp_path / "data"
    for name in SHARED_PARTS:
        (root / name).mkdir(parents=True) if "." not in name else (root / name).write_text("x\n")
    done = _pytest(tmp_path, root, ci="true")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 passed" in done.stdout


def test_message_names_each_missing_part(tmp_path):
    (tmp_path / "houseexpo").mkdir()
    message = missing_shared_data_message(tmp_path)
    assert message is not None
    assert f"folder {tmp_path} lacks mattdiff_maps, paper_tables.csv" in message
    assert "github.com/CINAPSLab/MATT-Diff" in message and "github.com/TeaganLi/HouseExpo" not in message
    (tmp_path / "mattdiff_maps").mkdir()
    (tmp_path / "paper_tables.csv").write_text("table\n")
    assert missing_shared_data_message(tmp_path) is None
