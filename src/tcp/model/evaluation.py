"""Scoring out-of-fold predictions: the baselines, the pooled out-of-fold predictions of every model, and
their metrics with intervals over resampled distance blocks (:mod:`tcp.model.intervals`).

Pure numpy on arrays the experiment hands over (it fits, this scores). Models, by metric prefix:

* ``tnud`` — the TNUD-gated GPs; ``pooled`` — one GP for every sample (the thesis's "no TNUD");
* ``constant`` — the training mean; ``class_constant`` — the training mean of the sample's TNUD class;
* ``persistence`` — the measured cost of the last window the robot had finished driving when the frame was
  taken (the training mean where no window had ended yet; counted);
* ``reference`` — the same GP fitted on what the simulator records under the wheels (simulated data only):
  how much a model of this kind could explain with perfect knowledge of the terrain;
* ``floor`` — the noise floor: ``sqrt(mean((y1 - y2)^2) / 2)`` of two accelerometer draws of the same drive.

Every model's ``<model>.<class>.rmse`` (classes ``uniform``, ``non_uniform``, ``all``) gets
``.ci95_low`` / ``.ci95_high`` beside it; the GPs also their NLPD and 95 % coverage; every model but the
constant a skill ``1 - MSE / MSE_constant``; ``diff.tnud_minus_pooled.<class>.rmse`` / ``.nlpd`` are the
paired differences, recomputed in each bootstrap replicate from the same out-of-fold predictions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tcp.gp.predictive import Prediction
from tcp.model.intervals import BlockBootstrap
from tcp.model.metrics import pointwise_losses, regression_metrics, rmse

CLASSES = ("uniform", "non_uniform", "all")
PROBABILISTIC = ("tnud", "pooled", "reference")
BASELINES = ("constant", "class_constant", "persistence")
MODEL_NAMES = {
    "tnud": "TNUD-gated GP",
    "pooled": "no TNUD (pooled GP)",
    "constant": "constant (training mean)",
    "class_constant": "per-class constant",
    "persistence": "persistence (last window driven)",
    "reference": "truth-feature reference GP",
}


def class_masks(label) -> dict[str, np.ndarray]:
    """(n,) bool mask of each class of TNUD labels (``non_uniform`` where ``label``), and ``all``."""
    label = np.asarray(label, dtype=bool)
    return {"uniform": ~label, "non_uniform": label, "all": np.ones(label.shape, dtype=bool)}


def ci_names(level: float) -> tuple[str, str]:
    """The suffixes of an interval's bounds: ``ci95_low``, ``ci95_high`` at level 0.95."""
    pct = f"{100 * level:g}".replace(".", "_")
    return f"ci{pct}_low", f"ci{pct}_high"


# -- baselines ---------------------------------------------------------------------------------------


def _constant(value: float, spread: float, m: int) -> Prediction:
    return Prediction(mean=np.full(m, float(value)), std_f=np.zeros(m), std_y=np.full(m, float(spread)))


def constant_prediction(y_train, m: int) -> Prediction:
    """The training mean for each of ``m`` test samples (predictive std: the training std)."""
    y = np.asarray(y_train, dtype=np.float64)
    if y.size == 0:
        raise ValueError("constant baseline: no training targets")
    return _constant(y.mean(), y.std(ddof=1) if y.size > 1 else 0.0, m)


def class_constant_prediction(y_train, label_train, label_test) -> Prediction:
    """The training mean of each test sample's TNUD class (the overall mean for a class with no training
    sample); predictive std the class's training std."""
    y, lt, le = np.asarray(y_train, float), np.asarray(label_train, bool), np.asarray(label_test, bool)
    overall = constant_prediction(y, le.size)
    mean, std = overall.mean.copy(), overall.std_y.copy()
    for cls in (False, True):
        yc = y[lt == cls]
        if yc.size:
            mean[le == cls] = yc.mean()
            std[le == cls] = yc.std(ddof=1) if yc.size > 1 else 0.0
    return Prediction(mean=mean, std_f=np.zeros(le.size), std_y=std)


def persistence_prediction(values, y_train) -> tuple[Prediction, int]:
    """The persistence baseline from each test sample's last finished window's cost (``values``, NaN where
    none had ended); those get the training mean. Returns the prediction and how many fell back."""
    v = np.asarray(values, dtype=np.float64)
    fallback = constant_prediction(y_train, v.size)
    missing = ~np.isfinite(v)
    mean = np.where(missing, fallback.mean, v)
    return Prediction(mean=mean, std_f=np.zeros(v.size), std_y=fallback.std_y), int(missing.sum())


OPTIONAL_PAIRS = (("q05", "q95"), ("z_mean", "z_std"))
"""The optional fields of a :class:`Prediction`, in the pairs that are present or absent together."""


