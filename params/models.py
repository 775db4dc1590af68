"""Encoder, diffusion policy and training parameters (paper sections III-C, III-D; DESIGN.md section 6)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from params.base import Section


class EncoderParams(Section):
    """Observation encoder phi_W, eq. (3) `eq:feature_concat`."""

    d_map: int = Field(256, ge=8)
    """Map embedding size, d_map [P]."""
    d_target: int = Field(256, ge=8)
    """Target embedding size, d_target [P]."""
    cnn_channels: tuple[int, ...] = (32, 64, 128)
    """Channels of the strided CNN stem, one stride-2 block each [R]."""
    performer_layers: int = Field(2, ge=1)
    """Transformer layers over map tokens [R]."""
    heads: int = Field(4, ge=1)
    """Attention heads in the map and target attention [R]."""
    favor_features: int = Field(64, ge=4)
    """Random features m of FAVOR+ [R]."""
    attention: Literal["favor", "exact"] = "favor"
    """Map-token attention: FAVOR+ linear attention or exact softmax [P][R]."""
    ff_mult: int = Field(2, ge=1)
    """Hidden size of each transformer feed-forward block, in multiples of the token size [R]."""
    target_layers: int = Field(1, ge=1)
    """Masked self-attention layers over target-slot tokens (plus the null token) [R]."""
    target_attention: Literal["favor", "exact"] = "exact"
    """Target-token attention; the set is small (T_obs * J + 1 tokens), so exact softmax by default [R]."""

    @property
    def d(self) -> int:
        """Feature size d = d_map + d_target, eq. (3)."""
        return self.d_map + self.d_target


class PolicyParams(Section):
    """1-D temporal U-Net noise predictor with FiLM conditioning (Chi et al.) [MD]."""

    d_e: int = Field(32, ge=1)
    """Expert embedding size d_e, eq. (4) `eq:c_n` [R]."""
    unet_channels: tuple[int, ...] = (64, 128, 256)
    """Channels per U-Net level; MATT-Diff's are (256, 512, 1024) [MD], ours narrower for CPU training [R]."""
    kernel_size: int = Field(5, ge=1)
    """1-D convolution kernel [MD]."""
    diffusion_step_embed: int = Field(64, ge=4)
    """Sinusoidal embedding size of the diffusion step i; MATT-Diff uses 256 [MD], ours is smaller [R]."""
    condition_dropout: float = Field(0.0, ge=0.0, lt=1.0)
    """Classifier-free guidance (ours, issue 22; Ho & Salimans 2022): the share of training samples whose
    expert is replaced by a learned null token (a K+1-th embedding row), so the same network also learns
    the unconditioned policy and sampling can weigh the two (`guidance`). 0, the paper's policy, has no null
    token and trains exactly as before [R]."""


class DiffusionParams(Section):
    """DDPM forward process and samplers, eq. (5)-(7).

    DEVIATION [P] alg:inference: Algorithm 1 denoises with the DDPM step of eq. (7) `eq:reverse` for
    i = I_diff .. 1; the default deploys DDIM (eta = 0) with `ddim_steps` steps instead. Reason: cost. A
    decision calls the U-Net once per step, so DDPM at I_diff = 100 takes about 10x DDIM's 10 steps per
    decision on a CPU, for every learned row of Tables I-III. DDIM with all I_diff steps reaches the same
    distribution as DDPM (tests/components/models/test_ddpm.py); MATT-Diff itself deploys 20 strided DDPM
    steps of its 1000 [MD]. `sampler: ddpm` runs Algorithm 1 as written.
    """

    I_diff: int = Field(100, ge=2)
    """Diffusion steps I_diff; MATT-Diff trains with 1000 [MD]; 100 keeps sampler='ddpm' affordable [R]."""
    schedule: Literal["cosine", "linear"] = "cosine"
    """Variance schedule {alpha_i} (MATT-Diff: diffusers' squaredcos_cap_v2) [MD]."""
    sampler: Literal["ddpm", "ddim"] = "ddim"
    """Deployment sampler; 'ddim' is a DEVIATION [P] alg:inference from Algorithm 1's DDPM loop [R]."""
    ddim_steps: int = Field(10, ge=1)
    """DDIM steps when sampler is 'ddim' [R]."""
    clip_sample: bool = True
    """Clip the predicted a^(0) to [-1, 1] in each reverse step (as MATT-Diff); False = eq. (7) as is [MD]."""

    @model_validator(mode="after")
    def _ddim_within(self) -> DiffusionParams:
        if self.ddim_steps > self.I_diff:
            raise ValueError(
                f"diffusion.ddim_steps ({self.ddim_steps}) must not exceed I_diff ({self.I_diff})"
            )
        return self


