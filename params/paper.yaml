# Paper profile: the paper's setting (section V-A) on the first MATT-Diff map, 5 episodes of 1000 steps.
floorplans:
  source: png
  png_paths: ["../shared/data/mattdiff_maps/0a1a5807d65749c1194ce1840354be39.png"]
  # Held-out evaluation: five real HouseExpo plans of about the training map's free area (1.2-2.0 M
  # cells at 100 px/m), never used for demonstrations.
  houseexpo_dir: ../shared/data/houseexpo
  heldout_houseexpo_ids:
    - 0a1b29dba355df2ab02630133187bfab
    - 717c73fd00a2948be83ee7e054d2e7ba
    - c6d16f35e1ba1a1086b45df0a94edbe4
    - 7e80c5f4c9905bc273560854d8abe916
    - 0aeb502469942cef9a7503c2c5fb4b0d
world:
  observation:
    crop_px: 256
    map_px: 64
data:
  episodes_per_expert: 4
  steps_per_episode: 1000
  seed: 0
  counterfactual_every: 25
  counterfactual_horizon: 20
models:
  train:
    steps: 3000
    batch_size: 64
    # bf16 autocast named explicitly, not 'auto': the same params must train the same way on every
    # machine (a CPU without AVX512-BF16/AMX emulates it, slower).
    precision: bf16
evaluation:
  episodes: 5
  steps: 1000
  seed: 1000
  lam: 1.0
  oracle_horizon: 20
  lambdas: [0.0, 0.1, 1.0, 3.0]