def prediction_arrays(pred: Prediction) -> dict[str, np.ndarray | None]:
    """The per-point fields of a :class:`Prediction` by name: ``mean``, ``std_f``, ``std_y`` and the optional
    ``q05``, ``q95``, ``z_mean``, ``z_std`` (None where the regressor leaves them out)."""
    return {
        "mean": pred.mean,
        "std_f": pred.std_f,
        "std_y": pred.std_y,
        "q05": pred.q05,
        "q95": pred.q95,
        "z_mean": pred.z_mean,
        "z_std": pred.z_std,
    }


def concat_predictions(parts: list[Prediction]) -> Prediction:
    """One :class:`Prediction` of the parts in order; an optional field any part lacks is dropped, and
    a transform the parts do not share falls back to ``none``."""
    if not parts:
        return Prediction(np.empty(0), np.empty(0), np.empty(0))
    arrays = [prediction_arrays(p) for p in parts]
    out = {f: np.concatenate([a[f] for a in arrays]) for f in ("mean", "std_f", "std_y")}
    for pair in OPTIONAL_PAIRS:
        if all(a[f] is not None for a in arrays for f in pair):
            out.update({f: np.concatenate([a[f] for a in arrays]) for f in pair})
    transforms = {p.transform for p in parts}
    transform = transforms.pop() if len(transforms) == 1 else "none"
    if transform != "none" and "z_mean" not in out:
        transform = "none"
    return Prediction(**out, transform=transform)


# -- out-of-fold collection ----------------------------------------------------------------------------


@dataclass
class OutOfFold:
    """The test rows of every fold and each model's predictions of them, in fold order."""

    rows: list = field(default_factory=list)  # (m_f,) int64 sample indices per fold
    steps: list = field(default_factory=list)  # the fold's step (repeat * k + fold)
    repeats: list = field(default_factory=list)
    preds: dict = field(default_factory=dict)  # model -> [Prediction per fold]

    def add(self, step: int, repeat: int, rows, preds: dict[str, Prediction]) -> None:
        if self.preds and set(preds) != set(self.preds):
            raise ValueError(f"fold {step} predicts models {sorted(preds)}, earlier folds {sorted(self.preds)}")
        rows = np.asarray(rows, dtype=np.int64)
        for name, p in preds.items():
            if p.mean.shape != rows.shape:
                raise ValueError(
                    f"fold {step}: model {name} predicts {p.mean.shape[0]} rows, the fold tests {rows.size}"
                )
            self.preds.setdefault(name, []).append(p)
        self.rows.append(rows)
        self.steps.append(int(step))
        self.repeats.append(int(repeat))

    def pooled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Prediction]]:
        """(rows (m,), step (m,), repeat (m,), model -> Prediction over all folds' test rows)."""
        rows = np.concatenate(self.rows) if self.rows else np.zeros(0, np.int64)
        step = np.concatenate([np.full(r.size, s) for r, s in zip(self.rows, self.steps)]) if self.rows else rows
        rep = np.concatenate([np.full(r.size, s) for r, s in zip(self.rows, self.repeats)]) if self.rows else rows
        return rows, step, rep, {name: concat_predictions(parts) for name, parts in self.preds.items()}


# -- metrics -------------------------------------------------------------------------------------------


def model_metrics(y, label, preds: dict[str, Prediction], prefix: str = "") -> dict[str, float]:
    """Point metrics of each model per class, without intervals (a fold's ``fold.*`` values): all of
    :func:`tcp.model.metrics.regression_metrics` for the GPs, ``rmse`` and ``n`` for the baselines."""
    out = {}
    y = np.asarray(y, float)
    for name, p in preds.items():
        if name in PROBABILISTIC:
            out.update(class_metrics(y, p, label, f"{prefix}{name}"))
            continue
        for cls, m in class_masks(label).items():
            out[f"{prefix}{name}.{cls}.rmse"] = rmse(y[m], p.mean[m])
            out[f"{prefix}{name}.{cls}.n"] = int(m.sum())
    return out


def class_metrics(y, pred: Prediction, label, prefix: str) -> dict[str, float]:
    """Every :func:`tcp.model.metrics.regression_metrics` of one prediction per class, ``<prefix>.<class>.<metric>``
    (exact log-normal NLPD and coverage under ``target_transform=log``)."""
    out = {}
    y = np.asarray(y, float)
    z_mean, z_std = pred.z_mean, pred.z_std  # both set under target_transform=log, else both None
    for cls, m in class_masks(label).items():
        z = (z_mean[m], z_std[m]) if z_mean is not None and z_std is not None else (None, None)
        for k, v in regression_metrics(y[m], pred.mean[m], pred.std_y[m], pred.transform, *z).items():
            out[f"{prefix}.{cls}.{k}"] = v
    return out


