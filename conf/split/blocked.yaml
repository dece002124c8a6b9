# Contiguous blocks of travelled distance held out (tcp.core.schema.BlockedSplitConfig):
#   test_fraction: null (0.1 of the blocks; 0 < f < 1), block_length: 10.0 (m, > 0), seed: ${seed}
#   buffer_m: 0.0 (m, >= 0: training frames this close to a held-out block are dropped)
#   folds: 1 (k > 1: k folds of blocks; test_fraction must then stay null), repeats: 1, validation_folds: 0
defaults:
  - /schema/split/blocked@_here_
