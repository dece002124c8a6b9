"""The comparison's figures: RMSE against CD_gate (thesis Fig. 4.4), the predictions of the run picked on
validation (Fig. 4.5/4.6) and each descriptor's texture PCA (Fig. 4.3, copied from the picked run)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

from tcp.core.io import atomic_path, safe_name
from tcp.model.evaluation import ci_names
from tcp.reporting import report
from tcp.reporting.compare.runs import Predictions, RunRow, _download, _level, groups
from tcp.reporting.compare.selection import build_selections, picked_run
from tcp.reporting.compare.tables import _gate


def plot_rmse_vs_gate(rows: list[RunRow], path) -> Path:
    """Thesis Fig. 4.4: test RMSE against CD_gate, with and without TNUD, one pair of lines per group; error
    bars where the runs logged intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    g = groups(rows)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    any_bars = False
    for (d, k), rs in g.items():
        rs = [r for r in rs if r.cd_gate is not None]
        if not rs:
            continue
        rs.sort(key=lambda r: r.cd_gate if r.cd_gate is not None else -math.inf)  # all set: filtered above
        x = np.array([r.cd_gate for r in rs])
        lo_name, hi_name = ci_names(_level(rs))
        tag = f" ({d}/{k})" if len(g) > 1 else ""
        color = None
        for key, style, name, alpha in (
            ("tnud.all.rmse", "o-", "TNUD", 1.0),
            ("pooled.all.rmse", "s--", "no TNUD", 0.7),
        ):
            v = np.array([r.m(key) for r in rs])
            lo = np.array([r.m(f"{key}.{lo_name}") for r in rs])
            hi = np.array([r.m(f"{key}.{hi_name}") for r in rs])
            yerr = np.vstack([v - lo, hi - v]) if np.isfinite(lo).all() and np.isfinite(hi).all() else None
            any_bars = any_bars or yerr is not None
            shift = 0.0 if yerr is None or key == "tnud.all.rmse" else 0.004  # keep the two error bars apart
            bars = ax.errorbar(
                x + shift, v, yerr=yerr, fmt=style, color=color, alpha=alpha, capsize=3, label=name + tag
            )
            color = bars.lines[0].get_color()
    ax.set_xlabel("CD_gate")
    ax.set_ylabel("test RMSE, g")
    ax.set_title(
        "RMSE against CD_gate (thesis Fig. 4.4)"
        + ("\nbars: intervals of each RMSE; a gap is judged by the paired difference" if any_bars else ""),
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)

    return report.save_figure(fig, path)


def plot_picked_predictions(predictions: Predictions, picked: RunRow, path) -> Path | None:
    """Thesis Fig. 4.5/4.6 for the picked run, from its ``predictions.csv`` artifact (its first repeat's rows);
    None if it has none."""
    import numpy as np

    df = predictions[picked.run_id]
    if df is None:
        return None
    if "repeat" in df.columns:
        df = df[df["repeat"] == df["repeat"].min()]
    label = df["non_uniform"].astype(str).str.lower().isin(("true", "1", "1.0")).to_numpy()
    title = (
        f"picked on validation: {picked.name}: {picked.descriptor}/{picked.kernel}, CD_gate={_gate(picked.cd_gate)}"
        + ("" if picked.tnud_enabled else " (pooled GP)")
    )
    return report.plot_predictions(
        df["y"].to_numpy(float),
        df["mean"].to_numpy(float),
        df["std_y"].to_numpy(float),
        np.asarray(label),
        path,
        title=title,
    )


def fetch_texture_pca(client, rows: list[RunRow], out: Path, selections: dict | None = None) -> list[Path]:
    """Thesis Fig. 4.3 per descriptor: the ``texture_pca.png`` artifact of the run picked on validation for
    each descriptor (the lone run of a descriptor with one), copied into ``out`` as
    ``texture_pca_<descriptor>.png``; descriptors without a pick, and runs without the artifact, are passed over."""
    import shutil

    selections = selections if selections is not None else build_selections(rows, {})
    written = []
    for d in sorted({r.descriptor for r in rows}):
        picked = picked_run(selections.get(("descriptor", d)))
        if picked is None:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            local = _download(client, picked.run_id, "texture_pca.png", tmp)
            if local is None:
                continue
            target = out / f"texture_pca_{safe_name(d or 'descriptor')}.png"  # the tag is the server's: sanitised
            with atomic_path(target) as t:
                shutil.copyfile(local, t)
            written.append(target)
    return written
