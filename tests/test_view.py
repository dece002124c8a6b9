"""The live view and the recording (issue 31, item 4): a WebSocket client receives every channel of the
Foxglove view with its schema; the ROS 2 MCAP recording reads back with rosbags and with the mcap reader,
its per-frame numbers equal to `tcp predict`'s and its grids to the engine's occupancy; `tcp watch` end to
end, and one clear line for bad input."""

import asyncio
import base64
import json
import struct
import signal
import subprocess
import time

import numpy as np
import pytest

from tcp.cli import main
from tcp.core.errors import InputError
from tcp.data.runlog import read_runlog
from tcp.online import costmap
from tcp.online.predictor import Predictor
from tcp.online.record import MARKER, RECORD_TOPICS, RECORD_TYPES, Recorder, written_by_tcp_recording
from tcp.online.stream import StreamEngine, StreamResult
from tcp.online.streamout import ROI_FIELDS, stamp_ns
from tcp.online.view import GRID_FIELDS, VIEW_SCHEMAS, VIEW_TOPICS, LiveView
from tcp.online.watch import Outputs, replay

pytestmark = pytest.mark.slow  # the `trained` fixture: a simulated run and a model fitted on it

websockets = pytest.importorskip("websockets")
SUBPROTOCOL = "foxglove.sdk.v1"  # what the Foxglove SDK's server answers (foxglove.websocket.v1 is the older name)


@pytest.fixture(scope="module")
def predictor(trained):
    return Predictor.load(trained["model_path"])


@pytest.fixture(scope="module")
def run(trained):
    return read_runlog(trained["run"])


@pytest.fixture(scope="module")
def offline(predictor, trained):
    result = predictor.predict_path(trained["run"])
    assert not result.skipped and result.frames
    return result


@pytest.fixture(scope="module")
def recorded(predictor, run, tmp_path_factory):
    """The run replayed as fast as possible through an engine into a recording: (results, bag folder)."""
    out = tmp_path_factory.mktemp("record") / "bag"
    engine = StreamEngine(predictor)
    recorder = Recorder(out, engine.cost_range, model="model.npz")
    outputs = Outputs(engine=engine, recorder=recorder, keep_results=True)
    engine.on_result, engine.on_drop = outputs.on_result, outputs.on_drop
    replay(engine, run, outputs, rate=None)
    assert recorder.close(engine.stats()) == out
    assert all(isinstance(r, StreamResult) for r in outputs.results) and len(outputs.results) == run.frame_id.size
    return outputs.results, out


# ---- the live view --------------------------------------------------------------------------------------


def _pb_class(channel):
    """The protobuf message class of an advertised channel (its schema: a base64 FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def _advertised(ws, topics, timeout=10.0):
    """Read the server's messages until every topic in ``topics`` is advertised: {topic: channel}."""
    seen = {}
    while not set(topics) <= set(seen):
        msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        if msg["op"] == "advertise":
            seen.update({c["topic"]: c for c in msg["channels"]})
    return seen


async def _receive(ws, subs, want, timeout=20.0):
    """Binary messages by topic ({topic: [(log time ns, payload)]}) until each topic of ``want`` has one."""
    got: dict = {}
    while not set(want) <= {t for t, v in got.items() if v}:
        msg = await asyncio.wait_for(ws.recv(), timeout)
        if isinstance(msg, bytes) and msg[0] == 0x01:  # message data: opcode, subscription id, log time, payload
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            got.setdefault(subs[sub], []).append((log_time, msg[13:]))
    return got


async def _subscribe(ws, channels):
    subs = {k: c["topic"] for k, c in enumerate(channels.values())}
    ids = [{"id": k, "channelId": c["id"]} for k, c in enumerate(channels.values())]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": ids}))
    return subs


