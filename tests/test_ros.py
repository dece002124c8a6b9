"""The ROS 1 node (issue 31, items 2 and 3) against Debian's ROS for real: roscore started by scripts/roscore.py
on a free loopback port, the node (`tcp ros`), a bag written by tcp's simulator played with `rosbag play
--clock`, and a rospy subscriber in a process of its own recording what the node publishes. The per-frame costs
equal `tcp predict` on the same bag to 1e-9, frame by frame; the grids equal the engine's own, replayed in this
process; a bad model exits with one line naming it; a silent topic is warned about by name.

Without ROS (Debian's ros-core and python3-rospy ...) the tests marked ``ros`` skip; under TCP_REQUIRE_ROS=1
(CI) they fail instead. The conversions (tcp.ros.convert, tcp.ros.params) are tested without ROS."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest
import yaml

from tcp.core.errors import InputError
from tcp.data.rosbag.topics import RAW_IMAGE_TOPIC
from tcp.data.rosbag.writer import write_rosbag1
from tcp.data.runlog import read_runlog
from tcp.model.gated import POOLED
from tcp.online.predictor import Predictor
from tcp.online.stream import StreamEngine, StreamResult
from tcp.ros import convert
from tcp.ros.env import APT_PACKAGES
from tcp.ros.learn import build_learning, conclude, learning_values, learning_warns
from tcp.ros.params import NodeParams

REPO = Path(__file__).resolve().parents[1]
TIME_BASE_NS = 1_000 * 10**9  # the bag's stamps start 1000 s after the epoch (ROS time 0 means "unset")
PASSES = 2  # the bag played twice: its stamps jump back, and the node resets its engine
RATE = 2.0  # rosbag play -r: 1.25 s between frames (2.5 s in the bag), slow enough that no frame is dropped
IMAGE_TOPIC, ODOM_TOPIC, IMU_TOPIC = "/camera/image/compressed", "/odom", "/imu/data"
ros = pytest.mark.ros  # marks a test of Debian's ROS; every one also starts a tcp process (slow)
OUTPUTS = ("/tcp_costmap/rois", "/tcp_costmap/costmap", "/tcp_costmap/costmap_std", "/diagnostics")


def ros_missing() -> str | None:
    """Why the ROS tests cannot run here, or None. The import is tried in a process of its own, so that this one's
    sys.path keeps out of Debian's dist-packages (the other tests of the worker must not see them)."""
    check = "import sys; from tcp.ros.env import ros_available; sys.exit(0 if ros_available() else 1)"
    if subprocess.run([sys.executable, "-c", check]).returncode != 0:
        return "Debian's ROS 1 Python packages are not importable"
    for exe in ("roscore", "rosbag", "roslaunch"):
        if shutil.which(exe) is None:
            return f"{exe} is not on PATH"
    return None


@pytest.fixture(scope="module")
def ros_here():
    why = ros_missing()
    if why is not None:
        text = f"{why}: apt-get install -y {APT_PACKAGES}"
        if os.environ.get("TCP_REQUIRE_ROS") == "1":
            pytest.fail(f"TCP_REQUIRE_ROS=1 and {text}")
        pytest.skip(text)


@pytest.fixture(scope="module")
def master(ros_here, tmp_path_factory):
    """roscore on a free loopback port (scripts/roscore.py), its environment for clients; stopped by its PID."""
    folder = tmp_path_factory.mktemp("roscore")
    script = str(REPO / "scripts" / "roscore.py")
    out = subprocess.run([sys.executable, script, "start", "--dir", str(folder)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    env = dict(line.removeprefix("export ").split("=", 1) for line in out.stdout.splitlines())
    assert env["ROS_MASTER_URI"].startswith("http://127.0.0.1:")
    pid = int((folder / "roscore.pid").read_text())
    yield {**os.environ, **env}
    subprocess.run([sys.executable, script, "stop", "--dir", str(folder)], check=True)
    assert not (folder / "roscore.pid").exists() and (folder / "roscore.log").exists()  # its log stays
    stat = Path(f"/proc/{pid}/stat")
    assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] in "ZX"


@pytest.fixture(scope="module")
def bag(trained, tmp_path_factory):
    run = read_runlog(trained["run"])
    return write_rosbag1(run, tmp_path_factory.mktemp("rosbag") / "run", time_base_ns=TIME_BASE_NS)


def tcp_ros(tcp_exe, env, *args, log: Path):
    """``tcp ros ARGS`` in a process group of its own. The private parameters an earlier node set on the master
    (``_compressed:=false`` stays there after it) are deleted first: each node starts from its arguments."""
    if "ROS_MASTER_URI" in env:
        xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).deleteParam("/test_ros", "/tcp_costmap")
    return subprocess.Popen(
        [tcp_exe, "ros", *args], env=env, stdout=subprocess.DEVNULL, stderr=open(log, "wb"), start_new_session=True
    )


