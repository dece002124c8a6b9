"""Data sources: the simulator cache is keyed by the simulator config and the robot geometry."""

import dataclasses

import numpy as np
import pytest

from tcp.data.runlog import read_runlog
from tcp.data.sources import resolve_runs
from tcp.core.errors import ConfigError
from tcp.robot.geometry import RobotGeometry
from tcp.sim.source import sim_cache_key, sim_config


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


# ---- data.bag: how the bags among data.paths are read (issue 3 B) ---------------------------------------
@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory):
    from tcp.data.rosbag.writer import write_rosbag
    from tcp.sim import sim_small_config, simulate_run

    d = tmp_path_factory.mktemp("bags")
    run = read_runlog(simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=3), 0, d / "logs"))
    write_rosbag(run, d / "bags" / "run_000")
    write_rosbag(run, d / "bags" / "run_001", format="rosbag1")
    return d / "bags"


def compose_data(overrides):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=folder", *overrides])
    return OmegaConf.to_container(cfg.data, resolve=True)


def test_data_bag_override_reaches_read_rosbag(bag_dir, monkeypatch):
    import tcp.data.rosbag.reader as rosbag
    from tcp.data.sources import fingerprint_runs, read_run

    seen = []
    real = rosbag.read_rosbag
    monkeypatch.setattr(rosbag, "read_rosbag", lambda path, config=None: seen.append(config) or real(path, config))

    data = compose_data([f"data.paths=[{bag_dir}]"])
    runs = resolve_runs(data)
    assert [p.name for p in runs] == ["run_000", "run_001.bag"]
    upright = [read_run(p) for p in runs]
    fp = fingerprint_runs(runs)
    assert seen[0]["imu_axis"] == "z" and seen[0]["max_imu_gap"] == 0.05  # ${pairing.max_imu_gap}

    data = compose_data(
        [
            f"data.paths=[{bag_dir}]",
            "data.bag.imu_axis=x",
            "data.bag.topics.imu=/imu/data",
            "data.bag.camera_time_offset=0.5",
        ]
    )
    runs = resolve_runs(data)
    for p, up in zip(runs, upright):
        r = read_run(p)  # as build_samples and the figures read it: by path only
        assert seen[-1]["imu_axis"] == "x" and seen[-1]["topics"]["imu"] == "/imu/data"
        assert np.all(r.imu_az == 0.0) and abs(np.mean(up.imu_az) - 1.0) < 0.1
        np.testing.assert_allclose(r.frame_t, up.frame_t + 0.5, atol=1e-9)
        assert read_run(p, bag={"imu_axis": "z"}).imu_az.tolist() == up.imu_az.tolist()  # explicit options win
    assert fingerprint_runs(runs) != fp  # the feature cache follows the reading options


def test_data_bag_typo_is_a_config_error(bag_dir):
    with pytest.raises(ConfigError, match=r"data.bag: unknown field\(s\) \['imu_axes'\]"):
        resolve_runs({"source": "folder", "paths": [str(bag_dir)], "bag": {"imu_axes": "x"}})
    with pytest.raises(ConfigError, match=r"data.bag.imu_gap must be one of \['skip', 'error'\], got 'ignore'"):
        resolve_runs({"source": "folder", "paths": [str(bag_dir)], "bag": {"imu_gap": "ignore"}})


def test_ros1_side_file_is_part_of_the_fingerprint(bag_dir, tmp_path):
    import shutil

    from tcp.data.sources import fingerprint_runs

    for f in ("run_001.bag", "run_001.tcp_extrinsics.yaml"):
        shutil.copy(bag_dir / f, tmp_path / f)
    fp = fingerprint_runs([tmp_path / "run_001.bag"])
    side = tmp_path / "run_001.tcp_extrinsics.yaml"
    side.write_text(side.read_text().replace("wheelbase: 0.27", "wheelbase: 0.3"))
    assert fingerprint_runs([tmp_path / "run_001.bag"]) != fp


# ---- the data-source registry (entry points of group tcp.data_sources) ---------------------------------


class _FakeEP:
    def __init__(self, name, value, loaded, dist="fake-dist"):
        self.name, self.value, self._loaded = name, value, loaded
        self.dist = type("D", (), {"name": dist})()

    def load(self):
        if isinstance(self._loaded, Exception):
            raise self._loaded
        return self._loaded


@pytest.fixture
def fake_sources(monkeypatch):
    from tcp.data import sources

    def install(*eps):
        monkeypatch.setattr(sources, "entry_points", lambda group: list(eps) if group == sources.SOURCE_GROUP else [])
        sources.data_sources.cache_clear()

    yield install
    sources.data_sources.cache_clear()


def test_the_registered_sources_are_folder_and_the_simulator():
    from tcp.data.sources import FOLDER, data_source, data_sources
    from tcp.sim.source import SIM

    assert data_sources() == {"folder": FOLDER, "sim": SIM}
    with pytest.raises(ConfigError, match=r"data.source='simm' is unknown; allowed: \['folder', 'sim'\]"):
        data_source("simm")


def test_a_broken_or_doubled_or_wrong_data_source_is_named(fake_sources):
    from tcp.data.sources import FOLDER, data_sources

    fake_sources(_FakeEP("fleet", "my_pkg.fleet:SOURCE", ImportError("no module my_pkg")))
    with pytest.raises(
        ConfigError,
        match=r"entry point 'fleet = my_pkg.fleet:SOURCE' of distribution 'fake-dist' failed to load: no module my_pkg",
    ):
        data_sources()
    fake_sources(_FakeEP("fleet", "my_pkg.fleet:SOURCE", object()))
    with pytest.raises(ConfigError, match=r"'fleet = my_pkg.fleet:SOURCE' \(fake-dist\) is not a DataSource"):
        data_sources()
    fake_sources(_FakeEP("folder", "a:FOLDER", FOLDER), _FakeEP("folder", "b:FOLDER", FOLDER, dist="other"))
    with pytest.raises(
        ConfigError, match=r"data source 'folder' is provided twice .* 'b:FOLDER' of distribution 'other'"
    ):
        data_sources()
