"""The Hydra tasks: :func:`run` (data -> samples -> split -> fit (gated + pooled) -> evaluate -> log; returns the
metric) and :func:`prepare` (data -> the per-run feature cache, for a share of the runs; fits nothing)."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from tcp.core import plugins, schema
from tcp.core.cachekey import cache_root
from tcp.data.dataset import (build_samples, feature_cache_dir, prepare_runs, shard_runs, stage_key, trained_cache_key,
                              trained_features)
from tcp.data.pairing import check_pairing_config
from tcp.data.persistence import persistence_values
from tcp.data.rosbag.config import shareable_options
from tcp.data.sources import data_source, data_sources, fingerprint_runs, read_run, resolve_runs
from tcp.data.splits import KINDS as SPLIT_KINDS
from tcp.data.splits import check_split_config, folds_digest, inner_folds, make_folds
from tcp.core.errors import ConfigError, InputError
from tcp.gp.predictive import SPEED_SD_MIN
from tcp.core.io import write_csv, write_text_atomic
from tcp.core.uri import tracking_settings
from tcp.model import evaluation
from tcp.model.calibration import plot_reliability, prediction_reliability
from tcp.model.evaluation import class_metrics  # noqa: F401  (tcp.experiment.class_metrics, as before)
from tcp.model.gated import FitCache, GatedModel
from tcp.model.intervals import BlockBootstrap, nadeau_bengio_interval
from tcp.model.speed import META_KEY as SPEED_META_KEY
from tcp.model.speed import SPEED_FEATURE, SpeedInput, append_speed
from tcp.reporting import report
from tcp.reporting.figures import write_data_figures
from tcp.reporting.tracking.job import JobRun
from tcp.reporting.tracking.params import flatten_config
from tcp.reporting.tracking.provenance import provenance
from tcp.robot.geometry import RobotGeometry
from tcp.stages.tnud import tnud_labels

STAGE_KINDS = ("tnud", "roi", "descriptor", "motion")
OBJECTIVE = "tnud.all.rmse"
# split=by_run: the Nadeau-Bengio interval over the runs' fold values is reported from this many folds on
MIN_RUNS_FOR_RUN_INTERVAL = 10


def container(node) -> dict:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)


def build_stages(cfg) -> dict:
    """Every stage of the flow from its config node (``regressor`` is a factory: one fresh GP per class, built
    from :func:`regressor_node`: with ``features.speed=true`` it is told that the last column is the speed)."""
    stages = {kind: plugins.instantiate(cfg[kind]) for kind in STAGE_KINDS}
    node = cfg.regressor if not speed_feature(cfg) else OmegaConf.create(regressor_node(cfg))
    stages["regressor"] = lambda: plugins.instantiate(node)
    return stages


def speed_feature(cfg) -> bool:
    """``features.speed`` of a train config (False for a config without the ``features`` group)."""
    features = cfg.get("features") if hasattr(cfg, "get") else None
    return bool(features.get("speed", False)) if features is not None else False


def takes_speed_input(node) -> bool:
    """Whether the regressor a config node builds has the option ``speed_input`` (its registered config
    dataclass has the field): a regressor told that ``X``'s last column is the speed in m/s."""
    target = plugins.current_target(node.get("_target_")) if hasattr(node, "get") else None
    config = plugins.registered_configs("regressor").get(target)
    return config is not None and "speed_input" in getattr(config, "__dataclass_fields__", {})


def regressor_node(cfg) -> dict:
    """The regressor's config as the experiment builds it (plain, resolved): ``cfg.regressor``, with
    ``speed_input: true`` where ``features.speed=true`` and the regressor has that option
    (:func:`takes_speed_input`). A regressor without it gets the speed as one more column of ``X`` like any
    feature. The one place the speed option reaches the regressor: the fits, the fit cache's key and the
    saved model's ``regressor`` entry all use this node."""
    node = container(cfg.regressor) if isinstance(cfg, DictConfig) else dict(cfg["regressor"])
    if speed_feature(cfg) and takes_speed_input(node):
        node["speed_input"] = True
    return node


def check_config(cfg) -> dict:
    """The one check of a composed train config, before any data is touched; returns it resolved.

    Every interpolation resolves; the top level, ``pairing``, ``split`` (by its kind) and ``tracking`` have
    exactly their schema's keys and types (:mod:`tcp.core.schema`: Hydra checks them while composing, this
    checks a key appended with ``+`` or a config built without Hydra); every value is in its range or among
    its choices (the sets of the code that uses it); ``data`` and ``robot`` are checked by the code that reads
    them (the simulator config, :class:`tcp.data.rosbag.RosbagConfig`, :class:`tcp.robot.geometry.RobotGeometry`);
    the ``regressor`` (built only at fit time, once per class) is built once here (:func:`check_regressor`).
    The other stages are checked when :func:`build_stages` instantiates them, which is also before any data.

    Raises
    ------
    ConfigError
        One line naming the key, the bad value and what is allowed.
    """
    try:
        node = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(dict(cfg))
        plain = OmegaConf.to_container(node, resolve=True)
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
    check_regressor(regressor_node(plain))
    check_prepare(plain.get("prepare"))
    return plain


