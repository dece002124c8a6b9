"""Ground truth of a simulated run (``<run>/truth/``), for diagnostics only — never a model input.

Files (world metres, SPEC §1 frame):

* ``artifacts.csv``: id, kind (stone | root), x, z, radius, height, length, angle. A stone's footprint is
  the disc of ``radius`` about (x, z) (its outline's largest radius); a root's is the capsule of
  half-width ``radius`` around the segment of ``length`` through (x, z) at ``angle`` (rad, from +x
  towards +z). ``height`` is the artifact's peak height above the surrounding terrain.
* ``terrain.csv``: z_start, z_end, type (patches along the path; boundaries are ragged by a few cm).
* ``frames.csv``: frame_id, t, z_true, x_true, heave, pitch, roll (the true robot origin and body pose
  at the frame time; pitch / roll as in :func:`tcp.robot.camera.rotation_pitch_roll`).
* ``trajectory.csv`` (optional; simulator version 4 on): t, z, speed — the TRUE travel of the robot origin
  along +z (m) and its speed (m/s) at the IMU sample times (s, the run log's clock). Odometry drifts; this
  does not. :func:`read_truth` puts it in ``Truth.trajectory`` (None when the file is absent).
* ``imu_repeat.csv`` (optional; simulator version 4 on): t, az — a second accelerometer draw of the same
  run (g, the times of ``imu.csv``): the same body motion, per-run bias and clip as the logged IMU, with
  its drive vibration and white noise from a separate seeded stream. A motion target computed on both
  over the same samples differs only by the sensor noise: ``sqrt(mean((y1 - y2)^2) / 2)`` is the RMSE
  floor no model of the logged target can beat. Read with :func:`read_imu_repeat` (None when absent).

Runs from an older simulator, and real robots' logs, have neither optional file: the readers return None,
never an error; a malformed file is an InputError naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tcp.core.errors import InputError
from tcp.core.numcsv import read_csv  # tcp.core.io's, faster on numbers


TRAJECTORY_FILE = "trajectory.csv"
IMU_REPEAT_FILE = "imu_repeat.csv"


@dataclass
class Truth:
    artifacts: dict  # column -> (A,) array
    terrain: dict  # z_start, z_end, type
    frames: dict  # frame_id, t, z_true, x_true, heave, pitch, roll
    trajectory: dict | None = None  # t, z, speed (M,) each; None for a run without trajectory.csv


def _check_series(path, cols: dict, t_name="t") -> dict:
    """``cols`` of a time series read from ``path``: at least two rows, strictly increasing finite times and
    finite values; else InputError naming the file and the column."""
    t = cols[t_name]
    if t.size < 2:
        raise InputError(path, f"expected at least 2 rows, got {t.size}")
    for k, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(
                path, f"row {int(bad[0]) + 2}, column '{k}': expected a finite number, got {float(v[bad[0]])!r}"
            )
    step = np.flatnonzero(np.diff(t) <= 0)
    if step.size:
        i = int(step[0])
        raise InputError(
            path,
            f"rows {i + 2}-{i + 3}, column '{t_name}': times must increase strictly, "
            f"got {float(t[i])!r} then {float(t[i + 1])!r}",
        )
    return cols


def read_trajectory(truth_dir) -> dict | None:
    """``<truth_dir>/trajectory.csv`` as {t, z, speed} (M,) float64 arrays (s, m, m/s), or None when absent.

    Raises
    ------
    InputError
        Naming the file: a missing column, a value that does not parse or is not finite, times not strictly
        increasing, or fewer than two rows.
    """
    path = Path(truth_dir) / TRAJECTORY_FILE
    if not path.exists():
        return None
    return _check_series(path, read_csv(path, {"t": float, "z": float, "speed": float}))


def read_imu_repeat(run_root, imu_t=None) -> np.ndarray | None:
    """The second accelerometer draw of a simulated run, ``<run_root>/truth/imu_repeat.csv``: (N,) float64 in g,
    or None when the run has none (an older simulator's run, a real robot's log, a bag).

    Parameters
    ----------
    run_root : path of the run-log folder
    imu_t : (N,) float64, optional
        The logged IMU's sample times: the repeat must have the same times (to 1 us, the precision both
        files are written with), so that a window's sample indices mean the same in both.

    Raises
    ------
    InputError
        Naming the file: malformed (see :func:`read_trajectory`) or not on the logged IMU's times.
    """
    path = Path(run_root) / "truth" / IMU_REPEAT_FILE
    if not path.exists():
        return None
    cols = _check_series(path, read_csv(path, {"t": float, "az": float}))
    if imu_t is not None:
        imu_t = np.asarray(imu_t, np.float64)
        if cols["t"].size != imu_t.size:
            raise InputError(
                path, f"has {cols['t'].size} samples, the logged IMU {imu_t.size}; expected the same times"
            )
        off = np.abs(cols["t"] - imu_t)
        if off.max() > 1e-6:
            i = int(np.argmax(off))
            raise InputError(
                path,
                f"row {i + 2}: t={float(cols['t'][i])!r}, the logged IMU's sample there is at "
                f"{float(imu_t[i])!r}; expected the same times",
            )
    return cols["az"]


def read_truth(run_root) -> Truth:
    """Read ``<run_root>/truth`` (the trajectory too, when there is one); InputError naming the file when it
    is missing or malformed."""
    d = Path(run_root) / "truth"
    if not d.is_dir():
        raise InputError(d, "no ground truth folder (only simulated runs have one)")
    art = read_csv(
        d / "artifacts.csv",
        {"id": int, "kind": str, "x": float, "z": float, "radius": float, "height": float},
        {"length": float, "angle": float},
    )
    art.setdefault("length", np.zeros(len(art["x"])))
    art.setdefault("angle", np.zeros(len(art["x"])))
    ter = read_csv(d / "terrain.csv", {"z_start": float, "z_end": float, "type": str})
    fr = read_csv(
        d / "frames.csv",
        {"frame_id": int, "t": float, "z_true": float, "x_true": float, "pitch": float, "roll": float},
        {"heave": float},
    )
    return Truth(artifacts=art, terrain=ter, frames=fr, trajectory=read_trajectory(d))


def _rect_distance(px, pz, x0, x1, z0, z1):
    """Distance from points (px, pz) to axis-aligned rectangles [x0, x1] x [z0, z1] (0 inside); broadcasts."""
    ddx = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
    ddz = np.maximum(np.maximum(z0 - pz, pz - z1), 0.0)
    return np.hypot(ddx, ddz)


def footprint_overlaps(art: dict, x0, x1, z0, z1, n_samples=65):
    """(R, A) bool: does artifact a's footprint overlap rectangle r? Rectangles given as (R,) arrays.

    A root's segment is sampled at ``n_samples`` points (tolerance: half the sample spacing)."""
    x0, x1, z0, z1 = (np.asarray(v, float)[:, None, None] for v in (x0, x1, z0, z1))
    L = np.asarray(art["length"], float)
    ang = np.asarray(art["angle"], float)
    radius = np.asarray(art["radius"], float)
    out = np.zeros((x0.shape[0], L.size), dtype=bool)
    # only artifacts that can reach the rectangles' z band are measured; a stone (length 0) is one point
    reach = radius + 0.5 * L
    near = np.flatnonzero(
        (np.asarray(art["z"], float) + reach > z0.min()) & (np.asarray(art["z"], float) - reach < z1.max())
    )
    for idx, samples in ((near[L[near] == 0], 1), (near[L[near] > 0], n_samples)):
        if idx.size == 0:
            continue
        s = np.linspace(-0.5, 0.5, samples) if samples > 1 else np.zeros(1)
        px = np.asarray(art["x"], float)[idx, None] + (L[idx] * np.cos(ang[idx]))[:, None] * s[None, :]  # (A, S)
        pz = np.asarray(art["z"], float)[idx, None] + (L[idx] * np.sin(ang[idx]))[:, None] * s[None, :]
        d = _rect_distance(px[None], pz[None], x0, x1, z0, z1).min(axis=2)  # (R, A)
        out[:, idx] = d < radius[idx][None, :]
    return out


