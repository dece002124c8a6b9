"""Learning while driving (issue 32, item 4): the online learner's error on a held-out run against minutes of
driving, and what an update and a background refit cost.

    .venv/bin/python benchmarks/bench_online.py [--held-out run_003] [--budget 2000] [--refit-every 250]
                                                [--out outputs/bench_online] [--no-pin]

Data: the default experiment's samples (``tcp train`` with no overrides: the embedded simulated runs, SFTA
features from the feature cache, the peak-to-peak targets, TNUD labels at the default gates), built by tcp's
own sample build. One run is held out (``--held-out``); the others are driven one after another: each labelled
frame arrives at its motion window's end (the time the streaming pairing decides it,
:mod:`tcp.online.pairing`, whose labels equal these: ``tests/test_stream_pairing.py``), and driving time adds
up over the runs.

Phases (``--phase all``: curve, update, transfer and memory in one process, pinned to one core unless
``--no-pin``; ``--phase transfer`` or ``--phase memory`` alone; ``--phase refit`` on its own, unpinned):

``curve``
    :class:`tcp.online.learner.OnlineLearner` fed every labelled frame in that order, from nothing (its first
    GPs fitted on the first ``min_refit_samples`` rows: 15 frames, under 10 s of driving). Refits run inline
    here (each finishes before the next frame: the curve is the data's, not the machine's). After each minute
    of driving: the held-out RMSE and the coverage of the 95% interval of the online model; of an offline
    model (the experiment's GatedModel) fitted on every frame seen so far (at ``--offline-minutes``); and of
    the final offline model (every frame of the driven runs).
``update``
    the cost of one labelled frame's update (two rows) at the budget (add and evict), one core: the online
    learner's own timings over the curve's last frames.
``transfer``
    a world from photos (:data:`PHOTOS`: four terrain types take scikit-image's bundled photos, as the example
    world of docs/data.md; ``--photo-frames`` frames per run, simulated once and cached): a model trained
    offline on every run of the built-in world is deployed there and learns online (its samples and
    hyperparameters as the prior, the oldest leaving at the budget), driving the photo world's runs but the
    held-out one; every ``--transfer-step`` seconds, its error on the held-out run against a model trained
    offline on the photo world's driven runs: the minutes until it is within 10%.
``memory``
    the resident set size while the learner takes three budgets' worth of rows (refits off): flat once the
    budget is reached.
``refit``
    prediction of one frame (two rows) timed for ``--refit-seconds`` with no refit, then while a refit of the
    pooled GP at the budget runs in its separate process (:class:`tcp.online.learner.Refitter`),
    ``--refit-rounds`` rounds alternated; one thread here, one there, a core each on two cores.

Writes ``curve.csv``, ``curve.png`` and logs the learning curve to an MLflow store (SQLite) under ``--out``
(metrics with steps: :func:`tcp.online.learner.log_learning_curve`).
"""

from __future__ import annotations

import sys

from common import cpu_name, default_samples, pin_to_one_core  # noqa: E402  (standard library only: before numpy)

if "refit" not in sys.argv[1:]:  # the refit phase needs both cores (--phase refit); the rest is pinned
    pin_to_one_core(__file__)
else:  # one thread for prediction here, one in the refit process: a core each
    import os as _os

    for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        _os.environ[_v] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

MINUTE = 60.0


def drive_order(samples, held_out: str):
    """Indices of the driven rows in the order their labels come, and each row's driving time (s)."""
    runs = [r for r in sorted(set(samples.run.tolist())) if r != held_out]
    order, clock = [], []
    offset = 0.0
    for r in runs:
        idx = np.flatnonzero(samples.run == r)
        t_end = samples.t_window_end[idx]
        t0 = float(np.nanmin(samples.t[idx]))
        idx = idx[np.argsort(t_end, kind="stable")]
        order.append(idx)
        clock.append(offset + samples.t_window_end[idx] - t0)
        offset += float(np.nanmax(samples.t_window_end[idx]) - t0)
    return np.concatenate(order), np.concatenate(clock), runs


