# The default experiment: composition only. Stage options (tnud, roi, descriptor, motion, regressor,
# regressor/kernel) are registered from Python through the `tcp.stages` entry points; `tcp plugins`
# lists them. The other groups and the top level extend their schemas (tcp.core.schema: types and defaults,
# stored as schema/...); tcp checks every value before any data is touched. Values are the thesis's
# defaults (SPEC.md). The top-level options, with their defaults (tcp.core.schema.TrainConfig):
#   seed: 0                   seed of the split (and of anything else seeded)
#   min_class_samples: 10     a TNUD class with fewer training samples falls back to the pooled GP (SPEC §7)
#   cache_fits: true          reuse fitted regressors from <cache>/fits for the same config and training set
#   fit_cache_dir: null       where the fits are kept (null: <cache>/fits; $TCP_CACHE_DIR moves <cache>)
#   report_cd_gates: [0.35, 0.4, 0.45, 0.5]   CD gates of TNUD's precision/recall against the simulator's truth
#   workers: null             worker processes for the per-frame image stages (null: all cores this process may use)
#   progress: true            progress bars
#   intervals: {block_length: 10.0, replicates: 2000, level: 0.95, seed: ${seed}}   the block bootstrap of
#                             every metric's interval: 10 m blocks of travelled distance, resampled within each run
#   prepare: null             tcp prepare's options (shard, shards; conf/prepare/default.yaml): not read by train
defaults:
  - /schema/train@_here_
  - data: sim_default
  - robot: pioneer3at
  - pairing: default
  - features: default
  - tnud: contrast_distance
  - roi: wheel_tracks
  - descriptor: sfta
  - motion: amplitude
  - regressor: exact_gp
  - regressor/kernel: rbf
  - split: random
  - tracking: sqlite
  - hydra: default
  - experiment: null
  - sweep: null
  - search: null
  - debug: null
  - _self_
