"""The simulator as a data source: ``data.source=sim`` (entry point ``sim`` of group
``tcp.data_sources``, :data:`SIM`). A config (``data.preset`` with ``data.sim`` overrides) is simulated
once into the user's cache (:func:`tcp.core.cachekey.cache_root`), keyed by the config, the robot and the
simulator's code, and then reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from tcp.core.cachekey import SIM_LIBRARIES, SIM_MODULES, cache_root, code_key, file_digest
from tcp.core.errors import ConfigError
from tcp.core.io import file_lock, private_name
from tcp.core.parallel import worker_allowance
from tcp.robot.geometry import RobotGeometry
from tcp.sim.config import SIM_VERSION, SimConfig, field_value, sim_small_config, sim_speed_config
from tcp.sim.simulate import simulate_dataset


PRESETS = {"default": SimConfig, "small": sim_small_config, "speed": sim_speed_config}
"""The simulator presets by ``data.preset`` name (``tcp simulate --preset``): the thesis-scale default, the
small one of the tests, and a speed-varying one sized like the default (:func:`tcp.sim.config.sim_speed_config`)."""


def sim_config(data_cfg):
    """SimConfig from ``data.preset`` (default | small | speed) with ``data.sim`` overrides; a typo lists the fields.

    ``data_cfg`` is a plain mapping (``OmegaConf.to_container(cfg.data, resolve=True)``). Each override is
    checked against its field's type (:func:`tcp.sim.config.field_value`: ``data.sim.<key>=<value>: expected
    ...``); ranges are :meth:`SimConfig.validate`'s (``validate("data.sim")`` names the same keys).
    """
    presets = PRESETS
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


def key_config(cfg) -> dict:
    """The config as the cache key holds it: :meth:`SimConfig.to_dict` (no photo fields while no type has a
    photo), with each photo path replaced by the SHA-256 of the file's content (:func:`tcp.core.cachekey.file_digest`):
    a renamed photo keeps the key, an edited one changes it.

    Raises
    ------
    tcp.core.errors.InputError
        A photo file cannot be read.
    """
    d = cfg.to_dict()
    if "terrain_texture_files" in d:
        d["terrain_texture_files"] = [None if f is None else {"sha256": file_digest(f)}
                                      for f in d["terrain_texture_files"]]
    return d


def sim_cache_key(cfg, robot=None) -> str:
    """Key of a simulated data set: the simulator config (:func:`key_config`: photos by their content), the
    robot, and the simulator's code (:data:`tcp.core.cachekey.SIM_MODULES` and the libraries it renders with)."""
    robot = robot or RobotGeometry()
    blob = json.dumps({"sim_version": SIM_VERSION, "robot": robot.to_dict(), **key_config(cfg),
                       "code": code_key(SIM_MODULES, SIM_LIBRARIES)}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def simulated_runs(cfg, robot=None, progress=True) -> list[Path]:
    """The run logs of a simulator config and robot geometry, simulated once and then reused from the cache.

    The cache entry appears complete or not at all; processes that need it at the same time wait on its
    file lock (:func:`tcp.core.io.file_lock`) while one of them simulates.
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
    :func:`tcp.core.io.private_name`, or ``<key>.building`` by earlier versions) was left by a build that
    died: they are removed, and so is a ``root`` without ``COMPLETE``."""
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


@dataclass(frozen=True)
class SimSource:
    """``data.source=sim``: the run logs of ``data.preset`` with ``data.sim`` overrides, driven by the
    ``robot`` group's platform (a :class:`tcp.data.sources.DataSource`)."""

    keys: tuple = ("preset", "sim")

    def check(self, data_cfg: dict, robot_cfg: dict | None = None) -> None:
        sim_config(data_cfg).validate("data.sim")

    def runs(self, data_cfg: dict, robot_cfg: dict | None = None, progress: bool = True) -> list[Path]:
        robot = RobotGeometry.from_dict(dict(robot_cfg), source="config group 'robot'") if robot_cfg else None
        return simulated_runs(sim_config(data_cfg), robot=robot, progress=progress)


SIM = SimSource()
