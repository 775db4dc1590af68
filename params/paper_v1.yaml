# Paper profile in MATT-Diff v1's world: the graph and the counts of params/paper.yaml (demonstrations,
# both checkpoints, every selector, every evaluation on the map and on the held-out plans), in the world in
# which the paper's numbers were measured: MATT-Diff's first public version (CINAPSLab/MATT-Diff, commit
# fbff6f7), every mechanism of DESIGN.md section 5b switched on (world.variant, params/world.py). Set one
# switch to false beside the preset to ablate that mechanism alone, e.g. `track_never_entered: false`.
# Results: results/paper_v1_profile.md; the claims in both worlds: results/claims_both_worlds.md.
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
  variant:
    preset: mattdiff_v1
  observation:
    crop_px: 256
    map_px: 64
data:
  # 30 paired worlds per expert, 500 steps each (MATT-Diff's episode length, params/paper_full.yaml).
  episodes_per_expert: 30
  steps_per_episode: 500
  seed: 0
  counterfactual_every: 25
  counterfactual_horizon: 20
models:
  train:
    # The longest training that fits the 90 minutes beside everything else on the slower of our two CPUs:
    # 14-16 CPU minutes per checkpoint on the AMD EPYC (AVX512-BF16, no AMX; 14.0 measured 2026-12-22),
    # about 11 on the Xeon with AMX (scaled from its 16 at 2200 steps, not measured), the two checkpoints
    # side by side (about 2 epochs of the 45 000 samples). params/paper.yaml
    # trains 2200 steps (its results were measured on the Xeon): at 2200 this profile took 97.2 minutes on
    # the EPYC, of which 47.3 CPU minutes were training (BENCHMARKS.md, "paper_v1 end to end, fresh").
    steps: 1500
    batch_size: 64
    # bf16 autocast named explicitly, not 'auto': the same params must train the same way on every
    # machine. On a CPU without AVX512-BF16/AMX torch would emulate it, 24 x slower than fp32 (29.0 against
    # 1.2 s per step on an AVX2-only AMD EPYC, 2026-12-24), so training refuses to start there: set 'auto'
    # (fp32 on such a CPU) in a copy of this profile, knowing the graph then exceeds its 90 minutes.
    precision: bf16
selectors:
  # Three of the 30 worlds per expert kept out of every selector's training, for selector_diagnostics.
  heldout_episodes: 3
  # Online VBLL (ours), as in params/paper.yaml.
  online:
    rounds: 3
    episodes_per_round: 10
    curve_episodes: 10
evaluation:
  # 20 paired episodes per learned row, as in its run of 2026-12-22 (params/paper.yaml went to 40 later).
  episodes: 20
  rule_episodes: 50
  # Visited-state diagnostics (ours): each selecting rule row's first 10 paired episodes, probed.
  rule_diagnostics_episodes: 10
  # Oracle-state diagnostics (ours): every selecting rule row's choices on Oracle-rule's first 5 paired
  # episodes, probed (an Oracle-rule episode each, on the map and on the held-out plans).
  oracle_diagnostics_episodes: 5
  # C1 in the v1 world with each mechanism switched off in turn (mechanism_ablation): 8 worlds x 5 rule
  # rows x 10 paired episodes, the fewest a verdict takes, to fit the 90 minutes.
  ablation_episodes: 10
  oracle_episodes: 20
  steps: 1000
  seed: 1000
  lam: 1.0
  oracle_horizon: 20
  lambdas: [0.0, 0.1, 1.0, 3.0]
