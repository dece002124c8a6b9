"""ROS bags without ROS (issue 3 B): a simulated run written as a ROS 1 or ROS 2 bag reads back as the folder's
run log and gives the same samples; raw images, wheel joint odometry and lens distortion round-trip; a missing
topic, a truncated bag, bad stamps, NaNs and IMU gaps are clear InputErrors naming the bag, topic and time."""

import dataclasses
import logging

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tcp import G
from tcp.core import plugins
from tcp.cli import conf_dir
from tcp.data.perframe import process_run
from tcp.data.pairing import SKIP_IMU_GAP, pair_frames
from tcp.data.rosbag.decode import wheel_sides
from tcp.data.rosbag.reader import read_rosbag
from tcp.data.rosbag.sidefile import SIDE_FILE, side_file_path
from tcp.data.rosbag.topics import DEFAULT_TOPICS, RAW_IMAGE_TOPIC
from tcp.data.rosbag.writer import WHEEL_JOINTS, write_rosbag, write_rosbag2
from tcp.data.runlog import read_runlog
from tcp.core.errors import ConfigError, InputError
from tcp.experiment import build_stages
from tcp.sim import sim_small_config, simulate_run

pytestmark = pytest.mark.slow  # ROS 1 and ROS 2 bags written from simulated runs and read back whole

FORMATS = [("rosbag2", "sqlite3"), ("rosbag2", "mcap"), ("rosbag1", "sqlite3")]
FORMAT_IDS = ["rosbag2-sqlite3", "rosbag2-mcap", "rosbag1"]
WRITTEN_TOPICS = {k: v for k, v in DEFAULT_TOPICS.items() if k != "joint_states"}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("rosbag")
    run_path = simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=6), 0, d / "runs")
    folder = read_runlog(run_path)
    bag_path = write_rosbag2(folder, d / "bag")
    return {"dir": d, "folder": folder, "bag": bag_path, "cfg": {"cache_dir": str(d / "cache")}}


@pytest.fixture(scope="module")
def stages_and_pairing():
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    return build_stages(cfg), OmegaConf.to_container(cfg.pairing)


def cache(tmp_path):
    return {"cache_dir": str(tmp_path / "cache")}


def assert_same_run(b, f, images=True):
    """A run read from a bag equals the folder's: frames, IMU, odometry, calibration, robot."""
    assert b.name == f.name
    np.testing.assert_array_equal(b.frame_id, f.frame_id)
    np.testing.assert_allclose(b.frame_t, f.frame_t, rtol=0, atol=1e-9)
    if images:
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
    assert not b.calibration.has_distortion
    assert b.robot == f.robot


def test_round_trip_equals_folder(bag):
    b = read_rosbag(bag["bag"], bag["cfg"])
    assert_same_run(b, bag["folder"])
    # a second read reuses the extracted frames
    assert read_rosbag(bag["bag"], bag["cfg"]).root == b.root


def test_frames_stream_to_the_cache_and_a_bad_one_leaves_none(bag, tmp_path, monkeypatch):
    """Image messages are written out as they are read (none kept in memory); side-file frame ids name the
    files; a bag whose 4th image is not an image fails naming it and leaves no frame cache behind; a second
    read writes nothing."""
    import tcp.data.rosbag.reader as rosbag

    kept = {}
    real = rosbag._read_streams

    def spy(*a, **k):
        kept.update(real(*a, **k))
        return kept

    monkeypatch.setattr(rosbag, "_read_streams", spy)
    out = write_rosbag2(bag["folder"], tmp_path / "ids")
    side = yaml.safe_load((out / SIDE_FILE).read_text())
    side["frame_ids"] = [100 + i for i in range(bag["folder"].frame_id.size)]
    (out / SIDE_FILE).write_text(yaml.safe_dump(side))
    b = read_rosbag(out, cache(tmp_path))
    assert kept["image"].msgs == [] and len(kept["image"].ns) == 6 and len(kept["imu"].msgs) > 0
    assert list(b.frame_id) == side["frame_ids"] and [str(f) for f in b.frame_file][0] == "images/000100.jpg"
    for i in range(6):
        assert b.image_path(i).read_bytes() == bag["folder"].image_path(i).read_bytes()
    stamp = b.image_path(5).stat().st_mtime_ns
    assert read_rosbag(out, cache(tmp_path)).image_path(5).stat().st_mtime_ns == stamp  # reused, not rewritten

    def not_an_image(m, ns, prev):
        m.data = np.frombuffer(b"GIF89a" + bytes(100), dtype=np.uint8)

    bad = write_rosbag(bag["folder"], tmp_path / "bad", edit=_edit_nth("image", 3, not_an_image))
    with pytest.raises(InputError, match=r"/camera/image/compressed \(message 3 at t=.* s\): .*neither JPEG nor PNG"):
        read_rosbag(bad, cache(tmp_path))
    roots = [d for d in (tmp_path / "cache" / "bags").iterdir() if not d.name.endswith(".partial")]
    assert len(roots) == 1  # the good bag's only: the bad one left a .partial folder at most


