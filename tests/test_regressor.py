"""Exact GP regressor: closed-form oracles (eq. 3.26/3.27), scikit-learn oracle, LML, state, errors."""

import dataclasses
import math

import gpytorch
import numpy as np
import pytest
import torch
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from tcp.stages import StageSpec
from tcp.stages.regressor import (
    ExactGPConfig,
    ExactGPRegressor,
    Matern52Kernel,
    Prediction,
    RbfKernel,
    stage_specs,
)


def make_data(n, d, seed=0, noise=0.1):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)) * rng.uniform(0.5, 3.0, size=d) + rng.normal(size=d)
    w = rng.normal(size=d)
    y = 3.0 + 2.0 * np.sin(X @ w / 2) + 0.5 * X[:, 0] + noise * rng.normal(size=n)
    return X, y


def standardised(reg, X, y=None):
    s = reg.get_state()
    Xs = (X - s["x_mean"]) / s["x_std"]
    return Xs if y is None else (Xs, (y - s["y_mean"]) / s["y_std"])


def sqdist(A, B):
    return ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)


def kernel_np(name, A, B, s, ell):
    r2 = sqdist(A, B) / ell**2
    if name == "rbf":
        return s * np.exp(-0.5 * r2)
    r = np.sqrt(np.maximum(r2, 0))
    return s * (1 + math.sqrt(5) * r + 5.0 / 3.0 * r2) * np.exp(-math.sqrt(5) * r)


@pytest.mark.parametrize("kernel", [RbfKernel(), Matern52Kernel()], ids=lambda k: k.name)
def test_predictive_mean_and_variance_match_closed_form(kernel):
    X, y = make_data(25, 2, seed=1)
    Xt, _ = make_data(7, 2, seed=2)
    reg = ExactGPRegressor(kernel=kernel).fit(X, y)
    info, state = reg.info(), reg.get_state()
    s, ell, noise = info["outputscale"], info["lengthscale"], info["noise"]
    Xs, ys = standardised(reg, X, y)
    Xts = standardised(reg, Xt)
    K = kernel_np(kernel.name, Xs, Xs, s, ell) + noise * np.eye(len(Xs))
    Ks = kernel_np(kernel.name, Xs, Xts, s, ell)
    mean = Ks.T @ np.linalg.solve(K, ys)  # eq. 3.26
    var_f = s - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks))  # eq. 3.27
    pred = reg.predict(Xt)
    assert isinstance(pred, Prediction)
    np.testing.assert_allclose(pred.mean, mean * state["y_std"] + state["y_mean"], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(pred.std_f, np.sqrt(var_f) * state["y_std"], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(pred.std_y, np.sqrt(var_f + noise) * state["y_std"], rtol=1e-8, atol=1e-10)
    # the reported LML is the total exact LML of the standardised targets at these hyperparameters
    _, logdet = np.linalg.slogdet(K)
    lml = -0.5 * ys @ np.linalg.solve(K, ys) - 0.5 * logdet - 0.5 * len(ys) * math.log(2 * math.pi)
    assert info["lml"] == pytest.approx(lml, rel=1e-9)


def test_lml_matches_gpytorch_exact_marginal_log_likelihood():
    X, y = make_data(40, 3, seed=3)
    reg = ExactGPRegressor().fit(X, y)
    model, likelihood = reg._model, reg._likelihood
    model.train()
    likelihood.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    with torch.no_grad(), gpytorch.settings.max_cholesky_size(10**5):
        value = float(mll(model(*model.train_inputs), model.train_targets)) * 40  # GPyTorch divides by n
    assert reg.info()["lml"] == pytest.approx(value, rel=1e-9)


def test_equals_sklearn_at_equal_hyperparameters_past_800_points():
    X, y = make_data(900, 4, seed=4)
    Xt, _ = make_data(50, 4, seed=5)
    reg = ExactGPRegressor(max_iter=10).fit(X, y)  # any hyperparameters will do
    info, state = reg.info(), reg.get_state()
    assert info["n_train"] == 900 > 800 and info["max_cholesky_size"] >= 900
    Xs, ys = standardised(reg, X, y)
    Xts = standardised(reg, Xt)
    base = ConstantKernel(info["outputscale"], "fixed") * RBF(info["lengthscale"], "fixed")
    sk_y = GaussianProcessRegressor(base + WhiteKernel(info["noise"], "fixed"), alpha=0.0, optimizer=None,
                                    normalize_y=False).fit(Xs, ys)
    sk_f = GaussianProcessRegressor(base, alpha=info["noise"], optimizer=None, normalize_y=False).fit(Xs, ys)
    mean_y, std_y = sk_y.predict(Xts, return_std=True)
    _, std_f = sk_f.predict(Xts, return_std=True)
    pred = reg.predict(Xt)
    np.testing.assert_allclose((pred.mean - state["y_mean"]) / state["y_std"], mean_y, atol=1e-6)
    np.testing.assert_allclose(pred.std_y / state["y_std"], std_y, atol=1e-6)
    np.testing.assert_allclose(pred.std_f / state["y_std"], std_f, atol=1e-6)
    assert info["lml"] == pytest.approx(sk_y.log_marginal_likelihood_value_, rel=1e-8)


def test_fitted_lml_at_least_sklearn_optimum():
    X, y = make_data(300, 3, seed=6, noise=0.3)
    reg = ExactGPRegressor().fit(X, y)
    Xs, ys = standardised(reg, X, y)
    kernel = ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-5, 1e5)) + WhiteKernel(0.1, (1e-6, 1e5))
    sk = GaussianProcessRegressor(kernel, alpha=0.0, normalize_y=False, n_restarts_optimizer=1,
                                  random_state=0).fit(Xs, ys)
    assert reg.info()["lml"] >= sk.log_marginal_likelihood_value_ - 0.1


