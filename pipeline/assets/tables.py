"""Tables I-IV, Fig. 1 and the paired-bootstrap intervals, built from the evaluation assets."""

import platform

import dagster as dg
import pandas as pd
import torch

from components.evaluation.registry import all_methods, table_ii_extra, table_iii
from components.evaluation.registry import table_i as table_i_specs
from components.evaluation.rollout import MethodEvaluation
from components.reports.artifact import Figure, RenderedTable
from components.reports.figures import trajectory_figure
from components.reports.tables import (
    Table,
    bootstrap_markdown,
    bootstrap_table,
    inference_table,
    paper_comparison,
    step_time_stats,
    table_i,
    table_ii,
)
from components.reports.tables import table_iii as render_table_iii
from components.world.plan_set import FloorPlanSet
from components.world.render import plan_markdown_image
from params import Profile, resolve_path
from pipeline.assets.common import versioned_asset

REPORT_PARAMS = ("evaluation.paper_tables_csv",)
LAM_PARAMS = REPORT_PARAMS + ("evaluation.lam", "evaluation.episodes", "evaluation.steps")


def machine_name() -> str:
    """The device the decision times were measured on."""
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(0)} (CUDA), torch {torch.__version__}"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"


def _results(inputs: dict) -> dict[str, pd.DataFrame]:
    evals: list[MethodEvaluation] = list(inputs.values())
    return {ev.method: ev.episodes for ev in evals}


def _paper_csv(profile: Profile, field: str):
    path = getattr(profile.evaluation, field)
    if path is None:
        return None
    resolved = resolve_path(path)
    if not resolved.is_file():
        raise FileNotFoundError(
            f"evaluation.{field} = {path}: {resolved} does not exist; "
            f"point it at the paper's CSV or set it to null"
        )
    return resolved


def settings_line(profile: Profile) -> str:
    """What produced the numbers, printed under every table."""
    p = profile.evaluation
    return (
        f"{p.episodes} paired episodes of {p.steps} steps per method (profile `{profile.name}`); "
        f"lambda = {p.lam:g} for every LCB/UCB method of Tables I-II."
    )


def _render(table: Table, profile: Profile, extras: dict[str, str]) -> dg.Output[RenderedTable]:
    extras = {"settings": settings_line(profile), **extras}
    paper = _paper_csv(profile, "paper_tables_csv")
    if paper is not None:
        cmp = paper_comparison(table, paper)
        cols = [
            "method",
            "rmse_mean",
            "paper_rmse_mean",
            "nll_mean",
            "paper_nll_mean",
            "entropy_mean",
            "paper_entropy_mean",
        ]
        extras = {"ours vs paper": cmp[cols].to_markdown(index=False, floatfmt=".2f"), **extras}
    rendered = RenderedTable(table.name, table.to_markdown(), table.to_csv(), table.to_latex(), extras)
    md = rendered.markdown + "".join(f"\n\n**{k}**\n\n{v}" for k, v in extras.items())
    return dg.Output(rendered, metadata={"table": dg.MetadataValue.md(md), "rows": len(table.frame)})


