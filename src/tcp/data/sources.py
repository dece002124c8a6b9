"""Where run logs come from: the simulator (cached under the user's cache directory) or folders."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

from tcp.data.io import file_lock, private_name
from tcp.errors import ConfigError, InputError

SOURCES = ("sim", "folder")

# Bag reading options (``data.bag``) per bag, by resolved path: set by :func:`resolve_runs`, so that every
# later ``read_run(path)`` / ``fingerprint_runs([path])`` of a run it returned reads the bag the same way.
_BAG_OPTIONS: dict[str, dict] = {}


def cache_root() -> Path:
    """``$TCP_CACHE_DIR`` if set, else the user's cache directory (``~/.cache/tcp`` on Linux)."""
    env = os.environ.get("TCP_CACHE_DIR")
    if env:
        return Path(env).expanduser().resolve()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("tcp"))


def sim_config(data_cfg):
    """SimConfig from ``data.preset`` (default | small) with ``data.sim`` overrides; a typo lists the fields.

    ``data_cfg`` is a plain mapping (``OmegaConf.to_container(cfg.data, resolve=True)``). Each override is
    checked against its field's type (:func:`tcp.sim.config.field_value`: ``data.sim.<key>=<value>: expected
    ...``); ranges are :meth:`SimConfig.validate`'s (``validate("data.sim")`` names the same keys).
    """
    from tcp.sim import SimConfig, sim_small_config
    from tcp.sim.config import field_value

    presets = {"default": SimConfig, "small": sim_small_config}
    preset = data_cfg.get("preset", "default")
    if preset not in presets:
        raise ConfigError(f"data.preset={preset!r} is unknown; allowed: {sorted(presets)}")
    base = presets[preset]()
    overrides = dict(data_cfg.get("sim") or {})
    fields = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ConfigError(f"data.sim has unknown field(s) {unknown}; SimConfig fields are {sorted(fields)}")
    return dataclasses.replace(base, **{k: field_value(k, v, "data.sim") for k, v in overrides.items()})


