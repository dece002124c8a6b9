"""Metrics against hand-computed values."""

import math

import numpy as np
import pytest
from scipy import stats

from tcp.model.metrics import (
    abs_error_quantile,
    coverage,
    mae,
    max_abs_error,
    nlpd,
    regression_metrics,
    rmse,
    spearman,
)


def test_point_metrics_known_answers():
    y = np.array([0.0, 0.0])
    mu = np.array([3.0, -4.0])
    assert rmse(y, mu) == pytest.approx(math.sqrt(12.5))
    assert mae(y, mu) == pytest.approx(3.5)
    assert max_abs_error(y, mu) == 4.0
    err = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert abs_error_quantile(np.zeros(5), -err, 0.95) == pytest.approx(4.8)  # 1 + 0.95 * 4
    assert abs_error_quantile(np.zeros(5), err, 0.5) == pytest.approx(3.0)


def test_nlpd_matches_scipy():
    rng = np.random.default_rng(0)
    y, mu, s = rng.normal(size=20), rng.normal(size=20), rng.uniform(0.1, 2, size=20)
    assert nlpd(y, mu, s) == pytest.approx(-np.mean(stats.norm.logpdf(y, mu, s)), rel=1e-12)
    assert nlpd([1.0], [1.0], [1.0]) == pytest.approx(0.5 * math.log(2 * math.pi))


def test_coverage_constructed_case():
    z = stats.norm.ppf(0.975)  # 1.95996...
    y = np.array([0.0, 1.95, 1.97, -2.5, -1.0, 2 * z - 1e-9])
    mu = np.zeros(6)
    s = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 2.0])
    assert coverage(y, mu, s) == pytest.approx(4 / 6)  # 0, 1.95, -1.0 and the last (inside at 2 sigma = 2)
    assert coverage(y, mu, s, level=0.5) == pytest.approx(1 / 6)  # only 0 lies within 0.674 sigma


def test_spearman():
    assert spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)  # 1 - 6 * 2 / (4 * 15)
    assert spearman([1, 2, 3], [30, 20, 10]) == pytest.approx(-1.0)
    assert math.isnan(spearman([1.0], [2.0]))
    assert math.isnan(spearman([1.0, 2.0, 3.0], [5.0, 5.0, 5.0]))


def test_regression_metrics_all_and_empty():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    mu = np.array([1.5, 2.0, 2.0, 4.5])
    s = np.full(4, 0.5)
    m = regression_metrics(y, mu, s)
    assert set(m) == {"n", "rmse", "mae", "abs_err_q95", "max_abs_err", "nlpd", "coverage95", "spearman"}
    assert m["n"] == 4
    assert m["rmse"] == pytest.approx(math.sqrt((0.25 + 0 + 1 + 0.25) / 4))
    assert m["mae"] == pytest.approx(0.5)
    assert m["max_abs_err"] == 1.0
    assert m["coverage95"] == pytest.approx(0.75)  # |1| > 1.96 * 0.5
    empty = regression_metrics([], [], [])
    assert empty["n"] == 0
    assert all(math.isnan(v) for k, v in empty.items() if k != "n")


def test_bad_input():
    with pytest.raises(ValueError, match="same length"):
        rmse([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match=">= 0"):
        nlpd([1.0], [1.0], [-1.0])
    with pytest.raises(ValueError, match="mean holds 1 non-finite"):
        mae([1.0, 2.0], [np.nan, 1.0])
    with pytest.raises(ValueError, match="1-D"):
        rmse(np.zeros((2, 2)), np.zeros((2, 2)))


# -- log-normal predictive (target_transform=log): exact NLPD and coverage -------------------------------
def test_log_normal_metrics_match_scipy_lognorm():
    from scipy.stats import lognorm

    from tcp.gp.predictive import predictive_distribution
    from tcp.model.metrics import regression_metrics

    rng = np.random.default_rng(3)
    mu = rng.normal(-1.0, 0.5, 400)
    var_f = rng.uniform(0.01, 0.2, 400)
    pred = predictive_distribution(mu, var_f, 0.05, "log")
    y = np.exp(mu + np.sqrt(var_f + 0.05) * rng.standard_normal(400) * 1.3)  # a little wider than predicted
    m = regression_metrics(y, pred.mean, pred.std_y, pred.transform, pred.z_mean, pred.z_std)
    dist = lognorm(s=np.sqrt(var_f + 0.05), scale=np.exp(mu))
    assert m["nlpd"] == pytest.approx(-np.mean(dist.logpdf(y)), rel=1e-12)
    lo, hi = dist.ppf(0.025), dist.ppf(0.975)
    assert m["coverage95"] == pytest.approx(np.mean((y >= lo) & (y <= hi)))
    plo, phi = pred.interval(0.95)
    np.testing.assert_allclose(plo, lo, rtol=1e-12)
    np.testing.assert_allclose(phi, hi, rtol=1e-12)
    # the Gaussian approximation from mean and std_y gives a different (wrong) answer on skewed predictions
    g = regression_metrics(y, pred.mean, pred.std_y)
    assert g["nlpd"] != pytest.approx(m["nlpd"], rel=1e-3)
    with pytest.raises(ValueError, match="y must be > 0"):
        regression_metrics(-y, pred.mean, pred.std_y, "log", pred.z_mean, pred.z_std)
