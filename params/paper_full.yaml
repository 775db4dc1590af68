# Paper profile at MATT-Diff's full budget (ours), for one CUDA GPU and 16 CPU cores.
# MATT-Diff (CINAPSLab/MATT-Diff, src/train_dp.py): U-Net widths (256, 512, 1024), 128 x 128 ego maps,
# 40 epochs, bf16 autocast on the GPU. Here: 300 paired demonstration episodes per expert of 500 steps
# (450 k samples), 40 epochs of them at batch 256 (70 000 steps, 18 M samples), 32 paired evaluation
# episodes of 1000 steps per method.
#
# Run:  MATT_PROFILE=paper_full MATT_WORKERS=16 MATT_EPISODE_ENGINE=dask ./dev materialize
# (a Dask cluster of 16 single-thread workers records the demonstrations and runs the evaluation batches,
# 16 DataLoader workers feed the GPU; training and feature extraction use the GPU.)
# Needs about 30 GB of disk and 64 GB of RAM for the demonstration frames (450 k x 4 x 128 x 128 bytes).
floorplans:
  source: png
  png_paths: ["../shared/data/mattdiff_maps/0a1a5807d65749c1194ce1840354be39.png"]
world:
  observation:
    crop_px: 256
    map_px: 128
data:
  episodes_per_expert: 300
  steps_per_episode: 500
  seed: 0
models:
  policy:
    unet_channels: [256, 512, 1024]
  train:
    steps: 70000
    batch_size: 256
    lr: 0.0003
    warmup_steps: 800
    # bf16 autocast named explicitly, not 'auto': the same params must train the same way on every
    # machine. On a CPU without AVX512-BF16/AMX torch would emulate it, 24 x slower than fp32 (29.0 against
    # 1.2 s per step on an AVX2-only AMD EPYC, 2026-12-24), so CPU training refuses to start there (a GPU is
    # unaffected): set 'auto' (fp32 on such a CPU) in a copy of this profile.
    precision: bf16
evaluation:
  episodes: 32
  steps: 1000
  seed: 1000
  lockstep: 2
  lam: 1.0
  lambdas: [0.0, 0.1, 1.0, 3.0]
