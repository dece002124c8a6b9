# The embedded default data: a thesis-scale simulated robot run set (SPEC §9), simulated once and cached
# under the user's cache directory (override with $TCP_CACHE_DIR), keyed by the simulator config.
source: sim
preset: default
# overrides of tcp.sim.SimConfig fields, added with a plus on the command line: +data.sim.seed=3
sim: {}
