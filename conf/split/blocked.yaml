# Contiguous blocks of travelled distance held out.
kind: blocked
test_fraction: 0.1
block_length: 10.0
seed: ${seed}
