"""Tests for components/reports/fidelity.py: every behaviour and switch statistic on hand-made episodes, their
invariants on random ones, the per-row intervals, the committed v1 reference and the rendered table.

Hand-made cases: a robot that stops after step 100 of 1000 (moved share 0.1, path 100 steps' length); a
turn in place (neither moved nor standing); heading wrap-around; the unknown first step of our per-step
frames; detections (update share, targets ever detected, first detection, none at all); switches that end
a standstill and the three ways one does not (motion too late, motion before, too short a standstill);
spells ended by a switch, running to the end, and too short to count.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.evaluation.registry import world_fidelity
from components.evaluation.rollout import MethodEvaluation
from components.reports import fidelity
from components.reports.stats import bootstrap_mean_ci
from params.world import WorldVariantParams


def _line(moving: list[bool], speed: float = 5.0) -> np.ndarray:
    """(T + 1, 3) poses along +x: the start, then one pose per step, moving `speed` px on the True steps."""
    x = np.concatenate([[0.0], np.cumsum(np.where(moving, speed, 0.0))])
    return np.column_stack([x, np.full_like(x, 10.0), np.zeros_like(x)])


def _masks(T: int, J: int = 3) -> tuple[np.ndarray, np.ndarray]:
    return np.ones((T, J), dtype=bool), np.zeros((T, J), dtype=bool)


def test_a_robot_that_stops_after_step_100_moved_on_a_tenth_of_1000_steps():
    poses = _line([True] * 100 + [False] * 900)
    exist, detected = _masks(1000)
    b = fidelity.episode_behaviour(poses[1:], exist, detected, start=poses[0])
    assert b["moved_share"] == pytest.approx(0.1)
    assert b["standstill_share"] == pytest.approx(0.9)
    assert b["path_px"] == pytest.approx(500.0)


def test_without_a_start_pose_the_first_step_is_left_out():
    """Our per-step frames: the pose after each step only, so step 1's move is unknown."""
    poses = _line([True] * 100 + [False] * 900)
    exist, detected = _masks(1000)
    b = fidelity.episode_behaviour(poses[1:], exist, detected)
    assert b["moved_share"] == pytest.approx(99 / 999)
    assert b["standstill_share"] == pytest.approx(900 / 999)
    assert b["path_px"] == pytest.approx(495.0)


def test_a_turn_in_place_is_neither_a_move_nor_a_standstill_and_the_heading_wraps():
    start = np.array([0.0, 0.0, 3.1])
    poses = np.array(
        [
            [0.0, 0.0, -3.1],  # across +-pi: 0.083 rad, a turn
            [0.3, 0.0, -3.1],  # 0.3 px, no turn: standing still
            [0.3, 0.0, -3.1 + 0.5 * fidelity.STILL_TURN_RAD],  # a turn below the threshold: still
            [0.9, 0.0, -3.1],  # 0.6 px: moved
        ]
    )
    disp, turn = fidelity.step_motion(poses, start)
    np.testing.assert_allclose(disp, [0.0, 0.3, 0.0, 0.6], atol=1e-12)
    np.testing.assert_allclose(turn, [2 * math.pi - 6.2, 0.0, 0.005, 0.005], atol=1e-12)
    b = fidelity.episode_behaviour(poses, *_masks(4), start=start)
    assert b["moved_share"] == 0.25 and b["standstill_share"] == 0.5


def test_detection_statistics_count_existing_targets_only():
    T = 10
    exist = np.zeros((T, 4), dtype=bool)
    exist[:, :3] = True  # slot 3 never holds a target
    detected = np.zeros((T, 4), dtype=bool)
    detected[4, 0] = detected[5, 0] = detected[7, 2] = True
    detected[2, 3] = True  # a detection of a slot without a target does not count
    poses = _line([True] * T)
    b = fidelity.episode_behaviour(poses[1:], exist, detected, start=poses[0])
    assert b["update_share"] == pytest.approx(3 / 30)
    assert b["targets_detected_share"] == pytest.approx(2 / 3)
    assert b["first_detection_step"] == 5.0
    none = fidelity.episode_behaviour(poses[1:], exist, np.zeros_like(detected), start=poses[0])
    assert math.isnan(none["first_detection_step"]) and none["update_share"] == 0.0


