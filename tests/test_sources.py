"""Data sources: the simulator cache is keyed by the simulator config and the robot geometry."""

import dataclasses

import pytest

from tcp.data.runlog import read_runlog
from tcp.data.sources import resolve_runs, sim_cache_key, sim_config
from tcp.errors import ConfigError
from tcp.geometry import RobotGeometry


def test_cache_key_follows_sim_config_and_robot():
    cfg = sim_config({"preset": "small"})
    assert sim_cache_key(cfg) == sim_cache_key(dataclasses.replace(cfg))
    assert sim_cache_key(cfg) != sim_cache_key(dataclasses.replace(cfg, seed=1))
    assert sim_cache_key(cfg) != sim_cache_key(cfg, RobotGeometry(wheelbase=0.30))
    assert sim_cache_key(cfg) == sim_cache_key(cfg, RobotGeometry())


def test_sim_config_typo_lists_the_fields():
    with pytest.raises(ConfigError, match=r"data.sim has unknown field\(s\) \['sede'\]; SimConfig fields are"):
        sim_config({"preset": "small", "sim": {"sede": 1}})


@pytest.mark.slow
def test_robot_group_reaches_the_simulated_logs():
    robot = {"wheel_radius": 0.105, "track_inner_half": 0.15, "wheel_width": 0.10, "wheelbase": 0.30}
    runs = resolve_runs({"source": "sim", "preset": "small", "sim": {"frames_per_run": 3}}, robot, progress=False)
    assert read_runlog(runs[0]).robot == RobotGeometry(**robot)
