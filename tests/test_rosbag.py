"""ROS bags without ROS (issue 3 B): a simulated run written as a ROS 2 bag reads back as the folder's run
log and gives the same samples; a missing topic or a truncated bag is a clear InputError."""

import dataclasses

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tcp import G, plugins
from tcp.cli import conf_dir
from tcp.data.dataset import process_run
from tcp.data.rosbag import DEFAULT_TOPICS, SIDE_FILE, read_rosbag, write_rosbag2
from tcp.data.runlog import read_runlog
from tcp.errors import InputError
from tcp.experiment import build_stages
from tcp.sim import sim_small_config, simulate_run


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("rosbag")
    run_path = simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=6), 0, d / "runs")
    folder = read_runlog(run_path)
    bag_path = write_rosbag2(folder, d / "bag")
    return {"dir": d, "folder": folder, "bag": bag_path, "cfg": {"cache_dir": str(d / "cache")}}


def test_round_trip_equals_folder(bag):
    f = bag["folder"]
    b = read_rosbag(bag["bag"], bag["cfg"])
    assert b.name == f.name
    np.testing.assert_array_equal(b.frame_id, f.frame_id)
    np.testing.assert_allclose(b.frame_t, f.frame_t, rtol=0, atol=1e-9)
    for i in range(f.frame_id.size):
        assert b.image_path(i).read_bytes() == f.image_path(i).read_bytes()
        np.testing.assert_array_equal(b.load_image(i), f.load_image(i))
    np.testing.assert_allclose(b.imu_t, f.imu_t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.imu_az, f.imu_az, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.odom_t, f.odom_t, rtol=0, atol=1e-9)
    s_b = np.interp(f.frame_t, b.odom_t, b.odom_s)
    s_f = np.interp(f.frame_t, f.odom_t, f.odom_s)
    np.testing.assert_allclose(s_b, s_f, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.odom_z, f.odom_z, atol=1e-9)
    np.testing.assert_allclose(b.odom_x, f.odom_x, atol=1e-9)
    np.testing.assert_allclose(b.odom_heading, f.odom_heading, atol=1e-9)
    for a in ("K", "R", "C"):
        np.testing.assert_allclose(getattr(b.calibration, a), getattr(f.calibration, a), rtol=0, atol=1e-12)
    assert (b.calibration.width, b.calibration.height) == (f.calibration.width, f.calibration.height)
    assert b.robot == f.robot
    # a second read reuses the extracted frames
    assert read_rosbag(bag["bag"], bag["cfg"]).root == b.root


def test_bag_is_rep103(bag):
    """What is in the bag is REP-103: IMU z up in m/s^2, odometry x forward, y left, yaw to the left."""
    from rosbags.highlevel import AnyReader

    f = bag["folder"]
    with AnyReader([bag["bag"]]) as r:
        assert {c.topic for c in r.connections} == set(DEFAULT_TOPICS.values())
        imu = [c for c in r.connections if c.topic == DEFAULT_TOPICS["imu"]]
        _, _, raw = next(r.messages(connections=imu))
        m = r.deserialize(raw, imu[0].msgtype)
        assert m.linear_acceleration.z == pytest.approx(f.imu_az[0] * G)
        odom = [c for c in r.connections if c.topic == DEFAULT_TOPICS["odom"]]
        last = None
        for c, _, raw in r.messages(connections=odom):
            last = r.deserialize(raw, c.msgtype)
    assert last.pose.pose.position.x == pytest.approx(f.odom_z[-1])
    assert last.pose.pose.position.y == pytest.approx(-f.odom_x[-1])
    side = yaml.safe_load((bag["bag"] / SIDE_FILE).read_text())
    np.testing.assert_allclose(side["camera"]["R"], f.calibration.R)


