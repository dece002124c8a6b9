"""Evidence for the speed input (issue 17): the speed-aware model against the speed-blind one on held-out speeds.

    .venv/bin/python benchmarks/speed_evidence.py                       # data=sim_speed, both bands below
    .venv/bin/python benchmarks/speed_evidence.py --reuse DIR           # re-score the runs already in DIR

For each held-out band (``split=by_speed``: the frames whose window speed is in [lo, hi] are the test set,
those within ``buffer`` of it are in neither set, the rest train) it trains the default experiment twice on
the same split, ``features.speed=false`` and ``features.speed=true`` (one ``tcp train`` process each,
``tracking=none``), and scores both runs' ``predictions.csv`` on the same test rows: the RMSE of the
TNUD-gated model per TNUD class and over all rows, and the paired difference speed-aware minus speed-blind,
each with the block bootstrap every run uses (10 m blocks of travelled distance resampled within each run;
:class:`tcp.model.intervals.BlockBootstrap`), so the interval is over stretches of ground, not ROI rows.
The bands: ``interpolation`` inside the training speeds, ``extrapolation`` above all of them. For each band it
also counts, per class GP of the speed-aware model, the rows whose prediction rises from the fastest training
speed to 1.25 times it.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tcp.model.intervals import BlockBootstrap

BANDS = {"interpolation": (0.25, 0.32, 0.03), "extrapolation": (0.45, 1.0, 0.03)}
"""Name -> (lo, hi, buffer) in m/s, for ``data=sim_speed`` (window speeds about 0.075-0.61 m/s)."""


def read_predictions(path) -> dict:
    """``predictions.csv`` as columns: ``run`` (str), ``frame_id``, ``side`` (int), ``s``, ``speed``, ``y``,
    ``mean`` (float), ``non_uniform`` (bool)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    out = {
        "run": np.array([r["run"] for r in rows], dtype=object),
        "non_uniform": np.array([r["non_uniform"] == "True" for r in rows]),
    }
    for k in ("frame_id", "side"):
        out[k] = np.array([int(r[k]) for r in rows])
    for k in ("s", "speed", "y", "mean"):
        out[k] = np.array([float(r[k]) for r in rows])
    return out


def paired(blind: dict, aware: dict) -> dict:
    """The two runs' rows matched by (run, frame id, side); raises unless both hold the same rows, targets
    and TNUD labels (the same split and gates)."""
    key = lambda p: list(zip(p["run"], p["frame_id"], p["side"]))  # noqa: E731
    kb, ka = key(blind), key(aware)
    if sorted(kb) != sorted(ka):
        raise SystemExit("the two runs do not hold the same test rows")
    order = {k: i for i, k in enumerate(ka)}
    idx = np.array([order[k] for k in kb])
    aware = {k: v[idx] for k, v in aware.items()}
    for k in ("y", "non_uniform"):
        if not np.array_equal(blind[k], aware[k]):
            raise SystemExit(f"the two runs differ in {k!r} on the same rows")
    return {
        "run": blind["run"],
        "s": blind["s"],
        "speed": blind["speed"],
        "y": blind["y"],
        "non_uniform": blind["non_uniform"],
        "blind": blind["mean"],
        "aware": aware["mean"],
    }


def score(p: dict, block_length=10.0, replicates=2000, seed=0) -> list[dict]:
    """Per class (uniform, non-uniform, all): rows, frames' speed range, RMSE of each model and the paired
    difference aware - blind, each (point, lo, hi)."""
    boot = BlockBootstrap.from_rows(
        p["run"].astype(str), p["s"], block_length=block_length, replicates=replicates, seed=seed
    )
    out = []
    for name, mask in (
        ("uniform", ~p["non_uniform"]),
        ("non-uniform", p["non_uniform"]),
        ("all", np.ones_like(p["non_uniform"])),
    ):
        if not mask.any():
            continue
        out.append(
            {
                "class": name,
                "rows": int(mask.sum()),
                "blocks": boot.degrees_of_freedom(mask) + 1,
                "blind": boot.rmse(p["y"], p["blind"], mask),
                "aware": boot.rmse(p["y"], p["aware"], mask),
                "diff": boot.rmse_difference(p["y"], p["aware"], p["blind"], mask),
            }
        )
    return out


