# The thesis protocol: a seeded random 90/10 split of frames.
kind: random
test_fraction: 0.1
seed: ${seed}
