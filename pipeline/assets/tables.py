"""Tables I-IV, Fig. 1 and the paired-bootstrap intervals, built from the evaluation assets.

Which evaluations each table shows is its `TableLayout` (components/evaluation/registry.py); what it
declares (params, code-version prefix, description) and how it is titled and captioned is its
`TableRecord` (components/reports/records.py); the rendering is components/reports/report.py. One factory
(`_asset`) makes each asset from its record, and each table's checks are declared beside it.
"""

import hashlib

import dagster as dg

from components.evaluation.registry import (
    EPISODE_COUNTS,
    TableLayout,
    all_methods,
    episode_counts,
    figure_1_methods,
    table_layouts,
)
from components.evaluation.registry import table_i_heldout as table_i_heldout_layout
from components.evaluation.registry import table_iii as table_iii_layout
from components.evaluation.registry import world_fidelity as world_fidelity_layout
from components.reports.artifact import Figure, RenderedTable
from components.reports.claims import claims_table
from components.reports.fidelity import (
    REFERENCE_CSV,
    paper_nll,
    read_reference,
    render_world_fidelity,
    world_line,
)
from components.reports.machine import machine_name
from components.reports.markdown import markdown_image
from components.reports.records import TableRecord, record
from components.reports.report import (
    episodes_by_method,
    figure_1,
    paper_csv,
    render_inference_table,
    render_paper_table,
    settings_line,
    ui_sections,
)
from components.reports.stats import bootstrap_markdown, bootstrap_table, oracle_gap
from components.reports.tables import layout_blocks, rule_changed_markdown
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline import checks
from pipeline.assets.common import record_asset
from pipeline.assets.evaluations import HELDOUT_SUFFIX, has_heldout
from pipeline.versioning import ParamsView

SETTINGS = ("evaluation.steps",)
"""What every settings line prints, beside the episode counts of the table's rows (`_settings`)."""
BOOTSTRAP_TITLE = "paired bootstrap 95 % interval of NLL(method) - NLL(VBLL)"
RULE_CHANGED = "share of decisions where the rule changed the greedy choice (ours)"
ORACLE_GAP = "oracle gap: the best fixed rule row against Oracle-rule (ours)"
FIDELITY_MAP, FIDELITY_HELDOUT = "training map", "held-out plans"
"""The settings of `world_fidelity`, in its order."""


def _settings_params(layout: TableLayout) -> tuple[str, ...]:
    """What a table's settings line reads: its rows' episode counts and the episode length."""
    return (*(f"evaluation.{f}" for f in layout.episode_fields), *SETTINGS)


def _settings(e, layout: TableLayout, lam: float | None = None) -> str:
    """The settings line of `layout` (e: the asset's view of `evaluation`)."""
    counts = {EPISODE_COUNTS[f]: getattr(e, f) for f in layout.episode_fields}
    return settings_line(counts, e.steps, lam)


def _ins(specs) -> dict[str, dg.AssetIn]:
    return {s.asset_name: dg.AssetIn() for s in specs}


def _output(rec: TableRecord, table: RenderedTable, **facts) -> dg.Output[RenderedTable]:
    """The table with its short `facts` first (verdicts, row count, device), then one Markdown entry per
    section, each named by what it holds (`ui_sections`)."""
    sections = ui_sections(table, rec.title, rec.short)
    return dg.Output(table, metadata={**facts, **{k: dg.MetadataValue.md(v) for k, v in sections.items()}})


def _asset(
    profile: Profile,
    rec: TableRecord,
    ins: dict[str, dg.AssetIn],
    layout: TableLayout | None = None,
    extra_version: dict[str, str] | None = None,
):
    """Decorator: the asset of `rec`, declaring its params (and its settings line's, from `layout`)."""
    settings = _settings_params(layout) if rec.settings else ()
    rows = len(layout) if layout is not None else 0
    description = rec.description.format(rows=rows)
    return record_asset(
        profile, rec, reads=settings, ins=ins, description=description, extra_version=extra_version
    )


