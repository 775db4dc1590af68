"""Tests for components/reports/figures.py: a decodable PNG of the requested size, and loud shape errors;
the calibration figure has one panel per (source, window), at most two side by side, and names a missing
column."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from components.reports.figures import calibration_figure, trajectory_figure

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _episode(T: int = 30, J: int = 3, H: int = 60, W: int = 90):
    free = np.ones((H, W), dtype=bool)
    free[:, 40:42] = False
    free[25:35, 40:42] = True  # a door
    t = np.linspace(0.0, 1.0, T)
    poses = np.stack([10 + 60 * t, 30 + 10 * np.sin(6 * t), np.zeros(T)], axis=1)
    targets = np.stack(
        [np.stack([20 + 5 * j + 10 * t, 10 + 15 * j + 0 * t], axis=1) for j in range(J)], axis=1
    )
    exist = np.array([True] * (J - 1) + [False])
    targets[:, -1] = np.nan  # a non-existing slot may hold NaN
    return free, poses, targets, exist


@pytest.mark.parametrize("figsize, dpi", [((8.0, 5.0), 100), ((4.0, 3.0), 50)])
def test_png_is_valid_and_sized(figsize, dpi):
    free, poses, targets, exist = _episode()
    trajectories = {
        "MATT-Diff": poses,
        "VBLL-rule": poses + 3.0,
        "VBLL": poses - 3.0,
        "Explore-rule": poses * 0.9,
    }
    png = trajectory_figure(free, trajectories, targets, exist, "episode 0", figsize=figsize, dpi=dpi)
    assert png[:8] == PNG_MAGIC
    img = imread(io.BytesIO(png), format="png")
    assert img.shape[:2] == (round(figsize[1] * dpi), round(figsize[0] * dpi))
    # the figure is not blank: the orange VBLL path and the dark obstacles are drawn
    assert img[..., :3].std() > 0.05


def test_inputs_not_mutated():
    free, poses, targets, exist = _episode()
    copies = [a.copy() for a in (free, poses, targets, exist)]
    trajectory_figure(free, {"VBLL": poses}, targets, exist, "t")
    for before, after in zip(copies, (free, poses, targets, exist), strict=True):
        np.testing.assert_array_equal(before, after)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: {**a, "plan_free": a["plan_free"].astype(int)}, "plan_free"),
        (lambda a: {**a, "targets": a["targets"][..., :1]}, "targets"),
        (lambda a: {**a, "exist": a["exist"][:2]}, "exist"),
        (lambda a: {**a, "trajectories": {"VBLL": a["trajectories"]["VBLL"][:, :2]}}, "VBLL"),
        (lambda a: {**a, "trajectories": {"VBLL": a["trajectories"]["VBLL"][:-1]}}, "steps"),
        (lambda a: {**a, "trajectories": {}}, "at least one"),
    ],
)
def test_bad_shapes_raise(change, match):
    free, poses, targets, exist = _episode()
    args = {
        "plan_free": free,
        "trajectories": {"VBLL": poses},
        "targets": targets,
        "exist": exist,
        "title": "t",
    }
    with pytest.raises(ValueError, match=match):
        trajectory_figure(**change(args))


def _calibration(sources: tuple[str, ...], windows: tuple[int, ...]) -> pd.DataFrame:
    levels = (0.1, 0.5, 0.9)
    rows = [
        {"method": m, "source": s, "window": w, "level": q, "coverage": q * c}
        for s in sources
        for w in windows
        for m, c in (("VBLL", 1.0), ("DDPM-MC Dropout", 0.5))
        for q in levels
    ]
    return pd.DataFrame(rows)


@pytest.mark.parametrize(
    ("sources", "windows", "grid"),
    [
        (("heldout_demonstrations", "evaluation"), (4, 20), (2, 2)),  # 840 px wide: fits the UI's dialog
        (("heldout_demonstrations", "evaluation"), (4, 20, 40), (3, 2)),  # six panels, still two across
        (("evaluation",), (4, 20, 40), (2, 2)),  # three panels, the fourth cell left empty
        (("evaluation",), (4,), (1, 1)),
        ((), (), (1, 1)),
    ],
)
def test_calibration_figure_has_one_panel_per_source_and_window(sources, windows, grid):
    cal = _calibration(sources, windows)
    if not len(cal):
        cal = pd.DataFrame(columns=["method", "source", "window", "level", "coverage"])
    before = cal.copy()
    png = calibration_figure(cal)
    assert png[:8] == PNG_MAGIC
    img = imread(io.BytesIO(png), format="png")
    rows, cols = grid
    assert img.shape[:2] == (400 * rows, 420 * cols)
    pd.testing.assert_frame_equal(cal, before)


def test_calibration_figure_names_a_missing_column():
    with pytest.raises(ValueError, match="lacks columns \\['coverage'\\]"):
        calibration_figure(_calibration(("evaluation",), (4,)).drop(columns="coverage"))