@pytest.mark.parametrize(
    ("moving", "k", "expected"),
    [
        # 8 standing steps, a switch on step 9 (index 8), moving from step 10: it ends the standstill.
        ([False] * 8 + [False, True, True, True], [0] * 8 + [1] * 4, (1, 1, 1, 1)),
        # The same switch, but the robot moves only 4 steps after it (T_act = 4): no end by a switch.
        ([False] * 8 + [False] * 4 + [True], [0] * 8 + [1] * 5, (1, 0, 1, 0)),
        # A switch while moving ends nothing; no spell.
        ([True] * 12, [0] * 8 + [1] * 4, (1, 0, 0, 0)),
        # Standing only 3 steps before the switch (< T_act): it ends no standstill and no spell counts.
        ([True] * 5 + [False] * 3 + [True] * 4, [0] * 8 + [1] * 4, (1, 0, 0, 0)),
        # A spell that lasts to the end is not ended; switching back and forth inside it ends nothing.
        ([True] * 2 + [False] * 10, [0] * 4 + [1] * 4 + [0] * 4, (2, 0, 1, 0)),
        # Two spells: the first ended by a switch, the second ended by the robot itself (no switch).
        ([False] * 4 + [True] * 3 + [False] * 5 + [True], [0] * 4 + [2] * 9, (1, 1, 2, 1)),
        # Two spells, the robot ends the first itself and a switch the second: only the second counts.
        ([False] * 4 + [True] * 2 + [False] * 4 + [True] * 3, [0] * 10 + [1] * 3, (1, 1, 2, 1)),
        # k = -1 (MATT-Diff: no expert) never switches.
        ([False] * 4 + [True] * 4, [-1] * 8, (0, 0, 1, 0)),
    ],
)
def test_switches_and_standstill_spells(moving, k, expected):
    poses = _line(moving)
    counts = fidelity.episode_switches(poses[1:], np.array(k), 4, start=poses[0])
    assert tuple(counts[c] for c in fidelity.SWITCH_COUNTS[:2] + fidelity.SWITCH_COUNTS[2:]) == expected


def test_switch_statistics_refuse_bad_input():
    poses = _line([True] * 4)[1:]
    with pytest.raises(ValueError, match=r"k must be \(T,\) int"):
        fidelity.episode_switches(poses, np.zeros(3, dtype=int), 4)
    with pytest.raises(ValueError, match="T_act must be an int >= 1"):
        fidelity.episode_switches(poses, np.zeros(4, dtype=int), 0)
    with pytest.raises(ValueError, match=r"poses must be \(T, 3\)"):
        fidelity.step_motion(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="exist and detected must be bool"):
        fidelity.episode_behaviour(poses, np.ones((4, 2)), np.zeros((4, 2)))


_pose = st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.floats(-math.pi, math.pi))  # px, px, rad


@settings(max_examples=60, deadline=None)
@given(
    st.lists(_pose, min_size=3, max_size=40),
    st.integers(1, 6),
    st.integers(0, 2**31 - 1),
)
def test_invariants_on_random_episodes(pose_list, T_act, seed):
    rng = np.random.default_rng(seed)
    poses = np.array(pose_list)
    # Repeat some poses so that standstills occur.
    hold = rng.random(len(poses)) < 0.5
    for t in range(1, len(poses)):
        if hold[t]:
            poses[t] = poses[t - 1]
    start, after = poses[0], poses[1:]
    T = len(after)
    exist = rng.random((T, 4)) < 0.7
    exist[0, 0] = True
    detected = rng.random((T, 4)) < 0.2
    b = fidelity.episode_behaviour(after, exist, detected, start=start)
    for share in ("moved_share", "standstill_share", "update_share", "targets_detected_share"):
        assert 0.0 <= b[share] <= 1.0
    assert b["moved_share"] + b["standstill_share"] <= 1.0 + 1e-12
    assert b["path_px"] >= np.hypot(*(after[-1, :2] - start[:2])) - 1e-9
    k = rng.integers(-1, 3, size=T)
    c = fidelity.episode_switches(after, k, T_act, start=start)
    assert 0 <= c["switches_ending_standstill"] <= c["switches"] <= T - 1
    # Each ending switch's standing steps lie in one spell, so at most one spell per ending switch.
    assert 0 <= c["spells_ended_by_switch"] <= min(c["standstill_spells"], c["switches_ending_standstill"])