def check_regressor(node) -> None:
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
        inner = e
        while inner.__cause__ is not None:  # plugins.instantiate -> Hydra's InstantiationException -> the stage's error
            inner = inner.__cause__
        if inner is e:  # refused by check_stage_node: already one line naming the key
            raise
        msg = " ".join(str(inner).split())
        key = msg.split(" ", 1)[0]
        if isinstance(node, dict) and key in node and key != "_target_":
            raise ConfigError(f"regressor.{key}={node[key]!r}: {msg[len(key):].strip()}") from None
        raise ConfigError(f"regressor ({node.get('_target_')}): {msg}") from None


def check_features(features: dict, regressor) -> None:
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
        raise ConfigError(f"regressor.speed_input={regressor['speed_input']!r} needs features.speed=true: without it "
                          "the features hold no speed column; set features.speed=true (speed_input follows it)")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_top_level(plain: dict) -> None:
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
    bad = [g for g in gates if not (isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g) and g >= 0)]
    if bad:
        raise ConfigError(f"report_cd_gates={gates!r}: {bad[0]!r} is out of range; allowed: finite CD gates >= 0")
    iv = plain["intervals"]
    if not (isinstance(iv["block_length"], (int, float)) and math.isfinite(iv["block_length"]) and iv["block_length"] > 0):
        raise ConfigError(f"intervals.block_length={iv['block_length']!r} is out of range; allowed: a finite number > 0 (metres)")
    if not (_is_int(iv["replicates"]) and iv["replicates"] >= 100):
        raise ConfigError(f"intervals.replicates={iv['replicates']!r} is out of range; allowed: an integer >= 100")
    if not (isinstance(iv["level"], float) and 0 < iv["level"] < 1):
        raise ConfigError(f"intervals.level={iv['level']!r} is out of range; allowed: a number with 0 < level < 1")
    if not (_is_int(iv["seed"]) and iv["seed"] >= 0):
        raise ConfigError(f"intervals.seed={iv['seed']!r} is not allowed; allowed: an integer >= 0")


def check_prepare(node) -> tuple[int, int]:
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
        raise ConfigError(f"prepare.shard={shard!r} is out of range; allowed: an integer with 0 <= shard < "
                          f"prepare.shards ({shards})")
    return shard, shards


def check_split(split) -> None:
    """``split``: a known kind, that kind's keys (:data:`tcp.core.schema.SPLIT_SCHEMAS`), values in range."""
    if not isinstance(split, dict):
        raise ConfigError(f"split={split!r}: expected a mapping with a kind, one of {list(SPLIT_KINDS)}")
    kind = split.get("kind")
    if kind not in SPLIT_KINDS:
        raise ConfigError(f"split.kind={kind!r} is unknown; allowed: {list(SPLIT_KINDS)}")
    schema.conform(schema.SPLIT_SCHEMAS[kind], split, "split")
    check_split_config(split)


def check_data(data, robot) -> None:
    """``data`` (its source's keys and values, :meth:`tcp.data.sources.DataSource.check`) and the ``robot``
    geometry, read as the pipeline reads them."""
    if not isinstance(data, dict):
        raise ConfigError(f"data={data!r}: expected a mapping with a source, one of {sorted(data_sources())}")
    source = data_source(data.get("source"))
    allowed = ("source", *source.keys)
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise ConfigError(f"data.{unknown[0]}: unknown key for data.source={data['source']!r}; allowed: {', '.join(allowed)}")
    RobotGeometry.from_dict(robot, source="config group 'robot'")
    source.check(data, robot)


def output_dir(cfg) -> Path:
    """Where the job writes: Hydra's output folder of this run or sweep job; outside Hydra a fresh folder.

    Outside Hydra (``run(cfg)`` from Python) every call creates a new ``outputs/runs/<time>[-<n>]`` under
    the working directory, so two runs never share (or overwrite) one folder.
    """
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return fresh_dir(Path("outputs/runs"))


def fresh_dir(root: Path) -> Path:
    """Create and return a new folder ``root/<YYYY-mm-dd_HH-MM-SS>[-<n>]`` that did not exist before."""
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    n = 0
    while True:
        d = root / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            d.mkdir(parents=True, exist_ok=False)
            return d
        except FileExistsError:
            n += 1


def tnud_detection(samples, tnud_stage, cd_gates) -> list[dict]:
    """TNUD precision/recall against the simulator's artifact ground truth for each CD gate (SPEC §8)."""

    if not samples.has_truth or not getattr(tnud_stage, "enabled", True):
        return []
    truth = samples.truth_artifact
    rows = []
    side = np.where(samples.side < 0, 0, samples.side)
    for g in cd_gates:
        lab = tnud_labels(samples.top_cd, samples.roi_pixels, g, tnud_stage.pixel_gate, tnud_stage.scope)
        pred = lab[np.arange(len(samples)), side]
        tp = int((pred & truth).sum())
        rows.append({
            "cd_gate": float(g),
            "non_uniform_fraction": float(pred.mean()) if pred.size else float("nan"),
            "precision": tp / pred.sum() if pred.sum() else float("nan"),
            "recall": tp / truth.sum() if truth.sum() else float("nan"),
        })
    return rows


