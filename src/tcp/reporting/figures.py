"""Figures a person looks at before trusting a data set (issue 3): frames and vibration, as recorded.

* :func:`contact_sheet` — a grid of frames per terrain type with the projected wheel-track ROIs drawn on
  them, coloured by what the ground truth says lies inside (the thesis's Fig. 1.7/1.8 and 3.9 analogues).
* :func:`acceleration_trace` — a run's vertical acceleration against time (or distance) with each paired
  frame's motion segment marked, found by the same :func:`tcp.data.pairing.pair_frames` call as training.
* :func:`write_data_figures` — both, for a data set, into an output folder (and next to the data when
  that is the simulator's cache).

The ground truth (``<run>/truth``, simulated runs only) is used for colours and labels, never as an input
of anything else. Every figure is written atomically (temporary file, then ``os.replace``).
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tcp.core.cachekey import FIGURE_LIBRARIES, cache_root, code_key, figure_modules, sha256_file
from tcp.data.pairing import WINDOWS, pair_frames
from tcp.data.runlog import RunLog
from tcp.data.sources import fingerprint_runs, read_run
from tcp.data.truth import read_truth, roi_ground_truth
from tcp.core.io import atomic_path
from tcp.stages.roi import WheelTrackRoi, wheel_track_x_bounds

CONTACT_SHEET = "contact_sheet.png"
ACCELERATION_TRACE = "acceleration_trace.png"

# RGB colours of an ROI outline: the truth says an artifact overlaps it / it is clear / there is no truth.
COLOUR_ARTIFACT = (235, 30, 30)
COLOUR_CLEAR = (30, 225, 60)
COLOUR_UNKNOWN = (255, 210, 0)
NO_TRUTH_ROW = "all"

# contact-sheet layout, pixels
_MARGIN = 12
_GAP = 8
_TITLE_H = 34
_ROW_HEADER_H = 26
_CAPTION_H = 20
_LINE = 2
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_BG = (255, 255, 255)
_INK = (20, 20, 20)


# ---- ground truth per frame ---------------------------------------------------------------------------


def frame_truth(run: RunLog, roi_stage) -> dict | None:
    """Per-frame ground truth of a run's ROIs, or None for a log without ``truth/``.

    Returns
    -------
    dict with ``terrain`` (F,) object (the patch type at the left ROI's centre) and ``has_artifact`` (F, 2)
    bool (left, right), aligned with ``run.frame_id``.
    """
    if run.truth_dir() is None:
        return None

    z_near, z_far = roi_stage.ground_interval(run.calibration)
    gt = roi_ground_truth(read_truth(run.root), run.frame_id, z_near, z_far, wheel_track_x_bounds(run.robot))
    return {
        "terrain": np.asarray(gt["terrain"][:, 0], dtype=object),
        "has_artifact": np.asarray(gt["has_artifact"], bool),
    }


def _terrain_order(runs) -> list:
    """Terrain type names in the simulator config's order, where a run records it."""
    for run in runs:
        types = ((run.meta.get("simulator") or {}).get("config") or {}).get("terrain_types")
        if types:
            return [str(t) for t in types]
    return []


# ---- contact sheet ------------------------------------------------------------------------------------


def select_frames(terrain, has_artifact, per_type: int, order=()) -> dict:
    """Pick up to ``per_type`` frames of each terrain type: half with an artifact in an ROI, half without.

    Within each group the frames are spread evenly over the candidates (deterministic). When one group
    has too few frames, the other fills the row.

    Parameters
    ----------
    terrain : (N,) object, the terrain type of each candidate frame
    has_artifact : (N,) bool or None (no truth: every frame counts as "without")
    per_type : int >= 1
    order : sequence of str, preferred row order; other types follow alphabetically

    Returns
    -------
    dict type -> (k,) int64 indices into the candidates, frames with an artifact first, rows in order
    """
    if not (isinstance(per_type, (int, np.integer)) and per_type >= 1):
        raise ValueError(f"per_type must be an integer >= 1, got {per_type!r}")
    terrain = np.asarray(terrain, dtype=object)
    has = np.zeros(terrain.size, bool) if has_artifact is None else np.asarray(has_artifact, bool)
    if has.shape != terrain.shape:
        raise ValueError(f"has_artifact must have the shape of terrain {terrain.shape}, got {has.shape}")
    present = set(terrain.tolist())
    types = [t for t in order if t in present] + sorted(present - set(order))

    def spread(idx, k):
        if k <= 0 or idx.size == 0:
            return idx[:0]
        return idx[np.unique(np.round(np.linspace(0, idx.size - 1, min(k, idx.size))).astype(np.int64))]

    out = {}
    for t in types:
        with_a = np.flatnonzero((terrain == t) & has)
        without = np.flatnonzero((terrain == t) & ~has)
        k_a = min(with_a.size, math.ceil(per_type / 2))
        k_c = min(without.size, per_type - k_a)
        k_a = min(with_a.size, per_type - k_c)
        out[t] = np.concatenate([spread(with_a, k_a), spread(without, k_c)]).astype(np.int64)
    return out


def draw_rois(image, polygons, colours, thickness=_LINE) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with each ROI polygon (2, 4, 2) pixel corners outlined.

    ``colours``: one RGB tuple per polygon. Polygons with a non-finite corner (behind the camera) are skipped.
    """
    out = np.ascontiguousarray(image).copy()
    for poly, colour in zip(np.asarray(polygons, float), colours):
        if not np.isfinite(poly).all():
            continue
        pts = np.round(poly).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(
            out, [pts], isClosed=True, color=tuple(int(c) for c in colour), thickness=thickness, lineType=cv2.LINE_8
        )
    return out


def roi_colours(has_artifact) -> list:
    """RGB outline colour of each ROI: artifact / clear per the truth, or unknown (None: no truth)."""
    if has_artifact is None:
        return [COLOUR_UNKNOWN, COLOUR_UNKNOWN]
    return [COLOUR_ARTIFACT if h else COLOUR_CLEAR for h in has_artifact]


@dataclass(frozen=True)
class SheetCell:
    """One thumbnail of a contact sheet: which frame, and where it lies in the sheet (pixels)."""

    run: str
    frame_id: int
    terrain: str
    has_artifact: tuple | None  # (left, right) per the truth; None without truth
    x0: int  # column of the thumbnail's top-left pixel in the sheet
    y0: int  # row of the thumbnail's top-left pixel in the sheet
    scale: float  # thumbnail pixels per image pixel


@dataclass(frozen=True)
class ContactSheet:
    path: Path
    width: int
    height: int
    thumb_width: int
    thumb_height: int
    cells: tuple  # of SheetCell


def _text(img, text, org, scale=0.5, colour=_INK, thickness=1):
    cv2.putText(img, text, org, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _write_png(rgb, out_png) -> Path:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {out_png} as PNG")
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        tmp.write_bytes(buf.tobytes())
    return out_png


def contact_sheet(run_paths, out_png, per_type=4, roi_stage=None, thumb_width=384) -> ContactSheet:
    """A grid of frames per terrain type with the projected wheel-track ROIs drawn (thesis Fig. 1.7/1.8, 3.9).

    Rows are the terrain types found at the ROI centre by the runs' ground truth (one row ``"all"`` when
    no run has truth); each row shows up to ``per_type`` frames, about half with an artifact inside an
    ROI and half without. Each ROI trapezoid is outlined in :data:`COLOUR_ARTIFACT` when the truth says an
    artifact overlaps its ground rectangle, :data:`COLOUR_CLEAR` when not, :data:`COLOUR_UNKNOWN` without
    truth. The trapezoids are the nominal projection the ``roi`` stage uses (the body's pitch and roll
    move the ground under them, as on a real robot); the truth is taken at the frame's true position.

    Parameters
    ----------
    run_paths : sequence of path-like, run-log folders
    out_png : path-like, written atomically
    per_type : int >= 1, thumbnails per row
    roi_stage : roi stage or None (``WheelTrackRoi()``)
    thumb_width : int, thumbnail width in pixels (height follows the image aspect)

    Returns
    -------
    ContactSheet: the path, the sheet size and each thumbnail's frame and position.
    """
    run_paths = [Path(p) for p in run_paths]
    if not run_paths:
        raise ValueError("run_paths is empty: expected at least one run-log folder")
    if not (isinstance(thumb_width, (int, np.integer)) and thumb_width >= 16):
        raise ValueError(f"thumb_width must be an integer >= 16 (pixels), got {thumb_width!r}")
    roi_stage = roi_stage or WheelTrackRoi()
    runs = [read_run(p) for p in run_paths]
    truths = [frame_truth(r, roi_stage) for r in runs]
    any_truth = any(t is not None for t in truths)
    cand_run, cand_idx, cand_ter, cand_has = _candidate_frames(runs, truths, any_truth)
    rows = select_frames(cand_ter, cand_has.any(axis=1) if any_truth else None, int(per_type), _terrain_order(runs))

    W0, H0 = runs[0].calibration.width, runs[0].calibration.height
    tw = int(thumb_width)
    th = max(1, int(round(tw * H0 / W0)))
    cell_h = th + _CAPTION_H
    width = 2 * _MARGIN + per_type * tw + (per_type - 1) * _GAP
    height = _TITLE_H + len(rows) * (_ROW_HEADER_H + cell_h + _GAP) + _MARGIN
    sheet = _titled_sheet(height, width, any_truth)
    cells = []
    y = _TITLE_H
    polys = {}
    for terrain, picks in rows.items():
        n_all = int((cand_ter == terrain).sum())
        n_art = int(cand_has[cand_ter == terrain].any(axis=1).sum())
        header = f"{terrain}: {n_all} frames" + (f", {n_art} with an artifact in an ROI" if any_truth else "")
        _text(sheet, header, (_MARGIN, y + 18), 0.6, thickness=2 if any_truth else 1)
        y_img = y + _ROW_HEADER_H
        for j, c in enumerate(picks):
            run = runs[cand_run[c]]
            if id(run) not in polys:
                polys[id(run)] = roi_stage.polygons(run.calibration, run.robot)
            has = tuple(bool(h) for h in cand_has[c]) if truths[cand_run[c]] is not None else None
            corner = (_MARGIN + j * (tw + _GAP), y_img)
            cells.append(_draw_cell(sheet, run, int(cand_idx[c]), polys[id(run)], has, str(terrain), corner, (tw, th)))
        y = y_img + cell_h + _GAP
    path = _write_png(sheet, out_png)
    return ContactSheet(path=path, width=width, height=height, thumb_width=tw, thumb_height=th, cells=tuple(cells))


def _candidate_frames(runs, truths, any_truth: bool):
    """Every frame of the runs as a candidate thumbnail: its run (index into ``runs``), its index in the run,
    its terrain row (:data:`NO_TRUTH_ROW` when no run has truth, ``"no truth"`` for a run without it among
    runs with it) and its (left, right) artifact flags (False without truth); four arrays over the frames."""
    cand_run, cand_idx, cand_ter, cand_has = [], [], [], []
    for k, (run, tr) in enumerate(zip(runs, truths)):
        n = run.frame_id.size
        cand_run.append(np.full(n, k))
        cand_idx.append(np.arange(n))
        if tr is None:
            cand_ter.append(np.full(n, NO_TRUTH_ROW if not any_truth else "no truth", dtype=object))
            cand_has.append(np.zeros((n, 2), bool))
        else:
            cand_ter.append(tr["terrain"])
            cand_has.append(tr["has_artifact"])
    return np.concatenate(cand_run), np.concatenate(cand_idx), np.concatenate(cand_ter), np.concatenate(cand_has)


def _titled_sheet(height: int, width: int, any_truth: bool) -> np.ndarray:
    """A blank (height, width, 3) sheet with the title and the legend of the ROI colours drawn."""
    sheet = np.full((height, width, 3), _BG, np.uint8)
    title = "Frames per terrain type, wheel-track ROIs drawn: "
    _text(sheet, title, (_MARGIN, 22), 0.6)
    x_leg = _MARGIN + cv2.getTextSize(title, _FONT, 0.6, 1)[0][0]
    legend = (
        [("artifact in ROI", COLOUR_ARTIFACT), ("clear", COLOUR_CLEAR)]
        if any_truth
        else [("no ground truth", COLOUR_UNKNOWN)]
    )
    for name, colour in legend:
        cv2.rectangle(sheet, (x_leg, 10), (x_leg + 22, 24), colour, -1)
        _text(sheet, name, (x_leg + 28, 22), 0.55)
        x_leg += 40 + cv2.getTextSize(name, _FONT, 0.55, 1)[0][0]
    return sheet


def _draw_cell(sheet, run: RunLog, i: int, polygons, has, terrain: str, corner, size) -> SheetCell:
    """Draw frame ``i`` of ``run`` into ``sheet`` as a thumbnail of ``size`` (width, height) at ``corner``
    (x0, y0), its ROI ``polygons`` (image pixels) outlined in the colours of ``has``, with its caption."""
    (x0, y_img), (tw, th) = corner, size
    img = run.load_image(i)
    s = tw / img.shape[1]
    thumb = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
    thumb = draw_rois(thumb, polygons * s, roi_colours(has))
    sheet[y_img : y_img + th, x0 : x0 + tw] = thumb[:th, :tw]
    fid = int(run.frame_id[i])
    _text(sheet, f"{run.name}  frame {fid}  {terrain}", (x0 + 2, y_img + th + 15), 0.42)
    return SheetCell(run.name, fid, terrain, has, x0, y_img, s)


# ---- acceleration trace -------------------------------------------------------------------------------


def trace_segments(run: RunLog, roi_stage=None, window="wheels", min_speed=0.05, max_imu_gap=0.05) -> dict:
    """Each paired frame's motion segment, from :func:`tcp.data.pairing.pair_frames` as in training.

    Returns
    -------
    dict of (P,) arrays over the paired frames: ``frame_id`` int64, ``start``/``stop`` int64 (IMU sample
    range ``[start, stop)``), ``t0``/``t1`` float64 (first and last sample time), ``has_artifact`` (P, 2)
    bool or None (no truth); plus ``skipped`` (Counter of skip reasons) and ``n_frames``.
    """
    if window not in WINDOWS:
        raise ValueError(f"window must be one of {list(WINDOWS)}, got {window!r}")
    roi_stage = roi_stage or WheelTrackRoi()
    z_near, z_far = roi_stage.ground_interval(run.calibration)
    pr = pair_frames(
        run.frame_t,
        run.imu_t,
        run.odom_t,
        run.odom_s,
        z_near,
        z_far,
        run.robot.wheelbase,
        window=window,
        min_speed=min_speed,
        max_imu_gap=max_imu_gap,
    )
    ok = np.flatnonzero(pr.ok)
    tr = frame_truth(run, roi_stage)
    return {
        "frame_id": run.frame_id[ok].astype(np.int64),
        "start": pr.start[ok],
        "stop": pr.stop[ok],
        "t0": run.imu_t[pr.start[ok]],
        "t1": run.imu_t[pr.stop[ok] - 1],
        "has_artifact": None if tr is None else tr["has_artifact"][ok],
        "skipped": pr.skipped,
        "n_frames": int(run.frame_id.size),
    }


def _true_z(run: RunLog, t):
    """True robot z at times t from the truth's frame poses, extended by odometry outside them; None without truth."""
    if run.truth_dir() is None:
        return None

    fr = read_truth(run.root).frames
    ft, fz = np.asarray(fr["t"], float), np.asarray(fr["z_true"], float)
    s = np.interp(t, run.odom_t, run.odom_s)
    z = np.interp(t, ft, fz)
    s0, s1 = np.interp([ft[0], ft[-1]], run.odom_t, run.odom_s)
    z = np.where(t < ft[0], fz[0] + (s - s0), z)
    return np.where(t > ft[-1], fz[-1] + (s - s1), z)


