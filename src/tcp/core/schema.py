"""Schemas of the train config's non-stage groups: Hydra structured configs in the ConfigStore.

Each stage kind has its options' dataclass beside the stage (:mod:`tcp.stages`); the other groups have
theirs here: ``pairing`` (:class:`PairingConfig`), ``features`` (:class:`FeaturesConfig`), ``split`` (one per
kind: :class:`RandomSplitConfig`, :class:`ByRunSplitConfig`, :class:`BlockedSplitConfig`,
:class:`BySpeedSplitConfig`), ``tracking`` (:class:`TrackingConfig`), ``prepare``
(:class:`PrepareConfig`, ``tcp prepare``'s only) and the top level (:class:`TrainConfig`).
:func:`store_schemas` puts them in Hydra's ConfigStore under the group ``schema`` (``schema/train``,
``schema/pairing``, ``schema/split/random``, ...), and the YAML files of
``conf/`` extend them through their defaults lists (``- /schema/pairing@_here_``), so Hydra refuses an
unknown key or a value of the wrong type while it composes, and the defaults live here, in Python.

Types are checked here; ranges and choices are checked by :func:`tcp.experiment.check_config`, with
the allowed sets of the code that uses the values (:data:`tcp.data.pairing.WINDOWS`,
:data:`tcp.data.pairing.COMBINES`, :data:`tcp.data.splits.KINDS`, ...). :func:`conform` checks a plain
mapping (a config built without Hydra, or a key appended with ``+``) against a schema.

This module imports nothing of tcp but its errors: the ConfigStore is filled by
:func:`tcp.core.plugins.register_stages`, beside the stages.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, List, Optional

from omegaconf import II, MISSING, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from tcp.core.contracts import INTERVAL_DEFAULTS
from tcp.core.errors import ConfigError

GROUP = "schema"


@dataclass
class PairingConfig:
    """Image <-> vibration pairing (SPEC §2; :func:`tcp.data.pairing.pair_frames`)."""

    window: str = "wheels"  # wheels: any wheel in the ROI's ground interval | origin: the thesis-literal robot origin
    combine: str = "none"  # none: two samples per frame (left, right) | concat | max: one sample per frame
    min_speed: float = 0.05  # m/s, >= 0; slower frames produce no sample (counted)
    max_imu_gap: float = 0.05  # s, > 0; a window with a larger IMU gap produces no sample (counted)


@dataclass
class FeaturesConfig:
    """What the regressors take besides the descriptor's features (:mod:`tcp.model.speed`)."""

    # true: each sample's window speed (m/s, tcp.data.samples.Samples.speed) is appended as the last feature
    # column, named speed, for every model that sees X; the model then needs a planned speed to predict
    speed: bool = False


@dataclass
class RandomSplitConfig:
    """The thesis protocol: a seeded random fraction of frames is held out (or k folds of frames)."""

    kind: str = "random"
    test_fraction: Optional[float] = None  # in (0, 1); null: 0.1. With folds > 1 it must stay null
    folds: Any = 1  # >= 1: k-fold cross-validation over frames (1: one split)
    repeats: int = 1  # >= 1: the split (or the k folds) repeated with new seeds
    validation_folds: int = 0  # 0 or >= 2: inner folds inside each training set, for honest selection
    seed: int = II("seed")


@dataclass
class ByRunSplitConfig:
    """Whole runs held out (``test_runs`` by name; empty: the last run), or k folds of runs."""

    kind: str = "by_run"
    test_runs: Optional[List[str]] = None  # null or []: the last run. With folds != 1 it must stay null
    folds: Any = 1  # >= 1, or 'all': leave one run out
    repeats: int = 1  # by_run has no seed: only 1
    validation_folds: int = 0  # 0 or >= 2: inner folds of runs inside each training set


@dataclass
class BlockedSplitConfig:
    """Contiguous blocks of travelled distance held out (or k folds of blocks)."""

    kind: str = "blocked"
    test_fraction: Optional[float] = None  # in (0, 1): the fraction of blocks held out; null: 0.1
    block_length: float = 10.0  # metres, > 0
    buffer_m: float = 0.0  # metres, >= 0: training frames this close to a held-out block are dropped
    folds: Any = 1  # >= 1: k-fold cross-validation over blocks
    repeats: int = 1  # >= 1
    validation_folds: int = 0  # 0 or >= 2
    seed: int = II("seed")


@dataclass
class IntervalsConfig:
    """Confidence intervals of every reported metric (:mod:`tcp.model.intervals`): a bootstrap of contiguous
    distance blocks, stratified by run."""

    block_length: float = INTERVAL_DEFAULTS.block_length  # metres, > 0: the resampled unit
    replicates: int = INTERVAL_DEFAULTS.replicates  # >= 100
    level: float = INTERVAL_DEFAULTS.level  # in (0, 1)
    seed: int = II("seed")


@dataclass
class BySpeedSplitConfig:
    """A band of window speeds held out (:func:`tcp.data.splits.by_speed_split`): one split, no folds, no seed."""

    kind: str = "by_speed"
    lo: float = 0.3  # m/s, >= 0: the held-out band's lower end (frames by their mean window speed)
    hi: float = 0.4  # m/s, > lo: its upper end (inclusive)
    buffer: float = 0.02  # m/s, >= 0: frames this close to the band are in neither set