def _frame_rows(truth: Truth, frame_ids, z_near, z_far, x_bounds) -> tuple[np.ndarray, np.ndarray]:
    """The checked track bounds (2, 2) and the row of each frame id in ``truth.frames``.

    Raises
    ------
    ValueError
        Bad bounds, ``z_far <= z_near`` or a frame id the ground truth does not hold.
    """
    xb = np.asarray(x_bounds, float)
    if xb.shape != (2, 2) or np.any(xb[:, 1] <= xb[:, 0]):
        raise ValueError(
            f"x_bounds must be [[xmin, xmax], [xmin, xmax]] (left, right) with xmin < xmax, got {x_bounds!r}"
        )
    if not z_far > z_near:
        raise ValueError(f"z_far must be > z_near, got z_near={z_near}, z_far={z_far}")
    fid = np.asarray(frame_ids, np.int64).ravel()
    fr = truth.frames
    pos = {int(f): i for i, f in enumerate(fr["frame_id"])}
    missing = [int(f) for f in fid if int(f) not in pos]
    if missing:
        raise ValueError(
            f"frame id(s) {missing[:5]} not in the ground truth (ids {int(fr['frame_id'].min())}..{int(fr['frame_id'].max())})"
        )
    return xb, np.array([pos[int(f)] for f in fid], np.int64)


