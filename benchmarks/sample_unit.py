"""Evidence: which sample unit should the default experiment use — per ROI (the thesis) or per frame? (issue 14)

    .venv/bin/python benchmarks/sample_unit.py [--folds 5] [--overrides split=blocked ...]

Runs ``tcp train split.folds=<k>`` once per ``pairing.combine`` (none: two samples per frame, one per ROI;
concat: one sample per frame with both ROIs' features; max: one per frame, the feature-wise maximum), all on
the same outer folds (the folds are drawn over frames, runs or distance blocks, never over samples, so every
unit sees the same ones), and compares them on per-frame losses only: a frame's loss is the mean squared
error over its rows, every frame weighs the same. Per-class cells are not like for like (with one sample
per frame "non-uniform" means "either ROI non-uniform"), so none are printed. Intervals: the stratified
bootstrap of 10 m distance blocks; the differences are paired (the same frames, the same replicates).
Tracking is off; each run's output goes to a temporary folder.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import cpu_name, run, tcp_exe

from tcp.model.intervals import BlockBootstrap

UNITS = ("none", "concat", "max")
MODELS = (("mean", "TNUD-gated"), ("pooled_mean", "no TNUD"))


def train(combine: str, folds: int, overrides: list[str], out: Path) -> float:
    cmd = [
        tcp_exe(),
        "train",
        "tracking=none",
        "progress=false",
        f"pairing.combine={combine}",
        f"split.folds={folds}",
        f"hydra.run.dir={out}",
        *overrides,
    ]
    return run(cmd)


def frame_losses(path: Path) -> dict:
    """(repeat, run, frame_id) -> (s, {model column: the frame's mean squared error over its rows})."""
    acc = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["repeat"], row["run"], row["frame_id"])
            s, sums, n = acc.get(key, (float(row["s"]), {c: 0.0 for c, _ in MODELS}, 0))
            y = float(row["y"])
            for c, _ in MODELS:
                sums[c] += (y - float(row[c])) ** 2
            acc[key] = (s, sums, n + 1)
    return {k: (s, {c: v / n for c, v in sums.items()}) for k, (s, sums, n) in acc.items()}


def fmt(t) -> str:
    return f"{t[0]:.3f} [{t[1]:.3f}, {t[2]:.3f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--replicates", type=int, default=2000)
    ap.add_argument("--overrides", nargs="*", default=[])
    args = ap.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="sample-unit-"))
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores")
    losses, walls = {}, {}
    for unit in UNITS:
        walls[unit] = train(unit, args.folds, args.overrides, root / unit)
        losses[unit] = frame_losses(root / unit / "predictions.csv")
    keys = sorted(set.intersection(*(set(v) for v in losses.values())))
    lost = {u: len(v) - len(keys) for u, v in losses.items()}
    run = np.array([k[1] for k in keys])
    s = np.array([losses["none"][k][0] for k in keys])
    boot = BlockBootstrap.from_rows(run, s, 10.0, replicates=args.replicates, seed=0)
    zero = np.zeros(len(keys))

    def root_loss(unit, col):
        return np.sqrt(np.array([losses[unit][k][1][col] for k in keys]))

    print(
        f"\nPer-frame RMSE, g, out-of-fold ({args.folds} folds; {' '.join(args.overrides) or 'default split'}); "
        f"{len(keys)} frames in every unit; 95% intervals: bootstrap of 10 m blocks within each run"
    )
    print(f"  {'pairing.combine':18s}" + "".join(f"{name:>26s}" for _, name in MODELS) + f"{'wall':>9s}")
    for unit in UNITS:
        cells = [fmt(boot.rmse(zero, root_loss(unit, col))) for col, _ in MODELS]
        print(f"  {unit:18s}" + "".join(f"{c:>26s}" for c in cells) + f"{walls[unit]:>8.0f}s")
    print("\nPaired per-frame difference against per-ROI samples (combine=none); negative: the unit is better")
    for unit in UNITS[1:]:
        cells = [fmt(boot.rmse_difference(zero, root_loss(unit, col), root_loss("none", col))) for col, _ in MODELS]
        print(f"  {unit + ' - none':18s}" + "".join(f"{c:>26s}" for c in cells))
    if any(lost.values()):
        print(f"\nframes left out because another unit lacks them: {lost}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
