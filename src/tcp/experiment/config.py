"""The experiment's config, checked and turned ONCE into :class:`Settings`: a frozen, typed record of every
option the phases read. Below :func:`settings` nothing reads the Hydra config (or Hydra).

The checks (:func:`check_config` and its parts) run before any data is touched and any MLflow run opens: a
bad value fails at once, in one line naming its key. The stages are built from the settings
(:func:`build_stages`), which is the check of their options too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from tcp.core import plugins, schema
from tcp.core.cachekey import cache_root
from tcp.core.contracts import IntervalSettings
from tcp.core.errors import ConfigError
from tcp.core.uri import TrackingSettings, tracking_settings
from tcp.data.pairing import check_pairing_config
from tcp.data.sources import data_source, data_sources
from tcp.data.splits import KINDS as SPLIT_KINDS
from tcp.data.splits import check_split_config
from tcp.robot.geometry import RobotGeometry
from tcp.stages.roi import WheelTrackRoi

STAGE_KINDS = ("tnud", "roi", "descriptor", "motion")

Node = dict[str, Any]
"""A plain, resolved config node (``OmegaConf.to_container(..., resolve=True)``)."""


@dataclass(frozen=True)
class Settings:
    """What an experiment (``tcp train``) or a ``tcp prepare`` job is told, checked (:func:`settings`).

    The nodes are plain and resolved; the phases read them and never change them.
    """

    logged: Node  # the resolved config less `prepare`: what the MLflow run logs (params, config.yaml)
    stage_nodes: dict[str, Node]  # the per-frame stages' configs by kind (tnud, roi, descriptor, motion)
    regressor: Node  # the regressor's config as every fit builds it (regressor_node)
    tags: dict[str, str]  # stage.<kind>: the stages' class names (stage_tags)
    data: Node
    robot: Node
    pairing: Node
    split: Node
    intervals: IntervalSettings
    speed: bool  # features.speed: the window speed is the models' last input column
    min_class_samples: int
    workers: int | None
    progress: bool
    report_cd_gates: tuple[float, ...]
    fit_cache_dir: Path | None  # None: cache_fits=false
    tracking: TrackingSettings
    shard: tuple[int, int]  # tcp prepare's (shard, shards); (0, 1) for an experiment

    @property
    def combine(self) -> str:
        """``pairing.combine``."""
        return str(self.pairing.get("combine", "none"))

    @property
    def window(self) -> str:
        """``pairing.window``."""
        return str(self.pairing.get("window", "wheels"))

    @property
    def bag(self) -> Node | None:
        """``data.bag``: how bags are read (None for a data source without bags)."""
        bag = self.data.get("bag")
        return None if bag is None else dict(bag)


def settings(cfg: DictConfig | Mapping[str, Any]) -> Settings:
    """The settings of a composed train config: :func:`check_config`, then every option typed.

    Raises
    ------
    ConfigError
        One line naming the key, the bad value and what is allowed.
    """
    check_config(cfg)
    plain = _resolved(cfg)  # afresh: nothing the checks did to theirs reaches the settings
    logged = _resolved(cfg)
    logged.pop("prepare", None)  # tcp prepare's options (null in an experiment): not an option of the experiment
    iv = plain["intervals"]
    fit_cache_dir = Path(plain.get("fit_cache_dir") or cache_root() / "fits") if plain.get("cache_fits", True) else None
    return Settings(
        logged=logged,
        stage_nodes={k: plain[k] for k in STAGE_KINDS},
        regressor=regressor_node(plain),
        tags=stage_tags(plain),
        data=plain["data"],
        robot=plain["robot"],
        pairing=plain["pairing"],
        split=plain["split"],
        intervals=IntervalSettings(
            block_length=float(iv["block_length"]),
            replicates=int(iv["replicates"]),
            level=float(iv["level"]),
            seed=int(iv["seed"]),
        ),
        speed=speed_feature(plain),
        min_class_samples=int(plain["min_class_samples"]),
        workers=plain.get("workers"),
        progress=bool(plain.get("progress", True)),
        report_cd_gates=tuple(plain.get("report_cd_gates") or ()),
        fit_cache_dir=fit_cache_dir,
        tracking=tracking_settings(plain["tracking"]),
        shard=check_prepare(plain.get("prepare")),
    )


def _resolved(cfg: DictConfig | Mapping[str, Any]) -> Node:
    node = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(dict(cfg))
    out = OmegaConf.to_container(node, resolve=True)
    assert isinstance(out, dict)
    return {str(k): v for k, v in out.items()}


# ---- the stages -----------------------------------------------------------------------------------------------------


def container(node: Any) -> Node:
    """A config node as a plain, resolved dict."""
    if isinstance(node, DictConfig):
        out = OmegaConf.to_container(node, resolve=True)
        assert isinstance(out, dict)
        return {str(k): v for k, v in out.items()}
    return dict(node)


def build_stages(cfg: Any) -> dict[str, Any]:
    """Every stage of the flow from its config node (``regressor`` is a factory: one fresh GP per class, built
    from :func:`regressor_node`: with ``features.speed=true`` it is told that the last column is the speed).

    ``cfg`` is a train config, or the stage nodes by kind with ``regressor`` (:func:`stages_of`)."""
    stages = {kind: plugins.instantiate(cfg[kind]) for kind in STAGE_KINDS}
    node = cfg["regressor"] if not speed_feature(cfg) else OmegaConf.create(regressor_node(cfg))
    stages["regressor"] = _factory(node)
    return stages


def stages_of(s: Settings) -> dict[str, Any]:
    """The stages of the settings (:func:`build_stages`): the per-frame stages, and the regressor factory."""
    stages = {kind: plugins.instantiate(s.stage_nodes[kind]) for kind in STAGE_KINDS}
    stages["regressor"] = _factory(OmegaConf.create(s.regressor) if s.speed else s.regressor)
    return stages


def _factory(node: Any) -> Callable[[], Any]:
    return lambda: plugins.instantiate(node)


def speed_feature(cfg: Any) -> bool:
    """``features.speed`` of a train config (False for a config without the ``features`` group)."""
    features = cfg.get("features") if hasattr(cfg, "get") else None
    return bool(features.get("speed", False)) if features is not None else False


def takes_speed_input(node: Any) -> bool:
    """Whether the regressor a config node builds has the option ``speed_input`` (its registered config
    dataclass has the field): a regressor told that ``X``'s last column is the speed in m/s."""
    target = plugins.current_target(node.get("_target_")) if hasattr(node, "get") else None
    config = plugins.registered_configs("regressor").get(str(target))
    return config is not None and "speed_input" in getattr(config, "__dataclass_fields__", {})