@pytest.mark.parametrize("fmt,storage", FORMATS, ids=FORMAT_IDS)
def test_every_format_round_trips(bag, fmt, storage, tmp_path):
    out = write_rosbag(bag["folder"], tmp_path / "run_000", format=fmt, storage=storage)
    if fmt == "rosbag1":
        assert out == tmp_path / "run_000.bag" and out.is_file()
        assert side_file_path(out) == tmp_path / f"run_000.{SIDE_FILE}" and side_file_path(out).is_file()
    else:
        assert (out / SIDE_FILE).is_file() and any(
            p.suffix == (".db3" if storage == "sqlite3" else ".mcap") for p in out.iterdir()
        )
    b = read_rosbag(out, cache(tmp_path))
    assert_same_run(b, bag["folder"])
    assert b.meta["odometry"] == "odom"


def test_bag_is_rep103(bag):
    """What is in the bag is REP-103: IMU z up in m/s^2, odometry x forward, y left, yaw to the left."""
    from rosbags.highlevel import AnyReader

    f = bag["folder"]
    with AnyReader([bag["bag"]]) as r:
        assert {c.topic for c in r.connections} == set(WRITTEN_TOPICS.values())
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
    assert side["topics"] == WRITTEN_TOPICS


@pytest.mark.parametrize("fmt", ["rosbag2", "rosbag1"])
def test_samples_equal_folder(bag, stages_and_pairing, fmt, tmp_path):
    stages, pairing = stages_and_pairing
    path = bag["bag"] if fmt == "rosbag2" else write_rosbag(bag["folder"], tmp_path / "run", format="rosbag1")
    a = process_run(bag["folder"], stages, pairing, workers=1, progress=False)
    b = process_run(read_rosbag(path, cache(tmp_path)), stages, pairing, workers=1, progress=False)
    assert a["y"].size > 0
    np.testing.assert_array_equal(b["frame_id"], a["frame_id"])
    np.testing.assert_array_equal(b["X"], a["X"])
    # y from az round-tripped through m/s^2 (az * G / G): equal up to float rounding
    np.testing.assert_allclose(b["y"], a["y"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["s"], a["s"], atol=1e-6)
    assert b["skipped"] == a["skipped"]
    # the window speed (odometry): finite and the run log's, from the bag's odometry poses
    assert np.all(np.isfinite(a["speed"])) and np.all(np.isfinite(b["speed"]))
    np.testing.assert_allclose(a["speed"], 0.2, rtol=0.01)  # the simulator drives sim_small at 0.2 m/s
    np.testing.assert_allclose(b["speed"], a["speed"], rtol=1e-5)


def test_missing_topic_lists_existing(bag):
    cfg = {**bag["cfg"], "topics": {"imu": "/imu/raw"}}
    with pytest.raises(InputError) as e:
        read_rosbag(bag["bag"], cfg)
    msg = str(e.value)
    assert "/imu/raw" in msg and str(bag["bag"]) in msg
    for t in WRITTEN_TOPICS.values():
        assert t in msg
    with pytest.raises(InputError, match=r"topic '/joint_states' \(joint_states\) not found"):
        read_rosbag(bag["bag"], {**bag["cfg"], "odometry": "joint_states"})


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_bag(bag, storage, tmp_path):
    out = write_rosbag2(bag["folder"], tmp_path / f"bag_{storage}", storage=storage)
    data_file = next(p for p in out.iterdir() if p.suffix in (".db3", ".mcap"))
    raw = data_file.read_bytes()
    data_file.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="truncated or corrupt") as e:
        read_rosbag(out, cache(tmp_path))
    assert str(out) in str(e.value)