def _ins(specs) -> dict[str, dg.AssetIn]:
    return {s.asset_name: dg.AssetIn() for s in specs}


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Report assets for `profile`."""
    p = profile.evaluation
    by_key = {s.key: s for s in all_methods(p)}
    t1 = table_i_specs(p.lam)
    t2 = [by_key["vbll_lam_0"], *table_ii_extra(p.lam), by_key["vbll"]]
    t3 = table_iii(p.lambdas)

    @versioned_asset(
        profile,
        name="table_i",
        params=LAM_PARAMS,
        prefix="tab1",
        group="tables",
        ins=_ins(t1),
        kinds={"markdown"},
    )
    def table_i_asset(**inputs) -> dg.Output[RenderedTable]:
        """Table I `tab:main_results`: all 15 methods, mean +- std over the paired episodes."""
        results = _results(inputs)
        boot = bootstrap_table(
            results, reference="VBLL", metric="nll", n_boot=p.bootstrap_samples, seed=p.bootstrap_seed
        )
        return _render(
            table_i(results),
            profile,
            {"paired bootstrap 95 % interval of NLL(method) - NLL(VBLL)": bootstrap_markdown(boot)},
        )

    @versioned_asset(
        profile,
        name="table_ii",
        params=LAM_PARAMS,
        prefix="tab1",
        group="tables",
        ins=_ins(t2),
        kinds={"markdown"},
    )
    def table_ii_asset(**inputs) -> dg.Output[RenderedTable]:
        """Table II `tab:ablation_strategy`: Greedy (lambda = 0), UCB, TS and LCB on the same VBLL heads."""
        return _render(table_ii(_results(inputs)), profile, {})

    @versioned_asset(
        profile,
        name="table_iii",
        params=REPORT_PARAMS + ("evaluation.lambdas", "evaluation.episodes", "evaluation.steps"),
        prefix="tab1",
        group="tables",
        ins=_ins(t3),
        kinds={"markdown"},
    )
    def table_iii_asset(**inputs) -> dg.Output[RenderedTable]:
        """Table III `tab:beta_sensitivity`: VBLL-LCB for every lambda of the sweep."""
        return _render(render_table_iii(_results(inputs), p.lambdas), profile, {})

    t4 = [by_key["explore_rule"], by_key["mattdiff"], by_key["vbll"]]

    @versioned_asset(
        profile,
        name="table_iv",
        params=("evaluation.paper_times_csv",),
        prefix="tab2",
        group="tables",
        ins=_ins(t4),
        kinds={"markdown"},
    )
    def table_iv_asset(**inputs) -> dg.Output[RenderedTable]:
        """Table IV `tab:inference_time`: mean (the paper's figure), median and 95th percentile of the
        inference time per control step, every step of every episode pooled."""
        evals = {ev.method: ev for ev in inputs.values()}
        order = ("Explore-rule", "MATT-Diff", "VBLL")
        times = {name: step_time_stats(evals[name].steps["infer_ms"].to_numpy()) for name in order}
        batch = max(int(evals[name].episodes["lockstep_batch"].max()) for name in order)
        note = (
            f"decisions of up to {batch} episodes batched in lockstep, each episode's share counted"
            if batch > 1
            else ""
        )
        table = inference_table(times, machine_name(), _paper_csv(profile, "paper_times_csv"), note)
        rendered = RenderedTable("IV", table.to_markdown(), table.to_csv(), table.to_latex(), {})
        return dg.Output(
            rendered, metadata={"table": dg.MetadataValue.md(rendered.markdown), "device": machine_name()}
        )

    fig_specs = [by_key["mattdiff"], by_key["vbll_rule"], by_key["vbll"]]

    @versioned_asset(
        profile,
        name="figure_1",
        params=("evaluation.figure_episode",),
        prefix="fig1",
        group="tables",
        ins={"floorplans": dg.AssetIn(), **_ins(fig_specs)},
        kinds={"png"},
    )
    def figure_1(floorplans: FloorPlanSet, **inputs) -> dg.Output[Figure]:
        """Fig. 1 `fig:trajectory`: MATT-Diff, VBLL-rule and VBLL trajectories of one paired episode."""
        e = p.figure_episode
        evals: list[MethodEvaluation] = list(inputs.values())
        first = evals[0].steps[evals[0].steps["episode"] == e]
        plan_name = evals[0].episodes.set_index("episode").loc[e, "plan"]
        J = sum(1 for c in first.columns if c.endswith("_exists"))
        targets = (
            first[[f"target{j}_{a}" for j in range(J) for a in "xy"]].to_numpy().reshape(len(first), J, 2)
        )
        exist = first[[f"target{j}_exists" for j in range(J)]].to_numpy()[0]
        trajectories = {
            ev.method: ev.steps.loc[ev.steps["episode"] == e, ["x", "y", "theta"]].to_numpy() for ev in evals
        }
        png = trajectory_figure(
            floorplans.by_name(plan_name).free,
            trajectories,
            targets,
            exist,
            f"episode {e} on {plan_name}, {int(exist.sum())} targets",
        )
        caption = (
            f"Trajectories of {', '.join(trajectories)} on paired episode {e} ({plan_name}); "
            f"diamonds mark the targets' final positions."
        )
        return dg.Output(
            Figure(png, caption), metadata={"figure": dg.MetadataValue.md(plan_markdown_image(png))}
        )

    return [table_i_asset, table_ii_asset, table_iii_asset, table_iv_asset, figure_1]