def sim_cache_key(cfg, robot=None) -> str:
    """Key of a simulated data set: the simulator config, the robot, and the simulator's code
    (:data:`tcp.cachekey.SIM_MODULES` and the libraries it renders with)."""
    from tcp.cachekey import SIM_LIBRARIES, SIM_MODULES, code_key
    from tcp.geometry import RobotGeometry
    from tcp.sim import SIM_VERSION

    robot = robot or RobotGeometry()
    blob = json.dumps({"sim_version": SIM_VERSION, "robot": robot.to_dict(), **dataclasses.asdict(cfg),
                       "code": code_key(SIM_MODULES, SIM_LIBRARIES)}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def simulated_runs(cfg, robot=None, progress=True) -> list[Path]:
    """The run logs of a simulator config and robot geometry, simulated once and then reused from the cache.

    The cache entry appears complete or not at all; processes that need it at the same time wait on its
    file lock (:func:`tcp.data.io.file_lock`) while one of them simulates.
    """
    root = cache_root() / "sim" / sim_cache_key(cfg, robot)
    if not (root / "COMPLETE").is_file():
        with file_lock(root):  # concurrent jobs (a parallel sweep) wait here for one simulation
            if not (root / "COMPLETE").is_file():  # else another process completed it while this one waited
                _simulate_into(root, cfg, robot, progress)
    return sorted(p for p in root.iterdir() if (p / "run.yaml").is_file())


def _simulate_into(root: Path, cfg, robot, progress) -> None:
    """Simulate into a folder private to this process, then rename it to ``root`` complete (``COMPLETE``
    written last). Called with ``root``'s lock held, so every other build folder of ``root`` (named by
    :func:`tcp.data.io.private_name`, or ``<key>.building`` by earlier versions) was left by a build that
    died: they are removed, and so is a ``root`` without ``COMPLETE``."""
    from tcp.parallel import worker_allowance
    from tcp.sim import simulate_dataset

    for stale in [root.with_name(root.name + ".building"), *root.parent.glob(f".{root.name}.*.partial")]:
        if stale.is_dir():
            shutil.rmtree(stale)
    partial = private_name(root)
    partial.mkdir(parents=True)
    try:
        simulate_dataset(cfg, partial, progress=progress, robot=robot, workers=worker_allowance())
        (partial / "sim_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1, default=str))
        (partial / "COMPLETE").write_text("ok\n")
        if root.exists():
            shutil.rmtree(root)
        partial.rename(root)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


def is_bag(p: Path) -> bool:
    """A ROS 2 bag folder (metadata.yaml) or a ROS 1 ``.bag`` file."""
    return (p.is_dir() and (p / "metadata.yaml").is_file()) or (p.is_file() and p.suffix == ".bag")


def is_run(p: Path) -> bool:
    return (p / "run.yaml").is_file() or is_bag(p)


def _bag_key(path) -> str:
    return str(Path(path).expanduser().resolve())


def bag_options(path, bag=None) -> dict | None:
    """The ``data.bag`` options for reading ``path``: ``bag`` if given, else those :func:`resolve_runs` set."""
    return dict(bag) if bag is not None else _BAG_OPTIONS.get(_bag_key(path))


def set_bag_options(runs, bag) -> None:
    """Read the bags among ``runs`` with ``bag`` (a ``RosbagConfig`` mapping; None: the defaults)."""
    from tcp.data.rosbag import RosbagConfig

    if bag is not None:
        RosbagConfig.coerce(dict(bag), source="data.bag")  # a typo fails here, naming the field
    for p in runs:
        if is_bag(Path(p)):
            if bag is None:
                _BAG_OPTIONS.pop(_bag_key(p), None)
            else:
                _BAG_OPTIONS[_bag_key(p)] = dict(bag)


def read_run(path, bag=None):
    """A run from a run-log folder or a ROS bag.

    A bag is read with ``bag`` (the ``data.bag`` mapping of :class:`tcp.data.rosbag.RosbagConfig` fields), else
    with the options :func:`resolve_runs` registered for it, else with the defaults and its side file.
    """
    path = Path(path)
    if is_bag(path):
        from tcp.data.rosbag import read_rosbag

        return read_rosbag(path, bag_options(path, bag))
    return _read_runlog_cached(path)


_RUNLOG_CACHE: dict = {}
_RUNLOG_CACHE_SIZE = 16


def _read_runlog_cached(path: Path):
    """:func:`tcp.data.runlog.read_runlog`, remembered in this process while the log's files are unchanged
    (keyed by the path and the size and modification time of every CSV and ``run.yaml``): a job reads each
    run several times (samples, figures, model metadata) and a multirun's jobs share a process. The RunLog
    is shared: treat it as read-only."""
    from tcp.data.runlog import read_runlog

    root = path.resolve()
    try:
        stamp = tuple(sorted((f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in root.iterdir()
                             if f.is_file() and f.suffix in (".yaml", ".csv")))
    except OSError:
        return read_runlog(path)  # let the reader raise its own, named error
    key = (str(root), stamp)
    if key not in _RUNLOG_CACHE:
        while len(_RUNLOG_CACHE) >= _RUNLOG_CACHE_SIZE:
            _RUNLOG_CACHE.pop(next(iter(_RUNLOG_CACHE)))
        _RUNLOG_CACHE[key] = read_runlog(path)
    return _RUNLOG_CACHE[key]


def folder_runs(paths) -> list[Path]:
    """Runs named in ``data.paths``: each a run log, a ROS bag, or a folder holding run logs and/or bags."""
    if not paths:
        raise ConfigError("data.source=folder needs data.paths: a list of run-log folders or ROS bags")
    runs = []
    for p in paths:
        p = Path(p).expanduser()
        if is_run(p):
            runs.append(p)
        elif p.is_dir():
            sub = sorted(q for q in p.iterdir() if is_run(q))
            if not sub:
                raise InputError(p, "holds no run log or ROS bag (no run.yaml, metadata.yaml or .bag in it or in its sub-folders)")
            runs.extend(sub)
        else:
            raise InputError(p, "run-log folder or bag not found")
    return runs


def resolve_runs(data_cfg, robot_cfg=None, progress=True) -> list[Path]:
    """Run-log folders of the ``data`` config; ``robot_cfg`` (the ``robot`` group) is the simulated platform.

    A recorded log carries its own robot geometry in run.yaml, which the pipeline uses. The bags among
    ``data.paths`` are read with ``data.bag`` (topics, IMU axis, time offset, extrinsics file, ...) by every
    later :func:`read_run` of the paths returned.
    """
    source = data_cfg.get("source")
    if source == "sim":
        from tcp.geometry import RobotGeometry

        robot = RobotGeometry.from_dict(dict(robot_cfg), source="config group 'robot'") if robot_cfg else None
        return simulated_runs(sim_config(data_cfg), robot=robot, progress=progress)
    if source == "folder":
        runs = folder_runs(data_cfg.get("paths"))
        set_bag_options(runs, data_cfg.get("bag"))
        return runs
    raise ConfigError(f"data.source={source!r} is unknown; allowed: {list(SOURCES)}")


def _bag_files(root: Path) -> list[Path]:
    """A bag's files: a ROS 2 folder's, or a ROS 1 ``.bag`` and the side files beside it."""
    if root.is_dir():
        return sorted(q for q in root.iterdir() if q.is_file())
    from tcp.data.rosbag import SIDE_FILE, side_file_path

    return [root] + [f for f in (side_file_path(root), root.with_name(SIDE_FILE)) if f.is_file()]


def fingerprint_runs(runs, bag=None) -> str:
    """A content fingerprint of run logs and bags: the full-content SHA-256 of every file of a run-log
    folder (``run.yaml``, the tables, ``images/``, ``truth/``, ...; hidden names left out) with its path in
    the folder, and of every file of a bag and its side files, with the ``data.bag`` options it is read
    with. Digests are remembered by (size, mtime_ns, inode, ctime_ns) under the cache root
    (:func:`tcp.cachekey.file_digests`), so each file is hashed once."""
    from tcp.cachekey import files_hash, tree_files

    h = hashlib.sha256()
    for root in runs:
        options = bag_options(root, bag)
        root = Path(root)
        if is_bag(root):
            h.update(f"bag:{files_hash(_bag_files(root))}\n".encode())
            if options:
                h.update(json.dumps(options, sort_keys=True, default=str).encode())
            continue
        if not root.is_dir():
            raise InputError(root, "run-log folder not found")
        h.update(f"run:{files_hash(tree_files(root), root=root)}\n".encode())
    return h.hexdigest()[:16]
