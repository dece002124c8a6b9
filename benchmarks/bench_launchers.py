"""Benchmark: what a launcher costs per job, for the 12-job sweep, with joblib, submitit_local and a SLURM cluster.

    .venv/bin/python benchmarks/bench_launchers.py [--launchers joblib,submitit_local,submitit_slurm]
                                                   [--gates 0.35,0.4,0.45,0.5] [--kernels rbf,matern52,rq]
                                                   [--overrides ...]

Runs ``tcp train -m tnud.cd_gate=<gates> regressor/kernel=<kernels>`` once per launcher, on the default data
with a warm data and feature cache (one warm-up ``tcp train`` first) and the fits warm too (a warm-up sweep with
the first launcher fills the fit cache, so every measured sweep does the same work and what differs is the
launcher). Each launcher runs two jobs at a time with one CPU each: joblib's two workers, ``submitit_slurm`` with
``cpus_per_task=1`` on a two-CPU node (``$SLURM_CONF`` must point at a running cluster:
``scripts/slurm_cluster.py``), and ``submitit_local``, which has no limit and starts every job at once (its
``cpus_per_task=1`` only caps each job's threads).

Per launcher it prints the sweep's wall time, the median time a job spent inside its MLflow run, and the
**overhead per job**: ``(wall x slots - sum of in-run times) / jobs``, the time a slot spent on anything but a
job's own work (process start, imports, Hydra's composition, submission, the scheduler's start-up and polling).
``submitit_local`` has as many slots as jobs, so its figure also holds the time its jobs waited for a core.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench_sweep import job_rows
from common import cpu_name, run, tcp_exe

ROOT = Path(__file__).resolve().parents[1]
SLOTS = 2


def launcher_overrides(name: str) -> list[str]:
    if name == "joblib":
        return ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={SLOTS}"]
    if name == "submitit_local":
        return ["hydra/launcher=submitit_local", "hydra.launcher.cpus_per_task=1"]
    if name == "submitit_slurm":
        return ["hydra/launcher=submitit_slurm", "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=4"]
    raise SystemExit(f"unknown launcher {name!r}: joblib, submitit_local or submitit_slurm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--launchers", default="joblib,submitit_local,submitit_slurm")
    ap.add_argument("--gates", default="0.35,0.4,0.45,0.5")
    ap.add_argument("--kernels", default="rbf,matern52,rq")
    ap.add_argument("--overrides", nargs="*", default=[])
    args = ap.parse_args(argv)
    launchers = args.launchers.split(",")
    if "submitit_slurm" in launchers and not os.environ.get("SLURM_CONF"):
        raise SystemExit(
            "submitit_slurm needs a cluster: python scripts/slurm_cluster.py start --dir DIR, "
            "then export SLURM_CONF=DIR/slurm.conf"
        )
    n = len(args.gates.split(",")) * len(args.kernels.split(","))
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores; load average before: "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_launchers_") as d:
        db = Path(d) / "mlflow.db"
        common = [
            f"tracking.uri=sqlite:///{db}",
            f"hydra.run.dir={d}/run",
            "progress=false",
            f"fit_cache_dir={d}/fits",
            *args.overrides,
        ]
        sweep = [tcp_exe(), "train", "-m", f"tnud.cd_gate={args.gates}", f"regressor/kernel={args.kernels}", *common]
        warm = run([tcp_exe(), "train", *common], ROOT)
        warm_sweep = run(sweep + [f"hydra.sweep.dir={d}/warm"] + launcher_overrides("joblib"), ROOT)
        print(f"warm-up: tcp train {warm:.1f} s, the sweep with joblib (fills the fit cache) {warm_sweep:.1f} s")
        for name in launchers:
            since_ms = int(time.time() * 1000)
            wall = run(sweep + [f"hydra.sweep.dir={d}/{name}"] + launcher_overrides(name), ROOT)
            rows = job_rows(db, since_ms)
            if len(rows) != n:
                raise SystemExit(f"{name}: {len(rows)} job runs in MLflow, expected {n}")
            in_run = [r["wall_s"] for r in rows]
            slots = n if name == "submitit_local" else SLOTS
            results.append((name, wall, statistics.median(in_run), (wall * slots - sum(in_run)) / n, slots))
    print(f"\nSweep of {n} jobs ({args.gates} x {args.kernels}), warm caches, one CPU per job")
    print(
        f"  {'launcher':<16s}{'slots':>6s}{'sweep s':>9s}{'median job s':>14s}{'overhead/job s':>16s}{'vs joblib':>11s}"
    )
    base = next((r[3] for r in results if r[0] == "joblib"), None)
    for name, wall, med, over, slots in results:
        ratio = f"{over - base:+.1f} s" if base is not None and name != "joblib" else ""
        print(f"  {name:<16s}{slots:>6d}{wall:>9.1f}{med:>14.1f}{over:>16.1f}{ratio:>11s}")
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