def test_missing_bag_and_no_extrinsics(bag, tmp_path):
    with pytest.raises(InputError, match="bag not found"):
        read_rosbag(tmp_path / "nope")
    with pytest.raises(InputError, match="extrinsics"):
        read_rosbag(bag["bag"], {**bag["cfg"], "side_file": str(tmp_path / "none.yaml")})
    # extrinsics given in config instead of the side file
    f = bag["folder"]
    r = read_rosbag(
        bag["bag"],
        {
            **bag["cfg"],
            "side_file": str(tmp_path / "none.yaml"),
            "camera": {"R": f.calibration.R.tolist(), "C": f.calibration.C.tolist()},
        },
    )
    np.testing.assert_allclose(r.calibration.R, f.calibration.R)


def test_config_is_checked():
    with pytest.raises(ConfigError, match=r"rosbag config: unknown field\(s\) \['imu_axes'\]"):
        read_rosbag("x", {"imu_axes": "x"})
    with pytest.raises(ConfigError, match=r"rosbag config.imu_axis must be one of \['x', 'y', 'z'\], got 'w'"):
        read_rosbag("x", {"imu_axis": "w"})
    with pytest.raises(ConfigError, match=r"imu_sign must be \+1 or -1"):
        read_rosbag("x", {"imu_sign": 2})
    with pytest.raises(ConfigError, match=r"topics must be a mapping with keys among"):
        read_rosbag("x", {"topics": {"lidar": "/scan"}})


def test_imu_axis_sign_and_time_offset(bag):
    f = bag["folder"]
    flipped = read_rosbag(bag["bag"], {**bag["cfg"], "imu_sign": -1, "camera_time_offset": 0.25})
    np.testing.assert_allclose(flipped.imu_az, -f.imu_az, atol=1e-6)
    np.testing.assert_allclose(flipped.frame_t, f.frame_t + 0.25, atol=1e-9)
    np.testing.assert_array_equal(read_rosbag(bag["bag"], {**bag["cfg"], "imu_axis": "x"}).imu_az, 0.0)


