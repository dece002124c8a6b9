# @package _global_
# Quick look: the small simulated data set, no progress bars.
defaults:
  - override /data: sim_small
progress: false