def regressor_node(cfg: Any) -> Node:
    """The regressor's config as the experiment builds it (plain, resolved): ``cfg.regressor``, with
    ``speed_input: true`` where ``features.speed=true`` and the regressor has that option
    (:func:`takes_speed_input`). A regressor without it gets the speed as one more column of ``X`` like any
    feature. The one place the speed option reaches the regressor: the fits, the fit cache's key and the
    saved model's ``regressor`` entry all use this node."""
    node = container(cfg.regressor) if isinstance(cfg, DictConfig) else dict(cfg["regressor"])
    if speed_feature(cfg) and takes_speed_input(node):
        node["speed_input"] = True
    return node


def stage_tags(cfg: Any) -> dict[str, str]:
    """``stage.<kind>``: the class name of each stage's ``_target_`` (and ``stage.kernel``, the regressor's)."""
    tags = {f"stage.{k}": str(cfg[k]["_target_"]).rsplit(".", 1)[-1] for k in (*STAGE_KINDS, "regressor")}
    kernel = cfg["regressor"].get("kernel")
    tags["stage.kernel"] = str(kernel["_target_"]).rsplit(".", 1)[-1] if kernel else ""
    return tags


# ---- the checks -----------------------------------------------------------------------------------------------------


def check_config(cfg: DictConfig | Mapping[str, Any]) -> Node:
    """The one check of a composed train config, before any data is touched; returns it resolved.

    Every interpolation resolves; the top level, ``pairing``, ``split`` (by its kind) and ``tracking`` have
    exactly their schema's keys and types (:mod:`tcp.core.schema`: Hydra checks them while composing, this
    checks a key appended with ``+`` or a config built without Hydra); every value is in its range or among
    its choices (the sets of the code that uses it); ``data`` and ``robot`` are checked by the code that reads
    them (the simulator config, :class:`tcp.data.rosbag.RosbagConfig`, :class:`tcp.robot.geometry.RobotGeometry`);
    the ``regressor`` (built only at fit time, once per class) is built once here (:func:`check_regressor`),
    and so are the per-frame stages (:func:`check_stages`: their options, and the sizes those derive).

    Raises
    ------
    ConfigError
        One line naming the key, the bad value and what is allowed.
    """
    try:
        plain = _resolved(cfg)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", "") or "config"
        raise ConfigError(f"{key}: {str(e).splitlines()[0]}") from None
    plain.pop("hydra", None)
    schema.conform(schema.TrainConfig, plain, "")
    check_top_level(plain)
    schema.conform(schema.PairingConfig, plain["pairing"], "pairing")
    check_pairing_config(plain["pairing"])
    schema.conform(schema.FeaturesConfig, plain["features"], "features")
    check_features(plain["features"], plain["regressor"])
    check_split(plain["split"])
    schema.conform(schema.TrackingConfig, plain["tracking"], "tracking")
    tracking_settings(plain["tracking"])
    check_data(plain["data"], plain["robot"])
    check_stages(plain)
    check_regressor(regressor_node(plain))
    check_prepare(plain.get("prepare"))
    return plain


