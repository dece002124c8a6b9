# A speed-varying simulated data set sized like the default (8 runs x 163 frames = 1,304 frames): each
# run's base speed drawn in sim.speed_range [0.1, 0.5] m/s, changed smoothly by up to +-25 % within the run
# (sim.speed_variation) over about 4 m of travel (sim.speed_change_length_m); the drive vibration's std is
# sim.drive_vibration_g at the reference sim.speed (0.2 m/s), proportional to the speed. Simulated once and
# cached like the default, keyed by the simulator config.
source: sim
preset: speed
# overrides of tcp.sim.SimConfig fields, added with a plus on the command line: +data.sim.seed=3
sim: {}
