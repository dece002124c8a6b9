"""Simulated robot runs (SPEC §9): terrain world, camera rendering, body dynamics, written as run logs.

``simulate_dataset(cfg, out_root)`` writes ``run_000``, ``run_001``, ... run-log folders (the format
:func:`tcp.data.runlog.read_runlog` reads) with a ``truth/`` folder each (:mod:`tcp.sim.truth`).
"""

SIM_VERSION = "3"
"""Bump when the simulator's output for a given config changes: it keys the simulated-data cache."""

from tcp.sim.config import SimConfig, sim_small_config
from tcp.sim.simulate import simulate_dataset, simulate_run
from tcp.sim.truth import Truth, read_truth, roi_ground_truth

__all__ = ["SIM_VERSION", "SimConfig", "sim_small_config", "simulate_run", "simulate_dataset", "Truth", "read_truth",
           "roi_ground_truth"]
