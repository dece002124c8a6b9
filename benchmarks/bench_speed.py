"""Speed effects no image can show (issue 17, item 3): what the driving speed does to the peak-to-peak target.

    .venv/bin/python benchmarks/bench_speed.py [--speeds 0.1 0.2 0.3 0.4 0.5] [--flat-frames 40]
                                               [--runs 8] [--frames 163] [--workers 2] [--no-reference]

Windows are fixed in distance (0.25 m of ROI plus the wheelbase, ``pairing.window=wheels``), so the slower
the robot drives the more IMU samples a window holds, and the peak-to-peak (``motion=amplitude``, the
default target: max - min of the window's samples) of the sensor's white noise grows with the number of
samples: it grows as the speed falls. The simulator's drive vibration has the std ``drive_vibration_g`` at
the reference speed ``sim.speed`` (0.2 m/s) and scales with v / sim.speed: its part grows with the speed.

(a) FLAT terrain (every rms height 0, no stones or roots), each speed held constant over a run
    (``speed_range=[v, v]``): the IMU samples per window and the median peak-to-peak over the windows with
    white noise only (``drive_vibration_g=0``), beside the expected range of that many independent normal
    samples (E[R_n] sigma, the order-statistics integral), with the drive vibration only (``imu_noise_g=0``),
    and with both (the default sensor).
(b) The speed-varying preset (``data=sim_speed``: base speeds in [0.1, 0.5] m/s, +-25 % within a run), shrunk
    with ``--runs`` / ``--frames``: the median peak-to-peak per terrain type per speed bin over the windows
    free of artifacts under every wheel (the ground the wheels' contact points cross, widened by the wheel
    radius at both ends: a wheel meets a stone before its contact point does; ``--sim-free`` counts as
    ``bench_sim.py --stats`` does, without the widening), the pooled artifact windows, and the 0.15-0.25 m/s bin's medians against the simulator's realism target for uniform terrain
    (:data:`tcp.sim.stats.TARGETS`), beside the default data set's constant 0.2 m/s medians (``--no-reference``
    leaves them out).

Only the motion is simulated (``tcp.sim.simulate.drive_run``: the same terrain, body, accelerometer and
draws as ``tcp simulate``, without rendering the images); the windows are paired as the pipeline pairs them
(:func:`tcp.data.pairing.pair_frames`, default ROI on the thesis camera) with the TRUE travel as the
odometry, and the speed of a window is its length over its crossing time.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import cpu_name  # noqa: E402

BINS = (0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65)  # m/s: centred on 0.1, 0.2, ..., 0.6


def flat_config(speed: float, frames: int, **kw):
    """sim_small's world made flat (no roughness, no artifacts), driven at ``speed`` (reference speed kept)."""
    from tcp.sim import sim_small_config

    base = sim_small_config()
    n = len(base.terrain_types)
    return dataclasses.replace(
        base,
        frames_per_run=int(frames),
        terrain_rms_height=[0.0] * n,
        artifact_track_rate=0.0,
        artifact_field_density=0.0,
        speed_range=[float(speed), float(speed)],
        **kw,
    ).validate()


def roi_interval():
    """(z_near, z_far) of the default ROI (``roi=wheel_tracks``) on the thesis camera, and the robot."""
    from tcp.robot.camera import thesis_calibration
    from tcp.robot.geometry import RobotGeometry
    from tcp.stages.roi import WheelTrackRoi

    return WheelTrackRoi().ground_interval(thesis_calibration()), RobotGeometry()


def paired_windows(d, robot, z_near, z_far):
    """The pairing of a driven run (true travel as odometry): PairingResult."""
    from tcp.data.pairing import pair_frames

    return pair_frames(d.t_frames, d.t_imu, d.t, d.z, z_near, z_far, robot.wheelbase, window="wheels")


def peak_to_peak(az, pr) -> np.ndarray:
    """(F,) max - min of each paired window's samples (NaN for a skipped frame)."""
    out = np.full(pr.start.size, np.nan)
    for i in np.flatnonzero(pr.ok):
        a = az[pr.start[i] : pr.stop[i]]
        out[i] = a.max() - a.min()
    return out


def expected_range(n: int) -> float:
    """E[max - min] of n independent standard normal samples: the integral of 1 - Phi^n - (1 - Phi)^n."""
    from scipy.stats import norm

    x = np.linspace(-9.0, 9.0, 36001)
    cdf = norm.cdf(x)
    return float(np.trapezoid(1.0 - cdf**n - (1.0 - cdf) ** n, x))


def flat_row(args):
    """(a) one speed: samples per window, window seconds and the median peak-to-peaks."""
    speed, frames = args
    from tcp.sim.simulate import drive_run

    (z_near, z_far), robot = roi_interval()
    out = {"speed": speed}
    for name, kw in (("noise", {"drive_vibration_g": 0.0}), ("vibration", {"imu_noise_g": 0.0}), ("both", {})):
        d = drive_run(flat_config(speed, frames, **kw), 0, robot)
        pr = paired_windows(d, robot, z_near, z_far)
        ok = pr.ok
        out[name] = float(np.median(peak_to_peak(d.az, pr)[ok]))
        out["n"] = float(np.median((pr.stop - pr.start)[ok]))
        out["seconds"] = float(np.median(((z_far - z_near) + robot.wheelbase) / pr.speed[ok]))
        out["window_speed"] = float(np.median(pr.speed[ok]))
        out["noise_g"] = flat_config(speed, frames).imu_noise_g
    return out


