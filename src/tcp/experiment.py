"""The Hydra task: data -> samples -> split -> fit (gated + pooled) -> evaluate -> log. Returns the metric."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tcp import evaluate, plugins, report
from tcp.data.dataset import build_samples
from tcp.data.sources import fingerprint_runs, read_run, resolve_runs
from tcp.data.splits import make_split
from tcp.calibration import plot_reliability, reliability_curve
from tcp.figures import write_data_figures
from tcp.model import GatedModel

STAGE_KINDS = ("tnud", "roi", "descriptor", "motion")
OBJECTIVE = "tnud.all.rmse"


def container(node) -> dict:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)


def build_stages(cfg) -> dict:
    """Every stage of the flow from its config node (``regressor`` is a factory: one fresh GP per class)."""
    stages = {kind: plugins.instantiate(cfg[kind]) for kind in STAGE_KINDS}
    stages["regressor"] = lambda: plugins.instantiate(cfg.regressor)
    return stages


def output_dir(cfg) -> Path:
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except Exception:
        return Path(cfg.get("output_dir") or "outputs/runs/latest")


def class_metrics(y, pred_mean, pred_std, label, prefix) -> dict:
    out = {}
    for name, m in (("uniform", ~label), ("non_uniform", label), ("all", np.ones_like(label))):
        for k, v in evaluate.regression_metrics(y[m], pred_mean[m], pred_std[m]).items():
            out[f"{prefix}.{name}.{k}"] = v
    return out


def tnud_detection(samples, tnud_stage, cd_gates) -> list[dict]:
    """TNUD precision/recall against the simulator's artifact ground truth for each CD gate (SPEC §8)."""
    from tcp.stages.tnud import tnud_labels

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


def evaluation_metrics(samples, tnud, label, train, test, pooled, gated, report_cd_gates) -> tuple[dict, list]:
    """Sample counts per split and class, per-class metrics of both models, and TNUD's detection quality."""
    y = samples.y
    metrics = {}
    for split, m in (("train", train), ("test", test)):
        metrics[f"n.{split}.all"] = int(m.sum())
        metrics[f"n.{split}.uniform"] = int((m & ~label).sum())
        metrics[f"n.{split}.non_uniform"] = int((m & label).sum())
    metrics.update(class_metrics(y[test], pooled.mean, pooled.std_y, label[test], "pooled"))
    if tnud.enabled:
        metrics.update(class_metrics(y[test], gated.mean, gated.std_y, label[test], "tnud"))
    detection = tnud_detection(samples, tnud, list(report_cd_gates or []))
    for r in detection:
        metrics[f"detection.cd{r['cd_gate']:.2f}.precision"] = r["precision"]
        metrics[f"detection.cd{r['cd_gate']:.2f}.recall"] = r["recall"]
    return metrics, detection


def stage_tags(cfg) -> dict:
    tags = {f"stage.{k}": str(cfg[k]["_target_"]).rsplit(".", 1)[-1] for k in STAGE_KINDS + ("regressor",)}
    kernel = cfg.regressor.get("kernel")
    tags["stage.kernel"] = str(kernel["_target_"]).rsplit(".", 1)[-1] if kernel else ""
    return tags


def run(cfg: DictConfig) -> float:
    """Run one experiment; returns the TNUD-gated test RMSE over all samples (the pooled one for tnud=none).

    The MLflow run opens first, so a job that fails anywhere is recorded FAILED (and so is its sweep's parent).
    """
    from tcp.tracking import JobRun

    with JobRun(cfg, tags=stage_tags(cfg)) as tr:
        return _run(cfg, tr)