def frames_of(samples, order):
    """The driven rows grouped into frames (both ROIs of a frame arrive together): lists of row indices."""
    keys = [f"{samples.run[i]}/{samples.frame_id[i]}" for i in order]
    frames, current, last = [], [], None
    for i, k in zip(order, keys):
        if k != last and current:
            frames.append(current)
            current = []
        current.append(i)
        last = k
    if current:
        frames.append(current)
    return frames


def curve(samples, labels, factory, min_class, held, frames, frame_clock, final, args):
    """The learning curve: one point per minute of driving (online, offline so far, final offline)."""
    from tcp.model.gated import GatedModel
    from tcp.online.learner import LearnConfig, OnlineLearner, Refitter, held_out_error

    X, y = samples.X, samples.y
    Xh, yh, nh = X[held], y[held], labels[held]
    cfg = LearnConfig(budget=args.budget, refit_every=args.refit_every, snapshot_every=0)
    learner = None
    first = []
    points = []
    next_minute = MINUTE
    seen: list[int] = []
    for k, rows in enumerate(frames):
        seen += rows
        if learner is None:
            first += rows
            if len(first) >= cfg.min_refit_samples:  # from nothing: the first GPs on the first rows
                model = GatedModel(factory, min_class).fit(X[first], y[first], labels[first])
                learner = OnlineLearner(model, cfg, Refitter(inline=True))
            continue
        learner.observe(X[rows], y[rows[0]], labels[rows])
        learner.wait()
        if frame_clock[k] >= next_minute or k == len(frames) - 1:
            p = {"minute": next_minute / MINUTE, "drive_seconds": float(frame_clock[k]), "rows": len(seen)}
            p.update({f"online_{m}": v for m, v in held_out_error(learner.model, Xh, yh, nh).items()})
            if p["minute"] in args.offline_minutes or k == len(frames) - 1:
                so_far = GatedModel(factory, min_class).fit(X[seen], y[seen], labels[seen])
                p.update({f"offline_{m}": v for m, v in held_out_error(so_far, Xh, yh, nh).items()})
            p.update({f"final_{m}": v for m, v in final.items()})
            points.append(p)
            print(
                f"  minute {p['minute']:4.0f}  rows {p['rows']:5d}  online rmse {p['online_rmse']:.4f} "
                f"cov {p['online_coverage']:.3f}  offline {p.get('offline_rmse', float('nan')):.4f}  "
                f"final {final['rmse']:.4f}",
                flush=True,
            )
            next_minute += MINUTE
    state = learner.state()
    upd = np.asarray(learner.update_seconds) * 1e3
    learner.close()
    return points, state, upd


def write_curve(points, out: Path, name: str) -> Path:
    keys = sorted({k for p in points for k in p})
    path = out / f"{name}.csv"
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for p in points:
            w.writerow(p)
    os.replace(tmp, path)
    return path