class TrainParams(Section):
    """Training loop of eq. (6) `eq:diffusion_loss`."""

    steps: int = Field(2000, ge=1)
    """Optimizer steps [R]."""
    batch_size: int = Field(64, ge=1)
    """Mini-batch size (MATT-Diff: 32) [R]."""
    lr: float = Field(1e-4, gt=0.0)
    """AdamW learning rate, one for all weights: Chi et al.'s; MATT-Diff uses 3e-4 (3e-5 map encoder) [R]."""
    weight_decay: float = Field(1e-6, ge=0.0)
    """AdamW weight decay: Chi et al.'s; MATT-Diff uses 1e-4 (1e-5 map encoder) [R]."""
    ema_decay: float = Field(0.995, ge=0.0, lt=1.0)
    """EMA decay of the weights deployment and selectors use, as Chi et al.; MATT-Diff keeps no EMA [R]."""
    seed: int = Field(0, ge=0)
    """Initialization and batch-order seed [R]."""
    warmup_steps: int = Field(50, ge=0)
    """Linear warm-up steps, then cosine decay to zero (MATT-Diff: 800, Chi et al.: 500 of ~1e5) [MD][R]."""
    favor_redraw_every: int = Field(0, ge=0)
    """Redraw the FAVOR+ random features every this many steps, seeded from `seed`; 0 = never [R]."""
    precision: Literal["fp32", "bf16", "auto"] = "fp32"
    """Forward-pass precision: fp32, or bf16 autocast with fp32 weights, gradients and optimizer state;
    'auto' = bf16 on a CUDA GPU that supports it or a CPU with bf16 instructions (AMX-BF16 or AVX512-BF16,
    read from /proc/cpuinfo), else fp32 (ours; the checkpoint records what ran) [R]."""
    counterfactual_repeats: int = Field(0, ge=0, le=100)
    """Counterfactual samples of the expert-conditioned policy (ours): at every branched demonstration row of
    the selectors' training episodes, every other expert's branch adds a sample (its condition, its first
    T_pred actions at that state), this many times per epoch; 0 = none, the paper's training. The
    unconditioned MATT-Diff policy never takes them (components/data/dataset.py `PolicySamples`) [R]."""
    snapshot_steps: tuple[int, ...] = ()
    """Optimizer steps after which the EMA weights are also kept beside the final ones, strictly increasing,
    each below `steps`: policy_diagnostics scores every snapshot, a learning curve of conditioning
    fidelity (ours) [R]."""

    @model_validator(mode="after")
    def _snapshots_inside_training(self) -> TrainParams:
        steps = list(self.snapshot_steps)
        if steps != sorted(set(steps)) or any(s < 1 or s >= self.steps for s in steps):
            raise ValueError(
                f"snapshot_steps {steps} must be strictly increasing steps in [1, steps = {self.steps})"
            )
        return self


class ModelParams(Section):
    """The shared encoder, the policy network, diffusion and training."""

    encoder: EncoderParams = EncoderParams()
    policy: PolicyParams = PolicyParams()
    diffusion: DiffusionParams = DiffusionParams()
    train: TrainParams = TrainParams()
