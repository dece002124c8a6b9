"""Honest fits (issue 12 defect 7): the exact GP records L-BFGS-B's status, message and projected gradient."""

import math

import numpy as np
import pytest

from tcp.stages.regressor import ExactGPRegressor, RbfKernel


def make_data(n=40, d=2, seed=3):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = 1.0 + np.sin(2.0 * X[:, 0]) + 0.3 * X[:, 1] + 0.1 * rng.normal(size=n)
    return X, y


def _inverse_softplus(v):
    return v + math.log(-math.expm1(-v))


def _numpy_loss(raw, Xs, ys, min_noise):
    """-LML / n of an RBF GP written from scratch, in GPyTorch's raw parameters (softplus; the noise's
    lower bound added): an oracle independent of the regressor's autograd."""
    softplus = lambda r: math.log1p(math.exp(-abs(r))) + max(r, 0.0)  # noqa: E731
    s, ell, noise = softplus(raw[0]), softplus(raw[1]), softplus(raw[2]) + min_noise
    d2 = ((Xs[:, None, :] - Xs[None, :, :]) ** 2).sum(-1)
    K = s * np.exp(-0.5 * d2 / ell**2) + noise * np.eye(len(ys))
    L = np.linalg.cholesky(K)
    a = np.linalg.solve(L.T, np.linalg.solve(L, ys))
    n = len(ys)
    lml = -0.5 * ys @ a - np.log(np.diag(L)).sum() - 0.5 * n * math.log(2 * math.pi)
    return -lml / n


def _fd_gradient_inf_norm(reg, X, y):
    """max |d(-LML/n)/d raw| at the fitted hyperparameters by central differences (no bound is active:
    the raw parameters are unconstrained, so the projected gradient is the gradient)."""
    info = reg.info()
    Xs = (X - X.mean(0)) / X.std(0)
    ys = (y - y.mean()) / y.std()
    raw = np.array([_inverse_softplus(info["outputscale"]), _inverse_softplus(info["lengthscale"]),
                    _inverse_softplus(info["noise"] - reg.min_noise)])
    g = np.empty(3)
    for i in range(3):
        h = 1e-6 * max(1.0, abs(raw[i]))
        e = np.zeros(3)
        e[i] = h
        g[i] = (_numpy_loss(raw + e, Xs, ys, reg.min_noise) - _numpy_loss(raw - e, Xs, ys, reg.min_noise)) / (2 * h)
    return float(np.abs(g).max())


@pytest.mark.xfail(strict=True, reason="issue 12 defect 7: the L-BFGS-B status is discarded")
def test_iteration_limit_is_reported_as_not_converged():
    X, y = make_data()
    reg = ExactGPRegressor(kernel=RbfKernel(), max_iter=1).fit(X, y)
    info = reg.info()
    assert info.get("converged") is False
    assert info.get("optimizer_success") is False
    assert "LIMIT" in str(info.get("optimizer_message", "")).upper()
    assert info["projected_gradient"] > info["pgtol"]
    # the recorded projected gradient is the one at the kept hyperparameters (finite differences agree)
    assert info["projected_gradient"] == pytest.approx(_fd_gradient_inf_norm(reg, X, y), rel=1e-4)
    # a normal fit of the same data converges
    ok = ExactGPRegressor(kernel=RbfKernel(), max_iter=200).fit(X, y).info()
    assert ok.get("converged") is True
    assert ok["projected_gradient"] <= ok["pgtol"] or ok["optimizer_success"]