def roi_ground_truth(truth: Truth, frame_ids, z_near: float, z_far: float, x_bounds) -> dict:
    """What lies inside each frame's left and right ROI ground rectangle, at the frame's TRUE position.

    Parameters
    ----------
    truth : Truth, from :func:`read_truth`
    frame_ids : (F,) int, ids of ``truth.frames``
    z_near, z_far : float, the ROI's ground interval ahead of the robot origin (m), e.g. 0.439, 0.689
    x_bounds : (2, 2) float, [[xmin, xmax] left, [xmin, xmax] right] relative to the origin (m)

    Returns
    -------
    dict of (F, 2) arrays (column 0 left, 1 right): ``has_artifact`` (bool, an artifact footprint overlaps
    the rectangle), ``max_height`` (m, the tallest overlapping artifact's height, 0 if none),
    ``terrain`` (object, the patch type at the rectangle centre), ``n_artifacts`` (int).
    """
    xb, idx = _frame_rows(truth, frame_ids, z_near, z_far, x_bounds)
    fr = truth.frames
    z = fr["z_true"][idx]
    x = fr["x_true"][idx]
    F = len(idx)
    has = np.zeros((F, 2), bool)
    hmax = np.zeros((F, 2))
    count = np.zeros((F, 2), np.int64)
    ter = np.empty((F, 2), object)
    art = truth.artifacts
    starts = np.asarray(truth.terrain["z_start"], float)
    types = truth.terrain["type"]
    for side in range(2):
        rx0, rx1 = x + xb[side, 0], x + xb[side, 1]
        rz0, rz1 = z + z_near, z + z_far
        if len(art["x"]):
            ov = (
                np.concatenate(
                    [
                        footprint_overlaps(art, rx0[i : i + 128], rx1[i : i + 128], rz0[i : i + 128], rz1[i : i + 128])
                        for i in range(0, F, 128)
                    ]
                )
                if F
                else np.zeros((0, len(art["x"])), bool)
            )
            has[:, side] = ov.any(axis=1)
            count[:, side] = ov.sum(axis=1)
            hmax[:, side] = np.where(ov, np.asarray(art["height"], float)[None, :], 0.0).max(axis=1)
        zc = 0.5 * (rz0 + rz1)
        k = np.clip(np.searchsorted(starts, zc, side="right") - 1, 0, len(starts) - 1)
        ter[:, side] = types[k]
    return {"has_artifact": has, "max_height": hmax, "terrain": ter, "n_artifacts": count}


# -- what lies under the wheels: the truth features of a sample ------------------------------------------

ARTIFACT_STATS = ("n_artifacts", "n_roots", "max_height", "sum_height", "max_radius")
"""Per rectangle: artifacts whose footprint overlaps it, how many of them are roots, the tallest one's
height (m), their heights' sum (m), the largest footprint radius (m: a stone's disc, a root's half-width)."""
TRUTH_SCOPES = ("wheels", "roi")
"""The ground intervals of a sample: the whole ground its wheels roll over during the motion window, and
the ROI's ground rectangle at the frame's true position."""


