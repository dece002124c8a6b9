"""Exact GP regressor: closed-form oracles (eq. 3.26/3.27), scikit-learn oracle, LML, state, errors."""

import dataclasses
import math

import gpytorch
import numpy as np
import pytest
import torch
from scipy import stats
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from tcp.gp.exact import ExactGPConfig, ExactGPRegressor
from tcp.gp.kernels import Matern12Kernel, Matern32Kernel, Matern52Kernel, RationalQuadraticKernel, RbfKernel
from tcp.gp.linalg import cholesky_with_jitter
from tcp.gp.predictive import Prediction, predictive_distribution
from tcp.stages import StageSpec
from tcp.stages.regressor import stage_specs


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


@pytest.mark.parametrize(
    "kernel",
    [RbfKernel(), Matern12Kernel(), Matern32Kernel(), Matern52Kernel(), RationalQuadraticKernel()],
    ids=lambda k: k.name,
)
def test_lml_and_gradient_from_precomputed_distances_equal_gpytorch_path(kernel):
    # the fit's fast path (kernel formula of the fixed distances) against GPyTorch building every matrix
    X, y = make_data(150, 4, seed=31)
    reg = ExactGPRegressor(kernel=kernel, max_iter=3).fit(X, y)
    model, likelihood = reg._model, reg._likelihood
    Xs, ys = reg._standardised()
    model.train()
    likelihood.train()
    distances = kernel.train_distances(Xs)
    assert distances is not None
    values, grads = [], []
    for dist in (None, distances):
        model.zero_grad()
        likelihood.zero_grad()
        lml = reg._lml(model, likelihood, Xs, ys, dist)
        lml.backward()
        values.append(float(lml.detach()))
        grads.append({n: p.grad.clone() for n, p in list(model.named_parameters()) if p.grad is not None})
    # rounding of a sum of 150 O(1) terms (the LML itself may be near 0 at these hyperparameters)
    assert values[1] == pytest.approx(values[0], rel=1e-12, abs=150 * 1e-13)
    assert set(grads[0]) == set(grads[1]) and len(grads[0]) >= 3  # noise, output scale, length scale (+ alpha)
    for name in grads[0]:
        torch.testing.assert_close(grads[1][name], grads[0][name], rtol=1e-9, atol=1e-9)
    assert Matern52Kernel(ard=True).train_distances(Xs) is None  # ARD: GPyTorch builds the matrices