SPLIT_SCHEMAS = {
    "random": RandomSplitConfig,
    "by_run": ByRunSplitConfig,
    "blocked": BlockedSplitConfig,
    "by_speed": BySpeedSplitConfig,
}


@dataclass
class TrackingConfig:
    """MLflow tracking (:func:`tcp.reporting.tracking.tracking_settings`). ``uri`` null: ``sqlite:///<cwd>/outputs/mlflow.db``."""

    enabled: bool = True
    uri: Optional[str] = None
    experiment: str = "tcp"
    run_name: Optional[str] = None


@dataclass
class PrepareConfig:
    """``tcp prepare``'s own options (:func:`tcp.experiment.prepare`): which share of the run logs one job
    fills the feature cache for. Not an option of an experiment: ``tcp train`` has ``prepare: null``, and
    ``tcp prepare`` selects ``conf/prepare/default.yaml`` (``+prepare=default``) to fill this node."""

    shard: int = 0  # 0 <= shard < shards: this job's share, the runs shard, shard + shards, ... (sorted by path)
    shards: int = 1  # >= 1: how many shares the run logs are cut into (one job each)


@dataclass
class TrainConfig:
    """The top level of ``tcp train``'s config: one node per config group, then the experiment's own options."""

    data: Any = MISSING
    robot: Any = MISSING
    pairing: Any = MISSING
    features: Any = MISSING
    tnud: Any = MISSING
    roi: Any = MISSING
    descriptor: Any = MISSING
    motion: Any = MISSING
    regressor: Any = MISSING
    split: Any = MISSING
    tracking: Any = MISSING
    seed: int = 0
    # a TNUD class with fewer training samples than this (>= 1) falls back to the pooled GP (SPEC §7)
    min_class_samples: int = 10
    # reuse fitted regressors from <cache>/fits when the same config meets the same training set again
    # (the pooled GP at every CD gate of a sweep; a rerun): the fit is deterministic, so results are unchanged
    cache_fits: bool = True
    # where the fits are kept (null: <cache>/fits, the user's cache, $TCP_CACHE_DIR overrides)
    fit_cache_dir: Optional[str] = None
    # CD gates (each >= 0) for which TNUD's precision/recall against the simulator's ground truth is reported
    report_cd_gates: Optional[List[float]] = field(default_factory=lambda: [0.35, 0.4, 0.45, 0.5])
    # worker processes (>= 1) for the per-frame image stages (null: all cores this process may use)
    workers: Optional[int] = None
    progress: bool = True
    # the block bootstrap behind every metric's interval (<metric>.ci95_low / .ci95_high)
    intervals: IntervalsConfig = field(default_factory=IntervalsConfig)
    # tcp prepare's options (PrepareConfig); null in an experiment, which never reads them
    prepare: Optional[PrepareConfig] = None


GROUP_NODES = {
    "schema/train": TrainConfig,
    "schema/pairing": PairingConfig,
    "schema/features": FeaturesConfig,
    "schema/tracking": TrackingConfig,
    "schema/prepare": PrepareConfig,
    **{f"schema/split/{kind}": node for kind, node in SPLIT_SCHEMAS.items()},
}


def store_schemas(cs=None) -> None:
    """Store every schema node in Hydra's ConfigStore (``schema/train``, ``schema/split/random``, ...)."""
    if cs is None:
        from hydra.core.config_store import ConfigStore

        cs = ConfigStore.instance()
    for path, node in GROUP_NODES.items():
        group, name = path.rsplit("/", 1)
        cs.store(group=group, name=name, node=node, provider="tcp")


def field_names(schema) -> list[str]:
    return [f.name for f in dataclasses.fields(schema)]


def conform(schema, value, key: str) -> None:
    """Check a plain mapping's keys and value types against a schema dataclass.

    Parameters
    ----------
    schema : dataclass type
        E.g. :class:`PairingConfig`.
    value : Mapping
        The resolved config node (``OmegaConf.to_container(..., resolve=True)``).
    key : str
        Its dotted key in the config (``pairing``), for the message; ``""`` for the top level.

    Raises
    ------
    ConfigError
        ``pairing.foo: unknown key; allowed: window, combine, ...`` or
        ``pairing.min_speed='fast': Value 'fast' of type 'str' could not be converted to Float``.
    """
    where = key or "the config"
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a mapping with keys {', '.join(field_names(schema))}, got {value!r}")
    allowed = field_names(schema)
    unknown = [k for k in value if k not in allowed]
    if unknown:
        name = f"{key}.{unknown[0]}" if key else str(unknown[0])
        raise ConfigError(f"{name}: unknown key {unknown[0]!r} in {where}; allowed: {', '.join(allowed)}")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), value)
        missing = sorted(OmegaConf.missing_keys(merged))
    except OmegaConfBaseException as e:
        sub = getattr(e, "full_key", "") or ""
        name = f"{key}.{sub}" if key and sub else (sub or where)
        bad = value.get(sub.split(".")[0]) if sub else value
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError(f"{name}={bad!r}: {msg}") from None
    if missing:
        name = f"{key}.{missing[0]}" if key else missing[0]
        raise ConfigError(f"{name}: missing; {where} needs {', '.join(allowed)}")