def window_ground_interval(trajectory: dict, t_start, t_end, wheelbase: float, wheel_radius: float):
    """The ground interval (along +z, world m) the wheels roll over while the robot drives its motion window.

    Over the window the TRUE origin travels from ``z(t_start)`` to ``z(t_end)``; the rear wheels' contact
    points trail it by half the wheelbase, the front ones lead it by as much (as the ``window="wheels"``
    pairing of :mod:`tcp.data.pairing` counts a wheel on the ground), and a rigid wheel of radius r feels
    any bump within r of its contact point (:func:`tcp.sim.dynamics.rolling_envelope`). So the interval is
    ``[z(t_start) - b/2 - r, z(t_end) + b/2 + r]``.

    Parameters
    ----------
    trajectory : dict
        ``t`` (M,) s, ``z`` (M,) m: the true origin travel (:func:`read_trajectory`).
    t_start, t_end : (R,) float64, s
        Times of the window's first and last IMU sample.
    wheelbase, wheel_radius : float, m

    Returns
    -------
    lo, hi : (R,) float64, m

    Raises
    ------
    ValueError
        A time outside the trajectory's span (by more than one of its sample steps), or t_end < t_start.
    """
    tt, zz = np.asarray(trajectory["t"], float), np.asarray(trajectory["z"], float)
    t0, t1 = np.asarray(t_start, float), np.asarray(t_end, float)
    step = float(np.max(np.diff(tt))) if tt.size > 1 else 0.0
    for name, t in (("t_start", t0), ("t_end", t1)):
        if t.size and (t.min() < tt[0] - step or t.max() > tt[-1] + step):
            raise ValueError(
                f"{name} spans [{t.min():.6g}, {t.max():.6g}] s, outside the trajectory's [{tt[0]:.6g}, {tt[-1]:.6g}] s"
            )
    if np.any(t1 < t0):
        raise ValueError("t_end must be >= t_start for every window")
    reach = 0.5 * float(wheelbase) + float(wheel_radius)
    return np.interp(t0, tt, zz) - reach, np.interp(t1, tt, zz) + reach


def terrain_fractions(terrain: dict, z0, z1, types) -> np.ndarray:
    """(R, T) float64: the share of each interval [z0, z1] (m) that lies on each terrain type of ``types``.

    Patches are ``terrain`` rows [z_start, z_end) (their ragged few-cm boundary blend is ignored, as in
    :func:`roi_ground_truth`); the first patch extends to -inf and the last to +inf, so each row sums to 1
    when every type of the covered patches is in ``types``. An empty interval (z1 == z0) takes the type at z0.
    """
    z0, z1 = np.asarray(z0, float).ravel(), np.asarray(z1, float).ravel()
    if np.any(z1 < z0):
        raise ValueError("every interval needs z1 >= z0")
    starts = np.asarray(terrain["z_start"], float).copy()
    ends = np.asarray(terrain["z_end"], float).copy()
    kinds = np.asarray(terrain["type"], dtype=object)
    if starts.size == 0:
        raise ValueError("the terrain table has no patches")
    order = np.argsort(starts, kind="stable")
    starts, ends, kinds = starts[order], ends[order], kinds[order]
    starts[0], ends[-1] = -np.inf, np.inf
    col = {t: j for j, t in enumerate(types)}
    out = np.zeros((z0.size, len(types)))
    length = z1 - z0
    point = length <= 0
    for s, e, k in zip(starts, ends, kinds):
        if k not in col:
            continue
        inside = np.clip(np.minimum(z1, e) - np.maximum(z0, s), 0.0, None)
        out[:, col[k]] += np.where(point, ((z0 >= s) & (z0 < e)).astype(float), inside / np.where(point, 1.0, length))
    return out


def artifact_stats(art: dict, x0, x1, z0, z1, chunk: int = 128) -> np.ndarray:
    """(R, 5) float64: :data:`ARTIFACT_STATS` of the artifacts whose footprint overlaps each rectangle
    [x0, x1] x [z0, z1] (world m, (R,) arrays; :func:`footprint_overlaps`); zeros where none does."""
    x0, x1, z0, z1 = (np.asarray(v, float).ravel() for v in (x0, x1, z0, z1))
    R = x0.size
    out = np.zeros((R, len(ARTIFACT_STATS)))
    if R == 0 or len(art["x"]) == 0:
        return out
    h = np.asarray(art["height"], float)
    rad = np.asarray(art["radius"], float)
    root = np.asarray(art["kind"], dtype=object) == "root"
    for i in range(0, R, chunk):
        sl = slice(i, i + chunk)
        ov = footprint_overlaps(art, x0[sl], x1[sl], z0[sl], z1[sl])
        out[sl, 0] = ov.sum(axis=1)
        out[sl, 1] = (ov & root[None, :]).sum(axis=1)
        out[sl, 2] = np.where(ov, h[None, :], 0.0).max(axis=1)
        out[sl, 3] = np.where(ov, h[None, :], 0.0).sum(axis=1)
        out[sl, 4] = np.where(ov, rad[None, :], 0.0).max(axis=1)
    return out


