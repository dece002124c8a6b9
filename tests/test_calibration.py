"""Reliability curve: calibrated, over- and under-confident Gaussians; the plot file."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from tcp.model.calibration import plot_reliability, reliability_curve


def draw(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=n)
    std = rng.uniform(0.2, 2.0, size=n)
    return mean + std * rng.normal(size=n), mean, std


def test_calibrated_gaussian_covers_nominal_within_binomial_error():
    y, mean, std = draw()
    c = reliability_curve(y, mean, std)
    assert c["n"] == 20000 and c["levels"].shape == c["observed"].shape == (19,)
    assert np.all(np.abs(c["observed"] - c["levels"]) <= 4 * c["stderr"])


def test_mis_scaled_gaussian_is_detected():
    y, mean, std = draw(seed=1)
    levels = np.array([0.5, 0.9, 0.95])
    over = reliability_curve(y, mean, 0.5 * std, levels)["observed"]  # stds too small: under-covers
    under = reliability_curve(y, mean, 2.0 * std, levels)["observed"]
    # known answer: P(|Z| <= z_p * k) = 2 Phi(k z_p) - 1
    for k, obs in ((0.5, over), (2.0, under)):
        expected = 2 * stats.norm.cdf(k * stats.norm.ppf(0.5 + levels / 2)) - 1
        np.testing.assert_allclose(obs, expected, atol=0.015)
    assert np.all(over < levels - 0.1) and np.all(under > levels)


def test_known_answer_and_errors():
    c = reliability_curve([0.0, 3.0, -0.5], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.5])
    assert c["observed"].tolist() == [pytest.approx(2 / 3)]  # 0 and -0.5 within 0.674
    with pytest.raises(ValueError, match="std must be > 0"):
        reliability_curve([1.0], [1.0], [0.0])
    with pytest.raises(ValueError, match=r"levels must .* in \(0, 1\)"):
        reliability_curve([1.0], [1.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="non-finite"):
        reliability_curve([np.nan], [1.0], [1.0])


def test_plot_writes_a_png(tmp_path):
    y, mean, std = draw(2000)
    path = plot_reliability(
        tmp_path / "rel.png",
        {"calibrated": reliability_curve(y, mean, std), "over-confident": reliability_curve(y, mean, 0.5 * std)},
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["rel.png"]


def test_prediction_reliability_uses_the_exact_log_normal_intervals():
    from tcp.gp.predictive import predictive_distribution
    from tcp.model.calibration import prediction_reliability

    rng = np.random.default_rng(7)
    mu, var_f = rng.normal(-1.0, 0.4, 2000), rng.uniform(0.05, 0.3, 2000)
    pred = predictive_distribution(mu, var_f, 0.1, "log")
    y = np.exp(mu + np.sqrt(var_f + 0.1) * rng.standard_normal(2000))  # drawn from the predictive itself
    levels = (0.5, 0.8, 0.95)
    c = prediction_reliability(y, pred, levels)
    for level, observed in zip(levels, c["observed"]):
        lo, hi = pred.interval(level)  # the oracle: count inside the exact interval directly
        assert observed == pytest.approx(np.mean((y >= lo) & (y <= hi)), abs=1e-12)
        assert abs(observed - level) < 4 * np.sqrt(level * (1 - level) / y.size)  # calibrated by construction
    gaussian = prediction_reliability(y, dataclasses.replace(pred, transform="none"), levels)
    assert not np.allclose(gaussian["observed"], c["observed"])  # mean -+ z std_y is not the same interval
