"""Frames per second of ``tcp prepare`` on a cold cache, in 1 and 2 local joblib jobs (issue 15).

    .venv/bin/python benchmarks/bench_prepare.py [--runs 4] [--frames 60] [--repeats 3] [--jobs 1 2]

Simulates ``--runs`` run logs of ``--frames`` frames once (``tcp simulate``: the small preset's world and
camera, 1920 x 1080 JPEG) into a temporary folder, then runs, as a user would, ``tcp prepare --jobs N
data=folder data.paths=[<that folder>]`` for each N, ``--repeats`` times, interleaved, each time on an
empty cache of its own (``$TCP_CACHE_DIR``: no feature entry and no file digest): ``--jobs N`` is a joblib
multirun of N jobs, job i filling the cache for the runs i::N. The wall time is the whole command's
(start-up, Hydra, joblib, the jobs); frames per second counts the frames of the data set (all go through
the image stages) per second of the median wall time. Each repeat's jobs must have built every run (cold),
which the benchmark checks from their ``prepare.json``. With one job, joblib runs it in the launching
process, which builds each run's frames in a pool of all cores' workers (spawned per run); with two, each
job gets one core (joblib's thread limit) and builds its frames in-process. The machine may be shared: the
load average is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

from common import cpu_name, run, tcp_exe

ROOT = Path(__file__).resolve().parents[1]


def job_summaries(sweep: Path) -> list[dict]:
    """The ``prepare.json`` of every job of a ``tcp prepare`` multirun, by shard."""
    return sorted((json.loads(p.read_text()) for p in sweep.glob("*/prepare.json")), key=lambda s: s["shard"])


def check_cold(summaries: list[dict], jobs: int, frames: int) -> None:
    """Exit naming the problem unless ``jobs`` jobs together built ``frames`` frames and found none cached."""
    built = sum(s["built"]["frames"] for s in summaries)
    cached = sum(s["cached"]["runs"] for s in summaries)
    if len(summaries) != jobs or built != frames or cached:
        raise SystemExit(
            f"expected {jobs} job(s) building {frames} frames on a cold cache, got {len(summaries)} "
            f"building {built} with {cached} run(s) cached"
        )


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=4, help="simulated run logs (default 4)")
    ap.add_argument("--frames", type=int, default=60, help="frames per run (default 60)")
    ap.add_argument("--repeats", type=int, default=3, help="cold-cache prepares per job count (default 3)")
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="job counts (default 1 2)")
    args = ap.parse_args(argv)

    exe = tcp_exe()
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; load average before: {load()}")
    walls = {j: [] for j in args.jobs}
    job_s = {j: [] for j in args.jobs}
    with tempfile.TemporaryDirectory(prefix="bench_prepare_") as d:
        logs = Path(d) / "logs"
        sim_s = run(
            [
                exe,
                "simulate",
                "--out",
                str(logs),
                "--runs",
                str(args.runs),
                "--frames",
                str(args.frames),
                "--seed",
                "0",
            ],
            ROOT,
        )
        frames = args.runs * args.frames
        print(f"simulated {args.runs} runs x {args.frames} frames in {sim_s:.1f} s")
        for r in range(args.repeats):
            for j in args.jobs:
                os.environ["TCP_CACHE_DIR"] = str(Path(d) / f"cache-{j}-{r}")  # cold: a cache of its own
                sweep = Path(d) / f"sweep-{j}-{r}"
                walls[j].append(
                    run(
                        [
                            exe,
                            "prepare",
                            "--jobs",
                            str(j),
                            "data=folder",
                            f"data.paths=[{logs}]",
                            "progress=false",
                            f"hydra.sweep.dir={sweep}",
                        ],
                        ROOT,
                    )
                )
                summaries = job_summaries(sweep)
                check_cold(summaries, j, frames)
                job_s[j].append(max(s["seconds"] for s in summaries))
                print(f"  repeat {r + 1}, {j} job(s): {walls[j][-1]:.1f} s", flush=True)

    print(
        f"\ntcp prepare --jobs N on a cold cache: {args.runs} runs x {args.frames} frames ({frames} frames), "
        f"median of {args.repeats}; {cpu_name()}, {os.cpu_count()} cores"
    )
    print(
        f"\n{'jobs':>4s}  {'wall median':>11s}  {'frames/s':>8s}  {'slowest job median':>18s}  "
        f"{'frames/s in jobs':>16s}  walls"
    )
    for j in args.jobs:
        wall, job = statistics.median(walls[j]), statistics.median(job_s[j])
        print(
            f"{j:>4d}  {wall:>9.1f} s  {frames / wall:>8.2f}  {job:>16.1f} s  {frames / job:>16.2f}  "
            f"{', '.join(f'{w:.1f}' for w in walls[j])}"
        )
    print(
        f"\n(frames/s: the data set's frames per second of the command's wall time; in jobs: per second of its "
        f"slowest job, start-up and launching left out)\nload average after: {load()}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
