"""The exact GP's data-driven start (issue 16): its noise estimate, and that it costs no optimum on the
benchmark's data families (scikit-learn with 10 restarts as the oracle)."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from sklearn.gaussian_process import GaussianProcessRegressor

from tcp.gp.exact import ExactGPRegressor
from tcp.gp.optimise import _NOISE_START, _nearest_neighbour_noise


def _bench_gp():
    """benchmarks/bench_gp.py as a module (its data families and scikit-learn's kernel)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_gp.py"
    spec = importlib.util.spec_from_file_location("bench_gp", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_nearest_neighbour_noise_recovers_the_noise_of_duplicated_inputs():
    # every input twice: each row's nearest neighbour is its twin, so half the squared difference of the
    # two targets estimates the noise variance without bias (1,000 of the 1,200 rows: ~4.5 % error)
    rng = np.random.default_rng(40)
    X = np.repeat(rng.normal(size=(600, 5)), 2, axis=0)
    f = np.sin(X[:, 0]) + X[:, 1] ** 2
    for sigma2 in (0.04, 0.25):
        y = f + math.sqrt(sigma2) * rng.normal(size=len(f))
        est = _nearest_neighbour_noise(torch.as_tensor(X), torch.as_tensor(y), seed=0)
        assert est == pytest.approx(sigma2, rel=0.15)
    # no duplicates and no noise: the estimate is the function's change over the neighbour distance, small
    X = np.linspace(0, 1, 500)[:, None]
    est = _nearest_neighbour_noise(torch.as_tensor(X), torch.as_tensor(np.sin(X[:, 0])), seed=0)
    assert 0 < est < 1e-5


def test_the_start_takes_the_clipped_estimate_and_sqrt_d():
    rng = np.random.default_rng(41)
    X = rng.normal(size=(80, 9))
    reg = ExactGPRegressor()
    Xs, ys = torch.as_tensor(X), torch.as_tensor(rng.normal(size=80))  # pure noise: the estimate is ~1
    start = reg._start(Xs, ys, None, None)
    assert start["lengthscale"] == 3.0 and start["outputscale"] == 1.0 and start["noise"] == _NOISE_START[1]
    ys = torch.as_tensor(np.zeros(80))
    assert reg._start(Xs, ys, None, None)["noise"] == _NOISE_START[0]


@pytest.mark.parametrize("family", ["gp_prior", "smooth", "latent", "step"])
def test_the_fit_reaches_the_best_of_ten_sklearn_restarts_on_every_family_and_seed(family):
    bench = _bench_gp()
    for seed in range(5):
        X, y = bench.family_data(family, 100, 16, seed)
        lml = ExactGPRegressor().fit(X, y).info()["lml"]
        sk = GaussianProcessRegressor(
            bench.sklearn_kernel(), alpha=0.0, normalize_y=False, n_restarts_optimizer=10, random_state=0
        ).fit(X, y)
        assert lml >= sk.log_marginal_likelihood_value_ - 0.1, (family, seed)