def test_samples_equal_folder(bag):
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    pairing = OmegaConf.to_container(cfg.pairing)
    a = process_run(bag["folder"], stages, pairing, workers=1, progress=False)
    b = process_run(read_rosbag(bag["bag"], bag["cfg"]), stages, pairing, workers=1, progress=False)
    assert a["y"].size > 0
    np.testing.assert_array_equal(b["frame_id"], a["frame_id"])
    np.testing.assert_array_equal(b["X"], a["X"])
    # y from az round-tripped through m/s^2 (az * G / G): equal up to float rounding
    np.testing.assert_allclose(b["y"], a["y"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["s"], a["s"], atol=1e-6)
    assert b["skipped"] == a["skipped"]


def test_missing_topic_lists_existing(bag):
    cfg = {**bag["cfg"], "topics": {"imu": "/imu/raw"}}
    with pytest.raises(InputError) as e:
        read_rosbag(bag["bag"], cfg)
    msg = str(e.value)
    assert "/imu/raw" in msg and str(bag["bag"]) in msg
    for t in DEFAULT_TOPICS.values():
        assert t in msg


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_bag(bag, storage, tmp_path):
    out = write_rosbag2(bag["folder"], tmp_path / f"bag_{storage}", storage=storage)
    data_file = next(p for p in out.iterdir() if p.suffix in (".db3", ".mcap"))
    raw = data_file.read_bytes()
    data_file.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="truncated or corrupt") as e:
        read_rosbag(out, {"cache_dir": str(tmp_path / "cache")})
    assert str(out) in str(e.value)


def test_missing_bag_and_no_extrinsics(bag, tmp_path):
    with pytest.raises(InputError, match="bag not found"):
        read_rosbag(tmp_path / "nope")
    with pytest.raises(InputError, match="extrinsics"):
        read_rosbag(bag["bag"], {**bag["cfg"], "side_file": str(tmp_path / "none.yaml")})
    # extrinsics given in config instead of the side file
    f = bag["folder"]
    r = read_rosbag(bag["bag"], {**bag["cfg"], "side_file": str(tmp_path / "none.yaml"),
                                 "camera": {"R": f.calibration.R.tolist(), "C": f.calibration.C.tolist()}})
    np.testing.assert_allclose(r.calibration.R, f.calibration.R)


def _rewrite(bag, tmp_path, name, edit):
    """The folder run with ``edit(run)`` applied, written as a bag."""
    run = dataclasses.replace(bag["folder"])
    edit(run)
    return write_rosbag2(run, tmp_path / name)


def test_nan_and_duplicate_stamps(bag, tmp_path):
    def nan_imu(r):
        r.imu_az = r.imu_az.copy()
        r.imu_az[5] = np.nan

    def dup_odom(r):
        r.odom_t = r.odom_t.copy()
        r.odom_t[3] = r.odom_t[2]

    p = _rewrite(bag, tmp_path, "nan", nan_imu)
    with pytest.raises(InputError, match=r"/imu/data.*message 5 at t=.*non-finite"):
        read_rosbag(p, {"cache_dir": str(tmp_path / "c")})
    p = _rewrite(bag, tmp_path, "dup", dup_odom)
    with pytest.raises(InputError, match=r"/odom.*message 3 at t=.*duplicate"):
        read_rosbag(p, {"cache_dir": str(tmp_path / "c")})


def test_ros1_bag_reads_the_same(bag, tmp_path):
    """A ROS 1 bag (converted from the ROS 2 one with rosbags.convert) reads back as the same run log."""
    import shutil

    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    dst = tmp_path / "ros1" / "run.bag"
    dst.parent.mkdir()
    convert([bag["bag"]], dst, "", 0, None, "file", get_typestore(Stores.ROS2_HUMBLE), get_typestore(Stores.ROS1_NOETIC), [], [], [], [])
    shutil.copy(bag["bag"] / SIDE_FILE, dst.parent)  # the side file sits next to a ROS 1 .bag file
    f = bag["folder"]
    r = read_rosbag(dst, {"cache_dir": str(tmp_path / "cache")})
    np.testing.assert_allclose(r.frame_t, f.frame_t, atol=1e-9)
    np.testing.assert_allclose(r.imu_az, f.imu_az, atol=1e-6)
    np.testing.assert_allclose(r.odom_s, f.odom_s, atol=1e-6)
    np.testing.assert_allclose(r.calibration.K, f.calibration.K)
    assert r.image_path(0).read_bytes() == f.image_path(0).read_bytes()
