"""Parallel work (issue 12): tcp's exceptions survive the trip back from worker processes, a joblib
sweep's jobs build their frames with a pool they can start (or in-process), and concurrent builders of
a cache entry wait on a file lock instead of racing."""

from __future__ import annotations

import importlib
import inspect
import json
import os
import pickle
import pkgutil
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tcp
from tcp.data.dataset import build_samples
from tcp.data.runlog import RunLogWriter
from tcp.core.errors import InputError, TcpError
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry
from tests.helpers import sim_small_pipeline


# -- exceptions survive pickling -------------------------------------------------------------------
def _all_tcp_error_classes():
    """Every TcpError subclass defined anywhere in the package (all modules imported first), so that a
    new one is covered without editing this test."""
    for m in pkgutil.walk_packages(tcp.__path__, "tcp."):
        importlib.import_module(m.name)

    def subclasses(c):
        for s in c.__subclasses__():
            yield s
            yield from subclasses(s)

    return sorted(set(subclasses(TcpError)) | {TcpError}, key=lambda c: f"{c.__module__}.{c.__qualname__}")


def _example(cls):
    """An instance of ``cls`` built from its constructor's signature: each parameter gets a distinct value."""
    args = []
    for i, p in enumerate(inspect.signature(cls.__init__).parameters.values()):
        if i == 0 or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        args.append(f"<{p.name} {i}>" if i % 2 else i * 7)
    return cls(*args) if args else cls("<message>")


@pytest.mark.parametrize("cls", _all_tcp_error_classes(), ids=lambda c: c.__qualname__)
def test_every_tcp_error_round_trips_through_pickle(cls):
    e = _example(cls)
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is cls
    assert str(back) == str(e) and back.args == e.args
    assert vars(back) == vars(e)  # source, frame_id, reason, ...


def test_the_known_error_classes_are_discovered():
    names = {c.__qualname__ for c in _all_tcp_error_classes()}
    assert {"TcpError", "InputError", "ConfigError", "FrameError", "CompareError"} <= names


# -- a bad image in a worker process keeps its name ------------------------------------------------
N_FRAMES = 12  # above the in-process threshold of the frame pool (8 jobs)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    """A run log of N_FRAMES noise frames (JPEG) driven straight at 0.3 m/s: every frame is paired."""
    return _noise_log(tmp_path_factory.mktemp("parallel") / "run", thesis_calibration(), seed=0, name="unit")


@pytest.fixture(scope="module")
def pipeline():
    return sim_small_pipeline()


BAD_IMAGES = {
    "empty": lambda data: b"",
    "truncated": lambda data: data[:300],  # the JPEG header only, no scan data
    "garbage": lambda data: b"\xff\xd8\xff" + bytes(range(256)) * 8,
}


def _with_bad_image(small_log, tmp_path, kind):
    run = shutil.copytree(small_log, tmp_path / "run")
    f = run / "images" / "000005.jpg"
    f.write_bytes(BAD_IMAGES[kind](f.read_bytes()))
    return run


@pytest.mark.parametrize("workers", [1, 2], ids=["in-process", "two-workers"])
@pytest.mark.parametrize("kind", sorted(BAD_IMAGES))
def test_bad_image_names_image_and_frame(small_log, pipeline, tmp_path, kind, workers):
    run = _with_bad_image(small_log, tmp_path, kind)
    stages, cfgs, pairing = pipeline
    with pytest.raises(InputError, match=r"images/000005\.jpg \(frame 5\): cannot decode image"):
        build_samples([run], stages, cfgs, pairing, workers=workers, progress=False, use_cache=False)


def test_wrong_size_image_under_two_workers_names_image_and_frame(small_log, pipeline, tmp_path):
    import cv2

    run = shutil.copytree(small_log, tmp_path / "run")
    ok, jpg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    (run / "images" / "000005.jpg").write_bytes(jpg.tobytes())
    stages, cfgs, pairing = pipeline
    with pytest.raises(
        InputError, match=r"images/000005\.jpg \(frame 5\): image is 64x48, calibration expects 1920x1080"
    ):
        build_samples([run], stages, cfgs, pairing, workers=2, progress=False, use_cache=False)


def test_good_log_under_two_workers_matches_in_process(small_log, pipeline):
    stages, cfgs, pairing = pipeline
    one = build_samples([small_log], stages, cfgs, pairing, workers=1, progress=False, use_cache=False)
    two = build_samples([small_log], stages, cfgs, pairing, workers=2, progress=False, use_cache=False)
    assert len(one) == 2 * N_FRAMES
    np.testing.assert_array_equal(one.X, two.X)
    np.testing.assert_array_equal(one.top_cd, two.top_cd)


