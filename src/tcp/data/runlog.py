"""The run-log folder format: what a robot (or the simulator) records, and its reader and writer.

A run log is a folder::

    run.yaml        format, name, camera calibration, robot geometry, file names and units
    frames.csv      frame_id,t,file         (image file relative to the folder; t in seconds)
    images/         the frames (JPEG or PNG, RGB)
    imu.csv         t,az                    (vertical specific force, up positive: about +1 g at rest)
    wheels.csv      t,omega_l,omega_r       (wheel angular velocities, rad/s; eq. 3.1)
      or odometry.csv t,z,x,heading         (a pose source, world frame of SPEC §1, metres / rad)
    truth/          optional ground truth (the simulator's), never a model input

``run.yaml`` is written last, so a folder without it is an unfinished log. Its fields are :data:`RUN_FIELDS`
(``simulator``: the simulator's provenance; ``notes``: anything the recorder wants to keep, never read) and
those of its sections :data:`SECTION_FIELDS`; any other field is refused, naming it, since a misspelt
optional field (``time_ofset``) would otherwise be ignored. All times are on one clock
(the IMU's); ``frames.time_offset`` (seconds) is added to frame times to put them there.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from tcp import G
from tcp.core.errors import InputError, WriteError, check_known_fields, write_error
from tcp.core.io import read_csv, replace_path, write_csv, write_text_atomic
from tcp.data.images import read_image_file
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry

FORMAT = "tcp-runlog"
VERSION = 1
IMU_UNITS = {"g": 1.0, "m/s^2": 1.0 / G}
RUN_FIELDS = ("format", "version", "name", "camera", "robot", "frames", "imu", "odometry", "simulator", "notes")
SECTION_FIELDS = {"frames": ("file", "time_offset"), "imu": ("file", "unit", "axis"), "odometry": ("file", "kind")}


@dataclass
class RunLog:
    """One run, read and validated. Arrays are on the IMU clock; accelerations in g."""

    root: Path
    name: str
    calibration: Calibration
    robot: RobotGeometry
    frame_id: np.ndarray  # (F,) int64
    frame_t: np.ndarray  # (F,) float64, time offset applied
    frame_file: np.ndarray  # (F,) object, paths relative to root
    imu_t: np.ndarray  # (N,) float64
    imu_az: np.ndarray  # (N,) float64, g
    odom_t: np.ndarray  # (M,) float64
    odom_z: np.ndarray  # (M,) float64, metres
    odom_x: np.ndarray  # (M,) float64
    odom_heading: np.ndarray  # (M,) float64, rad
    odom_s: np.ndarray  # (M,) float64, path distance travelled (metres)
    meta: dict = field(default_factory=dict)

    @property
    def imu_rate(self) -> float:
        return float(1.0 / np.median(np.diff(self.imu_t)))

    def image_path(self, i: int) -> Path:
        return self.root / str(self.frame_file[i])

    def load_image(self, i: int) -> np.ndarray:
        """Frame ``i`` (index, not id) as RGB uint8 (H, W, 3); InputError naming the file if it cannot be decoded."""
        return read_image(self.image_path(i), frame_id=int(self.frame_id[i]))

    def truth_dir(self) -> Path | None:
        d = self.root / "truth"
        return d if d.is_dir() else None


def read_image(path, frame_id=None) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a frame's PNG or JPEG file (:func:`tcp.data.images.read_image_file`: its declared
    size checked before it is decoded); InputError naming the file (and frame) otherwise."""
    path = Path(path)
    return read_image_file(path, f"{path}" + (f" (frame {frame_id})" if frame_id is not None else ""))


def _check_times(t, path, column="t"):
    if t.size == 0:
        raise InputError(path, f"no rows; expected at least one row with column '{column}'")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(path, f"row {bad[0] + 2}, column '{column}': non-finite time {t[bad[0]]}")
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        raise InputError(
            path,
            f"row {i + 2}, column '{column}': time {float(t[i])!r} is not after the previous row's {float(t[i - 1])!r} (times must increase strictly)",
        )


def _check_finite(a, path, column):
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise InputError(
            path, f"row {bad[0] + 2}, column '{column}': non-finite value {a[bad[0]]} ({bad.size} such rows)"
        )


def integrate_wheel_odometry(t, omega_l, omega_r, robot: RobotGeometry):
    """Dead-reckon the pose from wheel speeds (thesis eq. 3.1), trapezoidal in time.

    Returns z, x, heading (phi, positive towards +x) and the path distance s, each (M,).
    """
    r, L = robot.wheel_radius, robot.track_width
    v = 0.5 * r * (omega_l + omega_r)
    w = (r / L) * (omega_l - omega_r)
    dt = np.diff(t)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    vz, vx = v * np.cos(heading), v * np.sin(heading)
    z = np.concatenate([[0.0], np.cumsum(0.5 * (vz[1:] + vz[:-1]) * dt)])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)])
    s = np.concatenate([[0.0], np.cumsum(0.5 * (np.abs(v[1:]) + np.abs(v[:-1])) * dt)])
    return z, x, heading, s


