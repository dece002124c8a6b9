"""The side file of a bag: what no ROS message holds.

The camera pose (our ``R``, ``C``), the robot geometry and the run log's frame ids have no place in the
bag's messages; they are written to a side file (format ``tcp-rosbag-extrinsics``, version 1): ``<bag>/tcp_extrinsics.yaml`` in a ROS 2 bag
folder, ``<name>.tcp_extrinsics.yaml`` beside a ROS 1 ``<name>.bag`` file::

    format: tcp-rosbag-extrinsics
    version: 1
    name: run_000
    time_base_ns: 0          # subtracted from every stamp on reading
    camera: {convention: camera_pose, width, height, K, R, C, distortion}   # as in run.yaml
    robot: {wheel_radius, track_inner_half, wheel_width, wheelbase}
    frame_ids: [0, 1, ...]   # the run log's frame ids, in frame order
    topics: {image, camera_info, imu, odom | joint_states}

:func:`side_file_mapping` is what the writer puts there; the reader takes the camera pose and the robot
from it where the config does not give them, subtracts ``time_base_ns`` from every stamp, and names the
frames by ``frame_ids`` (:func:`side_frame_ids`: never guessed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from tcp.core.errors import InputError
from tcp.data.rosbag.config import RosbagConfig
from tcp.data.runlog import RunLog

SIDE_FILE = "tcp_extrinsics.yaml"
SIDE_FORMAT = "tcp-rosbag-extrinsics"
SIDE_VERSION = 1


def side_file_path(bag: Path) -> Path:
    """Where the writer puts a bag's side file: inside a ROS 2 bag folder, ``<name>.tcp_extrinsics.yaml`` beside a ``.bag``."""
    bag = Path(bag)
    return bag.with_name(f"{bag.stem}.{SIDE_FILE}") if bag.suffix == ".bag" else bag / SIDE_FILE


def written_by_tcp_bag(path) -> bool:
    """Whether ``path`` is recognisably a bag tcp wrote, or such a bag's side file (neither a link): a ROS 2
    bag folder (``metadata.yaml``) or a ``.bag`` file whose side file (:func:`side_file_path`) is tcp's
    (``format:`` :data:`SIDE_FORMAT`), or that side file itself."""
    path = Path(path)
    if path.is_symlink():
        return False
    if path.name.endswith(SIDE_FILE):
        side = path
    elif (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix == ".bag"):
        side = side_file_path(path)
    else:
        return False
    try:
        meta = yaml.safe_load(side.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    return not side.is_symlink() and isinstance(meta, dict) and meta.get("format") == SIDE_FORMAT


def side_file_mapping(run: RunLog, topics: dict, time_base_ns=0) -> dict:
    """The side file the writer puts beside the bag of ``run`` (its topics by key, ``time_base_ns`` its stamps' base)."""
    return {
        "format": SIDE_FORMAT,
        "version": SIDE_VERSION,
        "name": run.name,
        "time_base_ns": int(time_base_ns),
        "camera": run.calibration.to_dict(),
        "robot": run.robot.to_dict(),
        "frame_ids": [int(f) for f in run.frame_id],
        "topics": topics,
        "conventions": "REP-103 in the bag; camera R (camera-to-world), C and robot in the tcp world frame of SPEC §1",
    }


def _read_side_file(path: Path, cfg: RosbagConfig):
    """(side file path, its mapping or {} when there is none)."""
    if cfg.side_file:
        side_path = Path(cfg.side_file).expanduser()
    elif path.is_dir():
        side_path = path / SIDE_FILE
    else:
        side_path = side_file_path(path)
        if not side_path.is_file():
            side_path = path.with_name(SIDE_FILE)
    if not side_path.is_file():
        return side_path, {}
    try:
        side = yaml.safe_load(side_path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InputError(side_path, f"malformed YAML: {e}") from None
    if not isinstance(side, dict) or side.get("format") != SIDE_FORMAT:
        raise InputError(side_path, f"field 'format' must be {SIDE_FORMAT!r}")
    return side_path, side


def _side_time_base(side: dict, side_path) -> int:
    """The side file's ``time_base_ns`` (0 when absent): an integer number of nanoseconds."""
    base = side.get("time_base_ns", 0)
    if isinstance(base, bool) or not isinstance(base, int) or not -(2**63) <= base < 2**63:
        raise InputError(
            side_path,
            f"field 'time_base_ns' must be an integer (nanoseconds subtracted from every stamp), got {base!r}",
        )
    return base


def side_frame_ids(side: dict, n_frames: int, side_path) -> np.ndarray:
    """The side file's ``frame_ids`` (one distinct integer per image message, in bag order) as int64.

    Absent (or no side file): ``0 .. n_frames - 1``. Anything else, a list of the wrong length included, is
    an InputError naming the side file and the field: a frame id is never guessed.
    """
    fids = side.get("frame_ids")
    if fids is None:
        return np.arange(n_frames, dtype=np.int64)
    where = "field 'frame_ids'"
    if not isinstance(fids, list):
        raise InputError(
            side_path,
            f"{where} must be a list of {n_frames} integers (one per image message), got {type(fids).__name__}",
        )
    bad = [v for v in fids if not isinstance(v, int) or isinstance(v, bool)]
    if bad:
        raise InputError(side_path, f"{where} must hold integers, got {bad[0]!r} ({len(bad)} such values)")
    if len(fids) != n_frames:
        raise InputError(
            side_path,
            f"{where} has {len(fids)} ids but the bag has {n_frames} image messages; expected one id per message",
        )
    if len(set(fids)) != len(fids):
        dup = next(v for v in fids if fids.count(v) > 1)
        raise InputError(side_path, f"{where} holds the id {dup} more than once; expected distinct ids")
    if any(not -(2**63) <= v < 2**63 for v in fids):
        raise InputError(side_path, f"{where} holds an id outside the 64-bit integer range")
    return np.asarray(fids, dtype=np.int64)
