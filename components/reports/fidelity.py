"""World fidelity (issue 21): how each rule-based row behaves, beside MATT-Diff v1's logged episodes and the
paper's NLL.

Per episode, from a method's per-step output (components/evaluation/rollout.py `EpisodeRun.result`) or from
v1's npz logs (tools/mattdiff_v1_reference.py), the same functions compute

* path (px): the sum over steps of the robot's displacement ||p_t - p_{t-1}||;
* moved share: the share of steps with a displacement > `MOVED_PX` (0.5 px, the issue's definition);
* standstill share: the share of steps on which the robot stood still, i.e. moved at most `MOVED_PX` and
  turned at most `STILL_TURN_RAD` (0.01 rad, |wrap(theta_t - theta_{t-1})|). A zero action, v1's planner
  deadlock and v1's rejected move (heading included) stand still; a turn in place (ours keeps the heading
  change of a rejected move) does not. 0.01 rad is 1 % of the largest turn of one step (1.2 rad/s * 0.8 s),
  so any commanded turn counts as motion and only rounding does not;
* update share: the share of existing (step, target) pairs with a detection update;
* targets ever detected: the share of the episode's targets (slots that hold a target on some step)
  detected on at least one step;
* first-detection step: the first step (1-based) on which any existing target is detected; NaN when none;
* NLL (nats): the episode NLL of eq. (2) `eq:nll_aggregate`, components/tracking/metrics.py, read from the
  evaluation's episodes frame (for v1's logs the tool computes it from the logged beliefs with the same
  function and DESIGN.md's clipping).

Motion needs the pose before each step. v1 logs the start pose (T + 1 poses for T steps); our per-step frame
holds the pose after each step only, so step 1's move is unknown there: the motion statistics of our rows are
over steps 2..T (the path misses at most one step's move, 13 px/s * 0.8 s = 10.4 px).

Switches, for the rows whose expert k changes within an episode (Random-rule, VBLL-rule, Oracle-rule, the
learned VBLL): a switch is a step s with k_s != k_{s-1}, both >= 0 (k_s: the expert that acted on step s).
It *ended a standstill* when the robot stood still on each of the T_act steps s - T_act .. s - 1 and moved
(> `MOVED_PX`) on at least one of the steps s .. s + T_act - 1: control passed to another expert while the
robot stood, and it moved within one decision. A *standstill spell* is a maximal run of standstill steps of
at least T_act steps (a whole decision without motion); it was *ended by a switch* when a switch that ended
a standstill has its T_act standing steps inside the spell. A spell that lasts to the episode's end counts
as not ended.

Per row, each statistic is the mean over episodes with a bootstrap 95 % interval (components/reports/
stats.py `bootstrap_mean_ci`: the project's bootstrap with `evaluation.bootstrap_samples` and
`bootstrap_seed`, a fresh generator per statistic, as `bootstrap_table` does); the first-detection step over
the episodes with a detection; the two switch shares pooled over episodes (`bootstrap_ratio_ci`). The paper
gives one NLL mean per row, so ours - paper is the one-sample interval of our episodes' NLL shifted by that
constant; likewise ours - v1 logs against the v1 logs' mean.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from components.evaluation.registry import TableLayout
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES
from components.reports.artifact import RenderedTable
from components.reports.render import escape_latex
from components.reports.stats import MIN_PAIRED_EPISODES, bootstrap_mean_ci, bootstrap_ratio_ci
from params.world import WorldVariantParams

__all__ = [
    "BEHAVIOUR",
    "MOVED_PX",
    "REFERENCE_CSV",
    "STILL_TURN_RAD",
    "SWITCH_COUNTS",
    "episode_behaviour",
    "episode_switches",
    "evaluation_episodes",
    "fidelity_frame",
    "paper_nll",
    "read_reference",
    "render_world_fidelity",
    "step_motion",
    "switch_frame",
    "world_line",
]

MOVED_PX = 0.5
"""A step moved the robot when its displacement exceeds this, px (the issue's definition of 'moved')."""
STILL_TURN_RAD = 0.01
"""A step that moved at most MOVED_PX stood still when its heading changed at most this much, rad."""

BEHAVIOUR = (
    "path_px",
    "moved_share",
    "standstill_share",
    "update_share",
    "targets_detected_share",
    "first_detection_step",
)
"""Per-episode behaviour statistics, in table order (module docstring)."""
SWITCH_COUNTS = ("switches", "switches_ending_standstill", "standstill_spells", "spells_ended_by_switch")
"""Per-episode switch and standstill counts (module docstring)."""
REFERENCE_CSV = Path(__file__).with_name("reference") / "mattdiff_v1_logs.csv"
"""MATT-Diff v1's logged episodes' statistics, per episode (written by tools/mattdiff_v1_reference.py)."""
V1_SOURCE = "MATT-Diff v1 logs"
"""How the tables name the v1 logs' figures."""


def step_motion(poses: np.ndarray, start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per step, the robot's displacement and the size of its heading change.

    Args:
        poses: (T, 3) pose (x px, y px, theta rad) after each step t = 1..T.
        start: (3,) pose before step 1, or None when unknown (our per-step frames).

    Returns:
        (disp, turn): (T,) px and (T,) rad (|theta_t - theta_{t-1}| wrapped to [0, pi]); NaN at step 1 when
        `start` is None.

    Raises:
        ValueError: on a wrong shape or a non-finite pose.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise ValueError(f"poses must be (T, 3) with T >= 1, got {poses.shape}")
    if start is None:
        full = np.vstack([np.full((1, 3), np.nan), poses])
    else:
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (3,):
            raise ValueError(f"start must be a (3,) pose, got {start.shape}")
        full = np.vstack([start[None], poses])
    if not np.isfinite(full[1:] if start is None else full).all():
        raise ValueError("poses and start must be finite")
    step = np.diff(full, axis=0)
    disp = np.hypot(step[:, 0], step[:, 1])
    turn = np.abs((step[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    return disp, turn


def _motion_flags(poses: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(known, moved, still): (T,) bool each; moved and still are False where the motion is unknown."""
    disp, turn = step_motion(poses, start)
    known = np.isfinite(disp)
    moved = known & (np.nan_to_num(disp) > MOVED_PX)
    still = known & ~moved & (np.nan_to_num(turn) <= STILL_TURN_RAD)
    return known, moved, still


def episode_behaviour(
    poses: np.ndarray, exist: np.ndarray, detected: np.ndarray, start: np.ndarray | None = None
) -> dict[str, float]:
    """The behaviour statistics of one episode (module docstring).

    Args:
        poses: (T, 3) pose after each step, px and rad.
        exist: (T, J) bool, the slot holds a target on that step.
        detected: (T, J) bool, the target was detected (its belief updated) on that step.
        start: (3,) pose before step 1, or None (then step 1's motion is unknown and left out).

    Returns:
        BEHAVIOUR -> value: path px, shares in [0, 1], first-detection step (NaN when nothing is detected).

    Raises:
        ValueError: on mismatched shapes, non-bool masks, no existing target, or fewer than one step of known
            motion.
    """
    exist, detected = _masks(exist, detected, len(np.asarray(poses)))
    disp, _ = step_motion(poses, start)
    known, moved, still = _motion_flags(poses, start)
    if not known.any():
        raise ValueError("the episode needs at least one step of known motion (T >= 2 without a start pose)")
    seen = detected & exist
    any_seen = np.flatnonzero(seen.any(axis=1))
    targets = exist.any(axis=0)
    return {
        "path_px": float(np.nansum(disp)),
        "moved_share": float(moved[known].mean()),
        "standstill_share": float(still[known].mean()),
        "update_share": float(seen.sum() / exist.sum()),
        "targets_detected_share": float(seen.any(axis=0)[targets].mean()),
        "first_detection_step": float(any_seen[0] + 1) if any_seen.size else math.nan,
    }


def _masks(exist: np.ndarray, detected: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    exist, detected = np.asarray(exist), np.asarray(detected)
    if exist.dtype != np.bool_ or detected.dtype != np.bool_:
        raise ValueError(f"exist and detected must be bool, got {exist.dtype} and {detected.dtype}")
    if exist.ndim != 2 or exist.shape != detected.shape or exist.shape[0] != T:
        raise ValueError(
            f"exist and detected must be (T, J) with T = {T}, got {exist.shape}, {detected.shape}"
        )
    if not exist.any():
        raise ValueError("the episode has no existing target")
    return exist, detected


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of every maximal run of True in a (T,) bool array."""
    padded = np.concatenate([[False], flag, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def episode_switches(
    poses: np.ndarray, k: np.ndarray, T_act: int, start: np.ndarray | None = None
) -> dict[str, int]:
    """Switches, standstill spells, and which ended which, in one episode (module docstring).

    Args:
        poses: (T, 3) pose after each step, px and rad.
        k: (T,) int, the expert that acted on each step, -1 where none (MATT-Diff).
        T_act: executed steps per decision, >= 1: the standing steps before a switch, the steps after it in
            which the robot must move, and the shortest spell.
        start: (3,) pose before step 1, or None (step 1's motion unknown: it ends no standstill).

    Returns:
        SWITCH_COUNTS -> count: switches, switches that ended a standstill, standstill spells of >= T_act
        steps, spells ended by a switch.

    Raises:
        ValueError: on a wrong shape of k or T_act < 1.
    """
    k = np.asarray(k)
    if k.shape != (len(np.asarray(poses)),) or not np.issubdtype(k.dtype, np.integer):
        raise ValueError(f"k must be (T,) int matching poses, got {k.shape} {k.dtype}")
    if isinstance(T_act, bool) or not isinstance(T_act, int | np.integer) or T_act < 1:
        raise ValueError(f"T_act must be an int >= 1, got {T_act!r}")
    _, moved, still = _motion_flags(poses, start)
    T = len(k)
    switch_at = [s for s in range(1, T) if k[s] >= 0 and k[s - 1] >= 0 and k[s] != k[s - 1]]
    ending = [
        s for s in switch_at if s >= T_act and still[s - T_act : s].all() and moved[s : s + T_act].any()
    ]
    spells = [(a, b) for a, b in _runs(still) if b - a + 1 >= T_act]
    ended = [(a, b) for a, b in spells if any(a <= s - T_act and s - 1 <= b for s in ending)]
    return {
        "switches": len(switch_at),
        "switches_ending_standstill": len(ending),
        "standstill_spells": len(spells),
        "spells_ended_by_switch": len(ended),
    }


_TARGET = re.compile(r"target(\d+)_exists")


def evaluation_episodes(evaluation: MethodEvaluation, T_act: int) -> pd.DataFrame:
    """Per episode of one evaluation: episode, seed, BEHAVIOUR, SWITCH_COUNTS and nll.

    Args:
        evaluation: a method's evaluation; its steps need episode, t, x, y, theta, k and per target slot j
            target{j}_exists and target{j}_detected; its episodes need episode, seed and nll.
        T_act: executed steps per decision (`horizons.T_act`).

    Raises:
        ValueError: naming the method and the missing columns, or an episode whose steps are not 1..T.
    """
    steps, episodes, name = evaluation.steps, evaluation.episodes, evaluation.method
    slots = sorted(int(m.group(1)) for c in steps.columns if (m := _TARGET.fullmatch(c)))
    need = ["episode", "t", "x", "y", "theta", "k", *(f"target{j}_detected" for j in slots)]
    missing = [c for c in need if c not in steps.columns] + ([] if slots else ["target{j}_exists"])
    missing += [f"episodes.{c}" for c in ("episode", "seed", "nll") if c not in episodes.columns]
    if missing:
        raise ValueError(f"the evaluation of {name!r} lacks columns {missing}")
    rows = []
    for episode, g in steps.groupby("episode", sort=True):
        g = g.sort_values("t")
        if not np.array_equal(g["t"].to_numpy(), np.arange(1, len(g) + 1)):
            raise ValueError(f"{name!r} episode {episode}: its steps t are not 1..{len(g)}")
        poses = g[["x", "y", "theta"]].to_numpy(dtype=np.float64)
        exist = g[[f"target{j}_exists" for j in slots]].to_numpy(dtype=bool)
        detected = g[[f"target{j}_detected" for j in slots]].to_numpy(dtype=bool)
        k = g["k"].to_numpy(dtype=np.int64)
        rows.append(
            {
                "episode": int(episode),
                **episode_behaviour(poses, exist, detected),
                **episode_switches(poses, k, T_act),
            }
        )
    per_step = pd.DataFrame(rows)
    out = per_step.merge(episodes[["episode", "seed", "nll"]], on="episode", how="inner", validate="1:1")
    if len(out) != len(per_step) or len(out) != len(episodes):
        raise ValueError(f"{name!r}: the episodes of its steps and of its episodes frame differ")
    return out


def read_reference(path: Path = REFERENCE_CSV) -> pd.DataFrame:
    """The committed per-episode statistics of MATT-Diff v1's logged episodes (tools/mattdiff_v1_reference).

    Returns:
        Columns expert (EXPERT_NAMES), file, episode, BEHAVIOUR, nll; '#' lines of the file are its header.

    Raises:
        ValueError: on a missing column or an unknown expert.
    """
    frame = pd.read_csv(path, comment="#")
    missing = [c for c in ("expert", "file", "episode", *BEHAVIOUR, "nll") if c not in frame.columns]
    if missing:
        raise ValueError(f"{path} lacks columns {missing}")
    unknown = sorted(set(frame["expert"]) - set(EXPERT_NAMES))
    if unknown:
        raise ValueError(f"{path}: unknown experts {unknown}; expected some of {EXPERT_NAMES}")
    return frame


def paper_nll(path: Path | None) -> dict[str, float]:
    """The paper's Table I NLL mean per row label (data/paper_tables.csv); empty when `path` is None.

    Raises:
        ValueError: when the CSV lacks the columns table, method, nll_mean.
    """
    if path is None:
        return {}
    paper = pd.read_csv(path, dtype={"table": str, "method": str})
    missing = [c for c in ("table", "method", "nll_mean") if c not in paper.columns]
    if missing:
        raise ValueError(f"{path} lacks columns {missing}")
    rows = paper[paper["table"] == "I"]
    return {str(m): float(v) for m, v in zip(rows["method"], rows["nll_mean"], strict=True)}


def _estimate(values: np.ndarray, n_boot: int, seed: int) -> tuple[float, float, float, int]:
    """(mean, lo, hi, n) of the finite values; NaN and n = 0 when there are none."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan, math.nan, 0
    return (*bootstrap_mean_ci(values, n_boot, np.random.default_rng(seed)), int(values.size))


def _tidy(setting: str, row: str, source: str, statistic: str, est: tuple) -> dict:
    mean, lo, hi, n = est
    keys = ("setting", "row", "source", "statistic", "mean", "ci_lo", "ci_hi", "n_episodes")
    return dict(zip(keys, (setting, row, source, statistic, mean, lo, hi, n), strict=True))


def _fixed_expert(spec) -> str | None:
    return EXPERT_NAMES[spec.fixed_k] if spec.chooser == "fixed" else None


def fidelity_frame(
    setting: str,
    layout: TableLayout,
    per_episode: Mapping[str, pd.DataFrame],
    reference: pd.DataFrame,
    paper: Mapping[str, float],
    n_boot: int,
    seed: int,
) -> pd.DataFrame:
    """The behaviour table of one setting in tidy form: one line per (row, source, statistic).

    Args:
        setting: e.g. 'training map'.
        layout: `registry.world_fidelity`; its rule-execution rows are shown, those in `per_episode`.
        per_episode: method name -> `evaluation_episodes` output.
        reference: `read_reference` output (a fixed expert's row gets its v1 logs' lines).
        paper: `paper_nll` output (a row the paper has gets its NLL and the ours - paper interval).
        n_boot, seed: bootstrap resamples and seed.

    Returns:
        Columns setting, row, source ('ours', V1_SOURCE, 'paper'), statistic (BEHAVIOUR, 'nll',
        'nll_minus_paper', 'nll_minus_v1_logs'), mean, ci_lo, ci_hi, n_episodes.
    """
    out = []
    for spec in layout:
        if spec.execution != "rule" or spec.name not in per_episode:
            continue
        ours = per_episode[spec.name]
        for stat in (*BEHAVIOUR, "nll"):
            out.append(_tidy(setting, spec.name, "ours", stat, _estimate(ours[stat], n_boot, seed)))
        nll = _estimate(ours["nll"], n_boot, seed)
        expert = _fixed_expert(spec)
        logs = reference[reference["expert"] == expert] if expert else reference.iloc[:0]
        if len(logs):
            v1 = {stat: _estimate(logs[stat], n_boot, seed) for stat in (*BEHAVIOUR, "nll")}
            out += [_tidy(setting, spec.name, V1_SOURCE, stat, est) for stat, est in v1.items()]
            c = v1["nll"][0]
            out.append(
                _tidy(setting, spec.name, "ours", "nll_minus_v1_logs", (*(x - c for x in nll[:3]), nll[3]))
            )
        if spec.name in paper:
            c = paper[spec.name]
            out.append(_tidy(setting, spec.name, "paper", "nll", (c, math.nan, math.nan, 0)))
            out.append(
                _tidy(setting, spec.name, "ours", "nll_minus_paper", (*(x - c for x in nll[:3]), nll[3]))
            )
    return pd.DataFrame(out)


def switch_frame(
    setting: str, layout: TableLayout, per_episode: Mapping[str, pd.DataFrame], n_boot: int, seed: int
) -> pd.DataFrame:
    """The switch and standstill table of one setting in tidy form, for the layout's rows that select.

    Statistics: 'switches' and 'standstill_spells' (means per episode), 'standstill_share', and the pooled
    shares 'switches_ending_standstill_share' (of the switches) and 'spells_ended_by_switch_share' (of the
    spells). Columns as `fidelity_frame`; source 'ours'.
    """
    out = []
    for spec in layout:
        if not spec.selects or spec.name not in per_episode:
            continue
        df = per_episode[spec.name]
        for stat in ("switches", "standstill_spells", "standstill_share"):
            out.append(_tidy(setting, spec.name, "ours", stat, _estimate(df[stat], n_boot, seed)))
        for num, den in (
            ("switches_ending_standstill", "switches"),
            ("spells_ended_by_switch", "standstill_spells"),
        ):
            ratio = bootstrap_ratio_ci(
                df[num].to_numpy(), df[den].to_numpy(), n_boot, np.random.default_rng(seed)
            )
            out.append(_tidy(setting, spec.name, "ours", f"{num}_share", (*ratio, len(df))))
    return pd.DataFrame(out)


_HEADS = {
    "path_px": ("Path px", 0),
    "moved_share": ("Moved", 2),
    "standstill_share": ("Standstill", 2),
    "update_share": ("Update share", 4),
    "targets_detected_share": ("Targets ever detected", 2),
    "first_detection_step": ("First detection (step)", 1),
    "nll": ("NLL", 2),
}
"""Column heading and decimals of each statistic of the behaviour table."""
_SWITCH_HEADS = {
    "switches": ("Switches / episode", 1),
    "standstill_share": ("Standstill", 2),
    "standstill_spells": ("Standstill spells / episode", 2),
    "switches_ending_standstill_share": ("Switches that ended a standstill", 2),
    "spells_ended_by_switch_share": ("Spells ended by a switch", 2),
}


def _cell(lines: pd.DataFrame, row: str, source: str, stat: str, digits: int, ci: bool = True) -> str:
    hit = lines[(lines["row"] == row) & (lines["source"] == source) & (lines["statistic"] == stat)]
    if len(hit) == 0 or not math.isfinite(hit["mean"].iloc[0]):
        return "-"
    r = hit.iloc[0]
    sign = "+" if stat.startswith("nll_minus") else ""
    body = f"{r['mean']:{sign}.{digits}f}"
    if ci and math.isfinite(r["ci_lo"]):
        body += f" [{r['ci_lo']:{sign}.{digits}f}, {r['ci_hi']:{sign}.{digits}f}]"
    return body


def _count(lines: pd.DataFrame, row: str, source: str, stat: str) -> int:
    """The episodes behind one line (0 when there is none)."""
    hit = lines[(lines["row"] == row) & (lines["source"] == source) & (lines["statistic"] == stat)]
    return int(hit["n_episodes"].iloc[0]) if len(hit) else 0


def _episodes(lines: pd.DataFrame, row: str, source: str) -> str:
    return str(_count(lines, row, source, "nll"))


def _behaviour_markdown(lines: pd.DataFrame) -> str:
    head = ["Row", "Source", "Episodes", *(h for h, _ in _HEADS.values())]
    head += ["Paper NLL", "Ours - paper", "Ours - v1 logs"]
    md = ["| " + " | ".join(head) + " |", "|---|---|" + ":---:|" * (len(head) - 2)]
    for row in dict.fromkeys(lines["row"]):
        for source in ("ours", V1_SOURCE):
            if not ((lines["row"] == row) & (lines["source"] == source)).any():
                continue
            ci = source == "ours"
            cells = [row if source == "ours" else "", source, _episodes(lines, row, source)]
            cells += [_cell(lines, row, source, s, d, ci) for s, (_, d) in _HEADS.items()]
            first = _count(lines, row, source, "first_detection_step")
            if first < int(cells[2]):  # some episodes never detect: say over how many the mean is
                i = 3 + list(_HEADS).index("first_detection_step")
                cells[i] += f" ({first} of {cells[2]})"
            if ci:
                cells += [_cell(lines, row, "paper", "nll", 2, False)]
                cells += [_cell(lines, row, "ours", s, 2) for s in ("nll_minus_paper", "nll_minus_v1_logs")]
            else:
                cells += ["", "", ""]
            md.append("| " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


def _switch_markdown(lines: pd.DataFrame, T_act: int) -> str:
    heads = [
        h.replace("Standstill spells", f"Standstill spells (>= {T_act} steps)")
        for h, _ in _SWITCH_HEADS.values()
    ]
    head = ["Row", "Episodes", *heads]
    md = ["| " + " | ".join(head) + " |", "|---|" + ":---:|" * (len(head) - 1)]
    for row in dict.fromkeys(lines["row"]):
        n = lines[(lines["row"] == row) & (lines["statistic"] == "switches")]["n_episodes"].iloc[0]
        cells = [row, str(int(n)), *(_cell(lines, row, "ours", s, d) for s, (_, d) in _SWITCH_HEADS.items())]
        md.append("| " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


def _latex(lines: pd.DataFrame, setting: str) -> str:
    cols = ["path_px", "moved_share", "standstill_share", "update_share", "targets_detected_share", "nll"]
    head = [
        "Row",
        "Source",
        "Path (px)",
        "Moved",
        "Still",
        "Update",
        "Ever det.",
        "NLL",
        "Paper",
        "Ours $-$ paper",
    ]
    out = [
        "\\begin{table}[t]",
        "\\centering",
        f"\\caption{{World fidelity on the {escape_latex(setting)}: behaviour of the rule-based rows, ours "
        "beside MATT-Diff v1's logged episodes and the paper's NLL (ours $-$ paper: bootstrap 95 \\% "
        "interval).}",
        "\\label{tab:world_fidelity}",
        "\\scriptsize",
        "\\setlength{\\tabcolsep}{3pt}",
        "\\begin{tabular}{ll" + "c" * (len(head) - 2) + "}",
        "\\toprule",
        " & ".join(head) + " \\\\",
        "\\midrule",
    ]
    for row in dict.fromkeys(lines["row"]):
        for source in ("ours", V1_SOURCE):
            if not ((lines["row"] == row) & (lines["source"] == source)).any():
                continue
            cells = [escape_latex(row) if source == "ours" else "", escape_latex(source)]
            cells += [_cell(lines, row, source, s, _HEADS[s][1], False) for s in cols]
            if source == "ours":
                cells += [_cell(lines, row, "paper", "nll", 2, False)]
                cells += [
                    _cell(lines, row, "ours", "nll_minus_paper", 2).replace("[", "$[").replace("]", "]$")
                ]
            else:
                cells += ["", ""]
            out.append(" & ".join(cells) + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(out) + "\n"


def legend(T_act: int) -> str:
    """What each column of the two tables is (the module docstring in short)."""
    return (
        f"Means over episodes with bootstrap 95 % intervals ({MIN_PAIRED_EPISODES} episodes or more are "
        "needed for an interval to decide anything). Path: sum of the robot's step displacements, px. Moved: "
        f"share of steps with a displacement > {MOVED_PX:g} px. Standstill: share of steps with a "
        f"displacement <= {MOVED_PX:g} px and a heading change <= {STILL_TURN_RAD:g} rad. Our rows' motion "
        "is over steps 2..T (the per-step output holds no start pose). Update share: share of existing "
        "(step, target) pairs with a detection. Targets ever detected: share of the targets detected at "
        "least once. First detection: first step with any detection, over the episodes with one. NLL: eq. "
        "(2), nats. Ours - paper: our NLL minus the paper's Table I mean (one number, no interval). "
        f"{V1_SOURCE}: MATT-Diff commit fbff6f7's own logged evaluation episodes on the paper's map "
        "(components/reports/reference/mattdiff_v1_logs.csv), means. Switches: steps whose expert differs "
        f"from the previous step's. A switch ended a standstill when the robot stood still for the {T_act} "
        f"steps before it and moved within {T_act} steps after it; a standstill spell is a run of >= {T_act} "
        "standstill steps, ended by a switch when such a switch follows its standing steps; both shares "
        "are pooled over episodes."
    )


def render_world_fidelity(
    sections: Mapping[str, Mapping[str, MethodEvaluation]],
    layout: TableLayout,
    reference: pd.DataFrame,
    paper: Mapping[str, float],
    T_act: int,
    n_boot: int,
    seed: int,
    settings: str,
) -> RenderedTable:
    """The `world_fidelity` table: per setting, the behaviour table and the switch table.

    Args:
        sections: setting (e.g. 'training map', 'held-out plans') -> method name -> evaluation; the first
            setting is the main table (Markdown, LaTeX), every other one a side table.
        layout: `registry.world_fidelity`.
        reference: `read_reference` output.
        paper: `paper_nll` output ({} shows no paper column values).
        T_act: executed steps per decision.
        n_boot, seed: bootstrap resamples and seed.
        settings: the settings line.

    Returns:
        RenderedTable: Markdown and LaTeX of the first setting's behaviour table; the CSV of every line of
        every setting (tidy: setting, table, row, source, statistic, mean, ci_lo, ci_hi, n_episodes); extras
        'settings', the first setting's switch table, then each further setting's two tables.

    Raises:
        ValueError: with no setting, or as `evaluation_episodes`.
    """
    if not sections:
        raise ValueError("render_world_fidelity needs at least one setting")
    frames, extras, main = [], {"settings": settings}, ""
    for i, (setting, evaluations) in enumerate(sections.items()):
        per_episode = {name: evaluation_episodes(ev, T_act) for name, ev in evaluations.items()}
        behaviour = fidelity_frame(setting, layout, per_episode, reference, paper, n_boot, seed)
        switches = switch_frame(setting, layout, per_episode, n_boot, seed)
        frames += [behaviour.assign(table="behaviour"), switches.assign(table="switches")]
        if i == 0:
            main = _behaviour_markdown(behaviour) + "\n" + legend(T_act) + "\n"
            latex = _latex(behaviour, setting)
        else:
            extras[f"behaviour on the {setting}"] = _behaviour_markdown(behaviour)
        if len(switches):
            extras[f"switches and standstills on the {setting}"] = _switch_markdown(switches, T_act)
    tidy = pd.concat(frames, ignore_index=True)
    cols = ["setting", "table", "row", "source", "statistic", "mean", "ci_lo", "ci_hi", "n_episodes"]
    return RenderedTable("world_fidelity", main, tidy[cols].to_csv(index=False), latex, extras)


def world_line(variant: WorldVariantParams) -> str:
    """The world the evaluations ran in, in one sentence (the settings line's end)."""
    if variant.is_described:
        return "World: as the paper describes it (world.variant all off)."
    on = [name for name, value in variant.switches.items() if value]
    if all(variant.switches.values()):
        return f"World: MATT-Diff v1 (world.variant preset {variant.preset!r}, every switch on)."
    return f"World: MATT-Diff v1 mechanisms {', '.join(on)} (world.variant preset {variant.preset!r})."
