"""Where run logs come from: the registered data sources (``data.source``), folders of run logs and bags,
reading a run, and the content fingerprint of runs.

A data source is registered by an entry point of group :data:`SOURCE_GROUP`: ``folder`` here, ``sim`` by
the simulator (:mod:`tcp.sim.source`), which sits above this layer and is never imported by it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import lru_cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Protocol

from tcp.core.cachekey import files_hash, tree_files
from tcp.data.rosbag import reader as rosbag  # rosbag.read_rosbag looked up at call time (tests spy on it)
from tcp.data.rosbag.config import RosbagConfig
from tcp.data.rosbag.sidefile import SIDE_FILE, side_file_path
from tcp.data.runlog import read_runlog
from tcp.core.errors import ConfigError, InputError

# Bag reading options (``data.bag``) per bag, by resolved path: set by :func:`resolve_runs`, so that every
# later ``read_run(path)`` / ``fingerprint_runs([path])`` of a run it returned reads the bag the same way.
_BAG_OPTIONS: dict[str, dict] = {}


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
        return rosbag.read_rosbag(path, bag_options(path, bag))
    return _read_runlog_cached(path)


_RUNLOG_CACHE: dict = {}
_RUNLOG_CACHE_SIZE = 16


def _read_runlog_cached(path: Path):
    """:func:`tcp.data.runlog.read_runlog`, remembered in this process while the log's files are unchanged
    (keyed by the path and the size and modification time of every CSV and ``run.yaml``): a job reads each
    run several times (samples, figures, model metadata) and a multirun's jobs share a process. The RunLog
    is shared: treat it as read-only."""
    root = path.resolve()
    try:
        stamp = tuple(
            sorted(
                (f.name, f.stat().st_size, f.stat().st_mtime_ns)
                for f in root.iterdir()
                if f.is_file() and f.suffix in (".yaml", ".csv")
            )
        )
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
                raise InputError(
                    p, "holds no run log or ROS bag (no run.yaml, metadata.yaml or .bag in it or in its sub-folders)"
                )
            runs.extend(sub)
        else:
            raise InputError(p, "run-log folder or bag not found")
    return runs


def resolve_runs(data_cfg, robot_cfg=None, progress=True) -> list[Path]:
    """Run-log folders of the ``data`` config, from its source (:func:`data_source` of ``data.source``);
    ``robot_cfg`` (the ``robot`` group) is the platform a generating source (the simulator) drives.

    A recorded log carries its own robot geometry in run.yaml, which the pipeline uses. The bags among
    ``data.paths`` are read with ``data.bag`` (topics, IMU axis, time offset, extrinsics file, ...) by every
    later :func:`read_run` of the paths returned.
    """
    return data_source(data_cfg.get("source")).runs(data_cfg, robot_cfg, progress)


# ---- the data sources --------------------------------------------------------------------------------

SOURCE_GROUP = "tcp.data_sources"
"""Entry-point group of the data sources: each entry point names a :class:`DataSource` object, and its
name is the value of ``data.source``. tcp registers ``folder`` (:data:`FOLDER`, here) and ``sim`` (the
simulator, :data:`tcp.sim.source.SIM`): the data layer finds the simulator through this group and never
imports it."""


class DataSource(Protocol):
    """Where run logs come from: one value of ``data.source``.

    Attributes
    ----------
    keys : tuple of str
        The keys of the ``data`` group this source reads, besides ``source``; any other key is an error.
    """

    keys: tuple

    def check(self, data_cfg: dict, robot_cfg: dict | None) -> None:
        """Raise ConfigError naming ``data.<key>`` for a bad value, before any data is read or made."""

    def runs(self, data_cfg: dict, robot_cfg: dict | None, progress: bool) -> list[Path]:
        """The run-log folders and bags of this config (made first if the source generates them)."""


@dataclass(frozen=True)
class FolderSource:
    """``data.source=folder``: run logs and ROS bags named in ``data.paths``, read with ``data.bag``."""

    keys: tuple = ("paths", "bag")

    def check(self, data_cfg: dict, robot_cfg: dict | None = None) -> None:
        paths = data_cfg.get("paths")
        if not (isinstance(paths, list) and paths and all(isinstance(p, str) and p for p in paths)):
            raise ConfigError(
                f"data.paths={paths!r}: data.source=folder needs a non-empty list of run-log folders or ROS bags"
            )
        if data_cfg.get("bag") is not None:
            RosbagConfig.coerce(dict(data_cfg["bag"]), source="data.bag")

    def runs(self, data_cfg: dict, robot_cfg: dict | None = None, progress: bool = True) -> list[Path]:
        runs = folder_runs(data_cfg.get("paths"))
        set_bag_options(runs, data_cfg.get("bag"))
        return runs


FOLDER = FolderSource()


@lru_cache(maxsize=1)
def data_sources() -> dict:
    """``{name: DataSource}`` of the entry points of :data:`SOURCE_GROUP`; a name provided twice, or an
    entry point that fails to load or is not a DataSource, is a ConfigError naming it."""
    found = {}
    for ep in sorted(entry_points(group=SOURCE_GROUP), key=lambda e: e.name):
        dist = ep.dist.name if ep.dist is not None else "?"
        if ep.name in found:
            raise ConfigError(
                f"data source {ep.name!r} is provided twice (entry points of group {SOURCE_GROUP}); "
                f"the second is '{ep.value}' of distribution '{dist}'"
            )
        try:
            source = ep.load()
        except Exception as e:  # a broken plugin must say which one it is
            raise ConfigError(
                f"data source entry point '{ep.name} = {ep.value}' of distribution '{dist}' failed to load: {e}"
            ) from e
        if not (
            isinstance(getattr(source, "keys", None), tuple)
            and callable(getattr(source, "runs", None))
            and callable(getattr(source, "check", None))
        ):
            raise ConfigError(
                f"data source entry point '{ep.name} = {ep.value}' ({dist}) is not a DataSource (keys, check(), runs())"
            )
        found[ep.name] = source
    return found


def data_source(name) -> DataSource:
    """The registered source ``data.source=<name>``; an unknown name lists the registered ones."""
    sources = data_sources()
    if name not in sources:
        raise ConfigError(f"data.source={name!r} is unknown; allowed: {sorted(sources)}")
    return sources[name]


def _bag_files(root: Path) -> list[Path]:
    """A bag's files: a ROS 2 folder's, or a ROS 1 ``.bag`` and the side files beside it."""
    if root.is_dir():
        return sorted(q for q in root.iterdir() if q.is_file())
    return [root] + [f for f in (side_file_path(root), root.with_name(SIDE_FILE)) if f.is_file()]


def fingerprint_runs(runs, bag=None) -> str:
    """A content fingerprint of run logs and bags: the full-content SHA-256 of every file of a run-log
    folder (``run.yaml``, the tables, ``images/``, ``truth/``, ...; hidden names left out) with its path in
    the folder, and of every file of a bag and its side files, with the ``data.bag`` options it is read
    with. Digests are remembered by (size, mtime_ns, inode, ctime_ns) under the cache root
    (:func:`tcp.core.cachekey.file_digests`), so each file is hashed once."""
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
