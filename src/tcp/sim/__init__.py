"""Simulated robot runs (SPEC §9): terrain world, camera rendering, body dynamics, written as run logs.

``simulate_dataset(cfg, out_root)`` writes ``run_000``, ``run_001``, ... run-log folders (the format
:func:`tcp.data.runlog.read_runlog` reads) with a ``truth/`` folder each (:mod:`tcp.data.truth`).

The simulator sits above the data layer: it writes run logs through :mod:`tcp.data.runlog` and registers
itself as the data source ``sim`` (:mod:`tcp.sim.source`, entry point group ``tcp.data_sources``); the
data layer never imports it.
"""

from tcp.sim.config import SIM_VERSION, SimConfig, sim_small_config, sim_speed_config
from tcp.sim.simulate import simulate_dataset, simulate_run

__all__ = ["SIM_VERSION", "SimConfig", "sim_small_config", "sim_speed_config", "simulate_run", "simulate_dataset"]
