"""Frames per second of building the samples of a small simulated data set, 1 worker and 2 workers.

    .venv/bin/python benchmarks/bench_dataset.py [--frames 32] [--repeats 2] [--workers 1 2]

Simulates one run of ``--frames`` frames (``tcp.sim.sim_small_config()``, 1920 x 1080 JPEG) into a
temporary folder, then times ``tcp.data.dataset.build_samples(..., use_cache=False)`` with the default
stages (ROI warps, TNUD, SFTA, amplitude) for each worker count: the wall time includes reading the run
log, the pairing and, with workers > 1, starting the worker processes (spawn), as a user sees it. Each
process uses one thread for numpy/OpenBLAS, OpenCV and torch; the benchmark is not pinned, so the
workers can use every core. Frames per second counts the frames that went through the image stages
(the paired frames). The load average is printed: the machine may be shared.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"  # inherited by the spawned workers

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

from tcp.data.dataset import build_samples  # noqa: E402
from tcp.stages.descriptor import Sfta  # noqa: E402
from tcp.stages.motion import AmplitudeDistance  # noqa: E402
from tcp.stages.roi import WheelTrackRoi  # noqa: E402
from tcp.stages.tnud import ContrastDistanceTnud  # noqa: E402


def default_stages():
    stages = {
        "roi": WheelTrackRoi(),
        "tnud": ContrastDistanceTnud(),
        "descriptor": Sfta(),
        "motion": AmplitudeDistance(),
    }
    cfgs = {
        "roi": {"name": "wheel_tracks"},
        "tnud": {"name": "contrast_distance"},
        "descriptor": {"name": "sfta"},
        "motion": {"name": "amplitude"},
    }  # only the cache key reads these, and the cache is off
    return stages, cfgs


def simulate(n_frames, out_dir):
    from tcp.sim import sim_small_config, simulate_run

    cfg = dataclasses.replace(sim_small_config(), frames_per_run=int(n_frames))
    return simulate_run(cfg, 0, out_dir)


def pool_startup(workers, stages, calibration, robot):
    """Seconds to start ``workers`` spawned processes with the dataset's initializer and get an answer
    from each (what ``build_samples`` pays before its first frame), 0 for one worker (no pool)."""
    if workers <= 1:
        return 0.0
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from tcp.data import perframe

    init = (stages["roi"], stages["tnud"], stages["descriptor"], calibration, robot)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=get_context("spawn"), initializer=perframe._init_worker, initargs=init
    ) as ex:
        list(ex.map(_worker_pid, range(4 * workers)))
    dt = time.perf_counter() - t0
    return dt


def _worker_pid(_):
    time.sleep(0.05)  # keep each worker busy long enough that every worker gets a call
    return os.getpid()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32, help="frames of the simulated run (default 32)")
    ap.add_argument("--run-dir", type=Path, default=None, help="time this run-log folder instead of simulating")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to time (default 1 2)")
    ap.add_argument("--repeats", type=int, default=2, help="builds per worker count; the median is reported")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="tcp-bench-data-") as tmp:
        if args.run_dir is None:
            t0 = time.perf_counter()
            run_dir = simulate(args.frames, tmp)
            source = f"1 simulated run of {args.frames} frames (sim_small_config), {time.perf_counter() - t0:.0f} s to render"
        else:
            run_dir = args.run_dir
            source = str(run_dir)
        stages, cfgs = default_stages()
        build_samples(
            [run_dir], stages, cfgs, {}, workers=1, progress=False, use_cache=False
        )  # warm-up (imports, page cache)
        from tcp.data.runlog import read_runlog

        run = read_runlog(run_dir)
        results = []
        for workers in args.workers:
            startup = float(
                np.median([pool_startup(workers, stages, run.calibration, run.robot) for _ in range(args.repeats)])
            )
            walls, loads = [], []
            for _ in range(args.repeats):
                stages, cfgs = default_stages()
                loads.append(os.getloadavg()[0])
                t0 = time.perf_counter()
                samples = build_samples([run_dir], stages, cfgs, {}, workers=workers, progress=False, use_cache=False)
                walls.append(time.perf_counter() - t0)
            info = next(iter(samples.report["runs"].values()))
            results.append(
                (workers, info["frames"], info["paired"], len(samples), float(np.median(walls)), startup, loads)
            )

    print(f"tcp dataset-build benchmark: {source}")
    print(
        f"cores: {os.cpu_count()} (affinity {sorted(os.sched_getaffinity(0))}); one thread per process; "
        f"build_samples(use_cache=False), median of {args.repeats}"
    )
    print()
    print(
        f"{'workers':>7}  {'frames':>6}  {'paired':>6}  {'samples':>7}  {'wall median':>11}  {'frames/s':>8}  "
        f"{'pool start':>10}  {'frames/s after start':>20}  {'load (1 min)':>12}"
    )
    for workers, frames, paired, n, wall, startup, loads in results:
        steady = paired / max(wall - startup, 1e-9)
        print(
            f"{workers:>7}  {frames:>6}  {paired:>6}  {n:>7}  {wall:>9.2f} s  {paired / wall:>8.2f}  {startup:>8.2f} s  "
            f"{steady:>20.2f}  {' '.join(f'{x:.1f}' for x in loads):>12}"
        )
    print()
    print(
        "frames/s: paired frames (those that go through decode, ROI, TNUD and SFTA) per second of wall time,\n"
        "reading the log and pairing included; with workers > 1 the wall time also includes starting the\n"
        "spawned worker processes ('pool start', timed apart with the same initializer), which the last rate leaves out"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