def path_distance(z, x):
    return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(z), np.diff(x)))])


def _field(d, key, source, kind=dict):
    if key not in d:
        raise InputError(source, f"missing field '{key}'")
    v = d[key]
    if kind is not None and not isinstance(v, kind):
        raise InputError(source, f"field '{key}' must be a {kind.__name__}, got {type(v).__name__}")
    return v


def _file_field(section: dict, key: str, default: str, root: Path, source) -> Path:
    """``root / section[key]`` (``default`` when absent): the name must be a relative path inside the run folder."""
    name = section.get("file", default)
    if not isinstance(name, str) or not _inside(name):
        raise InputError(source, f"field '{key}.file' must be a file name relative to the run folder, got {name!r}")
    return root / name


def _inside(name: str) -> bool:
    """A non-empty relative path that stays inside its folder (no absolute path, no '..')."""
    p = Path(name)
    return bool(name.strip()) and not p.is_absolute() and ".." not in p.parts


def read_runlog(root) -> RunLog:
    """Read and validate a run-log folder; every problem raises InputError naming the file and field or row."""
    root = Path(root)
    meta_path = root / "run.yaml"
    meta = _read_meta(meta_path)
    name = str(meta.get("name") or root.name)
    calibration = Calibration.from_dict(_field(meta, "camera", meta_path), source=meta_path)
    robot = RobotGeometry.from_dict(_field(meta, "robot", meta_path), source=f"{meta_path} (robot)")
    fr, offset = _read_frames(_field(meta, "frames", meta_path), root, meta_path)
    imu, imu_scale = _read_imu(_field(meta, "imu", meta_path), root, meta_path)
    odom_t, z, x, heading, s = _read_odometry(_field(meta, "odometry", meta_path), root, meta_path, robot)
    return RunLog(
        root=root,
        name=name,
        calibration=calibration,
        robot=robot,
        frame_id=fr["frame_id"],
        frame_t=fr["t"] + offset,
        frame_file=fr["file"],
        imu_t=imu["t"],
        imu_az=imu["az"] * imu_scale,
        odom_t=odom_t,
        odom_z=z,
        odom_x=x,
        odom_heading=heading,
        odom_s=s,
        meta=meta,
    )


