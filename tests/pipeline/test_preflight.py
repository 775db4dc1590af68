"""pipeline/preflight.py: a run whose selection trains at bf16 on a CPU without bf16 instructions is refused
before it starts, naming the assets and the param; any other run passes.

The CPU is told what it has (`cpu_has_bf16` patched), so the answers do not depend on the test machine; the
smoke graph is only resolved, never materialized.
"""

from pathlib import Path

import pytest

import components.models.train as train_mod
from params import load_profile, profile_path
from pipeline import preflight
from pipeline.definitions import build_definitions

SMOKE = load_profile(profile_path("smoke"))
DEFS = build_definitions(SMOKE, Path("/nonexistent-store"))


def _at(precision: str):
    return SMOKE.model_copy(
        update={
            "models": SMOKE.models.model_copy(
                update={"train": SMOKE.models.train.model_copy(update={"precision": precision})}
            )
        }
    )


@pytest.fixture
def no_bf16(monkeypatch):
    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda cpuinfo=None: False)


def test_a_selection_that_trains_at_bf16_without_bf16_instructions_is_refused(no_bf16):
    why = preflight.refusal("*", _at("bf16"), DEFS, on="cpu")
    assert why is not None
    assert "diffusion_checkpoint, mattdiff_checkpoint would not train" in why
    assert "models.train.precision is 'bf16'" in why and "'smoke'" in why
    one = preflight.refusal("diffusion_checkpoint,eval_vbll", _at("bf16"), DEFS, "cpu")
    assert "diffusion_checkpoint would not train" in one and "mattdiff_checkpoint" not in one


def test_a_run_that_trains_nothing_or_trains_where_bf16_is_native_or_not_at_bf16_passes(no_bf16, monkeypatch):
    assert preflight.refusal("floorplans,expert_demonstrations", _at("bf16"), DEFS, on="cpu") is None
    assert preflight.refusal("*", _at("auto"), DEFS, on="cpu") is None  # fp32 on this CPU
    assert preflight.refusal("*", _at("fp32"), DEFS, on="cpu") is None
    assert preflight.refusal("*", _at("bf16"), DEFS, on="cuda") is None
    monkeypatch.setattr(train_mod, "cpu_has_bf16", lambda cpuinfo=None: True)
    assert preflight.refusal("*", _at("bf16"), DEFS, on="cpu") is None


def test_the_command_exits_2_with_the_reason_and_0_otherwise(no_bf16, monkeypatch, capsys):
    import pipeline.definitions as definitions

    monkeypatch.setattr(definitions, "PROFILE", _at("bf16"))
    monkeypatch.setattr(definitions, "defs", DEFS)
    monkeypatch.setattr(preflight, "device", lambda: "cpu")
    assert preflight.main(["diffusion_checkpoint"]) == 2
    err = capsys.readouterr().err
    assert "pipeline.preflight: profile 'smoke': diffusion_checkpoint would not train" in err
    assert preflight.main(["table_i"]) == 0
    assert capsys.readouterr().err == ""
