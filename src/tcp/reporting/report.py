"""Tables and figures that mirror the thesis (Tables 4.1, 4.3; Fig. 4.5/4.6). Matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tcp.io import atomic_path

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
    lines.append(f"  (test samples: {int(metrics.get('n.test.all', 0))}, training samples: {int(metrics.get('n.train.all', 0))})")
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
        lines.append(f"warning: the {name} GP's hyperparameter fit did not converge: {message} (projected gradient "
                     f"{pg} > pgtol {tol}, {iterations} iterations); raise regressor.max_iter or check the features")
    return lines


def tnud_detection_table(rows: list[dict]) -> str:
    lines = ["TNUD against the simulator's ground truth (artifact inside the ROI), all samples",
             f"  {'CD_gate':>8s}{'non-uniform':>13s}{'precision':>11s}{'recall':>9s}"]
    for r in rows:
        lines.append(f"  {r['cd_gate']:>8.2f}{r['non_uniform_fraction']:>13.3f}{_fmt(r['precision'], 3):>11s}{_fmt(r['recall'], 3):>9s}")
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
        ax.scatter(scores[m, 0], scores[m, 1] if scores.shape[1] > 1 else np.zeros(m.sum()), s=6, alpha=0.6,
                   label=f"{g} ({int(m.sum())})")
    ax.set_xlabel(f"PC 1 ({explained[0]:.0%} of the variance)")
    if explained.size > 1:
        ax.set_ylabel(f"PC 2 ({explained[1]:.0%} of the variance)")
    ax.legend(fontsize=8, markerscale=2, loc="best")
    ax.set_title(title or f"PCA of the {feature_label}")
    return save_figure(fig, path)
