"""The streaming engine (issue 31, item 1): the numbers of `tcp predict` frame by frame, the pose interpolated at
the image stamp, a rolling grid equal to a brute-force oracle, drop-oldest with its counters, and clear errors
or counted drops for bad stamps, values and frames."""

import math
import threading

import numpy as np
import pytest

from tcp.core.errors import InputError
from tcp.data.runlog import read_runlog
from tcp.online import costmap
from tcp.online.localgrid import LocalGrid, cells_in_quad, occupancy
from tcp.online.odometry import BEFORE, READY, WAIT, ImuBuffer, OdometryBuffer
from tcp.online.predictor import Predictor
from tcp.online.stream import StreamConfig, StreamEngine, StreamResult

slow = pytest.mark.slow  # the `trained` fixture: a simulated run and a model fitted on it


@pytest.fixture(scope="module")
def predictor(trained):
    return Predictor.load(trained["model_path"])


@pytest.fixture(scope="module")
def run(trained):
    return read_runlog(trained["run"])


def feed_run(engine, run, frames=None, sync=True):
    """Submit a run log's odometry and frames (JPEG bytes) merged in stamp order; ``sync``: handle what can be
    handled after each submission (as a live stream would), then the rest at the end of the stream."""
    frames = range(run.frame_id.size) if frames is None else frames
    events = [(float(t), 0, k) for k, t in enumerate(run.odom_t)]
    events += [(float(run.frame_t[i]), 1, i) for i in frames]
    out = []
    for t, kind, k in sorted(events):
        if kind == 0:
            engine.submit_odometry(t, run.odom_z[k], run.odom_x[k], run.odom_heading[k])
        else:
            engine.submit_frame(t, run.image_path(k).read_bytes(), frame_id=int(run.frame_id[k]))
        out += engine.process_pending() if sync else []
    return out + engine.process_pending(flush=True) if sync else []


@pytest.fixture(scope="module")
def streamed(predictor, run):
    results = feed_run(StreamEngine(predictor), run)
    assert all(isinstance(r, StreamResult) for r in results), results
    return results


# ---- the numbers of tcp predict ----------------------------------------------------------------------------