def stop(proc, timeout=30.0) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)  # the node's own process group (start_new_session)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.wait()


def wait_for(what, check, proc=None, timeout=90.0, log=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.2)
    tail = log.read_text(errors="replace")[-3000:] if log is not None and log.exists() else ""
    pytest.fail(f"{what} did not happen within {timeout:.0f} s:\n{tail}")


def subscribed(env, topic, node) -> bool:
    """Whether ``node`` subscribes ``topic`` (the master's system state)."""
    try:
        _, _, (_, subs, _) = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).getSystemState("/test_ros")
    except OSError:
        return False
    return any(t == topic and node in nodes for t, nodes in subs)


RECORDER = r"""
import json, os, sys, threading
from tcp.ros.env import ros_path
ros_path()
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from tf2_msgs.msg import TFMessage
out, expected = sys.argv[1], int(sys.argv[2])
got = {"clouds": [], "grids": {"costmap": [], "costmap_std": []}, "overlays": [], "infos": [], "tf": [],
       "diagnostics": None}
done = threading.Event()
def ns(h): return h.stamp.secs * 10**9 + h.stamp.nsecs
def cloud(m): got["clouds"].append({"ns": ns(m.header), "frame_id": m.header.frame_id,
    "fields": [(f.name, f.offset, f.datatype) for f in m.fields], "data": bytes(m.data).hex()})
def grid(key):
    def cb(m): got["grids"][key].append({"ns": ns(m.header), "frame_id": m.header.frame_id, "data": list(m.data),
        "info": [m.info.width, m.info.height, m.info.resolution, m.info.origin.position.x, m.info.origin.position.y]})
    return cb
def overlay(m): got["overlays"].append([ns(m.header), m.height, m.width, m.encoding, len(m.data)])
def info(m): got["infos"].append([ns(m.header), m.width, m.height, list(m.K)])
def tf(m): got["tf"] += [[t.header.frame_id, t.child_frame_id, [t.transform.translation.x, t.transform.translation.y,
    t.transform.translation.z], [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
    t.transform.rotation.w]] for t in m.transforms]
def diag(m):
    values = {kv.key: kv.value for kv in m.status[0].values}
    got["diagnostics"] = values
    for st in m.status[1:]:
        got[st.name.rsplit(": ", 1)[-1]] = {"level": int(st.level), "message": st.message,
            "values": {kv.key: kv.value for kv in st.values}}
    n = int(values["processed"])
    if int(values["received"]) >= expected and values["queued"] == "0" and values["in flight"] == "0" and \
            len(got["clouds"]) >= n and len(got["overlays"]) >= n and len(got["grids"]["costmap_std"]) >= n:
        done.set()
rospy.init_node("recorder")
rospy.Subscriber("/tcp_costmap/rois", PointCloud2, cloud, queue_size=100)
rospy.Subscriber("/tcp_costmap/costmap", OccupancyGrid, grid("costmap"), queue_size=100)
rospy.Subscriber("/tcp_costmap/costmap_std", OccupancyGrid, grid("costmap_std"), queue_size=100)
rospy.Subscriber("/tcp_costmap/overlay", Image, overlay, queue_size=100, buff_size=2**26)
rospy.Subscriber("/tcp_costmap/camera_info", CameraInfo, info, queue_size=100)
rospy.Subscriber("/tf_static", TFMessage, tf, queue_size=10)
rospy.Subscriber("/diagnostics", DiagnosticArray, diag, queue_size=10)
ok = done.wait(float(sys.argv[3]))
with open(out + ".part", "w") as f:
    json.dump(got, f)
os.replace(out + ".part", out)
sys.exit(0 if ok else 3)
"""