def acceleration_trace(
    run_path,
    out_png,
    roi_stage=None,
    window="wheels",
    max_seconds=None,
    x_axis="time",
    min_speed=0.05,
    max_imu_gap=0.05,
) -> Path:
    """Vertical acceleration of a run with each paired frame's motion segment marked.

    The upper panel is the IMU's vertical specific force (g); each paired frame's segment is a shaded span
    (alternating colours; red when the truth puts an artifact in one of its ROIs). The lower panel lays the
    same segments out in two lanes (even / odd frames, since neighbouring windows overlap) with frame ids
    at intervals, and, for simulated runs, the terrain type under the robot.

    Parameters
    ----------
    run_path : path-like, a run-log folder
    out_png : path-like, written atomically
    roi_stage : roi stage or None (``WheelTrackRoi()``): its ground interval sets the windows
    window : {'wheels', 'origin'}, as ``pairing.window``
    max_seconds : float or None, plot only the first ``max_seconds`` of the IMU log (None: all)
    x_axis : {'time', 'distance'}, seconds since the log's start or odometry path distance (m)
    min_speed, max_imu_gap : as ``pairing.min_speed`` / ``pairing.max_imu_gap``
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if x_axis not in ("time", "distance"):
        raise ValueError(f"x_axis must be one of ['time', 'distance'], got {x_axis!r}")
    if max_seconds is not None and not (np.isfinite(max_seconds) and max_seconds > 0):
        raise ValueError(f"max_seconds must be > 0 or None, got {max_seconds!r}")
    run = read_run(run_path)
    seg = trace_segments(run, roi_stage, window, min_speed, max_imu_gap)
    t_start = float(run.imu_t[0])
    t_end = float(run.imu_t[-1]) if max_seconds is None else t_start + float(max_seconds)
    keep = run.imu_t <= t_end

    def to_x(t):
        t = np.asarray(t, float)
        return t - t_start if x_axis == "time" else np.interp(t, run.odom_t, run.odom_s)

    x_imu = to_x(run.imu_t[keep])
    shown = seg["t0"] <= t_end
    fid, x0, x1 = seg["frame_id"][shown], to_x(seg["t0"][shown]), to_x(np.minimum(seg["t1"][shown], t_end))
    art = None if seg["has_artifact"] is None else seg["has_artifact"][shown].any(axis=1)

    width = float(np.clip(8 + (x_imu[-1] - x_imu[0]) / (15 if x_axis == "time" else 3), 10, 24))
    fig, (ax, lane) = plt.subplots(2, 1, figsize=(width, 5.5), sharex=True, gridspec_kw={"height_ratios": [4, 1.3]})
    _draw_segments(ax, lane, x0, x1, art)
    ax.plot(x_imu, run.imu_az[keep], color="k", lw=0.5)
    ax.set_ylabel("vertical acceleration, g")
    _label_lanes(lane, fid, x0, x1)
    _mark_terrain(ax, run, run.imu_t[keep], x_imu)
    lane.set_xlabel("time since the log's start, s" if x_axis == "time" else "path distance (odometry), m")
    _segment_legend(ax, art)
    skipped = ", ".join(f"{r}: {n}" for r, n in sorted(seg["skipped"].items())) or "none"
    fig.suptitle(
        f"{run.name}: vertical acceleration, pairing window '{window}' — {seg['frame_id'].size} of "
        f"{seg['n_frames']} frames paired (skipped: {skipped})"
        + ("" if max_seconds is None else f"; first {max_seconds:g} s"),
        fontsize=10,
    )
    fig.tight_layout()
    out_png = Path(out_png)
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)
    return out_png


_SPAN_COLOURS = ("#4C72B0", "#55A868")  # a paired segment of an even / odd frame
_SPAN_ARTIFACT = "#D62728"  # a paired segment whose ROIs hold an artifact (truth)


def _draw_segments(ax, lane, x0, x1, art) -> None:
    """Each paired segment ``[x0, x1]`` as a shaded span on ``ax`` and a bar in its lane (even / odd frames:
    neighbouring windows overlap), alternating colours; red where ``art`` (the truth) says an artifact."""
    for k in range(x0.size):
        hot = art is not None and art[k]
        colour = _SPAN_ARTIFACT if hot else _SPAN_COLOURS[k % 2]
        ax.axvspan(x0[k], x1[k], color=colour, alpha=0.22 if hot else 0.10, lw=0)
        lane.broken_barh(
            [(x0[k], x1[k] - x0[k])], (1.1 - 1.0 * (k % 2), 0.8), color=colour, alpha=0.85 if hot else 0.55
        )


def _label_lanes(lane, fid, x0, x1) -> None:
    """Frame ids on the lane bars, at intervals (about 25 in all), and the lanes' names."""
    step = max(1, int(np.ceil(fid.size / 25)))
    step += step % 2 == 0 and step > 1  # odd, so that both lanes get labels
    for k in range(0, fid.size, step):
        lane.text(0.5 * (x0[k] + x1[k]), 1.5 - 1.0 * (k % 2), str(fid[k]), ha="center", va="center", fontsize=7)
    lane.set_yticks([0.5, 1.5], ["odd", "even"])
    lane.set_ylim(0, 2.0)