def check_regressor(node: Node) -> None:
    """``regressor`` and its ``kernel``, built once as the fit builds them, so that a bad option fails now.

    The node's targets and keys are checked by :func:`tcp.core.plugins.check_stage_node` (through
    :func:`tcp.core.plugins.instantiate`); the ranges are the stage constructor's own (e.g. ``max_iter >= 1``).
    Building a regressor touches no data: the GP itself is made in ``fit``.

    Raises
    ------
    ConfigError
        ``regressor.<key>=<value>: <what the constructor allows>`` when the constructor's message starts
        with one of the node's options (the built-in regressors' do), else ``regressor (<target>): <message>``.
    """
    try:
        plugins.instantiate(node, kind="regressor", source="config")
    except ConfigError as e:
        inner: BaseException = e
        while inner.__cause__ is not None:  # plugins.instantiate -> Hydra's InstantiationException -> the stage's error
            inner = inner.__cause__
        if inner is e:  # refused by check_stage_node: already one line naming the key
            raise
        msg = " ".join(str(inner).split())
        key = msg.split(" ", 1)[0]
        if isinstance(node, dict) and key in node and key != "_target_":
            raise ConfigError(f"regressor.{key}={node[key]!r}: {msg[len(key) :].strip()}") from None
        raise ConfigError(f"regressor ({node.get('_target_')}): {msg}") from None


def check_stages(plain: Node) -> None:
    """The per-frame stages (``tnud``, ``roi``, ``descriptor``, ``motion``), built once as :func:`build_stages`
    builds them, so that an option out of range or a size past its limit (:mod:`tcp.core.limits`: the TNUD's
    levels and block, the CNN's widths) fails now; the wheel-track ROI's patch is checked for the ``robot``
    (:meth:`tcp.stages.roi.WheelTrackRoi.patch_shape`). Building a stage touches no data.

    Raises
    ------
    ConfigError
        The stage's own one-line message (the built-in stages' name their ``<kind>.<key>``), else
        ``<kind> (<target>): <message>``.
    """
    robot = RobotGeometry.from_dict(plain["robot"], source="config group 'robot'")
    for kind in STAGE_KINDS:
        node = plain[kind]
        try:
            stage = plugins.instantiate(node, kind=kind, source="config")
        except ConfigError as e:
            raise _stage_error(e, kind, node) from None
        if isinstance(stage, WheelTrackRoi):
            stage.patch_shape(robot)


def _stage_error(e: ConfigError, kind: str, node: Any) -> ConfigError:
    """One line for a stage the constructor refused: its innermost message (under Hydra's wrapping)."""
    inner: BaseException = e
    while inner.__cause__ is not None:  # plugins.instantiate -> Hydra's InstantiationException -> the stage's error
        inner = inner.__cause__
    if inner is e:  # refused by check_stage_node: already one line naming the key
        return e
    msg = " ".join(str(inner).split())
    target = node.get("_target_") if isinstance(node, dict) else None
    return ConfigError(msg if msg.startswith(f"{kind}.") else f"{kind} ({target}): {msg}")