def fit_trainable_descriptor(cfg, stages, stage_cfgs, run_paths, samples, train, progress):
    """Fit the trainable descriptor on the training rows' patches and targets, transform every row.

    The features (and the fitted state) are cached keyed by the data, the upstream stage configs, the
    descriptor config, the split config and the training rows, so a CD-gate sweep trains it once.
    Returns the samples with ``X`` filled and the fit report (:func:`tcp.data.dataset.trained_features`).
    """
    pairing_cfg = container(cfg.pairing)
    key = trained_cache_key(stages, stage_cfgs, pairing_cfg, fingerprint_runs(run_paths), container(cfg.split), samples, train)
    return trained_features(samples, stages["descriptor"], train, key=key, combine=pairing_cfg.get("combine", "none"),
                            progress=progress)


def descriptor_fit_metrics(fit: dict) -> dict:
    info = fit.get("fit") or {}
    out = {"descriptor.fit_s": fit["time_s"], "descriptor.cache_hit": float(fit["cache"] == "hit")}
    for k in ("fit_time_s", "epochs", "best_epoch", "best_val_loss", "n_fit", "n_val", "threads"):
        if isinstance(info.get(k), (int, float)) and not isinstance(info.get(k), bool):
            out[f"descriptor.{k}"] = float(info[k])
    return out


def descriptor_fit_line(descriptor, fit: dict) -> str:
    """One line for the report: what training the descriptor cost (or that the cache had it)."""
    info = fit.get("fit") or {}
    name = type(descriptor).__name__
    where = "from the trained-feature cache (fitted earlier: " if fit["cache"] == "hit" else "("
    parts = []
    if info.get("cross_fit"):
        parts.append(f"cross-fitted: {int(info['cross_fit'])} networks, each without one fold of the training frames; "
                     "per network")
    if "n_fit" in info:
        parts.append(f"{info['n_fit']} training patches + {info.get('n_val', 0)} held out for early stopping")
    if "epochs" in info:
        parts.append(f"{info['epochs']} epochs, best {info.get('best_epoch')}")
    if "fit_time_s" in info:
        parts.append(f"{info['fit_time_s']:.1f} s training on {info.get('threads', '?')} thread(s)")
    return f"descriptor {name} fitted on the training split {where}{', '.join(parts)}); {fit['time_s']:.1f} s here"


def gp_metrics(model_info: dict) -> dict:
    """The numeric entries of :meth:`tcp.model.GatedModel.info` as ``gp.<name>`` metrics (booleans as
    1.0 / 0.0: ``gp.pooled.converged``, ``gp.uniform.converged``, ...)."""
    return {f"gp.{k}": float(v) for k, v in model_info.items() if isinstance(v, (int, float))}


def stage_tags(cfg) -> dict:
    tags = {f"stage.{k}": str(cfg[k]["_target_"]).rsplit(".", 1)[-1] for k in STAGE_KINDS + ("regressor",)}
    kernel = cfg.regressor.get("kernel")
    tags["stage.kernel"] = str(kernel["_target_"]).rsplit(".", 1)[-1] if kernel else ""
    return tags


def run(cfg: DictConfig) -> float:
    """Run one experiment; returns the TNUD-gated RMSE over all out-of-fold samples (the pooled one for
    tnud=none): the test split's with ``split.folds=1``, the pooled k folds' otherwise.

    The config is checked first (:func:`check_config`: a bad value fails at once, before any MLflow run or
    data); then the MLflow run opens, so a job that fails anywhere later is recorded FAILED (and so is its
    sweep's parent).
    """
    check_config(cfg)  # before the MLflow run and any data: a bad value is one line naming its key
    with JobRun(cfg, tags=stage_tags(cfg)) as tr:
        return _run(cfg, tr)


