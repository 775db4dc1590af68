# Paper profile: the paper's setting (section V-A) on the first MATT-Diff map, 5 episodes of 1000 steps.
floorplans:
  source: png
  png_paths: ["../shared/data/mattdiff_maps/0a1a5807d65749c1194ce1840354be39.png"]
world:
  observation:
    crop_px: 256
    map_px: 64
data:
  episodes_per_expert: 4
  steps_per_episode: 1000
  seed: 0
models:
  train:
    steps: 3000
    batch_size: 64
    precision: auto
evaluation:
  episodes: 5
  steps: 1000
  seed: 1000
  lam: 1.0
  lambdas: [0.0, 0.1, 1.0, 3.0]
