"""tools/check_relabel.py on two small demonstration sets collected with different label windows: it accepts
them and counts the ties of each; any change beyond the long labels is named; sets without labels refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from components.data.collect import collect_demonstrations
from components.data.dataset import CF_ACTIONS, cf_columns
from components.world.floorplan import load_houseexpo
from params.data import DataParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import ObservationParams, WorldParams
from tools.check_relabel import compare_relabelled, main

WORLD = WorldParams(observation=ObservationParams(map_px=32))
DATA = DataParams(
    episodes_per_expert=1, steps_per_episode=48, counterfactual_every=8, counterfactual_horizon=6
)


@pytest.fixture(scope="module")
def sets(shared_data):
    plan = load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)
    short = collect_demonstrations((plan,), WORLD, HorizonParams(), ExpertParams(), DATA)
    long = collect_demonstrations(
        (plan,),
        WORLD,
        HorizonParams(),
        ExpertParams(),
        DATA.model_copy(update={"counterfactual_horizon": 30}),
    )
    return short, long


def test_relabelled_sets_pass_and_their_ties_are_counted_by_hand(sets):
    short, long = sets
    r = compare_relabelled(short, long)
    rows = short.counterfactual_rows()
    assert r["branched_states"] == len(rows) > 0 and (r["horizon_a"], r["horizon_b"]) == (6, 30)
    for d, key in ((short, "a"), (long, "b")):
        rew = d.counterfactual_rewards(rows, True)
        top = rew == rew.max(1, keepdims=True)
        assert r[f"unique_best_{key}"] == pytest.approx((top.sum(1) == 1).mean())
        assert r[f"all_tied_{key}"] == pytest.approx(top.all(1).mean())
    assert not np.array_equal(
        short.counterfactual_rewards(rows, True), long.counterfactual_rewards(rows, True)
    )
    assert 0.0 <= r["both_unique"] <= 1.0


def test_a_change_beyond_the_long_labels_is_named(sets):
    short, long = sets
    steps = long.steps.copy()
    steps.loc[steps.index[3], "reward"] += 1e-9
    with pytest.raises(ValueError, match="recorded steps differ beyond the long labels"):
        compare_relabelled(short, dataclasses.replace(long, steps=steps))
    arrays = dict(long.arrays)
    arrays[CF_ACTIONS] = np.array(arrays[CF_ACTIONS], copy=True)
    arrays[CF_ACTIONS][0, 0, 0, 0] += 1.0
    with pytest.raises(ValueError, match="array 'cf_actions' differs"):
        compare_relabelled(short, dataclasses.replace(long, arrays=arrays))
    with pytest.raises(
        ValueError,
        match=r"the meta differs beyond what the long labels are \(counterfactual_horizon, "
        r"counterfactual_futures\): \['T_act'\]",
    ):
        compare_relabelled(short, dataclasses.replace(long, meta={**long.meta, "T_act": 5}))
    unlabelled = dataclasses.replace(
        short, steps=short.steps.drop(columns=cf_columns(short.meta["experts"], True))
    )
    with pytest.raises(ValueError, match="no long counterfactual labels"):
        compare_relabelled(unlabelled, long)


def test_the_cli_reads_saved_sets_and_fails_on_a_difference(sets, tmp_path, capsys):
    short, long = sets
    for name, d in (("a", short), ("b", long)):
        (tmp_path / name / "current").mkdir(parents=True)
        d.save(tmp_path / name / "current")
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "all_tied_h6:" in out and "all_tied_h30:" in out and "bit for bit equal" in out
    # sets with the same window but labels over imagined futures: named by both, each told apart
    futures = dataclasses.replace(long, meta={**long.meta, "counterfactual_futures": 4})
    (tmp_path / "f").mkdir()
    futures.save(tmp_path / "f")
    assert main([str(tmp_path / "b"), str(tmp_path / "f")]) == 0
    out = capsys.readouterr().out
    assert "all_tied_h30:" in out and "all_tied_h30_futures4:" in out
    assert main([str(tmp_path / "b"), str(tmp_path / "b")]) == 0
    assert "all_tied_a_h30:" in capsys.readouterr().out
    (tmp_path / "c").mkdir()
    dataclasses.replace(long, meta={**long.meta, "T_act": 5}).save(tmp_path / "c")
    assert main([str(tmp_path / "a"), str(tmp_path / "c")]) == 1
    assert "is not" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="no saved demonstrations"):
        main([str(tmp_path / "a"), str(tmp_path / "missing")])