def play_through_node(
    env, bag, trained, tcp_exe, d: Path, passes: int, image_topic=IMAGE_TOPIC, *node_args, topics=(ODOM_TOPIC,)
):
    """The node and the recorder up, the bag played with --clock ``passes`` times (its ``image_topic`` and
    ``topics``); what the recorder got."""
    n_frames = read_runlog(trained["run"]).frame_id.size
    node_log = d / "node.log"
    args = ("--model", str(trained["model_path"]), "--sim-time", "_topic_timeout:=300", *node_args)
    node = tcp_ros(tcp_exe, env, *args, log=node_log)
    rec = subprocess.Popen(
        [sys.executable, "-c", RECORDER, str(d / "got.json"), str(passes * n_frames), "150"],
        env=env,
        stderr=open(d / "recorder.log", "wb"),
        start_new_session=True,
    )
    try:
        wait_for("the node subscribing", lambda: subscribed(env, image_topic, "/tcp_costmap"), node, log=node_log)
        wait_for("the recorder subscribing", lambda: subscribed(env, OUTPUTS[-1], "/recorder"), rec)
        for _ in range(passes):
            play = subprocess.run(
                ["rosbag", "play", "--clock", "-q", "-r", str(RATE), "--wait-for-subscribers", str(bag)]
                + ["--topics", image_topic, *topics],
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert play.returncode == 0, play.stderr
        assert rec.wait(180) == 0, (d / "recorder.log").read_text() + node_log.read_text()
    finally:
        stop(rec)
        status = stop(node)
    assert status == 0, node_log.read_text()
    return {"got": json.loads((d / "got.json").read_text()), "log": node_log.read_text(), "n": n_frames}


@pytest.fixture(scope="module")
def played(master, bag, trained, tcp_exe, tmp_path_factory):
    """The bag played twice through the node (the second time, the stamps jump back: the node resets its engine)."""
    return play_through_node(master, bag, trained, tcp_exe, tmp_path_factory.mktemp("played"), PASSES)


def assert_clouds_equal(clouds, offline, n):
    """The recorded clouds, in the order they came (each pass the bag's frames in order), are ``offline``'s frames."""
    for k, c in enumerate(clouds):
        f = offline.frames[k % n]
        assert (c["ns"] - TIME_BASE_NS) / 1e9 == pytest.approx(f.t, abs=1e-9) and c["frame_id"] == "odom"
        assert [name for name, _, _ in c["fields"]] == list(convert.CLOUD_FIELDS)
        assert all(offset == 8 * i and dtype == convert.FLOAT64 for i, (_, offset, dtype) in enumerate(c["fields"]))
        pts = convert.read_cloud(bytes.fromhex(c["data"]), convert.CLOUD_FIELDS)
        for field, name in (("cost", "mean"), ("std", "std"), ("std_f", "std_f"), ("q05", "q05"), ("q95", "q95")):
            np.testing.assert_allclose(pts[field], getattr(f, name), rtol=0, atol=1e-9, err_msg=f"frame {k} {field}")
        np.testing.assert_array_equal(pts["non_uniform"], f.non_uniform.astype(float))
        np.testing.assert_array_equal(pts["roi"], [0.0, 1.0])
        assert set(pts["frame"]) == {float(k)}  # the node's frame index goes on counting over passes


def replay_in_process(trained, bag, engine=None) -> list:
    """The bag's messages through a StreamEngine here (``engine``, default one on the trained model with the
    node's defaults), in bag order, converted as the node converts them; the IMU's too when it learns."""
    from rosbags.highlevel import AnyReader

    if engine is None:
        engine = StreamEngine(Predictor.load(trained["model_path"]), NodeParams().stream_config())
    topics = (IMAGE_TOPIC, ODOM_TOPIC) if engine.learning is None else (IMAGE_TOPIC, ODOM_TOPIC, IMU_TOPIC)
    out, index = [], 0
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = convert.stamp_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec)
            if conn.topic == ODOM_TOPIC:
                pose = msg.pose.pose
                z, x, h, v = convert.odometry_sample(pose.position, pose.orientation, msg.twist.twist.linear.x)
                engine.submit_odometry(stamp, z, x, h, speed=v)
            elif conn.topic == IMU_TOPIC:
                engine.submit_imu(stamp, convert.imu_vertical(msg.linear_acceleration.z))
            else:
                engine.submit_frame(stamp, bytes(msg.data), frame_id=index)
                index += 1
            out += engine.process_pending()
    out += engine.process_pending(flush=True)
    assert all(isinstance(r, StreamResult) for r in out), out
    return out


