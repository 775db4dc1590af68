# Experiment profile (not a paper profile): docs/experiments/paper_fp32.yaml with demonstrations on six
# HouseExpo training plans instead of MATT-Diff's one map (issue 23). Held out, no selector of ours beats
# Track-rule; heads fitted on one map's states meet other plans' states at deployment. Here the same count of
# demonstration worlds per expert (6 plans x 5 = 30) spreads over six plans, one world per (plan, expert)
# kept out of selector training (6 in all, against 3 before), the held-out plans and the evaluation seeds
# unchanged, so a held-out row from this store pairs with the same row of paper_fp32.yaml's store. Only the
# plans, the demonstrations and what reads them need materializing (tools/feature_heads.py --features
# tracking needs no checkpoint). Its "training plans" rows run on the six plans, not on the map.
# Every other value is paper_fp32.yaml's.
floorplans:
  # Six real HouseExpo training plans of about the held-out plans' free area (1.18-1.73 M cells at
  # 100 px/m), none of them held out, in place of MATT-Diff's one map.
  source: houseexpo
  houseexpo_ids:
    - 324c6aa597fb749ce5a1cafc2ef1228d
    - 6749dcd581c3589b31e6441f67bf4f93
    - f0e21f36ec5bda725e638e9c67f0d73e
    - 272ac1837764eed0f84711e047b909a2
    - 658e5214673c7a4e25b458e56bdb6144
    - 01e53c5618fd8d4d78c916b9dcc4ff92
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
  # 5 paired worlds per (plan, expert), 30 per expert as in paper_fp32.yaml, 500 steps each.
  episodes_per_expert: 5
  steps_per_episode: 500
  seed: 0
  counterfactual_every: 25
  counterfactual_horizon: 20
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
  # One of the 5 worlds per (plan, expert) kept out of every selector's training (6 per expert).
  heldout_episodes: 1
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
