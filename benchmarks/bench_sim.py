"""Simulator speed: frames simulated per second, the time to build the default data set, peak memory.

    .venv/bin/python benchmarks/bench_sim.py [--frames 4 12] [--repeats 3] [--full]

Simulates one run (``tcp.sim.simulate_run``, in this process, one core) of each ``--frames`` size of the
``sim_small_config()`` world ``--repeats`` times, each into a fresh temporary folder, and prints the
median wall time and frames per second per size. A run's time is its fixed part (terrain world, body
dynamics, IMU and odometry, truth files) plus a part per frame (rendering, JPEG), both growing with the
run's length, so the fit t(N) = a + b N over the sizes gives the marginal seconds per frame (b) and the
estimated time of the default data set (``SimConfig()``: n_runs x t(frames_per_run)), single-core and
spread over the worker processes ``simulate_dataset`` would use here (one per core, at most one per run).
``--full`` builds the default data set for real (about 5 minutes on two idle cores) with
``simulate_dataset``, as ``make run`` does on a cold cache.

``--stats`` prints the statistics of the default data set (``data=sim_default``, simulated once and
cached like ``make run`` does) against the targets of issue 3 (:mod:`tcp.sim.stats`): the median
peak-to-peak per terrain type without and with an artifact, the accelerometer at rest, the class balance
at CD_gate 0.35 and 0.5, and the lighting drawn per run. It runs the default image stages over the data
set (or reads the feature cache).

Peak memory: ``resource.getrusage`` ru_maxrss of this process and, separately, of its largest child
(the ``--full`` workers). The load average is printed before and after: the machine may be shared.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import statistics
import sys
import tempfile
import time

import numpy as np


def simulate_once(n_frames: int) -> float:
    from tcp.sim import sim_small_config, simulate_run

    cfg = dataclasses.replace(sim_small_config(), frames_per_run=int(n_frames), n_runs=1)
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as d:
        t = time.perf_counter()
        simulate_run(cfg, 0, d)
        return time.perf_counter() - t


def peak_mib(who) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # KiB on Linux


def fmt_s(s: float) -> str:
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def default_statistics() -> str:
    """The statistics of the default data set (cached simulation and features), formatted."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir
    from tcp.data.dataset import build_samples
    from tcp.data.sources import resolve_runs
    from tcp.experiment import STAGE_KINDS, build_stages
    from tcp.sim.stats import dataset_statistics

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train")
    paths = resolve_runs(
        OmegaConf.to_container(cfg.data, resolve=True), OmegaConf.to_container(cfg.robot, resolve=True)
    )
    stages = build_stages(cfg)
    cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    samples = build_samples(paths, stages, cfgs, OmegaConf.to_container(cfg.pairing, resolve=True))
    return f"Default data set ({len(paths)} runs, {len(samples)} samples)\n" + dataset_statistics(
        paths, samples, stages["tnud"], stages["roi"]
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[4, 12], help="run sizes (frames) to time")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--full", action="store_true", help="also build the default data set (SimConfig()) and time it")
    ap.add_argument(
        "--workers", type=int, default=None, help="--full: simulate_dataset workers (default: one per core)"
    )
    ap.add_argument(
        "--stats", action="store_true", help="print the default data set's statistics against their targets"
    )
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.frames) or args.repeats < 1:
        ap.error("--frames and --repeats must be >= 1")

    from tcp.sim import SimConfig

    cores = len(os.sched_getaffinity(0))
    print(
        f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}  ({os.cpu_count()} cores, {cores} usable)"
    )
    simulate_once(1)  # warm-up: imports and the bundled photographs
    rows = []
    for n in sorted(set(args.frames)):
        ts = [simulate_once(n) for _ in range(args.repeats)]
        rows.append((n, statistics.median(ts), min(ts), max(ts)))

    print("\nOne simulated run (sim_small world, 1920 x 1080 JPEG q95), one core, in-process")
    print(f"  {'frames':>7s}{'median s':>10s}{'min s':>8s}{'max s':>8s}{'frames/s':>10s}")
    for n, med, lo, hi in rows:
        print(f"  {n:>7d}{med:>10.2f}{lo:>8.2f}{hi:>8.2f}{n / med:>10.2f}")

    default = SimConfig()
    workers = max(1, min(cores, default.n_runs))
    if len(rows) >= 2:
        n = np.array([r[0] for r in rows], float)
        t = np.array([r[1] for r in rows], float)
        b, a = np.polyfit(n, t, 1)
        per_run = a + b * default.frames_per_run
        serial = default.n_runs * per_run
        waves = -(-default.n_runs // workers)
        print(f"\n  fit t(N) = {a:.2f} s + {b:.3f} s x N  ->  marginal {1 / b:.2f} frames/s per core")
        print(
            f"\nDefault data set (SimConfig(): {default.n_runs} runs x {default.frames_per_run} frames = "
            f"{default.n_runs * default.frames_per_run} frames), estimated from the fit"
        )
        print(f"  single core:                        {fmt_s(serial)}")
        print(
            f"  {workers} worker process(es), {waves} wave(s):   {fmt_s(waves * per_run)} (if each worker gets a whole core)"
        )
    else:
        print("\n(give two or more --frames sizes for the fit and the default data set estimate)")

    if args.full:
        from tcp.sim import simulate_dataset

        with tempfile.TemporaryDirectory(prefix="bench_sim_full_") as d:
            t0 = time.perf_counter()
            paths = simulate_dataset(default, d, progress=True, workers=args.workers)
            wall = time.perf_counter() - t0
            size = sum(f.stat().st_size for p in paths for f in p.rglob("*") if f.is_file())
        nf = default.n_runs * default.frames_per_run
        print(
            f"\nDefault data set, measured (simulate_dataset, workers={args.workers or workers}): {fmt_s(wall)}, "
            f"{nf / wall:.2f} frames/s, {size / 2**20:.0f} MiB on disk"
        )

    if args.stats:
        print("\n" + default_statistics())

    print(
        f"\nPeak memory (ru_maxrss): this process {peak_mib(resource.RUSAGE_SELF):.0f} MiB, "
        f"largest child {peak_mib(resource.RUSAGE_CHILDREN):.0f} MiB"
    )
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