def plot(curves: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for name, points in curves.items():
        m = [p["minute"] for p in points]
        a.plot(m, [p["online_rmse"] for p in points], label=f"online ({name})")
        b.plot(m, [p["online_coverage"] for p in points], label=f"online ({name})")
        off = [(p["minute"], p["offline_rmse"]) for p in points if "offline_rmse" in p]
        if off and name == "from nothing":
            a.plot(*zip(*off), "o--", label="offline, frames so far")
    first = next(iter(curves.values()))
    a.axhline(first[0]["final_rmse"], color="k", lw=1, label="final offline")
    a.axhline(1.1 * first[0]["final_rmse"], color="k", lw=1, ls=":", label="final offline + 10%")
    b.axhspan(0.90, 0.98, color="0.9", label="goal 0.90-0.98")
    a.set(xlabel="minutes of driving", ylabel="held-out RMSE (g)", title="error")
    b.set(xlabel="minutes of driving", ylabel="coverage of the 95% interval", title="calibration")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    fig.tight_layout()
    path = out / "curve.png"
    fig.savefig(path, dpi=100)
    return path


def log_mlflow(curves: dict, out: Path) -> str:
    import mlflow

    from tcp.online.learner import log_learning_curve

    uri = f"sqlite:///{(out / 'mlflow.db').resolve()}"
    mlflow.set_tracking_uri(uri)
    mlflow.set_experiment("bench_online")
    for name, points in curves.items():
        with mlflow.start_run(run_name=name):
            log_learning_curve(
                [
                    {
                        "rows": p["rows"],
                        "drive_seconds": p["drive_seconds"],
                        **{k[7:]: v for k, v in p.items() if k.startswith("online_")},
                    }
                    for p in points
                ]
            )
    return uri


def refit_phase(samples, labels, factory, min_class, args) -> dict:
    """Prediction times of one frame without and during a background refit of the pooled GP at the budget."""
    from tcp.model.gated import GatedModel
    from tcp.online.learner import LearnConfig, OnlineLearner, Refitter

    idx = np.arange(min(args.budget, len(samples)))
    model = GatedModel(factory, min_class).fit(samples.X[idx], samples.y[idx], labels[idx])
    refitter = Refitter()
    learner = OnlineLearner(model, LearnConfig(budget=args.budget, refit_every=0, snapshot_every=0), refitter)
    x, nu = samples.X[:2], labels[:2]

    def times(seconds):
        out = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t = time.perf_counter()
            learner.model.predict(x, nu)
            out.append(time.perf_counter() - t)
        return np.asarray(out) * 1e3

    warm = refitter.submit(learner._templates["pooled"], samples.X[:50], samples.y[:50], None)
    warm.result()  # the process started and its imports paid
    state = learner.model.regressors["pooled"].get_state()
    quiet, busy, refit_s = [], [], []
    for _ in range(args.refit_rounds):  # alternated, so that the machine's other load falls on both alike
        quiet.append(times(args.refit_seconds))
        fut = refitter.submit(learner._templates["pooled"], state["X_train"], state["y_train"], None)
        t0 = time.perf_counter()
        while not fut.done():
            busy.append(times(0.25))
        refit_s.append(time.perf_counter() - t0)
    quiet, busy = np.concatenate(quiet), np.concatenate(busy) if busy else np.empty(0)
    refit_s = float(np.median(refit_s))
    learner.close()
    return {"quiet": quiet, "busy": busy, "refit_seconds": refit_s, "n": int(state["X_train"].shape[0])}


PHOTOS = {
    "asphalt": ("moon", 0.6),
    "woodchip": ("immunohistochemistry", 0.4),
    "tiles": ("brick", 0.9),
    "stones": ("coins", 1.2),
}
"""The photo world: these types take their look from scikit-image's bundled photos (scale in m per image width),
as docs/data.md's example world does; the other types keep the built-in looks."""


def photo_world_overrides(out: Path, frames_per_run: int) -> list:
    """Hydra overrides of the default data for the photo world (the photos written under ``out`` first)."""
    import cv2
    import skimage.data

    from tcp.sim.config import SimConfig

    files, scales = [], []
    for t in SimConfig().terrain_types:
        if t in PHOTOS:
            name, scale = PHOTOS[t]
            img = getattr(skimage.data, name)()
            path = out / f"{name}.png"
            cv2.imwrite(str(path), img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            files.append(str(path.resolve()))
            scales.append(str(scale))
        else:
            files.append("null")
            scales.append("null")
    return [
        f"+data.sim.terrain_texture_files=[{','.join(files)}]",
        f"+data.sim.terrain_texture_scale_m=[{','.join(scales)}]",
        f"+data.sim.frames_per_run={frames_per_run}",
    ]


def transfer(samples_a, labels_a, factory, min_class, args) -> None:
    """A model trained offline on the built-in world (all its runs), deployed in the photo world and learning
    there: minutes until its held-out error is within 10% of a model trained on the photo world offline."""
    from tcp.model.gated import GatedModel
    from tcp.online.learner import LearnConfig, OnlineLearner, Refitter, held_out_error

    print(
        f"photo world: {', '.join(f'{t}={p[0]}' for t, p in PHOTOS.items())}; simulating if not cached ...", flush=True
    )
    samples, stages, _, _ = default_samples(photo_world_overrides(args.out, args.photo_frames), progress=True)
    labels = samples.labels(stages["tnud"])
    order, clock, runs = drive_order(samples, args.held_out)
    frames = frames_of(samples, order)
    pos = {int(i): c for i, c in zip(order, clock)}
    frame_clock = np.asarray([max(pos[int(i)] for i in f) for f in frames])
    held = np.flatnonzero(samples.run == args.held_out)
    Xh, yh, nh = samples.X[held], samples.y[held], labels[held]
    train = np.concatenate(frames)
    own = held_out_error(
        GatedModel(factory, min_class).fit(samples.X[train], samples.y[train], labels[train]), Xh, yh, nh
    )
    prior = GatedModel(factory, min_class).fit(samples_a.X, samples_a.y, labels_a)
    before = held_out_error(prior, Xh, yh, nh)
    print(
        f"photo world: {len(frames)} frames driven ({frame_clock[-1] / MINUTE:.1f} min), held out {args.held_out} ({held.size} rows)"
    )
    print(f"model of the photo world, offline: rmse {own['rmse']:.4f}, coverage {own['coverage']:.3f}")
    print(f"model of the built-in world, deployed as is: rmse {before['rmse']:.4f}, coverage {before['coverage']:.3f}")
    cfg = LearnConfig(budget=args.budget, refit_every=args.refit_every, snapshot_every=0)
    learner = OnlineLearner(prior, cfg, Refitter(inline=True))
    step = args.transfer_step
    goal, reached, next_at = 1.1 * own["rmse"], None, step
    print(f"| minute (every {step:g} s) | rows | online RMSE | coverage |")
    print("|---|---|---|---|")
    for k, rows in enumerate(frames):
        learner.observe(samples.X[rows], samples.y[rows[0]], labels[rows])
        learner.wait()
        if frame_clock[k] >= next_at or k == len(frames) - 1:
            e = held_out_error(learner.model, Xh, yh, nh)
            print(f"| {next_at / MINUTE:.2f} | {learner.rows} | {e['rmse']:.4f} | {e['coverage']:.3f} |", flush=True)
            if reached is None and e["rmse"] <= goal:
                reached = (frame_clock[k], e)
            next_at += step
    learner.close()
    if reached is None:
        print(f"never within 10% of the photo world's offline model ({goal:.4f}) in {frame_clock[-1] / MINUTE:.1f} min")
    else:
        print(
            f"within 10% of the photo world's offline model ({goal:.4f}) after {reached[0] / MINUTE:.1f} min of driving (coverage then {reached[1]['coverage']:.3f})"
        )


def rss_mb() -> float:
    """The resident set size now (MB, ``/proc/self/statm``)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory_phase(samples, labels, factory, min_class, args) -> None:
    """Resident memory while the learner takes three budgets' worth of rows (the default data's rows cycled,
    refits off): it grows to the budget, then stays flat."""
    from tcp.model.gated import GatedModel
    from tcp.online.learner import LearnConfig, OnlineLearner, Refitter

    first = np.arange(30)
    model = GatedModel(factory, min_class).fit(samples.X[first], samples.y[first], labels[first])
    cfg = LearnConfig(budget=args.budget, refit_every=0, snapshot_every=0, start="empty")
    learner = OnlineLearner(model, cfg, Refitter(inline=True))
    n = len(samples)
    print(f"| rows learnt | pooled samples | RSS (MB), budget {args.budget} |")
    print("|---|---|---|")
    for k in range(0, 3 * args.budget + 1, 2):
        i = np.arange(k, k + 2) % n
        learner.observe(samples.X[i], samples.y[i[0]], labels[i])
        if k % (args.budget // 2) == 0:
            print(f"| {learner.rows} | {model.regressors['pooled'].n} | {rss_mb():.1f} |", flush=True)
    learner.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--held-out", default="run_003")
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--refit-every", type=int, default=250)
    ap.add_argument("--refit-seconds", type=float, default=4.0, help="quiet seconds per round (default 4)")
    ap.add_argument("--refit-rounds", type=int, default=5, help="rounds of quiet, then a refit (default 5)")
    ap.add_argument("--offline-minutes", default="1,2,3,4,5,7,10,15,20,30")
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_online"))
    ap.add_argument("--phase", default="all", choices=("all", "transfer", "memory", "refit"))
    ap.add_argument("--transfer-step", type=float, default=15.0, help="seconds between transfer evaluations")
    ap.add_argument("--photo-frames", type=int, default=200, help="frames per run of the photo world (default 200)")
    ap.add_argument("--cpu", default="0")
    ap.add_argument("--no-pin", action="store_true")
    args = ap.parse_args(argv)
    args.offline_minutes = {float(v) for v in args.offline_minutes.split(",")}
    args.out.mkdir(parents=True, exist_ok=True)
    import torch

    from tcp.model.gated import GatedModel
    from tcp.online.learner import held_out_error

    samples, stages, factory, min_class = default_samples()
    labels = samples.labels(stages["tnud"])
    print(
        f"tcp online learning benchmark on {cpu_name()}, load {os.getloadavg()[0]:.1f}; torch threads {torch.get_num_threads()}"
    )
    if args.phase == "all":
        order, clock, runs = drive_order(samples, args.held_out)
        frames = frames_of(samples, order)
        pos = {int(i): c for i, c in zip(order, clock)}
        frame_clock = np.asarray([max(pos[int(i)] for i in f) for f in frames])
        held = np.flatnonzero(samples.run == args.held_out)
        print(
            f"driven: {', '.join(runs)} ({len(frames)} labelled frames, {frame_clock[-1] / MINUTE:.1f} min); held out: {args.held_out} ({held.size} rows)"
        )
        train = np.concatenate([f for f in frames]) if frames else np.empty(0, int)
        t = time.perf_counter()
        final_model = GatedModel(factory, min_class).fit(samples.X[train], samples.y[train], labels[train])
        final = held_out_error(final_model, samples.X[held], samples.y[held], labels[held])
        print(
            f"final offline model: {time.perf_counter() - t:.1f} s to fit; held-out rmse {final['rmse']:.4f}, coverage {final['coverage']:.3f}"
        )
        print("from nothing:")
        points, state, upd = curve(samples, labels, factory, min_class, held, frames, frame_clock, final, args)
        curves = {"from nothing": points}
        write_curve(points, args.out, "curve")
        print(f"plot: {plot(curves, args.out)}; MLflow: {log_mlflow(curves, args.out)}")
        report(points, final, state, upd, args)
    if args.phase in ("all", "transfer"):
        transfer(samples, labels, factory, min_class, args)
    if args.phase in ("all", "memory"):
        memory_phase(samples, labels, factory, min_class, args)
    if args.phase == "all":
        print("the refit phase runs unpinned, on its own: --phase refit")
    if args.phase == "refit":
        r = refit_phase(samples, labels, factory, min_class, args)
        q, b = r["quiet"], r["busy"]
        print(f"| prediction of one frame (2 rows), n = {r['n']} | median (ms) | p95 (ms) | calls |")
        print("|---|---|---|---|")
        print(f"| no refit | {np.median(q):.3f} | {np.percentile(q, 95):.3f} | {q.size} |")
        if b.size:
            print(
                f"| during a refit (median {r['refit_seconds']:.1f} s, other process) | {np.median(b):.3f} | {np.percentile(b, 95):.3f} | {b.size} |"
            )
            print(f"p95 ratio during/without: {np.percentile(b, 95) / np.percentile(q, 95):.3f} (goal <= 1.10)")
    return 0


def report(points, final, state, upd, args) -> None:
    goal = 1.1 * final["rmse"]
    within = next((p for p in points if p["online_rmse"] <= goal), None)
    print()
    print("| minute | rows | online RMSE | online coverage | offline so far RMSE | its coverage | final offline RMSE |")
    print("|---|---|---|---|---|---|---|")
    for p in points:
        off = f"{p['offline_rmse']:.4f} | {p['offline_coverage']:.3f}" if "offline_rmse" in p else " | "
        print(
            f"| {p['minute']:.0f} | {p['rows']} | {p['online_rmse']:.4f} | {p['online_coverage']:.3f} | {off} | {final['rmse']:.4f} |"
        )
    print()
    if within is None:
        print(f"online RMSE never within 10% of the final offline model's ({goal:.4f})")
    else:
        print(
            f"online RMSE within 10% of the final offline model's ({goal:.4f}) after {within['drive_seconds'] / MINUTE:.1f} min (goal <= 5), coverage then {within['online_coverage']:.3f} (goal 0.90-0.98)"
        )
    at = upd[-200:]
    print(
        f"update per labelled frame (2 rows), last 200 frames at n = {state['samples']}: median {np.median(at):.2f} ms, p95 {np.percentile(at, 95):.2f} ms (one core)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