# ---- raw sensor_msgs/Image -------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_images_read_back_pixel_for_pixel(bag, encoding, tmp_path):
    import cv2

    f = bag["folder"]
    out = write_rosbag(f, tmp_path / "raw", image_format="raw", image_encoding=encoding)
    assert yaml.safe_load((out / SIDE_FILE).read_text())["topics"]["image"] == RAW_IMAGE_TOPIC
    b = read_rosbag(out, cache(tmp_path))
    assert_same_run(b, f, images=False)
    for i in range(f.frame_id.size):
        want = f.load_image(i)
        if encoding == "mono8":
            want = np.repeat(cv2.cvtColor(want, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
        np.testing.assert_array_equal(b.load_image(i), want)
    with pytest.raises(InputError, match=r"has type sensor_msgs/msg/Image, expected sensor_msgs/msg/CompressedImage"):
        read_rosbag(out, {**cache(tmp_path), "image_type": "CompressedImage"})


def test_raw_ros1_and_unsupported_encoding(bag, tmp_path):
    f = bag["folder"]
    b = read_rosbag(write_rosbag(f, tmp_path / "raw1", format="rosbag1", image_format="raw"), cache(tmp_path))
    np.testing.assert_array_equal(b.load_image(1), f.load_image(1))

    def to_16bit(msgs):
        for _, key, _, m in msgs:
            if key == "image":
                m.encoding = "16UC1"

    out = write_rosbag(f, tmp_path / "raw16", image_format="raw", edit=to_16bit)
    with pytest.raises(
        InputError,
        match=rf"{out} topic {RAW_IMAGE_TOPIC} \(message 0 at t=.* s\): Image encoding '16UC1' not supported \(expected one of rgb8, bgr8, mono8\)",
    ):
        read_rosbag(out, cache(tmp_path))


# ---- wheel joint odometry ----------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["rosbag2", "rosbag1"])
def test_joint_state_odometry_gives_the_same_samples(bag, stages_and_pairing, fmt, tmp_path):
    f = bag["folder"]
    out = write_rosbag(f, tmp_path / "js", format=fmt, odometry="joint_states")
    b = read_rosbag(out, cache(tmp_path))
    assert b.meta["odometry"] == "joint_states" and b.meta["topics"]["joint_states"] == DEFAULT_TOPICS["joint_states"]
    # path distance from mean(wheel velocity) * radius, integrated: equal within the integration error
    s_b, s_f = np.interp(b.odom_t, b.odom_t, b.odom_s), np.interp(b.odom_t, f.odom_t, f.odom_s)
    assert s_f[-1] > 2.0 and np.abs(s_b - s_f).max() < 1e-3, np.abs(s_b - s_f).max()
    np.testing.assert_allclose(
        np.interp(f.frame_t, b.odom_t, b.odom_s), np.interp(f.frame_t, f.odom_t, f.odom_s), atol=1e-4
    )
    # left and right wheels (joint names) give the yaw rate: the heading and the lateral drift come back
    assert b.meta["heading"] == "left and right wheel velocities"
    h_f = np.interp(b.odom_t, f.odom_t, f.odom_heading)
    assert np.abs(h_f).max() > 1e-3  # the simulated run does turn a little (odometry drift)
    np.testing.assert_allclose(b.odom_heading, h_f, atol=0.01 * np.abs(h_f).max())  # to 1% of its range
    np.testing.assert_allclose(b.odom_x, np.interp(b.odom_t, f.odom_t, f.odom_x), atol=1e-3)
    stages, pairing = stages_and_pairing
    a = process_run(f, stages, pairing, workers=1, progress=False)
    c = process_run(b, stages, pairing, workers=1, progress=False)
    assert a["y"].size > 0 and c["skipped"] == a["skipped"]
    np.testing.assert_array_equal(c["frame_id"], a["frame_id"])
    np.testing.assert_array_equal(c["X"], a["X"])
    np.testing.assert_allclose(c["s"], a["s"], atol=1e-4)
    np.testing.assert_allclose(c["y"], a["y"], rtol=0.02)
    # the window speed from the integrated joint velocities: the path distance's 1e-4 m over a 0.52 m window
    assert np.all(np.isfinite(c["speed"]))
    np.testing.assert_allclose(c["speed"], a["speed"], rtol=1e-3)


def test_wheel_joint_selection_and_signs(bag, tmp_path):
    f = bag["folder"]
    out = write_rosbag(f, tmp_path / "js", odometry="joint_states")
    ref = read_rosbag(out, cache(tmp_path))
    left = read_rosbag(out, {**cache(tmp_path), "wheel_joints": list(WHEEL_JOINTS[:2])})
    assert left.odom_s[-1] == pytest.approx(ref.odom_s[-1], rel=0.05)  # nearly straight: one side is enough
    assert left.meta["heading"].startswith("none") and not left.odom_heading.any()  # one side: no yaw rate
    assert wheel_sides(["wheel_1", "front_left"]) is None and wheel_sides(["l_left", "r_right"]) == ([0], [1])
    reversed_all = read_rosbag(out, {**cache(tmp_path), "wheel_joints": {j: -1 for j in WHEEL_JOINTS}})
    np.testing.assert_allclose(reversed_all.odom_z, -ref.odom_z, atol=1e-12)
    with pytest.raises(InputError, match=r"topic /joint_states: message 0 at t=.*wheel joint\(s\) \['caster'\] not in"):
        read_rosbag(out, {**cache(tmp_path), "wheel_joints": ["caster"]})


# ---- lens distortion -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "fmt,dist",
    [
        ("rosbag2", [-0.12, 0.05, 0.0008, -0.0006, -0.01]),
        ("rosbag1", [-0.12, 0.05, 0.0008, -0.0006, -0.01]),
        ("rosbag2", [-0.3, 0.1, 0.001, 0.0, 0.02, 0.05, -0.01, 0.003]),
    ],
    ids=["plumb_bob", "plumb_bob-rosbag1", "rational_polynomial"],
)
def test_camera_info_distortion_round_trips(bag, fmt, dist, tmp_path):
    from rosbags.highlevel import AnyReader

    f = bag["folder"]
    run = dataclasses.replace(f, calibration=dataclasses.replace(f.calibration, distortion=np.array(dist)))
    out = write_rosbag(run, tmp_path / "dist", format=fmt)
    with AnyReader([out]) as r:
        conn = [c for c in r.connections if c.topic == DEFAULT_TOPICS["camera_info"]]
        info = r.deserialize(next(r.messages(connections=conn))[2], conn[0].msgtype)
    assert info.distortion_model == ("plumb_bob" if len(dist) == 5 else "rational_polynomial")
    np.testing.assert_array_equal(info.d if fmt == "rosbag2" else info.D, dist)
    b = read_rosbag(out, cache(tmp_path))
    np.testing.assert_array_equal(b.calibration.distortion, dist)


def test_unsupported_distortion_model_and_changing_calibration(bag, tmp_path):
    def fisheye(msgs):
        for _, key, _, m in msgs:
            if key == "camera_info":
                m.distortion_model, m.d = "equidistant", np.array([0.1, 0.01, 0.0, 0.0])

    out = write_rosbag(bag["folder"], tmp_path / "fisheye", edit=fisheye)
    with pytest.raises(
        InputError, match=rf"{out} topic /camera/camera_info: distortion_model 'equidistant' is not supported"
    ):
        read_rosbag(out, cache(tmp_path))

    def zoom(msgs):
        infos = [m for _, key, _, m in msgs if key == "camera_info"]
        infos[3].k = infos[3].k * 1.01

    out = write_rosbag(bag["folder"], tmp_path / "zoom", edit=zoom)
    with pytest.raises(
        InputError, match=r"/camera/camera_info: message 3 at t=.* s: the calibration .* differs from the first"
    ):
        read_rosbag(out, cache(tmp_path))


# ---- stamps, NaNs and IMU gaps -----------------------------------------------------------------------
def _stamp(m, ns):
    m.header.stamp.sec, m.header.stamp.nanosec = int(ns // 1_000_000_000), int(ns % 1_000_000_000)


def _edit_nth(key, n, change):
    """An ``edit`` hook that applies ``change(message, receive_ns, previous message)`` to the n-th message of ``key``."""

    def edit(msgs):
        of_key = [(ns, m) for ns, k, _, m in msgs if k == key]
        change(of_key[n][1], of_key[n][0], of_key[n - 1])

    return edit


def _nan_imu(m, ns, prev):
    m.linear_acceleration.z = float("nan")


def _nan_pose(m, ns, prev):
    m.pose.pose.position.y = float("nan")


def _nan_wheel(m, ns, prev):
    m.velocity[2] = float("nan")


def _duplicate(m, ns, prev):
    _stamp(m, prev[0])


def _unsorted(m, ns, prev):
    _stamp(m, prev[0] - 1000)


BAD_STAMPS = [
    ("imu", 5, _nan_imu, {}, r"/imu/data: message 5 at t=.* s: non-finite linear_acceleration.z"),
    ("odom", 4, _nan_pose, {}, r"/odom: message 4 at t=.* s: non-finite pose"),
    (
        "joint_states",
        4,
        _nan_wheel,
        {"odometry": "joint_states"},
        r"/joint_states: message 4 at t=.* s: non-finite velocity of joint\(s\)",
    ),
    ("odom", 3, _duplicate, {}, r"/odom: message 3 at t=.* s: duplicate header stamp"),
    ("image", 2, _duplicate, {}, r"/camera/image/compressed: message 2 at t=.* s: duplicate header stamp"),
    ("imu", 7, _unsorted, {}, r"/imu/data: message 7 at t=.* s: unsorted header stamp \(previous .* s"),
    (
        "joint_states",
        3,
        _unsorted,
        {"odometry": "joint_states"},
        r"/joint_states: message 3 at t=.* s: unsorted header stamp",
    ),
]


@pytest.mark.parametrize(
    "key,n,change,options,error",
    BAD_STAMPS,
    ids=["nan-imu", "nan-odom", "nan-wheel", "dup-odom", "dup-image", "unsorted-imu", "unsorted-joints"],
)
def test_bad_messages_name_bag_topic_and_time(bag, tmp_path, key, n, change, options, error):
    out = write_rosbag(bag["folder"], tmp_path / "bad", edit=_edit_nth(key, n, change), **options)
    with pytest.raises(InputError, match=error) as e:
        read_rosbag(out, cache(tmp_path))
    assert str(e.value).startswith(f"{out} topic ")


def test_nan_and_duplicate_stamps_from_the_run(bag, tmp_path):
    """The run log's own bad values reach the bag as they are and are refused on reading."""

    def nan_imu(r):
        r.imu_az = r.imu_az.copy()
        r.imu_az[5] = np.nan

    def dup_odom(r):
        r.odom_t = r.odom_t.copy()
        r.odom_t[3] = r.odom_t[2]

    for name, edit, error in (
        ("nan", nan_imu, r"/imu/data.*message 5 at t=.*non-finite"),
        ("dup", dup_odom, r"/odom.*message 3 at t=.*duplicate"),
    ):
        run = dataclasses.replace(bag["folder"])
        edit(run)
        with pytest.raises(InputError, match=error):
            read_rosbag(write_rosbag2(run, tmp_path / name), cache(tmp_path))


@pytest.fixture(scope="module")
def gap_bag(bag):
    """The run with 0.3 s of IMU samples removed inside frame 1's motion window."""
    f = bag["folder"]
    t0 = f.frame_t[1] + 2.0
    keep = (f.imu_t < t0) | (f.imu_t > t0 + 0.3)
    run = dataclasses.replace(f, imu_t=f.imu_t[keep], imu_az=f.imu_az[keep])
    return {"path": write_rosbag2(run, bag["dir"] / "gap"), "t0": t0, "before": f.imu_t[f.imu_t < t0][-1]}


def test_imu_gap_is_an_error_naming_bag_topic_and_time(bag, gap_bag):
    with pytest.raises(InputError, match=r"IMU gap of 0\.3.* s from t=(\d+\.\d+) s .* exceeds max_imu_gap=0.05 s") as e:
        read_rosbag(gap_bag["path"], {**bag["cfg"], "max_imu_gap": 0.05, "imu_gap": "error"})
    assert str(e.value).startswith(f"{gap_bag['path']} topic /imu/data: ")
    assert f"t={gap_bag['before']:.6f} s" in str(e.value)


def test_imu_gap_is_logged_and_its_frame_skipped(bag, gap_bag, caplog):
    with caplog.at_level(logging.WARNING, logger="tcp.data.rosbag"):
        r = read_rosbag(gap_bag["path"], {**bag["cfg"], "max_imu_gap": 0.05})
    assert (
        f"{gap_bag['path']} topic /imu/data: IMU gap of 0.3" in caplog.text
        and f"t={gap_bag['before']:.6f} s" in caplog.text
    )
    assert len(r.meta["imu_gaps"]) == 1 and r.meta["imu_gaps"][0][0] == pytest.approx(gap_bag["before"], abs=1e-6)
    assert read_rosbag(bag["bag"], {**bag["cfg"], "max_imu_gap": 0.05}).meta["imu_gaps"] == []

    def reasons(run):
        return pair_frames(
            run.frame_t, run.imu_t, run.odom_t, run.odom_s, 0.439, 0.689, run.robot.wheelbase, max_imu_gap=0.05
        ).reason

    ok, gap = reasons(bag["folder"]), reasons(r)
    assert ok[1] == "" and gap[1] == SKIP_IMU_GAP
    assert list(np.delete(gap, 1)) == list(np.delete(ok, 1))


def test_ros1_bag_converted_by_rosbags_reads_the_same(bag, tmp_path):
    """A ROS 1 bag from rosbags.convert (not our writer) reads back as the same run log."""
    import shutil

    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    dst = tmp_path / "ros1" / "run.bag"
    dst.parent.mkdir()
    convert(
        [bag["bag"]],
        dst,
        "",
        0,
        None,
        "file",
        get_typestore(Stores.ROS2_HUMBLE),
        get_typestore(Stores.ROS1_NOETIC),
        [],
        [],
        [],
        [],
    )
    shutil.copy(bag["bag"] / SIDE_FILE, dst.parent)  # a plain tcp_extrinsics.yaml beside the .bag file
    f = bag["folder"]
    r = read_rosbag(dst, cache(tmp_path))
    np.testing.assert_allclose(r.frame_t, f.frame_t, atol=1e-9)
    np.testing.assert_allclose(r.imu_az, f.imu_az, atol=1e-6)
    np.testing.assert_allclose(r.odom_s, f.odom_s, atol=1e-6)
    np.testing.assert_allclose(r.calibration.K, f.calibration.K)
    assert r.image_path(0).read_bytes() == f.image_path(0).read_bytes()


def test_simulate_rosbag1_cli(tmp_path, capsys):
    from tcp.cli import main
    from tcp.data.sources import folder_runs

    assert (
        main(["simulate", "--out", str(tmp_path / "bags"), "--runs", "1", "--frames", "3", "--format", "rosbag1"]) == 0
    )
    assert "ROS 1 bag" in capsys.readouterr().out
    bag_file = tmp_path / "bags" / "run_000.bag"
    assert folder_runs([tmp_path / "bags"]) == [bag_file]
    r = read_rosbag(bag_file, cache(tmp_path))
    assert r.frame_id.size == 3 and r.name == "run_000"


@pytest.mark.parametrize(
    "frame_ids",
    [[0, 1, 2], list(range(7)), [0, 0, 1, 2, 3, 4], [0, 1, 2, 3, 4, "five"], "0 1 2 3 4 5"],
    ids=["short", "long", "duplicate", "not-int", "not-list"],
)
def test_side_file_frame_ids_must_match_the_frames(bag, tmp_path, frame_ids):
    """``frame_ids`` in the side file names each image message: a list of the wrong length, with a duplicate, a
    non-integer or not a list at all is an InputError naming the side file and the field, not 0..n-1."""
    out = write_rosbag2(bag["folder"], tmp_path / "ids")
    side = yaml.safe_load((out / SIDE_FILE).read_text())
    side["frame_ids"] = frame_ids
    (out / SIDE_FILE).write_text(yaml.safe_dump(side))
    with pytest.raises(InputError, match=rf"{SIDE_FILE}: field 'frame_ids'"):
        read_rosbag(out, cache(tmp_path))


# ---- issue 12 review: writes that replace only a tcp bag, reads that leave no lock behind ----------------


def _listing(root):
    """Every path under ``root`` (relative) with its bytes for files: a snapshot to compare."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _refuse(msgs):
    raise RuntimeError("writing failed half-way")


@pytest.mark.parametrize("fmt", ["rosbag2", "rosbag1"])
def test_overwrite_replaces_only_a_tcp_bag_and_only_once_the_new_one_is_complete(bag, tmp_path, fmt):
    out = tmp_path / "out"
    target = out / ("run" if fmt == "rosbag2" else "run.bag")
    out.mkdir()
    if fmt == "rosbag2":  # the user's own folder (even one that looks like a bag: metadata.yaml, no tcp side file)
        target.mkdir()
        (target / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
        (target / "mine.txt").write_text("mine")
    else:
        target.write_text("mine")
    before = _listing(out)
    with pytest.raises(InputError, match=rf"{target}: exists and is not a bag written by tcp"):
        write_rosbag(bag["folder"], target, format=fmt, overwrite=True)
    assert _listing(out) == before
    # a tcp bag is replaced, by a complete one, with nothing left beside it
    (target.unlink() if fmt == "rosbag1" else __import__("shutil").rmtree(target))
    first = write_rosbag(bag["folder"], target, format=fmt, time_base_ns=5)
    written = _listing(out)
    with pytest.raises(RuntimeError, match="half-way"):  # a write that fails leaves the old bag as it was
        write_rosbag(bag["folder"], target, format=fmt, overwrite=True, time_base_ns=7, edit=_refuse)
    assert _listing(out) == written
    again = write_rosbag(bag["folder"], target, format=fmt, overwrite=True, time_base_ns=7)
    assert again == first
    assert yaml.safe_load(side_file_path(again).read_text())["time_base_ns"] == 7
    names = sorted(p.name for p in out.iterdir())
    assert names == (["run"] if fmt == "rosbag2" else ["run.bag", f"run.{SIDE_FILE}"])
    assert_same_run(read_rosbag(again, cache(tmp_path)), bag["folder"])


def _frame_cache_left(tmp_path):
    """What a read left in the frame cache under ``cache(tmp_path)`` besides the ``bags`` folder itself."""
    root = tmp_path / "cache"
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p != root / "bags") if root.exists() else []


def test_a_read_that_fails_leaves_no_lock_or_private_folder_in_the_frame_cache(bag, tmp_path):
    import gc

    out = write_rosbag2(bag["folder"], tmp_path / "ids")
    side = yaml.safe_load((out / SIDE_FILE).read_text())
    side["frame_ids"] = [0, 1, 2]
    (out / SIDE_FILE).write_text(yaml.safe_dump(side))
    gc.disable()  # nothing collected behind the test's back: the read itself must clean up
    try:
        with pytest.raises(InputError, match=rf"{SIDE_FILE}: field 'frame_ids'") as e:
            read_rosbag(out, cache(tmp_path))
        left = _frame_cache_left(tmp_path)  # checked while the traceback (and the sink in it) is still alive
    finally:
        gc.enable()
    assert left == [], (left, e.value)


def test_a_damaged_frame_cache_is_removed_under_its_lock(bag, tmp_path, monkeypatch):
    import shutil

    from tcp.core import io

    first = read_rosbag(bag["bag"], cache(tmp_path))
    index = first.root / "frames.txt"
    index.write_text("\n".join(index.read_text().split()[:-1]) + "\n")  # one file short: the cache is damaged
    removed = []
    real = shutil.rmtree

    def rmtree(path, *a, **k):
        if path == first.root:
            removed.append(str(io.lock_path(path).resolve()) in {h[0] for h in io._HELD})
        return real(path, *a, **k)

    monkeypatch.setattr(shutil, "rmtree", rmtree)
    again = read_rosbag(bag["bag"], cache(tmp_path))
    assert removed == [True]  # removed once, by the holder of its lock
    assert again.root == first.root and len(again.frame_file) == 6
    assert_same_run(again, bag["folder"])


def test_shareable_options_drop_the_machine_local_paths():
    """What tcp train saves of data.bag in a model (tcp.experiment): every option but cache_dir and side_file."""
    from tcp.data.rosbag.config import LOCAL_OPTIONS, RosbagConfig, shareable_options

    options = {
        "imu_axis": "x",
        "topics": {"image": "/cam"},
        "cache_dir": "/somewhere",
        "side_file": "/x.yaml",
        "name": "a",
    }
    assert shareable_options(options) == {"imu_axis": "x", "topics": {"image": "/cam"}, "name": "a"}
    assert set(LOCAL_OPTIONS) == {"cache_dir", "side_file"} <= {f.name for f in dataclasses.fields(RosbagConfig)}
    assert options["cache_dir"] == "/somewhere"  # the argument is left as it was