def varying_run(args):
    """(b) one run of a config: per paired window its speed, terrain type, whether it is free and its p2p.

    Free (``before`` m): no artifact footprint overlaps a wheel track over the ground the wheels' contact
    points cross during the window (``before=None``: exactly that, as ``bench_sim.py --stats`` counts it),
    else over that ground widened by the wheel radius at both ends and by ``before`` metres behind its start:
    a wheel meets a stone before its contact point reaches it, and a stone just behind the window still
    shakes the body at its start (the faster, the harder: the robot leaves the ground)."""
    cfg, k, before = args
    from tcp.data.truth import Truth, roi_ground_truth
    from tcp.sim.simulate import drive_run
    from tcp.stages.roi import wheel_track_x_bounds

    (z_near, z_far), robot = roi_interval()
    d = drive_run(cfg, k, robot)
    pr = paired_windows(d, robot, z_near, z_far)
    ok = np.flatnonzero(pr.ok)
    a = d.world.artifacts
    zf = d.z_frames
    truth = Truth(
        artifacts={
            "x": a.x,
            "z": a.z,
            "radius": a.radius,
            "height": a.height,
            "length": a.length,
            "angle": a.angle,
            "kind": a.kind,
        },
        terrain=d.world.patches_table(),
        frames={
            "frame_id": np.arange(zf.size),
            "z_true": zf,
            "x_true": 0 * zf,
            "t": d.t_frames,
            "pitch": 0 * zf,
            "roll": 0 * zf,
        },
    )
    xb = wheel_track_x_bounds(robot)
    roi = roi_ground_truth(truth, ok, z_near, z_far, xb)
    half = 0.5 * robot.wheelbase
    reach = (0.0, 0.0) if before is None else (robot.wheel_radius + before, robot.wheel_radius)
    wheels = roi_ground_truth(truth, ok, z_near - half - reach[0], z_far + half + reach[1], xb)
    return {
        "speed": pr.speed[ok],
        "terrain": roi["terrain"][:, 0],
        "free": ~wheels["has_artifact"].any(axis=1),
        "artifact": roi["has_artifact"].any(axis=1),
        "p2p": peak_to_peak(d.az, pr)[ok],
        "base_speed": d.profile.base_speed,
    }


def pooled(cfg, workers, before):
    jobs = [(cfg, k, before) for k in range(cfg.n_runs)]
    if workers <= 1:
        parts = [varying_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            parts = list(ex.map(varying_run, jobs))
    keys = ("speed", "terrain", "free", "artifact", "p2p")
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}, [p["base_speed"] for p in parts]


