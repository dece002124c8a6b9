"""Statistics of a simulated data set against the targets of SPEC §9 / issue 3 (printed by the benchmark).

* vibration per terrain type: the median peak-to-peak vertical acceleration of each paired window
  (one ROI, 0.25 m of travel), over ROIs without an artifact (the uniform terrain) and with one;
* the accelerometer at rest (before each run starts to drive): mean and std (thesis Table 4.2);
* the class balance: the share of non-uniform samples at each CD gate (thesis Table 4.1);
* the lighting drawn per run (sun elevation, azimuth, exposure) from each run's ``run.yaml``.

Pure functions of :class:`tcp.data.samples.Samples` and run logs; nothing here runs a stage.
"""

from __future__ import annotations

import numpy as np

from tcp.data.sources import read_run
from tcp.data.truth import read_truth, roi_ground_truth
from tcp.stages.roi import wheel_track_x_bounds

_NON_UNIFORM_FRACTION: dict[float, tuple[float, float]] = {0.5: (0.10, 0.25), 0.35: (0.35, 0.55)}  # CD_gate -> range

TARGETS = {
    "uniform_p2p_g": (0.1, 0.8),
    "rest_mean_g": (1.01, 1.05),
    "rest_std_g": (0.005, 0.02),
    "non_uniform_fraction": _NON_UNIFORM_FRACTION,
}
"""What the simulator aims for (issue 3): the ranges the benchmark prints next to the measured values."""


def terrain_vibration(samples, clear=None) -> list[dict]:
    """Per terrain type: sample counts and median peak-to-peak (g) without and with an artifact in the ROI.

    ``clear`` ((n,) bool, optional): the samples whose whole paired window is free of artifacts under every
    wheel (:func:`clear_windows`); then "free" counts only those — the uniform terrain's own vibration."""
    rows = []
    terrain = np.asarray(samples.truth_terrain, dtype=object)
    art = np.asarray(samples.truth_artifact, bool)
    ok = np.ones(len(art), bool) if clear is None else np.asarray(clear, bool)
    for t in sorted({str(v) for v in terrain if v}):
        m = terrain == t
        free, stone = m & ~art & ok, m & art
        rows.append(
            {
                "terrain": t,
                "n_free": int(free.sum()),
                "n_artifact": int(stone.sum()),
                "p2p_free_g": float(np.median(samples.y[free])) if free.any() else float("nan"),
                "p2p_artifact_g": float(np.median(samples.y[stone])) if stone.any() else float("nan"),
            }
        )
    return rows


def clear_windows(run, frame_ids, z_near: float, z_far: float) -> np.ndarray:
    """(F,) bool: no artifact under either wheel track while the frame's paired window lasts.

    The window (SPEC §2, ``window=wheels``) lasts while any wheel is on the ROI's ground interval, i.e. the
    robot origin travels over [z_near - wheelbase/2, z_far + wheelbase/2] ahead of the frame's position;
    the IMU at the body centre feels a stone under any of the wheels, left or right."""
    half = 0.5 * run.robot.wheelbase
    g = roi_ground_truth(read_truth(run.root), frame_ids, z_near - half, z_far + half, wheel_track_x_bounds(run.robot))
    return ~g["has_artifact"].any(axis=1)


def at_rest_imu(run) -> dict:
    """Mean and std (g) of the vertical accelerometer before the wheels first turn: up to the last odometry
    sample that still shows the start distance (motion begins somewhere after it)."""
    moving = np.flatnonzero(np.abs(run.odom_s - run.odom_s[0]) > 1e-6)
    t_start = run.odom_t[max(moving[0] - 1, 0)] if moving.size else run.imu_t[-1]
    rest = run.imu_az[run.imu_t < t_start]
    if rest.size < 2:
        return {"n": int(rest.size), "mean_g": float("nan"), "std_g": float("nan")}
    return {"n": int(rest.size), "mean_g": float(rest.mean()), "std_g": float(rest.std(ddof=1))}


def class_balance(samples, tnud_stage, cd_gates) -> dict:
    """{cd_gate: share of non-uniform samples} from the stored top CD values (the training labels)."""
    out = {}
    for g in cd_gates:
        per = samples.labels_at(float(g), tnud_stage.pixel_gate, tnud_stage.scope)
        out[float(g)] = float(per.mean()) if per.size else float("nan")
    return out


def run_lighting(run) -> dict:
    """The lighting a simulated run was rendered with (empty for a log that is not simulated)."""
    return dict((run.meta.get("simulator") or {}).get("lighting") or {})


def format_statistics(vibration, rest, balance, lighting) -> str:
    """Plain-text tables of the statistics, each beside its target range."""
    lo, hi = TARGETS["uniform_p2p_g"]
    lines = [
        f"Vibration per terrain type: median peak-to-peak per 0.25 m ROI window (target for uniform: {lo}-{hi} g)",
        "  free: no artifact under any wheel during the window; art.: an artifact inside the ROI",
        f"  {'terrain':<20s}{'n free':>8s}{'free g':>9s}{'n art.':>8s}{'art. g':>9s}{'ratio':>7s}",
    ]
    for r in vibration:
        ratio = r["p2p_artifact_g"] / r["p2p_free_g"] if r["p2p_free_g"] > 0 else float("nan")
        lines.append(
            f"  {r['terrain']:<20s}{r['n_free']:>8d}{r['p2p_free_g']:>9.3f}{r['n_artifact']:>8d}"
            f"{r['p2p_artifact_g']:>9.3f}{ratio:>7.2f}"
        )
    lines.append("")
    lines.append("Accelerometer at rest (thesis Table 4.2: mean about 1.03 g, std about 0.01 g)")
    lines.append(f"  {'run':<12s}{'samples':>8s}{'mean g':>9s}{'std g':>9s}")
    for name, r in rest.items():
        lines.append(f"  {name:<12s}{r['n']:>8d}{r['mean_g']:>9.4f}{r['std_g']:>9.4f}")
    lines.append("")
    lines.append("Class balance: share of non-uniform samples (thesis Table 4.1)")
    for g, f in sorted(balance.items()):
        tgt = _NON_UNIFORM_FRACTION.get(g)
        t = f"   target {tgt[0]:.0%}-{tgt[1]:.0%}" if tgt else ""
        lines.append(f"  CD_gate {g:.2f}: {f:6.1%}{t}")
    if lighting:
        lines.append("")
        lines.append("Lighting per run")
        lines.append(f"  {'run':<12s}{'sun elev.':>10s}{'sun azim.':>10s}{'exposure':>10s}")
        for name, L in lighting.items():
            if L:
                lines.append(
                    f"  {name:<12s}{L['sun_elevation_deg']:>9.1f}°{L['sun_azimuth_deg']:>9.1f}°{L['exposure']:>10.3f}"
                )
    return "\n".join(lines)


def dataset_statistics(run_paths, samples, tnud_stage, roi_stage, cd_gates=(0.35, 0.5)) -> str:
    """All of the above for a simulated data set (its run-log folders and their samples), formatted."""

    runs = [read_run(p) for p in run_paths]
    rest = {r.name: at_rest_imu(r) for r in runs}
    lighting = {r.name: run_lighting(r) for r in runs}
    clear = np.zeros(len(samples), bool)
    for r in runs:
        m = np.asarray(samples.run == r.name)
        if m.any():
            z_near, z_far = roi_stage.ground_interval(r.calibration)
            clear[m] = clear_windows(r, samples.frame_id[m], z_near, z_far)
    return format_statistics(
        terrain_vibration(samples, clear), rest, class_balance(samples, tnud_stage, cd_gates), lighting
    )
