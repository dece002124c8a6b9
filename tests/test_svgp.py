"""Sparse variational GP: tiny fits -- accuracy against the exact GP, contract, state, determinism."""

import numpy as np
import pytest

from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import Matern32Kernel
from tcp.gp.svgp import SvgpConfig, SvgpRegressor


def make_data(n, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2))
    y = 1.5 + np.sin(2 * X[:, 0]) + 0.5 * X[:, 1] + 0.1 * rng.normal(size=n)
    return X, y


@pytest.fixture(scope="module")
def data():
    X, y = make_data(400, seed=1)
    return X[:300], y[:300], X[300:], y[300:]


@pytest.fixture(scope="module")
def fitted(data):
    X, y, _, _ = data
    return SvgpRegressor(num_inducing=32, batch_size=100, epochs=60, lr=0.05, ngd_lr=0.5, seed=3).fit(X, y)


def test_close_to_exact_gp(fitted, data):
    X, y, Xt, yt = data
    p = fitted.predict(Xt)
    e = ExactGPRegressor(max_iter=50).fit(X, y).predict(Xt)
    rmse_s, rmse_e = np.sqrt(np.mean((p.mean - yt) ** 2)), np.sqrt(np.mean((e.mean - yt) ** 2))
    assert rmse_s < 1.4 * rmse_e  # 32 inducing points, 180 steps: close to, not at, the exact GP
    assert p.mean.shape == p.std_y.shape == p.std_f.shape == p.q05.shape == (100,)
    assert np.all(p.std_y > p.std_f) and np.all(p.std_f > 0)
    np.testing.assert_allclose(p.q95 - p.mean, 1.6448536269514722 * p.std_y, rtol=1e-12)
    info = fitted.info()
    assert info["num_inducing"] == 32 and info["steps"] == 60 * 3 and np.isfinite(info["elbo_per_sample"])


def test_state_round_trip_and_determinism(fitted, data):
    X, y, Xt, _ = data
    state = fitted.get_state()
    assert "X_train" not in state  # the variational posterior needs no training data
    again = SvgpRegressor.from_state(state)
    np.testing.assert_array_equal(again.predict(Xt).mean, fitted.predict(Xt).mean)
    np.testing.assert_array_equal(again.predict(Xt).std_y, fitted.predict(Xt).std_y)
    a, b = (SvgpRegressor(num_inducing=16, batch_size=100, epochs=3, seed=4).fit(X, y) for _ in range(2))
    np.testing.assert_array_equal(a.predict(Xt).mean, b.predict(Xt).mean)


def test_config_builds_and_errors():
    cfg = SvgpConfig()
    assert cfg._target_ == "tcp.gp.svgp.SvgpRegressor"
    reg = SvgpRegressor(kernel=Matern32Kernel(), num_inducing=8, batch_size=16, epochs=2)
    X, y = make_data(40)
    assert reg.fit(X, y).info()["kernel"] == "matern32"
    with pytest.raises(ValueError, match="num_inducing must be >= 1"):
        SvgpRegressor(num_inducing=0)
    with pytest.raises(ValueError, match="constant"):
        SvgpRegressor(epochs=1).fit(X, np.ones(40))
    with pytest.raises(ValueError, match="non-finite"):
        SvgpRegressor(epochs=1).fit(np.full((40, 2), np.nan), y)
    with pytest.raises(RuntimeError, match="not fitted"):
        SvgpRegressor().predict(X)