def prepare(cfg: DictConfig) -> dict:
    """``tcp prepare``'s job: fill the per-run feature cache that ``tcp train`` with the same config reads,
    for this job's share of the run logs, fitting nothing.

    The config is checked as :func:`run` checks it (:func:`check_config`, with ``prepare``); the run logs come
    from the data source as in training (a simulated data set is simulated once, under its lock, by the first
    job that needs it, while the others wait); runs ``shard::shards`` of them sorted
    (:func:`tcp.data.dataset.shard_runs`) get their entries from :func:`tcp.data.dataset.prepare_runs`, with
    the stages, configs and key of :func:`tcp.data.dataset.build_samples` in :func:`run`. Nothing is logged
    to MLflow (no model, no metric: ``tcp prepare`` runs with ``tracking.enabled=false``). Prints one line
    (:func:`prepare_line`) and writes the summary, with every run's entry, to ``prepare.json`` in the job's
    output folder.

    Returns
    -------
    dict
        :func:`prepare_summary`.
    """
    plain = check_config(cfg)
    shard, shards = check_prepare(plain.get("prepare"))
    t0 = time.perf_counter()
    stages = build_stages(cfg)
    progress = bool(cfg.get("progress", True))
    run_paths = resolve_runs(container(cfg.data), container(cfg.robot), progress=progress)
    mine = shard_runs(run_paths, shard, shards)
    stage_cfgs = {k: container(cfg[k]) for k in STAGE_KINDS}
    pairing_cfg = container(cfg.pairing)
    done = prepare_runs(mine, stages, stage_cfgs, pairing_cfg, workers=cfg.get("workers"), progress=progress)
    summary = prepare_summary(done, shard, shards, len(run_paths), time.perf_counter() - t0,
                              feature_cache_dir(stages, stage_cfgs, pairing_cfg))
    print(prepare_line(summary), flush=True)
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "prepare.json", json.dumps(summary, indent=1) + "\n")
    return summary


def prepare_summary(done, shard: int, shards: int, n_runs: int, seconds: float, cache_dir) -> dict:
    """One ``tcp prepare`` job in numbers.

    Parameters
    ----------
    done : list of tcp.data.dataset.PreparedRun
        The job's runs.
    shard, shards : int
        Its share.
    n_runs : int
        Runs of the whole data set; those not in ``done`` were skipped (other shares).
    seconds : float
        Wall time of the job (data source, fingerprints, stages).
    cache_dir : path
        The entries' folder (``<cache>/features/<key>``).

    Returns
    -------
    dict
        ``shard``, ``shards``, ``runs`` (the data set's), ``built`` / ``cached`` (``{"runs", "frames"}``),
        ``skipped`` (``{"runs"}``: in other shares), ``seconds``, ``built_frames_per_s`` (frames built per
        second of the job; 0 when none was built), ``cache_dir``, ``entries`` (one mapping per run).
    """
    count = {s: {"runs": sum(1 for r in done if r.status == s), "frames": sum(r.frames for r in done if r.status == s)}
             for s in ("built", "cached")}
    return {"shard": shard, "shards": shards, "runs": n_runs, **count, "skipped": {"runs": n_runs - len(done)},
            "seconds": seconds, "built_frames_per_s": count["built"]["frames"] / seconds if seconds > 0 else 0.0,
            "cache_dir": str(cache_dir), "entries": [dataclasses.asdict(r) for r in done]}


def prepare_line(summary: dict) -> str:
    """:func:`prepare_summary` in one line: ``tcp prepare: shard 0/2: built 2 runs (48 frames), already cached
    0 runs (0 frames), skipped 1 run (other shards); 13.2 s, 3.6 frames/s built; cache <folder>``."""

    def runs(n):
        return f"{n} run" + ("" if n == 1 else "s")

    b, c = summary["built"], summary["cached"]
    return (f"tcp prepare: shard {summary['shard']}/{summary['shards']}: "
            f"built {runs(b['runs'])} ({b['frames']} frames), "
            f"already cached {runs(c['runs'])} ({c['frames']} frames), "
            f"skipped {runs(summary['skipped']['runs'])} (other shards); "
            f"{summary['seconds']:.1f} s, {summary['built_frames_per_s']:.1f} frames/s built; "
            f"cache {summary['cache_dir']}")


def gated_model(cfg, stages, fit_cache, gated: bool) -> GatedModel:
    return GatedModel(stages["regressor"], min_class_samples=int(cfg.min_class_samples), gated=gated, fit_cache=fit_cache)


def reference_prediction(cfg, stages, fit_cache, truth_X, y, train, test, speed_last=False):
    """The truth-feature reference: the pooled GP of the experiment fitted on the simulator's record of what
    lies under the wheels (:attr:`tcp.data.dataset.Samples.truth_X`; columns constant on the training rows
    are left out, except the speed: with ``speed_last`` (``features.speed=true``) the last column is the
    window speed, kept last, as the regressor takes it)."""
    Xt = np.asarray(truth_X, dtype=np.float64)
    keep = Xt[train].std(axis=0) > 0
    if speed_last:
        keep[-1] = True
    if not keep.any():
        raise RuntimeError("truth-feature reference: every truth feature is constant on the training rows")
    ref = gated_model(cfg, stages, fit_cache, gated=False).fit(Xt[train][:, keep], y[train], np.zeros(int(train.sum()), bool))
    return ref.predict_pooled(Xt[test][:, keep])


