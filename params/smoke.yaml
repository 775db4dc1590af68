# Smoke profile: the whole graph end to end in minutes on 2 CPU cores.
# Small but not degenerate: every method, every table, real learning.
floorplans:
  source: procedural
  procedural:
    seeds: [0, 1]
    width_m: 8.0
    height_m: 6.0
    rooms: 4
world:
  observation:
    crop_px: 256
    map_px: 64
data:
  episodes_per_expert: 2
  steps_per_episode: 200
  seed: 0
  counterfactual_every: 25
  counterfactual_horizon: 20
models:
  encoder:
    d_map: 64
    d_target: 64
    cnn_channels: [16, 32, 64]
    performer_layers: 1
    heads: 2
    favor_features: 32
  policy:
    d_e: 16
    unet_channels: [32, 64]
  diffusion:
    I_diff: 50
    sampler: ddim
    ddim_steps: 8
  train:
    steps: 300
    batch_size: 32
    lr: 0.0003
    # EMA weights kept along training: policy_diagnostics draws its learning curve from them.
    snapshot_steps: [100, 200]
selectors:
  vbll:
    epochs: 100
  mlp:
    hidden: 64
    epochs: 60
  # Online VBLL (ours): two short deployment rounds, so the learning state and its curve run end to end.
  online:
    rounds: 2
    episodes_per_round: 2
    curve_episodes: 2
evaluation:
  episodes: 2
  # More rule-based episodes than learned ones, as in the paper profile, so the graph's mixed counts
  # (tables, checks, claims pairing the common episodes) run end to end.
  rule_episodes: 3
  rule_diagnostics_episodes: 2
  # Oracle-state diagnostics (ours): the first paired episode of Oracle-rule, probed.
  oracle_diagnostics_episodes: 1
  oracle_episodes: 2
  steps: 120
  seed: 1000
  lam: 1.0
  oracle_horizon: 20
  lambdas: [0.0, 0.1, 1.0, 3.0]
  bootstrap_samples: 500
  # The paper's numbers live in ../shared/data, which a fresh clone lacks; the smoke graph runs without
  # them (the paper profile shows them beside ours).
  paper_tables_csv: null
  paper_times_csv: null