def check_features(features: Node, regressor: Any) -> None:
    """``features`` (:class:`tcp.core.schema.FeaturesConfig`): ``speed`` a boolean; a regressor told that the last
    column is the speed (``regressor.speed_input=true``) only with ``features.speed=true``, which puts it there.

    Raises
    ------
    ConfigError
        ``features.speed='yes' is not allowed; allowed: true or false`` or
        ``regressor.speed_input=True needs features.speed=true ...``.
    """
    v = features["speed"]
    if not isinstance(v, bool):
        raise ConfigError(f"features.speed={v!r} is not allowed; allowed: true or false")
    if not v and isinstance(regressor, dict) and regressor.get("speed_input"):
        raise ConfigError(
            f"regressor.speed_input={regressor['speed_input']!r} needs features.speed=true: without it "
            "the features hold no speed column; set features.speed=true (speed_input follows it)"
        )


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_top_level(plain: Node) -> None:
    """Ranges of the experiment's own options (:class:`tcp.core.schema.TrainConfig`)."""
    v = plain["seed"]
    if not (_is_int(v) and v >= 0):
        raise ConfigError(f"seed={v!r} is not allowed; allowed: an integer >= 0")
    v = plain["min_class_samples"]
    if not (_is_int(v) and v >= 1):
        raise ConfigError(f"min_class_samples={v!r} is out of range; allowed: an integer >= 1")
    v = plain["workers"]
    if v is not None and not (_is_int(v) and v >= 1):
        raise ConfigError(f"workers={v!r} is out of range; allowed: null (all cores) or an integer >= 1")
    gates = plain["report_cd_gates"] or []
    bad = [
        g
        for g in gates
        if not (isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g) and g >= 0)
    ]
    if bad:
        raise ConfigError(f"report_cd_gates={gates!r}: {bad[0]!r} is out of range; allowed: finite CD gates >= 0")
    iv = plain["intervals"]
    if not (
        isinstance(iv["block_length"], (int, float)) and math.isfinite(iv["block_length"]) and iv["block_length"] > 0
    ):
        raise ConfigError(
            f"intervals.block_length={iv['block_length']!r} is out of range; allowed: a finite number > 0 (metres)"
        )
    if not (_is_int(iv["replicates"]) and iv["replicates"] >= 100):
        raise ConfigError(f"intervals.replicates={iv['replicates']!r} is out of range; allowed: an integer >= 100")
    if not (isinstance(iv["level"], float) and 0 < iv["level"] < 1):
        raise ConfigError(f"intervals.level={iv['level']!r} is out of range; allowed: a number with 0 < level < 1")
    if not (_is_int(iv["seed"]) and iv["seed"] >= 0):
        raise ConfigError(f"intervals.seed={iv['seed']!r} is not allowed; allowed: an integer >= 0")


def check_prepare(node: Node | None) -> tuple[int, int]:
    """``prepare`` (:class:`tcp.core.schema.PrepareConfig`, ``tcp prepare``'s share of the runs): ``(shard, shards)``,
    ``(0, 1)`` for a config without it (an experiment's ``prepare: null``).

    Raises
    ------
    ConfigError
        ``prepare.shards=0 is out of range; ...`` or ``prepare.shard=4 is out of range; allowed: an integer
        with 0 <= shard < prepare.shards (4)``.
    """
    if node is None:
        return 0, 1
    shards, shard = node["shards"], node["shard"]
    if not (_is_int(shards) and shards >= 1):
        raise ConfigError(f"prepare.shards={shards!r} is out of range; allowed: an integer >= 1 (the number of jobs)")
    if not (_is_int(shard) and 0 <= shard < shards):
        raise ConfigError(
            f"prepare.shard={shard!r} is out of range; allowed: an integer with 0 <= shard < prepare.shards ({shards})"
        )
    return shard, shards


def check_split(split: Any) -> None:
    """``split``: a known kind, that kind's keys (:data:`tcp.core.schema.SPLIT_SCHEMAS`), values in range."""
    if not isinstance(split, dict):
        raise ConfigError(f"split={split!r}: expected a mapping with a kind, one of {list(SPLIT_KINDS)}")
    kind = split.get("kind")
    if kind not in SPLIT_KINDS:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(SPLIT_KINDS)}")
    schema.conform(schema.SPLIT_SCHEMAS[kind], split, "split")
    check_split_config(split)


def check_data(data: Any, robot: Any) -> None:
    """``data`` (its source's keys and values, :meth:`tcp.data.sources.DataSource.check`) and the ``robot``
    geometry, read as the pipeline reads them."""
    if not isinstance(data, dict):
        raise ConfigError(f"data={data!r}: expected a mapping with a source, one of {sorted(data_sources())}")
    source = data_source(data.get("source"))
    allowed = ("source", *source.keys)
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise ConfigError(
            f"data.{unknown[0]}: unknown key for data.source={data['source']!r}; allowed: {', '.join(allowed)}"
        )
    RobotGeometry.from_dict(robot, source="config group 'robot'")
    source.check(data, robot)