@ros
@pytest.mark.slow
def test_node_costs_equal_tcp_predict_frame_by_frame(played, trained, bag):
    got, n = played["got"], played["n"]
    diag = got["diagnostics"]
    assert int(diag["received"]) == PASSES * n and int(diag["processed"]) == PASSES * n, diag
    assert diag["dropped"] == "0" and diag["resets"] == str(PASSES - 1), diag
    assert float(diag["latency p95 ms"]) > 0 and int(diag["image messages"]) == PASSES * n
    print(f"node latency median {diag['latency median ms']} ms, p95 {diag['latency p95 ms']} ms")
    offline = Predictor.load(trained["model_path"]).predict_path(bag)
    assert not offline.skipped and len(offline.frames) == n
    assert len(got["clouds"]) == PASSES * n
    assert_clouds_equal(got["clouds"], offline, n)
    assert "no message on" not in played["log"] and "Traceback" not in played["log"], played["log"]


@ros
@pytest.mark.slow
def test_node_grids_equal_the_engines(played, trained, bag):
    got = played["got"]
    results = replay_in_process(trained, bag)
    assert len(results) == played["n"]
    cost_range = Predictor.load(trained["model_path"]).cost_range
    clouds = got["clouds"]
    for key, i in (("costmap", 0), ("costmap_std", 1)):
        grids = got["grids"][key]
        assert [g["ns"] for g in grids] == [c["ns"] for c in clouds]
        for g, r in zip(grids, results * PASSES):  # reset between passes: the second pass's grids are the first's
            values = convert.grid_values(r.grid, cost_range)[i]
            size = r.grid.mean.shape[0]
            assert g["info"][:2] == [size, size] and g["frame_id"] == "odom"
            assert g["info"][2] == pytest.approx(r.grid.resolution, rel=1e-6)  # float32 on the wire
            np.testing.assert_allclose(g["info"][3:], r.grid.origin, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(np.asarray(g["data"], dtype=np.int8), values)
        assert (values >= 0).sum() > 0 and (values == -1).sum() > 0  # some cells known, some not
    for c, r in zip(clouds, results * PASSES):  # the ROI centres in the odometry frame: the engine's
        pts = convert.read_cloud(bytes.fromhex(c["data"]), convert.CLOUD_FIELDS)
        np.testing.assert_allclose(np.column_stack([pts["x"], pts["y"]]), r.centres, rtol=0, atol=1e-9)


@ros
@pytest.mark.slow
def test_node_takes_raw_images(master, trained, tcp_exe, tmp_path):
    """sensor_msgs/Image (rgb8) through ~compressed:=false: tcp predict's costs on the same raw bag."""
    raw = write_rosbag1(read_runlog(trained["run"]), tmp_path / "raw", time_base_ns=TIME_BASE_NS, image_format="raw")
    args = ("_compressed:=false", f"_image_topic:={RAW_IMAGE_TOPIC}")
    played = play_through_node(master, raw, trained, tcp_exe, tmp_path, 1, RAW_IMAGE_TOPIC, *args)
    got, n = played["got"], played["n"]
    assert got["diagnostics"]["processed"] == str(n) and got["diagnostics"]["dropped"] == "0", got["diagnostics"]
    offline = Predictor.load(trained["model_path"]).predict_path(raw)
    assert len(got["clouds"]) == n == len(offline.frames) and not offline.skipped
    assert_clouds_equal(got["clouds"], offline, n)


def learning_params(trained, **overrides) -> NodeParams:
    """The learning node's parameters for the trained run's bag: no refit, its IMU rate, the run held out."""
    base = {"learn": True, "refit_every": 0, "imu_rate": read_runlog(trained["run"]).imu_rate}
    return NodeParams(**{**base, "validation": str(trained["run"]), "eval_every": 2, **overrides})


def learn_in_process(trained, bag, params: NodeParams):
    """The learning engine's replay of the bag here, as the node converts it (its path distance from the poses):
    the learning, once the stream has ended (every frame decided and learnt)."""
    predictor = Predictor.load(trained["model_path"])
    learning = build_learning(predictor, params)
    engine = StreamEngine(predictor, params.stream_config(), learning=learning)
    out = replay_in_process(trained, bag, engine)
    assert all(isinstance(r, StreamResult) for r in out) and learning.learner.frames > 0
    return learning


@ros
@pytest.mark.slow
def test_node_learns_while_driving_and_writes_a_snapshot(master, bag, trained, tcp_exe, tmp_path):
    """~learn:=true on the played bag (its IMU too): the learning status in /diagnostics, a snapshot every 2
    frames and one at shutdown that Predictor.load reads, with the rows and targets of the same learning replayed
    in this process (the node's conversions, its path distance from the poses), and its held-out error. A frame
    the node dropped (a loaded machine) is missing from what it learnt, the rest in order."""
    snapshot = tmp_path / "online.npz"
    params = learning_params(trained)
    args = [f"_{k}:={getattr(params, k)}" for k in ("learn", "refit_every", "imu_rate", "validation", "eval_every")]
    args += [f"_snapshot:={snapshot}", "_snapshot_every:=2"]
    topics = (ODOM_TOPIC, IMU_TOPIC)
    played = play_through_node(master, bag, trained, tcp_exe, tmp_path, 1, IMAGE_TOPIC, *args, topics=topics)
    got, n0 = played["got"], trained["model"].n_train[POOLED]
    status, stream = got["learning"], got["diagnostics"]
    values, dropped = status["values"], int(stream["dropped"])  # the recorder stopped once every frame was done
    print("learning node: dropped", {k: v for k, v in stream.items() if k.startswith("dropped ") and v != "0"})
    assert status["level"] == 0 and 0 < int(stream["imu messages"]) <= read_runlog(trained["run"]).imu_t.size, status
    assert int(values["frames learnt"]) > 0 and int(values["samples pooled"]) > n0, status
    assert values["refits"] == "0" and values["budget"] == "2000" and int(values["snapshots"]) >= 1, status
    assert "Traceback" not in played["log"] and "snapshot failed" not in played["log"], played["log"]

    loaded = Predictor.load(snapshot)  # the last snapshot, at shutdown: every frame decided and learnt
    oracle = learn_in_process(trained, bag, params)
    frames, per_frame = loaded.model.meta["online"]["frames"], oracle.learner.rows // oracle.learner.frames
    assert oracle.learner.frames - dropped <= frames <= oracle.learner.frames and frames >= int(values["frames learnt"])
    assert loaded.model.n_train[POOLED] == n0 + frames * per_frame > n0
    want = oracle.learner.model.regressors[POOLED].get_state()
    state = loaded.model.regressors[POOLED].get_state()
    np.testing.assert_allclose(state["X_train"][:n0], want["X_train"][:n0], rtol=0)  # the model's own samples
    blocks = [
        (want["X_train"][i : i + per_frame], want["y_train"][i]) for i in range(n0, want["y_train"].size, per_frame)
    ]
    for i in range(n0, state["y_train"].size, per_frame):  # the node's frames: the oracle's, in order, some skipped
        X, y = state["X_train"][i : i + per_frame], state["y_train"][i]
        while blocks and not (blocks[0][1] == y and np.allclose(blocks[0][0], X, rtol=1e-12, atol=0)):
            blocks.pop(0)
        assert blocks, f"the node's learnt frame at row {i} is none of the in-process replay's"
        blocks.pop(0)
    if dropped == 0:
        assert frames == oracle.learner.frames
        held = {p["frames"]: p for p in oracle.curve}[int(values["held-out at frames"])]
        assert values["held-out rmse"] == f"{held['rmse']:.6f}"
        assert values["held-out coverage"] == f"{held['coverage']:.4f}"


@ros
@pytest.mark.slow
def test_overlay_camera_info_and_tf_come_from_the_model(played, trained):
    got, n = played["got"], played["n"]
    cal = Predictor.load(trained["model_path"]).calibration
    stamps = [c["ns"] for c in got["clouds"]]
    assert [o[0] for o in got["overlays"]] == stamps and [i[0] for i in got["infos"]] == stamps
    assert all(o[1:] == [cal.height, cal.width, "rgb8", 3 * cal.height * cal.width] for o in got["overlays"])
    assert all(i[1:3] == [cal.width, cal.height] for i in got["infos"]) and len(got["infos"]) == PASSES * n
    np.testing.assert_array_equal(got["infos"][0][3], np.asarray(cal.K, dtype=float).ravel())
    translation, rotation = convert.camera_transform(cal)
    ((parent, child, t, q),) = got["tf"]  # latched: once
    assert (parent, child) == ("base_link", "camera_optical_frame")
    np.testing.assert_allclose(t, translation, atol=1e-12)
    np.testing.assert_allclose(q, rotation, atol=1e-12)


@ros
@pytest.mark.slow
def test_bad_model_exits_with_one_line_naming_it(ros_here, tcp_exe, tmp_path):
    bad = tmp_path / "model.npz"
    bad.write_bytes(b"not a model")
    for path in (tmp_path / "missing.npz", bad):
        out = subprocess.run([tcp_exe, "ros", "--model", str(path)], capture_output=True, text=True, timeout=120)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 1 and len(lines) == 1, out.stderr
        assert lines[0].startswith("tcp ros: error: ") and str(path) in lines[0]


@ros
@pytest.mark.slow
def test_silent_topic_is_warned_about_by_name_and_view_serves_the_channels(master, trained, tcp_exe, tmp_path):
    """A topic nobody publishes is warned about by name; with ~view:=true the node serves the live Foxglove
    view, whose channels a WebSocket client sees advertised (their messages: tests/test_view.py)."""
    import asyncio
    import json
    import socket

    websockets = pytest.importorskip("websockets")
    from tcp.online.view import VIEW_TOPICS

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "node.log"
    args = ("--model", str(trained["model_path"]), "_image_topic:=/nobody/publishes", "_topic_timeout:=1.0")
    node = tcp_ros(tcp_exe, master, *args, "_view:=true", f"_view_port:={port}", log=log)
    try:
        text = "no message on /nobody/publishes (sensor_msgs/CompressedImage) in 1 s"
        wait_for("the warning", lambda: text in log.read_text(errors="replace"), node, log=log)

        async def advertised():
            url = f"ws://127.0.0.1:{port}"
            async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
                seen: set = set()
                while not set(VIEW_TOPICS.values()) <= seen:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 20.0))
                    if msg["op"] == "advertise":
                        seen |= {c["topic"] for c in msg["channels"]}
                return seen

        assert set(VIEW_TOPICS.values()) <= asyncio.run(advertised())
    finally:
        assert stop(node) == 0, log.read_text()