def _log_with_camera_height(root, height, seed):
    """A run log like ``small_log``'s with the camera ``height`` m above the ground (another calibration:
    other ROI polygons and patches) and noise frames of its own ``seed``."""
    from dataclasses import replace

    cal = thesis_calibration()
    cal = replace(cal, C=np.array([cal.C[0], -height, cal.C[2]]))
    return _noise_log(root, cal, seed)


def _noise_log(root, cal, seed, name=None):
    """N_FRAMES noise frames (JPEG) of ``seed`` through ``cal``, driven straight at 0.3 m/s."""
    w = RunLogWriter(root, name or root.name, cal, RobotGeometry(), image_format="jpg")
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    for i in range(N_FRAMES):
        w.add_frame(2.0 + 0.25 * i, img)
    t = np.arange(0, 30, 0.01)
    w.set_imu(t, 1.0 + 0.01 * rng.standard_normal(t.size), unit="g")
    tw = np.arange(0, 30, 0.1)
    w.set_wheels(tw, np.full(tw.size, 0.3 / 0.105), np.full(tw.size, 0.3 / 0.105))
    return w.close()


def test_one_pool_serves_every_run_of_a_build_with_each_runs_camera(small_log, pipeline, tmp_path, monkeypatch):
    """build_samples starts its frame workers once for all runs, and each run's frames still see that run's
    calibration: the samples equal those of each run built alone, in-process."""
    from concurrent.futures import ProcessPoolExecutor

    from tcp.data import perframe

    other = _log_with_camera_height(tmp_path / "higher", -thesis_calibration().C[1] + 0.15, seed=1)
    stages, cfgs, pairing = pipeline
    alone = [
        build_samples([r], stages, cfgs, pairing, workers=1, progress=False, use_cache=False)
        for r in (small_log, other)
    ]
    assert not np.array_equal(alone[0].roi_pixels, alone[1].roi_pixels)  # the cameras differ where the ROIs fall
    starts = []

    class Counted(ProcessPoolExecutor):
        def __init__(self, *a, **k):
            starts.append(k["max_workers"])
            super().__init__(*a, **k)

    monkeypatch.setattr(perframe, "ProcessPoolExecutor", Counted)
    both = build_samples([small_log, other], stages, cfgs, pairing, workers=2, progress=False, use_cache=False)
    assert starts == [2]
    for name in ("X", "roi_pixels", "y"):
        np.testing.assert_array_equal(getattr(both, name), np.concatenate([getattr(a, name) for a in alone]))
    K = both.top_cd.shape[2]  # the longer run's; the other's padded with -inf
    padded = [np.pad(a.top_cd, ((0, 0), (0, 0), (0, K - a.top_cd.shape[2])), constant_values=-np.inf) for a in alone]
    np.testing.assert_array_equal(both.top_cd, np.concatenate(padded))


def test_later_runs_are_read_once_in_the_read_ahead_thread(small_log, pipeline, tmp_path, monkeypatch):
    import threading

    from tcp.data import sources

    runs = [shutil.copytree(small_log, tmp_path / name) for name in ("a", "b", "c")]
    readers = []
    real = sources.read_runlog

    def spy(path, *a, **k):
        readers.append((Path(path).name, threading.current_thread().name.startswith("tcp-read-ahead")))
        return real(path, *a, **k)

    monkeypatch.setattr(sources, "read_runlog", spy)
    stages, cfgs, pairing = pipeline
    build_samples(runs, stages, cfgs, pairing, workers=1, progress=False, use_cache=False)
    assert sorted(readers) == [("a", False), ("b", True), ("c", True)]  # each once; all but the first ahead


def test_a_bad_later_run_read_ahead_fails_as_it_did_in_order(small_log, pipeline, tmp_path):
    """The runs after the first are read in a thread while the frames of the one before run: a run that does
    not read still fails the build with its own error, naming its file."""
    bad = shutil.copytree(small_log, tmp_path / "bad")
    (bad / "imu.csv").write_text("t,az\n0.0,1.0\n0.01,x\n")
    stages, cfgs, pairing = pipeline
    with pytest.raises(InputError, match=r"bad/imu\.csv: row 3, column 'az': cannot parse 'x'"):
        build_samples([small_log, bad], stages, cfgs, pairing, workers=1, progress=False, use_cache=False)


