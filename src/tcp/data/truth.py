"""Ground truth of a simulated run (``<run>/truth/``), for diagnostics only — never a model input.

Files (world metres, SPEC §1 frame):

* ``artifacts.csv``: id, kind (stone | root), x, z, radius, height, length, angle. A stone's footprint is
  the disc of ``radius`` about (x, z) (its outline's largest radius); a root's is the capsule of
  half-width ``radius`` around the segment of ``length`` through (x, z) at ``angle`` (rad, from +x
  towards +z). ``height`` is the artifact's peak height above the surrounding terrain.
* ``terrain.csv``: z_start, z_end, type (patches along the path; boundaries are ragged by a few cm).
* ``frames.csv``: frame_id, t, z_true, x_true, heave, pitch, roll (the true robot origin and body pose
  at the frame time; pitch / roll as in :func:`tcp.robot.camera.rotation_pitch_roll`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tcp.errors import InputError
from tcp.io import read_csv


@dataclass
class Truth:
    artifacts: dict  # column -> (A,) array
    terrain: dict  # z_start, z_end, type
    frames: dict  # frame_id, t, z_true, x_true, heave, pitch, roll


def read_truth(run_root) -> Truth:
    """Read ``<run_root>/truth``; InputError naming the file when it is missing or malformed."""
    d = Path(run_root) / "truth"
    if not d.is_dir():
        raise InputError(d, "no ground truth folder (only simulated runs have one)")
    art = read_csv(d / "artifacts.csv", {"id": int, "kind": str, "x": float, "z": float, "radius": float,
                                         "height": float}, {"length": float, "angle": float})
    art.setdefault("length", np.zeros(len(art["x"])))
    art.setdefault("angle", np.zeros(len(art["x"])))
    ter = read_csv(d / "terrain.csv", {"z_start": float, "z_end": float, "type": str})
    fr = read_csv(d / "frames.csv", {"frame_id": int, "t": float, "z_true": float, "x_true": float,
                                     "pitch": float, "roll": float}, {"heave": float})
    return Truth(artifacts=art, terrain=ter, frames=fr)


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
    near = np.flatnonzero((np.asarray(art["z"], float) + reach > z0.min()) & (np.asarray(art["z"], float) - reach < z1.max()))
    for idx, samples in ((near[L[near] == 0], 1), (near[L[near] > 0], n_samples)):
        if idx.size == 0:
            continue
        s = np.linspace(-0.5, 0.5, samples) if samples > 1 else np.zeros(1)
        px = np.asarray(art["x"], float)[idx, None] + (L[idx] * np.cos(ang[idx]))[:, None] * s[None, :]  # (A, S)
        pz = np.asarray(art["z"], float)[idx, None] + (L[idx] * np.sin(ang[idx]))[:, None] * s[None, :]
        d = _rect_distance(px[None], pz[None], x0, x1, z0, z1).min(axis=2)  # (R, A)
        out[:, idx] = d < radius[idx][None, :]
    return out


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
    xb = np.asarray(x_bounds, float)
    if xb.shape != (2, 2) or np.any(xb[:, 1] <= xb[:, 0]):
        raise ValueError(f"x_bounds must be [[xmin, xmax], [xmin, xmax]] (left, right) with xmin < xmax, got {x_bounds!r}")
    if not z_far > z_near:
        raise ValueError(f"z_far must be > z_near, got z_near={z_near}, z_far={z_far}")
    fid = np.asarray(frame_ids, np.int64).ravel()
    fr = truth.frames
    pos = {int(f): i for i, f in enumerate(fr["frame_id"])}
    missing = [int(f) for f in fid if int(f) not in pos]
    if missing:
        raise ValueError(f"frame id(s) {missing[:5]} not in the ground truth (ids {int(fr['frame_id'].min())}..{int(fr['frame_id'].max())})")
    idx = np.array([pos[int(f)] for f in fid], np.int64)
    z = fr["z_true"][idx]
    x = fr["x_true"][idx]
    F = len(fid)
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
            ov = np.concatenate([footprint_overlaps(art, rx0[i:i + 128], rx1[i:i + 128], rz0[i:i + 128], rz1[i:i + 128])
                                 for i in range(0, F, 128)]) if F else np.zeros((0, len(art["x"])), bool)
            has[:, side] = ov.any(axis=1)
            count[:, side] = ov.sum(axis=1)
            hmax[:, side] = np.where(ov, np.asarray(art["height"], float)[None, :], 0.0).max(axis=1)
        zc = 0.5 * (rz0 + rz1)
        k = np.clip(np.searchsorted(starts, zc, side="right") - 1, 0, len(starts) - 1)
        ter[:, side] = types[k]
    return {"has_artifact": has, "max_height": hmax, "terrain": ter, "n_artifacts": count}
