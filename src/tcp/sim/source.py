"""The simulator as a data source: ``data.source=sim`` (entry point ``sim`` of group
``tcp.data_sources``, :data:`SIM`). A config (``data.preset`` with ``data.sim`` overrides) is simulated
once into the user's cache (:func:`tcp.core.cachekey.cache_root`), keyed by the config, the robot and the
simulator's code, and then reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from tcp.core.buildonce import DamagedEntry, build_once
from tcp.core.cachekey import SIM_LIBRARIES, SIM_MODULES, cache_root, code_key, file_digest
from tcp.core.errors import ConfigError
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
        d["terrain_texture_files"] = [
            None if f is None else {"sha256": file_digest(f)} for f in d["terrain_texture_files"]
        ]
    return d


def sim_cache_key(cfg, robot=None) -> str:
    """Key of a simulated data set: the simulator config (:func:`key_config`: photos by their content), the
    robot, and the simulator's code (:data:`tcp.core.cachekey.SIM_MODULES` and the libraries it renders with)."""
    robot = robot or RobotGeometry()
    blob = json.dumps(
        {
            "sim_version": SIM_VERSION,
            "robot": robot.to_dict(),
            **key_config(cfg),
            "code": code_key(SIM_MODULES, SIM_LIBRARIES),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def simulated_runs(cfg, robot=None, progress=True) -> list[Path]:
    """The run logs of a simulator config and robot geometry, simulated once and then reused from the cache.

    The cache entry is built once (:func:`tcp.core.buildonce.build_once`): it appears complete or not at
    all; processes that need it at the same time wait on its file lock while one of them simulates; every
    read checks its files against the manifest written with it (presence and sizes), and a damaged entry is
    reported, removed and simulated again.
    """
    root = cache_root() / "sim" / sim_cache_key(cfg, robot)
    # concurrent jobs (a parallel sweep) wait for one simulation; ``<key>.building``: earlier versions' build folder
    build_once(
        root,
        lambda tmp: _simulate_into(tmp, cfg, robot, progress),
        read=_complete_runs,
        check="size",
        what="simulator cache entry",
        leftovers=[root.with_name(root.name + ".building")],
    )
    return _complete_runs(root)


def _complete_runs(root: Path) -> list[Path]:
    """The run logs of a complete simulator cache entry; :class:`DamagedEntry` without ``COMPLETE``."""
    if not (root / "COMPLETE").is_file():
        raise DamagedEntry("it has no COMPLETE marker")
    return sorted(p for p in root.iterdir() if (p / "run.yaml").is_file())


def _simulate_into(tmp: Path, cfg, robot, progress) -> None:
    """Simulate into ``tmp`` (the entry's private build folder, its lock held), ``COMPLETE`` written last."""
    tmp.mkdir(parents=True)
    simulate_dataset(cfg, tmp, progress=progress, robot=robot, workers=worker_allowance())
    (tmp / "sim_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1, default=str))
    (tmp / "COMPLETE").write_text("ok\n")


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
