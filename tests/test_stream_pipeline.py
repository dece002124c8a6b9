"""The streaming engine's pipelining (issue 31, item 5): a frame's image side (decode, image stages, a
speed-blind model's regressor) runs as it leaves the queue, before its pose is known; only the speed of a
speed-aware model, the ROI rectangles and the grid wait for the pose. The numbers, the drop reasons and the
counters stay those of the engine that waited first."""

import threading

import numpy as np
import pytest

from tcp.online.stream import Dropped, StreamConfig, StreamEngine, StreamResult
from tcp.online.streamstats import STAGES
from tests.test_stream import predictor, run, speed_predictor  # noqa: F401  (the fixtures)

slow = pytest.mark.slow


class Recording:
    """A predictor that records, at each ``extract``, how many odometry samples the engine held, and sets
    ``extracted`` once it returns."""

    def __init__(self, model):
        self._predictor = model
        self.engine = None
        self.odometry_at_extract = []
        self.extracted = threading.Event()

    def __getattr__(self, name):
        return getattr(self._predictor, name)

    def extract(self, *args, **kwargs):
        self.odometry_at_extract.append(self.engine.stats().odometry)
        out = self._predictor.extract(*args, **kwargs)
        self.extracted.set()
        return out


def recording_engine(model, **config):
    rec = Recording(model)
    rec.engine = engine = StreamEngine(rec, StreamConfig(**config))
    return rec, engine


def stages_within_latency(r: StreamResult) -> bool:
    """The stages run one after another within the latency: their sum cannot exceed it."""
    return set(r.timings) == set(STAGES) and sum(r.timings[k] for k in STAGES if k != "latency") <= r.latency


@slow
def test_the_image_side_runs_before_the_pose_comes(predictor, run):  # noqa: F811
    rec, engine = recording_engine(predictor, queue_size=1)
    image = run.load_image(1)
    engine.submit_odometry(10.0, 0.0, 0.0, 0.0)
    engine.submit_frame(10.2, image, frame_id="a")
    assert engine.step() is None  # taken, its image side done, its pose awaited
    assert rec.odometry_at_extract == [1]
    st = engine.stats()
    assert (st.queued, st.in_flight, st.dropped_total) == (0, 1, 0)
    engine.submit_frame(10.25, image, frame_id="b")  # queued behind it: the frame taken is not pushed out
    engine.submit_frame(10.3, image, frame_id="c")  # pushes b out of the queue of one
    assert engine.step() is None and len(rec.odometry_at_extract) == 1  # the queue waits behind a
    st = engine.stats()
    assert (st.queued, st.in_flight, st.dropped["queue_full"]) == (1, 1, 1)
    assert engine.recent_drops()[0].frame_id == "b"
    engine.submit_odometry(10.4, 0.4, 0.0, 0.0)
    a, c = engine.process_pending()
    assert (a.frame_id, c.frame_id) == ("a", "c")
    np.testing.assert_allclose(a.pose, [0.2, 0.0, 0.0])
    np.testing.assert_allclose(c.pose, [0.3, 0.0, 0.0])
    offline = predictor(image)
    for r in (a, c):
        np.testing.assert_array_equal(r.mean, offline.mean)
        np.testing.assert_array_equal(r.std, offline.std)
        assert stages_within_latency(r)
    assert a.timings["pose_wait"] > 0 and rec.odometry_at_extract == [1, 2]
    st = engine.stats()
    assert (st.received, st.processed, st.queued, st.in_flight) == (3, 2, 0, 0)
    assert st.timings["pose_wait"].n == 2


@slow
def test_drops_while_the_pose_is_awaited(predictor, run):  # noqa: F811
    rec, engine = recording_engine(predictor, queue_size=4, odom_wait=0.5)
    image = run.load_image(0)
    engine.submit_odometry(10.0, 0.0, 0.0, 0.0)
    engine.submit_frame(10.2, image, frame_id="late")
    assert engine.process_pending() == []
    engine.submit_imu(10.71, 1.0)  # past the wait: dropped no_odometry, after its image side ran
    (late,) = engine.process_pending()
    assert isinstance(late, Dropped) and late.reason == "no_odometry" and "within 0.5 s" in late.detail
    assert len(rec.odometry_at_extract) == 1
    engine.submit_frame(10.8, b"not an image", frame_id="junk")  # bad bytes: bad_frame, whatever the pose
    (junk,) = engine.process_pending()
    assert junk.reason == "bad_frame" and "cannot decode" in junk.detail
    engine.submit_frame(10.9, image, frame_id="ended")
    (ended,) = engine.process_pending(flush=True)  # the stream ended before it left the queue: not computed
    assert ended.reason == "no_odometry" and "ended" in ended.detail and len(rec.odometry_at_extract) == 1
    engine.submit_frame(11.0, image, frame_id="held")
    assert engine.process_pending() == [] and engine.stats().in_flight == 1
    engine.submit_frame(11.1, image, frame_id="queued")
    engine.reset()  # the frame taken and the one queued: both dropped reset, the taken first
    assert [(d.frame_id, d.reason) for d in engine.recent_drops()[-2:]] == [("held", "reset"), ("queued", "reset")]
    st = engine.stats()
    assert (st.received, st.processed, st.queued, st.in_flight) == (5, 0, 0, 0)
    assert (st.dropped["no_odometry"], st.dropped["bad_frame"], st.dropped["reset"]) == (2, 1, 2)
    assert st.received == st.processed + st.dropped_total


@slow
def test_the_worker_computes_the_image_side_before_the_odometry(predictor, run):  # noqa: F811
    results, got = [], threading.Event()

    def on_result(r):
        results.append(r)
        got.set()

    rec = Recording(predictor)
    rec.engine = engine = StreamEngine(rec, StreamConfig(), on_result=on_result)
    image = run.load_image(2)
    with engine:
        engine.submit_odometry(0.0, 0.0, 0.0, 0.0)
        engine.submit_frame(0.1, image, frame_id=7)
        assert rec.extracted.wait(60)  # with no odometry at or after 0.1 s yet
        st = engine.stats()
        assert (st.processed, st.queued, st.in_flight) == (0, 0, 1)
        engine.submit_odometry(0.2, 0.2, 0.0, 0.0)
        assert got.wait(60)
    (r,) = results
    assert rec.odometry_at_extract == [1] and r.frame_id == 7
    np.testing.assert_allclose(r.pose, [0.1, 0.0, 0.0])
    np.testing.assert_array_equal(r.mean, predictor(image).mean)
    assert r.timings["pose_wait"] > 0 and stages_within_latency(r)


@slow
def test_a_speed_aware_model_regresses_once_the_pose_comes(speed_predictor, run):  # noqa: F811
    rec, engine = recording_engine(speed_predictor)
    image = run.load_image(2)
    engine.submit_odometry(0.0, 0.0, 0.0, 0.0, speed=0.2)
    engine.submit_frame(0.25, image, frame_id="s")
    assert engine.step() is None and rec.odometry_at_extract == [1]
    engine.submit_odometry(1.0, 0.3, 0.0, 0.0, speed=0.3)
    (r,) = engine.process_pending()
    assert r.speed == pytest.approx(0.225)  # the twist's speed interpolated at the stamp
    offline = speed_predictor(image, speed=r.speed)
    np.testing.assert_array_equal(r.mean, offline.mean)
    np.testing.assert_array_equal(r.std, offline.std)
    assert stages_within_latency(r) and r.timings["pose_wait"] > 0