# -- nested parallelism: a joblib (loky) job builds its frames ------------------------------------
def _samples_in_a_job(run, stages, cfgs, pairing, workers):
    s = build_samples([run], stages, cfgs, pairing, workers=workers, progress=False, use_cache=False)
    return s.X, s.top_cd


@pytest.mark.slow  # joblib jobs that start process pools
def test_frames_of_a_joblib_job_with_a_pool_and_in_process(small_log, pipeline):
    from joblib import Parallel, delayed

    stages, cfgs, pairing = pipeline
    ref = build_samples([small_log], stages, cfgs, pairing, workers=1, progress=False, use_cache=False)
    # two jobs at once, as hydra/launcher=joblib runs a sweep: one asks for a pool of 2, one for the default
    # (the timeout: on a broken inner pool, a job can hang in the pool's shutdown instead of failing)
    out = Parallel(n_jobs=2, timeout=300)(
        delayed(_samples_in_a_job)(small_log, stages, cfgs, pairing, w) for w in (2, None)
    )
    for X, top_cd in out:
        np.testing.assert_array_equal(X, ref.X)
        np.testing.assert_array_equal(top_cd, ref.top_cd)


def _simulate_in_a_job(out, workers):
    from tcp.sim import SimConfig, simulate_dataset

    paths = simulate_dataset(
        SimConfig(n_runs=2, frames_per_run=2, lateral_extent=2.6), out, progress=False, workers=workers
    )
    return [(p / "imu.csv").read_bytes() for p in paths]


@pytest.mark.slow  # joblib jobs that start process pools
def test_simulator_pool_starts_inside_a_joblib_job(tmp_path):
    from joblib import Parallel, delayed

    ref = _simulate_in_a_job(tmp_path / "ref", 1)
    out = Parallel(n_jobs=2, timeout=300)(delayed(_simulate_in_a_job)(tmp_path / f"job{i}", 2) for i in range(2))
    assert out == [ref, ref]


