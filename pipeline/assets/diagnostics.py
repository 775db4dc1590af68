"""Diagnostics assets (ours, not the paper's): `selector_diagnostics`, every selector against counterfactual
labels; `rule_selector_diagnostics`, the selecting rule rows on the states they visit themselves;
`oracle_state_diagnostics`, their choices on the states Oracle-rule visits; and `policy_diagnostics`, whether
the diffusion policy acts like the expert it is conditioned on."""

import dagster as dg
import pandas as pd

from components.data.dataset import CF_ACTIONS, Demonstrations
from components.evaluation.diagnostics import (
    ProbeEpisodes,
    cases_from_specs,
    heldout_states,
    selector_diagnostics,
)
from components.evaluation.policy_fidelity import (
    action_errors,
    counterfactual_errors,
    counterfactual_matrix,
    counterfactual_probe_rows,
    counterfactual_separation,
    exact_imitator_errors,
    probe_rows,
    separation,
)
from components.evaluation.registry import by_name, selector_methods, table_i, table_i_ours
from components.evaluation.rollout import RolloutSetting, paired_seeds
from components.evaluation.visited import (
    confusion,
    feature_shift,
    oracle_states,
    regret_table,
    visited_states,
)
from components.models.checkpoint import FrozenFeatures, PolicyCheckpoint
from components.reports.artifact import RenderedTable, SelectorDiagnostics
from components.reports.markdown import markdown_image
from components.reports.policy_report import curve_row, imitation_gaps, render_policy_diagnostics
from components.reports.records import record
from components.reports.report import selector_report
from components.reports.visited_report import ORACLE_STATES_INTRO, VISITED_INTRO, render_visited
from components.selectors.training import training_mask
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline import checks
from pipeline.assets.common import output, record_asset
from pipeline.assets.evaluations import HELDOUT_SUFFIX, has_heldout, spec_params
from pipeline.versioning import ParamsView


def build(profile: Profile) -> list[dg.AssetsDefinition | dg.AssetChecksDefinition]:
    """The selector diagnostics for `profile`, with their check."""
    specs = selector_methods()
    # Its record declares what the diagnostics read besides the values their selector methods read.
    reads = tuple(dict.fromkeys(path for s in specs for path in spec_params(s)))
    selector_assets = sorted({s.selector_asset for s in specs})
    ins = {
        "floorplans": dg.AssetIn(),
        "expert_demonstrations": dg.AssetIn(),
        "demonstration_features": dg.AssetIn(),
        "diffusion_checkpoint": dg.AssetIn(),
    } | {name: dg.AssetIn() for name in selector_assets}

    rec = record("selector_diagnostics")

    @record_asset(profile, rec, reads=reads, ins=ins)
    def diagnostics(
        params: ParamsView,
        floorplans: FloorPlanSet,
        expert_demonstrations: Demonstrations,
        demonstration_features: FrozenFeatures,
        diffusion_checkpoint: PolicyCheckpoint,
        **fitted,
    ) -> dg.Output[SelectorDiagnostics]:
        e = params.evaluation
        cases = cases_from_specs(
            [s.bind(e) for s in specs], {name: fitted[name].selector for name in selector_assets}
        )
        setting = RolloutSetting(params.world, params.horizons, params.experts)
        episodes = ProbeEpisodes(
            floorplans.plans, tuple(paired_seeds(e)), setting, e.steps, e.diagnostics_every
        )
        scores = selector_diagnostics(
            cases,
            demonstration_features,
            expert_demonstrations,
            params.selectors.heldout_episodes,
            diffusion_checkpoint.policy,
            episodes,
        )
        result = selector_report(scores)
        states = result.table.groupby("source")["states"].first().to_dict()
        picture = markdown_image(
            result.png,
            "Calibration of the selectors' central predictive intervals",
            "Observed coverage of the counterfactual rewards against the nominal level of the central "
            "interval, per set of states and reward window; the dashed diagonal is perfect calibration.",
        )
        return output(
            result,
            {
                rec.title: dg.MetadataValue.md(result.to_markdown()),
                f"{rec.short}: calibration": dg.MetadataValue.md(picture),
                **{f"states from {k} (count)": int(v) for k, v in states.items()},
            },
        )

    return [
        diagnostics,
        checks.diagnostics_complete([s.name for s in specs]),
        _rule_selector_diagnostics(profile),
        *([_rule_selector_diagnostics(profile, heldout=True)] if has_heldout(profile) else []),
        _rule_selector_diagnostics(profile, on_oracle=True),
        *([_rule_selector_diagnostics(profile, True, True)] if has_heldout(profile) else []),
        _policy_diagnostics(profile),
    ]


def selecting_rule_rows() -> list:
    """The rows of Table I (with ours) that choose with a trained selector under rule execution."""
    return [s for s in table_i_ours() if s.execution == "rule" and s.selector_asset]


