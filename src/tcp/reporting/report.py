"""Tables and figures that mirror the thesis (Tables 4.1, 4.3; Fig. 4.5/4.6). Matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcp.core.contracts import INTERVAL_DEFAULTS, objective_key
from tcp.core.io import atomic_path
from tcp.model.evaluation import ci_names

CLASSES = ("uniform", "non_uniform")


def _fmt(v, nd=4):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def thesis_tables(metrics: dict, cd_gate, tnud_enabled: bool) -> str:
    """Text tables in the form of thesis Table 4.1 (samples per class) and Table 4.3 (RMSE)."""
    lines = []
    if tnud_enabled:
        lines.append(f"Samples per TNUD class (thesis Table 4.1), CD_gate = {cd_gate}")
        lines.append(f"  {'':14s}{'uniform':>12s}{'non-uniform':>13s}")
        for split, name in (("train", "training"), ("test", "prediction")):
            u = metrics.get(f"n.{split}.uniform", 0)
            nu = metrics.get(f"n.{split}.non_uniform", 0)
            lines.append(f"  {name:14s}{int(u):>12d}{int(nu):>13d}")
        lines.append("")
    lines.append("Test RMSE, g (thesis Table 4.3)" + (f", CD_gate = {cd_gate}" if tnud_enabled else ""))
    lines.append(f"  {'':14s}{'uniform':>12s}{'non-uniform':>13s}{'all':>10s}")
    if tnud_enabled:
        lines.append(
            f"  {'TNUD':14s}{_fmt(metrics.get('tnud.uniform.rmse')):>12s}"
            f"{_fmt(metrics.get('tnud.non_uniform.rmse')):>13s}{_fmt(metrics.get('tnud.all.rmse')):>10s}"
        )
    lines.append(
        f"  {'no TNUD':14s}{_fmt(metrics.get('pooled.uniform.rmse')):>12s}"
        f"{_fmt(metrics.get('pooled.non_uniform.rmse')):>13s}{_fmt(metrics.get('pooled.all.rmse')):>10s}"
    )
    lines.append(
        f"  (test samples: {int(metrics.get('n.test.all', 0))}, training samples: {int(metrics.get('n.train.all', 0))})"
    )
    return "\n".join(lines)


def fit_warnings(model_info: dict) -> list[str]:
    """One line per regressor whose optimiser did not converge (``<name>.converged`` false in a
    :meth:`tcp.model.GatedModel.info`), naming its message, projected gradient and iterations.

    A regressor that records no ``converged`` (the SVGP: a fixed epoch budget) gets no line."""
    lines = []
    names = sorted({k.rsplit(".", 1)[0] for k in model_info if k.endswith(".converged")})
    for name in names:
        if model_info[f"{name}.converged"]:
            continue
        pg, tol = model_info.get(f"{name}.projected_gradient"), model_info.get(f"{name}.pgtol")
        pg = f"{pg:.3g}" if isinstance(pg, (int, float)) else "?"
        message = model_info.get(f"{name}.optimizer_message", "?")
        iterations = model_info.get(f"{name}.iterations", "?")
        lines.append(
            f"warning: the {name} GP's hyperparameter fit did not converge: {message} (projected gradient "
            f"{pg} > pgtol {tol}, {iterations} iterations); raise regressor.max_iter or check the features"
        )
    return lines


def tnud_detection_table(rows: list[dict]) -> str:
    lines = [
        "TNUD against the simulator's ground truth (artifact inside the ROI), all samples",
        f"  {'CD_gate':>8s}{'non-uniform':>13s}{'precision':>11s}{'recall':>9s}",
    ]
    for r in rows:
        lines.append(
            f"  {r['cd_gate']:>8.2f}{r['non_uniform_fraction']:>13.3f}{_fmt(r['precision'], 3):>11s}{_fmt(r['recall'], 3):>9s}"
        )
    return "\n".join(lines)


def plot_predictions(y, mean, std, label, path, title=""):
    """Prediction against truth with ±2σ per TNUD class (thesis Fig. 4.5/4.6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y, mean, std, label = map(np.asarray, (y, mean, std, label))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    for ax, cls, name in zip(axes, (False, True), ("uniform", "non-uniform")):
        m = label == cls
        order = np.argsort(y[m])
        x = np.arange(order.size)
        ax.fill_between(x, (mean[m] - 2 * std[m])[order], (mean[m] + 2 * std[m])[order], alpha=0.3, label="±2σ")
        ax.plot(x, mean[m][order], ".", ms=4, label="predicted mean")
        ax.plot(x, y[m][order], "k-", lw=1, label="measured")
        ax.set_title(f"{name} test samples (n={int(m.sum())})")
        ax.set_xlabel("test sample (sorted by measured cost)")
    axes[0].set_ylabel("peak-to-peak vertical acceleration, g")
    axes[0].legend(loc="upper left")
    fig.suptitle(title)
    return save_figure(fig, path)


def save_figure(fig, path, dpi=100) -> Path:
    """Write a matplotlib figure as a PNG (temporary file, then rename) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return path


def pca_project(X, k: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Scores of the first ``k`` principal components of the standardised features, and the share of
    variance each explains. Columns with zero variance are left out (they carry nothing to project).

    Returns
    -------
    scores : (n, k) float64
    explained : (k,) float64, fractions of the total variance of the standardised features
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] < 2:
        raise ValueError(f"X must be (n >= 2, d), got shape {X.shape}")
    sd = X.std(axis=0)
    keep = sd > 0
    if not keep.any():
        raise ValueError("every feature is constant: no principal component to show")
    Z = (X[:, keep] - X[:, keep].mean(axis=0)) / sd[keep]
    U, S, Vt = np.linalg.svd(Z, full_matrices=False)
    k = min(k, S.size)
    var = S**2
    return Z @ Vt[:k].T, var[:k] / var.sum()


def plot_texture_pca(X, groups, path, title="", feature_label="texture features"):
    """Thesis Fig. 4.3: the samples in the plane of the first two principal components of their
    (standardised) texture features, coloured by group (terrain type on simulated data, else TNUD class)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scores, explained = pca_project(X, 2)
    groups = np.asarray(groups, dtype=object)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    for g in sorted({str(v) for v in groups}):
        m = groups.astype(str) == g
        ax.scatter(
            scores[m, 0],
            scores[m, 1] if scores.shape[1] > 1 else np.zeros(m.sum()),
            s=6,
            alpha=0.6,
            label=f"{g} ({int(m.sum())})",
        )
    ax.set_xlabel(f"PC 1 ({explained[0]:.0%} of the variance)")
    if explained.size > 1:
        ax.set_ylabel(f"PC 2 ({explained[1]:.0%} of the variance)")
    ax.legend(fontsize=8, markerscale=2, loc="best")
    ax.set_title(title or f"PCA of the {feature_label}")
    return save_figure(fig, path)


# -- the evaluation with intervals (tcp.model.evaluation's metrics) ---------------------------------

ROWS = (
    ("tnud", "TNUD"),
    ("pooled", "no TNUD"),
    ("constant", "constant"),
    ("class_constant", "per-class const."),
    ("persistence", "persistence"),
    ("reference", "truth reference"),
    ("floor", "noise floor"),
)
_CLS = (("uniform", "uniform"), ("non_uniform", "non-uniform"), ("all", "all"))


def with_interval(metrics: dict, key: str, level: float = 0.95, nd: int = 3) -> str:
    """``0.454 [0.431, 0.478]``: the metric and its interval (``-`` where the run has no such metric)."""
    lo_name, hi_name = ci_names(level)
    v, lo, hi = metrics.get(key), metrics.get(f"{key}.{lo_name}"), metrics.get(f"{key}.{hi_name}")
    if v is None or not np.isfinite(v):
        return "-"
    if lo is None or hi is None or not (np.isfinite(lo) and np.isfinite(hi)):
        return f"{v:.{nd}f}"
    return f"{v:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def _rows_table(metrics, title, rows, metric, level, nd=3, width=26) -> list[str]:
    lines = [title, f"  {'':18s}" + "".join(f"{name:>{width}s}" for _, name in _CLS)]
    for key, name in rows:
        cells = [with_interval(metrics, f"{key}.{cls}.{metric}", level, nd) for cls, _ in _CLS]
        if all(c == "-" for c in cells):
            continue
        lines.append(f"  {name:18s}" + "".join(f"{c:>{width}s}" for c in cells))
    return lines


def _tnud_class_counts(metrics: dict, cd_gate, folds: int) -> list[str]:
    """Thesis Table 4.1: samples per TNUD class, training and prediction, then a blank line."""
    train_note = " (training: mean per fold)" if folds > 1 else ""
    lines = [f"Samples per TNUD class (thesis Table 4.1), CD_gate = {cd_gate}{train_note}"]
    lines.append(f"  {'':14s}{'uniform':>12s}{'non-uniform':>13s}")
    for split_name, name in (("train", "training"), ("test", "prediction")):
        u, nu = metrics.get(f"n.{split_name}.uniform", 0), metrics.get(f"n.{split_name}.non_uniform", 0)
        lines.append(f"  {name:14s}{round(u):>12d}{round(nu):>13d}")
    lines.append("")
    return lines


def _rmse_table(
    metrics: dict, cd_gate, tnud_enabled: bool, split: str, simulated: bool, level: float, block_length: float
) -> list[str]:
    """Thesis Table 4.3: the test (or out-of-fold) RMSE of every row with its interval and the sample counts."""
    folds = int(metrics.get("split.folds_total", 1))
    where = "simulated data" if simulated else "this data"
    test = "out-of-fold" if folds > 1 else "test"
    lines = [
        f"{test.capitalize()} RMSE, g (thesis Table 4.3)"
        + (f", CD_gate = {cd_gate}" if tnud_enabled else "")
        + f"; {split}; {where}"
    ]
    lines.append(
        f"  mean [{100 * level:g}% interval: bootstrap of {block_length:g} m distance blocks, stratified by run]"
    )
    lines.extend(_rows_table(metrics, "", ROWS, "rmse", level)[1:])
    lines.append(
        f"  ({test} samples: {int(metrics.get('n.test.all', 0))}, training samples: "
        f"{round(metrics.get('n.train.all', 0))}{' per fold' if folds > 1 else ''})"
    )
    return lines


def _paired_difference(metrics: dict, primary: bool, level: float) -> list[str]:
    """The paired TNUD - no TNUD differences per class, and whether the primary comparison is among them."""
    lines = ["Paired difference, TNUD - no TNUD (negative: TNUD better), from the same predictions"]
    lines.append(f"  {'':18s}" + "".join(f"{name:>26s}" for _, name in _CLS))
    for metric, name in (("rmse", "RMSE, g"), ("nlpd", "NLPD, nats")):
        cells = [with_interval(metrics, f"diff.tnud_minus_pooled.{cls}.{metric}", level) for cls, _ in _CLS]
        lines.append(f"  {name:18s}" + "".join(f"{c:>26s}" for c in cells))
    primary_text = with_interval(metrics, "diff.tnud_minus_pooled.all.rmse", level)
    if primary:
        lines.append(
            f"  PRIMARY comparison (TNUD - no TNUD, all samples, RMSE, blocked split): {primary_text}; "
            "every other cell is exploratory"
        )
    else:
        lines.append(
            "  exploratory: the primary comparison (TNUD - no TNUD, all samples, RMSE) is made with split=blocked"
        )
    return lines


def _calibration_table(metrics: dict, level: float) -> list[str]:
    """Coverage of the 95% interval and NLPD over all samples, for every row that has them."""
    lines = ["Calibration, all samples"]
    lines.append(f"  {'':18s}{'coverage of the 95% interval':>30s}{'NLPD, nats':>26s}")
    for key, name in ROWS:
        if f"{key}.all.coverage95" in metrics:
            lines.append(
                f"  {name:18s}{with_interval(metrics, f'{key}.all.coverage95', level):>30s}"
                f"{with_interval(metrics, f'{key}.all.nlpd', level):>26s}"
            )
    return lines


def _per_frame_table(metrics: dict, level: float) -> list[str]:
    """Per-frame RMSE and NLPD of the first two rows (a frame's loss: the mean over its rows)."""
    lines = [f"Per-frame loss (a frame's loss: the mean over its rows; {int(metrics.get('n.per_frame', 0))} frames)"]
    lines.append(f"  {'':18s}{'RMSE, g':>24s}{'NLPD, nats':>24s}")
    for key, name in ROWS[:2]:
        if f"{key}.per_frame.rmse" in metrics:
            lines.append(
                f"  {name:18s}{with_interval(metrics, f'{key}.per_frame.rmse', level):>24s}"
                f"{with_interval(metrics, f'{key}.per_frame.nlpd', level):>24s}"
            )
    return lines


def _fold_interval(metrics: dict, tnud_enabled: bool, split: str, level: float) -> list[str]:
    """The Nadeau-Bengio interval of the fold RMSEs, or why runs held out in turn have none; [] otherwise."""
    folds = int(metrics.get("split.folds_total", 1))
    objective = objective_key(tnud_enabled)
    lo_name, hi_name = ci_names(level)
    if f"{objective}.folds_mean" in metrics:
        return [
            "",
            f"Mean of the {folds} fold RMSEs ({objective}), Nadeau-Bengio corrected {100 * level:g}% interval: "
            f"{metrics[f'{objective}.folds_mean']:.3f} [{metrics[f'{objective}.folds_nb_{lo_name}']:.3f}, "
            f"{metrics[f'{objective}.folds_nb_{hi_name}']:.3f}]",
        ]
    if split.startswith("split=by_run") and folds > 1:
        return [
            "",
            f"({folds} runs held out in turn: too few for an interval over runs, which needs 10; the intervals above "
            "hold these runs' conditions fixed)",
        ]
    return []


def evaluation_tables(
    metrics: dict,
    cd_gate,
    tnud_enabled: bool,
    split: str,
    primary: bool,
    simulated: bool,
    level: float = INTERVAL_DEFAULTS.level,
    block_length: float = INTERVAL_DEFAULTS.block_length,
) -> str:
    """The report of one run: thesis Tables 4.1 and 4.3 with intervals, the baselines, the truth-feature
    reference and the noise floor, skill scores, the paired TNUD - no TNUD differences (the primary one named),
    calibration and per-frame losses. Every interval: a bootstrap of distance blocks within each run."""
    folds = int(metrics.get("split.folds_total", 1))
    lines = _tnud_class_counts(metrics, cd_gate, folds) if tnud_enabled else []
    lines += _rmse_table(metrics, cd_gate, tnud_enabled, split, simulated, level, block_length)
    lines.append("")
    skill_rows = [r for r in ROWS if r[0] not in ("constant", "floor")]
    lines += _rows_table(metrics, "Skill, 1 - MSE / MSE(constant)", skill_rows, "skill", level)
    if tnud_enabled:
        lines += ["", *_paired_difference(metrics, primary, level)]
    lines += ["", *_calibration_table(metrics, level)]
    if "pooled.per_frame.rmse" in metrics:
        lines += ["", *_per_frame_table(metrics, level)]
    lines += _fold_interval(metrics, tnud_enabled, split, level)
    if metrics.get("persistence.fallbacks"):
        lines.append(
            f"persistence: {int(metrics['persistence.fallbacks'])} sample(s) had no finished window yet "
            "(predicted by the training mean)"
        )
    return "\n".join(lines)