def fmt(v, n=None, width=12):
    if n is not None and n == 0:
        return "-".rjust(width)
    s = f"{v:.3f}" + (f" ({n})" if n is not None else "")
    return s.rjust(width)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5], help="(a) speeds, m/s")
    ap.add_argument("--flat-frames", type=int, default=40, help="(a) frames (windows) per speed")
    ap.add_argument("--runs", type=int, default=8, help="(b) runs of the speed preset (default: its 8)")
    ap.add_argument("--frames", type=int, default=163, help="(b) frames per run (default: the preset's 163)")
    ap.add_argument("--workers", type=int, default=min(2, len(os.sched_getaffinity(0))), help="processes")
    ap.add_argument("--no-reference", action="store_true", help="(b) leave out the default data set's 0.2 m/s medians")
    ap.add_argument(
        "--before",
        type=float,
        default=0.0,
        help="(b) metres behind a window that must be free of artifacts too, beside the wheel radius at "
        "both ends (default 0)",
    )
    ap.add_argument(
        "--sim-free",
        action="store_true",
        help="(b) count a window free as bench_sim.py --stats does: only the ground its wheels' contact points cross",
    )
    args = ap.parse_args(argv)
    if min(args.speeds) <= 0 or args.flat_frames < 2 or args.runs < 1 or args.frames < 2 or args.workers < 1:
        ap.error("--speeds must be > 0, --flat-frames and --frames >= 2, --runs and --workers >= 1")

    from tcp.sim import SimConfig, sim_speed_config
    from tcp.sim.stats import TARGETS

    t0 = time.perf_counter()
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable), "
        f"{args.workers} worker process(es); load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    (z_near, z_far), robot = roi_interval()
    print(
        f"window (pairing.window=wheels): ROI {z_near:.3f}-{z_far:.3f} m ahead + wheelbase {robot.wheelbase} m = "
        f"{z_far - z_near + robot.wheelbase:.2f} m of travel; IMU {SimConfig().imu_rate:g} Hz"
    )

    jobs = [(v, args.flat_frames) for v in args.speeds]
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as ex:
            rows = list(ex.map(flat_row, jobs))
    else:
        rows = [flat_row(j) for j in jobs]
    sigma = rows[0]["noise_g"]
    vib = SimConfig().drive_vibration_g
    print(
        f"\n(a) Flat terrain, constant speed per run: medians over {args.flat_frames} windows per speed "
        f"(white noise std {sigma:g} g; drive vibration std {vib:g} g at {SimConfig().speed:g} m/s, x v / 0.2)"
    )
    head = (
        f"  {'speed m/s':>9s}{'window s':>10s}{'IMU samples':>13s}{'p2p noise g':>13s}{'E[R_n] sigma':>14s}"
        f"{'p2p vib. g':>12s}{'p2p both g':>12s}"
    )
    print(head)
    print("  " + "-" * (len(head) - 2))
    for r in rows:
        print(
            f"  {r['window_speed']:>9.3f}{r['seconds']:>10.2f}{r['n']:>13.0f}{r['noise']:>13.4f}"
            f"{expected_range(int(r['n'])) * sigma:>14.4f}{r['vibration']:>12.4f}{r['both']:>12.4f}"
        )

    cfg = dataclasses.replace(sim_speed_config(), n_runs=args.runs, frames_per_run=args.frames).validate()
    t1 = time.perf_counter()
    before = None if args.sim_free else args.before
    w, bases = pooled(cfg, args.workers, before)
    t_b = time.perf_counter() - t1
    k = np.searchsorted(BINS, w["speed"], side="right") - 1
    bins = [i for i in range(len(BINS) - 1) if np.any(k == i)]
    types = sorted(set(w["terrain"].tolist()))
    ref = None
    if not args.no_reference:
        dflt = SimConfig()
        dflt = dataclasses.replace(
            dflt, n_runs=min(dflt.n_runs, args.runs), frames_per_run=min(dflt.frames_per_run, 2 * args.frames)
        )
        ref, _ = pooled(dflt, args.workers, before)
    print(
        f"\n(b) Speed-varying set (sim_speed preset: {cfg.n_runs} runs x {cfg.frames_per_run} frames, base speeds "
        f"{', '.join(f'{b:.2f}' for b in bases)} m/s, +-{cfg.speed_variation:.0%} within a run over "
        f"{cfg.speed_change_length_m:g} m; {w['speed'].size} windows, motion simulated in {t_b:.0f} s)"
    )
    free = (
        "no artifact under a wheel track over the ground its wheels' contact points cross"
        if before is None
        else "no artifact under a wheel track over the ground its wheels' contact points cross, widened by the wheel "
        "radius at both ends" + (f" and {before:g} m more behind" if before > 0 else "")
    )
    print(
        f"  median peak-to-peak (g) per terrain type and window-speed bin, over the free windows ({free}); count in "
        "brackets"
    )
    lo, hi = TARGETS["uniform_p2p_g"]
    labels = [f"{BINS[i]:.2f}-{BINS[i + 1]:.2f}" for i in bins]
    head = f"  {'terrain':<20s}" + "".join(f"{s:>14s}" for s in labels)
    if ref is not None:
        head += f"{'default 0.2':>14s}"
    head += f"   0.15-0.25 vs target {lo}-{hi} g"
    print(head)
    print("  " + "-" * (len(head) - 2))
    i02 = int(np.searchsorted(BINS, 0.2, side="right") - 1)
    all_ok, checked = True, []
    for t in types + ["(artifact in ROI)"]:
        if t.startswith("("):
            m = w["artifact"]
        else:
            m = (w["terrain"] == t) & w["free"]
        cells = ""
        for i in bins:
            sel = m & (k == i)
            cells += fmt(np.median(w["p2p"][sel]) if sel.any() else np.nan, int(sel.sum()), 14)
        if ref is not None:
            rm = ref["artifact"] if t.startswith("(") else (ref["terrain"] == t) & ref["free"]
            cells += fmt(np.median(ref["p2p"][rm]) if rm.any() else np.nan, int(rm.sum()), 14)
        verdict = ""
        if not t.startswith("("):
            sel = m & (k == i02)
            if sel.any():
                med = float(np.median(w["p2p"][sel]))
                ok = lo <= med <= hi
                all_ok &= ok
                checked.append(t)
                verdict = f"   {'within' if ok else 'OUTSIDE'}"
            else:
                verdict = "   (no window)"
        print(f"  {t:<20s}{cells}{verdict}")
    missing = [t for t in types if t not in checked]
    print(
        f"\n  the 0.15-0.25 m/s medians of the {len(checked)} uniform type(s) with free windows there are "
        f"{'all within' if all_ok else 'NOT all within'} the target {lo}-{hi} g"
        + (f" (no free window at 0.15-0.25 m/s: {', '.join(missing)})" if missing else "")
    )
    print(
        f"\ntotal {time.perf_counter() - t0:.0f} s; load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