def truth_feature_names(types, tracks=("own", "other")) -> list:
    """Column names of :func:`truth_features`: ``<scope>.terrain.<type>`` for each scope of
    :data:`TRUTH_SCOPES`, then ``<track>.<scope>.<stat>`` for each track, scope and :data:`ARTIFACT_STATS`."""
    names = [f"{scope}.terrain.{t}" for scope in TRUTH_SCOPES for t in types]
    return names + [f"{track}.{scope}.{stat}" for track in tracks for scope in TRUTH_SCOPES for stat in ARTIFACT_STATS]


def truth_features(
    truth: Truth,
    frame_ids,
    t_window_start,
    t_window_end,
    z_near: float,
    z_far: float,
    x_bounds,
    wheelbase: float,
    wheel_radius: float,
    types,
) -> np.ndarray:
    """What the simulator put under the wheels of each frame's samples: the truth-feature reference's inputs.

    Two ground intervals per frame (:data:`TRUTH_SCOPES`): ``wheels``, the ground the wheels roll over
    during the motion window (:func:`window_ground_interval` from the true trajectory), and ``roi``, the
    ROI's ground interval ``[z + z_near, z + z_far]`` at the frame's true position z. Per interval the
    terrain-type shares (:func:`terrain_fractions`; the terrain runs across both tracks), and per track
    (its ``x_bounds`` band) and interval the :data:`ARTIFACT_STATS` (:func:`artifact_stats`).

    Parameters
    ----------
    truth : Truth, with a trajectory (:func:`read_truth` of a run from simulator version 4 on)
    frame_ids : (F,) int, ids of ``truth.frames``
    t_window_start, t_window_end : (F,) float64, s: the IMU times bounding each frame's motion window
    z_near, z_far : float, m: the ROI's ground interval ahead of the origin
    x_bounds : (2, 2) float, m: [[xmin, xmax] left, [xmin, xmax] right] of the wheel tracks
    wheelbase, wheel_radius : float, m
    types : list of str, the terrain-type columns (the same for every run of a data set)

    Returns
    -------
    (F, 2, k) float64, k = 2 T + 4 * 5 (T = len(types)): row [f, s] is frame f seen from track s (0 left,
    1 right), its columns :func:`truth_feature_names`: the track's own statistics first, then the other
    track's. Row [f, 0] is thus the frame as left-then-right.

    Raises
    ------
    ValueError
        No trajectory, an unknown frame id, bad bounds, or window times outside the trajectory.
    """
    if truth.trajectory is None:
        raise ValueError("this ground truth has no trajectory (truth/trajectory.csv: simulator version 4 on)")
    xb, idx = _frame_rows(truth, frame_ids, z_near, z_far, x_bounds)
    fr = truth.frames
    z, x = np.asarray(fr["z_true"], float)[idx], np.asarray(fr["x_true"], float)[idx]
    wlo, whi = window_ground_interval(truth.trajectory, t_window_start, t_window_end, wheelbase, wheel_radius)
    if wlo.shape != z.shape:
        raise ValueError(f"t_window_start / t_window_end must have one value per frame ({z.size}), got {wlo.size}")
    intervals = {"wheels": (wlo, whi), "roi": (z + z_near, z + z_far)}
    ter = [terrain_fractions(truth.terrain, *intervals[scope], types) for scope in TRUTH_SCOPES]
    art = truth.artifacts
    stats = np.stack(
        [
            np.concatenate(
                [artifact_stats(art, x + xb[side, 0], x + xb[side, 1], *intervals[scope]) for scope in TRUTH_SCOPES],
                axis=1,
            )
            for side in range(2)
        ],
        axis=1,
    )  # (F, 2, 10)
    F = z.size
    terr = np.concatenate(ter, axis=1)  # (F, 2T)
    out = np.empty((F, 2, terr.shape[1] + 2 * stats.shape[2]))
    for side in range(2):
        out[:, side] = np.concatenate([terr, stats[:, side], stats[:, 1 - side]], axis=1)
    return out