def fold_predictions(cfg, stages, fit_cache, X, y, label, train, test, persistence=None, truth_X=None,
                     baselines=True) -> tuple[GatedModel, dict, dict]:
    """Fit the models on the ``train`` rows and predict the ``test`` rows: (the fitted GatedModel, model name
    -> Prediction of the test rows in order, counts such as ``persistence.fallbacks``)."""
    tnud_on = bool(stages["tnud"].enabled)
    model = gated_model(cfg, stages, fit_cache, gated=tnud_on).fit(X[train], y[train], label[train])
    preds = {}
    if tnud_on:
        preds["tnud"] = model.predict(X[test], label[test])
    preds["pooled"] = model.predict_pooled(X[test])
    extra = {}
    if baselines:
        preds["constant"] = evaluation.constant_prediction(y[train], int(test.sum()))
        if tnud_on:  # without TNUD every sample is in one class: the per-class constant is the constant
            preds["class_constant"] = evaluation.class_constant_prediction(y[train], label[train], label[test])
        if persistence is not None:
            preds["persistence"], extra["persistence.fallbacks"] = evaluation.persistence_prediction(persistence[test], y[train])
        if truth_X is not None:
            preds["reference"] = reference_prediction(cfg, stages, fit_cache, truth_X, y, train, test,
                                                      speed_last=speed_feature(cfg))
    return model, preds, extra


def validation_metrics(cfg, stages, fit_cache, samples, X, y, label, outer, split_cfg) -> dict:
    """``val.<model>.<class>.<metric>`` of the GPs over the inner folds of one outer training set
    (``split.validation_folds``; empty without): what a setting is chosen on, never the outer test rows."""
    inner = inner_folds(samples.group, samples.run, samples.s, outer, split_cfg)
    if not inner:
        return {}
    oof = evaluation.OutOfFold()
    for f in inner:
        _, preds, _ = fold_predictions(cfg, stages, fit_cache, X, y, label, f.train, f.test, baselines=False)
        oof.add(f.step, 0, np.flatnonzero(f.test), preds)
    rows, _, _, preds = oof.pooled()
    return evaluation.model_metrics(y[rows], label[rows], preds, prefix="val.")


def with_speed(samples):
    """The samples with their window speed (m/s, :attr:`tcp.data.dataset.Samples.speed`) as the last feature
    column, named :data:`tcp.model.speed.SPEED_FEATURE` (``features.speed=true``).

    Raises
    ------
    InputError
        A sample's speed is unknown (NaN) or not > 0: names its run and frame (speed comes from the run's
        odometry over the sample's motion window).
    """
    speed = np.asarray(samples.speed, dtype=np.float64)
    bad = np.flatnonzero(~(np.isfinite(speed) & (speed > 0)))
    if bad.size:
        i = bad[0]
        msg = (f"frame {int(samples.frame_id[i])}: the window speed is {float(speed[i])!r} (from the odometry over "
               f"its motion window), {bad.size} of {speed.size} samples without a speed > 0; features.speed=true needs "
               "every sample's speed: fix the run's odometry, or train with features.speed=false")
        raise InputError(samples.run[i], msg)
    return samples.with_features(append_speed(samples.X, speed), [*samples.feature_names, SPEED_FEATURE])


def final_training_rows(folds, n: int) -> np.ndarray:
    """(n,) bool: the rows the saved model is fitted on (the single split's training rows; with k folds every row)."""
    return folds[0].train if len(folds) == 1 else np.ones(n, dtype=bool)


def speed_line(record: SpeedInput, regressor: dict, info: dict | None = None) -> str:
    """One line for the report: the speed input, its training range, and how the regressor takes it; where
    the saved model's ``info()`` says its GPs took the training speeds as one speed
    (:data:`tcp.gp.predictive.SPEED_SD_MIN`), a second line says so."""
    name = str(regressor.get("_target_", "")).rsplit(".", 1)[-1]
    how = ("speed_input=True" if regressor.get("speed_input") else
           "no speed_input option: speed is one more column of its kernel")
    line = (f"speed input (features.speed=true): the last feature column is the window speed, {record.low:.4f}-"
            f"{record.high:.4f} m/s on the {record.n} training samples of the saved model; regressor {name}: {how}")
    if any(k.endswith(".speed_one_speed") and v for k, v in (info or {}).items()):
        line += (f"\n  the training speeds' sd is below {SPEED_SD_MIN} m/s: the GPs take them as one speed, so the "
                 "cost at any other speed is the prior slope's guess (flagged as speed_extrapolation)")
    return line


def class_counts(mask, label, prefix) -> dict:
    return {f"{prefix}.all": int(mask.sum()), f"{prefix}.uniform": int((mask & ~label).sum()),
            f"{prefix}.non_uniform": int((mask & label).sum())}


