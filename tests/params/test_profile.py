"""Params load: both profiles validate; bad files fail at load time naming the file and the key."""

from pathlib import Path

import pytest

from params import ProfileError, load_profile, profile_file, profile_path


@pytest.mark.parametrize("name", ["smoke", "paper", "paper_full", "paper_v1"])
def test_shipped_profiles_load(name):
    profile = load_profile(profile_path(name))
    assert profile.name == name
    assert profile.horizons.T_act <= profile.horizons.T_pred


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("world:\n  sensor:\n    fov_rad: 7.0\n", "world.sensor.fov_rad"),
        ("world:\n  sensor:\n    meas_std_px: [-0.1, 0.05]\n", "world.sensor"),
        ("world:\n  targets:\n    step_std_px: [-1.0, 1.0]\n", "world.targets"),
        ("world:\n  beliefs:\n    Q_diag: [-90, 40]\n", "world.beliefs"),
        ("horizons:\n  T_act: 20\n  T_pred: 16\n", "horizons"),
        ("evaluation:\n  lambdas: [0.1, 1.0]\n", "evaluation"),
        ("evaluation:\n  lam: -1\n", "evaluation.lam"),
        ("data:\n  episodes: 3\n", "data.episodes"),
        ("models:\n  train:\n    precision: fp16\n", "models.train.precision"),
        ("evaluation:\n  lockstep: 0\n", "evaluation.lockstep"),
        ("unknown_section: {}\n", "unknown_section"),
        ("world:\n  variant:\n    preset: mattdiff_v2\n", "world.variant.preset"),
        ("world:\n  variant:\n    sensor_v2: true\n", "world.variant.sensor_v2"),
        ("world:\n  variant:\n    track_never_entered: maybe\n", "world.variant.track_never_entered"),
        ("world:\n  variant:\n    deadlock_on_failed_plan: true\n", "world.variant.deadlock_on_failed_plan"),
        (
            "world:\n  variant:\n    preset: mattdiff_v1\n    planning_band: false\n",
            "world.variant.deadlock_on_failed_plan needs world.variant.planning_band",
        ),
        ("world:\n  variant:\n    sensor_v1: true\n  sensor:\n    n_rays: 64\n", "world.sensor.n_rays"),
        ("world:\n  variant:\n    sensor_v1: true\n  sensor:\n    fov_rad: 3.5\n", "world.sensor.fov_rad"),
        (
            "world:\n  variant:\n    preset: mattdiff_v1\n  sensor:\n    meas_std_px: [0.05, 0.05]\n",
            "world.sensor.meas_std_px",
        ),
        (
            "world:\n  variant:\n    exact_measurements: true\n  sensor:\n    filter_var_px2: [1, 1]\n",
            "world.sensor.filter_var_px2",
        ),
        ("world:\n  sensor:\n    filter_var_px2: [-1, 1]\n", "world.sensor"),
        ("selectors:\n  online:\n    rule: greedy\n", "selectors.online.rule"),
        ("selectors:\n  vbll:\n    solver: lbfgs\n", "selectors.vbll.solver"),
        ("selectors:\n  vbll:\n    closed_form_iterations: 0\n", "selectors.vbll.closed_form_iterations"),
        ("selectors:\n  vbll:\n    closed_form_tol: 0\n", "selectors.vbll.closed_form_tol"),
        ("selectors:\n  online:\n    rounds: 0\n", "selectors.online.rounds"),
        (
            "selectors:\n  online:\n    seed: 1000\n",
            "selectors.online.seed (1000) must differ from evaluation.seed",
        ),
        ("selectors:\n  online:\n    seed: 0\n", "selectors.online.seed (0) must differ from data.seed"),
        ("models:\n  train:\n    counterfactual_repeats: -1\n", "models.train.counterfactual_repeats"),
        (
            "data:\n  counterfactual_every: 0\nmodels:\n  train:\n    counterfactual_repeats: 2\n",
            "models.train.counterfactual_repeats (2) needs counterfactual labels",
        ),
        (
            "data:\n  counterfactual_every: 0\n  counterfactual_futures: 4\n",
            "data.counterfactual_futures (4) needs counterfactual labels",
        ),
        ("data:\n  counterfactual_futures: -1\n", "data.counterfactual_futures"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path, body, key):
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert str(path) in str(err.value)
    assert key in str(err.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ProfileError, match="not found"):
        load_profile(tmp_path / "nope.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("world: [unclosed\n")
    with pytest.raises(ProfileError, match="not valid YAML"):
        load_profile(bad)


def test_a_choice_names_a_yaml_path_or_a_profile_under_params():
    assert profile_file("paper") == profile_path("paper")
    assert profile_file("docs/experiments/paper_fp32.yaml") == Path("docs/experiments/paper_fp32.yaml")
    assert profile_file("x.yml") == Path("x.yml")
    with pytest.raises(ProfileError, match=r"params/nope\.yaml: params file not found"):
        load_profile(profile_file("nope"))


def test_the_gpu_profile_has_mattdiffs_budget():
    """paper_full: MATT-Diff's U-Net widths, 128 x 128 maps, >= 300 paired episodes per expert, about 40
    epochs of its samples, >= 20 paired evaluation episodes, bf16 where the GPU has it."""
    p = load_profile(profile_path("paper_full"))
    assert p.models.policy.unet_channels == (256, 512, 1024)
    assert p.world.observation.map_px == 128
    assert p.data.episodes_per_expert >= 300
    samples = len(p.floorplans.png_paths) * 3 * p.data.episodes_per_expert * p.data.steps_per_episode
    epochs = p.models.train.steps * p.models.train.batch_size / samples
    assert 35 <= epochs <= 45
    assert p.evaluation.episodes >= 20
    assert p.models.train.precision == "bf16"


def test_the_paper_profile_can_decide_the_claims():
    """paper: enough paired episodes to decide a claim (issue 10), on the paper map and >= 5 held-out
    plans: >= 30 demonstration worlds per expert, >= 50 per rule-based row, >= 20 for Oracle-rule and per
    learned row, and the selector diagnostics' held-out demonstrations kept out of training."""
    p = load_profile(profile_path("paper"))
    assert p.data.episodes_per_expert >= 30
    assert p.evaluation.rule_episodes >= 50
    assert p.evaluation.oracle_episodes >= 20
    assert p.evaluation.episodes >= 20
    assert len(p.floorplans.heldout_houseexpo_ids) >= 5
    assert 0 < p.selectors.heldout_episodes < p.data.episodes_per_expert


def test_the_v1_profile_is_the_paper_profile_in_the_v1_world():
    """paper_v1 runs the paper profile's graph and counts; only the world differs, every v1 switch on, and
    the budgets: fewer optimizer steps, to fit 90 minutes on the slower CPU, and at most as many paired
    episodes per learned row (paper went to 40 for issue 22; paper_v1 keeps the 20 of its run)
    (params/paper_v1.yaml)."""
    paper, v1 = load_profile(profile_path("paper")), load_profile(profile_path("paper_v1"))
    assert paper.world.variant.is_described
    assert all(v1.world.variant.switches.values())
    same = {"name", "world", "evaluation", "models"}
    assert v1.model_dump(exclude=same) == paper.model_dump(exclude=same)
    budget = {"train": {"steps"}}
    assert v1.models.model_dump(exclude=budget) == paper.models.model_dump(exclude=budget)
    assert v1.models.train.steps < paper.models.train.steps
    own = {"ablation_episodes", "episodes"}
    assert v1.evaluation.model_dump(exclude=own) == paper.evaluation.model_dump(exclude=own)
    assert 10 <= v1.evaluation.episodes <= paper.evaluation.episodes
    assert paper.evaluation.ablation_episodes == 0 < v1.evaluation.ablation_episodes
    assert v1.world.model_dump(exclude={"variant", "sensor"}) == paper.world.model_dump(
        exclude={"variant", "sensor"}
    )


def test_the_v1_preset_equals_every_switch_on():
    """The preset is a shorthand: it turns on exactly the switches a user could set one by one, and a switch
    set beside it overrides it alone."""
    from params.world import VARIANT_SWITCHES, WorldVariantParams

    preset = WorldVariantParams(preset="mattdiff_v1")
    by_hand = WorldVariantParams(**{name: True for name in VARIANT_SWITCHES})
    assert preset.switches == by_hand.switches == dict.fromkeys(VARIANT_SWITCHES, True)
    assert WorldVariantParams().switches == dict.fromkeys(VARIANT_SWITCHES, False)
    one_off = WorldVariantParams(preset="mattdiff_v1", sensor_v1=False).switches
    assert [name for name, on in one_off.items() if not on] == ["sensor_v1"]
    one_on = WorldVariantParams(track_never_entered=True)
    assert not one_on.is_described and sum(one_on.switches.values()) == 1


def test_the_v1_sensor_switches_set_the_sensor_params_they_imply():
    """sensor_v1 -> 50 rays, exact_measurements -> z = y and R = 0.25 I, visible in the params dump; a value
    set explicitly that agrees is accepted, and the described default keeps the paper's sensor."""
    from params.world import SensorParams, WorldParams, WorldVariantParams

    described = WorldParams().sensor
    assert (described.n_rays, described.meas_std_px, described.filter_var_px2) == (64, (0.05, 0.05), None)
    v1 = load_profile(profile_path("paper_v1")).world.model_dump()["sensor"]
    assert (v1["n_rays"], v1["meas_std_px"], v1["filter_var_px2"]) == (50, (0.0, 0.0), (0.25, 0.25))
    agreed = WorldParams(
        variant=WorldVariantParams(sensor_v1=True), sensor=SensorParams(n_rays=50, fov_rad=0.8)
    )
    assert (agreed.sensor.n_rays, agreed.sensor.fov_rad, agreed.sensor.meas_std_px) == (50, 0.8, (0.05, 0.05))
    measurements_only = WorldParams(variant=WorldVariantParams(exact_measurements=True)).sensor
    assert measurements_only.n_rays == 64 and measurements_only.filter_var_px2 == (0.25, 0.25)


def test_switching_every_v1_mechanism_off_gives_the_described_world():
    """`with_switches` is the ablation's world: all off is the paper profile's world (sensor included), one
    off reverts only what that switch implied, and a switch that needs another goes off with it."""
    v1 = load_profile(profile_path("paper_v1")).world
    described = load_profile(profile_path("paper")).world
    off = v1.with_switches(**dict.fromkeys(v1.variant.switches, False))
    assert off.model_dump(exclude={"variant"}) == described.model_dump(exclude={"variant"})
    assert off.variant.is_described
    no_rays = v1.with_switches(sensor_v1=False)
    assert no_rays.sensor.n_rays == 64 and no_rays.sensor.filter_var_px2 == (0.25, 0.25)
    noisy = v1.with_switches(exact_measurements=False)
    assert noisy.sensor.n_rays == 50 and noisy.sensor.meas_std_px == (0.05, 0.05)
    assert noisy.sensor.filter_var_px2 is None
    no_band = v1.with_switches(planning_band=False).variant.switches
    assert not no_band["planning_band"] and not no_band["deadlock_on_failed_plan"]
    assert sum(no_band.values()) == len(no_band) - 2
    with pytest.raises(ValueError, match="no switch"):
        v1.with_switches(sensor_v2=False)


def test_a_whole_profile_check_names_its_keys_without_printing_the_profile(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("selectors:\n  online:\n    seed: 1000\n")
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert "got {" not in str(err.value)


def test_the_fp32_experiment_profile_is_the_paper_profile_at_precision_auto():
    """docs/experiments/paper_fp32.yaml (the rule-execution block of docs/experiments/c7_fp32_avx2.md, run
    on a CPU without bf16) must stay params/paper.yaml with one change, or its reading says nothing of the
    paper profile."""
    from params import PROJECT_ROOT

    paper = load_profile(profile_path("paper"))
    fp32 = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32.yaml")
    assert paper.models.train.precision == "bf16" and fp32.models.train.precision == "auto"
    precision = {"models": {"train": {"precision"}}}
    assert fp32.model_dump(exclude=precision | {"name": True}) == paper.model_dump(
        exclude=precision | {"name": True}
    )


def test_the_longer_oracle_profile_is_the_fp32_profile_with_the_oracle_changed_only():
    """docs/experiments/paper_fp32_oracle_h60.yaml changes Oracle-rule's look-ahead and episode count only, so
    every other row of its run is the fp32 experiment's."""
    from params import PROJECT_ROOT

    fp32 = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32.yaml")
    h60 = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32_oracle_h60.yaml")
    assert (h60.evaluation.oracle_horizon, h60.evaluation.oracle_episodes) == (60, 10)
    oracle = {"evaluation": {"oracle_horizon", "oracle_episodes"}, "name": True}
    assert h60.model_dump(exclude=oracle) == fp32.model_dump(exclude=oracle)


@pytest.mark.parametrize(
    "name, field, values",
    [
        ("paper_fp32_cf60", "counterfactual_horizon", (20, 60)),
        ("paper_fp32_cfb4", "counterfactual_futures", (0, 4)),
    ],
)
def test_the_label_profiles_are_the_fp32_profile_with_one_label_value_changed(name, field, values):
    """docs/experiments/paper_fp32_cf60.yaml changes the counterfactual label window only and
    paper_fp32_cfb4.yaml what the long labels average over only, so their demonstrations are the fp32
    experiment's up to the long-window rewards."""
    from params import PROJECT_ROOT

    fp32 = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32.yaml")
    other = load_profile(PROJECT_ROOT / "docs" / "experiments" / f"{name}.yaml")
    assert (getattr(fp32.data, field), getattr(other.data, field)) == values
    changed = {"data": {field}, "name": True}
    assert other.model_dump(exclude=changed) == fp32.model_dump(exclude=changed)


def test_the_six_plan_profile_is_the_fp32_profile_with_its_demonstrations_on_six_other_plans():
    """docs/experiments/paper_fp32_plans6.yaml moves the demonstrations to six HouseExpo training plans with
    as many worlds per expert, and keeps the held-out plans and evaluation seeds, so its held-out rows pair
    with paper_fp32.yaml's."""
    from params import PROJECT_ROOT

    fp32 = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32.yaml")
    six = load_profile(PROJECT_ROOT / "docs" / "experiments" / "paper_fp32_plans6.yaml")
    f = six.floorplans
    assert f.source == "houseexpo" and len(f.houseexpo_ids) == 6
    assert not set(f.houseexpo_ids) & set(f.heldout_houseexpo_ids)
    assert f.heldout_houseexpo_ids == fp32.floorplans.heldout_houseexpo_ids
    assert six.data.episodes_per_expert * 6 == fp32.data.episodes_per_expert
    assert (six.selectors.heldout_episodes, fp32.selectors.heldout_episodes) == (1, 3)
    changed = {
        "floorplans": {"source", "houseexpo_ids", "png_paths"},
        "data": {"episodes_per_expert"},
        "selectors": {"heldout_episodes"},
        "name": True,
    }
    assert six.model_dump(exclude=changed) == fp32.model_dump(exclude=changed)