def _mark_terrain(ax, run: RunLog, t, x) -> None:
    """For a run with truth, the terrain type under the robot at times ``t`` (plotted at ``x``): each stretch
    named on a top axis, each change a dashed line. Nothing without truth."""
    z = _true_z(run, t)
    if z is None:
        return
    ter = read_truth(run.root).terrain
    starts, types = np.asarray(ter["z_start"], float), ter["type"]
    k = np.clip(np.searchsorted(starts, z, side="right") - 1, 0, len(starts) - 1)
    change = np.flatnonzero(np.diff(k)) + 1
    bounds = np.concatenate([[0], change, [k.size - 1]])
    lane2 = ax.secondary_xaxis("top")
    lane2.set_xticks(
        [0.5 * (x[a] + x[b]) for a, b in zip(bounds[:-1], bounds[1:])],
        [str(types[k[a]]) for a in bounds[:-1]],
        fontsize=7,
    )
    for b in change:
        ax.axvline(x[b], color="0.4", lw=0.8, ls="--")


def _segment_legend(ax, art) -> None:
    """The legend of the segment colours (the artifact colour only where there is truth)."""
    from matplotlib.patches import Patch

    handles = [
        Patch(color=_SPAN_COLOURS[0], alpha=0.4, label="paired segment (even frame)"),
        Patch(color=_SPAN_COLOURS[1], alpha=0.4, label="paired segment (odd frame)"),
    ]
    if art is not None:
        handles.append(Patch(color=_SPAN_ARTIFACT, alpha=0.5, label="artifact in an ROI (truth)"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, ncols=3)


# ---- both, for a data set -----------------------------------------------------------------------------


def data_folder(run_paths) -> Path | None:
    """Where figures go "next to the data": the common parent of simulated runs when it is an entry of tcp's
    own simulator cache (``<cache>/sim/<key>``), or None for anything else: a folder of the user's, even one
    of simulated runs with ``truth/``, is never written to."""

    paths = [Path(p) for p in run_paths]
    parents = {p.resolve().parent for p in paths}
    if len(parents) != 1:
        return None
    parent = parents.pop()
    if parent.parent != (cache_root() / "sim").resolve():
        return None
    simulated = all((p / "truth").is_dir() for p in paths)
    return parent if simulated else None


def data_key(run_paths) -> str:
    """A content key of the runs as the figures show them: :func:`tcp.data.sources.fingerprint_runs` and the
    bytes of every file under each run's ``truth/`` (the figures' colours and labels)."""
    import hashlib

    h = hashlib.sha256(fingerprint_runs(run_paths).encode())
    for root in run_paths:
        truth = Path(root) / "truth"
        if truth.is_dir():
            for f in sorted(p for p in truth.rglob("*") if p.is_file()):
                h.update(f"{f.relative_to(truth)}:{f.stat().st_size}:".encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def figure_code(roi_stage=None) -> str:
    """A key (16 hex characters) of the code that draws the figures: :func:`tcp.core.cachekey.code_key` of
    :func:`tcp.core.cachekey.figure_modules` (this module, the ROI stage's, pairing, run-log and truth reading)
    and the drawing libraries. Editing any of them draws the figures again."""
    import hashlib
    import json

    code = code_key(figure_modules(roi_stage), FIGURE_LIBRARIES)
    return hashlib.sha256(json.dumps(code, sort_keys=True).encode()).hexdigest()[:16]


COPIES_MANIFEST = ".figures.json"
"""Beside the data: which figures tcp wrote there, for which key, with which SHA-256 (:func:`_refresh_copies`)."""


def _read_manifest(path: Path) -> dict | None:
    """``{"key": str, "files": {name: sha256}}`` or None when absent; an unreadable or malformed one reads as
    "tcp wrote nothing here" (``{"key": None, "files": {}}``): no file it would vouch for is replaced."""
    import json

    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        doc = None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        return {"key": None, "files": {}}
    return {"key": doc.get("key"), "files": files}


def _refresh_copies(written, folder: Path, key: str) -> None:
    """Copy ``written`` into ``folder`` (a simulator cache entry) where a figure is missing, or where the key
    it was drawn for differs and the file there is still the one tcp wrote (its SHA-256 is in
    :data:`COPIES_MANIFEST`; a folder without a manifest holds only copies of an older tcp). A file changed
    since (someone else's) is kept. Each copy and the manifest are written atomically; a failure only warns."""
    import json

    manifest_path = folder / COPIES_MANIFEST
    manifest = _read_manifest(manifest_path)
    ours = {}
    for f in written:
        target = folder / f.name
        if target.exists():
            try:
                current = sha256_file(target)
            except OSError:
                continue
            own = manifest is None or manifest["files"].get(f.name) == current
            if not own:
                continue  # not tcp's file (any more): kept
            if manifest is not None and manifest["key"] == key:
                ours[f.name] = current
                continue
        if _copy_quietly(f, target):
            ours[f.name] = sha256_file(f)
    try:
        with atomic_path(manifest_path) as tmp:
            tmp.write_text(json.dumps({"version": 1, "key": key, "files": ours}, sort_keys=True))
    except OSError as e:
        warnings.warn(f"could not write {manifest_path}: {e}", stacklevel=2)


def write_data_figures(
    run_paths, out_dir, roi_stage=None, window="wheels", per_type=4, trace_seconds=120.0, cache_key: str | None = None
) -> list[Path]:
    """Write the contact sheet (all runs) and the first run's acceleration trace into ``out_dir``.

    Nothing is written outside ``out_dir`` and tcp's cache. For runs simulated into the cache they are also
    copied next to the data (:func:`data_folder`) when they are not there yet or were drawn for another key
    (:func:`_refresh_copies`). With ``cache_key`` (a key of the ROI config; the data's content key
    :func:`data_key`, the drawing code's key :func:`figure_code` and the other arguments are added to it) the
    two figures are also kept in ``<cache>/figures/``, and a later call with the same keys copies them
    instead of drawing them again (a sweep's jobs). A failure to write a copy only warns.

    Returns
    -------
    list of Path: ``out_dir/contact_sheet.png``, ``out_dir/acceleration_trace.png``
    """
    run_paths = [Path(p) for p in run_paths]
    if not run_paths:
        raise ValueError("run_paths is empty: expected at least one run-log folder")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    beside = data_folder(run_paths)
    key = f"{cache_key}-{data_key(run_paths)}-{figure_code(roi_stage)}-{window}-{per_type}-{trace_seconds:g}"
    keyed = None
    if cache_key is not None:
        keyed = cache_root() / "figures" / key
        cached = [keyed / CONTACT_SHEET, keyed / ACCELERATION_TRACE]
        if all(f.is_file() for f in cached):
            written = []
            for f in cached:
                with atomic_path(out_dir / f.name) as tmp:
                    shutil.copyfile(f, tmp)
                written.append(out_dir / f.name)
            if beside is not None and os.access(beside, os.W_OK):
                _refresh_copies(written, beside, key)
            return written
    sheet = contact_sheet(run_paths, out_dir / CONTACT_SHEET, per_type=per_type, roi_stage=roi_stage).path
    trace = acceleration_trace(
        run_paths[0], out_dir / ACCELERATION_TRACE, roi_stage=roi_stage, window=window, max_seconds=trace_seconds
    )
    written = [sheet, trace]
    if beside is not None and os.access(beside, os.W_OK):
        _refresh_copies(written, beside, key)
    if keyed is not None:
        for f in written:
            if not (keyed / f.name).exists():
                _copy_quietly(f, keyed / f.name)
    return written


def _copy_quietly(f: Path, target: Path) -> bool:
    """Copy atomically; a failure only warns (a copy beside the data or in the cache is a convenience).
    Returns whether the copy was written."""
    try:
        with atomic_path(target) as tmp:
            shutil.copyfile(f, tmp)
    except OSError as e:
        warnings.warn(f"could not write the copy {target}: {e}", stacklevel=2)
        return False
    return True
