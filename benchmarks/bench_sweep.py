"""Benchmark: a 4-threshold x 3-kernel multirun on the default data with a warm cache (issue 6).

    .venv/bin/python benchmarks/bench_sweep.py [--gates 0.35,0.4,0.45,0.5] [--kernels rbf,matern52,rq]
                                               [--launcher joblib|basic] [--overrides ...]

Runs, as a user would, ``tcp train -m tnud.cd_gate=<gates> regressor/kernel=<kernels>`` in a subprocess
with MLflow tracking into a temporary sqlite store, after one warm-up ``tcp train`` that fills the
simulated-data and feature caches (the user's cache, ``$TCP_CACHE_DIR`` overrides). The fitted GPs are
kept in a fit cache of the benchmark's own that starts empty (the warm-up's pooled GP at CD_gate 0.5 is
the only fit it holds when the sweep starts), so the sweep fits what a new sweep fits; ``--warm-fits``
uses the user's fit cache instead (a sweep rerun). Prints the wall time
of the warm-up and of the sweep, the goal (3 minutes), and one row per job from the MLflow store: its
wall time (run start to end) and the time the job itself recorded per step (samples, fit, predict).
The machine may be shared: the load average is printed before and after.

The default launcher is ``joblib`` (hydra-joblib-launcher: the jobs in one worker process per core,
each with one BLAS/OpenMP thread, joblib's default for its workers); ``--launcher basic`` runs them one
after the other in one process, as a plain ``tcp train -m`` does. On the 2-core EPYC a job took about as
long on one thread as on two (55.8 s against 52.6 s, measured), so two at a time nearly halve a sweep.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from common import run, tcp_exe

GOAL_S = 180.0
ROOT = Path(__file__).resolve().parents[1]


def job_rows(db: Path, since_ms: int) -> list[dict]:
    """The sweep's jobs: child runs started after ``since_ms`` (the store may hold older runs)."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    rows = []
    for exp in client.search_experiments():
        for r in client.search_runs([exp.experiment_id], max_results=1000):
            if "mlflow.parentRunId" not in r.data.tags or r.info.start_time < since_ms:
                continue
            p, m = r.data.params, r.data.metrics
            rows.append(
                {
                    "cd_gate": p.get("tnud.cd_gate", "?"),
                    "kernel": r.data.tags.get("stage.kernel", "?"),
                    "wall_s": (r.info.end_time - r.info.start_time) / 1000.0 if r.info.end_time else float("nan"),
                    "samples_s": m.get("time.samples_s", float("nan")),
                    "fit_s": m.get("time.fit_s", float("nan")),
                    "predict_s": m.get("time.predict_s", float("nan")),
                    "rmse": m.get("tnud.all.rmse", float("nan")),
                }
            )
    return sorted(rows, key=lambda r: (r["kernel"], r["cd_gate"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gates", default="0.35,0.4,0.45,0.5")
    ap.add_argument("--kernels", default="rbf,matern52,rq")
    ap.add_argument(
        "--launcher",
        default="joblib",
        help="hydra/launcher option: joblib (parallel jobs, default) or basic (one after the other)",
    )
    ap.add_argument("--overrides", nargs="*", default=[], help="more overrides for every job (e.g. data=sim_small)")
    ap.add_argument(
        "--warm-fits",
        action="store_true",
        help="use the user's fit cache too (a rerun of a sweep already fitted); default: fits start cold",
    )
    ap.add_argument(
        "--store",
        default=None,
        help="MLflow sqlite file to keep the runs in (default: a temporary one), "
        "e.g. outputs/mlflow.db, then tcp compare <parent run id>",
    )
    args = ap.parse_args(argv)

    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}  ({os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as d:
        db = Path(args.store).resolve() if args.store else Path(d) / "mlflow.db"
        # the fits start from an empty cache of their own: the sweep reuses only what its own jobs fitted
        # (the pooled GP across CD gates); data and image features come warm from the user's cache
        fits = f"fit_cache_dir={d}/fits" if not args.warm_fits else "cache_fits=true"
        common = [
            f"tracking.uri=sqlite:///{db}",
            f"hydra.run.dir={d}/run",
            f"hydra.sweep.dir={d}/multirun",
            "progress=false",
            fits,
            *args.overrides,
        ]
        warm = run([tcp_exe(), "train", *common], ROOT)
        sweep = [tcp_exe(), "train", "-m", f"tnud.cd_gate={args.gates}", f"regressor/kernel={args.kernels}", *common]
        if args.launcher:
            sweep.append(f"hydra/launcher={args.launcher}")
        since_ms = int(time.time() * 1000)
        wall = run(sweep, ROOT)
        rows = job_rows(db, since_ms)

    n = len(args.gates.split(",")) * len(args.kernels.split(","))
    print(f"\nWarm-up tcp train (fills the caches): {warm:.1f} s")
    print(
        f"Sweep of {n} jobs ({args.gates} x {args.kernels}), hydra/launcher={args.launcher}, warm cache: "
        f"{wall:.1f} s wall "
        f"(goal {GOAL_S:.0f} s: {'met' if wall <= GOAL_S else 'NOT met'}), {wall / n:.1f} s per job"
    )
    print(
        f"\n  {'kernel':<24s}{'CD_gate':>8s}{'job s':>8s}{'samples s':>10s}{'fit s':>8s}{'predict s':>10s}{'RMSE all':>10s}"
    )
    for r in rows:
        print(
            f"  {r['kernel']:<24s}{r['cd_gate']:>8s}{r['wall_s']:>8.1f}{r['samples_s']:>10.2f}{r['fit_s']:>8.2f}"
            f"{r['predict_s']:>10.2f}{r['rmse']:>10.4f}"
        )
    if rows:
        print(
            f"\n  median job {statistics.median(r['wall_s'] for r in rows):.1f} s, "
            f"median fit {statistics.median(r['fit_s'] for r in rows):.1f} s; "
            f"the rest of the sweep's wall time is process start-up, imports and logging"
        )
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
