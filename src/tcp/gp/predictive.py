"""What every GP regressor shares on its way in and out: input checks, the target transform and the
predictive distribution.

:func:`_check_X` / :func:`_check_y` refuse non-finite or mis-shaped training and test arrays;
:func:`transform_target` gives the target a GP is fitted on (``y`` or ``log y``, :data:`TARGET_TRANSFORMS`);
:func:`predictive_distribution` turns a Gaussian posterior of that target into a :class:`Prediction` of
*y* (mean, stds, 5 %/95 % quantiles; log-normal under ``"log"``). numpy only: importing this module
imports neither torch nor GPyTorch.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

_PREDICT_CHUNK = 2048  # test rows per GPyTorch call: bounds the (m, n) test-train covariance in memory


@dataclass(frozen=True)
class Prediction:
    """Predictive distribution per test point, each field ``(m,)`` float64 in target units.

    ``mean`` and ``std_y`` are the mean and std of a new observation *y*; ``std_f`` is the std of the
    latent function. ``q05`` / ``q95`` (optional, ``None`` where a regressor does not provide them) are
    the 5 % and 95 % quantiles of *y*: ``mean -+ z std_y`` for a Gaussian predictive, the exact
    log-normal quantiles under ``target_transform="log"``.

    Under a target transform ``z = T(y)`` (``transform="log"``: ``z = log y``) the predictive of ``z`` is
    Gaussian, ``N(z_mean, z_std^2)``; ``z_mean`` / ``z_std`` carry it so that intervals and densities are
    exact (:meth:`interval`, :func:`tcp.model.metrics.regression_metrics`), not Gaussian approximations from
    ``mean`` and ``std_y``. For ``transform="none"`` they are ``None`` (``z`` is ``y``).
    """

    mean: np.ndarray
    std_f: np.ndarray
    std_y: np.ndarray
    q05: np.ndarray | None = None
    q95: np.ndarray | None = None
    transform: str = "none"
    z_mean: np.ndarray | None = None
    z_std: np.ndarray | None = None

    def interval(self, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
        """The central ``level`` predictive interval of *y*: exact under the target transform."""
        from scipy.stats import norm  # deferred: scipy is heavy to import

        z = float(norm.ppf(0.5 + level / 2))
        if self.transform == "log" and self.z_mean is not None and self.z_std is not None:  # set together
            return np.exp(self.z_mean - z * self.z_std), np.exp(self.z_mean + z * self.z_std)
        return self.mean - z * self.std_y, self.mean + z * self.std_y


TARGET_TRANSFORMS = ("none", "log")
_Z95 = NormalDist().inv_cdf(0.95)  # 1.6448536...: the 5 % / 95 % quantiles are mu -+ _Z95 sigma


def transform_target(y: np.ndarray, transform: str) -> np.ndarray:
    """The target the GP is fitted on: ``y`` itself, or ``log(y)`` for ``transform="log"``.

    Raises ``ValueError`` for an unknown transform, or for ``log`` with any ``y <= 0`` (saying how many).
    """
    if transform == "none":
        return y
    if transform == "log":
        bad = ~(y > 0)
        if bad.any():
            rows = np.nonzero(bad)[0]
            raise ValueError(
                f"target_transform='log' needs y > 0, got {int(bad.sum())} of {y.size} value(s) <= 0 (first at index "
                f"{', '.join(map(str, rows[:5]))}{' ...' if rows.size > 5 else ''}, value {y[rows[0]]!r}); "
                f"use target_transform='none' or shift the target"
            )
        return np.log(y)
    raise ValueError(f"target_transform {transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")


def predictive_distribution(mu, var_f, noise, transform: str = "none") -> Prediction:
    """Predictive mean, stds and 5 %/95 % quantiles of *y* from a Gaussian posterior of the fitted target.

    Parameters
    ----------
    mu, var_f : (m,) ndarray of float64
        Posterior mean and variance of the latent function, in the units of the fitted target
        (``y``, or ``log y`` under ``transform="log"``).
    noise : float
        Noise variance in the same units.
    transform : {"none", "log"}

    Returns
    -------
    Prediction
        ``"none"``: ``mean = mu``, ``std_f = sqrt(var_f)``, ``std_y = sqrt(var_f + noise)``, quantiles
        ``mu -+ 1.645 std_y``. ``"log"``: with ``s^2 = var_f + noise``, *y* is log-normal:
        ``mean = exp(mu + s^2 / 2)``, ``std_y = sqrt((exp(s^2) - 1) exp(2 mu + s^2))``, quantiles
        ``exp(mu -+ 1.645 s)``; ``std_f`` is the same log-normal std with ``var_f`` (that of ``exp(f)``).
    """
    var_f = np.maximum(np.asarray(var_f, dtype=np.float64), 0.0)
    mu = np.asarray(mu, dtype=np.float64)
    var_y = var_f + float(noise)
    if transform == "none":
        std_y = np.sqrt(var_y)
        return Prediction(mean=mu, std_f=np.sqrt(var_f), std_y=std_y, q05=mu - _Z95 * std_y, q95=mu + _Z95 * std_y)
    if transform == "log":
        s_y = np.sqrt(var_y)
        return Prediction(
            transform="log",
            z_mean=mu,
            z_std=s_y,
            mean=np.exp(mu + var_y / 2),
            std_f=np.sqrt(np.expm1(var_f) * np.exp(2 * mu + var_f)),
            std_y=np.sqrt(np.expm1(var_y) * np.exp(2 * mu + var_y)),
            q05=np.exp(mu - _Z95 * s_y),
            q95=np.exp(mu + _Z95 * s_y),
        )
    raise ValueError(f"target_transform {transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")


def _check_X(X, name="X"):
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (n_samples, n_features) of float, got shape {X.shape}")
    bad = ~np.isfinite(X)
    if bad.any():
        rows, cols = np.nonzero(bad)
        where = ", ".join(f"({r}, {c})" for r, c in zip(rows[:5], cols[:5]))
        more = " ..." if rows.size > 5 else ""
        raise ValueError(
            f"{name} holds {int(bad.sum())} non-finite value(s) (NaN or inf) in {np.unique(rows).size} row(s); "
            f"first at (row, column) {where}{more}; expected finite features"
        )
    return X


def _check_y(y, n):
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 2 and y.shape[1] == 1:
        y = y[:, 0]
    if y.ndim != 1 or y.shape[0] != n:
        raise ValueError(f"y must have shape ({n},) to match X's {n} rows, got shape {y.shape}")
    bad = ~np.isfinite(y)
    if bad.any():
        rows = np.nonzero(bad)[0]
        raise ValueError(
            f"y holds {int(bad.sum())} non-finite value(s) (NaN or inf); first at index "
            f"{', '.join(map(str, rows[:5]))}{' ...' if rows.size > 5 else ''}; expected finite targets"
        )
    return y


def _check_speed(X: np.ndarray, speed_input: bool) -> np.ndarray:
    """``X``, checked where ``speed_input``: its last column is the window speed in m/s
    (:class:`tcp.gp.kernels.SpeedProductKernel`), which must be > 0, after at least one texture column.

    Raises ``ValueError`` naming the column, how many speeds are not > 0 and the first row."""
    if not speed_input:
        return X
    if X.shape[1] < 2:
        raise ValueError(
            f"speed_input=True needs the texture features and the speed as the last column, got {X.shape[1]} column(s)"
        )
    v = X[:, -1]
    bad = ~(v > 0)
    if bad.any():
        rows = np.nonzero(bad)[0]
        raise ValueError(
            f"speed_input=True: the last column (window speed, m/s) must be > 0, got {int(bad.sum())} "
            f"value(s) <= 0 (first at row {rows[0]}, value {v[rows[0]]!r})"
        )
    return X


SPEED_SD_MIN = 0.01
"""Training window speeds whose standard deviation is below this (m/s) are one speed to a speed-aware GP
(:func:`_feature_scale`, :func:`one_speed`): every training row's standardised speed is 0 and the speed
column is scaled by this. Such a spread is one commanded speed seen through odometry noise (on the default
data, driven at 0.2 m/s, the window speeds spread 0.1993-0.2001 m/s, sd 0.0003): standardised by its own
sd, that noise became a full-scale feature, which the fit used (a speed length scale of 0.004 m/s and, on
the non-uniform class, a slope of 79 g per m/s), and 0.4 m/s was then predicted some 16 g rougher."""


def one_speed(X: np.ndarray, speed_input: bool) -> bool:
    """Whether a speed-aware GP takes training inputs ``X`` (the speed the last column) as one speed: their
    sd is below :data:`SPEED_SD_MIN`."""
    return bool(speed_input) and X.shape[0] > 0 and float(X[:, -1].std()) < SPEED_SD_MIN


def _standardised_training_X(X: np.ndarray, x_mean: np.ndarray, x_std: np.ndarray, speed_input: bool) -> np.ndarray:
    """Training inputs ``X`` standardised by ``x_mean`` and ``x_std`` (:func:`_feature_scale`), with the speed
    column 0 on every row where the training speeds are one speed (:func:`one_speed`: odometry noise about one
    commanded speed is no speed feature). Test inputs are standardised plainly."""
    Xs = (X - x_mean) / x_std
    if one_speed(X, speed_input):
        Xs[:, -1] = 0.0
    return Xs


def _feature_scale(X: np.ndarray, speed_input: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and standard deviation of training inputs ``X`` (n, d) for standardising them, with
    the standard deviation of a constant column taken as 1 (it then standardises to 0 and has no effect).

    Constant up to rounding counts: a column whose values are all one number can have a std of about
    1e-16 times its mean (summation rounding), and dividing by that would turn the rounding into a
    full-scale feature; a std below ``1e-12 * max(1, |mean|)`` is taken as 1. With ``speed_input`` the last
    column (the window speed, m/s) is scaled by at least :data:`SPEED_SD_MIN` instead."""
    mean = X.mean(axis=0)
    std = X.std(axis=0)
    scale = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    if speed_input:
        scale[-1] = max(float(std[-1]), SPEED_SD_MIN)
    return mean, scale
