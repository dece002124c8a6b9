"""Benchmark: what cross-validation costs — a k-fold ``tcp train`` against a single split (issue 14).

    .venv/bin/python benchmarks/bench_cv.py [--folds 5] [--validation-folds 0] [--repeats 1] [--overrides ...]

Runs, as a user would, ``tcp train`` in a subprocess (tracking off, output in a temporary folder) with
``split.folds=1`` (the thesis's single 90/10 split) and with ``split.folds=<k>``, after one warm-up run that
fills the simulated-data and feature caches (the user's cache, ``$TCP_CACHE_DIR`` overrides). Each run gets
a fit cache of its own that starts empty, so every GP is fitted, as in a new experiment. ``--repeats``
times each configuration that many times, alternating, and reports the median wall time and its ratio
to the single split's, measured in the same invocation. The machine may be shared: the load average is
printed before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

from common import cpu_name, run, tcp_exe

ROOT = Path(__file__).resolve().parents[1]


def train(overrides: list[str], cwd: Path) -> float:
    """Wall time of one ``tcp train`` with these overrides (its own empty fit cache, no tracking)."""
    fits = tempfile.mkdtemp(prefix="bench-cv-fits-")
    cmd = [
        tcp_exe(),
        "train",
        "tracking=none",
        "progress=false",
        f"fit_cache_dir={fits}",
        f"hydra.run.dir={tempfile.mkdtemp(prefix='bench-cv-run-')}",
        *overrides,
    ]
    return run(cmd, cwd)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--validation-folds", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1, help="timed runs of each configuration (median)")
    ap.add_argument("--overrides", nargs="*", default=[], help="extra tcp train overrides, e.g. split=blocked")
    args = ap.parse_args(argv)
    cwd = Path(tempfile.mkdtemp(prefix="bench-cv-"))
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; load average before: {os.getloadavg()[0]:.2f}")
    warm = train(args.overrides, cwd)
    print(f"warm-up (data and feature caches): {warm:.1f} s")
    configs = {
        "single split": ["split.folds=1"],
        f"{args.folds} folds": [f"split.folds={args.folds}", f"split.validation_folds={args.validation_folds}"],
    }
    times = {name: [] for name in configs}
    for _ in range(args.repeats):
        for name, extra in configs.items():
            times[name].append(train(args.overrides + extra, cwd))
    base = statistics.median(times["single split"])
    print(f"\n{'configuration':24s}{'median wall':>14s}{'ratio':>8s}   runs")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:24s}{med:>12.1f} s{med / base:>8.2f}   {', '.join(f'{t:.1f}' for t in ts)}")
    print(
        f"\noverrides: {' '.join(args.overrides) or '(none)'}; validation folds: {args.validation_folds}; "
        f"load average after: {os.getloadavg()[0]:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
