# Experiment profile (not a paper profile): docs/experiments/paper_fp32.yaml with long counterfactual labels
# that know no more than the robot, data.counterfactual_futures: 4 (not 0). Issue 23: the model-predictive
# selector (Oracle-rule scoring each expert by its mean over 4 other futures from targets drawn from the
# robot's beliefs, tools/oracle_variants.py --futures 4 --knows belief) takes most of the oracle's gain on
# the map, while heads fitted on labels from the demonstration's own future and true targets do not. So do
# heads fitted on that selector's score, as labels, choose better? Each long label is then every expert's
# mean 20-step reward over 4 imagined futures (`belief_future_rewards`); the branches run on copies and the
# futures' seeds come from a stream of their own, so the demonstrations (states, actions, the short labels,
# every expert's first T_pred actions) are those of paper_fp32.yaml and only the long labels differ
# (tools/check_relabel.py verifies it on the two stores). In a copy of that store only the demonstrations
# and what reads their long labels need materializing. Every other value is paper_fp32.yaml's.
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
  # 30 paired worlds per expert, 500 steps each (MATT-Diff's episode length, params/paper_full.yaml).
  episodes_per_expert: 30
  steps_per_episode: 500
  seed: 0
  counterfactual_every: 25
  counterfactual_horizon: 20
  counterfactual_futures: 4
models:
  train:
    # The longest training that fits the 90 minutes beside everything else: about 16 CPU minutes per
    # checkpoint, the two checkpoints side by side (about 3 epochs of the 45 000 samples).
    steps: 2200
    batch_size: 64
    # bf16 autocast named explicitly, not 'auto': the same params must train the same way on every
    # machine. On a CPU without AVX512-BF16/AMX torch would emulate it, 24 x slower than fp32 (29.0 against
    # 1.2 s per step on an AVX2-only AMD EPYC, 2026-12-24), so training refuses to start there: set 'auto'
    # (fp32 on such a CPU) in a copy of this profile, knowing the graph then exceeds its 90 minutes.
    precision: auto
selectors:
  # Three of the 30 worlds per expert kept out of every selector's training, for selector_diagnostics.
  heldout_episodes: 3
  # Online VBLL (ours): three rounds of ten deployment episodes (on their own seeds), the curve on the first
  # ten paired evaluation episodes; about 12 CPU minutes with its two evaluation rows, and as much again for
  # Online VBLL-CF (9.4 CPU minutes for its learning state, curve and two rows, AMD EPYC, 2026-12-24).
  online:
    rounds: 3
    episodes_per_round: 10
    curve_episodes: 10
evaluation:
  # 40 paired episodes per learned row (issue 22 item 3: a 0.3-nat gap needs about that many at our paired
  # spread); 20 until 2026-12-24. About 24 more CPU minutes (a learned episode about 3.4 s in lockstep).
  episodes: 40
  rule_episodes: 50
  # Visited-state diagnostics (ours): each selecting rule row's first 10 paired episodes, probed.
  rule_diagnostics_episodes: 10
  # Oracle-state diagnostics (ours): every selecting rule row's choices on Oracle-rule's first 5 paired
  # episodes, probed (an Oracle-rule episode each, on the map and on the held-out plans).
  oracle_diagnostics_episodes: 5
  # Oracle-rule runs on the map and (since 2026-12-25) on the held-out plans: 18.3 and 27.9 CPU minutes for
  # its 20 episodes each on an AVX2-only AMD EPYC (docs/experiments/paper_fp32_rule_block.md).
  oracle_episodes: 20
  steps: 1000
  seed: 1000
  lam: 1.0
  oracle_horizon: 20
  lambdas: [0.0, 0.1, 1.0, 3.0]
