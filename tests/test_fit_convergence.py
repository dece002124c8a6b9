"""Honest fits (issue 12 defect 7): the exact GP records L-BFGS-B's status, message and projected gradient."""

import math

import numpy as np
import pytest

from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import RbfKernel


def make_data(n=40, d=2, seed=3):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = 1.0 + np.sin(2.0 * X[:, 0]) + 0.3 * X[:, 1] + 0.1 * rng.normal(size=n)
    return X, y


def _numpy_loss(x, Xs, ys, min_noise):
    """-LML / n of an RBF GP written from scratch, in the optimiser's variables (the logs of the output
    scale, the length scale and the noise above its lower bound): an oracle independent of the regressor's
    autograd."""
    s, ell, noise = math.exp(x[0]), math.exp(x[1]), math.exp(x[2]) + min_noise
    d2 = ((Xs[:, None, :] - Xs[None, :, :]) ** 2).sum(-1)
    K = s * np.exp(-0.5 * d2 / ell**2) + noise * np.eye(len(ys))
    L = np.linalg.cholesky(K)
    a = np.linalg.solve(L.T, np.linalg.solve(L, ys))
    n = len(ys)
    lml = -0.5 * ys @ a - np.log(np.diag(L)).sum() - 0.5 * n * math.log(2 * math.pi)
    return -lml / n


def _fd_gradient_inf_norm(reg, X, y):
    """max |d(-LML/n)/dx| at the fitted hyperparameters by central differences, ``x`` the optimiser's log
    variables (no bound is active: they are unconstrained, so the projected gradient is the gradient)."""
    info = reg.info()
    Xs = (X - X.mean(0)) / X.std(0)
    ys = (y - y.mean()) / y.std()
    x = np.log([info["outputscale"], info["lengthscale"], info["noise"] - reg.min_noise])
    g = np.empty(3)
    for i in range(3):
        h = 1e-6 * max(1.0, abs(x[i]))
        e = np.zeros(3)
        e[i] = h
        g[i] = (_numpy_loss(x + e, Xs, ys, reg.min_noise) - _numpy_loss(x - e, Xs, ys, reg.min_noise)) / (2 * h)
    return float(np.abs(g).max())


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


def test_projected_gradient_clips_components_at_an_active_bound():
    from tcp.gp.optimise import projected_gradient_norm

    # x0 at its lower bound with an ascending gradient, x1 at its upper bound with a descending one: both
    # leave the box, so only the free x2 counts
    assert projected_gradient_norm([0.0, 1.0, 5.0], [2.0, -3.0, 0.5], [(0, 10), (None, 1), (None, None)]) == 0.5
    assert projected_gradient_norm([0.0, 1.0, 5.0], [2.0, -3.0, 0.5]) == 3.0
    # near a bound the step to it is the limit
    assert projected_gradient_norm([0.1], [2.0], [(0.0, None)]) == pytest.approx(0.1)
    assert projected_gradient_norm([0.1], [-2.0], [(0.0, None)]) == 2.0
    with pytest.raises(ValueError, match="same length"):
        projected_gradient_norm([0.0, 1.0], [1.0])


def test_projected_gradient_agrees_with_scipy_at_a_bounded_optimum():
    from scipy.optimize import minimize

    from tcp.gp.optimise import optimiser_status

    c = np.array([-1.0, 2.0])
    bounds = [(0.0, None), (None, None)]
    res = minimize(
        lambda x: (float(((x - c) ** 2).sum()), 2 * (x - c)),
        np.array([3.0, 0.0]),
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"gtol": 1e-8},
    )
    st = optimiser_status(res, 1e-8, bounds)
    assert np.abs(res.jac).max() == pytest.approx(2.0)  # the raw gradient is not small at the bound ...
    assert st["projected_gradient"] <= 1e-8 and st["converged"] and st["optimizer_success"]  # ... its projection is


def test_a_line_search_stop_at_the_optimum_counts_as_converged():
    from types import SimpleNamespace

    from tcp.gp.optimise import optimiser_status

    res = SimpleNamespace(
        x=np.zeros(2), jac=np.array([1e-9, -2e-9]), success=False, status=2, message="ABNORMAL_TERMINATION_IN_LNSRCH"
    )
    st = optimiser_status(res, 1e-6)
    assert st["converged"] is True and st["optimizer_success"] is False
    assert st["projected_gradient"] == pytest.approx(2e-9)
    res.jac = np.array([1e-3, 0.0])
    assert optimiser_status(res, 1e-6)["converged"] is False


def test_status_survives_the_state_the_fit_cache_and_reaches_the_report(tmp_path):
    from tcp.experiment import gp_metrics
    from tcp.model.gated import FitCache, GatedModel
    from tcp.reporting import report

    X, y = make_data()
    reg = ExactGPRegressor(kernel=RbfKernel(), max_iter=2).fit(X, y)
    keys = ("converged", "optimizer_success", "optimizer_status", "optimizer_message", "projected_gradient", "pgtol")
    back = ExactGPRegressor.from_state(reg.get_state()).info()
    assert {k: back[k] for k in keys} == {k: reg.info()[k] for k in keys}

    cache = FitCache(tmp_path / "fits", {"_target_": "tcp.gp.exact.ExactGPRegressor", "max_iter": 2})
    model = GatedModel(lambda: ExactGPRegressor(kernel=RbfKernel(), max_iter=2), gated=False, fit_cache=cache)
    model.fit(X, y, np.zeros(len(y), dtype=bool))
    again = GatedModel(lambda: ExactGPRegressor(kernel=RbfKernel(), max_iter=2), gated=False, fit_cache=cache)
    again.fit(X, y, np.zeros(len(y), dtype=bool))
    assert again.fit_cache_hits == ["pooled"]
    info = again.info()
    assert info["pooled.converged"] is False
    lines = report.fit_warnings(info)
    assert len(lines) == 1 and "pooled" in lines[0] and info["pooled.optimizer_message"] in lines[0]
    assert f"{info['pooled.projected_gradient']:.3g}" in lines[0]
    assert gp_metrics(info)["gp.pooled.converged"] == 0.0

    loaded = GatedModel.load(again.save(tmp_path / "model.npz"))
    assert loaded.info()["pooled.converged"] is False


def test_fit_warnings_name_only_the_unconverged():
    from tcp.reporting import report

    info = {
        "pooled.converged": True,
        "uniform.converged": False,
        "uniform.optimizer_message": "STOP: LIMIT",
        "uniform.projected_gradient": 0.25,
        "uniform.pgtol": 1e-6,
        "uniform.iterations": 2,
        "non_uniform.elbo_per_sample": -1.0,
    }  # an SVGP records no converged flag
    lines = report.fit_warnings(info)
    assert lines == [
        "warning: the uniform GP's hyperparameter fit did not converge: STOP: LIMIT (projected "
        "gradient 0.25 > pgtol 1e-06, 2 iterations); raise regressor.max_iter or check the features"
    ]
    assert report.fit_warnings({"pooled.converged": True}) == []
