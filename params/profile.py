"""A profile: every result-changing parameter of one run of the pipeline, loaded from one YAML file."""

from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import Field, ValidationError, model_validator

from params.base import Section
from params.data import DataParams
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.models import ModelParams
from params.selectors import SelectorParams
from params.world import FloorplanParams, WorldParams

PARAMS_DIR = Path(__file__).resolve().parent
PROJECT_ROOT = PARAMS_DIR.parent


class Profile(Section):
    """One experiment profile (e.g. `smoke`, `paper`)."""

    name: str = Field(min_length=1)
    """Profile name, the YAML file's stem [R]."""
    floorplans: FloorplanParams = FloorplanParams()
    world: WorldParams = WorldParams()
    horizons: HorizonParams = HorizonParams()
    experts: ExpertParams = ExpertParams()
    data: DataParams = DataParams()
    models: ModelParams = ModelParams()
    selectors: SelectorParams = SelectorParams()
    evaluation: EvaluationParams = EvaluationParams()

    @model_validator(mode="after")
    def _online_seeds_apart(self) -> Profile:
        # Online VBLL learns from its deployment episodes, so they must never be the worlds it is scored on
        # (evaluation.seed) nor the demonstration worlds (data.seed).
        online = self.selectors.online
        taken = {"data.seed": self.data.seed, "evaluation.seed": self.evaluation.seed}
        for key, value in taken.items():
            if online.seed == value:
                raise ValueError(f"selectors.online.seed ({online.seed}) must differ from {key} ({value})")
        return self

    @model_validator(mode="after")
    def _counterfactual_samples_collected(self) -> Profile:
        # Counterfactual training samples are the branches of the counterfactual labels: none without them.
        if self.models.train.counterfactual_repeats and not self.data.counterfactual_every:
            raise ValueError(
                f"models.train.counterfactual_repeats ({self.models.train.counterfactual_repeats}) needs "
                "counterfactual labels: data.counterfactual_every must be > 0"
            )
        return self


class ProfileError(ValueError):
    """A params file that cannot be read or fails validation; the message names the file and key."""


def _format_errors(path: Path, err: ValidationError) -> str:
    lines = [f"{path}: {err.error_count()} invalid parameter(s)"]
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"])
        # A whole-profile check names its keys in its message; its input would be the entire profile.
        lines.append(f"  {key}: {e['msg']} (got {e.get('input')!r})" if key else f"  {e['msg']}")
    return "\n".join(lines)


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile YAML; raise ProfileError naming the file and the offending key."""
    path = Path(path)
    if not path.is_file():
        raise ProfileError(f"{path}: params file not found")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ProfileError(f"{path}: expected a mapping of params sections, got {type(raw).__name__}")
    raw.setdefault("name", path.stem)
    try:
        return Profile.model_validate(raw)
    except ValidationError as exc:
        raise ProfileError(_format_errors(path, exc)) from exc


def profile_path(name: str) -> Path:
    """Path of a named profile under params/."""
    return PARAMS_DIR / f"{name}.yaml"


def profile_file(choice: str) -> Path:
    """The params file a choice names: a YAML path as given, anything else a profile under params/."""
    return Path(choice) if choice.endswith((".yaml", ".yml")) else profile_path(choice)


def resolve_path(p: Path) -> Path:
    """Resolve a params path: relative paths are from the project root."""
    return p if p.is_absolute() else (PROJECT_ROOT / p).resolve()