def _rule_selector_diagnostics(
    profile: Profile, heldout: bool = False, on_oracle: bool = False
) -> dg.AssetsDefinition:
    """`rule_selector_diagnostics`: every selecting rule row on the states its own episodes visit, on the
    training plans, or (`heldout`, `rule_selector_diagnostics_heldout`) on the held-out plans, their features
    measured against the same training-plan demonstrations. `on_oracle` (`oracle_state_diagnostics` and its
    held-out twin): the same rows' choices on the states Oracle-rule's own episodes visit."""
    specs = selecting_rule_rows()
    selector_assets = sorted({s.selector_asset for s in specs})
    ins = {
        "floorplans": dg.AssetIn(),
        "expert_demonstrations": dg.AssetIn(),
        "demonstration_features": dg.AssetIn(),
        "diffusion_checkpoint": dg.AssetIn(),
    } | {name: dg.AssetIn() for name in selector_assets}
    name = "oracle_state_diagnostics" if on_oracle else "rule_selector_diagnostics"
    rec = record(name + (HELDOUT_SUFFIX if heldout else ""))

    @record_asset(profile, rec, reads=(), ins=ins)
    def rule_selector_diagnostics(
        params: ParamsView,
        floorplans: FloorPlanSet,
        expert_demonstrations: Demonstrations,
        demonstration_features: FrozenFeatures,
        diffusion_checkpoint: PolicyCheckpoint,
        **fitted,
    ) -> dg.Output[RenderedTable]:
        e = params.evaluation
        demos, features = expert_demonstrations, demonstration_features
        selectors = {name: fitted[name].selector for name in selector_assets}
        setting = RolloutSetting(params.world, params.horizons, params.experts)
        n_episodes = e.oracle_diagnostics_episodes if on_oracle else e.rule_diagnostics_episodes
        seeds = tuple(paired_seeds(e, n_episodes))
        plans = floorplans.heldout if heldout else floorplans.plans
        where = "held-out" if heldout else "training"
        episodes = ProbeEpisodes(plans, seeds, setting, e.steps, e.rule_diagnostics_every)
        long_window = int(demos.meta["counterfactual_horizon"])
        bound = [s.bind(e) for s in specs]
        policy = diffusion_checkpoint.policy
        if on_oracle:
            visited = oracle_states(bound, selectors, policy, episodes, long_window, e.oracle_horizon)
        else:
            visited = visited_states(bound, selectors, policy, episodes, long_window)
        experts = tuple(demos.meta["experts"])
        K = len(experts)
        held_episodes = params.selectors.heldout_episodes
        train = training_mask(features, demos, held_episodes)
        shift = feature_shift(
            visited.only([s.name for s in specs]),  # the oracle's own row has no heads
            {s.name: selectors[s.selector_asset] for s in specs},
            features.phi[train],
            features.expert[train],
            heldout_states(features, demos, held_episodes).phi,
            experts,
        )
        regrets = regret_table(visited, K, experts)
        whose = f"Oracle-rule (H = {e.oracle_horizon} steps)" if on_oracle else "each row"
        settings = (
            f"Settings: the first {n_episodes} paired episodes of {e.steps} steps of {whose} on the {where} "
            f"plans, every {e.rule_diagnostics_every}-th decision probed (LCB, lambda {e.lam:g}); held-out "
            f"demonstrations: the last {held_episodes} episode(s) of every (plan, expert)."
        )
        intro = ORACLE_STATES_INTRO if on_oracle else VISITED_INTRO
        table = render_visited(
            regrets, confusion(visited, K, long_window), shift, experts, long_window, settings, intro, name
        )
        long = regrets[regrets["window"] == long_window]
        facts = {
            f"regret {r['method']}, window {long_window} (nats)": float(r["regret"])
            for _, r in long.iterrows()
        }
        return output(table, {**facts, rec.title: dg.MetadataValue.md(table.markdown)})

    return rule_selector_diagnostics


LEARNED_RULE_PAIRS = (
    ("explore", "DDPM-Explore", "Explore-rule"),
    ("reacquire", "DDPM-Reacq", "Reacq-rule"),
    ("track", "DDPM-Track", "Track-rule"),
)
"""(expert, the row that executes the policy told to imitate it, the row that executes the expert itself)."""


