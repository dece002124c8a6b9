# The default experiment: composition only. Stage options (tnud, roi, descriptor, motion, regressor,
# regressor/kernel) are registered from Python through the `tcp.stages` entry points; `tcp plugins`
# lists them. Values here are the thesis's defaults (SPEC.md).
defaults:
  - data: sim_default
  - robot: pioneer3at
  - pairing: default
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
  - debug: null
  - _self_

seed: 0
# a TNUD class with fewer training samples than this falls back to the pooled GP (SPEC §7)
min_class_samples: 10
# reuse fitted regressors from <cache>/fits when the same config meets the same training set again
# (the pooled GP at every CD gate of a sweep; a rerun): the fit is deterministic, so results are unchanged
cache_fits: true
# where the fits are kept (null: <cache>/fits, the user's cache, $TCP_CACHE_DIR overrides)
fit_cache_dir: null
# CD gates for which TNUD's precision/recall against the simulator's ground truth is reported
report_cd_gates: [0.35, 0.4, 0.45, 0.5]
# worker processes for the per-frame image stages (null: all cores this process may use)
workers: null
progress: true
