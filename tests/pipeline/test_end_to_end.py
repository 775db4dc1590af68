"""The smoke profile end to end through the Dagster CLI, exactly as the README tells a user, on a persistent
temporary instance; every asset read exactly the params it declares (recorded during this materialization);
then the lambda contract: edit lambda, exactly the lambda-dependent assets go stale, the stale re-run leaves
checkpoints untouched and the tables carry the new lambda."""

import io
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from components.artifacts import load_artifact
from components.evaluation.registry import all_methods, episode_counts, table_layouts, world_fidelity
from components.experts import K
from components.reports.checks import table_findings
from params import PROJECT_ROOT, load_profile, profile_path
from pipeline.definitions import build_definitions
from pipeline.versioning import covers
from tests.pipeline.lambda_contract import LAMBDA_STALE

pytestmark = pytest.mark.slow


def _run(args: list[str], env: dict[str, str], timeout: int = 1200) -> str:
    done = subprocess.run(args, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise AssertionError(
            f"{' '.join(args)} failed ({done.returncode}):\n{done.stdout[-4000:]}\n{done.stderr[-8000:]}"
        )
    return done.stdout


def _dagster(env: dict[str, str], *args: str) -> str:
    exe = Path(sys.executable).with_name("dagster")
    return _run([str(exe), *args], env)


def _stale(env: dict[str, str]) -> set[str]:
    out = _run([sys.executable, "-m", "pipeline.stale"], env).strip().splitlines()
    return set(out[-1].split(",")) if out and out[-1] else set()


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, shared_data):
    # `shared_data`: the smoke profile's tables put the paper's numbers (evaluation.paper_tables_csv,
    # paper_times_csv in ../shared/data) beside ours, so without that folder this test skips (CI: fails).
    root = tmp_path_factory.mktemp("e2e")
    (root / "home").mkdir()
    (root / "home" / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    profile = root / "smoke_copy.yaml"
    shutil.copy(profile_path("smoke"), profile)
    env = {
        **os.environ,
        "DAGSTER_HOME": str(root / "home"),
        "MATT_ASSETS_STORE": str(root / "store"),
        "MATT_PROFILE": str(profile),
    }
    _dagster(env, "asset", "materialize", "-m", "pipeline.definitions", "--select", "*")
    return root, env, profile


def _table(root: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(io.StringIO((root / "store" / name / "current" / "table.csv").read_text()))


def test_every_table_and_the_figure_materialize(workspace):
    root, env, profile = workspace
    p = load_profile(profile).evaluation
    layouts = table_layouts(p)
    for name in ("table_i", "table_ii", "table_iii"):
        # The layout's rows in order, every one over the profile's episodes, no NaN metric, and selection
        # shares exactly on the rows that select (the same test as the blocking check).
        table = load_artifact(root / "store" / name, expected_kind="rendered_table")
        problems, _ = table_findings(table.csv, layouts[name], episode_counts(all_methods(p), p))
        assert problems == [], name
        assert list(_table(root, name)["method"]) == [r.label for r in layouts[name].rows], name
    assert (root / "store" / "table_iv" / "current" / "table.tex").read_text().count("\\toprule") == 1
    fidelity = _table(root, "world_fidelity")  # every rule-based row on the training map, in layout order
    ours = fidelity[(fidelity["table"] == "behaviour") & (fidelity["source"] == "ours")]
    assert list(dict.fromkeys(ours["row"])) == [s.name for s in world_fidelity() if s.execution == "rule"]
    assert (ours.loc[ours["statistic"] == "nll", "n_episodes"] > 0).all()
    png = (root / "store" / "figure_1" / "current" / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    claims = _table(root, "claims")
    c7 = ["C7a (ours)", "C7b (ours)", "C7c (ours)", "C7d (ours)"]
    assert list(claims["id"]) == ["C1", "C2", "C3", "C4", "C5", "C6", *c7]
    # Two paired episodes decide nothing, whatever the intervals say.
    # C1 compares rule-based rows only, so it pairs their rule_episodes; every other claim a learned row's.
    assert set(claims["verdict"]) == {"unresolved"}
    assert claims.set_index("id")["n_paired"].to_dict() == {
        "C1": p.rule_episodes,
        **{c: p.episodes for c in ("C2", "C3", "C4", "C5", "C6")},
        **{c: p.rule_episodes for c in c7},
    }
    assert _stale(env) == set()


def test_every_asset_read_exactly_the_params_it_declares(workspace):
    """The reads recorded by each body's params view during the materialization above (artifact.json's
    `params_read`) lie inside its declared paths (so its code version hashes everything it read), and every
    declared path was read (so no edit makes it stale for nothing)."""
    root, _, profile = workspace
    graph = build_definitions(load_profile(profile), root / "store").resolve_asset_graph()
    assets = {k.to_user_string() for k in graph.get_all_asset_keys()}
    manifests = {
        name: json.loads((root / "store" / name / "current" / "artifact.json").read_text()) for name in assets
    }
    for name, manifest in manifests.items():
        declared, read = list(manifest["params"]), manifest["params_read"]
        assert read is not None, f"{name}: no params_read recorded"
        undeclared = [r for r in read if not any(covers(d, r) for d in declared)]
        assert not undeclared, f"{name} read {undeclared} outside its declared {declared}"
        unread = [d for d in declared if not any(covers(d, r) for r in read)]
        assert not unread, f"{name} declares {unread} but never read them (read: {read})"
    # The frozen features are a pure function of their upstream assets; every other asset reads params.
    assert {name for name, m in manifests.items() if not m["params_read"]} == {"demonstration_features"}


def test_changing_lambda_reruns_exactly_the_lambda_dependent_assets(workspace):
    root, env, profile = workspace
    store = root / "store"
    before = {
        name: (store / name / "current").resolve()
        for name in (
            "expert_demonstrations",
            "diffusion_checkpoint",
            "mattdiff_checkpoint",
            "vbll_heads",
            "eval_explore_rule",
            "eval_vbll_lam_3",
        )
    }
    ckpt_mtime = (before["diffusion_checkpoint"] / "model.pt").stat().st_mtime_ns
    text = profile.read_text()
    assert "  lam: 1.0\n" in text
    profile.write_text(text.replace("  lam: 1.0\n", "  lam: 3.0\n"))

    assert _stale(env) == LAMBDA_STALE

    selection = _run([sys.executable, "-m", "pipeline.stale"], env).strip().splitlines()[-1]
    _dagster(env, "asset", "materialize", "-m", "pipeline.definitions", "--select", selection)
    assert _stale(env) == set()
    for name, folder in before.items():
        assert (store / name / "current").resolve() == folder, f"{name} was rewritten"
    assert (before["diffusion_checkpoint"] / "model.pt").stat().st_mtime_ns == ckpt_mtime
    assert (
        "lambda = 3 for every LCB/UCB method" in (store / "table_i" / "current" / "extras.json").read_text()
    )


def test_smoke_policy_learns_and_conditioning_matters(workspace):
    """On the smoke profile the eq. (6) loss falls well below its start, and the expert index changes what is
    sampled: the mean forward speed per k differs between experts by several paired standard errors."""
    import numpy as np
    import torch

    from components.data.dataset import PolicySamples

    root, _, profile = workspace
    sampling = load_profile(profile).models.diffusion
    ckpt = load_artifact(root / "store" / "diffusion_checkpoint")
    losses = np.asarray(ckpt.losses)
    n = max(1, len(losses) // 20)
    assert losses[-n:].mean() < 0.5 * losses[:n].mean()

    samples = PolicySamples(load_artifact(root / "store" / "expert_demonstrations"))
    rows = np.random.default_rng(0).choice(len(samples), 32, replace=False)
    batch = {
        key: torch.stack([samples[int(i)][key] for i in rows]) for key in ("map", "targets", "target_mask")
    }
    with torch.no_grad():
        phi = ckpt.policy.features(batch)
        # (K, 32 observations x 8 draws): mean forward speed of each sampled sequence, px/s
        speeds = np.stack(
            [
                np.concatenate(
                    [
                        ckpt.policy.sample_from_features(
                            phi,
                            k,
                            torch.Generator().manual_seed(10 * k + r),
                            sampling.sampler,
                            sampling.ddim_steps,
                        )[..., 0]
                        .mean(-1)
                        .numpy()
                        for r in range(8)
                    ]
                )
                for k in range(K)
            ]
        )
    # Paired over the same observations and draw index: the observation's own effect cancels.
    gaps = []
    for a in range(K):
        for b in range(a + 1, K):
            d = speeds[a] - speeds[b]
            gaps.append(abs(d.mean()) / (d.std(ddof=1) / np.sqrt(d.size)))
    assert max(gaps) > 3.0, f"per-expert speeds {speeds.mean(axis=1)} differ by at most {max(gaps):.1f} SE"


def _versions(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith("v-"))


def _step_worker(instance, asset: str, timeout: float) -> tuple[str, int]:
    """(run id, pid) of the newest run's step process of `asset`, once it has started (polls)."""
    import dagster as dg
    from dagster._core.events import DagsterEventType

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        runs = instance.get_runs(limit=1)
        if runs and runs[0].status == dg.DagsterRunStatus.STARTED:
            for entry in instance.all_logs(runs[0].run_id, of_type=DagsterEventType.STEP_WORKER_STARTED):
                if entry.step_key == asset:
                    pid = entry.dagster_event.engine_event_data.metadata["pid"]
                    return runs[0].run_id, int(getattr(pid, "value", pid))
        time.sleep(0.2)
    raise AssertionError(f"no step process of {asset} started within {timeout} s")


def test_killing_a_run_kills_its_steps_and_keeps_the_store(workspace):
    """kill -9 of `dagster asset materialize diffusion_checkpoint` mid-training (README "Stopping"): no
    process of the run is left, `current` still points at the previous version and its folder exists, the
    run monitor marks the run failed, and nothing was materialized, so nothing downstream goes stale."""
    import dagster as dg
    import psutil
    from dagster._core.events import DagsterEventType
    from dagster._daemon.monitoring.run_monitoring import monitor_started_run

    from pipeline.instance import write_instance_yaml

    root, env, _ = workspace
    home = root / "home"
    write_instance_yaml(home)  # the monitored run launcher `./dev` configures
    link = root / "store" / "diffusion_checkpoint" / "current"
    before = link.resolve()
    versions_before = _versions(link.parent)
    stale_before = _stale(env)
    exe = Path(sys.executable).with_name("dagster")
    args = [
        str(exe),
        "asset",
        "materialize",
        "-m",
        "pipeline.definitions",
        "--select",
        "diffusion_checkpoint",
    ]
    cli = subprocess.Popen(
        args,
        cwd=PROJECT_ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        with dg.DagsterInstance.from_config(str(home)) as instance:
            run_id, step_pid = _step_worker(instance, "diffusion_checkpoint", timeout=180)
            time.sleep(8.0)  # training under way (about 35 s on 2 cores)
            family = psutil.Process(cli.pid).children(recursive=True)
            assert step_pid in {p.pid for p in family}
            os.kill(cli.pid, signal.SIGKILL)
            cli.wait()
            _, alive = psutil.wait_procs(family, timeout=15)
            assert not alive, f"processes of the killed run outlived it: {alive}"

            assert (
                link.resolve() == before
                and (before / "artifact.json").is_file()
                and (before / "model.pt").is_file()
            )
            assert _versions(link.parent) == versions_before, "the killed run wrote a version"
            logs = instance.all_logs(run_id)
            kinds = {e.dagster_event.event_type for e in logs if e.dagster_event is not None}
            assert (
                DagsterEventType.STEP_SUCCESS not in kinds
                and DagsterEventType.ASSET_MATERIALIZATION not in kinds
            )

            monitor_started_run(
                instance, None, instance.get_run_record_by_id(run_id), logging.getLogger("e2e")
            )
            assert instance.get_run_by_id(run_id).status == dg.DagsterRunStatus.FAILURE
    finally:
        try:
            os.killpg(cli.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert _stale(env) == stale_before
