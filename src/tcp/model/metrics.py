"""Regression metrics of predicted traversability cost against the measured target (SPEC §8).

Pure functions of numpy arrays: ``y_true`` (n,), the predictive ``mean`` (n,) and, where the metric is
probabilistic, the predictive standard deviation ``std`` (n,) of *y* (with the noise, ``std_y``). Empty
input gives NaN (and ``n = 0`` in :func:`regression_metrics`), never an exception, so a class with no
test samples still produces a row of a table.

References
----------
Thesis §4.1 eq. 4.1 (RMSE); Rasmussen & Williams (2006) §2.5 (negative log predictive density).
"""

from __future__ import annotations

import warnings

import numpy as np


def _as_arrays(**arrays):
    out = [np.asarray(a, dtype=np.float64) for a in arrays.values()]
    names = list(arrays)
    for name, a in zip(names, out):
        if a.ndim != 1:
            raise ValueError(f"{name} must be 1-D (n,), got shape {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            raise ValueError(f"{name} holds {int(bad.sum())} non-finite value(s); first at index {int(np.argmax(bad))}")
    shapes = {name: a.shape[0] for name, a in zip(names, out)}
    if len(set(shapes.values())) > 1:
        raise ValueError(f"arrays must have the same length, got {shapes}")
    return out


def _check_std(std):
    if (std < 0).any():
        raise ValueError(f"std must be >= 0, got {int((std < 0).sum())} negative value(s)")


def rmse(y_true, mean) -> float:
    """Root mean squared error, ``sqrt(mean((y - mu)^2))`` (thesis eq. 4.1).

    Parameters
    ----------
    y_true, mean : (n,) array_like of float

    Returns
    -------
    float
        NaN when n = 0.

    Examples
    --------
    >>> rmse([0.0, 0.0], [3.0, -4.0])  # sqrt((9 + 16) / 2)
    3.5355339059327378
    """
    y, mu = _as_arrays(y_true=y_true, mean=mean)
    return float(np.sqrt(np.mean((y - mu) ** 2))) if y.size else float("nan")


def mae(y_true, mean) -> float:
    """Mean absolute error, ``mean(|y - mu|)``; NaN when n = 0."""
    y, mu = _as_arrays(y_true=y_true, mean=mean)
    return float(np.mean(np.abs(y - mu))) if y.size else float("nan")


def abs_error_quantile(y_true, mean, q: float = 0.95) -> float:
    """The ``q`` quantile of ``|y - mu|`` (linear interpolation, ``numpy.quantile``); NaN when n = 0."""
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q must lie in [0, 1], got {q}")
    y, mu = _as_arrays(y_true=y_true, mean=mean)
    return float(np.quantile(np.abs(y - mu), q)) if y.size else float("nan")


def max_abs_error(y_true, mean) -> float:
    """``max |y - mu|``; NaN when n = 0."""
    y, mu = _as_arrays(y_true=y_true, mean=mean)
    return float(np.max(np.abs(y - mu))) if y.size else float("nan")


def nlpd(y_true, mean, std) -> float:
    """Mean negative log predictive density under ``N(mu, std^2)``, nats per sample.

    ``mean(0.5 log(2 pi std^2) + (y - mu)^2 / (2 std^2))``. Pass the std of *y* (with the noise).
    A zero std gives ``inf`` (or NaN where also ``y == mu``); NaN when n = 0.
    """
    y, mu, s = _as_arrays(y_true=y_true, mean=mean, std=std)
    _check_std(s)
    if not y.size:
        return float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.mean(0.5 * np.log(2 * np.pi * s**2) + 0.5 * ((y - mu) / s) ** 2))


def coverage(y_true, mean, std, level: float = 0.95) -> float:
    """Fraction of ``y`` inside the central ``level`` interval ``mu +- z std``, ``z = Phi^-1((1 + level) / 2)``.

    The interval is closed. Pass the std of *y* (with the noise). NaN when n = 0.
    """
    from scipy import stats  # deferred: scipy.stats takes ~0.5 s to import, and tcp predict loads this module

    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    y, mu, s = _as_arrays(y_true=y_true, mean=mean, std=std)
    _check_std(s)
    if not y.size:
        return float("nan")
    z = stats.norm.ppf(0.5 + level / 2)
    return float(np.mean(np.abs(y - mu) <= z * s))