def test_worker_allowance_inside_a_joblib_job_is_its_share_of_the_cores():
    from joblib import Parallel, cpu_count, delayed

    from tcp.core.parallel import worker_allowance

    assert worker_allowance() == len(os.sched_getaffinity(0))
    shares = Parallel(n_jobs=2, timeout=300)(delayed(worker_allowance)() for _ in range(2))
    # joblib sets cores // n_jobs threads in its workers, or passes a limit set by the user through
    limits = [
        int(os.environ.get(v, max(cpu_count() // 2, 1)))
        for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    ]
    expected = max(1, min(len(os.sched_getaffinity(0)), *limits))
    assert shares == [expected, expected]


# -- THE ISSUE'S TEST: the README's parallel sweep on an empty cache -------------------------------
@pytest.mark.slow
def test_joblib_sweep_on_an_empty_cache_runs_both_jobs(tcp_exe, tmp_path):
    from mlflow.tracking import MlflowClient

    cache, sweep = tmp_path / "cache", tmp_path / "multirun"
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    r = subprocess.run(
        [
            tcp_exe,
            "train",
            "-m",
            "data=sim_small",
            "+data.sim.frames_per_run=30",  # the sweep's property (one build, one wait) needs no more frames
            "tnud.cd_gate=0.4,0.5",
            "hydra/launcher=joblib",
            f"tracking.uri={uri}",
            "tracking.experiment=joblib_sweep",
            "progress=false",
            f"hydra.sweep.dir={sweep}",
        ],
        cwd=tmp_path,
        env={**os.environ, "TCP_CACHE_DIR": str(cache)},
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert r.returncode == 0, f"{r.stdout[-3000:]}\n{r.stderr[-5000:]}"
    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([client.get_experiment_by_name("joblib_sweep").experiment_id])
    children = [x for x in runs if "mlflow.parentRunId" in x.data.tags]
    assert sorted(x.data.params["tnud.cd_gate"] for x in children) == ["0.4", "0.5"]
    assert all(x.info.status == "FINISHED" and np.isfinite(x.data.metrics["tnud.all.rmse"]) for x in children)
    reports = [json.loads((sweep / str(i) / "report.json").read_text()) for i in (0, 1)]
    # one job built the features; the other waited on the entry's lock and read them
    assert sorted(rep["cache"]["misses"] for rep in reports) == [0, 1], [rep["cache"] for rep in reports]
    # the pooled GP sees the same training set at both gates: fitted once, read from the fit cache once
    assert sum("pooled" in rep["fit_cache_hits"] for rep in reports) == 1, [rep["fit_cache_hits"] for rep in reports]
    # the simulator ran once: one complete entry, no build folder left behind
    entries = sorted(p.name for p in (cache / "sim").iterdir())
    assert len(entries) == 1 and (cache / "sim" / entries[0] / "COMPLETE").is_file(), entries


# -- file locks: concurrent builders of a cache entry wait, the entry appears complete -------------
BUILDER = """
import os, sys, time
from pathlib import Path

entry, counter, go = map(Path, sys.argv[1:4])
(go.parent / f"ready-{os.getpid()}").touch()
while not go.exists():  # start both builders at the same moment
    time.sleep(0.01)
{body}
"""

BUILD_ONCE = """
from tcp.core.io import file_lock, private_name

def build():
    with open(counter, "a") as f:
        f.write(f"{os.getpid()}\\n")
    tmp = private_name(entry)
    tmp.write_text("first half\\n")
    time.sleep(1.0)  # a reader now would find no entry, never half of one
    with open(tmp, "a") as f:
        f.write("second half\\n")
    tmp.rename(entry)

if not entry.is_file():
    with file_lock(entry):
        if not entry.is_file():  # another process may have built it while this one waited
            build()
print(entry.read_text(), end="")
"""

SIMULATE = """
import json
from tcp.sim.source import simulated_runs
from tcp.sim import SimConfig

runs = simulated_runs(SimConfig(n_runs=1, frames_per_run=4, lateral_extent=2.6), progress=False)
print(json.dumps([str(p) for p in runs]))
"""


def _two_builders(tmp_path, body, *, env=None, timeout=300):
    """Run ``body`` in two real processes released at the same moment; their (stdout, stderr)."""
    script = tmp_path / "builder.py"
    script.write_text(BUILDER.replace("{body}", body))
    args = [str(tmp_path / "entry.txt"), str(tmp_path / "counter.txt"), str(tmp_path / "go")]
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {})},
        )
        for _ in range(2)
    ]
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("ready-*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    (tmp_path / "go").touch()
    out = [p.communicate(timeout=timeout) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], out
    return out


@pytest.mark.slow  # two Python processes racing for a lock
def test_two_processes_building_one_entry_build_it_once(tmp_path):
    out = _two_builders(tmp_path, BUILD_ONCE)
    assert len((tmp_path / "counter.txt").read_text().split()) == 1  # one build
    assert [o for o, _ in out] == ["first half\nsecond half\n"] * 2  # both got the complete entry
    waits = [e for _, e in out if "waiting for" in e]
    assert len(waits) == 1 and str(tmp_path / "entry.txt") in waits[0], [e for _, e in out]
    assert not (tmp_path / "entry.txt.lock").exists()  # the lock file goes with its last holder
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no private file left


@pytest.mark.slow  # two Python processes racing for a lock
def test_two_processes_simulating_one_config_simulate_it_once(tmp_path):
    cache = tmp_path / "cache"
    out = _two_builders(tmp_path, SIMULATE, env={"TCP_CACHE_DIR": str(cache)})
    runs = [json.loads(o) for o, _ in out]
    assert runs[0] == runs[1] and len(runs[0]) == 1
    run = Path(runs[0][0])
    assert (run.parent / "COMPLETE").is_file() and len(list((run / "images").iterdir())) == 4
    assert sum("waiting for" in e for _, e in out) == 1, [e for _, e in out]
    assert sorted(p.name for p in (cache / "sim").iterdir()) == [run.parent.name]  # no build folder or lock left


def test_lock_wait_times_out_naming_the_entry_and_a_thread_may_retake_its_lock(tmp_path):
    from tcp.core.errors import LockTimeout
    from tcp.core.io import file_lock

    entry = tmp_path / "entry"
    caught = []

    def other_thread():
        try:
            with file_lock(entry, timeout=0.3):
                caught.append("acquired")
        except LockTimeout as e:
            caught.append(e)

    with file_lock(entry):
        with file_lock(entry):  # re-entrant in the holding thread
            t = threading.Thread(target=other_thread)
            t.start()
            t.join(30)
    assert len(caught) == 1 and isinstance(caught[0], LockTimeout), caught
    assert str(entry) in str(caught[0]) and "still being built by another process" in str(caught[0])
    with file_lock(entry, timeout=0.3):  # released: free again
        pass