@pytest.mark.parametrize(
    "kernel",
    [RbfKernel(), Matern12Kernel(), Matern32Kernel(), Matern52Kernel(), RationalQuadraticKernel()],
    ids=lambda k: k.name,
)
def test_blocked_lml_gradient_equals_finite_differences_and_one_block(kernel, monkeypatch):
    # the fit's LML and gradient by row blocks of the lower triangle (many blocks here, the last one short)
    # against central differences of the LML in the raw parameters, and against one block
    import tcp.gp.lml as blocked

    X, y = make_data(203, 4, seed=35)
    reg = ExactGPRegressor(kernel=kernel, max_iter=4).fit(X, y)
    model, likelihood = reg._model, reg._likelihood
    Xs, ys = reg._standardised()
    model.train()
    likelihood.train()
    params = [p for p in model.parameters() if p.requires_grad]
    assert len(params) >= 3

    def lml_and_grad(elements):
        monkeypatch.setattr(blocked, "_BLOCK_ELEMENTS", elements)
        dist = kernel.train_distances(Xs)  # a fresh work buffer: nothing of the other blocking is reused
        for p in params:
            p.grad = None
        lml = reg._lml(model, likelihood, Xs, ys, dist)
        lml.backward()
        return float(lml.detach()), [float(p.grad.reshape(())) for p in params]

    assert len(blocked._row_blocks(203, 900)) > 10 and len(blocked._row_blocks(203, 10**6)) == 1
    one, g_one = lml_and_grad(10**6)
    many, g_many = lml_and_grad(900)
    assert many == pytest.approx(one, rel=1e-13)
    np.testing.assert_allclose(g_many, g_one, rtol=1e-10, atol=1e-12)
    fd = []
    with torch.no_grad():
        for p in params:
            h = 1e-5 * max(1.0, abs(float(p)))
            value = float(p)
            p.fill_(value + h)
            up = float(reg._lml(model, likelihood, Xs, ys, kernel.train_distances(Xs)))
            p.fill_(value - h)
            down = float(reg._lml(model, likelihood, Xs, ys, kernel.train_distances(Xs)))
            p.fill_(value)
            fd.append((up - down) / (2 * h))
    # central differences err by O(h^2) ~ 1e-10 of the LML's curvature; the gradient is O(1)-O(100) here
    np.testing.assert_allclose(g_many, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize(
    "kernel",
    [RbfKernel(), Matern12Kernel(), Matern32Kernel(), Matern52Kernel(), RationalQuadraticKernel()],
    ids=lambda k: k.name,
)
def test_formula_grad_equals_autograd_of_formula(kernel):
    rng = np.random.default_rng(32)
    d = torch.as_tensor(rng.uniform(0.0, 6.0, size=200))
    w = torch.as_tensor(rng.normal(size=200))
    ell = torch.tensor(1.7, dtype=torch.float64, requires_grad=True)
    shape = {k: torch.tensor(0.8, dtype=torch.float64, requires_grad=True) for k in kernel.shape_params(kernel.base(1))}
    rho = kernel.formula((d / ell) ** 2, d / ell if kernel.uses_r else None, **shape)
    auto = torch.autograd.grad((w * rho).sum(), [ell, *shape.values()])
    with torch.no_grad():
        r = d / ell
        analytic = kernel.formula_grad(
            r * r, r if kernel.uses_r else None, rho.detach(), **{k: float(v) for k, v in shape.items()}
        )
    # d/d lambda = (d/d log lambda) / lambda
    assert float((w * analytic["log_lengthscale"]).sum()) / 1.7 == pytest.approx(float(auto[0]), rel=1e-10)
    for (name, _value), g in zip(shape.items(), auto[1:]):
        assert float((w * analytic[name]).sum()) == pytest.approx(float(g), rel=1e-10)


class _LinearKernel:
    """A kernel as a plugin may write one: build and get_config only, and a base kernel without a length scale."""

    name = "linear"

    def build(self, d):
        return gpytorch.kernels.ScaleKernel(gpytorch.kernels.LinearKernel()).to(torch.float64)

    def get_config(self):
        return {}


def test_a_plugin_kernel_without_length_scale_fits_and_predicts_through_gpytorch():
    rng = np.random.default_rng(33)
    X = rng.normal(size=(80, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.normal(size=80)
    reg = ExactGPRegressor(kernel=_LinearKernel(), max_iter=50).fit(X, y)
    info = reg.info()
    assert info["kernel"] == "linear" and "lengthscale" not in info and info["noise"] < 0.05
    Xt = rng.normal(size=(5, 3))
    for rows in (Xt, Xt[:1]):
        mean, var = reg.latent(rows)
        g_mean, g_var = reg.latent_gpytorch(rows)
        np.testing.assert_allclose(mean, g_mean, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(var, g_var, rtol=1e-7, atol=1e-10)
    # a linear GP on a linear target: the prediction is close to the true plane
    np.testing.assert_allclose(reg.predict(Xt).mean, Xt @ np.array([1.0, -2.0, 0.5]), atol=0.1)


def test_a_kernel_that_is_not_a_scale_kernel_is_refused_by_name():
    class Bare(_LinearKernel):
        def build(self, d):
            return gpytorch.kernels.RBFKernel().to(torch.float64)

    with pytest.raises(ValueError, match="must return a gpytorch.kernels.ScaleKernel"):
        ExactGPRegressor(kernel=Bare()).fit(*make_data(20, 2, seed=34))


def test_equals_sklearn_at_equal_hyperparameters_past_800_points():
    X, y = make_data(900, 4, seed=4)
    Xt, _ = make_data(50, 4, seed=5)
    reg = ExactGPRegressor(max_iter=10).fit(X, y)  # any hyperparameters will do
    info, state = reg.info(), reg.get_state()
    assert info["n_train"] == 900 > 800 and info["max_cholesky_size"] >= 900
    Xs, ys = standardised(reg, X, y)
    Xts = standardised(reg, Xt)
    base = ConstantKernel(info["outputscale"], "fixed") * RBF(info["lengthscale"], "fixed")
    sk_y = GaussianProcessRegressor(
        base + WhiteKernel(info["noise"], "fixed"), alpha=0.0, optimizer=None, normalize_y=False
    ).fit(Xs, ys)
    sk_f = GaussianProcessRegressor(base, alpha=info["noise"], optimizer=None, normalize_y=False).fit(Xs, ys)
    mean_y, std_y = sk_y.predict(Xts, return_std=True)
    _, std_f = sk_f.predict(Xts, return_std=True)
    for rows in (slice(None), slice(0, 1), slice(0, 3)):  # trmm (many points), trmv (a few)
        pred = reg.predict(Xt[rows])
        np.testing.assert_allclose((pred.mean - state["y_mean"]) / state["y_std"], mean_y[rows], atol=1e-6)
        np.testing.assert_allclose(pred.std_y / state["y_std"], std_y[rows], atol=1e-6)
        np.testing.assert_allclose(pred.std_f / state["y_std"], std_f[rows], atol=1e-6)
    assert info["lml"] == pytest.approx(sk_y.log_marginal_likelihood_value_, rel=1e-8)


def test_inverse_factor_variance_equals_triangular_solve_when_ill_conditioned():
    # L^{-1} k (the cached inverse factor) against the backward-stable solve L v = k, at a covariance
    # with condition number ~1e9 (long length scale, noise at its floor)
    from scipy.linalg import solve_triangular

    from tcp.gp.linalg import _inverse_lower, _lower_times

    rng = np.random.default_rng(30)
    X = rng.normal(size=(600, 16))
    Kx = np.exp(-0.5 * ((X[:, None, :] - X[None, :, :]) ** 2).sum(-1) / 16.0**2)
    L = np.linalg.cholesky(Kx + 1e-6 * np.eye(len(X)))
    assert np.linalg.cond(L @ L.T) > 1e8
    x = rng.normal(size=(7, 16))
    Ks = np.exp(-0.5 * ((x[:, None, :] - X[None, :, :]) ** 2).sum(-1) / 16.0**2)
    Linv = _inverse_lower(L.copy(order="F"))
    for rows in (Ks[:1], Ks[:2], Ks):
        v_solve = solve_triangular(L, rows.T, lower=True)
        v = _lower_times(Linv, rows)
        np.testing.assert_allclose(1.0 - (v * v).sum(0), 1.0 - (v_solve * v_solve).sum(0), atol=1e-11)


def test_lapack_helpers_of_the_fit_equal_numpy():
    # the fit's factor, solve and inverse (SciPy LAPACK, in place where they can) against numpy's
    from tcp.gp.linalg import (
        _cholesky_in_place,
        _cholesky_solve_vector,
        _inverse_from_cholesky,
        _symmetric_from_triangle,
    )

    rng = np.random.default_rng(31)
    A = rng.normal(size=(300, 300))
    K = A @ A.T + 300 * np.eye(300)
    Kt = torch.from_numpy(K.copy())
    L, ok = _cholesky_in_place(Kt)
    assert ok and np.shares_memory(L.numpy(), Kt.numpy())
    np.testing.assert_allclose(L.numpy(), np.linalg.cholesky(K), rtol=0, atol=1e-12)
    assert np.all(np.triu(L.numpy(), 1) == 0)
    y = rng.normal(size=300)
    np.testing.assert_allclose(
        _cholesky_solve_vector(L, torch.from_numpy(y)).numpy(), np.linalg.solve(K, y), rtol=1e-10, atol=1e-14
    )
    Kinv = np.linalg.inv(K)
    for factor in (L, L.T.contiguous().T):  # C-ordered and Fortran-ordered lower factors
        T = _inverse_from_cholesky(factor)
        np.testing.assert_allclose(_symmetric_from_triangle(T).numpy(), Kinv, rtol=0, atol=1e-15)
    # in place, with the other triangle left as it was (here: K's values) and never read
    Kt = torch.from_numpy(K.copy())
    L, ok = _cholesky_in_place(Kt, clean=False)
    upper = np.triu_indices(300, 1)
    assert ok and np.array_equal(L.numpy()[upper], K[upper])
    np.testing.assert_allclose(np.tril(L.numpy()), np.linalg.cholesky(K), rtol=0, atol=1e-12)
    T = _inverse_from_cholesky(L, overwrite=True)
    assert np.shares_memory(T.numpy(), Kt.numpy()) and np.array_equal(Kt.numpy()[upper], K[upper])
    np.testing.assert_allclose(np.tril(Kt.numpy()), np.tril(Kinv), rtol=0, atol=1e-15)
    B = rng.normal(size=(50, 50))
    _, ok = _cholesky_in_place(torch.from_numpy(B + B.T))  # indefinite
    assert not ok


def test_fitted_lml_at_least_sklearn_optimum():
    X, y = make_data(300, 3, seed=6, noise=0.3)
    reg = ExactGPRegressor().fit(X, y)
    Xs, ys = standardised(reg, X, y)
    kernel = ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-5, 1e5)) + WhiteKernel(0.1, (1e-6, 1e5))
    sk = GaussianProcessRegressor(kernel, alpha=0.0, normalize_y=False, n_restarts_optimizer=1, random_state=0).fit(
        Xs, ys
    )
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
            isinstance(v, np.ndarray) and v.dtype.hasobject
        )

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
    assert {(s.kind, s.name) for s in specs} == {
        ("regressor", "exact_gp"),
        ("regressor", "svgp"),
        ("kernel", "rbf"),
        ("kernel", "matern12"),
        ("kernel", "matern32"),
        ("kernel", "matern52"),
        ("kernel", "rq"),
    }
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
    assert (
        ExactGPRegressor(
            **{
                f.name: getattr(ExactGPConfig(), f.name)
                for f in dataclasses.fields(ExactGPConfig)
                if f.name != "_target_"
            }
        ).kernel.name
        == "rbf"
    )


def test_from_state_refuses_a_kernel_class_outside_tcp():
    X, y = make_data(20, 2, seed=12)
    state = ExactGPRegressor(max_iter=10).fit(X, y).get_state()
    state["kernel"]["class"] = "subprocess.Popen"
    with pytest.raises(ValueError, match="kernel class 'subprocess.Popen' is not a registered kernel stage"):
        ExactGPRegressor.from_state(state)
    state["kernel"]["class"] = "tcp.gp.kernels.RbfKernel"
    del state["X_train"]
    with pytest.raises(ValueError, match="lacks the field 'X_train'"):
        ExactGPRegressor.from_state(state)


# ---- kernels: closed forms ------------------------------------------------------------------------


def closed_form(name, r2, alpha=None):
    r = np.sqrt(r2)
    return {
        "rbf": lambda: np.exp(-0.5 * r2),
        "matern12": lambda: np.exp(-r),
        "matern32": lambda: (1 + math.sqrt(3) * r) * np.exp(-math.sqrt(3) * r),
        "matern52": lambda: (1 + math.sqrt(5) * r + 5 / 3 * r2) * np.exp(-math.sqrt(5) * r),
        "rq": lambda: (1 + r2 / (2 * alpha)) ** (-alpha),
    }[name]()


@pytest.mark.parametrize(
    "kernel",
    [
        RbfKernel(),
        Matern12Kernel(),
        Matern32Kernel(),
        Matern52Kernel(),
        RationalQuadraticKernel(),
        RbfKernel(ard=True),
        RationalQuadraticKernel(ard=True),
    ],
    ids=lambda k: f"{k.name}{'-ard' if k.ard else ''}",
)
def test_kernel_matrix_matches_closed_form(kernel):
    rng = np.random.default_rng(20)
    A, B = rng.normal(size=(9, 3)), rng.normal(size=(6, 3))
    k = kernel.build(3)
    ell = np.array([0.7, 1.3, 2.1]) if kernel.ard else np.array([1.4])
    k.outputscale = 2.5
    k.base_kernel.lengthscale = torch.as_tensor(ell, dtype=torch.float64).reshape(1, -1)
    alpha = None
    if kernel.name == "rq":
        k.base_kernel.alpha = 0.8
        alpha = float(k.base_kernel.alpha.detach())  # as stored (through the softplus constraint)
    r2 = (((A[:, None, :] - B[None, :, :]) / ell) ** 2).sum(-1)
    expected = 2.5 * closed_form(kernel.name, r2, alpha)
    with torch.no_grad():
        got = k(torch.as_tensor(A), torch.as_tensor(B)).to_dense().numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    # the numpy path used for one-point prediction agrees with GPyTorch's matrix too
    np.testing.assert_allclose(kernel.cross_numpy(k, A, B), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kernel", [RbfKernel(), Matern32Kernel(), RationalQuadraticKernel()], ids=lambda k: k.name)
def test_cached_posterior_equals_gpytorch_exact_predictive(kernel):
    X, y = make_data(120, 3, seed=21)
    Xt, _ = make_data(9, 3, seed=22)
    reg = ExactGPRegressor(kernel=kernel, max_iter=30).fit(X, y)
    for rows in (Xt, Xt[:1]):  # the batch path and the one-point path
        mean, var = reg.latent(rows)
        g_mean, g_var = reg.latent_gpytorch(rows)
        np.testing.assert_allclose(mean, g_mean, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(var, g_var, rtol=1e-7, atol=1e-10)
    one = reg.predict(Xt[:1])
    many = reg.predict(Xt)
    # one point and a batch sum k_*^T alpha in different orders: equal to the dot product's forward-error
    # bound n eps sum|k_i alpha_i| (Higham, eq. 3.5), in the target's units
    Ks, _ = reg._cross(reg._standardise_X(Xt[:1]))
    bound = len(X) * np.finfo(float).eps * float(np.abs(Ks[0] * reg._alpha).sum()) * reg.get_state()["y_std"]
    assert abs(one.mean[0] - many.mean[0]) <= bound
    assert one.std_y[0] == pytest.approx(many.std_y[0], rel=1e-10)
    if kernel.name == "rq":
        assert reg.info()["rq_alpha"] > 0


# ---- target transform and quantiles ---------------------------------------------------------------


def test_predictive_distribution_log_normal_matches_scipy():
    mu, var_f, noise = np.array([-0.3, 0.4, 1.2]), np.array([0.05, 0.2, 0.6]), 0.1
    p = predictive_distribution(mu, var_f, noise, "log")
    s = np.sqrt(var_f + noise)
    dist = stats.lognorm(s=s, scale=np.exp(mu))
    np.testing.assert_allclose(p.mean, dist.mean(), rtol=1e-12)
    np.testing.assert_allclose(p.std_y, dist.std(), rtol=1e-12)
    np.testing.assert_allclose(p.q05, dist.ppf(0.05), rtol=1e-9)
    np.testing.assert_allclose(p.q95, dist.ppf(0.95), rtol=1e-9)
    np.testing.assert_allclose(p.std_f, stats.lognorm(s=np.sqrt(var_f), scale=np.exp(mu)).std(), rtol=1e-12)
    g = predictive_distribution(mu, var_f, noise, "none")
    np.testing.assert_allclose(g.q05, stats.norm(mu, s).ppf(0.05), rtol=1e-9)
    np.testing.assert_allclose(g.q95, stats.norm(mu, s).ppf(0.95), rtol=1e-9)


def test_log_target_fits_log_y_and_never_predicts_negative():
    X, z = make_data(80, 2, seed=23)
    y = np.exp(z - 3.0)
    Xt, _ = make_data(30, 2, seed=24)
    reg = ExactGPRegressor(target_transform="log", max_iter=50).fit(X, y)
    plain = ExactGPRegressor(max_iter=50).fit(X, np.log(y))
    p, q = reg.predict(Xt), plain.predict(Xt)  # the same GP on log y
    np.testing.assert_allclose(p.q05, np.exp(q.q05), rtol=1e-6)
    np.testing.assert_allclose(p.q95, np.exp(q.q95), rtol=1e-6)
    np.testing.assert_allclose(p.mean, np.exp(q.mean + q.std_y**2 / 2), rtol=1e-6)
    assert np.all(p.q05 > 0) and np.all(p.mean > 0)
    reg2 = ExactGPRegressor.from_state(reg.get_state())
    np.testing.assert_array_equal(reg2.predict(Xt).mean, p.mean)
    assert reg.info()["target_transform"] == "log"
    bad = y.copy()
    bad[[3, 7]] = [0.0, -1.0]
    with pytest.raises(
        ValueError, match=r"target_transform='log' needs y > 0, got 2 of 80 value\(s\) <= 0.*index 3, 7"
    ):
        ExactGPRegressor(target_transform="log").fit(X, bad)
    with pytest.raises(ValueError, match=r"allowed: \['none', 'log'\]"):
        ExactGPRegressor(target_transform="sqrt")


# ---- covariance that will not factor -------------------------------------------------------------


def test_cholesky_jitter_escalation_and_failure():
    K = torch.ones(6, 6, dtype=torch.float64)  # rank one: singular
    L, jitter, escalations = cholesky_with_jitter(K)
    assert escalations >= 1 and jitter > 0
    np.testing.assert_allclose((L @ L.T).numpy(), (K + jitter * torch.eye(6, dtype=torch.float64)).numpy(), atol=1e-12)
    L, jitter, escalations = cholesky_with_jitter(torch.eye(4, dtype=torch.float64))
    assert (jitter, escalations) == (0.0, 0)
    bad = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="not positive definite even with jitter 0.0001"):
        cholesky_with_jitter(bad)


def test_duplicated_inputs_with_near_zero_noise_give_finite_predictions():
    rng = np.random.default_rng(25)
    X = rng.normal(size=(30, 2))
    X = np.vstack([X, X, X])  # every input three times
    y = np.sin(X[:, 0]) + X[:, 1] ** 2  # noise-free: the noise goes to its bound
    reg = ExactGPRegressor(min_noise=1e-12, max_iter=100).fit(X, y)
    info = reg.info()
    assert {"jitter", "jitter_escalations"} <= set(info)
    assert info["jitter_escalations"] == 0 or info["jitter"] > 0
    pred = reg.predict(X[:5] + 0.01)
    assert np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.std_y))