def spearman(y_true, mean) -> float:
    """Spearman rank correlation of prediction and truth (``scipy.stats.spearmanr``).

    NaN when n < 2 or either input is constant (the correlation is undefined).
    """
    from scipy import stats  # deferred: scipy.stats takes ~0.5 s to import, and tcp predict loads this module

    y, mu = _as_arrays(y_true=y_true, mean=mean)
    if y.size < 2 or np.all(y == y[0]) or np.all(mu == mu[0]):
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(stats.spearmanr(y, mu).statistic)


def log_observations(y) -> np.ndarray:
    """``log y`` for a log-normal predictive; ``y <= 0`` has no density there and is an error."""
    y = np.asarray(y, dtype=np.float64)
    if (y <= 0).any():
        raise ValueError(f"log-normal predictive: y must be > 0, got {int((y <= 0).sum())} value(s) <= 0")
    return np.log(y)


def regression_metrics(y_true, mean, std, transform: str = "none", z_mean=None, z_std=None) -> dict[str, float]:
    """All the metrics of SPEC §8 for one set of predictions.

    Parameters
    ----------
    y_true, mean, std : (n,) array_like of float
        Truth, predictive mean and predictive std of y (``Prediction.std_y``).
    transform, z_mean, z_std : optional
        A predictive that is Gaussian in ``z = log y`` (``transform="log"``, the regressor's
        ``Prediction.z_mean`` / ``z_std``): NLPD is then the log-normal density's (the Gaussian NLPD of
        ``log y`` plus the Jacobian term ``mean(log y)``) and coverage counts ``y`` inside the exact
        log-normal interval. RMSE and the other point metrics always use ``mean``.

    Returns
    -------
    dict
        ``n`` (int), ``rmse``, ``mae``, ``abs_err_q95``, ``max_abs_err``, ``nlpd``, ``coverage95``,
        ``spearman`` (floats; NaN when n = 0).
    """
    y, mu, s = _as_arrays(y_true=y_true, mean=mean, std=std)
    if transform == "log" and z_mean is not None:
        _, zm, zs = _as_arrays(y_true=y, z_mean=z_mean, z_std=z_std)
        ly = log_observations(y)
        density = nlpd(ly, zm, zs) + float(ly.mean()) if y.size else float("nan")
        cover = coverage(ly, zm, zs, 0.95)
    elif transform in ("none", "log"):
        density, cover = nlpd(y, mu, s), coverage(y, mu, s, 0.95)
    else:
        raise ValueError(f"transform must be 'none' or 'log', got {transform!r}")
    return {
        "n": int(y.size),
        "rmse": rmse(y, mu),
        "mae": mae(y, mu),
        "abs_err_q95": abs_error_quantile(y, mu, 0.95),
        "max_abs_err": max_abs_error(y, mu),
        "nlpd": density,
        "coverage95": cover,
        "spearman": spearman(y, mu),
    }


def pointwise_losses(y_true, mean, std, transform: str = "none", z_mean=None, z_std=None) -> dict[str, np.ndarray]:
    """Per-sample losses whose means are :func:`regression_metrics`'s: ``sq_err`` ((y - mu)^2), ``nlpd`` (the
    negative log predictive density, log-normal under ``transform="log"``) and ``covered95`` (1.0 where y lies
    in the central 95 % interval). For interval estimates over resampled blocks (:mod:`tcp.model.intervals`).

    Returns
    -------
    dict of (n,) float64 arrays
    """
    from scipy import stats  # deferred: scipy.stats takes ~0.5 s to import, and tcp predict loads this module

    y, mu, s = _as_arrays(y_true=y_true, mean=mean, std=std)
    _check_std(s)
    z = stats.norm.ppf(0.975)
    with np.errstate(divide="ignore", invalid="ignore"):
        if transform == "log" and z_mean is not None:
            _, zm, zs = _as_arrays(y_true=y, z_mean=z_mean, z_std=z_std)
            ly = log_observations(y)
            density = 0.5 * np.log(2 * np.pi * zs**2) + 0.5 * ((ly - zm) / zs) ** 2 + ly
            covered = np.abs(ly - zm) <= z * zs
        elif transform in ("none", "log"):
            density = 0.5 * np.log(2 * np.pi * s**2) + 0.5 * ((y - mu) / s) ** 2
            covered = np.abs(y - mu) <= z * s
        else:
            raise ValueError(f"transform must be 'none' or 'log', got {transform!r}")
    return {"sq_err": (y - mu) ** 2, "nlpd": density, "covered95": covered.astype(np.float64)}
