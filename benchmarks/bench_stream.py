"""The streaming engine on one core: latency at the thesis's camera rate and under overload, memory over a long
drive (issue 31, item 5).

    .venv/bin/python benchmarks/bench_stream.py [--thesis-frames 24] [--time-scale 1] [--overload-seconds 20]
                                                [--drive-minutes 10] [--memory-fps 2] [--cpu 0]

Frames: 1920 x 1080 JPEG frames rendered by the simulator (``sim_small_config()``, ``--frames`` of them), their
bytes handed to :meth:`tcp.online.stream.StreamEngine.submit_frame` in turn; the model is fitted on that run as
the test suite's ``trained`` fixture fits it (default stages; a GP on that run's few samples), or ``--model``
(then ``--run-dir`` gives frames of its camera). The drive: straight ahead at the run's speed, odometry at
``--odom-rate`` Hz (with the twist's speed), IMU at 100 Hz; every stamp is stream time.

Phases, each in this one process, pinned to one core (``taskset``; numpy, OpenCV and torch with one thread):

``offline``
    the per-frame path of ``tcp predict`` on the same frames: ``cv2.imdecode`` then
    :meth:`Predictor.__call__ <tcp.online.predictor.Predictor.__call__>` (bench_frame.py's "decoding included"
    path plus the regressor), timed back to back before and after the streaming phases, pooled; and, as a
    control, one frame per thesis-rate period with the core idle in between, as the engine's is.
``thesis rate``
    the worker thread fed in real time (``--time-scale`` > 1 runs the clock faster, and says so) with a
    frame per 0.5 m at the run's speed (the thesis's d_s): latency from ``submit_frame`` to the grid updated.
``overload``
    30 frames/s (the issue's overload) and 60 frames/s (``--overload-fps``) in real time for
    ``--overload-seconds``: drops (drop-oldest, the default queue of one frame) and the latency of the frames computed.
``memory``
    a ``--drive-minutes`` drive in stream time, fed as fast as it computes in the synchronous mode, at
    ``--memory-fps`` frames per second of stream time (every frame computed): the resident set size
    (``/proc/self/statm``) and tracemalloc's traced memory (numpy's buffers included) each minute, and
    ``ru_maxrss``.

The queue stage is the time from submission to the frame's leaving the queue (waiting for the frame ahead of
it); pose_wait is what remains of the wait for an odometry sample at or after its stamp once the image side
(decode, image stages, a speed-blind regressor) is done: a frame is submitted at its own stamp here, so its
pose comes up to one odometry period later, mostly while its image stages run. Latency figures are
wall-clock; on a shared machine they carry its load (printed). The goal is checked against the offline median
back to back (the issue's line) and, like for like, against the offline median spaced as the thesis rate.
"""

from __future__ import annotations

import sys

from common import cpu_name, pin_to_one_core  # noqa: E402  (standard library only: before numpy)

pin_to_one_core(__file__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import heapq  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

cv2.setNumThreads(1)
torch.set_num_threads(1)

from tcp.data.images import decode_image_bytes  # noqa: E402
from tcp.data.runlog import read_runlog  # noqa: E402
from tcp.online.predictor import Predictor  # noqa: E402
from tcp.online.stream import StreamConfig, StreamEngine  # noqa: E402

FRAME_SPACING_M = 0.5  # the thesis's d_s: a frame per 0.5 m of travel
IMU_RATE = 100.0
GOAL_MS = 20.0  # thesis-rate p95 at most the offline median + 20 ms


def simulate(n_frames, out_dir) -> Path:
    from tcp.sim import sim_small_config, simulate_run

    return simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=int(n_frames)), 0, out_dir)


