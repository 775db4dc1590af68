"""Receding-horizon lengths shared by data, models and evaluation (Algorithm 1 `alg:inference`)."""

from __future__ import annotations

from pydantic import Field, model_validator

from params.base import Section


class HorizonParams(Section):
    """T_obs observed, T_pred generated, T_act executed steps [MD]."""

    T_obs: int = Field(6, ge=1, le=32)
    """Observation history length, steps [MD]."""
    T_pred: int = Field(16, ge=1, le=64)
    """Generated action sequence length, steps [MD]."""
    T_act: int = Field(4, ge=1, le=64)
    """Executed steps before re-planning; also the reward window T of eq. (8) [P][MD]."""

    @model_validator(mode="after")
    def _act_within_pred(self) -> HorizonParams:
        if self.T_act > self.T_pred:
            raise ValueError(f"horizons.T_act ({self.T_act}) must not exceed horizons.T_pred ({self.T_pred})")
        return self