def _read_meta(meta_path: Path) -> dict:
    """``run.yaml``, checked: a mapping of this format and version, with known fields only (its sections too)."""
    if not meta_path.is_file():
        raise InputError(meta_path, "not a run log: run.yaml not found (an unfinished log has none)")
    try:
        meta = yaml.safe_load(meta_path.read_text())
    except yaml.YAMLError as e:
        raise InputError(meta_path, f"malformed YAML: {e}") from None
    if not isinstance(meta, dict):
        raise InputError(meta_path, "expected a mapping at the top level")
    if meta.get("format") != FORMAT:
        raise InputError(meta_path, f"field 'format' must be {FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("version") != VERSION:
        raise InputError(meta_path, f"field 'version' must be {VERSION}, got {meta.get('version')!r}")
    check_known_fields(meta, RUN_FIELDS, meta_path)
    for section, allowed in SECTION_FIELDS.items():
        if isinstance(meta.get(section), dict):
            check_known_fields(meta[section], allowed, meta_path, f"{section}.")
    return meta


def _read_frames(frames_meta: dict, root: Path, meta_path: Path) -> tuple[dict, float]:
    """The frame table (``frame_id``, ``t``, ``file``: unique ids, increasing times, files inside the run
    folder) and the ``frames.time_offset`` (seconds) to add to its times."""
    fpath = _file_field(frames_meta, "frames", "frames.csv", root, meta_path)
    fr = read_csv(fpath, {"frame_id": int, "t": float, "file": str})
    bad = [i for i, f in enumerate(fr["file"]) if not _inside(f)]
    if bad:
        raise InputError(
            fpath, f"row {bad[0] + 2}, column 'file': {fr['file'][bad[0]]!r} is not a path inside the run folder"
        )
    offset = frames_meta.get("time_offset", 0.0)
    if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not abs(offset) < 1e15:  # NaN fails too
        raise InputError(meta_path, f"field 'frames.time_offset' must be a finite number of seconds, got {offset!r}")
    _check_times(fr["t"], fpath)
    if len(np.unique(fr["frame_id"])) != len(fr["frame_id"]):
        raise InputError(fpath, "column 'frame_id' holds duplicate ids")
    return fr, offset


def _read_imu(imu_meta: dict, root: Path, meta_path: Path) -> tuple[dict, float]:
    """The IMU table (``t`` increasing, ``az`` finite) and the factor that turns its ``imu.unit`` into m/s^2."""
    unit = imu_meta.get("unit")
    if unit not in IMU_UNITS:
        raise InputError(meta_path, f"field 'imu.unit' must be one of {list(IMU_UNITS)}, got {unit!r}")
    ipath = _file_field(imu_meta, "imu", "imu.csv", root, meta_path)
    imu = read_csv(ipath, {"t": float, "az": float})
    _check_times(imu["t"], ipath)
    _check_finite(imu["az"], ipath, "az")
    return imu, IMU_UNITS[unit]


def _read_odometry(odo_meta: dict, root: Path, meta_path: Path, robot: RobotGeometry):
    """The odometry as times, pose (z, x, heading) and path distance s, each (M,): dead-reckoned from wheel
    speeds (``kind: wheels``, :func:`integrate_wheel_odometry`) or read as a pose (``kind: pose``; the
    heading, when absent, from the path's direction)."""
    kind = odo_meta.get("kind")
    if kind == "wheels":
        opath = _file_field(odo_meta, "odometry", "wheels.csv", root, meta_path)
        od = read_csv(opath, {"t": float, "omega_l": float, "omega_r": float})
        _check_times(od["t"], opath)
        for c in ("omega_l", "omega_r"):
            _check_finite(od[c], opath, c)
        z, x, heading, s = integrate_wheel_odometry(od["t"], od["omega_l"], od["omega_r"], robot)
    elif kind == "pose":
        opath = _file_field(odo_meta, "odometry", "odometry.csv", root, meta_path)
        od = read_csv(opath, {"t": float, "z": float, "x": float}, {"heading": float})
        _check_times(od["t"], opath)
        for c in ("z", "x"):
            _check_finite(od[c], opath, c)
        z, x = od["z"], od["x"]
        heading = od.get("heading", np.arctan2(np.gradient(x), np.gradient(z)))
        s = path_distance(z, x)
    else:
        raise InputError(meta_path, f"field 'odometry.kind' must be one of ['wheels', 'pose'], got {kind!r}")
    return od["t"], z, x, heading, s


PARTIAL_MARKER = ".tcp-runlog-partial"  # the first file RunLogWriter writes into <root>.partial


def runlog_meta(path) -> dict | None:
    """``run.yaml`` of a finished tcp run-log folder at ``path`` (a folder, not a symbolic link, whose
    run.yaml is a mapping with format ``tcp-runlog``), else None. Never raises for a bad folder."""
    path = Path(path)
    if path.is_symlink() or not path.is_dir():
        return None
    try:
        meta = yaml.safe_load((path / "run.yaml").read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    return meta if isinstance(meta, dict) and meta.get("format") == FORMAT else None


def partial_path(root) -> Path:
    """Where :class:`RunLogWriter` writes ``root`` until it is complete: ``<root>.partial``."""
    root = Path(root)
    return root.with_name(root.name + ".partial")


def clear_stale_partial(root) -> None:
    """Remove ``<root>.partial`` left by an interrupted :class:`RunLogWriter` (it carries
    :data:`PARTIAL_MARKER`); anything else of that name raises InputError and is left alone."""
    tmp = partial_path(root)
    if not (tmp.exists() or tmp.is_symlink()):
        return
    if tmp.is_symlink() or not tmp.is_dir() or not (tmp / PARTIAL_MARKER).is_file():
        raise InputError(
            tmp,
            f"exists and is not an unfinished run log of tcp's (no {PARTIAL_MARKER} inside); "
            "tcp writes a run log there before renaming it: move it away",
        )
    shutil.rmtree(tmp)


def _check_destination(root: Path, overwrite: bool, note: str = "") -> None:
    if not (root.exists() or root.is_symlink()):
        return
    if not overwrite:
        raise InputError(
            root,
            f"exists already; a run log is written only where nothing is (overwrite=True replaces a tcp run log){note}",
        )
    if runlog_meta(root) is None:
        raise InputError(
            root,
            "exists and is not a tcp run log (a folder with a run.yaml of format "
            f"{FORMAT!r}); overwrite=True replaces only those{note}",
        )


class RunLogWriter:
    """Write a run log frame by frame; the folder appears complete (with run.yaml) only on ``close``.

    Everything is written into ``<root>.partial`` (which carries :data:`PARTIAL_MARKER` from the start)
    and renamed to ``root`` at the end, so an interrupted write never leaves a folder that looks like a
    finished log. An existing ``root`` is an error unless ``overwrite`` and it is a tcp run log; then it
    is replaced only once the new log is complete (:func:`tcp.core.io.replace_path`). A stale ``<root>.partial`` is
    removed only when it carries the marker.
    """

    def __init__(
        self,
        root,
        name,
        calibration: Calibration,
        robot: RobotGeometry,
        image_format="jpg",
        jpeg_quality=95,
        overwrite=False,
    ):
        if image_format not in ("jpg", "png"):
            raise ValueError(f"image_format must be one of ['jpg', 'png'], got {image_format!r}")
        self.root = Path(root)
        self.overwrite = bool(overwrite)
        _check_destination(self.root, self.overwrite)
        self.tmp = partial_path(self.root)
        clear_stale_partial(self.root)
        self.tmp.mkdir(parents=True)
        try:
            (self.tmp / PARTIAL_MARKER).write_text("an unfinished tcp run log (RunLogWriter); safe to delete\n")
        except OSError as e:
            self.discard()
            raise write_error(self.tmp / PARTIAL_MARKER, e) from e
        (self.tmp / "images").mkdir()
        self.name, self.calibration, self.robot = name, calibration, robot
        self.image_format, self.jpeg_quality = image_format, int(jpeg_quality)
        self._frames: dict[str, list] = {"frame_id": [], "t": [], "file": []}
        self._imu = None
        self._odom = None
        self.extra_meta: dict[str, Any] = {}

    @property
    def truth_dir(self) -> Path:
        d = self.tmp / "truth"
        d.mkdir(exist_ok=True)
        return d

    def add_frame(self, t: float, rgb: np.ndarray, frame_id: int | None = None):
        fid = len(self._frames["t"]) if frame_id is None else int(frame_id)
        rel = f"images/{fid:06d}.{self.image_format}"
        bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_format == "jpg" else []
        path = self.tmp / rel
        ok, buf = cv2.imencode(f".{self.image_format}", bgr, params)  # the bytes cv2.imwrite writes
        if not ok:
            raise WriteError(path, f"OpenCV could not encode the {bgr.shape[1]} x {bgr.shape[0]} frame")
        try:  # written here, not by cv2.imwrite, which hides the cause (a full disk) behind False
            with open(path, "wb") as f:
                f.write(buf.tobytes())
        except OSError as e:
            raise write_error(path, e) from e
        self._frames["frame_id"].append(fid)
        self._frames["t"].append(float(t))
        self._frames["file"].append(rel)

    def discard(self) -> None:
        """Remove the unfinished ``<root>.partial`` (after a failed write: a full disk gets its space back)."""
        shutil.rmtree(self.tmp, ignore_errors=True)

    def set_imu(self, t, az, unit="g"):
        if unit not in IMU_UNITS:
            raise ValueError(f"unit must be one of {list(IMU_UNITS)}, got {unit!r}")
        self._imu = (np.asarray(t, float), np.asarray(az, float), unit)

    def set_wheels(self, t, omega_l, omega_r):
        self._odom = (
            "wheels",
            {"t": np.asarray(t, float), "omega_l": np.asarray(omega_l, float), "omega_r": np.asarray(omega_r, float)},
        )

    def set_pose(self, t, z, x, heading):
        self._odom = (
            "pose",
            {
                "t": np.asarray(t, float),
                "z": np.asarray(z, float),
                "x": np.asarray(x, float),
                "heading": np.asarray(heading, float),
            },
        )

    def close(self) -> Path:
        if self._imu is None or self._odom is None:
            raise ValueError("a run log needs IMU and odometry before close(): call set_imu and set_wheels/set_pose")
        write_csv(
            self.tmp / "frames.csv",
            {k: np.asarray(v, dtype=np.float64) if k == "t" else v for k, v in self._frames.items()},
            float_format="%.6f",
        )
        t, az, unit = self._imu
        write_csv(self.tmp / "imu.csv", {"t": t, "az": az}, float_format="%.6f")
        kind, cols = self._odom
        ofile = "wheels.csv" if kind == "wheels" else "odometry.csv"
        write_csv(self.tmp / ofile, cols, float_format="%.9g")
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "camera": self.calibration.to_dict(),
            "robot": self.robot.to_dict(),
            "frames": {"file": "frames.csv", "time_offset": 0.0},
            "imu": {"file": "imu.csv", "unit": unit, "axis": "vertical specific force, up positive"},
            "odometry": {"file": ofile, "kind": kind},
            **self.extra_meta,
        }
        write_text_atomic(self.tmp / "run.yaml", yaml.safe_dump(meta, sort_keys=False))
        # again: something may have appeared there meanwhile
        _check_destination(self.root, self.overwrite, note=f"; the new run log is left in {self.tmp}")
        replace_path(self.tmp, self.root)
        (self.root / PARTIAL_MARKER).unlink()
        return self.root