@ros
@pytest.mark.slow
def test_launch_file_starts_the_node_with_tcps_interpreter(ros_here):
    env = {**os.environ, "ROS_PACKAGE_PATH": f"{REPO / 'ros'}:{os.environ.get('ROS_PACKAGE_PATH', '')}"}
    out = subprocess.run(
        ["roslaunch", "--args", "/tcp_costmap", "tcp_costmap", "costmap.launch", "model:=m.npz"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    dump = subprocess.run(
        ["roslaunch", "--dump-params", "tcp_costmap", "costmap.launch", "model:=m.npz"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    given = {k.removeprefix("/tcp_costmap/"): v for k, v in yaml.safe_load(dump.stdout).items() if k != "/use_sim_time"}
    assert {"learn", "imu_topic", "snapshot"} <= set(given) and given.pop("model") == "m.npz"
    got = NodeParams.from_getter(lambda name, default: given.get(name, default))  # as the node reads them
    assert got == NodeParams()  # the launch file's defaults are the node's
    wrapper = REPO / "ros" / "tcp_costmap" / "scripts" / "tcp_node"
    assert str(wrapper) in out.stdout.split(), out.stdout
    missing = REPO / "no" / "model.npz"  # the wrapper runs tcp ros in tcp's interpreter, which reads ~model
    env["TCP_PYTHON"] = sys.executable
    out = subprocess.run([str(wrapper), f"_model:={missing}"], env=env, capture_output=True, text=True, timeout=120)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1 and lines[0].startswith(f"tcp ros: error: {missing}: "), lines


def test_rviz_config_shows_the_nodes_topics():
    cfg = yaml.safe_load((REPO / "ros" / "tcp_costmap" / "rviz" / "costmap.rviz").read_text())
    manager = cfg["Visualization Manager"]
    topics = {d.get("Topic") or d.get("Image Topic") for d in manager["Displays"]}
    assert {"/tcp_costmap/rois", "/tcp_costmap/costmap", "/tcp_costmap/costmap_std", "/tcp_costmap/overlay"} <= topics
    assert manager["Global Options"]["Fixed Frame"] == NodeParams().odom_frame


# ---- the conversions, without ROS --------------------------------------------------------------------------


def test_odometry_quaternion_becomes_tcps_pose():
    class V:
        def __init__(self, **k):
            self.__dict__.update(k)

    for yaw in (0.0, 0.3, -2.0, math.pi - 1e-9):
        q = V(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        z, x, heading, speed = convert.odometry_sample(V(x=2.0, y=-1.5, z=0.0), q, 0.7)
        assert (z, x, speed) == (2.0, 1.5, 0.7) and heading == pytest.approx(-yaw, abs=1e-12)


def test_quaternion_of_rotations():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        a *= np.sign(np.linalg.det(a))
        x, y, z, w = convert.quaternion_of(a)
        back = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(back, a, atol=1e-12)


@pytest.mark.slow  # the trained fixture: a simulated run and a model fitted on it
def test_camera_transform_maps_a_seen_point_to_the_body_frame(trained):
    cal = Predictor.load(trained["model_path"]).calibration
    (t, q) = convert.camera_transform(cal)
    P = np.array([0.3, 0.0, 4.0])  # tcp world: 4 m ahead, 0.3 m right, on the ground
    Pc = cal.world_to_camera(P[None])[0]  # in the camera (= ROS optical) frame
    x, y, z, w = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    # body: X forward, Y left, Z up; to 1e-3 m, as the calibration's R (4 decimals) is a rotation to about 1e-5
    np.testing.assert_allclose(R @ Pc + t, [4.0, -0.3, 0.0], atol=1e-3)
    np.testing.assert_allclose(R @ Pc + t, convert.TCP_TO_BODY @ P, atol=1e-3)


def test_image_pixels_decode_every_encoding():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.concatenate([rgb.reshape(2, 9), np.zeros((2, 3), np.uint8)], axis=1)  # step 12
    np.testing.assert_array_equal(convert.image_pixels("rgb8", 2, 3, 12, padded.tobytes(), "t"), rgb)
    np.testing.assert_array_equal(convert.image_pixels("bgr8", 2, 3, 9, rgb[..., ::-1].tobytes(), "t"), rgb)
    mono = convert.image_pixels("mono8", 2, 3, 3, rgb[..., 0].tobytes(), "t")
    assert mono.shape == (2, 3, 3) and (mono == rgb[..., :1]).all()
    with pytest.raises(InputError, match=r"/cam: image encoding 'yuv422' is not supported"):
        convert.image_pixels("yuv422", 2, 3, 6, b"", "/cam")
    with pytest.raises(InputError, match="needs 18 bytes"):
        convert.image_pixels("rgb8", 2, 3, 9, b"\0" * 17, "/cam")


def test_params_are_checked_by_name():
    got = NodeParams.from_getter(lambda name, default: {"grid_size": 50, "compressed": "false"}.get(name, default))
    assert got.grid_size == 50 and got.compressed is False and got.stream_config().grid_size == 50
    for name, value, want in (
        ("grid_size", 0, "~grid_size must be an integer >= 1, got 0"),
        ("resolution", "x", "~resolution must be a finite number > 0, got 'x'"),
        ("compressed", 1, "~compressed must be true or false, got 1"),
        ("image_topic", "", "~image_topic must be a non-empty string"),
    ):
        with pytest.raises(InputError, match=want):
            NodeParams.from_getter(lambda n, d, name=name, value=value: value if n == name else d)


def test_learning_params_are_checked_by_name():
    given = {"learn": "true", "refit_every": 0, "snapshot": "~/online.npz", "learn_policy": "redundant"}
    got = NodeParams.from_getter(lambda name, default: given.get(name, default))
    config = got.learn_config()
    assert got.learn is True and got.imu_topic == "/imu/data" and got.imu_rate == 100.0 and got.validation == ""
    assert (config.refit_every, config.policy, config.budget, config.snapshot_every) == (0, "redundant", 2000, 100)
    assert config.snapshot == os.path.expanduser("~/online.npz") and NodeParams().learn_config().snapshot is None
    none = NodeParams.from_getter(lambda name, default: None if name in ("snapshot", "validation") else default)
    assert none.snapshot == none.validation == ""  # null (YAML's None) is none
    for name, value, want in (
        ("learn_budget", 1, "~learn_budget must be an integer >= 2, got 1"),
        ("refit_every", -1, "~refit_every must be an integer >= 0, got -1"),
        ("snapshot_every", 1.5, "~snapshot_every must be an integer >= 0, got 1.5"),
        ("eval_every", 0, "~eval_every must be an integer >= 1, got 0"),
        ("learn_policy", "random", r"~learn_policy must be one of \['oldest', 'redundant'\], got 'random'"),
        ("learn_start", "later", r"~learn_start must be one of \['model', 'empty'\], got 'later'"),
        ("imu_rate", 0, "~imu_rate must be a finite number > 0, got 0"),
        ("snapshot", 3, r"~snapshot must be a string \(\"\" for none\), got 3"),
        ("imu_topic", "", "~imu_topic must be a non-empty string"),
        ("learn", "yes", "~learn must be true or false, got 'yes'"),
    ):
        with pytest.raises(InputError, match=want):
            NodeParams.from_getter(lambda n, d, name=name, value=value: value if n == name else d)


def test_imu_vertical_is_in_g():
    assert convert.imu_vertical(9.80665) == 1.0 and convert.imu_vertical(0.0) == 0.0
    assert convert.imu_vertical(-2 * 9.80665) == -2.0


@pytest.mark.slow  # the trained fixture's bag
def test_imu_vertical_reads_back_the_bag_writers_az(trained, bag):
    """The IMU messages of a bag tcp wrote, converted as the node converts them: the bag reader's az bit for
    bit, and the run's to rounding (the writer multiplied by G)."""
    from rosbags.highlevel import AnyReader

    from tcp.data.rosbag.reader import read_rosbag

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == IMU_TOPIC]
        az = [
            convert.imu_vertical(reader.deserialize(raw, c.msgtype).linear_acceleration.z)
            for c, _, raw in reader.messages(connections=conns)
        ]
    run = read_runlog(trained["run"])
    assert len(az) == run.imu_az.size > 0
    np.testing.assert_array_equal(az, read_rosbag(bag).imu_az)
    np.testing.assert_allclose(az, run.imu_az, rtol=1e-15, atol=1e-15)


@pytest.mark.slow  # the trained fixture's bag, through a learning engine here
def test_learning_state_values_and_the_end_of_learning(trained, bag, tmp_path):
    """tcp.ros.learn without ROS: its parameters checked, the diagnostic values of a learning state (a fixed
    set of keys), and the end of the learning (the last snapshot, a model file with what was learnt)."""
    (tmp_path / "file").write_text("not a folder")
    for where, want in ((tmp_path / "file" / "m.npz", "cannot make its folder"), (tmp_path, "is a folder")):
        with pytest.raises(InputError, match=f"~snapshot: .*{want}"):
            build_learning(Predictor.load(trained["model_path"]), learning_params(trained, snapshot=str(where)))
    with pytest.raises(InputError, match=r"~validation: .*missing"):
        build_learning(
            Predictor.load(trained["model_path"]), learning_params(trained, validation=str(tmp_path / "missing"))
        )
    fresh = build_learning(Predictor.load(trained["model_path"]), learning_params(trained))
    blank = learning_values(fresh.state())
    fresh.close()
    snapshot = tmp_path / "online.npz"
    learning = learn_in_process(trained, bag, learning_params(trained, snapshot=str(snapshot), snapshot_every=0))
    state = learning.state(now=1.0)
    values = learning_values(state)
    assert list(values) == list(blank) and all(isinstance(v, str) for v in values.values())
    assert blank["frames learnt"] == "0" and blank["held-out rmse"] == "" and blank["last refit gp"] == ""
    assert values["frames learnt"] == str(learning.learner.frames) and values["rows learnt"] == str(state["rows"])
    assert values["samples pooled"] == str(trained["model"].n_train[POOLED] + state["rows"])
    assert values["held-out rmse"] == f"{learning.curve[-1]['rmse']:.6f}" and not learning_warns(state)
    assert not snapshot.exists()  # snapshot_every 0: only at the end

    class Log:
        lines: list = []

        def loginfo(self, text, *args):
            self.lines.append(text % args)

        logwarn = loginfo

    log = Log()
    conclude(learning, True, 1.0, log)
    assert any(str(snapshot) in line for line in log.lines) and log.lines[-1].startswith("tcp ros: learning: ")
    loaded = Predictor.load(snapshot)
    assert loaded.model.meta["online"]["frames"] == learning.learner.frames
    X = trained["samples"].X[:6]
    a, b = loaded.model.predict_pooled(X), learning.learner.model.predict_pooled(X)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-8, atol=1e-10)


def test_stamp_seconds_is_rospys():
    assert convert.stamp_seconds(1000, 500_000_001) == float(1000) + float(500_000_001) / 1e9


def test_roscore_stop_signals_only_a_roscore(tmp_path):
    """A PID file naming another program (here this test's own process) is removed, the program left alone, and
    nothing else in the folder is touched."""
    (tmp_path / "roscore.pid").write_text(f"{os.getpid()}\n")
    (tmp_path / "roscore.uri").write_text("http://127.0.0.1:1\n")
    (tmp_path / "notes.txt").write_text("mine")
    script = str(REPO / "scripts" / "roscore.py")
    out = subprocess.run([sys.executable, script, "stop", "--dir", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    out = subprocess.run([sys.executable, script, "stop", "--dir", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 1 and "no roscore recorded in" in out.stderr