def fold_summary(values: list[float], n_test: float, n_train: float, level: float, key: str) -> dict:
    """The mean of the J fold values of ``key`` with its Nadeau-Bengio interval (J >= 2)."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size < 2:
        return {}
    mean, lo, hi = nadeau_bengio_interval(v, n_test, n_train, level)
    lo_name, hi_name = evaluation.ci_names(level)
    return {f"{key}.folds_mean": mean, f"{key}.folds_nb_{lo_name}": lo, f"{key}.folds_nb_{hi_name}": hi}


def _run(cfg, tr) -> float:
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("prepare", None)  # tcp prepare's options (null here): not an option of the experiment
    tr.log_params(flatten_config(resolved))
    tr.log_dict(resolved, "config.yaml")
    timings = {}
    t0 = time.perf_counter()
    stages = build_stages(cfg)
    tnud = stages["tnud"]
    progress = bool(cfg.get("progress", True))
    run_paths = resolve_runs(container(cfg.data), container(cfg.robot), progress=progress)
    timings["data"] = time.perf_counter() - t0

    t = time.perf_counter()
    stage_cfgs = {k: container(cfg[k]) for k in STAGE_KINDS}
    samples = build_samples(run_paths, stages, stage_cfgs, container(cfg.pairing), workers=cfg.get("workers"), progress=progress)
    timings["samples"] = time.perf_counter() - t
    if len(samples) == 0:
        raise RuntimeError(f"no samples: every frame was skipped ({samples.report['skipped']})")

    split_cfg = container(cfg.split)
    folds = make_folds(samples, split_cfg)
    label = samples.labels(tnud)
    y = samples.y
    trainable = samples.patches is not None
    speed_on = speed_feature(cfg)
    # what the regressors see: the descriptor's features, then (features.speed=true) the window speed, last
    model_inputs = with_speed if speed_on else (lambda s: s)
    inputs = samples if trainable else model_inputs(samples)  # a trainable descriptor's features: per fold below
    if speed_on and trainable:
        with_speed(samples)  # a sample without a speed fails now, before any descriptor is trained
    persistence = persistence_values(samples.run, samples.t, samples.t_window_end, y)
    truth_X = samples.truth_X
    if speed_on and truth_X is not None:  # the reference sees the same speed column
        truth_X = append_speed(truth_X, samples.speed)
    regressor_cfg = regressor_node(cfg)
    fit_root = Path(cfg.get("fit_cache_dir") or cache_root() / "fits")
    fit_cache = FitCache(fit_root, regressor_cfg) if cfg.get("cache_fits", True) else None

    t = time.perf_counter()
    oof = evaluation.OutOfFold()
    fold_logs, descriptor_fits, fold_info = [], [], []
    counts = {"persistence.fallbacks": 0}
    fit_cache_hits = 0
    model = None
    for fold in folds:
        X = inputs.X
        if trainable:  # fitted on this fold's training rows only, cached by them
            fitted, dfit = fit_trainable_descriptor(cfg, stages, stage_cfgs, run_paths, samples, fold.train, progress)
            fitted = model_inputs(fitted)
            X = fitted.X
            descriptor_fits.append(dfit)
        model, preds, extra = fold_predictions(cfg, stages, fit_cache, X, y, label, fold.train, fold.test, persistence, truth_X)
        fit_cache_hits += len(model.fit_cache_hits)
        for k, v in extra.items():
            counts[k] = counts.get(k, 0) + v
        rows = np.flatnonzero(fold.test)
        oof.add(fold.step, fold.repeat, rows, preds)
        fm = evaluation.model_metrics(y[rows], label[rows], preds)
        fm.update(class_counts(fold.train, label, "n.train"))
        fm.update(class_counts(fold.test, label, "n.test"))
        fm.update(validation_metrics(cfg, stages, fit_cache, samples, X, y, label, fold, split_cfg))
        fold_logs.append((fold.step, fm))
        fold_info.append({"step": fold.step, "repeat": fold.repeat, "fold": fold.index, "n_train": int(fold.train.sum()),
                          "n_test": int(fold.test.sum()), "fallbacks": dict(model.fallbacks)})
    timings["folds"] = time.perf_counter() - t

    # the model that is saved: the single split's, or (k folds) one refitted on every sample
    t = time.perf_counter()
    final_samples, descriptor_fit = inputs, (descriptor_fits[-1] if descriptor_fits else None)
    if len(folds) > 1:
        everything = np.ones(len(samples), dtype=bool)
        if trainable:
            final_samples, descriptor_fit = fit_trainable_descriptor(cfg, stages, stage_cfgs, run_paths, samples, everything, progress)
            final_samples = model_inputs(final_samples)
        model = gated_model(cfg, stages, fit_cache, gated=bool(tnud.enabled)).fit(final_samples.X, y, label)
        fit_cache_hits += len(model.fit_cache_hits)
    elif trainable:
        final_samples = fitted
    timings["final_fit"] = time.perf_counter() - t
    speed_record = SpeedInput.from_speeds(samples.speed[final_training_rows(folds, len(samples))]) if speed_on else None

    t = time.perf_counter()
    rows, step, repeat, preds = oof.pooled()
    yo, lo = y[rows], label[rows]
    iv = container(cfg.intervals)
    boot_args = {"block_length": float(iv["block_length"]), "replicates": int(iv["replicates"]), "seed": int(iv["seed"]),
                 "level": float(iv["level"])}
    boot = BlockBootstrap.from_rows(samples.run[rows], samples.s[rows], **boot_args)
    y_repeat = samples.y_repeat if np.isfinite(samples.y_repeat).any() else None
    metrics = evaluation.model_metrics(yo, lo, preds)
    metrics.update(evaluation.interval_metrics(yo, lo, preds, boot, None if y_repeat is None else y_repeat[rows]))
    gps = {k: preds[k] for k in ("tnud", "pooled") if k in preds}
    metrics.update(evaluation.per_frame_metrics(yo, gps, samples.group[rows], repeat, samples.run[rows], samples.s[rows], boot_args))
    for cls in ("all", "uniform", "non_uniform"):
        metrics[f"n.train.{cls}"] = float(np.mean([fm[f"n.train.{cls}"] for _, fm in fold_logs]))
        metrics[f"n.test.{cls}"] = int(sum(fm[f"n.test.{cls}"] for _, fm in fold_logs))
    objective = OBJECTIVE if tnud.enabled else "pooled.all.rmse"
    # an interval over runs (the by_run folds) needs enough of them to estimate their spread
    if split_cfg["kind"] != "by_run" or len(folds) >= MIN_RUNS_FOR_RUN_INTERVAL:
        metrics.update(fold_summary([fm.get(objective, np.nan) for _, fm in fold_logs], np.mean([f["n_test"] for f in fold_info]),
                                    np.mean([f["n_train"] for f in fold_info]), boot_args["level"], objective))
    val_keys = sorted({k for _, fm in fold_logs for k in fm if k.startswith("val.")})
    for k in val_keys:
        metrics[k] = float(np.nanmean([fm.get(k, np.nan) for _, fm in fold_logs]))
    metrics["split.folds_total"] = len(folds)
    metrics["split.repeats"] = int(split_cfg.get("repeats", 1))
    metrics.update(counts)
    detection = tnud_detection(samples, tnud, list(cfg.get("report_cd_gates") or []))
    for r in detection:
        metrics[f"detection.cd{r['cd_gate']:.2f}.precision"] = r["precision"]
        metrics[f"detection.cd{r['cd_gate']:.2f}.recall"] = r["recall"]
    timings["evaluate"] = time.perf_counter() - t
    metrics.update({f"time.{k}_s": v for k, v in timings.items()})
    metrics["fit_cache.hits"] = fit_cache_hits
    if speed_record is not None:
        metrics["speed.train_min"], metrics["speed.train_max"] = speed_record.low, speed_record.high

    cd_gate = getattr(tnud, "cd_gate", None)
    if descriptor_fit is not None:
        metrics.update(descriptor_fit_metrics(descriptor_fit))
    simulated = bool(samples.has_truth)
    text = report.evaluation_tables(metrics, cd_gate, bool(tnud.enabled), split_text(split_cfg, len(folds)),
                                    primary=is_primary(split_cfg, tnud), simulated=simulated, level=boot_args["level"],
                                    block_length=boot_args["block_length"])
    if detection:
        text += "\n\n" + report.tnud_detection_table(detection)
    skipped = samples.report["skipped"]
    text += f"\n\nframes skipped: {sum(skipped.values())} {dict(skipped) if skipped else ''}"
    if model.fallbacks:
        text += f"\nclass fallbacks to the pooled GP: {model.fallbacks}"
    fit_warnings = report.fit_warnings(model.info())
    for line in fit_warnings:
        text += "\n" + line
    if descriptor_fit is not None:
        text += "\n" + descriptor_fit_line(stages["descriptor"], descriptor_fit)
    if speed_record is not None:
        text += "\n" + speed_line(speed_record, regressor_cfg, model.info())
    print(text, flush=True)

    main = preds["tnud"] if tnud.enabled else preds["pooled"]
    predictions = {
        "repeat": repeat, "fold": step, "run": samples.run[rows], "frame_id": samples.frame_id[rows], "side": samples.side[rows],
        "s": samples.s[rows], "speed": samples.speed[rows], "y": yo, "non_uniform": lo,
        "truth_artifact": samples.truth_artifact[rows],
        "terrain": samples.truth_terrain[rows], "mean": main.mean, "std_y": main.std_y, "std_f": main.std_f,
        "pooled_mean": preds["pooled"].mean, "pooled_std_y": preds["pooled"].std_y,
    }
    for name in ("constant", "class_constant", "persistence", "reference"):
        if name in preds:
            predictions[f"{name}_mean"] = preds[name].mean
    if y_repeat is not None:
        predictions["y_repeat"] = y_repeat[rows]
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    data_figs = write_data_figures(run_paths, out / "data_figures", roi_stage=stages["roi"],
                                   window=cfg.pairing.get("window", "wheels"), cache_key=stage_key(stage_cfgs["roi"]))
    first_run = read_run(run_paths[0])
    model_meta = {"stages": stage_cfgs, "regressor": regressor_cfg, "tnud_enabled": bool(tnud.enabled),
                  "calibration": first_run.calibration.to_dict(), "robot": first_run.robot.to_dict(),
                  "feature_names": list(final_samples.feature_names), "combine": cfg.pairing.combine}
    if speed_record is not None:  # tcp predict then needs a planned speed, and flags one outside this range
        model_meta[SPEED_META_KEY] = {**speed_record.to_meta(),
                                      "regressor_speed_input": bool(regressor_cfg.get("speed_input"))}
    if cfg.data.get("bag") is not None:  # how the training bags were read: tcp predict reads new bags the same way
        model_meta["bag"] = shareable_options(container(cfg.data.bag))  # no cache_dir / side_file of this machine
    if descriptor_fit is not None:  # tcp predict rebuilds the fitted descriptor from this state
        model.attach_descriptor(stages["descriptor"], stage_cfgs["descriptor"])
    model.save(out / "model.npz", meta=model_meta)
    (out / "tables.txt").write_text(text + "\n")
    write_csv(out / "predictions.csv", predictions)  # the out-of-fold predictions, also without tracking
    curves = {"TNUD-gated" if tnud.enabled else "pooled": prediction_reliability(yo, main)}
    if tnud.enabled:
        curves["no TNUD"] = prediction_reliability(yo, preds["pooled"])
    reliability = plot_reliability(out / "reliability.png", curves)
    X_all = final_samples.X[:, :-1] if speed_on else final_samples.X  # the texture PCA: the descriptor's features only
    groups = samples.truth_terrain if samples.has_truth else np.where(label, "non-uniform (TNUD)", "uniform (TNUD)")
    pca = report.plot_texture_pca(X_all, groups, out / "texture_pca.png", feature_label=f"{stage_tags(cfg)['stage.descriptor']} features",
                                  title=f"PCA of the {stage_tags(cfg)['stage.descriptor']} features, all samples (thesis Fig. 4.3)")
    first = repeat == 0  # one prediction per sample in the figure
    what = "out-of-fold, " if len(folds) > 1 else ""
    fig = report.plot_predictions(yo[first], main.mean[first], main.std_y[first], lo[first], out / "prediction_vs_truth.png",
                                  title=(f"TNUD-gated GP, CD_gate={cd_gate}" if tnud.enabled else "pooled GP") + f" ({what}{split_text(split_cfg, len(folds))})")
    run_report = {"skipped": skipped, "descriptor_notes": samples.report["notes"], "cache": samples.report["cache"],
                  "runs": samples.report["runs"], "fallbacks": model.fallbacks, "regressors": model.info(),
                  "fit_cache_hits": model.fit_cache_hits, "fit_warnings": fit_warnings, "folds": fold_info}
    if descriptor_fit is not None:
        run_report["descriptor_fit"] = descriptor_fit
    (out / "report.json").write_text(json.dumps(run_report, indent=1, default=str))

    tr.set_tags({**provenance(fingerprint_runs(run_paths)), "split.folds_digest": folds_digest(folds, samples.group)})
    tr.log_metrics({k: float(v) for k, v in metrics.items()})
    for fold_step, fm in fold_logs:
        tr.log_metrics({f"fold.{k}": float(v) for k, v in fm.items()}, step=fold_step)
    tr.log_metrics(gp_metrics(model.info()))
    tr.log_artifact(str(out / "predictions.csv"))
    tr.log_dict(run_report, "report.json")
    tr.log_text(text, "tables.txt")
    tr.log_artifact(str(fig))
    tr.log_artifact(str(reliability))
    tr.log_artifact(str(pca))
    for f in data_figs:
        tr.log_artifact(str(f), artifact_path="data")
    tr.log_artifact(str(out / "model.npz"))
    tr.log_pyfunc_model(out / "model.npz")  # runs:/<run id>/model for `mlflow models serve` (tcp.online.serving)
    return float(metrics.get(objective, float("nan")))


def split_text(split_cfg: dict, n: int) -> str:
    """The split in words for the report: ``split=random, 5 folds x 2 repeats``."""
    kind = split_cfg["kind"]
    if kind == "by_speed":
        return f"split=by_speed, band {split_cfg['lo']:g}-{split_cfg['hi']:g} m/s, buffer {split_cfg.get('buffer', 0.0):g} m/s"
    if n == 1:
        return f"split={kind}, one split"
    repeats = int(split_cfg.get("repeats", 1))
    k = n // repeats
    folds = "leave one run out" if split_cfg.get("folds") == "all" else f"{k} folds"
    buffer = f", buffer {split_cfg['buffer_m']:g} m" if kind == "blocked" and split_cfg.get("buffer_m") else ""
    return f"split={kind}, {folds}" + (f" x {repeats} repeats" if repeats > 1 else "") + buffer


def is_primary(split_cfg: dict, tnud) -> bool:
    """Whether this run makes the one primary comparison: TNUD-gated against pooled, all samples, RMSE,
    blocked split (every other cell of the report is exploratory)."""
    return split_cfg["kind"] == "blocked" and bool(getattr(tnud, "enabled", False))
