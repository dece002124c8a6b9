"""Calibration of predictive uncertainty: reliability curves and their plot (SPEC §8, issue 5).

A predictive ``N(mean, std^2)`` is calibrated when, for every nominal level ``p``, a fraction ``p`` of
the observations falls inside the central ``p`` interval ``mean -+ z_p std``, ``z_p = Phi^-1((1 + p) / 2)``.
:func:`reliability_curve` returns the observed fraction per level (with its binomial standard error);
:func:`plot_reliability` draws observed against nominal (the diagonal is perfect calibration).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from scipy import stats

from tcp.model.metrics import log_observations

DEFAULT_LEVELS = tuple(np.round(np.arange(0.05, 1.0, 0.05), 2))


def reliability_curve(y, mean, std, levels=DEFAULT_LEVELS):
    """Observed coverage of the central Gaussian predictive intervals, one per nominal level.

    Parameters
    ----------
    y, mean, std : (n,) array_like of float
        Observations, predictive means and predictive stds of *y* (``Prediction.std_y``); ``std > 0``.
    levels : (k,) array_like of float
        Nominal levels, each in (0, 1).

    Returns
    -------
    dict
        ``levels`` (k,), ``observed`` (k,) fraction of ``y`` inside ``mean -+ z std`` (closed interval),
        ``stderr`` (k,) binomial standard error ``sqrt(p (1 - p) / n)`` at the nominal level, ``n``.

    Examples
    --------
    >>> reliability_curve([0.0, 3.0], [0.0, 0.0], [1.0, 1.0], [0.5])["observed"]
    array([0.5])
    """
    y, mean, std = (np.asarray(a, dtype=np.float64) for a in (y, mean, std))
    levels = np.atleast_1d(np.asarray(levels, dtype=np.float64))
    if not (y.ndim == mean.ndim == std.ndim == 1) or not (y.shape == mean.shape == std.shape):
        raise ValueError(f"y, mean and std must be 1-D of one length, got shapes {y.shape}, {mean.shape}, {std.shape}")
    for name, a in (("y", y), ("mean", mean), ("std", std)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} holds {int((~np.isfinite(a)).sum())} non-finite value(s)")
    if (std <= 0).any():
        raise ValueError(f"std must be > 0, got {int((std <= 0).sum())} value(s) <= 0")
    if levels.ndim != 1 or not np.all((levels > 0) & (levels < 1)):
        raise ValueError(f"levels must be a 1-D array of values in (0, 1), got {levels}")
    if y.size == 0:
        raise ValueError("reliability_curve needs at least one observation, got 0")
    z = stats.norm.ppf(0.5 + levels / 2)  # (k,)
    dev = np.abs(y - mean) / std  # (n,)
    observed = (dev[None, :] <= z[:, None]).mean(axis=1)
    return {"levels": levels, "observed": observed, "stderr": np.sqrt(levels * (1 - levels) / y.size), "n": int(y.size)}


def prediction_reliability(y, pred, levels=DEFAULT_LEVELS):
    """:func:`reliability_curve` of a :class:`~tcp.stages.regressor.Prediction`, with its exact intervals:
    under ``target_transform=log`` the predictive is Gaussian in ``log y`` (``pred.z_mean``, ``pred.z_std``),
    and ``y`` lies in the log-normal interval exactly when ``log y`` lies in the Gaussian one."""
    if pred.transform == "log" and pred.z_mean is not None:
        return reliability_curve(log_observations(y), pred.z_mean, pred.z_std, levels)
    return reliability_curve(y, pred.mean, pred.std_y, levels)


def plot_reliability(path, curves, title="Reliability of the predictive intervals"):
    """Write a reliability plot (observed vs nominal coverage, 2-sigma binomial band) as a PNG.

    Parameters
    ----------
    path : str or Path
        Output ``.png``; written to a temporary file first, then renamed.
    curves : dict or mapping of str -> dict
        One :func:`reliability_curve` result, or label -> result for several.
    title : str

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "observed" in curves:
        curves = {"model": curves}
    path = Path(path)
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=120)
    try:
        ax.plot([0, 1], [0, 1], color="0.5", lw=1, ls="--", label="perfect")
        for label, c in curves.items():
            lv, obs = np.asarray(c["levels"]), np.asarray(c["observed"])
            ax.plot(lv, obs, marker="o", ms=3, label=f"{label} (n={c['n']})")
            ax.fill_between(lv, lv - 2 * np.asarray(c["stderr"]), lv + 2 * np.asarray(c["stderr"]), color="0.85", lw=0)
        ax.set(
            xlim=(0, 1), ylim=(0, 1), xlabel="nominal central-interval level", ylabel="observed coverage", title=title
        )
        ax.legend(loc="upper left", fontsize=8)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
        os.close(fd)
        try:
            fig.savefig(tmp, format="png")
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    finally:
        plt.close(fig)
    return path