def test_live_view_serves_every_channel(predictor, run, recorded):
    results, _ = recorded
    result = results[0]
    image = run.image_path(0).read_bytes()
    engine_stats = StreamEngine(predictor).stats()

    async def client(view):
        async with websockets.connect(view.url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            channels = await _advertised(ws, VIEW_TOPICS.values())
            subs = await _subscribe(ws, {t: channels[t] for t in VIEW_TOPICS.values()})
            for _ in range(200):  # the server registers the subscriptions, then publishing reaches them
                if all(view.subscribed(t) for t in VIEW_TOPICS.values()):
                    break
                await asyncio.sleep(0.05)
            view.publish(result, image=image, stats=engine_stats)
            return channels, await _receive(ws, subs, VIEW_TOPICS.values())

    with LiveView(predictor.cost_range, port=0) as view:
        assert view.port > 0 and view.url == f"ws://127.0.0.1:{view.port}"
        channels, got = asyncio.run(client(view))
    for key, topic in VIEW_TOPICS.items():
        assert channels[topic]["schemaName"] == VIEW_SCHEMAS[key]
        assert [t for t, _ in got[topic]] == [stamp_ns(result.stamp)]  # stamped with the frame's stamp
    ns = stamp_ns(result.stamp)

    overlay = _pb_class(channels["/tcp/overlay"]).FromString(got["/tcp/overlay"][0][1])
    assert overlay.format == "jpeg" and overlay.data[:2] == b"\xff\xd8" and overlay.frame_id == "camera"
    assert overlay.timestamp.seconds * 10**9 + overlay.timestamp.nanos == ns
    import cv2

    decoded = cv2.imdecode(np.frombuffer(overlay.data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape[:2] == (run.calibration.height, run.calibration.width)

    grid = _pb_class(channels["/tcp/grid"]).FromString(got["/tcp/grid"][0][1])
    snap = result.grid
    assert [f.name for f in grid.fields] == list(GRID_FIELDS) and grid.column_count == snap.mean.shape[1]
    cells = np.frombuffer(grid.data, dtype="<f8").reshape(*snap.mean.shape, len(GRID_FIELDS))
    np.testing.assert_array_equal(cells[..., 0], snap.mean)  # NaN where unknown, in the same places
    np.testing.assert_array_equal(cells[..., 1], snap.std)
    np.testing.assert_array_equal(cells[..., 2], snap.count)
    assert (grid.pose.position.x, grid.pose.position.y) == tuple(snap.origin) and grid.cell_size.x == snap.resolution
    assert np.isfinite(snap.mean).sum() > 0  # a grid with costs in it

    assert channels["/tcp/costs"]["encoding"] == "json"
    costs = json.loads(got["/tcp/costs"][0][1])
    for k, side in enumerate(("left", "right")):
        for name in ("mean", "std", "q05", "q95"):
            assert costs[side][name] == float(getattr(result, name)[k])  # JSON floats round-trip exactly
        assert costs[side]["non_uniform"] == bool(result.non_uniform[k])
    assert costs["stamp"] == result.stamp and costs["latency_ms"] == pytest.approx(result.latency * 1e3)
    stats = json.loads(got["/tcp/stats"][0][1])
    assert stats["received"] == 0 and stats["stamp"] == result.stamp


def test_live_view_port_in_use_is_one_clear_error(predictor):
    with LiveView(predictor.cost_range, port=0) as view:
        with pytest.raises(InputError, match=rf"127\.0\.0\.1:{view.port}.*in use.*another port"):
            LiveView(predictor.cost_range, port=view.port)
    with pytest.raises(InputError, match="port must be an integer"):
        LiveView(predictor.cost_range, port=70000)


# ---- the recording ----------------------------------------------------------------------------------------


def _read_bag(bag):
    """{topic: [(bag time ns, message)]} through rosbags' AnyReader (CDR deserialized)."""
    from rosbags.highlevel import AnyReader

    out: dict = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
    return out, types


def test_recording_reads_back_with_rosbags(recorded, offline, run, predictor):
    results, bag = recorded
    msgs, types = _read_bag(bag)
    assert types == {RECORD_TOPICS[k]: RECORD_TYPES[k] for k in RECORD_TOPICS}
    n = len(results)
    assert {t: len(v) for t, v in msgs.items()} == {
        "/tcp/rois": n,
        "/tcp/costmap": n,
        "/tcp/costmap_std": n,
        "/tcp/overlay/compressed": n,
        "/diagnostics": n + 1,  # one per frame, one at the end
    }
    z_near, z_far = predictor.stages["roi"].ground_interval(run.calibration)
    for (t, pc), r, f in zip(msgs["/tcp/rois"], results, offline.frames):
        assert t == stamp_ns(r.stamp) and pc.header.frame_id == "odom"
        assert [p.name for p in pc.fields] == list(ROI_FIELDS) and all(p.datatype == 8 for p in pc.fields)
        table = np.frombuffer(pc.data.tobytes(), dtype="<f8").reshape(pc.width, len(ROI_FIELDS))
        col = {name: table[:, k] for k, name in enumerate(ROI_FIELDS)}
        for name in ("mean", "std", "q05", "q95"):  # the engine's float64 exactly, and tcp predict's to 1e-12
            np.testing.assert_array_equal(col[name], getattr(r, name))
            np.testing.assert_allclose(col[name], getattr(f, name), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.column_stack([col["x"], col["y"]]), r.centres)
        np.testing.assert_array_equal(col["non_uniform"], f.non_uniform.astype(float))
        assert set(col["frame"]) == {f.frame_id} and col["roi"].tolist() == [0.0, 1.0]
        want_xy = costmap.roi_centres(f.pose[None], run.robot, z_near, z_far)[0]
        np.testing.assert_allclose(np.column_stack([col["x"], col["y"]]), want_xy, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(col["z"], 0.0)
    for key in ("costmap", "costmap_std"):
        for (t, grid), r in zip(msgs[RECORD_TOPICS[key]], results):
            cost, std = r.grid.occupancy(predictor.cost_range)
            want = cost if key == "costmap" else std
            assert t == stamp_ns(r.stamp) and (grid.info.height, grid.info.width) == want.shape
            np.testing.assert_array_equal(grid.data.reshape(want.shape), want)
            assert (grid.info.origin.position.x, grid.info.origin.position.y) == tuple(r.grid.origin)
            assert grid.info.resolution == pytest.approx(r.grid.resolution)
            assert (want >= 0).any() and (want == -1).any()  # known cells and unknown ones
    for (_, image), r in zip(msgs["/tcp/overlay/compressed"], results):
        assert image.format == "jpeg" and image.header.stamp.sec * 10**9 + image.header.stamp.nanosec == stamp_ns(
            r.stamp
        )
    processed = [
        int(dict((kv.key, kv.value) for kv in d.status[0].values)["processed"]) for _, d in msgs["/diagnostics"]
    ]
    assert processed == list(range(1, n + 1)) + [n]  # the stats after each frame, then the final ones
    last = msgs["/diagnostics"][-1][1].status[0]
    assert last.name == "tcp stream" and last.level == 0
    keys = [kv.key for kv in last.values]
    assert "latency.p95_ms" in keys and "dropped.queue_full" in keys
    assert written_by_tcp_recording(bag) and (bag / MARKER).is_file()


def test_recording_reads_back_with_the_mcap_reader(recorded):
    from mcap.reader import make_reader

    results, bag = recorded
    (file,) = bag.glob("*.mcap")
    with open(file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        counts = {
            channels_by_id.topic: summary.statistics.channel_message_counts[cid]
            for cid, channels_by_id in summary.channels.items()
        }
        n_read = sum(1 for _ in reader.iter_messages())
    for key, topic in RECORD_TOPICS.items():
        c = channels[topic]
        assert c.message_encoding == "cdr" and schemas[c.schema_id].name == RECORD_TYPES[key]
        assert schemas[c.schema_id].encoding == "ros2msg"
    n = len(results)
    assert counts == {**{t: n for t in RECORD_TOPICS.values()}, "/diagnostics": n + 1}
    assert n_read == 5 * n + 1


def test_recording_is_atomic_and_never_replaces_what_it_did_not_write(predictor, tmp_path, recorded):
    results, _ = recorded
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    with pytest.raises(InputError, match="not a recording written by tcp"):
        Recorder(foreign, predictor.cost_range, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "keep" and len(list(tmp_path.iterdir())) == 1

    out = tmp_path / "rec"
    with Recorder(out, predictor.cost_range) as rec:
        rec.write(results[0])
        assert not out.exists()  # only once closed
    assert written_by_tcp_recording(out)
    with pytest.raises(FileExistsError, match="exists already"):
        Recorder(out, predictor.cost_range)
    with pytest.raises(RuntimeError, match="boom"):
        with Recorder(out, predictor.cost_range, overwrite=True) as rec:
            rec.write(results[0])
            rec.write(results[1])
            raise RuntimeError("boom")
    msgs, _ = _read_bag(out)  # the old recording is kept whole
    assert len(msgs["/tcp/rois"]) == 1
    with Recorder(out, predictor.cost_range, overwrite=True) as rec:
        for r in results[:3]:
            rec.write(r)
    msgs, _ = _read_bag(out)
    assert len(msgs["/tcp/rois"]) == 3 and "/tcp/overlay/compressed" not in msgs  # no image given: no overlay
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "rec"]  # no private folder left behind


# ---- tcp watch --------------------------------------------------------------------------------------------


def test_watch_records_a_run_end_to_end(trained, tmp_path, capsys, recorded):
    results, _ = recorded
    out = tmp_path / "watched"
    argv = ["watch", str(trained["run"]), "--model", str(trained["model_path"]), "--record", str(out)]
    assert main(argv + ["--as-fast-as-possible", "--port", "0"]) == 0
    text = capsys.readouterr().out
    n = len(results)
    assert "live view on ws://127.0.0.1:" in text
    assert f"{n} frames received, {n} processed, 0 dropped; latency median" in text
    msgs, _ = _read_bag(out)
    got = [np.frombuffer(pc.data.tobytes(), "<f8").reshape(2, -1) for _, pc in msgs["/tcp/rois"]]
    want = [np.frombuffer(pc.data.tobytes(), "<f8").reshape(2, -1) for _, pc in _read_bag(recorded[1])[0]["/tcp/rois"]]
    np.testing.assert_array_equal(np.array(got), np.array(want))  # the CLI records what the engine gave
    assert main(argv + ["--rate", "1000"]) == 1  # the recording is there: refused, kept
    assert "exists already" in capsys.readouterr().err
    assert main(argv + ["--rate", "1000", "--overwrite"]) == 0  # real-time replay with the worker thread
    text = capsys.readouterr().out
    assert f"{n} frames received" in text
    stats_line = next(line for line in text.splitlines() if "frames received" in line)
    processed, dropped = (
        int(stats_line.split(" processed")[0].split()[-1]),
        int(stats_line.split(" dropped")[0].split()[-1]),
    )
    assert processed + dropped == n and processed >= 1
    assert len(_read_bag(out)[0]["/tcp/rois"]) == processed


def test_watch_bad_input_is_one_clear_line(trained, tmp_path, capsys, predictor):
    run, model = str(trained["run"]), str(trained["model_path"])
    missing = tmp_path / "no_model.npz"
    assert main(["watch", run, "--model", str(missing), "--record", str(tmp_path / "a")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tcp watch: error:") and str(missing) in err[0]
    assert not (tmp_path / "a").exists()
    assert main(["watch", str(tmp_path), "--model", model, "--record", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "neither a run-log folder" in err[0] and str(tmp_path) in err[0]
    bad_bag = tmp_path / "broken.bag"
    bad_bag.write_bytes(b"not a bag at all")
    assert main(["watch", str(bad_bag), "--model", model, "--record", str(tmp_path / "c")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad_bag) in err[0]
    with LiveView(predictor.cost_range, port=0) as view:
        assert main(["watch", run, "--model", model, "--port", str(view.port)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"127.0.0.1:{view.port}" in err[0] and "in use" in err[0]
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no recording left half-made


def test_watch_serves_a_live_client_from_the_console_script(trained, tcp_exe):
    """``tcp watch --port 0 --wait-for-client``: the client reads the port from its output, subscribes, and
    gets every channel while the run replays."""
    cmd = [tcp_exe, "watch", str(trained["run"]), "--model", str(trained["model_path"]), "--port", "0"]
    cmd += ["--wait-for-client", "60", "--rate", "20"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "live view on ws://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split("live view on ")[1].split()[0]

        async def client():
            async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
                channels = await _advertised(ws, VIEW_TOPICS.values())
                subs = await _subscribe(ws, {t: channels[t] for t in VIEW_TOPICS.values()})
                return channels, await _receive(ws, subs, VIEW_TOPICS.values(), timeout=60)

        channels, got = asyncio.run(client())
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert {t: channels[t]["schemaName"] for t in VIEW_TOPICS.values()} == {
        VIEW_TOPICS[k]: VIEW_SCHEMAS[k] for k in VIEW_TOPICS
    }
    assert all(got[t] for t in VIEW_TOPICS.values()) and "frames received" in out


@pytest.mark.parametrize("fmt", ["rosbag2", "rosbag1"])
def test_watch_replays_ros_bags_with_the_run_logs_numbers(trained, run, tmp_path, capsys, recorded, fmt):
    """A bag of the run (ROS 2 MCAP, ROS 1), read by tcp predict's bag reader, records the run log's numbers."""
    from tcp.data.rosbag.writer import write_rosbag

    bag = write_rosbag(run, tmp_path / "in", format=fmt, storage="mcap")
    out = tmp_path / "out"
    argv = ["watch", str(bag), "--model", str(trained["model_path"]), "--record", str(out), "--as-fast-as-possible"]
    assert main(argv) == 0, capsys.readouterr().err
    got = [np.frombuffer(pc.data.tobytes(), "<f8") for _, pc in _read_bag(out)[0]["/tcp/rois"]]
    want = [np.frombuffer(pc.data.tobytes(), "<f8") for _, pc in _read_bag(recorded[1])[0]["/tcp/rois"]]
    assert len(got) == len(want) == run.frame_id.size
    np.testing.assert_allclose(np.array(got), np.array(want), rtol=0, atol=1e-12)


def test_watch_ended_by_ctrl_c_keeps_the_frames_so_far(trained, tcp_exe, tmp_path):
    out = tmp_path / "rec"
    cmd = [tcp_exe, "watch", str(trained["run"]), "--model", str(trained["model_path"]), "--record", str(out)]
    proc = subprocess.Popen(cmd + ["--rate", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "replaying" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        time.sleep(1.0)  # the replay lasts about 11 s at twice the run's pace: the signal lands within it
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "interrupted" in rest and "frames received" in rest and f"recorded {out}" in rest
    n = read_runlog(trained["run"]).frame_id.size
    assert len(_read_bag(out)[0].get("/tcp/rois", [])) < n  # ended early, and what it holds reads back