@slow
def test_per_frame_results_equal_tcp_predict(predictor, trained, streamed):
    offline = predictor.predict_path(trained["run"])
    assert not offline.skipped and [r.frame_id for r in streamed] == [f.frame_id for f in offline.frames]
    for r, f in zip(streamed, offline.frames):
        for name in ("mean", "std", "std_f", "q05", "q95"):
            np.testing.assert_allclose(getattr(r.prediction, name), getattr(f, name), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(r.non_uniform, f.non_uniform)
        np.testing.assert_array_equal(r.polygons, f.polygons)
        assert r.stamp == f.t and r.prediction.t == f.t
        np.testing.assert_allclose(r.pose, f.pose, rtol=0, atol=1e-12)  # np.interp over np.unwrap offline


@slow
def test_rectangles_and_cells_are_the_costmaps(predictor, run, streamed):
    z_near, z_far = predictor.stages["roi"].ground_interval(run.calibration)
    res = StreamConfig().resolution
    for r in streamed:
        rect = costmap.roi_rectangles(r.pose[None], run.robot, z_near, z_far)[0]
        np.testing.assert_array_equal(r.rectangles, rect)
        np.testing.assert_allclose(r.centres, costmap.roi_centres(r.pose[None], run.robot, z_near, z_far)[0])
        for k in range(2):  # rasterise on this ROI alone covers the same lattice cells
            grid = costmap.rasterise(rect[k][None], [1.0], resolution=res)
            X, Y = grid.cell_centres()
            known = np.isfinite(grid.cost)
            want = {(round(x / res - 0.5), round(y / res - 0.5)) for x, y in zip(X[known], Y[known])}
            assert want and set(map(tuple, r.cells[k].tolist())) == want


# ---- the pose at the image stamp ---------------------------------------------------------------------------


def test_pose_interpolation_is_the_closed_form():
    odo = OdometryBuffer()
    assert odo.lookup(0.0).status == WAIT
    odo.append(1.0, 0.0, 0.0, 3.0)
    odo.append(2.0, 1.0, 2.0, -3.0)  # the heading crosses +-pi: the short way is +0.283 rad
    odo.append(4.0, 5.0, 2.0, -2.5, speed=0.7)
    odo.append(5.0, 6.0, 2.0, -2.5, speed=0.9)
    a = 0.25
    found = odo.lookup(1.25)
    assert found.status == READY
    d = 2 * math.pi - 6.0
    np.testing.assert_allclose(found.pose, [a * 1.0, a * 2.0, 3.0 + a * d], rtol=0, atol=1e-15)
    assert found.speed == pytest.approx(math.hypot(1.0, 2.0))  # no twist: the poses' finite difference
    found = odo.lookup(4.5)
    np.testing.assert_allclose(found.pose, [5.5, 2.0, -2.5])
    assert found.speed == pytest.approx(0.8)  # both samples carry a twist: it is interpolated
    found = odo.lookup(3.0)  # one sample without a twist: the finite difference
    np.testing.assert_allclose(found.pose, [3.0, 2.0, -3.0 + 0.5 * 0.5])
    assert found.speed == pytest.approx(math.hypot(4.0, 0.0) / 2.0)
    exact = odo.lookup(2.0)  # at a sample's stamp: that sample, the speed of the interval ending there
    np.testing.assert_array_equal(exact.pose, [1.0, 2.0, -3.0])
    assert exact.speed == pytest.approx(math.hypot(1.0, 2.0))
    assert odo.lookup(1.0).speed == pytest.approx(math.hypot(1.0, 2.0))  # the first: the interval after
    assert odo.lookup(0.5).status == BEFORE and odo.lookup(5.5).status == WAIT
    odo.append(5.0, 7.0, 2.0, -2.5)  # the newest stamp again: it replaces that sample
    assert len(odo) == 4 and odo.lookup(5.0).pose[0] == 7.0


def test_odometry_keeps_its_horizon():
    odo = OdometryBuffer(horizon=1.0)
    for k in range(1000):
        odo.append(k * 0.01, k * 0.01, 0.0, 0.0)
    assert len(odo) < 200 and odo.lookup(9.0).status == READY  # the horizon and one sample before it
    assert odo.lookup(5.0).status == BEFORE
    odo = OdometryBuffer(horizon=1.0)
    for k in range(1000):  # a frame at 2.5 s still waits: its pose stays, whatever the horizon
        odo.append(k * 0.01, k * 0.01, 0.0, 0.0, keep=2.5)
    assert odo.lookup(2.5).pose[0] == pytest.approx(2.5) and odo.lookup(1.0).status == BEFORE
    imu = ImuBuffer(horizon=1.0)
    for k in range(500):
        imu.append(k * 0.01, 1.0 + k)
    t, az = imu.arrays()
    assert imu.count == 500 and t[0] >= 3.99 - 1.0 and az[-1] == 500.0


@slow
def test_a_frame_waits_for_odometry_in_stream_time(predictor, run):
    engine = StreamEngine(predictor, StreamConfig(odom_wait=0.5))
    image = run.load_image(0)
    engine.submit_odometry(10.0, 0.0, 0.0, 0.0)
    engine.submit_frame(10.2, image, frame_id="a")
    assert engine.process_pending() == []  # no pose at or after 10.2 yet: it waits
    engine.submit_odometry(10.4, 0.4, 0.0, 0.0)
    (ok,) = engine.process_pending()
    np.testing.assert_allclose(ok.pose, [0.2, 0.0, 0.0])
    engine.submit_frame(10.5, image, frame_id="b")
    engine.submit_imu(10.9, 1.0)
    assert engine.process_pending() == []  # 0.4 s of stream time since its stamp: still within the wait
    engine.submit_imu(11.01, 1.0)  # any stream moves the stream time
    (late,) = engine.process_pending()
    assert late.reason == "no_odometry" and "10.5" in late.detail and "10.4" in late.detail
    engine.submit_frame(11.1, image, frame_id="c")
    (ended,) = engine.process_pending(flush=True)
    assert ended.reason == "no_odometry" and "ended" in ended.detail
    st = engine.stats()
    assert (st.received, st.processed, st.dropped["no_odometry"], st.imu) == (3, 1, 2, 2)


# ---- the rolling grid --------------------------------------------------------------------------------------


def inside(quad, px, py):
    """Point in a convex quadrilateral, edges included: every edge's cross product on the same side."""
    signs = []
    for k in range(4):
        (ax, ay), (bx, by) = quad[k], quad[(k + 1) % 4]
        signs.append((bx - ax) * (py - ay) - (by - ay) * (px - ax))
    return all(s >= -1e-12 for s in signs) or all(s <= 1e-12 for s in signs)


def oracle(results, now, robot_xy, size, res, max_age):
    """The fused grid, cell by cell over every frame and ROI still within the age limit."""
    i0, j0 = (math.floor(v / res) - size // 2 for v in robot_xy)
    mean, std, count = np.full((size, size), np.nan), np.full((size, size), np.nan), np.zeros((size, size), int)
    for row in range(size):
        for col in range(size):
            x, y = (i0 + col + 0.5) * res, (j0 + row + 0.5) * res
            sw = swc = 0.0
            for r in results:
                if now - r.stamp > max_age:
                    continue
                for k in range(2):
                    if inside(r.rectangles[k], x, y):
                        w = 1.0 / r.std[k] ** 2
                        sw, swc, count[row, col] = sw + w, swc + w * r.mean[k], count[row, col] + 1
            if count[row, col]:
                mean[row, col], std[row, col] = swc / sw, math.sqrt(1.0 / sw)
    return (i0, j0), mean, std, count


@slow
def test_grid_equals_a_brute_force_oracle(predictor, run):
    """A drive of 0.15 m and 0.03 rad per second, a frame a second (the run's images in turn): the ROIs of
    consecutive frames overlap, and by the last frame the age limit has dropped three frames and the window,
    1.5 m wide, has left others behind."""
    size, res, max_age = 30, 0.05, 10.0
    engine = StreamEngine(predictor, StreamConfig(grid_size=size, resolution=res, max_age=max_age))
    images = [run.load_image(i) for i in range(run.frame_id.size)]
    results = []
    for k in range(14):
        for t in (k - 0.5, k):
            engine.submit_odometry(t, 0.15 * t, 0.02 * t, 0.03 * t)
        engine.submit_frame(float(k), images[k % len(images)])
        results += engine.process_pending()
    assert [r.frame_id for r in results] == list(range(14))
    fused = 0
    for n in (6, 10, 14):  # the snapshot each result carries, against the frames up to it
        r = results[n - 1]
        index, mean, std, count = oracle(results[:n], r.stamp, (r.pose[0], -r.pose[1]), size, res, max_age)
        np.testing.assert_array_equal(r.grid.cell_index, index)
        np.testing.assert_allclose(r.grid.origin, np.array(index) * res)
        np.testing.assert_array_equal(r.grid.count, count)
        np.testing.assert_allclose(r.grid.mean, mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(r.grid.std, std, rtol=1e-12, atol=1e-12)
        fused += int((count > 1).sum())
    assert fused > 0  # cells fused from several frames, not just copied
    last = results[-1]
    lo = last.grid.origin
    hi = lo + size * res
    alive = [r for r in results if last.stamp - r.stamp <= max_age]
    corners = [r.rectangles.reshape(-1, 2) for r in alive]
    outside = [c for c in corners if np.any((c.max(axis=0) < lo) | (c.min(axis=0) > hi))]
    assert len(alive) == 11 and len(outside) > 0  # the age limit and the window's shift both at work
    assert engine.grid() is last.grid


def test_grid_weights_and_window_by_hand():
    g = LocalGrid(size=4, resolution=1.0, max_age=10.0, min_std=0.5)
    g.update(0.0, (0.2, 0.2), [np.array([[0, 0], [1, 1]]), np.array([[5, 5]])], [1.0, 9.0], [1.0, 2.0])
    s = g.update(1.0, (0.2, 0.2), [np.array([[0, 0]]), np.array([[1, 1]])], [4.0, 7.0], [0.1, np.nan])
    np.testing.assert_array_equal(s.cell_index, [-2, -2])  # floor(0.2) - 4 // 2
    cell = s.mean[2, 2]  # lattice (0, 0): weights 1 and 1/0.5^2 (the std floored)
    assert cell == pytest.approx((1.0 + 4.0 * 4.0) / 5.0) and s.std[2, 2] == pytest.approx(math.sqrt(1 / 5))
    assert s.count[3, 3] == 1 and s.mean[3, 3] == 1.0 and g.skipped == 1  # the NaN std left out
    assert np.isnan(s.mean[0, 0]) and s.count.sum() == 3  # (5, 5) is outside the window
    s = g.update(2.0, (4.0, 4.9), [], [], [])  # the window moves by whole cells, to (2, 2)..(5, 5)
    np.testing.assert_array_equal(s.cell_index, [2, 2])
    np.testing.assert_array_equal(s.origin, [2.0, 2.0])
    assert s.count.sum() == 1 and s.mean[3, 3] == 9.0 and s.std[3, 3] == 2.0
    s = g.update(3.0, (0.9, 0.0), [], [], [])  # back: the cells left behind come back, still alive
    assert s.count.sum() == 3 and s.mean[2, 2] == pytest.approx(17.0 / 5.0)
    s = g.update(10.5, (0.9, 0.0), [], [], [])  # frame 0 is 10.5 s old: out of the fusion
    assert s.count.sum() == 1 and s.mean[2, 2] == 4.0 and s.std[2, 2] == 0.5 and s.stamp == 10.5
    X, Y = s.cell_centres()
    assert (X[2, 2], Y[2, 2]) == (0.5, 0.5)
    assert cells_in_quad(np.array([[0, 0], [2, 0], [2, 1], [0, 1]]), 1.0).tolist() == [[0, 0], [1, 0]]


def test_occupancy_mapping():
    v = np.array([0.2, 0.7, 1.2, 0.95, -1.0, 5.0, np.nan, 0.45])
    occ = occupancy(v, (0.2, 1.2))
    assert occ.dtype == np.int8
    assert occ.tolist() == [0, 50, 100, 75, 0, 100, -1, 25]
    with pytest.raises(InputError, match=r"lo < hi, got \(1\.0, 1\.0\)"):
        occupancy(v, (1.0, 1.0))
    g = LocalGrid(size=2, resolution=1.0)
    s = g.update(0.0, (0.5, 0.5), [np.array([[0, 0]])], [1.2], [0.5])
    cost, std = s.occupancy((0.2, 1.2))
    assert cost.tolist() == [[-1, -1], [-1, 100]] and std.tolist() == [[-1, -1], [-1, 50]]


# ---- the queue and its counters ----------------------------------------------------------------------------


@slow
def test_a_burst_drops_the_oldest_frames(predictor, run):
    drops, results = [], []
    engine = StreamEngine(predictor, StreamConfig(queue_size=3), on_result=results.append, on_drop=drops.append)
    image = run.load_image(0)
    engine.submit_odometry(0.0, 0.0, 0.0, 0.0)
    engine.submit_odometry(5.0, 1.0, 0.0, 0.0)
    for k in range(10):
        engine.submit_frame(0.1 * k, image)
        st = engine.stats()
        assert st.queued == min(k + 1, 3) and st.received == k + 1
    assert [d.frame_id for d in drops] == list(range(7)) and {d.reason for d in drops} == {"queue_full"}
    assert "pushed out by frame 3" in drops[0].detail
    handled = engine.process_pending()
    assert [r.frame_id for r in handled] == [7, 8, 9] and results == handled
    st = engine.stats()
    assert (st.received, st.processed, st.dropped["queue_full"], st.queued, st.in_flight) == (10, 3, 7, 0, 0)
    assert st.received == st.processed + st.dropped_total
    assert st.timings["latency"].n == 3 and st.timings["latency"].median >= st.timings["image_stages"].median
    assert [d.frame_id for d in engine.recent_drops()] == list(range(7))
    assert "received 10, processed 3, dropped 7 (queue_full 7)" in st.summary()


@slow
def test_the_worker_thread_delivers_the_same_numbers(predictor, run, streamed):
    results, done = [], threading.Event()

    def on_result(r):
        results.append(r)
        if len(results) == 2:
            done.set()
        raise RuntimeError("a callback that fails")  # logged and counted, the worker goes on

    with StreamEngine(predictor, StreamConfig(queue_size=8), on_result=on_result) as engine:
        feeder = threading.Thread(target=feed_run, args=(engine, run, [0, 1]), kwargs={"sync": False})
        with pytest.raises(RuntimeError, match="worker thread is running"):
            engine.process_pending()
        feeder.start()
        feeder.join()
        assert done.wait(60)
    assert not engine.running
    np.testing.assert_array_equal([r.mean for r in results], [r.mean for r in streamed[:2]])
    assert engine.stats().callback_errors == 2


# ---- bad input ---------------------------------------------------------------------------------------------


@slow
def test_bad_stamps_and_values_are_refused_clearly(predictor):
    engine = StreamEngine(predictor)
    engine.submit_odometry(2.0, 0.0, 0.0, 0.0)
    with pytest.raises(InputError, match=r"odometry: stamp 1\.5 s is before the previous odometry stamp 2\.0 s"):
        engine.submit_odometry(1.5, 0.0, 0.0, 0.0)
    with pytest.raises(InputError, match=r"frame: stamp nan is not a finite time in seconds"):
        engine.submit_frame(float("nan"), b"")
    with pytest.raises(InputError, match=r"imu: stamp inf is not a finite time"):
        engine.submit_imu(float("inf"), 1.0)
    with pytest.raises(InputError, match=r"frame: stamp '3' is not a finite time"):
        engine.submit_frame("3", b"")
    with pytest.raises(InputError, match=r"odometry: z=nan at stamp 3\.0 s: expected a finite number"):
        engine.submit_odometry(3.0, float("nan"), 0.0, 0.0)
    with pytest.raises(InputError, match=r"imu: az=None at stamp 3\.0 s"):
        engine.submit_imu(3.0, None)
    engine.submit_frame(4.0, b"x")
    with pytest.raises(InputError, match=r"frame: stamp 3\.9 s is before the previous frame stamp 4\.0 s"):
        engine.submit_frame(3.9, b"x")
    with pytest.raises(InputError, match=r"frame: expected an RGB uint8 array .* got list"):
        engine.submit_frame(5.0, [[0]])
    st = engine.stats()
    assert st.refused == {"frame": 4, "odometry": 2, "imu": 2} and st.received == 1 and st.odometry == 1
    with pytest.raises(InputError, match=r"field 'queue_size' must be an integer >= 1, got 0"):
        StreamConfig(queue_size=0)
    with pytest.raises(InputError, match=r"field 'max_age' must be a finite number > 0, got nan"):
        StreamConfig(max_age=float("nan"))
    with pytest.raises(InputError, match=r"'odom_horizon' \(1\.0\) must exceed 'odom_wait' \(2\.0\)"):
        StreamConfig(odom_wait=2.0, odom_horizon=1.0)


@slow
def test_bad_frames_are_counted_and_the_engine_goes_on(predictor, run):
    engine = StreamEngine(predictor, StreamConfig(queue_size=8))
    data = run.image_path(0).read_bytes()
    engine.submit_odometry(0.0, 0.0, 0.0, 0.0)
    engine.submit_odometry(9.0, 1.0, 0.0, 0.0)
    engine.submit_frame(1.0, data[:600], frame_id="cut")  # a JPEG cut inside its headers
    engine.submit_frame(2.0, b"not an image", frame_id="junk")
    engine.submit_frame(3.0, np.zeros((10, 10, 3), np.uint8), frame_id="small")
    engine.submit_frame(4.0, np.zeros((1080, 1920), np.uint8), frame_id="gray")
    engine.submit_frame(5.0, data, frame_id="good")
    by_id = {o.frame_id: o for o in engine.process_pending()}
    assert isinstance(by_id.pop("good"), StreamResult)
    assert {o.reason for o in by_id.values()} == {"bad_frame"}
    assert "expected an RGB uint8 image of shape (H, W, 3)" in by_id["gray"].detail
    assert by_id["junk"].detail.startswith("frame 'junk' (stamp 2.0 s): cannot decode image")
    assert "cannot decode" in by_id["cut"].detail
    assert by_id["small"].detail.startswith("stream frame small: image is 10 x 10 pixels")
    st = engine.stats()
    assert st.dropped["bad_frame"] == 4 and st.processed == 1 and st.received == st.processed + st.dropped_total


@slow
def test_reset_starts_the_stream_again(predictor, run):
    engine = StreamEngine(predictor)
    feed_run(engine, run, frames=[0, 1])
    assert engine.grid().count.sum() > 0
    engine.submit_frame(1e6, b"x")
    engine.reset()
    assert engine.grid().count.sum() == 0 and engine.stream_time is None
    assert engine.recent_drops()[-1].reason == "reset"
    engine.submit_odometry(0.0, 0.0, 0.0, 0.0)  # earlier stamps are accepted again
    assert engine.stats().received == 3


# ---- a speed-aware model -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def speed_predictor(trained, tmp_path_factory):
    """The `trained` model refitted with the window speed as its last feature (as features.speed=true does)."""
    from tcp.experiment import build_stages, with_speed
    from tcp.model.gated import GatedModel
    from tcp.model.speed import META_KEY, SpeedInput
    from tests.helpers import compose_hydra

    cfg = compose_hydra("data=sim_small", "features.speed=true")
    samples = with_speed(trained["samples"])
    model = GatedModel(build_stages(cfg)["regressor"], min_class_samples=4, gated=True)
    model.fit(samples.X, samples.y, trained["label"])
    meta = {
        **trained["meta"],
        "feature_names": list(samples.feature_names),
        META_KEY: SpeedInput.from_speeds(samples.speed).to_meta(),
    }
    return Predictor.load(model.save(tmp_path_factory.mktemp("stream-speed") / "model.npz", meta=meta))


@slow
def test_a_speed_aware_model_gets_the_odometrys_speed(speed_predictor, run):
    assert speed_predictor.speed_input is not None
    image = run.load_image(2)
    engine = StreamEngine(speed_predictor, StreamConfig(queue_size=4))
    engine.submit_odometry(0.0, 0.0, 0.0, 0.0)
    engine.submit_odometry(1.0, 0.12, 0.05, 0.0)  # no twist: the finite difference, 0.13 m/s
    engine.submit_frame(0.5, image, frame_id="fd")
    engine.submit_odometry(2.0, 0.3, 0.05, 0.0, speed=0.2)
    engine.submit_odometry(3.0, 0.5, 0.05, 0.0, speed=0.3)
    engine.submit_frame(2.25, image, frame_id="twist")
    engine.submit_odometry(4.0, 0.5, 0.05, 0.0)  # standing still: no speed > 0
    engine.submit_odometry(5.0, 0.5, 0.05, 0.0)
    engine.submit_frame(4.5, image, frame_id="still")
    fd, twist, still = engine.process_pending()
    assert fd.speed == pytest.approx(0.13) and twist.speed == pytest.approx(0.225)
    for r in (fd, twist):
        offline = speed_predictor(image, speed=r.speed)
        np.testing.assert_array_equal(r.mean, offline.mean)
        np.testing.assert_array_equal(r.std, offline.std)
    assert still.reason == "no_speed" and "the odometry's speed must be a finite speed > 0" in still.detail
    assert "frame 'still' (stamp 4.5 s)" in still.detail