def fit_model(run_path, out_dir) -> Path:
    """A model fitted and saved on one run, as the test suite's ``trained`` fixture makes it (default stages)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.cli import conf_dir
    from tcp.core import plugins
    from tcp.data.dataset import build_samples
    from tcp.experiment import STAGE_KINDS, build_stages
    from tcp.model.gated import GatedModel

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    stage_cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    pairing = OmegaConf.to_container(cfg.pairing)
    samples = build_samples([run_path], stages, stage_cfgs, pairing, workers=1, progress=False)
    label = samples.labels(stages["tnud"])
    model = GatedModel(stages["regressor"], min_class_samples=4, gated=True).fit(samples.X, samples.y, label)
    run = read_runlog(run_path)
    meta = {
        "stages": stage_cfgs,
        "regressor": OmegaConf.to_container(cfg.regressor, resolve=True),
        "tnud_enabled": True,
        "calibration": run.calibration.to_dict(),
        "robot": run.robot.to_dict(),
        "feature_names": list(samples.feature_names),
        "combine": cfg.pairing.combine,
    }
    return model.save(Path(out_dir) / "model.npz", meta=meta)


# ---- the drive -------------------------------------------------------------------------------------------


def ticks(rate, duration, kind, order):
    """(stamp, order, kind, k) at ``rate`` Hz over ``[0, duration)``."""
    n = int(np.ceil(duration * rate))
    for k in range(n):
        yield (k / rate, order, kind, k)


def drive(duration, frame_rate, odom_rate, imu_rate=IMU_RATE):
    """The events of a straight drive, in stamp order (frames last at equal stamps: they wait for the pose)."""
    return heapq.merge(
        ticks(odom_rate, duration + 1.0, "odom", 0),
        ticks(imu_rate, duration, "imu", 1),
        ticks(frame_rate, duration, "frame", 2),
    )


def submit(engine, event, frames, speed, t0=0.0):
    stamp, _, kind, k = event
    stamp += t0
    if kind == "odom":
        engine.submit_odometry(stamp, speed * stamp, 0.0, 0.0, speed=speed)
    elif kind == "imu":
        engine.submit_imu(stamp, 1.0 + 0.05 * np.sin(k))
    else:
        engine.submit_frame(stamp, frames[k % len(frames)], frame_id=k)
    return kind


def feed_realtime(engine, events, frames, speed, time_scale):
    """Submit each event when its stamp comes (``stamp / time_scale`` seconds after the start)."""
    start = time.perf_counter()
    for event in events:
        wait = start + event[0] / time_scale - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        submit(engine, event, frames, speed)


def run_live(predictor, frames, speed, frame_rate, duration, odom_rate, time_scale):
    """The worker thread fed in real time; returns ([(latency, timings)] of the frames computed, engine stats)."""
    results = []  # the timings only: a result carries its grid snapshot (three 200 x 200 arrays)
    engine = StreamEngine(predictor, StreamConfig(), on_result=lambda r: results.append((r.latency, r.timings)))
    n_frames = sum(1 for _ in ticks(frame_rate, duration, "frame", 2))
    with engine:
        feed_realtime(engine, drive(duration, frame_rate, odom_rate), frames, speed, time_scale)
        deadline = time.perf_counter() + 30
        while time.perf_counter() < deadline:  # the last frames still computing
            st = engine.stats()
            if st.processed + st.dropped_total >= n_frames:
                break
            time.sleep(0.05)
    return results, engine.stats()


# ---- memory ----------------------------------------------------------------------------------------------


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def run_memory(predictor, frames, speed, minutes, fps, odom_rate):
    """A long drive in the synchronous mode; returns rows (minute, frames processed, RSS, traced) and stats."""
    engine = StreamEngine(predictor, StreamConfig())
    tracemalloc.start()
    rows, next_minute = [], 0.0
    for event in drive(minutes * 60.0, fps, odom_rate):
        if event[0] >= next_minute:
            st = engine.stats()
            rows.append((next_minute / 60.0, st.processed, rss_bytes(), tracemalloc.get_traced_memory()[0]))
            next_minute += 60.0
        submit(engine, event, frames, speed)
        engine.process_pending()
    engine.process_pending(flush=True)
    st = engine.stats()
    if rows[-1][0] < minutes:
        rows.append((minutes, st.processed, rss_bytes(), tracemalloc.get_traced_memory()[0]))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return rows, peak, st


# ---- offline -----------------------------------------------------------------------------------------------


def offline_times(predictor, frames, runs, spacing=0.0) -> list:
    """Seconds of decode + Predictor per frame, back to back or one every ``spacing`` seconds (the core idle
    between, as the engine's is at the thesis rate)."""
    out = []
    for r in range(runs):
        data = frames[r % len(frames)]
        t = time.perf_counter()
        predictor(decode_image_bytes(data, "frame"))
        out.append(time.perf_counter() - t)
        if spacing:
            time.sleep(max(0.0, spacing - out[-1]))
    return out


def ms(v) -> str:
    return "-" if v is None else f"{v * 1e3:.1f} ms"


def pct(a, q):
    return float(np.percentile(a, q)) if len(a) else None


def latency_row(name, submitted, processed, dropped, lat):
    lat = np.asarray(lat)
    drops = ", ".join(f"{k} {v}" for k, v in dropped.items() if v) or "0"
    return (
        f"{name:<34} {submitted:>9} {processed:>9}  {drops:<22} {ms(pct(lat, 50)):>9} {ms(pct(lat, 95)):>9}"
        f" {ms(lat.max() if lat.size else None):>9}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="frames to simulate (default 8), looped")
    ap.add_argument("--model", type=Path, default=None, help="a model.npz (default: fitted on the simulated run)")
    ap.add_argument("--run-dir", type=Path, default=None, help="frames of this run log instead of simulated ones")
    ap.add_argument("--thesis-frames", type=int, default=24, help="frames at the thesis rate (default 24)")
    ap.add_argument("--time-scale", type=float, default=1.0, help="run the thesis-rate clock this much faster")
    ap.add_argument("--overload-seconds", type=float, default=20.0, help="seconds of each overload (default 20)")
    ap.add_argument(
        "--overload-fps",
        type=frame_rates,
        default="30,60",
        help="frame rates of the overload phases, comma-separated (default 30,60)",
    )
    ap.add_argument("--drive-minutes", type=float, default=10.0, help="the memory phase's drive (default 10)")
    ap.add_argument("--memory-fps", type=float, default=2.0, help="frames per second of the memory drive (default 2)")
    ap.add_argument("--odom-rate", type=float, default=50.0, help="odometry samples per second (default 50)")
    ap.add_argument("--offline-runs", type=int, default=20, help="offline frames timed before and after (default 20)")
    ap.add_argument(
        "--spaced-runs", type=int, default=10, help="offline frames timed at the thesis rate's spacing (default 10)"
    )
    ap.add_argument("--cpu", default="0", help="core to pin to with taskset (default 0)")
    ap.add_argument("--no-pin", action="store_true", help="do not re-execute under taskset")
    args = ap.parse_args(argv)

    m = {"load0": os.getloadavg()}
    with tempfile.TemporaryDirectory(prefix="tcp-bench-stream-") as tmp:
        run_path = args.run_dir or simulate(args.frames, Path(tmp) / "runs")
        model_path = args.model or fit_model(run_path, tmp)
        predictor = Predictor.load(model_path)
        run = read_runlog(run_path)
        frames = [run.image_path(i).read_bytes() for i in range(min(run.frame_id.size, args.frames))]
    m["model"] = "--model " + str(args.model) if args.model else "fitted on the simulated run"
    m["frames"] = len(frames)
    m["speed"] = speed = float(run.odom_s[-1] / (run.odom_t[-1] - run.odom_t[0]))
    m["thesis_rate"] = thesis_rate = speed / FRAME_SPACING_M
    m["size"] = decode_image_bytes(frames[0], "frame").shape[1::-1]
    offline_times(predictor, frames, 3)  # warm-up

    offline = offline_times(predictor, frames, args.offline_runs)
    live = (predictor, frames, speed)
    m["thesis"] = run_live(*live, thesis_rate, args.thesis_frames / thesis_rate, args.odom_rate, args.time_scale)
    spacing = 1.0 / thesis_rate / args.time_scale
    m["spaced"] = offline_times(predictor, frames, args.spaced_runs, spacing)
    m["overload"] = [
        (fps, run_live(*live, fps, args.overload_seconds, args.odom_rate, 1.0)) for fps in args.overload_fps
    ]
    m["offline"] = offline + offline_times(predictor, frames, args.offline_runs)
    m["memory"] = run_memory(*live, args.drive_minutes, args.memory_fps, args.odom_rate)
    m["load1"] = os.getloadavg()
    report(args, m)
    return 0


def frame_rates(text) -> list:
    """``--overload-fps``: frame rates > 0 separated by commas."""
    try:
        rates = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        rates = []
    if not rates or not all(np.isfinite(r) and r > 0 for r in rates):
        raise argparse.ArgumentTypeError(f"expected frame rates > 0 separated by commas, got {text!r}")
    return rates


def report(args, m) -> None:
    """Print the tables of the measurements ``m``."""
    offline, spaced = m["offline"], m["spaced"]
    thesis = m["thesis"][0]
    W, H = m["size"]
    print(f"tcp streaming engine benchmark: {W}x{H} JPEG frames ({m['frames']} simulated, looped), model {m['model']}")
    print(
        f"cpu: {cpu_name()}, affinity {sorted(os.sched_getaffinity(0))} of {os.cpu_count()} cores; threads: "
        f"OMP={os.environ.get('OMP_NUM_THREADS')}, cv2={cv2.getNumThreads()}, torch={torch.get_num_threads()}"
    )
    l0, l1 = m["load0"], m["load1"]
    print(
        f"load average (1, 5, 15 min): before {l0[0]:.2f} {l0[1]:.2f} {l0[2]:.2f}, after {l1[0]:.2f} {l1[1]:.2f} {l1[2]:.2f}"
    )
    scale = "real time" if args.time_scale == 1 else f"its clock {args.time_scale:g}x faster than real time"
    print(
        f"drive: {m['speed']:.3f} m/s straight, odometry {args.odom_rate:g} Hz, IMU {IMU_RATE:g} Hz; thesis rate: a "
        f"frame per {FRAME_SPACING_M} m = {m['thesis_rate']:.3f} frames/s ({scale}); overloads in real time"
    )
    print(f"engine: {StreamConfig()}")
    print()
    print(f"{'phase':<38} {'submitted':>9} {'processed':>9}  {'dropped':<20} {'median':>9} {'p95':>9} {'max':>9}")
    print("-" * 110)
    print(latency_row("offline: decode + Predictor", len(offline), len(offline), {}, offline))
    print(latency_row("offline, spaced as the thesis rate", len(spaced), len(spaced), {}, spaced))
    live = [("thesis rate: submit -> grid", *m["thesis"])]
    live += [(f"{fps:g} frames/s: submit -> grid", *run) for fps, run in m["overload"]]
    for name, res, st in live:
        print(latency_row(name, st.received, st.processed, st.dropped, [lat for lat, _ in res]))
    print()
    stages = ("queue", "decode", "image_stages", "regressor", "pose_wait", "grid")
    print(f"{'stages, median / p95':<30}" + "".join(f"{k:>19}" for k in stages))
    for name, res, _ in live:
        cells = [f"{ms(pct([t[k] for _, t in res], 50))} / {ms(pct([t[k] for _, t in res], 95))}" for k in stages]
        print(f"{name.split(':')[0]:<30}" + "".join(f"{c:>19}" for c in cells))
    print()
    p95 = pct([lat for lat, _ in thesis], 95)
    for what, base in (("offline median", offline), ("spaced offline median (like for like)", spaced)):
        line = float(np.median(base)) + GOAL_MS / 1e3
        verdict = "met" if p95 is not None and p95 <= line else "NOT met"
        print(f"goal: thesis-rate p95 <= {what} + {GOAL_MS:.0f} ms = {ms(line)}: {verdict} ({ms(p95)})")
    for fps, (_, st) in m["overload"]:
        print(
            f"{fps:g} frames/s: {st.processed / args.overload_seconds:.1f} frames/s computed; received = processed + "
            f"dropped + still queued: {st.received} = {st.processed} + {st.dropped_total} + {st.queued + st.in_flight}"
        )
    rows, peak, mst = m["memory"]
    print()
    print(
        f"memory: a {args.drive_minutes:g}-minute drive of stream time at {args.memory_fps:g} frames/s, synchronous "
        f"mode: {mst.processed} frames computed, {int(args.drive_minutes * 60 * args.odom_rate)} odometry samples "
        f"({mst.odometry} kept at the end), {mst.imu} IMU samples"
    )
    print(f"{'minute':>8} {'frames':>8} {'RSS':>10} {'traced':>10}")
    for minute, n, rss, traced in rows:
        print(f"{minute:>8.0f} {n:>8} {rss / 2**20:>7.1f} MB {traced / 2**20:>7.2f} MB")
    print(
        f"from minute 1 to the end: RSS {(rows[-1][2] - rows[1][2]) / 2**20:+.1f} MB, traced "
        f"{(rows[-1][3] - rows[1][3]) / 2**20:+.2f} MB (peak {peak / 2**20:.1f} MB); "
        f"ru_maxrss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB (the whole process)"
    )


if __name__ == "__main__":
    sys.exit(main())