def test_state_round_trip_is_identical_and_plain():
    X, y = make_data(60, 3, seed=7)
    Xt, _ = make_data(20, 3, seed=8)
    reg = ExactGPRegressor(kernel=Matern52Kernel(ard=True), max_iter=50).fit(X, y)
    state = reg.get_state()

    def plain(v):
        if isinstance(v, dict):
            return all(isinstance(k, str) and plain(x) for k, x in v.items())
        return isinstance(v, (np.ndarray, int, float, str, bool, type(None))) and not (
            isinstance(v, np.ndarray) and v.dtype.hasobject)

    assert plain(state)
    reg2 = ExactGPRegressor.from_state(state)
    a, b = reg.predict(Xt), reg2.predict(Xt)
    for f in ("mean", "std_f", "std_y"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert reg2.info() == reg.info()
    assert state["params"]["covar_module.base_kernel.raw_lengthscale"].shape == (1, 3)  # ARD: one per feature


def test_deterministic_given_seed_with_restarts():
    X, y = make_data(50, 2, seed=9)
    a = ExactGPRegressor(restarts=2, seed=3, max_iter=50).fit(X, y)
    b = ExactGPRegressor(restarts=2, seed=3, max_iter=50).fit(X, y)
    np.testing.assert_array_equal(a.predict(X).mean, b.predict(X).mean)
    assert a.info()["lml"] == b.info()["lml"]


def test_constant_feature_is_harmless():
    X, y = make_data(30, 3, seed=10)
    X[:, 1] = 5.0
    pred = ExactGPRegressor().fit(X, y).predict(X)
    assert np.all(np.isfinite(pred.mean)) and np.all(pred.std_y > 0)


def test_bad_input():
    X, y = make_data(30, 3, seed=11)
    Xn = X.copy()
    Xn[4, 2] = np.nan
    Xn[7, 0] = np.inf
    with pytest.raises(ValueError, match=r"X holds 2 non-finite value\(s\).*\(4, 2\), \(7, 0\)"):
        ExactGPRegressor().fit(Xn, y)
    yn = y.copy()
    yn[3] = np.nan
    with pytest.raises(ValueError, match=r"y holds 1 non-finite.*index 3"):
        ExactGPRegressor().fit(X, yn)
    with pytest.raises(ValueError, match=r"y must have shape \(30,\)"):
        ExactGPRegressor().fit(X, y[:-1])
    with pytest.raises(ValueError, match="2-D"):
        ExactGPRegressor().fit(X[:, 0], y)
    with pytest.raises(ValueError, match="min_samples=3"):
        ExactGPRegressor().fit(X[:2], y[:2])
    with pytest.raises(ValueError, match="constant"):
        ExactGPRegressor().fit(X, np.full(30, 0.7))
    with pytest.raises(ValueError, match="max_cholesky_size=20"):
        ExactGPRegressor(max_cholesky_size=20).fit(X, y)
    with pytest.raises(ValueError, match=r"allowed: \['lbfgs'\]"):
        ExactGPRegressor(optimizer="adam")
    reg = ExactGPRegressor(max_iter=20).fit(X, y)
    with pytest.raises(ValueError, match="non-finite"):
        reg.predict(Xn)
    with pytest.raises(ValueError, match="2 features.*fitted on 3"):
        reg.predict(X[:, :2])
    with pytest.raises(RuntimeError, match="not fitted"):
        ExactGPRegressor().predict(X)


def test_stage_specs_build_their_targets():
    specs = stage_specs()
    assert all(isinstance(s, StageSpec) for s in specs)
    assert {(s.kind, s.name) for s in specs} == {("regressor", "exact_gp"), ("kernel", "rbf"), ("kernel", "matern52")}
    for spec in specs:
        cfg = spec.config()
        module, _, attr = cfg._target_.rpartition(".")
        cls = getattr(__import__(module, fromlist=[attr]), attr)
        kwargs = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "_target_"}
        obj = cls(**kwargs)
        if spec.kind == "kernel":
            assert obj.name == spec.name
            k = obj.build(4)
            assert isinstance(k, gpytorch.kernels.ScaleKernel) and k.raw_outputscale.dtype == torch.float64
    assert ExactGPRegressor(**{f.name: getattr(ExactGPConfig(), f.name)
                               for f in dataclasses.fields(ExactGPConfig) if f.name != "_target_"}).kernel.name == "rbf"


def test_from_state_refuses_a_kernel_class_outside_tcp():
    X, y = make_data(20, 2, seed=12)
    state = ExactGPRegressor(max_iter=10).fit(X, y).get_state()
    state["kernel"]["class"] = "subprocess.Popen"
    with pytest.raises(ValueError, match="kernel class 'subprocess.Popen' is neither in tcp nor a registered kernel"):
        ExactGPRegressor.from_state(state)
    state["kernel"]["class"] = "tcp.stages.regressor.RbfKernel"
    del state["X_train"]
    with pytest.raises(ValueError, match="lacks the field 'X_train'"):
        ExactGPRegressor.from_state(state)