def _run(cfg, tr) -> float:
    from tcp.tracking import flatten_config, provenance

    resolved = OmegaConf.to_container(cfg, resolve=True)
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

    test = make_split(samples, container(cfg.split))
    train = ~test
    label = samples.labels(tnud)
    X, y = samples.X, samples.y

    t = time.perf_counter()
    model = GatedModel(stages["regressor"], min_class_samples=int(cfg.min_class_samples), gated=bool(tnud.enabled))
    model.fit(X[train], y[train], label[train])
    timings["fit"] = time.perf_counter() - t
    t = time.perf_counter()
    pooled = model.predict_pooled(X[test])
    gated = model.predict(X[test], label[test]) if tnud.enabled else pooled
    timings["predict"] = time.perf_counter() - t

    lt = label[test]
    metrics, detection = evaluation_metrics(samples, tnud, label, train, test, pooled, gated, cfg.get("report_cd_gates"))
    metrics.update({f"time.{k}_s": v for k, v in timings.items()})

    cd_gate = getattr(tnud, "cd_gate", None)
    text = report.thesis_tables(metrics, cd_gate, bool(tnud.enabled))
    if detection:
        text += "\n\n" + report.tnud_detection_table(detection)
    skipped = samples.report["skipped"]
    text += f"\n\nframes skipped: {sum(skipped.values())} {dict(skipped) if skipped else ''}"
    if model.fallbacks:
        text += f"\nclass fallbacks to the pooled GP: {model.fallbacks}"
    print(text, flush=True)

    predictions = {
        "run": samples.run[test], "frame_id": samples.frame_id[test], "side": samples.side[test], "s": samples.s[test],
        "y": y[test], "non_uniform": lt, "truth_artifact": samples.truth_artifact[test], "terrain": samples.truth_terrain[test],
        "mean": gated.mean, "std_y": gated.std_y, "std_f": gated.std_f,
        "pooled_mean": pooled.mean, "pooled_std_y": pooled.std_y,
    }
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    data_figs = write_data_figures(run_paths, out / "data_figures", roi_stage=stages["roi"],
                                   window=cfg.pairing.get("window", "wheels"))
    first_run = read_run(run_paths[0])
    model_meta = {"stages": stage_cfgs, "regressor": container(cfg.regressor), "tnud_enabled": bool(tnud.enabled),
                  "calibration": first_run.calibration.to_dict(), "robot": first_run.robot.to_dict(),
                  "feature_names": list(samples.feature_names), "combine": cfg.pairing.combine}
    model.save(out / "model.npz", meta=model_meta)
    (out / "tables.txt").write_text(text + "\n")
    curves = {"TNUD-gated" if tnud.enabled else "pooled": reliability_curve(y[test], gated.mean, gated.std_y)}
    if tnud.enabled:
        curves["no TNUD"] = reliability_curve(y[test], pooled.mean, pooled.std_y)
    reliability = plot_reliability(out / "reliability.png", curves)
    fig = report.plot_predictions(y[test], gated.mean, gated.std_y, lt, out / "prediction_vs_truth.png",
                                  title=f"TNUD-gated GP, CD_gate={cd_gate}" if tnud.enabled else "pooled GP")
    run_report = {"skipped": skipped, "descriptor_notes": samples.report["notes"], "cache": samples.report["cache"],
                  "runs": samples.report["runs"], "fallbacks": model.fallbacks, "regressors": model.info()}
    (out / "report.json").write_text(json.dumps(run_report, indent=1, default=str))

    tr.set_tags(provenance(fingerprint_runs(run_paths)))
    tr.log_metrics({k: float(v) for k, v in metrics.items()})
    tr.log_metrics({f"gp.{k}": float(v) for k, v in model.info().items() if isinstance(v, (int, float))})
    tr.log_table(predictions, "predictions.csv")
    tr.log_dict(run_report, "report.json")
    tr.log_text(text, "tables.txt")
    tr.log_artifact(str(fig))
    tr.log_artifact(str(reliability))
    for f in data_figs:
        tr.log_artifact(str(f), artifact_path="data")
    tr.log_artifact(str(out / "model.npz"))
    return float(metrics.get(OBJECTIVE if tnud.enabled else "pooled.all.rmse", float("nan")))