def _policy_diagnostics(profile: Profile) -> dg.AssetsDefinition:
    """`policy_diagnostics`: both checkpoints on the held-out demonstration states, and the imitation gaps of
    the DDPM-k rows against their k-rule rows on the training map and (when the profile has them) the
    held-out plans."""
    rows = by_name(table_i())
    specs = [rows[name] for _, learned, rule in LEARNED_RULE_PAIRS for name in (learned, rule)]
    suffixes = ("", HELDOUT_SUFFIX) if has_heldout(profile) else ("",)
    ins = {
        "expert_demonstrations": dg.AssetIn(),
        "diffusion_checkpoint": dg.AssetIn(),
        "mattdiff_checkpoint": dg.AssetIn(),
    } | {s.asset_name + suffix: dg.AssetIn() for s in specs for suffix in suffixes}
    rec = record("policy_diagnostics")
    # The settings line names the episode counts the paired rows ran.
    reads = ("evaluation.episodes", "evaluation.rule_episodes")

    @record_asset(profile, rec, reads=reads, ins=ins)
    def policy_diagnostics(
        params: ParamsView,
        expert_demonstrations: Demonstrations,
        diffusion_checkpoint: PolicyCheckpoint,
        mattdiff_checkpoint: PolicyCheckpoint,
        **evaluations,
    ) -> dg.Output[RenderedTable]:
        e, d = params.evaluation, params.models.diffusion
        demos = expert_demonstrations
        probed = probe_rows(demos, params.selectors.heldout_episodes, e.policy_diagnostics_every)
        n, seed = e.policy_diagnostics_samples, e.seed
        conditioned = action_errors(
            diffusion_checkpoint.policy, demos, probed, n, seed, d.sampler, d.ddim_steps
        )
        plain = action_errors(mattdiff_checkpoint.policy, demos, probed, n, seed, d.sampler, d.ddim_steps)
        experts = tuple(demos.meta["experts"])
        K, boot = len(experts), (e.bootstrap_samples, e.bootstrap_seed)
        scores = separation(conditioned, K, *boot)
        ckpt = diffusion_checkpoint
        curve = [curve_row(params.models.train.steps, conditioned, scores, K)]
        for step in ckpt.snapshot_steps:
            errs = action_errors(ckpt.snapshot(step), demos, probed, n, seed, d.sampler, d.ddim_steps)
            curve.append(curve_row(step, errs, separation(errs, K, *boot), K))
        gaps = {}
        for suffix, title in (("", "training map"), (HELDOUT_SUFFIX, "held-out plans")):
            if suffix not in suffixes:
                continue
            pairs = {
                expert: (
                    evaluations[rows[learned].asset_name + suffix],
                    evaluations[rows[rule].asset_name + suffix],
                )
                for expert, learned, rule in LEARNED_RULE_PAIRS
            }
            gaps[title] = imitation_gaps(pairs, params.horizons.T_act, e.bootstrap_samples, e.bootstrap_seed)
        settings = (
            f"Settings: one in every {e.policy_diagnostics_every} sample rows of the last "
            f"{params.selectors.heldout_episodes} demonstration episode(s) of every (plan, expert); "
            f"{n} action samples per state and condition ({d.sampler}, {d.ddim_steps} steps); paired rows: "
            f"{e.episodes} learned and {e.rule_episodes} rule-based episodes (their shared seeds pair). "
            "The policy trained on these episodes too (only the selectors hold them out)."
        )
        cf = None
        if CF_ACTIONS in demos.arrays:  # demonstrations collected with counterfactual labels
            cf_rows = counterfactual_probe_rows(demos, params.selectors.heldout_episodes)
            cf_errs = counterfactual_errors(ckpt.policy, demos, cf_rows, n, seed, d.sampler, d.ddim_steps)
            episode = demos.steps["episode"].to_numpy()[cf_rows]
            # the action scaling of the policy scored (its training limits), as counterfactual_errors uses
            exact = exact_imitator_errors(demos, cf_rows, ckpt.policy.robot)
            cf = (
                counterfactual_matrix(cf_errs),
                counterfactual_separation(cf_errs, episode, *boot),
                counterfactual_separation(exact, episode, *boot),
            )
        curve_frame = pd.DataFrame(curve).sort_values("step", ignore_index=True)
        table = render_policy_diagnostics(
            conditioned, plain, scores, gaps, experts, settings, curve_frame, counterfactual=cf
        )
        facts = {
            "separation (action error, off-diagonal - diagonal)": scores["separation"],
            "separation, 95 % interval low": scores["separation_lo"],
            "separation, 95 % interval high": scores["separation_hi"],
            "hit share (closest condition = recording expert)": scores["hit_share"],
            "states (count)": scores["states"],
        }
        if cf is not None:
            facts["counterfactual separation"] = cf[1]["separation"]
            facts["counterfactual separation, 95 % interval low"] = cf[1]["separation_lo"]
            facts["counterfactual separation, 95 % interval high"] = cf[1]["separation_hi"]
            facts["counterfactual hit share"] = cf[1]["hit_share"]
        for title, g in gaps.items():
            for _, r in g.iterrows():
                facts[f"imitation gap {r['expert']}, {title} (nats)"] = float(r["gap"])
        return output(table, {**facts, rec.title: dg.MetadataValue.md(table.markdown)})

    return policy_diagnostics
