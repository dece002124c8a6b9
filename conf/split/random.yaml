# The thesis protocol, a seeded random 90/10 split of frames (tcp.schema.RandomSplitConfig):
#   test_fraction: 0.1 (0 < f < 1), seed: ${seed}
defaults:
  - /schema/split/random@_here_