def train(out_dir: Path, lo, hi, buffer, speed: bool, extra=()) -> Path:
    """One ``tcp train data=sim_speed split=by_speed ...`` into ``out_dir``; returns its predictions.csv."""
    tcp = Path(sys.executable).with_name("tcp")
    cmd = [
        str(tcp),
        "train",
        "data=sim_speed",
        "split=by_speed",
        f"split.lo={lo}",
        f"split.hi={hi}",
        f"split.buffer={buffer}",
        f"features.speed={str(speed).lower()}",
        "tracking=none",
        "progress=false",
        f"hydra.run.dir={out_dir}",
        *extra,
    ]
    t0 = time.perf_counter()
    with open(out_dir.with_suffix(".log"), "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    print(f"  {' '.join(cmd[1:-1])}: {time.perf_counter() - t0:.0f} s", flush=True)
    return out_dir / "predictions.csv"


def cell(v, nd=3) -> str:
    return f"{v[0]:.{nd}f} [{v[1]:.{nd}f}, {v[2]:.{nd}f}]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", default="outputs/speed_evidence", help="folder of the runs (default outputs/speed_evidence)"
    )
    ap.add_argument("--reuse", action="store_true", help="score the runs already in --out; train none")
    ap.add_argument("--bands", default=",".join(BANDS), help=f"comma-separated, of {', '.join(BANDS)}")
    ap.add_argument("--extra", nargs="*", default=[], help="further overrides for every tcp train")
    args = ap.parse_args(argv)
    from common import cpu_name

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; load average {load[0]:.2f}", flush=True)
    lines = []
    for band in [b.strip() for b in args.bands.split(",") if b.strip()]:
        lo, hi, buffer = BANDS[band]
        files = {}
        for speed in (False, True):
            run_dir = out / f"{band}-{'aware' if speed else 'blind'}"
            files[speed] = (
                run_dir / "predictions.csv" if args.reuse else train(run_dir, lo, hi, buffer, speed, args.extra)
            )
        blind, aware = read_predictions(files[False]), read_predictions(files[True])
        p = paired(blind, aware)
        train_speeds = _training_speeds(out / f"{band}-aware")
        lines += [
            "",
            f"{band}: held out [{lo}, {hi}] m/s, buffer {buffer} m/s; test window speeds "
            f"{p['speed'].min():.3f}-{p['speed'].max():.3f} m/s, training {train_speeds}",
            f"{'class':<12}{'rows':>6}{'blocks':>8}{'speed-blind RMSE, g':>26}{'speed-aware RMSE, g':>26}"
            f"{'aware - blind, g':>28}",
        ]
        for r in score(p):
            lines.append(
                f"{r['class']:<12}{r['rows']:>6}{r['blocks']:>8}{cell(r['blind']):>26}{cell(r['aware']):>26}"
                f"{cell(r['diff']):>28}"
            )
        lines += [
            "past the fastest training speed, the speed-aware model's class GPs:",
            *rises_past_the_fastest(out / f"{band}-aware" / "model.npz"),
        ]
    print("\n".join(lines))
    print(
        f"\nintervals: 95 %, block bootstrap over 10 m of travel within each run; load average after "
        f"{os.getloadavg()[0]:.2f}"
    )


def rises_past_the_fastest(model_path: Path, rows=200, step=0.005, factor=1.25, seed=0) -> list[str]:
    """Per class GP of a saved speed-aware model: of ``rows`` training rows (seeded sample), how many have a
    predicted mean that rises at every ``step`` m/s from the GP's fastest training speed to ``factor`` times
    it (issue 17: predictions keep rising up to 1.25 times the training maximum)."""
    from tcp.model.gated import GatedModel

    out = []
    for name, reg in GatedModel.load(model_path).regressors.items():
        X = reg._X
        v_max = float(X[:, -1].max())
        sample = X[np.random.default_rng(seed).choice(len(X), min(rows, len(X)), replace=False)]
        speeds = np.arange(v_max, factor * v_max + 1e-9, step)
        means = np.stack(
            [reg.predict(np.column_stack([np.tile(x[:-1], (len(speeds), 1)), speeds])).mean for x in sample]
        )
        rising = int(np.all(np.diff(means, axis=1) > 0, axis=1).sum())
        out.append(
            f"  {name:<12} rises on {rising}/{len(sample)} rows from {v_max:.3f} to {factor * v_max:.3f} m/s "
            f"(mean {means[:, 0].mean():.3f} -> {means[:, -1].mean():.3f} g; slope "
            f"{reg.info()['speed_slope_per_mps']:.2f} per m/s, l_v {reg.info()['speed_lengthscale_mps']:.3g} m/s)"
        )
    return out


def _training_speeds(run_dir: Path) -> str:
    """The speed-aware run's training speed range: its report's "speed input" line (tables.txt)."""
    path = run_dir / "tables.txt"
    for line in path.read_text().splitlines() if path.exists() else []:
        if line.strip().startswith("speed input"):
            return line.strip()
    return "(no speed input line in the run's tables.txt)"


if __name__ == "__main__":
    main()
