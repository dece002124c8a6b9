# Contiguous blocks of travelled distance held out (tcp.schema.BlockedSplitConfig):
#   test_fraction: 0.1 (0 < f < 1, of the blocks), block_length: 10.0 (m, > 0), seed: ${seed}
defaults:
  - /schema/split/blocked@_here_
