"""tools/mattdiff_v1_reference.py: the committed reference CSV is what the tool computes from MATT-Diff v1's
logs, and a log's statistics follow the v1 conventions (start pose logged, 0/1 float masks).

The recomputation needs a local mirror of CINAPSLab/MATT-Diff (`../.mirror/CINAPSLab+MATT-Diff/repo` beside
the project); without it that test skips with a message saying where the mirror comes from.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from components.reports.fidelity import BEHAVIOUR, REFERENCE_CSV, read_reference

_TOOL = Path(__file__).resolve().parents[2] / "tools" / "mattdiff_v1_reference.py"
_spec = importlib.util.spec_from_file_location("mattdiff_v1_reference", _TOOL)
tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tool)


def _mirror_or_skip() -> Path:
    mirror = tool.DEFAULT_MIRROR
    if shutil.which("git") is None or not mirror.is_dir():
        pytest.skip(
            f"no MATT-Diff mirror at {mirror}: clone https://github.com/CINAPSLab/MATT-Diff there "
            "(git clone --bare) to recompute the reference"
        )
    found = subprocess.run(["git", "-C", str(mirror), "cat-file", "-e", tool.COMMIT], capture_output=True)
    if found.returncode != 0:
        pytest.skip(f"the mirror at {mirror} lacks commit {tool.COMMIT}")
    return mirror


def test_the_committed_csv_is_what_the_tool_computes():
    mirror = _mirror_or_skip()
    computed = tool.reference_frame(mirror)
    committed = read_reference(REFERENCE_CSV)
    assert list(committed.columns) == list(tool.COLUMNS)
    pd.testing.assert_frame_equal(
        committed[["expert", "file", "episode", "steps"]], computed[["expert", "file", "episode", "steps"]]
    )
    for column in (*BEHAVIOUR, "nll", "rmse"):
        np.testing.assert_allclose(
            committed[column], computed[column], rtol=1e-9, equal_nan=True, err_msg=column
        )
    assert REFERENCE_CSV.read_text().startswith("# MATT-Diff v1 (CINAPSLab/MATT-Diff commit fbff6f7")


def test_a_log_uses_its_start_pose_and_float_masks():
    """A hand-made log in v1's layout: the robot moves on its first step only, one detection on step 3."""
    T, J = 5, 10
    exist = np.zeros((T, J), dtype=np.float32)
    exist[:, :2] = 1.0
    update = np.zeros((T, J), dtype=np.float32)
    update[2, 1] = 1.0
    robot = np.array([[0.0, 0.0, 0.0], *[[3.0, 4.0, 0.0]] * T])
    log = {
        "mu": np.zeros((T, J, 2)),
        "Sigma": np.tile(np.eye(2) * 100.0, (T, J, 1, 1)),
        "x_true": np.zeros((T, J, 2)),
        "did_update": update,
        "exist_mask": exist,
        "robot": robot,
    }
    stats = tool.log_statistics(log)
    assert stats["path_px"] == 5.0 and stats["moved_share"] == 0.2 and stats["standstill_share"] == 0.8
    assert stats["update_share"] == 0.1 and stats["targets_detected_share"] == 0.5
    assert stats["first_detection_step"] == 3.0 and stats["steps"] == T
    # -ln N(0; 0, 100 I) = ln(2 pi) + ln(100), at every pair.
    assert stats["nll"] == pytest.approx(np.log(2 * np.pi) + np.log(100.0))
    with pytest.raises(ValueError, match=r"robot must be \(T \+ 1, 3\)"):
        tool.log_statistics({**log, "robot": robot[1:]})