def _oracle_gap(layout: TableLayout, results, e) -> str:
    """The oracle gap of `layout`'s Oracle-rule row against its best fixed rule row (`oracle_gap`; e: the
    asset's view of `evaluation`)."""
    oracle = next(s for s in layout if s.chooser == "oracle")
    return oracle_gap(results, oracle.name, e.oracle_horizon, e.bootstrap_samples, e.bootstrap_seed)


def _claims(rec: TableRecord, params: ParamsView, results, setting: str) -> dg.Output[RenderedTable]:
    """The claims whose rows were all evaluated, decided on `results` (`claims_table`)."""
    e = params.evaluation
    table, decided = claims_table(results, e.lambdas, e.bootstrap_samples, e.bootstrap_seed, setting)
    verdicts = {f"{r['id']}: {r['statement']}": r["verdict"] for _, r in decided.iterrows()}
    return _output(rec, table, **verdicts)


def _heldout(profile: Profile, t1: TableLayout) -> list[dg.AssetsDefinition]:
    """Table I and the claims on the held-out plans (the same layout, the plans named)."""
    ins = {"floorplans": dg.AssetIn(), **{s.asset_name + HELDOUT_SUFFIX: dg.AssetIn() for s in t1}}

    rec_t1, rec_claims = record("table_i_heldout"), record("claims_heldout")

    @_asset(profile, rec_t1, ins, t1)
    def table_i_heldout(params: ParamsView, floorplans: FloorPlanSet, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        results = episodes_by_method(inputs.values())
        boot = bootstrap_table(results, "VBLL", "nll", e.bootstrap_samples, e.bootstrap_seed)
        plans = ", ".join(p.name for p in floorplans.heldout)
        settings = _settings(e, t1, e.lam).removesuffix(".") + f"; held-out plans: {plans}."
        extras = {BOOTSTRAP_TITLE: bootstrap_markdown(boot), ORACLE_GAP: _oracle_gap(t1, results, e)}
        return _output(rec_t1, render_paper_table(t1, results, None, settings, extras))

    @_asset(profile, rec_claims, ins)
    def claims_heldout(params: ParamsView, floorplans: FloorPlanSet, **inputs) -> dg.Output[RenderedTable]:
        plans = ", ".join(p.name for p in floorplans.heldout)
        return _claims(rec_claims, params, episodes_by_method(inputs.values()), f"held-out plans ({plans})")

    return [table_i_heldout, claims_heldout]


def _world_fidelity(profile: Profile) -> dg.AssetsDefinition:
    """`world_fidelity`: its rows' evaluations on the training map and, when the profile has held-out plans,
    their held-out twins (its rows that `table_i_heldout` evaluates there)."""
    layout, rec = world_fidelity_layout(), record("world_fidelity")
    twins = [s for s in layout if s in set(table_i_heldout_layout())] if has_heldout(profile) else []
    ins = {**_ins(layout), **{s.asset_name + HELDOUT_SUFFIX: dg.AssetIn() for s in twins}}
    # The v1 logs' figures are a committed file: its content is part of the asset's code.
    reference = {"mattdiff_v1_logs": hashlib.sha256(REFERENCE_CSV.read_bytes()).hexdigest()[:12]}

    @_asset(profile, rec, ins, layout, extra_version=reference)
    def world_fidelity(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        settings = {FIDELITY_MAP: {}, FIDELITY_HELDOUT: {}}
        for name, evaluation in inputs.items():
            settings[FIDELITY_HELDOUT if name.endswith(HELDOUT_SUFFIX) else FIDELITY_MAP][
                evaluation.method
            ] = evaluation
        paper = paper_nll(paper_csv(e.paper_tables_csv, "evaluation.paper_tables_csv"))
        line = f"{_settings(e, layout)} {world_line(params.world.variant)}"
        table = render_world_fidelity(
            {k: v for k, v in settings.items() if v},
            layout,
            read_reference(),
            paper,
            params.horizons.T_act,
            e.bootstrap_samples,
            e.bootstrap_seed,
            line,
        )
        return _output(rec, table, rows=len(layout))

    return world_fidelity


def build(profile: Profile) -> list[dg.AssetsDefinition | dg.AssetChecksDefinition]:
    """Report assets for `profile`, each with the checks declared beside it."""
    layouts = table_layouts(profile.evaluation)
    t1, t2, t3, t4 = (layouts[k] for k in ("table_i", "table_ii", "table_iii", "table_iv"))
    counts = episode_counts(all_methods(profile.evaluation), profile.evaluation)
    recs = {a: record(a) for a in ("table_i", "table_ii", "table_iii", "table_iv", "claims", "figure_1")}

    @_asset(profile, recs["table_i"], _ins(t1), t1)
    def table_i(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        results = episodes_by_method(inputs.values())
        boot = bootstrap_table(results, "VBLL", "nll", e.bootstrap_samples, e.bootstrap_seed)
        paper = paper_csv(e.paper_tables_csv, "evaluation.paper_tables_csv")
        settings = _settings(e, t1, e.lam)
        uncertain = [s.name for s in t1 if s.rule in ("lcb", "ucb", "ts")]
        extras = {
            BOOTSTRAP_TITLE: bootstrap_markdown(boot),
            RULE_CHANGED: rule_changed_markdown(results, uncertain),
            ORACLE_GAP: _oracle_gap(t1, results, e),
        }
        return _output(
            recs["table_i"], render_paper_table(t1, results, paper, settings, extras), rows=len(t1)
        )

    @_asset(profile, recs["table_ii"], _ins(t2), t2)
    def table_ii(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        paper = paper_csv(e.paper_tables_csv, "evaluation.paper_tables_csv")
        settings = _settings(e, t2, e.lam)
        results = episodes_by_method(inputs.values())
        extras = {RULE_CHANGED: rule_changed_markdown(results, layout_blocks(t2)[0][1])}
        return _output(
            recs["table_ii"], render_paper_table(t2, results, paper, settings, extras), rows=len(t2)
        )

    @_asset(profile, recs["table_iii"], _ins(t3), t3)
    def table_iii(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        layout = table_iii_layout(e.lambdas)  # the row labels are the lambdas
        paper = paper_csv(e.paper_tables_csv, "evaluation.paper_tables_csv")
        settings = _settings(e, layout)
        results = episodes_by_method(inputs.values())
        rendered = render_paper_table(layout, results, paper, settings)
        return _output(recs["table_iii"], rendered, rows=len(layout))

    @_asset(profile, recs["table_iv"], _ins(t4))
    def table_iv(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        paper = paper_csv(params.evaluation.paper_times_csv, "evaluation.paper_times_csv")
        device = machine_name()
        rendered = render_inference_table(t4, inputs.values(), device, paper)
        return _output(recs["table_iv"], rendered, device=device)

    claim_specs = {s.asset_name: s for layout in (t1, t2, t3) for s in layout}

    @_asset(profile, recs["claims"], {name: dg.AssetIn() for name in claim_specs})
    def claims(params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        return _claims(recs["claims"], params, episodes_by_method(inputs.values()), "training plans")

    fig_specs = figure_1_methods()

    @_asset(profile, recs["figure_1"], {"floorplans": dg.AssetIn(), **_ins(fig_specs)})
    def figure(params: ParamsView, floorplans: FloorPlanSet, **inputs) -> dg.Output[Figure]:
        e = params.evaluation.figure_episode
        fig = figure_1(floorplans, [inputs[s.asset_name] for s in fig_specs], e)
        picture = markdown_image(fig.png, f"Fig. 1: trajectories on paired episode {e}", fig.caption)
        return dg.Output(fig, metadata={recs["figure_1"].title: dg.MetadataValue.md(picture)})

    return [
        table_i,
        checks.table_complete(t1, counts),
        checks.distinct_rows(),
        table_ii,
        checks.table_complete(t2, counts),
        table_iii,
        checks.table_complete(t3, counts),
        table_iv,
        checks.inference_table_complete(t4),
        figure,
        checks.figure_png(),
        claims,
        _world_fidelity(profile),
        # The held-out stage evaluates the paper's Table I rows and our rule rows (not VBLL-CF).
        *(_heldout(profile, table_i_heldout_layout()) if has_heldout(profile) else []),
    ]
