# A band of window speeds held out (tcp.core.schema.BySpeedSplitConfig; frames by their mean window speed, m/s):
#   lo: 0.3, hi: 0.4 (the band [lo, hi], 0 <= lo < hi), buffer: 0.02 (frames within it of the band are in
#   neither set). A band above every training speed tests extrapolation, one inside them interpolation.
#   One split: no folds, repeats or seed.
defaults:
  - /schema/split/by_speed@_here_