def _evaluation(name: str, episodes: int = 3, T: int = 40, stop: int | None = None, switch_every: int = 0):
    """A MethodEvaluation of `episodes` hand-made episodes: the robot moves 2 px a step until `stop`."""
    steps, rows = [], []
    for e in range(episodes):
        moving = [True] * T if stop is None else [True] * (stop + e) + [False] * (T - stop - e)
        poses = _line(moving[:T], 2.0)[1:]
        k = (np.arange(T) // switch_every) % 2 if switch_every else np.zeros(T, dtype=int)
        frame = pd.DataFrame(
            {"episode": e, "t": np.arange(1, T + 1), "x": poses[:, 0], "y": poses[:, 1], "theta": poses[:, 2]}
        )
        frame["k"] = k.astype(np.int64)
        for j in range(2):
            frame[f"target{j}_x"] = 0.0
            frame[f"target{j}_y"] = 0.0
            frame[f"target{j}_exists"] = True
            frame[f"target{j}_detected"] = (np.arange(T) == 10 + e) & (j == 0)
        steps.append(frame)
        rows.append({"episode": e, "seed": f"1000:{e}", "nll": 14.0 + 0.1 * e})
    return MethodEvaluation(name, pd.DataFrame(rows), pd.concat(steps, ignore_index=True))


def test_evaluation_episodes_reads_one_row_per_episode_from_the_step_frame():
    out = fidelity.evaluation_episodes(_evaluation("Track-rule", stop=20), T_act=4)
    assert list(out["episode"]) == [0, 1, 2] and list(out["nll"]) == [14.0, 14.1, 14.2]
    np.testing.assert_allclose(out["moved_share"], [19 / 39, 20 / 39, 21 / 39])
    np.testing.assert_allclose(out["update_share"], [1 / 80] * 3)
    np.testing.assert_allclose(out["first_detection_step"], [11, 12, 13])


def test_evaluation_episodes_names_missing_columns():
    ev = _evaluation("VBLL-rule")
    broken = MethodEvaluation(ev.method, ev.episodes, ev.steps.drop(columns=["target1_detected", "theta"]))
    with pytest.raises(ValueError, match=r"'VBLL-rule' lacks columns \['theta', 'target1_detected'\]"):
        fidelity.evaluation_episodes(broken, 4)


def test_the_paper_difference_is_the_one_sample_interval_shifted_by_the_papers_mean():
    per_episode = {"Track-rule": fidelity.evaluation_episodes(_evaluation("Track-rule", episodes=12), 4)}
    reference = fidelity.read_reference()
    lines = fidelity.fidelity_frame(
        "training map", world_fidelity(), per_episode, reference, {"Track-rule": 14.48}, 300, 7
    )
    pick = lines.set_index(["source", "statistic"])
    nll = per_episode["Track-rule"]["nll"].to_numpy()
    mean, lo, hi = bootstrap_mean_ci(nll, 300, np.random.default_rng(7))
    d = pick.loc[("ours", "nll_minus_paper")]
    assert (d["mean"], d["ci_lo"], d["ci_hi"]) == pytest.approx((mean - 14.48, lo - 14.48, hi - 14.48))
    v1_track = reference.loc[reference["expert"] == "track", "nll"].mean()
    assert pick.loc[("ours", "nll_minus_v1_logs"), "mean"] == pytest.approx(mean - v1_track)
    assert pick.loc[(fidelity.V1_SOURCE, "path_px"), "mean"] == pytest.approx(
        reference.loc[reference["expert"] == "track", "path_px"].mean()
    )
    assert pick.loc[("paper", "nll"), "mean"] == 14.48


def _prints_as(value: float, printed: str, slack: float = 0.0) -> bool:
    """`value` rounds to `printed` (half a unit of its last digit either side, plus `slack`)."""
    digits = len(printed.split(".")[1]) if "." in printed else 0
    return abs(value - float(printed)) <= 0.5 * 10.0**-digits + 1e-9 + slack


def test_the_committed_reference_gives_the_issues_figures():
    """Issue 21's table of MATT-Diff v1's logs (5 episodes per expert), to its printed digits."""
    means = fidelity.read_reference().groupby("expert")[[*fidelity.BEHAVIOUR, "nll"]].mean()
    issue = {
        "explore": ("7616", "0.74", "0.0073", "0.58", "13.84"),
        "reacquire": ("1061", "0.10", "0.015", "0.25", "14.54"),
        "track": ("1950", "0.19", "0.0055", "0.32", "14.53"),
    }
    stats = ("path_px", "moved_share", "update_share", "targets_detected_share", "nll")
    for expert, printed in issue.items():
        for stat, text in zip(stats, printed, strict=True):
            # The issue prints explore's NLL 13.8346 as 13.84 (13.835 rounded up again).
            slack = 0.001 if (expert, stat) == ("explore", "nll") else 0.0
            assert _prints_as(means.loc[expert, stat], text, slack), (expert, stat, means.loc[expert, stat])


def test_rendered_table_has_both_tables_per_setting_and_a_tidy_csv():
    layout = world_fidelity()
    rule = {
        "Track-rule": _evaluation("Track-rule", stop=10),
        "Reacq-rule": _evaluation("Reacq-rule", stop=12),
        "Explore-rule": _evaluation("Explore-rule"),
        "Random-rule": _evaluation("Random-rule", stop=15, switch_every=4),
        "VBLL-rule": _evaluation("VBLL-rule", stop=15, switch_every=8),
        "VBLL": _evaluation("VBLL", switch_every=4),
    }
    paper = {"Track-rule": 14.48, "Reacq-rule": 14.43, "Explore-rule": 14.24, "VBLL-rule": 13.83}
    table = fidelity.render_world_fidelity(
        {"training map": rule, "held-out plans": {"Track-rule": rule["Track-rule"]}},
        layout,
        fidelity.read_reference(),
        paper,
        4,
        200,
        0,
        "3 paired episodes.",
    )
    lines = table.markdown.splitlines()
    track = next(line for line in lines if line.startswith("| Track-rule | ours | 3 |"))
    assert "14.48" in track and "14.10 [" in track  # our NLL with its interval, the paper's beside it
    assert any(line.startswith(f"|  | {fidelity.V1_SOURCE} | 5 | 1950 |") for line in lines)
    assert not any(
        "VBLL |" in line and "ours" in line for line in lines
    )  # the learned row has no behaviour line
    assert list(table.extras) == [
        "settings",
        "switches and standstills on the training map",
        "behaviour on the held-out plans",
    ]
    switches = table.extras["switches and standstills on the training map"]
    assert [line.split(" | ")[0] for line in switches.splitlines()[2:]] == [
        "| Random-rule",
        "| VBLL-rule",
        "| VBLL",
    ]
    csv = pd.read_csv(__import__("io").StringIO(table.csv))
    assert set(csv["setting"]) == {"training map", "held-out plans"} and set(csv["table"]) == {
        "behaviour",
        "switches",
    }
    assert "\\label{tab:world_fidelity}" in table.latex and "Track-rule" in table.latex


@pytest.mark.parametrize(
    ("variant", "words"),
    [
        (WorldVariantParams(), "as the paper describes it"),
        (
            WorldVariantParams(preset="mattdiff_v1"),
            "MATT-Diff v1 (world.variant preset 'mattdiff_v1', every switch on)",
        ),
        (WorldVariantParams(exact_measurements=True), "mechanisms exact_measurements"),
    ],
)
def test_the_world_line_names_the_world(variant, words):
    assert words in fidelity.world_line(variant)