def interval_metrics(y, label, preds: dict[str, Prediction], boot: BlockBootstrap, y_repeat=None) -> dict[str, float]:
    """Every interval of the out-of-fold predictions, all from the same bootstrap replicates ``boot``.

    ``<model>.<class>.rmse.ci95_low`` / ``_high`` for every model; ``.nlpd`` and ``.coverage95`` intervals for
    the GPs; ``<model>.<class>.skill`` (1 - MSE / MSE of ``constant``) with its interval; the paired
    ``diff.tnud_minus_pooled.<class>.rmse`` and ``.nlpd``; ``floor.<class>.rmse`` and ``floor.rmse`` from the
    second accelerometer draw ``y_repeat`` (rows where it is finite).
    """
    y = np.asarray(y, float)
    lo_name, hi_name = ci_names(boot.level)
    out = {}

    def put(key, triple, point=True):
        p, lo, hi = triple
        if point:
            out[key] = p
        out[f"{key}.{lo_name}"], out[f"{key}.{hi_name}"] = lo, hi

    masks = class_masks(label)
    losses = {name: pointwise_losses(y, p.mean, p.std_y, p.transform, p.z_mean, p.z_std) for name, p in preds.items()}
    for name, p in preds.items():
        for cls, m in masks.items():
            put(f"{name}.{cls}.rmse", boot.rmse(y, p.mean, m), point=False)
            if name in PROBABILISTIC:
                put(f"{name}.{cls}.nlpd", boot.mean(losses[name]["nlpd"], m), point=False)
                put(f"{name}.{cls}.coverage95", boot.mean(losses[name]["covered95"], m), point=False)
            if name != "constant" and "constant" in preds:
                put(f"{name}.{cls}.skill", boot.skill(y, p.mean, preds["constant"].mean, m))
    if "tnud" in preds and "pooled" in preds:
        for cls, m in masks.items():
            put(
                f"diff.tnud_minus_pooled.{cls}.rmse",
                boot.rmse_difference(y, preds["tnud"].mean, preds["pooled"].mean, m),
            )
            put(
                f"diff.tnud_minus_pooled.{cls}.nlpd",
                boot.mean_difference(losses["tnud"]["nlpd"], losses["pooled"]["nlpd"], m),
            )
    if y_repeat is not None:
        y2 = np.asarray(y_repeat, float)
        ok = np.isfinite(y2)
        if ok.any():
            half_sq = np.where(ok, 0.5 * (y - np.where(ok, y2, 0.0)) ** 2, 0.0)
            for cls, m in masks.items():
                if (m & ok).any():
                    mid, lo, hi = boot.mean(half_sq, m & ok)
                    put(f"floor.{cls}.rmse", (np.sqrt(mid), np.sqrt(lo), np.sqrt(hi)))
            for suffix in ("", f".{lo_name}", f".{hi_name}"):
                if f"floor.all.rmse{suffix}" in out:
                    out[f"floor.rmse{suffix}"] = out[f"floor.all.rmse{suffix}"]
            out["floor.n"] = int(ok.sum())
    return out


def frame_table(frame_key, repeat, values: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-frame means of per-row values: one row per (repeat, frame). Returns the index of each frame's first
    row (to look up its run and distance) and the per-frame mean of each array."""
    keys = np.array([f"{r}|{k}" for r, k in zip(np.asarray(repeat), np.asarray(frame_key, dtype=str))])
    uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    counts = np.bincount(inv, minlength=uniq.size).astype(float)
    return first, {
        k: np.bincount(inv, weights=np.asarray(v, float), minlength=uniq.size) / counts for k, v in values.items()
    }


def per_frame_metrics(y, preds: dict[str, Prediction], frame_key, repeat, run, s, boot_args: dict) -> dict[str, float]:
    """``<model>.per_frame.rmse`` (and ``.nlpd`` for the GPs) with intervals: a frame's loss is the mean over its
    rows, every frame weighs the same, so per-ROI and per-frame samples (``pairing.combine``) compare like for
    like. ``boot_args``: :meth:`BlockBootstrap.from_rows`'s block_length, replicates, seed, level."""
    y = np.asarray(y, float)
    values = {}
    for name, p in preds.items():
        loss = pointwise_losses(y, p.mean, p.std_y, p.transform, p.z_mean, p.z_std)
        values[f"{name}.sq_err"] = loss["sq_err"]
        if name in PROBABILISTIC:
            values[f"{name}.nlpd"] = loss["nlpd"]
    first, frames = frame_table(frame_key, repeat, values)
    boot = BlockBootstrap.from_rows(np.asarray(run)[first], np.asarray(s, float)[first], **boot_args)
    lo_name, hi_name = ci_names(boot.level)
    out = {}
    for name in preds:
        p, lo, hi = boot.mean(frames[f"{name}.sq_err"])
        out[f"{name}.per_frame.rmse"] = np.sqrt(p)
        out[f"{name}.per_frame.rmse.{lo_name}"], out[f"{name}.per_frame.rmse.{hi_name}"] = np.sqrt(lo), np.sqrt(hi)
        if name in PROBABILISTIC:
            p, lo, hi = boot.mean(frames[f"{name}.nlpd"])
            (
                out[f"{name}.per_frame.nlpd"],
                out[f"{name}.per_frame.nlpd.{lo_name}"],
                out[f"{name}.per_frame.nlpd.{hi_name}"],
            ) = p, lo, hi
    out["n.per_frame"] = int(first.size)
    return out
