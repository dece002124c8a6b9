# A small simulated data set for quick runs and the tests.
source: sim
preset: small
sim: {}
