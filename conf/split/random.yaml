# The thesis protocol, a seeded random 90/10 split of frames (tcp.core.schema.RandomSplitConfig):
#   test_fraction: null (0.1; 0 < f < 1), seed: ${seed}
#   folds: 1 (k > 1: k-fold cross-validation over frames; test_fraction must then stay null)
#   repeats: 1 (the split or the k folds again with new seeds), validation_folds: 0 (or >= 2: inner folds
#   inside each training set, on which `tcp compare` selects settings)
defaults:
  - /schema/split/random@_here_
