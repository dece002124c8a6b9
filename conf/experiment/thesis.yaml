# @package _global_
# The thesis's own settings (Bekhti, ch. 4): CD_gate 0.5, pyramid resized in RGB before the CIELAB
# conversion, the robot-origin pairing window of eq. 3.17, SFTA with 8 thresholds (16 features),
# isotropic squared-exponential GP, seeded random 90/10 split of frames.
defaults:
  - override /tnud: contrast_distance
  - override /descriptor: sfta
  - override /regressor/kernel: rbf
  - override /split: random

tnud:
  cd_gate: 0.5
  pyramid_space: rgb
pairing:
  window: origin
descriptor:
  n_thresholds: 8
  variant: thesis
split:
  test_fraction: 0.1
